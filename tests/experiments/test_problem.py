"""The problem of a run (``plants.problem.Problem``), built once from the resolved run: the
operating point resolved after parsing (the trim), the cart-pole layout decided by one
predicate, an explicitly empty safe set, and the rotary pendulum whose position is an angle in
rad and whose input is a voltage (tests/fixtures/rotary_pendulum, FMI 3.0)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from cosim.trajectory import Trajectory
from experiments.checks import ConfigError
from experiments.config import expand_runs, experiment_problem, load_experiment, parse_experiment
from experiments.resolve import TRIM_TOLERANCE, resolve_operating_point
from plants.interface import cartpole_interface, cartpole_layout

REPO = Path(__file__).resolve().parents[2]
ROTARY_FILE = REPO / "tests" / "fixtures" / "experiments" / "rotary_pendulum.toml"

VDP_AT = """
name = "vdp_at"
duration = 1.0
control_period = 0.01

[plant]
fmu = "{fmu}"
states = ["x1", "x2"]

[plant.operating_point]
x1 = {x1}

[[controllers]]
name = "open loop"
kind = "open-loop"

[[scenarios]]
name = "at the point"
x0 = {{}}
"""


def test_a_nan_trim_residual_is_no_equilibrium(vanderpol_fmu, tmp_path):
    """Van der Pol at x1 = 1e200: mu (1 − x1²) x2 = −inf · 0 is NaN, so max |der| is NaN, which is
    not ≤ TRIM_TOLERANCE: the point is rejected (a residual compared with > would accept it)."""
    path = tmp_path / "vdp.toml"
    path.write_text(VDP_AT.format(fmu=vanderpol_fmu, x1="1e200"))
    with pytest.raises(ConfigError) as info:
        load_experiment(path)
    assert (f"{path}: plant.operating_point: is not an equilibrium: max |der| = nan (der(x2)) (the plant has "
            f"no input); allowed: values of plant.states where f(x_op, u_op) = 0 within {TRIM_TOLERANCE:g}"
            ) == str(info.value)
    path.write_text(VDP_AT.format(fmu=vanderpol_fmu, x1="0.0"))        # the origin is an equilibrium
    assert load_experiment(path).plant.trim_residual == 0.0


def test_the_trim_is_resolved_after_parsing(motor_fmu):
    """Parsing evaluates no FMU equation: the operating input is the trim's only after the
    resolve step (the motor cart-pole upright needs u_op = 0 V; its residual is then ~0)."""
    import tomllib

    text = (REPO / "tests" / "fixtures" / "experiments" / "motor_cartpole.toml").read_text()
    parsed = parse_experiment(tomllib.loads(text), "motor.toml", REPO)
    assert parsed.plant.trim_residual is None and parsed.plant.u_op == (0.0,)
    resolved = resolve_operating_point(parsed)
    assert resolved.plant.trim_residual is not None and resolved.plant.trim_residual <= TRIM_TOLERANCE
    assert expand_runs(resolved)[0]["plant"]["trim_residual"] == resolved.plant.trim_residual


SUBSET = """
name = "subset"
duration = 0.5
control_period = 0.02

[plant]
fmu = "{fmu}"
states = ["prismatic.s", "prismatic.v", "revolute.phi", "revolute.w", "motor.i"]
input = "u"
{op}

[constraints]
force = 12.0

[[controllers]]
name = "PID"
kind = "pid"

[[scenarios]]
name = "at rest"
x0 = {{}}
"""


def test_the_cartpole_layout_needs_its_operating_point_at_zero(rod_fmu, tmp_path):
    """One predicate (plants.interface.cartpole_layout): four states with the position at 0, the
    angle at 2 *and* the operating point at zero. The rod-on-cart has that layout; upright at
    phi = pi it does not: the cascade PID is refused and the default cost is not the cart-pole's."""
    iface = cartpole_interface()
    assert cartpole_layout(iface.states, "x", "theta", (0.0,) * 4)
    assert not cartpole_layout(iface.states, "x", "theta", (0.0, 0.0, np.pi, 0.0))
    assert not cartpole_layout(iface.states, "theta", "x", (0.0,) * 4)
    text = SUBSET.replace('states = ["prismatic.s", "prismatic.v", "revolute.phi", "revolute.w", "motor.i"]\n'
                          'input = "u"', 'states = ["s", "s_dot", "phi", "phi_dot"]\ninput = "u"')
    at_zero = tmp_path / "rod0.toml"
    at_zero.write_text(text.format(fmu=rod_fmu, op=""))
    config = load_experiment(at_zero)                       # the PID is accepted at phi = 0
    np.testing.assert_array_equal(np.diag(np.asarray(config.cost.Q)), [4.0, 0.25, 100.0, 1.0])
    at_pi = tmp_path / "rod_pi.toml"
    at_pi.write_text(text.format(fmu=rod_fmu, op="[plant.operating_point]\nphi = 3.141592653589793"))
    with pytest.raises(ConfigError, match=r"controllers\[0\].kind: is written for the cart-pole's layout only"):
        load_experiment(at_pi)
    no_pid = tmp_path / "rod_pi_lqr.toml"
    no_pid.write_text(at_pi.read_text().replace('kind = "pid"', 'kind = "lqr"'))
    np.testing.assert_array_equal(np.asarray(load_experiment(no_pid).cost.Q), np.eye(4))   # Q = I


