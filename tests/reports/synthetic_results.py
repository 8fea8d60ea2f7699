"""A small but real results folder for the report tests, written without the experiments runner
(through its writer, :mod:`experiments.results`).

Closed loops of the nonlinear cart-pole (the CasADi twin, RK4 on the communication grid) under
sampled LQR-type controllers designed with ``designs.dlqr`` on the exact ZOH discretization,
with force saturation, seeded measurement noise and a safe set. Trajectories are real
:class:`cosim.trajectory.Trajectory` objects saved with ``Trajectory.save``; the metrics here
are simple stand-ins for the experiments' metrics, computed on the full data.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import scipy.linalg

from cosim.trajectory import Trajectory
from designs import dlqr
from experiments import results
from experiments.requirements import Bound, Requirements
from experiments.verdicts import compute_verdicts
from plants.casadi_model import cartpole_model
from plants.interface import cartpole_interface

STATES = ("x", "v", "theta", "omega")
F_MAX, X_MAX, THETA_MAX = 20.0, 0.4, 0.25
COMM, PERIOD = 0.005, 0.02

# name -> (kind, Q diagonal, R, estimator)
CONTROLLERS = {
    "lqr": ("lqr", (10.0, 1.0, 100.0, 1.0), 0.01, False),
    "lqr-soft": ("lqr", (1.0, 0.1, 10.0, 0.1), 1.0, False),
    "lqg": ("lqg", (10.0, 1.0, 100.0, 1.0), 0.01, True),
    "mpc": ("mpc-osqp", (20.0, 1.0, 100.0, 1.0), 0.02, False),
}
SCENARIOS = {"seed-case": 0.05, "large-tilt": 0.6, "extreme-tilt": 0.8}


def _linear(model):
    A, B = model.jacobians(np.zeros(4), np.zeros(3))
    B = B[:, :1]
    n = 4
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n:] = A * PERIOD, B * PERIOD
    E = scipy.linalg.expm(M)
    return A, B, E[:n, :n], E[:n, n:]


def _rk4(model, x, u, h):
    f = lambda z: model.rhs(z, u)  # noqa: E731
    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def simulate(model, design, Ad, Bd, theta0: float, seed: int, duration: float, estimator: bool,
             predictions: bool) -> Trajectory:
    rng = np.random.default_rng(seed)
    K = design.K
    n_k = int(round(duration / COMM))
    every = int(round(PERIOD / COMM))
    x = np.array([0.0, 0.0, theta0, 0.0])
    xh = x.copy() if estimator else None
    L = np.diag([0.5, 0.5, 0.5, 0.5])
    rows_t, rows_x, rows_y, rows_uc, rows_u, rows_xh = [], [], [], [], [], []
    t_ctrl, status, solve = [], [], []
    preds = []
    u_cmd = 0.0
    y = x.copy()
    success, reason = True, ""
    for k in range(n_k + 1):
        t = k * COMM
        y = x + rng.normal(0.0, [1e-3, 1e-3, 5e-4, 5e-4])
        if k % every == 0:
            t0 = time.perf_counter()
            if estimator:
                pred = Ad @ xh + Bd[:, 0] * u_cmd
                xh = pred + L @ (y - pred)
                u_cmd = float(-(K @ xh)[0])
            else:
                u_cmd = float(-(K @ y)[0])
            solve.append(time.perf_counter() - t0)
            t_ctrl.append(t)
            status.append("ok" if abs(u_cmd) <= F_MAX else "saturated")
            if predictions and len(t_ctrl) % 50 == 1:
                xp = [y.copy()]
                for _ in range(20):
                    up = np.clip(-(K @ xp[-1])[0], -F_MAX, F_MAX)
                    xp.append(Ad @ xp[-1] + Bd[:, 0] * up)
                preds.append({"t": t, "dt": PERIOD, "x": np.asarray(xp).tolist()})
        u = float(np.clip(u_cmd, -F_MAX, F_MAX))
        rows_t.append(t), rows_x.append(x.copy()), rows_y.append(y.copy())
        rows_uc.append([u_cmd]), rows_u.append([u])
        rows_xh.append(xh.copy() if estimator else np.full(4, np.nan))
        if abs(x[2]) > math.pi / 2:
            success, reason = False, f"pole fell: |theta| > pi/2 at t = {t:.3f} s"
            break
        if k < n_k:
            x = _rk4(model, x, np.array([u, 0.0, 0.0]), COMM)
    n = len(rows_t)
    return Trajectory(
        t=np.asarray(rows_t), x=np.asarray(rows_x), y=np.asarray(rows_y), u_cmd=np.asarray(rows_uc),
        u=np.asarray(rows_u), d=np.zeros((n, 2)), x_hat=np.asarray(rows_xh), reference=np.zeros((n, 1)),
        t_ctrl=np.asarray(t_ctrl), status=np.asarray(status), solve_time=np.asarray(solve),
        names={"state_names": STATES, "output_names": STATES, "input_names": ("F",),
               "disturbance_names": ("F_dist", "tau_dist"), "reference_names": ("x",)},
        success=success, failure_reason=reason,
        meta={"control_period": PERIOD, "seed": seed, "plant": cartpole_interface().as_dict(),
              **({"predictions": preds} if preds else {})},
    )


def _settling(t, e, abs_band):
    peak = np.max(np.abs(e))
    band = max(0.02 * peak, abs_band)
    outside = np.nonzero(np.abs(e) > band)[0]
    if len(outside) == 0:
        return 0.0
    if outside[-1] == len(e) - 1:
        return math.nan
    return float(t[outside[-1] + 1])


def metrics(traj: Trajectory) -> dict[str, float]:
    t, u = traj.t, traj.u[:, 0]
    x, th = traj.x[:, 0], traj.x[:, 2]
    dt = np.diff(t)
    integ = lambda s: float(np.sum(s[:-1] * dt))  # noqa: E731
    st = np.asarray(traj.solve_time) * 1e3
    out = {
        "effort_u2": integ(u ** 2), "effort_abs": integ(np.abs(u)), "u_peak": float(np.max(np.abs(u))),
        "saturation_frac": float(np.mean(np.abs(traj.u_cmd[:, 0]) > F_MAX)),
        "u_variation": float(np.sum(np.abs(np.diff(u)))),
        "settling_time_x": _settling(t, x, 0.005), "settling_time_theta": _settling(t, th, 0.002),
        "ss_error_x": float(np.mean(x[-max(1, len(x) // 10):])),
        "viol_force_time": integ((np.abs(u) > F_MAX + 1e-12).astype(float)),
        "viol_track_time": integ((np.abs(x) > X_MAX).astype(float)),
        "viol_track_max": float(max(0.0, np.max(np.abs(x)) - X_MAX)),
        "viol_angle_time": integ((np.abs(th) > THETA_MAX).astype(float)),
        "solve_ms_median": float(np.median(st)), "solve_ms_p95": float(np.percentile(st, 95)),
        "solve_ms_max": float(np.max(st)), "deadline_misses": float(np.sum(st > PERIOD * 1e3)),
        "cost_J": integ(10 * x ** 2 + 100 * th ** 2 + 0.01 * u ** 2),
    }
    if not traj.success:
        out = {k: math.nan for k in out}
    return out


METRIC_UNITS = {"effort_u2": "N²·s", "effort_abs": "N·s", "u_peak": "N", "saturation_frac": "1",
                "u_variation": "N", "settling_time_x": "s", "settling_time_theta": "s", "ss_error_x": "m",
                "viol_force_time": "s", "viol_track_time": "s", "viol_track_max": "m", "viol_angle_time": "s",
                "solve_ms_median": "ms", "solve_ms_p95": "ms", "solve_ms_max": "ms", "deadline_misses": "1",
                "cost_J": "s"}


def make_results(root: Path, *, name: str = "synthetic", seeds=(0, 1, 2), duration: float = 3.0,
                 with_designs: bool = True, with_provenance: bool = True, with_config: bool = True,
                 undefined: tuple[tuple[str, str], ...] = ()) -> Path:
    """Write a results folder ``root/name`` through :mod:`experiments.results` (the writer the
    runner uses: records, experiment files, seal); return its path.

    Without designs, provenance or config (only the name), the folder is as sparse as the
    results of a batch can be; ``undefined`` lists (controller, metric) pairs written as NaN."""
    model = cartpole_model()
    A, B, Ad, Bd = _linear(model)
    exp = Path(root) / name
    records = []
    for cname, (kind, q, r, est) in CONTROLLERS.items():
        design = dlqr(Ad, Bd, np.diag(q), np.array([[r]]), dt=PERIOD)
        summary = {}
        if with_designs and cname != "mpc":
            summary = {
                "dt": PERIOD, "gains": {"K": design.K.tolist()},
                "poles": [[float(p.real), float(p.imag)] for p in design.poles],
                "margins": {"sampled": {"gain_margin_db": 12.3, "phase_margin_deg": 41.0}},
            }
        for sname, theta0 in SCENARIOS.items():
            for seed in seeds:
                traj = simulate(model, design, Ad, Bd, theta0, seed, duration, est, predictions=kind == "mpc-osqp")
                key = f"{cname}-{sname}-{seed}"
                run = {"experiment": name, "controller": {"name": cname, "kind": kind}, "scenario": {"name": sname},
                       "seed": seed, "sweep": {"index": 0, "values": {}}}
                m = metrics(traj)
                m.update({metric: math.nan for c, metric in undefined if c == cname})
                records.append(results.store_run(exp / "runs" / key, key, run, {
                    "success": traj.success, "failure_reason": traj.failure_reason, "metrics": m,
                    "trajectory": traj, "design": summary, "wall_time_s": 0.1, "output": "",
                    "roles": {"position": "x [m]", "angle": "theta [rad]"}}))
    config = {
        "name": name, "question": "Which controller balances the pole with the least effort under a 20 N limit?",
        "source": f"experiments/{name}.toml", "duration": duration, "control_period": PERIOD, "comm_step": COMM,
        "seeds": list(seeds), "constraints": {"force": F_MAX, "track": X_MAX, "angle": THETA_MAX, "rate": None},
        "controllers": [{"name": c, "kind": v[0], "params": {}} for c, v in CONTROLLERS.items()],
        "scenarios": [{"name": s, "x0": {"theta": th}} for s, th in SCENARIOS.items()],
    }
    provenance = {"git_commit": "0123456789abcdef0123456789abcdef01234567", "git_dirty": True,
                  "date": "2026-12-13T03:00:00Z", "machine": "test-host (x86_64, 2 cores)",
                  "python": "3.11.2", "packages": {"numpy": np.__version__, "casadi": "3.8"},
                  "fmu": {"path": "build/fmus/CartPole.fmu", "sha256": "ab" * 32},
                  "command": f"python -m experiments run experiments/{name}.toml --out build/results",
                  "wall_time_s": 12.5}
    # What the runner writes next to metrics.csv: the metric definitions and the verdicts,
    # here of "never beyond the track, every run succeeds", ranked on effort.
    definitions = {m: {"unit": u, "doc": f"{m}: a stand-in of the experiments' metric.", "better": "lower",
                       "order": i} for i, (m, u) in enumerate(METRIC_UNITS.items())}
    limits = {"force": F_MAX, "track": X_MAX, "angle": THETA_MAX}
    requirements = Requirements(bounds=(Bound("viol_track_max", high=0.0),), success=True, objective="effort_u2")
    verdicts = compute_verdicts(name, requirements, list(CONTROLLERS), list(SCENARIOS),
                                [r["row"] for r in records], limits)
    results.write_experiment(exp, config=config if with_config else {"name": name}, records=records,
                             limits=limits, definitions=definitions, verdicts=verdicts,
                             provenance=provenance if with_provenance else {})
    return exp


def write_rows(exp: Path, rows: list[dict], *, config: dict | None = None) -> Path:
    """A results folder ``exp`` of runs without trajectories, written through the runner's
    writer: each row gives ``controller``, ``scenario``, ``seed``, ``success``,
    ``failure_reason``, ``metrics`` ({column: float}) and optionally ``sweep_index`` and
    ``sweep`` ({path: value})."""
    exp = Path(exp)
    records = []
    for i, r in enumerate(rows):
        key = f"run{i}"
        run = {"experiment": exp.name, "controller": {"name": r["controller"], "kind": "lqr"},
               "scenario": {"name": r["scenario"]}, "seed": r["seed"],
               "sweep": {"index": r.get("sweep_index", 0), "values": r.get("sweep", {})}}
        records.append(results.store_run(exp / "runs" / key, key, run, {
            "success": r["success"], "failure_reason": r["failure_reason"], "metrics": r["metrics"],
            "design": {}, "output": "", "roles": {"position": "x [m]", "angle": "theta [rad]"}}))
    limits = {"force": None, "track": None, "angle": None}
    results.write_experiment(exp, config=config or {"name": exp.name}, records=records, limits=limits,
                             definitions={}, verdicts={}, provenance={})
    return exp
