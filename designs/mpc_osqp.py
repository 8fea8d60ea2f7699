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

import numpy as np
import osqp

from cosim.protocol import STATUS_OK, STATUS_OK_RETRY, ControlStep
from designs.mpc import (  # noqa: F401 -- FAILURE_POLICIES, MPCSolverError, apply_failure_policy re-exported
    FAILURE_POLICIES, QP_INFTY, ClarabelRetry, LinearMPCController, MPCDesign, MPCSolverError,
    apply_failure_policy, build_qp, check_failure_policy, lqr_rollout,
)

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
    adaptive_rho=True, warm_starting=True, max_iter=50, verbose=False,
)

#: A row counts as active at OSQP's unfinished iterate when it is this close to its bound (in
#: the scaled units): the rows whose multipliers seed the active-set polish.
POLISH_ACTIVE_TOL = 1e-3

_SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)
_INFTY = QP_INFTY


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


class OsqpMPC(LinearMPCController):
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
                 retry: bool = True, normalize_cost: bool = False, polish: bool = True) -> None:
        super().__init__(design, reference, on_failure)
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
        self._polisher = None
        if polish and not normalize_cost:
            from designs.mpc_active_set import ActiveSetMPC

            self._polisher = ActiveSetMPC(design, reference=reference, on_failure=on_failure, retry=False)
            self._polish_map = _dual_map(self._polisher.cq.blocks, L)
            self._A_rows = qp.A.tocsr()[self._polish_map[0]]
        # index arrays and buffers for the hot path
        self._rows_x0 = L.row_initial()
        self._z_u0 = L.u(0)
        self._row_rate0 = L.row_rate(0) if L.has_rate else None
        self._shift_z = L.shift_primal()
        self._shift_y = L.shift_dual()
        self._q_ref_sum = qp.q_ref.sum(axis=1)
        self._xp_shape = (L.horizon + 1, design.n_x)
        self._x_scale = np.asarray(design.x_scale, float)
        self._x_slice = L.x_all()
        self._s_slice = L.slack_all()
        N = L.horizon
        # the LQR rollout (exact optimum when it violates no bound) and its sensitivities,
        # which also correct the shifted warm start for the gap between measured and
        # predicted state; its tail extends the shifted solution by one LQR move
        ro = self._rollout = lqr_rollout(design, qp)
        self._PhiPsi = ro.PhiPsiA
        self._y_c = ro.y_c
        self._rows_ineq = ro.rows_ineq
        self._tail_u, self._tail_x, self._tail_y = ro.tail_u, ro.tail_x, ro.tail_y
        self._z_xN1, self._z_xN, self._z_uN1 = L.x(N - 1), L.x(N), L.u(N - 1)
        self._row_dynN1 = L.row_dynamics(N - 1)
        self._n_z = L.n_z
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
        self._forget_inputs()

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
            last = self._last_input()
            if last is not None:
                c = (last - self._u_op) / self.design.u_scale
                lim = self.design.du_max / self.design.u_scale
                l[self._row_rate0] = c - lim
                u[self._row_rate0] = c + lim
        solver = self._solver
        q = None
        r_abs, r = self._reference_dev(t)
        if self.reference is not None and r != self._r_last:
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
        if status_val != _SOLVED and self._polisher is not None and status_val != -1:
            polished = self._polish(t, y, z, y_dual)
            if polished is not None:
                self._z_prev = z
                self._y_prev = y_dual
                extras = polished.extras
                extras["iterations"] = int(iterations)
                extras["solver_status"] = f"osqp: {status}; active-set polish: solved"
                extras["solver"] = "osqp+polish"
                return ControlStep(u=polished.u, status=STATUS_OK, solve_time=time.perf_counter() - t0,
                                   extras=extras)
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
        return self._solved(t0, u_cmd, STATUS_OK if used == "osqp" else STATUS_OK_RETRY, extras, r_abs)

    def _polish(self, t: float, y_state: np.ndarray, z: np.ndarray, y_dual: np.ndarray) -> ControlStep | None:
        """The exact optimum from OSQP's unfinished iterate: the multipliers of the rows that are
        active at its primal iterate (within ``POLISH_ACTIVE_TOL`` of the bound, multiplier of
        the bound's sign) seed the dual active-set kernel on the condensed QP
        (designs.mpc_active_set), which finishes the active set; None if it gives up too.
        ADMM's multipliers of inactive rows are small but not zero; left in, they would start
        the kernel from a large, partly dependent free set."""
        rows, sign = self._polish_map
        Az = self._A_rows @ z
        lam = sign * y_dual[rows]
        gap = np.where(sign > 0, self._u[rows] - Az, Az - self._l[rows])
        lam[(gap > POLISH_ACTIVE_TOL) | (lam <= 0.0)] = 0.0
        self._polisher.set_multipliers(lam)
        self._polisher._u_applied = self._u_applied
        self._polisher._u_cmd_last = self._u_cmd_last
        step = self._polisher._step(t, y_state, 2)
        if step.extras.get("solver") != "active-set":
            return None
        step.extras["polish_iterations"] = step.extras.pop("iterations")
        step.extras.pop("active_rows", None)
        self._u_cmd_last = step.u
        return step


def _dual_map(blocks: dict, L) -> tuple[np.ndarray, np.ndarray]:
    """For each row of the condensed QP, the sparse QP row with the same constraint and the sign
    that turns OSQP's multiplier into the condensed row's (upper rows +y, lower rows −y)."""
    rows, sign = [], []
    for name, sl in blocks.items():
        count = sl.stop - sl.start
        if name.startswith("input"):
            idx = [L.row_input(k).start for k in range(count)]
        elif name.startswith("rate"):
            idx = [L.row_rate(k).start for k in range(count)]
        else:
            n_s = L.n_soft
            acc = L.row_soft_upper if name == "soft_upper" else L.row_soft_lower
            idx = [acc(i // n_s + 1).start + i % n_s for i in range(count)]
        rows += idx
        sign += [1.0 if name.endswith("upper") else -1.0] * count
    return np.array(rows, dtype=int), np.array(sign)
