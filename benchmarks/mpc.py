"""Per-step wall time and accuracy of the MPC implementations on one closed-loop problem.

Problem: the cart-pole linearized upright and discretized (ZOH) with dt = 0.02 s, N = 50,
Q = diag(4, 0.25, 100, 1), R = 1/400, |F| ≤ 5 N hard, |x| ≤ 1 m and |θ| ≤ 0.5 rad soft,
250 steps from θ = 0.2 rad at rest.

Method: the reference closed loop is run once — Clarabel at tight tolerance on the cvxpy
formulation, its first move applied to the CasADi twin integrated by RK4 (4 steps per
sample). Its states are recorded, and every method is then stepped through that SAME state
sequence in order (so each warm-starts from its own previous solution, as it would in a loop)
and timed per call with ``time.perf_counter``; the sequence is run ``PASSES`` times from a
fresh controller and the per-step minimum is kept (same work, less preemption noise). Its move is compared with the Clarabel move at
the same state: ``max_dev_N`` = max_k |u_method − u_Clarabel| [N]. ``nmpc-casadi`` (N = 40) is
compared with Clarabel on the linear MPC with N = 40 at the same states; its deviation is the
model difference (nonlinear vs linear), not a solver error.

Output: ``<out_dir>/mpc.json`` (list of {method, horizon, median_us, p95_us, max_dev_N, ...}),
``<out_dir>/mpc_variants.json`` (mpc-osqp with other OSQP settings, the textbook loop at our
tolerance, and the NMPC solver survey that picks its default) and printed tables.
"""

from __future__ import annotations

import json
import os
import platform
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import casadi as ca
import numpy as np
import osqp
import scipy.sparse as sp

from cosim.protocol import STATUS_OK, STATUS_OK_RETRY
from designs.linear_model import discretize
from designs.linearize import linearize
from designs.mpc import MPCDesign, mpc_design
from designs.mpc_cvxpy import CvxpyMPC, cvxpy_solve
from designs.mpc_active_set import ActiveSetMPC
from designs.mpc_osqp import OsqpMPC
from designs.nmpc_casadi import DEFAULT_SOLVER, NonlinearMPC
from plants.casadi_model import NonlinearModel, cartpole_model, rk4


@dataclass(frozen=True)
class BenchProblem:
    """The closed-loop problem shared by all methods (units: s, m, rad, N)."""

    dt: float = 0.02
    horizon: int = 50
    nmpc_horizon: int = 40
    steps: int = 250
    theta0: float = 0.2
    u_max: float = 5.0
    x_max: float = 1.0
    theta_max: float = 0.5
    Q: tuple[float, ...] = (4.0, 0.25, 100.0, 1.0)
    R: float = 1.0 / 400.0
    plant_substeps: int = 4

    def design(self, model: NonlinearModel, horizon: int) -> MPCDesign:
        md = discretize(linearize(model), self.dt)
        return mpc_design(md, horizon, np.diag(self.Q), self.R, self.u_max,
                          bounds=self.bounds)

    @property
    def bounds(self) -> tuple:
        """|x| ≤ x_max, |theta| ≤ theta_max, soft."""
        from plants.problem import symmetric_bounds

        return symmetric_bounds({"x": self.x_max, "theta": self.theta_max})


def plant_step_function(model: NonlinearModel, dt: float, substeps: int) -> ca.Function:
    """x⁺ = RK4 of the CasADi twin over dt with ``substeps`` steps, force F only."""
    x = ca.SX.sym("x", model.n_x)
    F = ca.SX.sym("F")
    u = ca.vertcat(F, ca.DM.zeros(model.n_u - 1))
    xk = rk4(model.f, x, u, model.params.as_vector(), dt, substeps)
    return ca.Function("plant_step", [x, F], [xk])


def reference_closed_loop(problem: BenchProblem, model: NonlinearModel) -> tuple[np.ndarray, np.ndarray]:
    """States visited (steps, n_x) and Clarabel moves (steps,) [N] of the reference loop."""
    design = problem.design(model, problem.horizon)
    ref = CvxpyMPC(design)
    step = plant_step_function(model, problem.dt, problem.plant_substeps)
    x = np.array([0.0, 0.0, problem.theta0, 0.0])
    X, U = [], []
    for _ in range(problem.steps):
        sol = ref.solve(x)
        if sol.status != "optimal":
            raise RuntimeError(f"reference Clarabel solve failed: {sol.status}")
        X.append(x.copy())
        U.append(sol.u[0])
        x = np.asarray(step(x, sol.u[0])).reshape(-1)
    return np.array(X), np.array(U)


