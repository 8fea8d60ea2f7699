"""The stability margins as columns of metrics.csv from small real batches: the values of the
sampled loop with the experiment's computation delay (checked against python-control on the
loop written here from the recorded gain), the MPCs' unconstrained law, the undefined reasons
(the nonlinear MPC, a loop the delay makes unstable), a ``[requirements]`` bound on
``delay_margin_s``, and the report's Nyquist plots."""

from __future__ import annotations

import csv
import json
import math

import control
import lxml.html
import numpy as np
import pytest

from designs import discretize, linearize
from experiments.margins import LOOP_UNSTABLE, MARGIN_COLUMNS, NO_LINEAR_LAW, NO_LINEAR_LAW_KINDS, RUN_FAILED
from experiments.metrics import RUN_FAILED as METRICS_RUN_FAILED
from experiments.registry import KINDS
from plants import cartpole_model

PERIOD = 0.02
BODY = '''[cost]
Q = [4.0, 0.25, 100.0, 1.0]
R = 0.0025

[requirements]
delay_margin_s = { min = 0.02 }
objective = "effort_u2"

[[controllers]]
name = "LQR"
kind = "lqr"
[[controllers]]
name = "LQG"
kind = "lqg"
measured = ["x", "theta"]
measurement_std = { x = 0.002, theta = 0.002 }
[[controllers]]
name = "MPC"
kind = "mpc-osqp"
horizon = 10
[[controllers]]
name = "NMPC"
kind = "nmpc-casadi"
horizon = 5

[[scenarios]]
name = "tilt"
x0 = { theta = 0.02 }
'''


@pytest.fixture(scope="module")
def batch(tmp_path_factory, cartpole_fmu, experiment_file, run_files):
    """Three experiments alike but for the computation delay: 0, 1 and 2 samples."""
    d = tmp_path_factory.mktemp("margins")
    files = []
    for delay in (0, 1, 2):
        path = experiment_file(d, f"delay{delay}", cartpole_fmu, BODY, duration=0.3)
        path.write_text(f"delay_periods = {delay}\n" + path.read_text())
        files.append(path)
    run_files(files, d / "out", jobs=2)
    return d / "out"


def _rows(batch, name: str) -> dict[str, dict]:
    return {r["controller"]: r for r in csv.DictReader((batch / name / "metrics.csv").open())}


def _manifest(batch, name: str) -> dict:
    return json.loads((batch / name / "manifest.json").read_text())


def _lqr_loop_by_python_control(K, delay: int):
    """L(z) = z^{−d} K (zI − Ad)⁻¹ Bd of the recorded LQR gain, written with python-control."""
    lin_d = discretize(linearize(cartpole_model()), PERIOD)
    L = control.ss(lin_d.A, lin_d.B, np.asarray(K, dtype=float), 0, PERIOD)
    for _ in range(delay):
        L = control.series(L, control.tf([1], [1, 0], PERIOD))
    return L


@pytest.mark.parametrize("delay", [0, 1])
def test_lqr_columns_are_the_sampled_loops_margins_with_its_delay(batch, delay):
    """metrics.csv of the LQR: python-control's lower gain margin, phase margin, its PM/ω_c and
    disk margin of z^{−d} K (zI − Ad)⁻¹ Bd; the MPC's unconstrained law is the same gain."""
    name = f"delay{delay}"
    rows = _rows(batch, name)
    header = next(csv.reader((batch / name / "metrics.csv").open()))
    assert header[header.index("cost_J") + 1: header.index("cost_J") + 6] == list(MARGIN_COLUMNS)
    K = _manifest(batch, name)["designs"]["LQR"]["gains"]["K"]
    L = _lqr_loop_by_python_control(K, delay)
    _, pm, _, _, wgc, _ = control.stability_margins(L)
    gms = control.stability_margins(L, returnall=True)[0]       # the gains at every phase crossover
    dm, _, _ = control.disk_margins(L, np.geomspace(1e-3, math.pi / PERIOD, 4000))
    r = rows["LQR"]
    assert min(abs(float(r["gain_margin_low"]) / g - 1) for g in gms) < 1e-6
    assert float(r["phase_margin_deg"]) == pytest.approx(pm, rel=1e-6)
    assert float(r["delay_margin_s"]) == pytest.approx(math.radians(pm) / wgc, rel=1e-6)
    assert float(r["disk_margin"]) == pytest.approx(float(dm), rel=1e-3)
    assert 1.0 < float(r["gain_margin_high"]) < 3.0
    for c in MARGIN_COLUMNS:
        assert float(rows["MPC"][c]) == pytest.approx(float(r[c]), rel=1e-12), c