def test_an_empty_safe_set_disables_it(cartpole_fmu, run_files, tmp_path):
    """Without [plant.safe_set] the angle role gets |theta| < pi/2; an explicitly empty table means
    none: the open-loop pole falls through pi/2 and the run still completes."""
    body = """
[[controllers]]
name = "open loop"
kind = "open-loop"

[[scenarios]]
name = "tilt"
x0 = { theta = 0.3 }
"""
    head = f'name = "{{name}}"\nduration = 2.0\ncontrol_period = 0.02\n\n[plant]\nfmu = "{cartpole_fmu}"\n' \
           'states = ["x", "v", "theta", "omega"]\ninput = "F"\n'
    default, empty = tmp_path / "default.toml", tmp_path / "empty.toml"
    default.write_text(head.format(name="default") + body)
    empty.write_text(head.format(name="empty") + "\n[plant.safe_set]\n" + body)
    assert load_experiment(default).plant.safe_set == {"theta": np.pi / 2}
    assert dict(load_experiment(empty).plant.safe_set) == {}
    run_files([default, empty], tmp_path / "out")
    rows = {p: next(csv.DictReader((tmp_path / "out" / p / "metrics.csv").read_text().splitlines()))
            for p in ("default", "empty")}
    assert rows["default"]["success"] == "false" and rows["default"]["failure_reason"].startswith("safe_set:")
    assert rows["empty"]["success"] == "true"
    traj = Trajectory.load(tmp_path / "out" / "empty" / "runs" / rows["empty"]["key"] / "trajectory")
    assert np.max(np.abs(traj.state("theta"))) > np.pi / 2 and traj.meta["safe_set"] == {}


ROTARY_FEEDBACK = ("LQR", "pole placement", "LQI", "LQG on the encoders", "MPC (OSQP)", "MPC (active set)",
                   "NMPC (CasADi, FMU import)")


@pytest.fixture(scope="module")
def rotary_results(rotary_fmu, run_files, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rotary")
    run_files([ROTARY_FILE], out, jobs=2)
    return out / "rotary_pendulum"


def test_the_rotary_pendulum_is_described_in_its_own_names_and_units(rotary_fmu):
    problem = experiment_problem(load_experiment(ROTARY_FILE))
    assert problem.plant.position == "arm.phi" and problem.unit("arm.phi") == "rad"
    assert problem.input_unit == "V" and problem.plant.op("pendulum.alpha") == np.pi
    assert problem.plant.deviation_label("pendulum.alpha") == "pendulum.alpha − π [rad]"


def test_every_kind_balances_the_rotary_pendulum(rotary_results):
    rows = {(r["controller"], r["scenario"]): r for r in csv.DictReader(
        (rotary_results / "metrics.csv").read_text().splitlines())}
    for name in ROTARY_FEEDBACK:
        for scenario in ("tilt 0.1 rad", "arm setpoint 0.5 rad"):
            r = rows[(name, scenario)]
            assert r["success"] == "true", (name, scenario, r["failure_reason"])
            assert float(r["u_peak"]) <= 10.0 + 1e-9 and float(r["solver_failures"]) == 0.0, name
            traj = Trajectory.load(rotary_results / "runs" / r["key"] / "trajectory")
            alpha = traj.state("pendulum.alpha")
            assert np.max(np.abs(alpha[-20:] - np.pi)) < 5e-3, (name, scenario)     # balanced upright
        setpoint = Trajectory.load(rotary_results / "runs" / rows[(name, "arm setpoint 0.5 rad")]["key"] / "trajectory")
        assert abs(setpoint.state("arm.phi")[-1] - 0.5) < 0.02, name          # the arm angle followed 0.5 rad
    assert rows[("open loop", "tilt 0.1 rad")]["failure_reason"].startswith("safe_set: pendulum.alpha")
    assert rows[("LQR", "tilt 0.1 rad")]["position"] == "arm.phi [rad]"
    assert rows[("LQR", "tilt 0.1 rad")]["angle"] == "pendulum.alpha − π [rad]"
    defs = json.loads((rotary_results / "definitions.json").read_text())
    units = {k: v["unit"] for k, v in defs.items()}
    assert (units["u_peak"], units["effort_u2"], units["effort_abs"]) == ("V", "V²·s", "V·s")
    assert (units["overshoot_x"], units["viol_track_max"], units["viol_track_integral"]) == ("rad", "rad", "rad·s")
    assert not any(u in ("m", "N") or u.startswith(("m·", "N·", "N²")) for u in units.values()), units


def test_the_rotary_pendulums_report_speaks_rad_and_volt(rotary_results, tmp_path):
    """The report of the rotary pendulum: axes, hovers, bounds and metric headers in the FMU's
    units (the arm angle in rad, the voltage in V), never a cart-pole unit ([m], [N])."""
    import re

    from reports.build import build_reports

    build_reports([rotary_results.parent], tmp_path / "reports")
    page = (tmp_path / "reports" / "rotary_pendulum.html").read_text(encoding="utf-8")
    # the page without the inline plotly.js library (its own code has "[m]" in it): text and figure data
    scripts = [(m.start(), m.end()) for m in re.finditer(r"<script\b[^>]*>.*?</script>", page, flags=re.S)]
    start, end = max(scripts, key=lambda se: se[1] - se[0])
    html = page[:start] + page[end:]
    assert end - start > 1_000_000 and len(scripts) > 2
    assert "position arm.phi [rad]" in html and "input motor.u [V]" in html
    assert "angle pendulum.alpha − π [rad]" in html
    assert "|motor.u| ≤ 10 V" in html and "|arm.phi − op| ≤ 1 rad" in html
    assert "V²·s" in html
    for unit in ("[m]", "[N]", "N²·s", " m (setpoint)", "(N)"):
        assert unit not in html, unit
    assert not re.search(r"\bcart x\b|\bforce F\b|\bpole θ\b", html)
