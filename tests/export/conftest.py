"""The shipped seed case and large-tilt experiments, exported once per session."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from experiments.config import load_experiment
from experiments.export import export_experiment

REPO = Path(__file__).resolve().parents[2]
EXPERIMENTS = ("seed_case", "large_tilt")


@pytest.fixture(scope="session")
def exported(tmp_path_factory, cartpole_fmu) -> dict:
    """experiment name -> (config, export.json content), written under a session folder."""
    out = tmp_path_factory.mktemp("export")
    result = {}
    for name in EXPERIMENTS:
        config = load_experiment(REPO / "experiments" / f"{name}.toml", root=REPO)
        manifest = export_experiment(config, out)
        assert json.loads((out / name / "export.json").read_text()) == manifest
        result[name] = (config, manifest)
    return result


@pytest.fixture(scope="session")
def entries(exported):
    """entries(experiment) -> {controller name: its export.json entry}."""
    return lambda experiment: {e["name"]: e for e in exported[experiment][1]["controllers"]}