def clarabel_moves(design: MPCDesign, X: np.ndarray) -> np.ndarray:
    """Clarabel (tight) first moves of ``design`` at each state of ``X`` [N]."""
    ref = CvxpyMPC(design)
    return np.array([ref.solve(x).u[0] for x in X])


class TextbookOsqpMPC:
    """OSQP's MPC example, the same problem: variables [x_0..x_N, u_0..u_{N−1}, slacks] in
    physical units, OSQP defaults except eps_abs = eps_rel = ``eps`` (1e-5), no problem scaling
    beyond OSQP's own, each step ``update(l=…, u=…)`` of the x0 rows, then ``solve()`` (OSQP's
    own warm start from the unshifted previous solution)."""

    def __init__(self, design: MPCDesign, eps: float = 1e-5) -> None:
        d = design
        N, nx, nu = d.horizon, d.n_x, d.n_u
        Ad, Bd = d.model.A, d.model.B
        ns = len(d.soft_index)
        self.N, self.nx, self.nu = N, nx, nu
        # cost ½zᵀPz: x'Qx + u'Ru + x_N'Sx_N + Σ ρ₁/b ε + ρ₂/b² ε² with ε = b σ [m, rad]
        b = d.soft_bound
        P = sp.block_diag([sp.kron(sp.eye(N), 2 * d.Q), 2 * d.S, sp.kron(sp.eye(N), 2 * d.R),
                           sp.kron(sp.eye(N), sp.diags(2 * d.slack_l2 / b**2))], format="csc")
        q = np.hstack([np.zeros((N + 1) * nx + N * nu), np.tile(d.slack_l1 / b, N)])
        Ax = sp.kron(sp.eye(N + 1), -sp.eye(nx)) + sp.kron(sp.eye(N + 1, k=-1), Ad)
        Bu = sp.kron(sp.vstack([sp.csc_matrix((1, N)), sp.eye(N)]), Bd)
        Aeq = sp.hstack([Ax, Bu, sp.csc_matrix(((N + 1) * nx, N * ns))])
        leq = np.zeros((N + 1) * nx)
        sel = sp.csc_matrix((np.ones(ns), (np.arange(ns), list(d.soft_index))), shape=(ns, nx))
        Sx = sp.hstack([sp.csc_matrix((N * ns, nx)), sp.kron(sp.eye(N), sel), sp.csc_matrix((N * ns, N * nu))])
        Es = sp.eye(N * ns)
        Aineq = sp.vstack([
            sp.hstack([sp.csc_matrix((N * nu, (N + 1) * nx)), sp.eye(N * nu), sp.csc_matrix((N * nu, N * ns))]),
            sp.hstack([Sx, -Es]), sp.hstack([Sx, Es]),
            sp.hstack([sp.csc_matrix((N * ns, (N + 1) * nx + N * nu)), Es]),
        ])
        lineq = np.hstack([np.full(N * nu, d.u_min), np.full(N * ns, -np.inf), np.tile(-b, N), np.zeros(N * ns)])
        uineq = np.hstack([np.full(N * nu, d.u_max), np.tile(b, N), np.full(N * ns, np.inf), np.full(N * ns, np.inf)])
        self.A = sp.vstack([Aeq, Aineq], format="csc")
        self.l = np.hstack([leq, lineq])
        self.u = np.hstack([leq, uineq])
        self.prob = osqp.OSQP()
        self.prob.setup(P, q, self.A, self.l, self.u, eps_abs=eps, eps_rel=eps, verbose=False)
        self.statuses: set[str] = set()

    def move(self, x0: np.ndarray) -> float:
        self.l[: self.nx] = -x0
        self.u[: self.nx] = -x0
        self.prob.update(l=self.l, u=self.u)
        res = self.prob.solve(raise_error=False)
        self.statuses.add(res.info.status)
        if res.info.status != "solved":
            return float("nan")
        return float(res.x[(self.N + 1) * self.nx])


