"""The experiment key ``coupling``: default, allowed values, and what a run records."""

import pytest

from experiments.config import ConfigError, expand_runs, load_experiment
from experiments.execute import execute_run

BODY = '''
[[controllers]]
name = "LQR"
kind = "lqr"

[[scenarios]]
name = "tilt"
x0 = { theta = 0.05 }
'''


def test_coupling_defaults_to_controller_first_and_reaches_the_run(tmp_path, cartpole_fmu, experiment_file):
    cfg = load_experiment(experiment_file(tmp_path, "plain", cartpole_fmu, BODY))
    assert cfg.coupling == "controller-first" and cfg.to_dict()["coupling"] == "controller-first"
    path = experiment_file(tmp_path, "jac", cartpole_fmu, BODY)
    path.write_text('coupling = "jacobi"\n' + path.read_text())  # a top-level key, before the tables
    cfg = load_experiment(path)
    run = expand_runs(cfg)[0]
    assert run["coupling"] == "jacobi"
    result = execute_run({"key": "k", "run": run, "fmu_path": str(cfg.plant.fmu), "fmu_sha256": ""})
    assert result["success"] and result["trajectory"].meta["coupling"] == "jacobi"
    assert result["trajectory"].u[0, 0] == 0.0 and result["trajectory"].u_cmd[0, 0] != 0.0


def test_unknown_coupling_names_file_key_and_choices(tmp_path, cartpole_fmu, experiment_file):
    path = experiment_file(tmp_path, "bad", cartpole_fmu, BODY)
    path.write_text('coupling = "gauss-seidel"\n' + path.read_text())
    with pytest.raises(ConfigError) as info:
        load_experiment(path)
    text = str(info.value)
    assert "bad.toml" in text and "coupling" in text and "controller-first" in text and "jacobi" in text