def test_one_sample_of_delay_takes_one_period_from_the_delay_margin(batch):
    lqr0, lqr1 = _rows(batch, "delay0")["LQR"], _rows(batch, "delay1")["LQR"]
    assert float(lqr0["delay_margin_s"]) == pytest.approx(0.0264, abs=1e-4)
    assert float(lqr1["delay_margin_s"]) == pytest.approx(float(lqr0["delay_margin_s"]) - PERIOD, abs=1e-9)
    # the LQG's filter is told the delayed input, so its loop is not z⁻¹ times the undelayed
    # one: it loses less than a period (designs/analysis.py), but it loses
    lqg0, lqg1 = _rows(batch, "delay0")["LQG"], _rows(batch, "delay1")["LQG"]
    assert float(lqg0["delay_margin_s"]) - PERIOD < float(lqg1["delay_margin_s"]) < float(lqg0["delay_margin_s"])
    assert float(lqg0["phase_margin_deg"]) < float(lqr0["phase_margin_deg"])     # the filter in the loop


def test_undefined_margins_have_their_reason(batch):
    """The nonlinear MPC has no linear law; two samples of delay exceed the LQR's 0.026 s delay
    margin, so its sampled loop is unstable and has no margins (the design records why)."""
    rows = _rows(batch, "delay0")
    runs = {r["controller"]: r for r in _manifest(batch, "delay0")["runs"]}
    for c in MARGIN_COLUMNS:
        assert math.isnan(float(rows["NMPC"][c])) and runs["NMPC"]["undefined"][c] == NO_LINEAR_LAW
        assert c not in runs["LQR"]["undefined"]
    unstable = _manifest(batch, "delay2")
    lqr = {r["controller"]: r for r in unstable["runs"]}["LQR"]
    assert {c: lqr["undefined"][c] for c in MARGIN_COLUMNS} == dict.fromkeys(MARGIN_COLUMNS, LOOP_UNSTABLE)
    assert "unstable" in unstable["designs"]["LQR"]["margins"]["sampled"]["error"]
    assert unstable["designs"]["LQR"]["nyquist"] is None
    defs = json.loads((batch / "delay0" / "definitions.json").read_text())
    assert defs["delay_margin_s"]["unit"] == "s" and defs["delay_margin_s"]["better"] == "higher"


def test_the_kinds_without_a_linear_law_are_the_registrys():
    assert set(NO_LINEAR_LAW_KINDS) == {k for k, kind in KINDS.items() if not kind.linear_law}
    assert RUN_FAILED == METRICS_RUN_FAILED


def test_a_delay_margin_requirement(batch):
    """``delay_margin_s = { min = 0.02 }``: the LQR (0.026 s) meets it without delay, not with
    one sample (0.006 s); the NMPC's margin cannot be evaluated (no linear law)."""
    def check(name, controller):
        scenario = json.loads((batch / name / "verdicts.json").read_text())["scenarios"][0]
        entry = next(e for e in scenario["controllers"] if e["controller"] == controller)
        return entry["requirements"]["delay_margin_s"], entry["verdict"]

    req, verdict = check("delay0", "LQR")
    assert req["pass"] == 1 and verdict == "pass"
    req, verdict = check("delay1", "LQR")
    assert req["fail"] == 1 and verdict == "fail" and req["worst"] == pytest.approx(0.0064, abs=1e-4)
    req, verdict = check("delay0", "NMPC")
    assert req["undefined"] == 1 and req["undefined_reasons"] == {NO_LINEAR_LAW: 1} and verdict == "fail"


def test_the_report_draws_a_nyquist_plot_per_linear_design(batch, tmp_path):
    """Each design card with a recorded loop holds its Nyquist plot: the curve recorded in the
    manifest and its exclusion disk, which holds −1; none for the NMPC."""
    from reports import build_reports

    build_reports([batch / "delay0"], tmp_path)
    doc = lxml.html.parse(str(tmp_path / "delay0.html")).getroot()
    specs = {s.get("data-figure"): json.loads(s.text) for s in doc.xpath("//script[@data-figure]")}
    manifest = _manifest(batch, "delay0")
    for card in doc.xpath('//div[contains(@class, "design")][@data-design]'):
        name = card.get("data-design")
        divs = card.xpath('.//div[contains(@class, "nyquist")]')
        if name == "NMPC":
            assert not divs
            continue
        assert len(divs) == 1, name
        fig = specs[divs[0].get("id")]
        recorded = manifest["designs"][name]["nyquist"]
        disk = fig["layout"]["shapes"][0]
        c, r = recorded["disk"]["center"], recorded["disk"]["radius"]
        assert (disk["x0"], disk["x1"]) == pytest.approx((c - r, c + r)) and c - r < -1 < c + r
        assert len(recorded["re"]) == len(recorded["im"]) == len(recorded["w_rad_s"]) > 100
        assert fig["layout"]["title"]["text"].startswith(f"Nyquist, {name}")