def do_mpc_controller(design: MPCDesign):
    """do-mpc on the same discrete linear model, cost, force bounds and soft state bounds.

    do-mpc's soft constraints are its own form: expr − ε ≤ ub, ε ≥ 0, penalty ρ₁/b · ε, at
    stages 0..N−1 (ours: stages 1..N, plus ρ₂σ²). They are inactive on the bench trajectory,
    so the optimum is the same there. Solver: its default IPOPT, output suppressed.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import do_mpc
    d = design
    model = do_mpc.model.Model("discrete")
    x = model.set_variable("_x", "x", shape=(d.n_x, 1))
    u = model.set_variable("_u", "F", shape=(1, 1))
    model.set_rhs("x", ca.DM(d.model.A) @ x + ca.DM(d.model.B) @ u)
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = d.horizon
    mpc.settings.t_step = d.dt
    mpc.settings.store_full_solution = False
    mpc.settings.supress_ipopt_output()
    mpc.set_objective(lterm=ca.bilin(ca.DM(d.Q), x, x) + ca.DM(d.R)[0, 0] * u**2,
                      mterm=ca.bilin(ca.DM(d.S), x, x))
    mpc.set_rterm(F=0.0)
    mpc.bounds["lower", "_u", "F"] = d.u_min
    mpc.bounds["upper", "_u", "F"] = d.u_max
    for i, b in zip(d.soft_index, d.soft_bound):
        name = d.model.state_names[i]
        mpc.set_nl_cons(f"{name}_upper", x[i], ub=b, soft_constraint=True, penalty_term_cons=d.slack_l1 / b)
        mpc.set_nl_cons(f"{name}_lower", -x[i], ub=b, soft_constraint=True, penalty_term_cons=d.slack_l1 / b)
    with warnings.catch_warnings():   # do-mpc's own bound check calls numpy on casadi values
        warnings.simplefilter("ignore", FutureWarning)
        mpc.setup()
    return mpc


#: Timed passes over the state sequence per method; the per-step minimum over passes is kept,
#: which filters preemption on a shared machine without changing the work done per step.
PASSES = 3

#: The NMPC solvers of the survey. qrqp (active set) failed on 81 of 250 steps as SQP and
#: diverged as RTI, qpOASES took 20-30 ms per step; both stay selectable but are not surveyed.
SURVEY_SOLVERS = ("sqp-active-set", "ipopt", "fatrop", "sqp-osqp", "sqp-hpipm", "rti-osqp", "rti-hpipm")


def time_sequence(make: Callable[[], Callable[[int, np.ndarray], float]], X: np.ndarray,
                  passes: int = PASSES) -> tuple[np.ndarray, np.ndarray]:
    """For each pass, a fresh ``move = make()`` called as ``move(k, X[k])`` in order (so warm
    starts come from the method's own previous step). Returns the per-step minimum wall time
    over the passes [s] and the moves of the first pass [N]."""
    times = np.full(len(X), np.inf)
    moves = np.empty(len(X))
    for i in range(passes):
        move = make()
        for k, x in enumerate(X):
            t0 = time.perf_counter()
            u = move(k, x)
            dt = time.perf_counter() - t0
            times[k] = min(times[k], dt)
            if i == 0:
                moves[k] = u
    return times, moves


def _record(method: str, horizon: int, times: np.ndarray, moves: np.ndarray, ref: np.ndarray, **extra) -> dict:
    dev = np.abs(moves - ref)
    return {"method": method, "horizon": int(horizon),
            "median_us": float(np.median(times) * 1e6), "p95_us": float(np.percentile(times, 95) * 1e6),
            "max_dev_N": float(np.max(dev)) if np.all(np.isfinite(dev)) else float("inf"), **extra}


def _osqp_record(method: str, design: MPCDesign, X: np.ndarray, U_ref: np.ndarray, dt: float, **kwargs) -> dict:
    iters: list[int] = []
    used: list[str] = []

    def make():
        ctrl = OsqpMPC(design, on_failure="raise", **kwargs)
        ctrl.step(0.0, X[0])        # load code paths once, then start from reset
        ctrl.reset()
        iters.clear()
        used.clear()

        def move(k, x):
            s = ctrl.step(k * dt, x)
            iters.append(s.extras["iterations"])
            used.append(s.extras["solver"])
            return s.u[0]
        return move
    t, m = time_sequence(make, X)
    return _record(method, design.horizon, t, m, U_ref, iterations_median=float(np.median(iters)),
                   iterations_max=int(max(iters)), clarabel_retries=int(sum(u == "clarabel" for u in used)),
                   polished_steps=int(sum(u == "osqp+polish" for u in used)))


def _active_set_record(design: MPCDesign, X: np.ndarray, U_ref: np.ndarray, dt: float) -> dict:
    iters: list[int] = []
    used: list[str] = []

    def make():
        ctrl = ActiveSetMPC(design, on_failure="raise")
        ctrl.step(0.0, X[0])
        ctrl.reset()
        iters.clear()
        used.clear()

        def move(k, x):
            s = ctrl.step(k * dt, x)
            iters.append(s.extras["iterations"])
            used.append(s.extras["solver"])
            return s.u[0]
        return move
    t, m = time_sequence(make, X)
    return _record("mpc-active-set", design.horizon, t, m, U_ref, iterations_median=float(np.median(iters)),
                   iterations_max=int(max(iters)), clarabel_retries=int(sum(u == "clarabel" for u in used)))


def _nmpc_record(problem: BenchProblem, model: NonlinearModel, X: np.ndarray, U_ref40: np.ndarray, **kwargs) -> dict:
    dt = problem.dt
    nm = NonlinearMPC(model, dt, problem.nmpc_horizon, np.diag(problem.Q), problem.R, problem.u_max,
                      problem.bounds, on_failure="hold_last", **kwargs)
    statuses: list[str] = []
    its: list[int] = []
    used: list[str] = []

    def make():
        nm.step(0.0, X[0])
        nm.reset()
        for lst in (statuses, its, used):
            lst.clear()

        def move(k, x):
            s = nm.step(k * dt, x)
            statuses.append(s.status)
            its.append(s.extras["iterations"])
            used.append(s.extras["solver"])
            return s.u[0]
        return move
    t, m = time_sequence(make, X)
    late = slice(len(X) // 5, None)   # past the large-angle transient: linear ≈ nonlinear
    return _record("nmpc-casadi", problem.nmpc_horizon, t, m, U_ref40, solver=nm.solver_name,
                   retry_solver=nm.retry_solver,
                   max_dev_late_N=float(np.max(np.abs(m[late] - U_ref40[late]))),
                   failed_steps=int(sum(s not in (STATUS_OK, STATUS_OK_RETRY) for s in statuses)),
                   retried_steps=int(sum(u != nm.solver_name for u in used)),
                   iterations_median=float(np.median(its)))


def _textbook_make(design: MPCDesign, eps: float, statuses: set):
    def make():
        tb = TextbookOsqpMPC(design, eps=eps)
        tb.statuses = statuses
        return lambda k, x: tb.move(x)
    return make


def _do_mpc_make(design: MPCDesign, x0: np.ndarray):
    def make():
        mpc = do_mpc_controller(design)
        mpc.x0 = x0.reshape(-1, 1)
        mpc.set_initial_guess()
        return lambda k, x: float(np.asarray(mpc.make_step(x.reshape(-1, 1))).reshape(-1)[0])
    return make


def run(problem: BenchProblem = BenchProblem(), nmpc_solvers: tuple[str, ...] = SURVEY_SOLVERS) -> tuple[list[dict], dict]:
    """The records of ``mpc.json`` and the variants (OSQP settings, NMPC solvers)."""
    model = cartpole_model()
    dt = problem.dt
    X, U_ref = reference_closed_loop(problem, model)
    design = problem.design(model, problem.horizon)
    records: list[dict] = [_osqp_record("mpc-osqp", design, X, U_ref, dt),
                           _active_set_record(design, X, U_ref, dt)]

    statuses: set[str] = set()
    t, m = time_sequence(_textbook_make(design, 1e-5, statuses), X)
    records.append(_record("osqp-textbook", design.horizon, t, m, U_ref, statuses=sorted(statuses)))

    def make_param():
        prob = CvxpyMPC(design)
        prob.solve(X[0], solver_opts={})
        return lambda k, x: prob.solve(x, solver_opts={}).u[0]
    t, m = time_sequence(make_param, X)
    records.append(_record("cvxpy-param", design.horizon, t, m, U_ref, solver="CLARABEL (defaults)"))

    t, m = time_sequence(lambda: (lambda k, x: cvxpy_solve(design, x, solver_opts={}).u[0]), X)
    records.append(_record("cvxpy-rebuild", design.horizon, t, m, U_ref, solver="CLARABEL (defaults)"))

    design40 = problem.design(model, problem.nmpc_horizon)
    U_ref40 = clarabel_moves(design40, X)
    records.append(_nmpc_record(problem, model, X, U_ref40))

    t, m = time_sequence(_do_mpc_make(design, X[0]), X)
    records.append(_record("do-mpc", design.horizon, t, m, U_ref, solver="IPOPT (do-mpc defaults)"))

    # ---- variants: what each choice of mpc-osqp buys, and the NMPC solver survey ----
    osqp_variants = [
        dict(_osqp_record("mpc-osqp", design, X, U_ref, dt, settings={"polishing": True}), variant="+ polishing"),
        dict(_osqp_record("mpc-osqp", design, X, U_ref, dt, settings={"scaling": 10}), variant="+ OSQP Ruiz scaling"),
        dict(_osqp_record("mpc-osqp", design, X, U_ref, dt, settings={"eps_abs": 1e-5, "eps_rel": 1e-5}),
             variant="eps 1e-5"),
    ]
    statuses7: set[str] = set()
    t, m = time_sequence(_textbook_make(design, 1e-7, statuses7), X)
    osqp_variants.append(dict(_record("osqp-textbook", design.horizon, t, m, U_ref, statuses=sorted(statuses7)),
                              variant="eps 1e-7 (our tolerance)"))
    survey: list[dict] = []
    for solver in nmpc_solvers:
        try:
            survey.append(_nmpc_record(problem, model, X, U_ref40, solver=solver, retry_solver=None))
        except RuntimeError as exc:  # a plugin that cannot handle this NLP
            survey.append({"solver": solver, "error": str(exc).splitlines()[-1][:200]})
    return records, {"osqp_variants": osqp_variants, "nmpc_solvers": survey}


def format_table(records: list[dict]) -> str:
    ours = next(r for r in records if r["method"] == "mpc-osqp")
    lines = [f"{'method':<15} {'N':>3} {'median µs':>10} {'p95 µs':>10} {'× ours':>8} {'max dev N':>10}"]
    for r in records:
        lines.append(f"{r['method']:<15} {r['horizon']:>3} {r['median_us']:>10.0f} {r['p95_us']:>10.0f} "
                     f"{r['median_us'] / ours['median_us']:>8.1f} {r['max_dev_N']:>10.2e}")
    return "\n".join(lines)


def main(out_dir: str | os.PathLike = "build/bench") -> list[dict]:
    """Run the benchmark, write ``mpc.json`` and ``mpc_variants.json``, print the tables."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    records, variants = run()
    meta = {"machine": platform.machine(), "processor": platform.processor(), "cpus": os.cpu_count(),
            "load_avg_1min": os.getloadavg()[0], "python": platform.python_version(),
            "osqp": osqp.__version__, "casadi": ca.__version__, "states": "Clarabel closed loop on the RK4 twin"}
    for r in records:
        r["meta"] = meta
    (out / "mpc.json").write_text(json.dumps(records, indent=2))
    (out / "mpc_variants.json").write_text(json.dumps(dict(variants, default_nmpc_solver=DEFAULT_SOLVER, meta=meta), indent=2))
    print("MPC per-step wall time on the same 250 states (dt = 0.02 s, |F| <= 5 N, theta0 = 0.2 rad)")
    print(format_table(records))
    ours = records[0]["median_us"]
    print("\nmpc-osqp variants and the textbook loop at our tolerance")
    for r in variants["osqp_variants"]:
        print(f"  {r['method']:<14} {r['variant']:<26} median {r['median_us']:7.0f} µs  p95 {r['p95_us']:7.0f} µs  "
              f"× ours {r['median_us'] / ours:5.1f}  dev {r['max_dev_N']:.2e}")
    print(f"\nnmpc-casadi solvers alone (N = 40, no retry; default {DEFAULT_SOLVER} + retry sqp-osqp);"
          " dev vs linear MPC (Clarabel), late = after the transient")
    for r in variants["nmpc_solvers"]:
        if "error" in r:
            print(f"  {r['solver']:<12} not usable here: {r['error']}")
        else:
            print(f"  {r['solver']:<12} median {r['median_us']:8.0f} µs  p95 {r['p95_us']:8.0f} µs  "
                  f"failed {r['failed_steps']:3d}  dev {r['max_dev_N']:.2e}  late {r['max_dev_late_N']:.2e}")
    print(f"\nwrote {out / 'mpc.json'} in {time.perf_counter() - t0:.0f} s (1-min load average {meta['load_avg_1min']:.1f})")
    return records
