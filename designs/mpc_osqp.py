"""Linear MPC controller on OSQP: the scaled sparse QP of :func:`designs.mpc.build_qp`, built once.

Each step writes the measured state into the initial-state rows' bounds (and the last applied
force into the first rate row), updates the linear cost only when the reference changes, warm
starts from the unconstrained LQR rollout when it violates no bound (it is then the exact
optimum, and OSQP, checking termination every iteration, confirms it in one iteration), else
from the previous solution shifted by one stage (the freed last stage filled by one LQR move,
the gap between measured and predicted state corrected along the LQR rollout), solves and
checks the status. If OSQP does not report "solved", the same QP goes once to Clarabel;
only then does the failure policy apply. See designs/MPC.md for the measured choices.
"""

from __future__ import annotations

import math
import time
from typing import Callable

import clarabel
import numpy as np
import osqp
import scipy.sparse as sp

from cosim.protocol import (
    STATUS_FALLBACK_LQR, STATUS_HOLD_LAST, STATUS_OK, STATUS_OK_RETRY, ControlStep,
)
from designs.mpc import MPCDesign, build_qp

#: What a controller does when its solver does not return a solution.
FAILURE_POLICIES = ("raise", "hold_last", "fallback_lqr")

#: OSQP settings of ``mpc-osqp`` (chosen with ``python -m benchmarks``; see designs/MPC.md).
#: The problem arrives Bryson-scaled (and its slacks scaled so the L1 weight is 1); OSQP's own
#: Ruiz equilibration on top of that slowed convergence and failed on some states, so it is
#: off. Where a bound is active the warm start (shifted solution + LQR tail + LQR correction
#: of the prediction gap) is checked every ``check_termination`` = 5 iterations; where none is,
#: the exact LQR warm start is checked every iteration (see :meth:`OsqpMPC.step`). A tight
#: tolerance is therefore cheap; it keeps the force error near 1e-5 N without polishing
#: (polishing costs one more sparse factorization, ~110 µs, per step).
DEFAULT_OSQP_SETTINGS: dict = dict(
    eps_abs=1e-7, eps_rel=1e-7, rho=0.1, scaling=0, polishing=False, check_termination=5,
    adaptive_rho=True, warm_starting=True, max_iter=250, verbose=False,
)

_SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)
_INFTY = 1e30  # OSQP_INFTY: bounds beyond it mean "no bound"


class _OsqpHandle:
    """The calls of the hot path on one set-up OSQP problem.

    Uses the low-level solver object behind :class:`osqp.OSQP` when present: the public
    ``update``/``solve`` add per-call clipping and a copy of every info field, which is a
    tenth of a step here. Falls back to the public API otherwise.
    """

    def __init__(self, problem: osqp.OSQP) -> None:
        self.problem = problem
        self.ext = getattr(problem, "_solver", None)
        if not all(hasattr(self.ext, a) for a in ("update_data_vec", "warm_start", "solve", "info", "solution",
                                                   "update_settings")):
            self.ext = None
        self.check_termination = problem.settings.check_termination
        self._settings_by_interval: dict[int, object] = {}

    def set_check_termination(self, interval: int) -> None:
        """Check the termination criteria every ``interval`` ADMM iterations from now on."""
        if interval == self.check_termination:
            return
        if self.ext is None:
            self.problem.update_settings(check_termination=interval)
        else:
            settings = self._settings_by_interval.get(interval)
            if settings is None:
                settings = type(self.problem.settings)()
                for name in dir(self.problem.settings):
                    if not name.startswith("_"):
                        setattr(settings, name, getattr(self.problem.settings, name))
                settings.check_termination = interval
                self._settings_by_interval[interval] = settings
            if self.ext.update_settings(settings) != 0:
                raise RuntimeError(f"OSQP refused check_termination={interval}")
        self.check_termination = interval

    def update(self, q, l, u) -> None:
        if self.ext is not None:
            self.ext.update_data_vec(q=q, l=l, u=u)
        else:
            self.problem.update(**{k: v for k, v in (("q", q), ("l", l), ("u", u)) if v is not None})

    def warm_start(self, x, y) -> None:
        (self.ext or self.problem).warm_start(x, y)

    def solve(self):
        """Solve; returns (status_val, status, iterations, x, y)."""
        if self.ext is not None:
            self.ext.solve()
            info, sol = self.ext.info, self.ext.solution
            return info.status_val, info.status, info.iter, sol.x, sol.y
        res = self.problem.solve(raise_error=False)
        return res.info.status_val, res.info.status, res.info.iter, res.x, res.y


