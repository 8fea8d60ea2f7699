"""The exported controllers compute what their Python twins compute, in our master and in two
engines we did not write (OSP libcosim, fmpy's SSP runner).

* our master, plant FMU + controller FMU == plant FMU + Python controller: 1e-12 (states and
  force) for the linear kinds, 1e-6 N for the MPC, on the seed case and on the constrained
  large tilt (force saturation, soft track and angle bounds active), with the scenarios' own
  measurement noise, in both couplings; the MPC FMU also equals an independent exact solve
  (Clarabel, 1e-12) of the design's QP;
* libcosim with the two FMUs connected by ``connect_real_variables``, libcosim loading the
  exported .ssp and fmpy's SSP runner == our master in ``coupling = "jacobi"``: 1e-9 in every
  state (no noise: the engines have no signal sources).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import clarabel
import numpy as np
import pytest
import scipy.sparse as sp

from cosim.protocol import STATUS_OK, ControlStep, StatelessObserveMixin
from designs.mpc import build_qp
from experiments.export.compare import closed_loop, fmu_controller, setup

LINEAR = ["LQR", "pole placement", "LQI", "LQG", "PID"]
STATES = ["x", "v", "theta", "omega"]


class ExactMPC(StatelessObserveMixin):
    """The MPC of :mod:`designs.mpc` (its scaled QP, :func:`designs.mpc.build_qp`) solved to 1e-12
    by Clarabel at every sample, written here independently of the designs' controllers."""

    def __init__(self, design, reference=None):
        self.d, self.reference = design, reference
        self.qp = build_qp(design)
        assert design.du_max is None  # the scenarios used here have no rate bound
        L = self.qp.layout
        l, u = np.clip(self.qp.l, -1e30, 1e30), np.clip(self.qp.u, -1e30, 1e30)
        self.l, self.u = l, u
        self.eq = l == u
        self.up = ~self.eq & (u < 1e30)
        self.lo = ~self.eq & (l > -1e30)
        A = self.qp.A.tocsr()
        self.A = sp.vstack([A[self.eq], A[self.up], -A[self.lo]], format="csc")
        self.cones = [clarabel.ZeroConeT(int(self.eq.sum())),
                      clarabel.NonnegativeConeT(int(self.up.sum() + self.lo.sum()))]
        self.settings = clarabel.DefaultSettings()
        self.settings.verbose = False
        for k in ("tol_gap_abs", "tol_gap_rel", "tol_feas", "tol_ktratio"):
            setattr(self.settings, k, 1e-12)
        self.rows_x0, self.z_u0, self.L = L.row_initial(), L.u(0), L

    def reset(self):
        pass

    def step(self, t, y):
        d = self.d
        x0 = (np.asarray(y, float) - d.model.x_op) / d.x_scale  # the QP's state is the deviation
        l, u = self.l.copy(), self.u.copy()
        l[self.rows_x0] = u[self.rows_x0] = x0
        r = 0.0 if self.reference is None else self.reference(t) - d.model.x_op[d.position_index]
        q = self.qp.q0 + self.qp.q_ref.sum(axis=1) * r
        b = np.concatenate([u[self.eq], u[self.up], -l[self.lo]])
        sol = clarabel.DefaultSolver(sp.triu(self.qp.P, format="csc"), q, self.A, b, self.cones,
                                     self.settings).solve()
        assert str(sol.status) == "Solved", sol.status
        force = d.model.u_op + np.asarray(sol.x)[self.z_u0] * d.u_scale
        return ControlStep(u=np.clip(force, d.u_min, d.u_max), status=STATUS_OK)


@pytest.mark.parametrize("coupling", ["controller-first", "jacobi"])
@pytest.mark.parametrize("experiment", ["seed_case", "large_tilt"])
def test_linear_fmus_equal_their_python_twins_in_our_master(exported, entries, experiment, coupling):
    config = exported[experiment][0]
    for name in LINEAR:
        s = setup(config, name)
        python = closed_loop(s, coupling=coupling)
        for fmi3 in (False, True):
            fmu = closed_loop(s, fmu_controller(s, entries(experiment)[name], fmi3=fmi3), coupling=coupling)
            assert python.success and fmu.success, (name, python.failure_reason, fmu.failure_reason)
            np.testing.assert_allclose(fmu.x, python.x, rtol=0, atol=1e-12, err_msg=name)
            np.testing.assert_allclose(fmu.u, python.u, rtol=0, atol=1e-12, err_msg=name)
        if experiment == "large_tilt" and name != "pole placement":
            assert np.abs(python.u).max() == config.constraints.force  # the saturation acts


@pytest.mark.parametrize("experiment", ["seed_case", "large_tilt"])
def test_mpc_fmus_equal_the_python_mpcs_in_our_master(exported, entries, experiment):
    config = exported[experiment][0]
    mpcs = [c.name for c in config.controllers if c.kind in ("mpc-osqp", "mpc-active-set")]
    assert len(mpcs) == 2
    for name in mpcs:
        s = setup(config, name)
        python = closed_loop(s)
        for fmi3 in (False, True):
            fmu = closed_loop(s, fmu_controller(s, entries(experiment)[name], fmi3=fmi3))
            assert python.success and fmu.success, name
            np.testing.assert_allclose(fmu.u, python.u, rtol=0, atol=1e-6, err_msg=name)


