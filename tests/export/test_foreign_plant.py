"""A controller designed for another plant FMU (the rod on a cart: other names, no initial-state
parameters) exports with the plant's names and runs like its Python twin."""

from __future__ import annotations

import numpy as np
from fmpy import read_model_description

from experiments.config import load_experiment
from experiments.export import export_experiment
from experiments.export.compare import closed_loop, fmu_controller, setup

TOML = '''name = "rod"
duration = 1.5
control_period = 0.02
comm_step = 0.01

[plant]
fmu = "{fmu}"
states = ["s", "s_dot", "phi", "phi_dot"]
input = "u"

[constraints]
force = 20.0

[[controllers]]
name = "LQR"
kind = "lqr"

[[controllers]]
name = "LQG"
kind = "lqg"
measured = ["s", "phi"]

[[scenarios]]
name = "tilt"
x0 = {{ phi = 0.1 }}
noise = {{ s = 0.001, phi = 0.001 }}

[[scenarios]]
name = "at rest"
x0 = {{}}
'''


def test_rod_controllers_export_with_the_plants_names(tmp_path, rod_fmu):
    path = tmp_path / "rod.toml"
    path.write_text(TOML.format(fmu=rod_fmu))
    config = load_experiment(path)
    manifest = export_experiment(config, tmp_path / "out")
    entries = {e["name"]: e for e in manifest["controllers"]}
    assert entries["LQR"]["inputs"] == ["s", "s_dot", "phi", "phi_dot", "ref"]
    assert entries["LQG"]["inputs"] == ["s", "phi", "ref"]
    for e in entries.values():
        assert e["outputs"] == ["u"]
        md = read_model_description(e["fmu"])
        assert [v.name for v in md.modelVariables if v.causality == "output"] == ["u"]
        # the rod FMU has no phi0: an SSP cannot start it tilted, the one at rest it can
        assert list(e["ssp"]) == ["at rest"]
        assert "no initial-state parameters" in e["ssp_skipped"]["tilt"]
        s = setup(config, e["name"])
        python, fmu = closed_loop(s), closed_loop(s, fmu_controller(s, e))
        assert python.success and fmu.success
        assert np.abs(python.x[:, 2]).max() > 0.05  # it balances a real tilt
        np.testing.assert_allclose(fmu.x, python.x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(fmu.u, python.u, rtol=0, atol=1e-12)
