"""Controllers out for a plant that is not ours: the DC-motor cart-pole shaped as a Modelica
export (five local states with structured names, a voltage input u, outputs y[1], y[2]; FMI 2)
with the armature current bounded to ±3 A.

* every exportable kind is exported for its five states, its inputs named as the plant names
  them (``prismatic.s`` …, ``y[1]``), its output the plant's input ``u`` in V, and the MPC FMUs
  carry every bound (force, track, angle, the current);
* plant FMU + controller FMU in our master == plant FMU + Python controller (1e-12 for the
  linear kinds, 1e-6 V for the MPCs, the current bound active);
* the LQG (it reads the outputs y[1], y[2]) is wired into an SSP, which libcosim and fmpy's SSP
  runner simulate equal to our master in ``coupling = "jacobi"`` to 1e-9; a full-state
  controller reads the plant's local states, which an SSP cannot connect: export.json says so.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

from experiments.config import load_experiment
from experiments.export import export_experiment
from experiments.export.compare import closed_loop, fmu_controller, setup

REPO = Path(__file__).resolve().parents[2]
STATES = ["prismatic.s", "prismatic.v", "revolute.phi", "revolute.w", "motor.i"]
LINEAR = ("LQR", "pole placement", "LQI", "LQG on y[1], y[2]")
MPCS = ("MPC (OSQP)", "MPC (active set)")


@pytest.fixture(scope="module")
def motor_export(motor_fmu, tmp_path_factory):
    """motor_cartpole.toml with the current bound, 2 s, the exportable kinds."""
    text = (REPO / "tests" / "fixtures" / "experiments" / "motor_cartpole.toml").read_text()
    text = text.replace("duration = 6.0", "duration = 2.0").replace(
        "angle = 0.5\n", 'angle = 0.5\n\n[constraints.bounds]\n"motor.i" = { min = -3.0, max = 3.0 }\n')
    text = text.replace('horizon = 30', 'horizon = 25')
    text = text.split('[[controllers]]\nname = "NMPC')[0] + text[text.index("[[scenarios]]"):]
    text = text.replace('[[controllers]]\nname = "open loop"\nkind = "open-loop"\n\n', "")
    folder = tmp_path_factory.mktemp("motor_export")
    source = folder / "motor_export.toml"
    source.write_text(text.replace('name = "motor_cartpole"', 'name = "motor_export"'))
    config = load_experiment(source, root=REPO)
    manifest = export_experiment(config, folder / "out")
    assert json.loads((folder / "out" / "motor_export" / "export.json").read_text()) == manifest
    return config, {e["name"]: e for e in manifest["controllers"]}, manifest


def test_every_kind_is_exported_with_the_plants_names_and_units(motor_export):
    config, entries, manifest = motor_export
    assert set(entries) == set(LINEAR + MPCS) and manifest["skipped"] == []
    for name, e in entries.items():
        expected = ["y[1]", "y[2]"] if name.startswith("LQG") else STATES
        assert e["inputs"] == expected + ["ref"], name
        assert e["outputs"] == ["u"]
        for fmu in (e["fmu"], e["fmu3"]):
            md = read_model_description(fmu)
            by_name = {v.name: v for v in md.modelVariables}
            out, = [v for v in md.modelVariables if v.causality == "output"]
            assert out.name == "u" and out.unit == "V"
            assert [v.name for v in md.modelVariables if v.causality == "input"] == expected + ["ref"]
            assert by_name[expected[-1]].unit == ("rad" if name.startswith("LQG") else "A")
            assert float(by_name["u_max"].start) == 12.0 and by_name["u_max"].unit == "V"
    md = read_model_description(entries["MPC (active set)"]["fmu"])
    params = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
    # every bound of the problem inside the MPC FMU: force (the input's hard bound), then the
    # track, angle and current bounds as rows on the state deviation
    assert float(params["u_max"].start) == 12.0 and float(params["u_min"].start) == -12.0
    bounds = sorted(k for k in params if k.startswith("bound_upper["))
    assert len(bounds) == 3
    assert [float(params[f"bound_upper[{j}]"].start) for j in (1, 3)] == [0.5, 3.0]
    assert [float(params[f"bound_row[3,{i}]"].start) for i in range(1, 6)] == [0.0, 0.0, 0.0, 0.0, 1.0]
    assert params["bound_upper[3]"].unit == "A"


def test_controller_fmus_equal_their_python_twins_in_our_master(motor_export):
    config, entries, _ = motor_export
    for name in LINEAR + MPCS:
        s = setup(config, name)
        python = closed_loop(s)
        for fmi3 in (False, True):
            fmu = closed_loop(s, fmu_controller(s, entries[name], fmi3=fmi3))
            assert python.success and fmu.success, (name, python.failure_reason, fmu.failure_reason)
            tol = 1e-6 if name in MPCS else 1e-12
            np.testing.assert_allclose(fmu.u, python.u, rtol=0, atol=tol, err_msg=name)
            if name not in MPCS:
                np.testing.assert_allclose(fmu.x, python.x, rtol=0, atol=tol, err_msg=name)
        if name in MPCS:   # the current bound is what the MPC held (it allows the LQR's 10 A)
            i = python.state("motor.i")
            assert 2.99 < np.max(np.abs(i)) < 3.05, (name, np.max(np.abs(i)))   # 20 ms samples: 13 mA between


def _engines(specs, tmp_path) -> list[np.ndarray]:
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(specs))
    out = tmp_path / "out.npz"
    result = subprocess.run([sys.executable, "-m", "experiments.export.engines", str(spec), str(out)],
                            capture_output=True, text=True, timeout=600, cwd=REPO)
    assert result.returncode == 0, result.stderr[-3000:]
    data = np.load(out)
    return [data[f"arr_{i}"] for i in range(len(specs))]


def test_the_lqg_ssp_equals_our_master_in_libcosim_and_fmpy(motor_export, tmp_path):
    config, entries, _ = motor_export
    for name in LINEAR[:3] + MPCS:   # full-state: the plant's states are local, no SSP can wire them
        reason = entries[name]["ssp_skipped"][config.scenarios[0].name]
        assert "does not expose" in reason and "prismatic.s" in reason, name
    lqg = entries["LQG on y[1], y[2]"]
    ssp = lqg["ssp"][config.scenarios[0].name]
    s = setup(config, "LQG on y[1], y[2]")
    ours = closed_loop(s, fmu_controller(s, lqg), coupling="jacobi", noise=False)
    python = closed_loop(s, coupling="jacobi", noise=False)
    assert ours.success and np.abs(ours.state("revolute.phi")[0] - (np.pi - 0.1)) < 1e-12
    np.testing.assert_allclose(python.x, ours.x, rtol=0, atol=1e-12)
    observed = ["y[1]", "y[2]"]           # the plant's outputs (its states are local variables)
    common = {"states": observed, "step": config.comm_step, "duration": config.duration}
    specs = [{"engine": "libcosim-ssp", "args": {**common, "ssp": ssp}},
             {"engine": "fmpy-ssp", "args": {**common, "ssp": ssp}}]
    expected = np.column_stack([ours.state("prismatic.s"), ours.state("revolute.phi")])[1:]
    for got, spec in zip(_engines(specs, tmp_path), specs):
        assert got.shape == expected.shape, spec["engine"]
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9, err_msg=spec["engine"])
