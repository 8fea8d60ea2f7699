"""``export`` writes what it promises, and every FMU it writes passes two standard checkers."""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import fmpy
import numpy as np
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from experiments.cli import main as cli_main
from experiments.export.tables import TABLES

VENV_BIN = Path(sys.executable).parent
LINEAR = ("LQR", "pole placement", "LQI", "LQG", "PID")


def test_export_json_lists_every_exportable_controller(exported):
    for name, (config, manifest) in exported.items():
        exportable = [c for c in config.controllers if c.kind in TABLES]
        assert [e["name"] for e in manifest["controllers"]] == [c.name for c in exportable]
        assert [s["kind"] for s in manifest["skipped"]] == ["nmpc-casadi"]
        assert "the exporter does not build NMPC FMUs" in manifest["skipped"][0]["reason"]
        for e, c in zip(manifest["controllers"], exportable):
            assert e["kind"] == c.kind and e["sample_period"] == config.control_period
            assert Path(e["fmu"]).name.endswith(".fmu") and Path(e["fmu3"]).name.endswith("-fmi3.fmu")
            assert e["outputs"] == [config.plant.input] and e["inputs"][-1] == "ref"
            assert set(e["inputs"][:-1]) <= set(config.plant.states)
            assert sorted(e["ssp"]) == sorted(s.name for s in config.scenarios)
            for ssp in e["ssp"].values():
                assert Path(ssp).name.startswith(Path(e["fmu"]).stem + "__")
                with zipfile.ZipFile(ssp) as zf:
                    assert sorted(zf.namelist()) == sorted(["SystemStructure.ssd", "resources/CartPole.fmu",
                                                            f"resources/{Path(e['fmu']).name}"])
                    ssd = zf.read("SystemStructure.ssd").decode()
                assert ssd.count("endElement=") == len(e["inputs"]) and "<ssd:DefaultExperiment" in ssd


def test_interface_is_named_after_the_plant(exported, entries):
    for experiment in exported:
        for name, e in entries(experiment).items():
            for key in ("fmu", "fmu3"):
                md = read_model_description(e[key])
                by = {c: [v.name for v in md.modelVariables if v.causality == c] for c in ("input", "output")}
                assert by["input"] == e["inputs"] and by["output"] == e["outputs"]
                params = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter"}
                assert params["dt"] == e["sample_period"]
                assert md.coSimulation is not None and md.modelExchange is None
                assert 'needsExecutionTool="false"' in zipfile.ZipFile(e[key]).read("modelDescription.xml").decode()
                names = zipfile.ZipFile(e[key]).namelist()
                assert "sources/fmu_sampled.c" in names and "sources/fmu_core.c" in names


def test_every_fmu_passes_fmpy_validate_and_fmutool_check(exported, entries):
    fmus = [e[key] for experiment in exported for e in entries(experiment).values() for key in ("fmu", "fmu3")]
    for fmu in fmus:
        assert validate_fmu(fmu) == [], fmu

    def check(fmu):
        result = subprocess.run([str(VENV_BIN / "fmutool"), "-input", fmu, "-check"], capture_output=True,
                                text=True, timeout=300)
        return result.returncode, result.stdout + result.stderr

    with cf.ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        for fmu, (code, text) in zip(fmus, pool.map(check, fmus)):
            assert code == 0, text
            assert "No semantic error" in text and "seems to be compliant" in text, (fmu, text)


def test_the_mpc_fmus_carry_the_python_controllers_qp_kernel(exported, entries):
    """One solver source: every MPC FMU (FMI 2 and 3) ships designs/csrc/mpc_dual_as.c as it is,
    its mpc.c includes it, and designs/c keeps no copy of it."""
    repo = Path(__file__).resolve().parents[2]
    kernel = (repo / "designs" / "csrc" / "mpc_dual_as.c").read_bytes()
    assert not (repo / "designs" / "c" / "mpc_dual_as.c").exists()
    for experiment in exported:
        for e in entries(experiment).values():
            if e["kind"] not in ("mpc-osqp", "mpc-active-set"):
                continue
            for fmu in (e["fmu"], e["fmu3"]):
                with zipfile.ZipFile(fmu) as zf:
                    assert zf.read("sources/mpc_dual_as.c") == kernel, fmu
                    assert b'#include "mpc_dual_as.c"' in zf.read("sources/mpc.c")
                    assert "sources/qp_ipm.c" not in zf.namelist()


def test_fmpy_compile_rebuilds_the_mpc_from_its_sources(exported, entries, tmp_path, monkeypatch):
    """The sources inside are complete: ``fmpy compile`` (CMake, warnings as errors) rebuilds the
    binary, and the rebuilt FMU computes the same commands."""
    from fmpy.build import build_platform_binary

    e = entries("large_tilt")["MPC (OSQP)"]
    unzipdir = tmp_path / "fmu"
    with zipfile.ZipFile(e["fmu"]) as zf:
        zf.extractall(unzipdir)
    shutil.rmtree(unzipdir / "binaries")
    monkeypatch.setenv("PATH", f"{VENV_BIN}{os.pathsep}{os.environ['PATH']}")
    (tmp_path / "cmake").mkdir()
    build_platform_binary(unzipdir, build_dir=tmp_path / "cmake", all_warnings=True,
                          cmake_options={"CMAKE_C_FLAGS:STRING": "-Werror"})
    start = {"theta": 0.3, "v": 0.5}
    rebuilt = fmpy.simulate_fmu(str(unzipdir), stop_time=0.2, output_interval=0.02, start_values=start)
    original = fmpy.simulate_fmu(e["fmu"], stop_time=0.2, output_interval=0.02, start_values=start)
    assert abs(original["F"]).max() > 1.0
    np.testing.assert_allclose(rebuilt["F"], original["F"], rtol=1e-9, atol=1e-9)


def test_cli_export_writes_export_json_and_says_what_it_skips(tmp_path, cartpole_fmu, capsys):
    repo = Path(__file__).resolve().parents[2]
    text = (repo / "experiments" / "seed_case.toml").read_text()
    head = text[:text.index("[[controllers]]")].replace('"build/fmus/CartPole.fmu"', f'"{cartpole_fmu}"')
    small = tmp_path / "small.toml"
    small.write_text(head.replace('name = "seed_case"', 'name = "small"') + """
[[controllers]]
name = "LQR"
kind = "lqr"

[[controllers]]
name = "NMPC"
kind = "nmpc-casadi"

[[scenarios]]
name = "tilt"
x0 = { theta = 0.1 }
""")
    out = tmp_path / "cli"
    assert cli_main(["export", str(small), "--out", str(out)]) == 0
    manifest = json.loads((out / "small" / "export.json").read_text())
    assert [e["name"] for e in manifest["controllers"]] == ["LQR"]
    assert (out / "small" / "LQR.fmu").is_file() and (out / "small" / "LQR-fmi3.fmu").is_file()
    assert (out / "small" / "LQR__tilt.ssp").is_file()
    captured = capsys.readouterr()
    assert "NMPC (nmpc-casadi): not exported" in captured.err and "export.json" in captured.out
    assert cli_main(["export", str(tmp_path / "missing.toml")]) == 2