def test_mpc_fmu_equals_the_exactly_solved_mpc_under_active_constraints(exported, entries):
    config = exported["large_tilt"][0]
    s = setup(config, "MPC (OSQP)")
    exact = closed_loop(s, ExactMPC(s.built.controller.design, s.context.reference))
    fmu = closed_loop(s, fmu_controller(s, entries("large_tilt")["MPC (OSQP)"]))
    assert exact.success and fmu.success
    np.testing.assert_allclose(fmu.u, exact.u, rtol=0, atol=1e-6)
    assert np.abs(exact.u).max() > config.constraints.force - 1e-9  # the force bound is active


def _engines(specs, tmp_path) -> list[np.ndarray]:
    """Runs the specs in a subprocess (libcosimpy crashes on FMI 3 and writes to stdout)."""
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(specs))
    out = tmp_path / "out.npz"
    result = subprocess.run([sys.executable, "-m", "experiments.export.engines", str(spec), str(out)],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    data = np.load(out)
    return [data[f"arr_{i}"] for i in range(len(specs))]


@pytest.mark.parametrize("experiment", ["seed_case", "large_tilt"])
def test_libcosim_and_fmpy_ssp_equal_our_master_in_jacobi_coupling(exported, entries, experiment, tmp_path):
    config, manifest = exported[experiment]
    specs, expected = [], []
    for name, e in entries(experiment).items():
        s = setup(config, name)
        ours = closed_loop(s, fmu_controller(s, e), coupling="jacobi", noise=False)
        assert ours.success
        if name in LINEAR:  # the Python twin in the same coupling gives the same loop
            np.testing.assert_allclose(closed_loop(s, coupling="jacobi", noise=False).x, ours.x, rtol=0, atol=1e-12)
        x0 = dict(zip(STATES, s.x0))
        plant_values = {**s.run["plant"]["parameters"], **{f"{k}0": v for k, v in x0.items()}}
        common = {"states": STATES, "step": config.comm_step, "duration": config.duration}
        specs.append({"engine": "pair", "args": {
            **common, "plant_fmu": manifest["plant_fmu"], "controller_fmu": e["fmu"], "control_input": "F",
            "output": "F", "measured": e["inputs"][:-1], "plant_values": plant_values,
            "controller_values": {n: x0[n] for n in e["inputs"][:-1]}}})
        ssp = e["ssp"][config.scenarios[0].name]
        specs.append({"engine": "libcosim-ssp", "args": {**common, "ssp": ssp}})
        specs.append({"engine": "fmpy-ssp", "args": {**common, "ssp": ssp}})
        expected += [(name, ours.x[1:])] * 3
    results = _engines(specs, tmp_path)
    for (name, x), got, spec in zip(expected, results, specs):
        assert got.shape == x.shape, (name, spec["engine"])
        np.testing.assert_allclose(got, x, rtol=0, atol=1e-9, err_msg=f"{name} in {spec['engine']}")


def test_mpc_fmu_with_a_rate_bound_equals_the_python_mpc(tmp_path, cartpole_fmu):
    """The rate rows of the condensed QP (off before the first move, then bound to the last
    command): the large tilt with an actuator rate limit, which the MPC takes as its bound;
    the applied force agrees to 1e-6 N."""
    from experiments.config import load_experiment
    from experiments.export import export_experiment

    repo = Path(__file__).resolve().parents[2]
    text = (repo / "experiments" / "large_tilt.toml").read_text()
    head, scenarios = text[:text.index("[[controllers]]")], text[text.index("[[scenarios]]"):]
    head = head.replace('name = "large_tilt"', 'name = "rate_tilt"').replace("angle = 0.5\n", "angle = 0.5\nrate = 300.0\n")
    source = tmp_path / "rate_tilt.toml"
    source.write_text(head.replace('"build/fmus/CartPole.fmu"', f'"{cartpole_fmu}"')
                      + '[[controllers]]\nname = "MPC"\nkind = "mpc-active-set"\nhorizon = 40\n\n' + scenarios)
    config = load_experiment(source, root=repo)
    manifest = export_experiment(config, tmp_path / "out")
    entry = manifest["controllers"][0]
    s = setup(config, "MPC")
    d = s.built.controller.design
    assert d.du_max == pytest.approx(300.0 * config.control_period)
    python = closed_loop(s)
    fmu = closed_loop(s, fmu_controller(s, entry))
    assert python.success and fmu.success
    np.testing.assert_allclose(fmu.u, python.u, rtol=0, atol=1e-6)
    # the FMU bounds its command's change from its own last command (the Python controller from
    # the applied force the master reports, so their commands differ at the first move, which
    # the actuator's rate limit then clips to the same force)
    steps = np.abs(np.diff(fmu.u_cmd[::round(config.control_period / config.comm_step), 0]))
    assert d.du_max - 1e-6 < steps.max() < d.du_max + 1e-6  # the rate bound is active, and holds