class ClarabelRetry:
    """The same scaled QP solved by Clarabel (interior point): slower, but it converges where
    ADMM stalls — typically when the state is far outside a soft bound and many slacks are
    active, an LP-like corner where OSQP may run out of iterations or report a false
    infeasibility, or when the cart rides the track bound (OSQP needed 1e4–1e5 iterations
    there). l ≤ Az ≤ u becomes Az + s = b with s in {0} (equality rows) or s ≥ 0.

    The Clarabel solver is set up once per pattern of equality / finite-bound rows (the
    pattern changes only when a rate row gets its first bounds) and then only ``q`` and ``b``
    are updated, which skips the symbolic factorization on every retry."""

    def __init__(self, P, A, settings: dict | None = None) -> None:
        self.P = sp.triu(P, format="csc")
        self.A = A.tocsr()
        self.settings = clarabel.DefaultSettings()
        self.settings.verbose = False
        self.settings.presolve_enable = False     # keeps every row, so b can be updated
        for k, v in (settings or {}).items():
            setattr(self.settings, k, v)
        self._pattern: bytes | None = None
        self._solver = None

    def solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray):
        """Returns (solved, status, iterations, z, y) with y in OSQP's sign convention."""
        eq = l == u
        up = ~eq & (u < _INFTY)
        lo = ~eq & (l > -_INFTY)
        b = np.concatenate([u[eq], u[up], -l[lo]])
        pattern = np.packbits(np.concatenate([eq, up, lo])).tobytes()
        if pattern != self._pattern:
            A = sp.vstack([self.A[eq], self.A[up], -self.A[lo]], format="csc")
            cones = [clarabel.ZeroConeT(int(eq.sum())), clarabel.NonnegativeConeT(int(up.sum() + lo.sum()))]
            self._solver = clarabel.DefaultSolver(self.P, q, A, b, cones, self.settings)
            self._pattern = pattern
        else:
            self._solver.update(q=q, b=b)
        sol = self._solver.solve()
        status = str(sol.status)
        solved = status == "Solved"
        zd = np.asarray(sol.z)
        y = np.zeros(l.size)
        n_eq, n_up = int(eq.sum()), int(up.sum())
        y[eq] = zd[:n_eq]
        y[up] += zd[n_eq:n_eq + n_up]
        y[lo] -= zd[n_eq + n_up:]
        return solved, status, int(sol.iterations), np.asarray(sol.x), y


class MPCSolverError(RuntimeError):
    """The MPC solver returned no usable solution and the failure policy is ``raise``."""


def check_failure_policy(on_failure: str) -> str:
    if on_failure not in FAILURE_POLICIES:
        raise ValueError(f"on_failure must be one of {FAILURE_POLICIES}, got {on_failure!r}")
    return on_failure


