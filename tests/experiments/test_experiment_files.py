"""Experiment files: the shipped ones load, bad ones fail with precise messages, runs expand."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from experiments.config import ConfigError, expand_runs, load_experiment, sweep_points
from experiments.margins import MARGIN_COLUMNS
from experiments.metrics import METRIC_COLUMNS
from experiments.registry import FEEDBACK_KINDS

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
BAD = HERE / "bad"

SHIPPED = sorted((REPO / "experiments").glob("*.toml")) + sorted((REPO / "experiments" / "large").glob("*.toml"))

#: file -> (key path, message after "<file>: <key path>: ")
EXPECTED = {
    "unknown_top_key": ("durration", "unknown key; allowed: name, question, duration, control_period, "
                        "comm_step, delay_periods, on_controller_error, coupling, seeds, plant, design, constraints, cost, "
                        "settling, controllers, scenarios, sweep, requirements"),
    "unknown_kind": ("controllers[0].kind", "unknown value 'lqr2'; allowed: lqr, pole-placement, lqi, "
                     "lqg, mpc-osqp, mpc-active-set, nmpc-casadi, pid, open-loop"),
    "unknown_state_in_x0": ("scenarios[0].x0.phi", "'phi' is not one of plant.states; allowed: x, v, theta, omega"),
    "wrong_type_duration": ("duration", "must be a number, got string '1.0'; allowed: a finite number"),
    "negative_duration": ("duration", "must be > 0, got -1.0; allowed: a number > 0"),
    "period_not_multiple": ("control_period", "0.025 s is not an integer multiple of comm_step 0.01 s; "
                            "allowed: k * comm_step for an integer k >= 1 (e.g. 0.02)"),
    "missing_fmu": ("plant.fmu", f"FMU file '{REPO / 'build/fmus/NoSuchPlant.fmu'}' does not exist; "
                    "allowed: the path of an existing .fmu (build ours with `make fmu`)"),
    "R_not_positive_definite": ("cost.R", "is not positive definite (smallest eigenvalue -0.1); "
                                "allowed: a positive number (or [[r]])"),
    "unknown_controller_param": ("controllers[0].horizon", "unknown key; allowed: name, kind, Q, R"),
    "unknown_fmu_input": ("plant.input", "'Force' is not an input of CartPole; allowed: F, F_dist, tau_dist"),
    "missing_scenarios": ("scenarios", "missing; allowed: one or more [[scenarios]] tables"),
    "mpc_without_force_limit": ("controllers[0].kind", "needs a [constraints] force limit; "
                                "allowed: set constraints.force (or a bound on the input in [constraints.bounds]), or another kind"),
    "unknown_plant_parameter": ("plant.parameters.mass", "'mass' is not a parameter of CartPole; "
                                "allowed: M, m, l, J, b_cart, b_pole, g, h_int, x0, v0, theta0, omega0"),
    "Q_wrong_shape": ("cost.Q", "has shape (3,), expected (4, 4); allowed: a number, a list of 4 diagonal "
                      "entries or a 4x4 matrix, symmetric positive semidefinite"),
    "x0_outside_safe_set": ("scenarios[0].x0.theta", "|2.0| is outside the safe set |theta| < "
                            "1.5707963267948966; allowed: |theta| < 1.5707963267948966 (plant.safe_set)"),
    "duplicate_controller": ("controllers[1].name", "duplicate controller name 'LQR'; allowed: a name unique in the file"),
    "bad_sweep_path": ("sweep.parameters.'plant.parameters.mass'", "'mass' is not a parameter of the FMU; "
                       "allowed: M, m, l, J, b_cart, b_pole, g, h_int, x0, v0, theta0, omega0"),
    "unknown_disturbance_input": ("scenarios[0].disturbances[0].input", "'F' is not one of "
                                  "plant.disturbance_inputs; allowed: F_dist, tau_dist"),
    "nmpc_needs_directional_derivatives": (
        "controllers[0].kind", "needs the CasADi twin (design.model = 'casadi') or an FMU with directional "
        "derivatives for CasADi's FMU import; RodCart has none; allowed: design.model = 'casadi', or a linear kind"),
    "requirements_unknown_metric": ("requirements.settling_time", "unknown key (not a metric column); allowed: "
                                    "success, objective, " + ", ".join(METRIC_COLUMNS)),
    "requirements_min_above_max": ("requirements.u_peak", "min 5.0 is above max 2.0; allowed: min <= max"),
    "requirements_unconfigured_limit": ("requirements.viol_track_max", "the track limit is not configured, so "
                                        "viol_track_max is never defined; allowed: set constraints.track, or "
                                        "bound another metric"),
    "requirements_bad_objective": ("requirements.objective", "unknown metric 'effort'; allowed: "
                                   + ", ".join(m for m in METRIC_COLUMNS if m not in MARGIN_COLUMNS)),
    "requirements_margin_objective": ("requirements.objective", "'delay_margin_s' is a stability margin, not a "
                                      "cost: the ranking takes the lowest objective first; bound it instead "
                                      "(e.g. delay_margin_s = { min = ... }); allowed: "
                                      + ", ".join(m for m in METRIC_COLUMNS if m not in MARGIN_COLUMNS)),
    "negative_violation_tolerance": ("constraints.violation_tolerance", "must be >= 0, got -1e-06; "
                                     "allowed: a number >= 0"),
}


@pytest.fixture(scope="module", autouse=True)
def _fmus(cartpole_fmu, rod_fmu):
    return cartpole_fmu, rod_fmu


def test_every_bad_file_is_listed():
    files = {p.stem for p in BAD.glob("*.toml")}
    assert files == set(EXPECTED) | {"not_toml"}
    assert len(files) >= 12


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_bad_file_message(name):
    path = BAD / f"{name}.toml"
    key, message = EXPECTED[name]
    with pytest.raises(ConfigError) as info:
        load_experiment(path, root=REPO)
    assert str(info.value) == f"{path}: {key}: {message}"


def test_not_toml():
    path = BAD / "not_toml.toml"
    with pytest.raises(ConfigError, match=r"not_toml\.toml: <file>: not valid TOML \(.*line 2.*\); allowed: TOML 1\.0"):
        load_experiment(path, root=REPO)


def test_config_error_is_a_value_error():
    assert issubclass(ConfigError, ValueError)


def test_minimal_file_defaults_and_frozen():
    cfg = load_experiment(HERE / "good_minimal.toml", root=REPO)
    assert cfg.comm_step == 0.01 and cfg.seeds == (0,) and cfg.delay_periods == 0
    assert cfg.plant.disturbance_inputs == ("F_dist", "tau_dist")
    assert dict(cfg.plant.safe_set) == {"theta": pytest.approx(1.5707963267948966)}
    assert cfg.design.model == "casadi"
    assert cfg.cost.R == ((0.0025,),)
    assert cfg.cost.Q[2][2] == 100.0
    assert cfg.controllers[0].kind == "lqr"
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.duration = 2.0
    with pytest.raises(TypeError):
        cfg.plant.parameters["m"] = 1.0   # nested tables are read-only too
    (run,) = expand_runs(cfg)
    assert run["scenario"]["x0"] == {"x": 0.0, "v": 0.0, "theta": 0.05, "omega": 0.0}


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_experiments_load(path):
    cfg = load_experiment(path, root=REPO)
    assert cfg.question.endswith("?")
    kinds = {c.kind for c in cfg.controllers}
    assert kinds == set(FEEDBACK_KINDS), f"{path.name} lacks kinds {set(FEEDBACK_KINDS) - kinds}"
    assert len(cfg.seeds) == 3
    # every shipped file states what its question asks of a controller
    assert cfg.requirements.success and cfg.requirements.bounds, f"{path.name} states no requirement"
    assert cfg.requirements.objective in {b.metric for b in cfg.requirements.bounds} | {"effort_u2", "cost_J"}
    # design parameters default to the plant's: mismatch only where the file says so
    runs = expand_runs(cfg)
    assert len(runs) == len(cfg.controllers) * len(cfg.scenarios) * len(sweep_points(cfg.sweep)) * 3


def test_design_defaults_to_plant_and_mismatch_is_explicit():
    cfg = load_experiment(REPO / "experiments" / "model_mismatch.toml", root=REPO)
    run = expand_runs(cfg)[0]
    assert run["plant"]["parameters"]["m"] == 0.15 and run["plant"]["parameters"]["J"] == 0.0125
    assert run["design"]["parameters"]["m"] == 0.1 and run["design"]["parameters"]["J"] == 0.0
    seed = load_experiment(REPO / "experiments" / "seed_case.toml", root=REPO)
    r = expand_runs(seed)[0]
    assert r["design"]["parameters"] == {k: v for k, v in r["plant"]["parameters"].items() if k != "h_int"}


def test_monte_carlo_sweep_is_reproducible_and_applied():
    cfg = load_experiment(REPO / "experiments" / "monte_carlo.toml", root=REPO)
    points = sweep_points(cfg.sweep)
    assert points == sweep_points(cfg.sweep)
    assert len(points) == cfg.sweep.draws
    lo, hi = cfg.sweep.parameters["plant.parameters.m"]["uniform"]
    assert all(lo <= p["plant.parameters.m"] <= hi for p in points)
    runs = expand_runs(cfg)
    by_index = {r["sweep"]["index"]: r for r in runs}
    for i, p in enumerate(points):
        assert by_index[i]["plant"]["parameters"]["m"] == p["plant.parameters.m"]
        assert by_index[i]["scenario"]["x0"]["theta"] == p["scenario.x0.theta"]
        assert by_index[i]["design"]["parameters"]["m"] == 0.1   # the designs stay nominal


def test_grid_sweep_over_controller_parameter(tmp_path):
    text = (HERE / "good_minimal.toml").read_text().replace(
        'kind = "lqr"', 'kind = "mpc-osqp"\n\n[[controllers]]\nname = "plain LQR"\nkind = "lqr"')
    text += '\n[sweep]\nkind = "grid"\n\n[sweep.parameters]\n"controller.params.horizon" = [5, 10]\n"constraints.force" = [10.0, 20.0]\n'
    f = tmp_path / "grid.toml"
    f.write_text(text)
    cfg = load_experiment(f, root=REPO)
    runs = expand_runs(cfg)
    mpc = [r for r in runs if r["controller"]["kind"] == "mpc-osqp"]
    assert [(r["controller"]["params"]["horizon"], r["constraints"]["force"]) for r in mpc] == [
        (5, 10.0), (5, 20.0), (10, 10.0), (10, 20.0)]
    assert isinstance(mpc[0]["controller"]["params"]["horizon"], int)
    lqr = [r for r in runs if r["controller"]["kind"] == "lqr"]   # no horizon: runs unchanged
    assert [r["constraints"]["force"] for r in lqr] == [10.0, 20.0, 10.0, 20.0]
    assert all("horizon" not in r["controller"]["params"] for r in lqr)
    bad = tmp_path / "bad_grid.toml"
    bad.write_text(text.replace("controller.params.horizon", "controller.params.horizn"))
    with pytest.raises(ConfigError, match=r"sweep\.parameters\.'controller\.params\.horizn': is not a numeric key path"):
        load_experiment(bad, root=REPO)


def test_rod_fmu_with_other_names(rod_fmu, tmp_path):
    text = f'''name = "rod"
duration = 1.0
control_period = 0.02
[plant]
fmu = "{rod_fmu}"
states = ["s", "s_dot", "phi", "phi_dot"]
input = "u"
[plant.parameters]
rod_mass = 0.2
[[controllers]]
name = "LQR"
kind = "lqr"
[[scenarios]]
name = "tilt"
x0 = {{ phi = 0.05 }}
'''
    f = tmp_path / "rod.toml"
    f.write_text(text)
    cfg = load_experiment(f)
    assert cfg.design.model == "fmu"           # no CasADi twin for a foreign FMU
    assert cfg.plant.disturbance_inputs == ("u_dist",)
    assert dict(cfg.plant.safe_set) == {"phi": pytest.approx(1.5707963267948966)}
    bad = tmp_path / "rod_bad.toml"
    bad.write_text(text.replace("rod_mass", "m"))
    with pytest.raises(ConfigError, match=r"plant\.parameters\.m: 'm' is not a parameter of RodCart"):
        load_experiment(bad)


def test_cli_validate_and_list(capsys):
    from experiments.cli import main

    assert main(["validate", str(HERE / "good_minimal.toml")]) == 0
    assert "ok:" in capsys.readouterr().out
    assert main(["validate", str(HERE / "good_minimal.toml"), str(BAD / "unknown_kind.toml")]) == 1
    assert "controllers[0].kind: unknown value 'lqr2'" in capsys.readouterr().err
    assert main(["list"]) == 0
    listed = capsys.readouterr().out
    assert all(p.name in listed for p in SHIPPED) and "monte_carlo_large" in listed


def test_policy_names_match_the_master_loop():
    from cosim.master import CONTROLLER_ERROR_POLICIES
    from designs.mpc_osqp import FAILURE_POLICIES
    from experiments import config, registry

    assert config.CONTROLLER_ERROR_POLICIES == CONTROLLER_ERROR_POLICIES
    assert set(registry.FAILURE_POLICIES) == set(FAILURE_POLICIES)
