"""The cache key covers every leaf of a run's resolved description, and the loader's defaults are
the metrics' own defaults."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import numpy as np

from experiments.config import SettlingConfig, expand_runs, load_experiment
from experiments.execute import metric_settings
from experiments.metrics import MetricSettings
from experiments.runner import code_version, run_key

GOOD = Path(__file__).parent / "good_minimal.toml"

RICH = '''[design]
model = "casadi"
parameters = { m = 0.12 }

[cost]
Q = [4.0, 0.25, 100.0, 1.0]
R = 0.0025

[settling]
band = 0.03
x_abs = 0.004

[[controllers]]
name = "MPC"
kind = "mpc-osqp"
horizon = 12

[[scenarios]]
name = "push"
x0 = { theta = 0.05, x = 0.01 }
noise = { x = 0.001 }
plant_parameters = { M = 1.1 }
setpoints = [{ time = 0.5, value = 0.1 }]
disturbances = [{ input = "F_dist", kind = "pulse", start = 0.2, duration = 0.1, amplitude = 5.0 }]

[sweep]
kind = "grid"
parameters = { "plant.parameters.l" = [0.5] }
'''


def leaves(node, path=()):
    """(path, value) of every scalar leaf of a nested dict/list."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from leaves(v, path + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from leaves(v, path + (i,))
    else:
        yield path, node


def perturbed(value):
    if isinstance(value, bool):
        return not value
    if isinstance(value, (int, float)):
        return value + 1 if value == 0 else value * 1.5 + 1
    if isinstance(value, str):
        return value + "~"
    if value is None:
        return 0.0
    raise AssertionError(type(value))


def test_every_leaf_of_the_resolved_run_is_in_its_key(tmp_path, cartpole_fmu, experiment_file, code):
    f = experiment_file(tmp_path, "rich", cartpole_fmu, RICH, constraints="force = 20.0\nrate = 500.0")
    run = expand_runs(load_experiment(f))[0]
    base = run_key(run, "a" * 64, code)
    found = list(leaves(run))
    sections = {p[0] for p, _ in found}
    assert {"design", "plant", "scenario", "controller", "constraints", "cost", "settling", "sweep"} <= sections
    assert ("design", "parameters", "m") in {p for p, _ in found}
    for path, value in found:
        changed = copy.deepcopy(run)
        node = changed
        for part in path[:-1]:
            node = node[part]
        node[path[-1]] = perturbed(value)
        assert run_key(changed, "a" * 64, code) != base, f"the key ignores {'.'.join(map(str, path))}"
    # and structure: an added list element or table entry changes it too
    for container_path in [("scenario", "setpoints"), ("scenario", "disturbances"), ("plant", "parameters"),
                           ("design", "parameters"), ("controller", "params")]:
        changed = copy.deepcopy(run)
        node = changed
        for part in container_path:
            node = node[part]
        if isinstance(node, list):
            node.append(copy.deepcopy(node[0]) if node else 0.0)
        else:
            node["extra"] = 1.0
        assert run_key(changed, "a" * 64, code) != base, f"the key ignores the size of {container_path}"


def test_a_design_parameter_in_the_file_changes_the_key(tmp_path, cartpole_fmu, experiment_file, code):
    a = experiment_file(tmp_path, "a", cartpole_fmu, RICH)
    b = experiment_file(tmp_path, "b", cartpole_fmu, RICH.replace("m = 0.12", "m = 0.13"))
    ka = run_key(expand_runs(load_experiment(a))[0], "a" * 64, code)
    kb = run_key({**expand_runs(load_experiment(b))[0], "experiment": "a"}, "a" * 64, code)
    assert ka != kb


def test_code_version_changes_with_a_source(tmp_path):
    root = tmp_path / "repo"
    for pkg in ("plants", "designs", "cosim", "experiments"):
        (root / pkg).mkdir(parents=True)
        (root / pkg / "m.py").write_text("x = 1\n")
    before = code_version(root)
    (root / "designs" / "m.py").write_text("x = 2\n")
    assert code_version(root) != before


def test_loader_defaults_are_the_metric_defaults():
    """A file without [settling] and [cost] gets exactly MetricSettings' settling defaults, and a
    cart-pole layout the default Bryson weights (0.5 m, 2 m/s, 0.1 rad, 1 rad/s; 20 N)."""
    config = load_experiment(GOOD)
    assert "[settling]" not in GOOD.read_text() and "[cost]" not in GOOD.read_text()
    run = expand_runs(config)[0]
    defaults = {f.name: f.default for f in dataclasses.fields(MetricSettings)}
    assert run["settling"] == {k: defaults[k] for k in ("band", "x_abs", "theta_abs", "final_window")}
    assert {f.name: f.default for f in dataclasses.fields(SettlingConfig)} == run["settling"]
    settings = metric_settings(run)
    for name in ("band", "x_abs", "theta_abs", "final_window"):
        assert getattr(settings, name) == defaults[name], name
    assert settings.R == 1 / 20.0 ** 2 and settings.states == ("x", "v", "theta", "omega")
    assert settings.control_input == "F"
    np.testing.assert_array_equal(np.array(settings.Q, dtype=float), np.diag([4.0, 0.25, 100.0, 1.0]))