class OsqpMPC:
    """Constrained linear MPC (see :mod:`designs.mpc`) solved by OSQP, as a cosim Controller.

    Parameters
    ----------
    design : MPCDesign
    reference : cart-position setpoint [m] as a function of time [s], held over the horizon
        (None = the operating point)
    on_failure : "raise" (MPCSolverError), "hold_last" (repeat the last applied force) or
        "fallback_lqr" (u = u_op − K x, clipped to the force bounds); recorded as the status
    settings : OSQP settings overriding :data:`DEFAULT_OSQP_SETTINGS`
    retry : when OSQP does not return "solved", solve the same QP once more with Clarabel
        (:class:`ClarabelRetry`) before ``on_failure`` applies; such a step has status
        ``ok_retry`` (:data:`cosim.protocol.STATUS_OK_RETRY`) and extras["solver"] says which
        solver produced the move

    ``step(t, y)`` takes y = the full state in design order (x, v, θ, ω) and returns a
    ControlStep whose extras hold ``iterations`` (OSQP's), ``solver_status``, ``solver``
    ("osqp", "clarabel" or "none"), ``x_pred`` (N+1, n_x) [absolute state units],
    ``slack_max`` (largest predicted soft-bound violation, as a fraction of its bound) and
    ``violation_now`` (same measure for the measured state).
    normalize_cost : divide the cost by its largest diagonal entry (see :func:`build_qp`;
        off by default, kept for the comparison in the benchmark notes)
    """

    def __init__(self, design: MPCDesign, reference: Callable[[float], float] | None = None,
                 on_failure: str = "fallback_lqr", settings: dict | None = None,
                 retry: bool = True, normalize_cost: bool = False) -> None:
        self.design = design
        self.reference = reference
        self.on_failure = check_failure_policy(on_failure)
        opts = dict(DEFAULT_OSQP_SETTINGS)
        opts.update(settings or {})
        self.settings = opts
        self.qp = qp = build_qp(design, normalize_cost=normalize_cost)
        L = self.layout = qp.layout
        self._l0 = np.clip(qp.l, -_INFTY, _INFTY)
        self._u0 = np.clip(qp.u, -_INFTY, _INFTY)
        problem = osqp.OSQP()
        problem.setup(qp.P, qp.q0.copy(), qp.A, self._l0.copy(), self._u0.copy(), **opts)
        self._solver = _OsqpHandle(problem)
        self._retry = ClarabelRetry(qp.P, qp.A) if retry else None
        # index arrays and buffers for the hot path
        self._rows_x0 = L.row_initial()
        self._z_x0 = L.x(0)
        self._z_u0 = L.u(0)
        self._row_rate0 = L.row_rate(0) if L.has_rate else None
        self._shift_z = L.shift_primal()
        self._shift_y = L.shift_dual()
        self._inv_xs = 1.0 / design.x_scale
        self._x_op = np.asarray(design.model.x_op, float)
        self._u_op = np.asarray(design.model.u_op, float)
        self._q_ref_sum = qp.q_ref.sum(axis=1)
        ipos = design.position_index
        self._ipos = ipos
        self._soft_idx = np.array(design.soft_index, dtype=int)
        self._inv_soft_bound = 1.0 / design.soft_bound
        self._soft_pairs = [(int(i), float(b), float(self._x_op[i])) for i, b in zip(self._soft_idx, self._inv_soft_bound)]
        self._xp_shape = (L.horizon + 1, design.n_x)
        self._x_scale = np.asarray(design.x_scale, float)
        self._x_slice = L.x_all()
        self._s_slice = L.slack_all()
        self._K = design.lqr.K
        # LQR tail of the shifted warm start: with the DARE terminal cost the shifted solution
        # plus one LQR move is optimal again whenever no constraint is active (Bellman).
        N = L.horizon
        Dx, Du = design.x_scale, design.u_scale
        self._K_t = design.lqr.K * (1.0 / Du)[:, None] * Dx[None, :]
        self._A_t = design.model.A * (1.0 / Dx)[:, None] * Dx[None, :]
        self._B_t = design.model.B * (1.0 / Dx)[:, None] * Du[None, :]
        self._costate_t = -2.0 * (design.S * np.outer(Dx, Dx)) / qp.cost_scale
        # the tail as three products with x̃_{N-1}: ũ = −K̃x̃, x̃_N = (Ã − B̃K̃)x̃, costate of x̃_N
        self._tail_u = -self._K_t
        self._tail_x = self._A_t - self._B_t @ self._K_t
        self._tail_y = self._costate_t @ self._tail_x
        self._z_xN1, self._z_xN, self._z_uN1 = L.x(N - 1), L.x(N), L.u(N - 1)
        self._row_dynN1 = L.row_dynamics(N - 1)
        # warm-start sensitivities: the unconstrained solution is affine in x̃0, z = Φ x̃0,
        # y = Ψ x̃0 + y_c; Φ, Ψ correct the shifted guess for the gap between the measured
        # state and the predicted one (exact while no bound is active)
        z_c, self._y_c = self._lqr_warm_start(np.zeros(design.n_x))
        cols = [self._lqr_warm_start(e) for e in np.eye(design.n_x)]
        self._Phi = np.column_stack([c[0] - z_c for c in cols])
        self._Psi = np.column_stack([c[1] - self._y_c for c in cols])
        self._n_z = L.n_z
        # the inequality rows (inputs, rates, soft bounds, slacks): when the LQR rollout Φx̃0
        # satisfies all of them it is the QP's exact optimum, with duals Ψx̃0 + y_c. One
        # product gives the rollout, its duals and its inequality rows: [Φ; Ψ; A_ineq Φ] x̃0.
        self._rows_ineq = slice(L.row_input(0).start, L.n_rows)
        A_ineq_Phi = qp.A.tocsr()[self._rows_ineq] @ self._Phi
        self._PhiPsi = np.vstack([self._Phi, self._Psi, A_ineq_Phi])
        self._n_zy = L.n_z + L.n_rows
        self._check_every = int(opts["check_termination"])
        self._z_x1 = L.x(1)
        self.reset()

    # ---- Controller protocol -------------------------------------------------------------
    def reset(self) -> None:
        """Forget warm starts, the last input and the reference; restore the QP bounds."""
        self._l = self._l0.copy()
        self._u = self._u0.copy()
        self._q = self.qp.q0.copy()
        self._r_last = 0.0
        self._solver.update(self._q, self._l, self._u)
        self._solver.warm_start(np.zeros(self.layout.n_z), np.zeros(self.layout.n_rows))
        self._z_prev: np.ndarray | None = None
        self._y_prev: np.ndarray | None = None
        self._u_applied: np.ndarray | None = None
        self._u_cmd_last: np.ndarray | None = None

    def observe_applied(self, t: float, u_applied) -> None:
        self._u_applied = np.asarray(u_applied, float).reshape(-1)[: self.design.n_u].copy()

    def step(self, t: float, y) -> ControlStep:
        t0 = time.perf_counter()
        y = np.asarray(y, dtype=float)
        x0 = y - self._x_op
        if not math.isfinite(x0.sum()):     # NaN or inf anywhere
            return self._failure(t0, x0, "non-finite state", -1)
        xt0 = x0 * self._inv_xs
        l, u = self._l, self._u
        l[self._rows_x0] = xt0
        u[self._rows_x0] = xt0
        if self._row_rate0 is not None:
            last = self._u_applied if self._u_applied is not None else self._u_cmd_last
            if last is not None:
                c = (last - self._u_op) / self.design.u_scale
                lim = self.design.dF_max / self.design.u_scale
                l[self._row_rate0] = c - lim
                u[self._row_rate0] = c + lim
        solver = self._solver
        q = None
        if self.reference is not None:
            r_abs = float(self.reference(t))
            r = r_abs - self._x_op[self._ipos]
            if r != self._r_last:
                np.multiply(self._q_ref_sum, r, out=self._q)
                self._q += self.qp.q0
                self._r_last = r
                q = self._q
        solver.update(q, l, u)
        lqr = self._PhiPsi @ xt0
        z_lqr = lqr[: self._n_z]
        a_lqr = lqr[self._n_zy:]
        ri = self._rows_ineq
        if q is None and self._r_last == 0.0 and not (a_lqr < l[ri]).any() and not (a_lqr > u[ri]).any():
            # no bound active along the LQR rollout: it is the solution; ADMM confirms it at
            # its first iteration when termination is checked every iteration
            solver.set_check_termination(1)
            y_lqr = lqr[self._n_z:self._n_zy]
            y_lqr += self._y_c
            solver.warm_start(z_lqr, y_lqr)
        elif self._z_prev is not None:
            solver.set_check_termination(self._check_every)
            z_ws = self._z_prev[self._shift_z]
            y_ws = self._y_prev[self._shift_y]
            corr = self._PhiPsi[: self._n_zy] @ (xt0 - self._z_prev[self._z_x1])
            z_ws += corr[: self._n_z]
            x_last = z_ws[self._z_xN1]
            z_ws[self._z_uN1] = self._tail_u @ x_last
            z_ws[self._z_xN] = self._tail_x @ x_last
            y_ws[self._row_dynN1] = self._tail_y @ x_last
            y_ws += corr[self._n_z:]
            solver.warm_start(z_ws, y_ws)
        else:
            solver.set_check_termination(self._check_every)
            solver.warm_start(z_lqr, lqr[self._n_z:self._n_zy] + self._y_c)
        try:
            status_val, status, iterations, z, y_dual = solver.solve()
        except Exception as exc:   # noqa: BLE001 -- a solver fault is a failed solve, not a crash
            status_val, status, iterations = -1, f"exception: {exc}", -1
        used = "osqp"
        if status_val != _SOLVED:
            if self._retry is None:
                self._z_prev = None
                return self._failure(t0, x0, status, iterations)
            q_now = self._q if self.reference is not None else self.qp.q0
            try:
                solved, r_status, r_iter, z, y_dual = self._retry.solve(q_now, l, u)
            except Exception as exc:   # noqa: BLE001 -- as above
                solved, r_status = False, f"exception: {exc}"
            status = f"osqp: {status}; clarabel: {r_status}"
            if not solved:
                self._z_prev = None
                return self._failure(t0, x0, status, iterations)
            used = "clarabel"
        self._z_prev = z
        self._y_prev = y_dual
        u_cmd = self._u_op + z[self._z_u0] * self.design.u_scale
        self._u_cmd_last = u_cmd
        x_pred = z[self._x_slice].reshape(self._xp_shape) * self._x_scale
        x_pred += self._x_op
        slack = z[self._s_slice]
        extras = {
            "iterations": int(iterations),
            "solver_status": status,
            "solver": used,
            "x_pred": x_pred,
            "slack_max": float(slack.max()) * self.design.slack_scale if slack.size else 0.0,
            "violation_now": self._violation(y),
        }
        if self.reference is not None:
            extras["reference"] = np.array([r_abs])
        status_step = STATUS_OK if used == "osqp" else STATUS_OK_RETRY
        return ControlStep(u=u_cmd, status=status_step, solve_time=time.perf_counter() - t0, extras=extras)

    # ---- helpers --------------------------------------------------------------------------
    def _lqr_warm_start(self, xt0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Primal and dual guess from the unconstrained LQR rollout x_{k+1} = (A − BK) x_k.

        With the DARE terminal cost this is the exact solution when no bound is active: the
        dynamics multipliers are the costates −2 S̃ x̃_{k+1}, the slack rows carry −ρ₁.
        """
        L = self.layout
        z = np.zeros(L.n_z)
        y = np.zeros(L.n_rows)
        x = xt0
        y[L.row_initial()] = self._costate_t @ x
        for k in range(L.horizon):
            z[L.x(k)] = x
            u = -self._K_t @ x
            z[L.u(k)] = u
            x = self._A_t @ x + self._B_t @ u
            y[L.row_dynamics(k)] = self._costate_t @ x
            if L.n_soft:
                y[L.row_slack(k + 1)] = -self.qp.q0[L.slack(k + 1)]
        z[L.x(L.horizon)] = x
        return z, y

    def _violation(self, y: np.ndarray) -> float:
        worst = 1.0
        for i, inv_b, op in self._soft_pairs:   # bounds on the deviation from the operating point
            v = abs(y.item(i) - op) * inv_b
            if v > worst:
                worst = v
        return worst - 1.0

    def _failure(self, t0: float, x0: np.ndarray, solver_status: str, iterations: int) -> ControlStep:
        extras = {
            "iterations": int(iterations), "solver_status": solver_status, "solver": "none",
            "x_pred": np.full((self.design.horizon + 1, self.design.n_x), np.nan),
            "slack_max": float("nan"), "violation_now": float("nan"),
        }
        return apply_failure_policy(
            self.on_failure, solver_status, x0, self._K, self._u_op, self.design.F_min,
            self.design.F_max, self._u_applied if self._u_applied is not None else self._u_cmd_last,
            extras, t0,
        )


def apply_failure_policy(policy: str, solver_status: str, x0: np.ndarray, K: np.ndarray,
                         u_op: np.ndarray, F_min: float, F_max: float, u_last: np.ndarray | None,
                         extras: dict, t0: float) -> ControlStep:
    """The ControlStep for a failed solve under ``policy`` (shared by the MPC controllers).

    ``fallback_lqr`` applies u = u_op − K x0 clipped to [F_min, F_max]; if x0 is not finite it
    cannot, and holds the last input instead (status ``hold_last``, extras["fallback"] says why).
    ``hold_last`` repeats ``u_last`` (u_op before the first move).
    """
    if policy == "raise":
        raise MPCSolverError(f"MPC solver failed: {solver_status}")
    hold = u_op.copy() if u_last is None else np.asarray(u_last, float).copy()
    if policy == "fallback_lqr":
        u = np.clip(u_op - K @ x0, F_min, F_max)
        if np.all(np.isfinite(u)):
            return ControlStep(u=u, status=STATUS_FALLBACK_LQR, solve_time=time.perf_counter() - t0, extras=extras)
        extras = dict(extras, fallback="state not finite: LQR move undefined, held last input")
    return ControlStep(u=hold, status=STATUS_HOLD_LAST, solve_time=time.perf_counter() - t0, extras=extras)
