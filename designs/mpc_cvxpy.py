"""The MPC of :mod:`designs.mpc` written independently in cvxpy, in physical (unscaled) units.

Used as the test oracle (Clarabel at tight tolerance) and as the benchmark peers
``cvxpy-param`` (one problem with Parameters for x0, the reference and the rate window) and
``cvxpy-rebuild`` (the problem rebuilt at every step). Nothing here reads the scaled QP of
:func:`designs.mpc.build_qp`: the formulation starts again from the design's fields.
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from designs.mpc import MPCDesign

#: Clarabel at tight tolerance, the reference solution of the tests and the benchmark.
CLARABEL_TIGHT: dict = dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10, tol_ktratio=1e-8, max_iter=200)



@dataclass(frozen=True)
class CvxpySolution:
    """One solve of the MPC problem.

    u : first move, absolute input (n_u,) [input unit]
    x_pred : predicted absolute states (N+1, n_x)
    u_pred : predicted absolute inputs (N, n_u) [input unit]
    slack : fractional soft-bound violations (N, n_soft)
    status : cvxpy status string
    """

    u: np.ndarray
    x_pred: np.ndarray
    u_pred: np.ndarray
    slack: np.ndarray
    status: str


def _sqrt_psd(M: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    return (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T


class CvxpyMPC:
    """The MPC as a cvxpy Problem with Parameters ``x0`` (deviation state), ``r`` (position
    reference deviation, held over the horizon) and the first-move rate window."""

    def __init__(self, design: MPCDesign) -> None:
        d = design
        N, n_x, n_u = d.horizon, d.n_x, d.n_u
        self.design = d
        self.x0 = cp.Parameter(n_x, name="x0")
        self.r = cp.Parameter(name="r")
        self.u_lo = cp.Parameter(n_u, name="u_prev_lo")
        self.u_hi = cp.Parameter(n_u, name="u_prev_hi")
        # ---- decision variables ----
        X = cp.Variable((n_x, N + 1), name="x")
        U = cp.Variable((n_u, N), name="u")
        n_s = len(d.constraints)
        Sg = cp.Variable((n_s, N), name="slack", nonneg=True) if n_s else None
        # ---- dynamics ----
        cons = [X[:, 0] == self.x0, X[:, 1:] == d.model.A @ X[:, :N] + d.model.B @ U]
        # ---- hard input bounds ----
        u_op = d.model.u_op.reshape(n_u, 1)
        cons += [U + u_op <= d.u_max, U + u_op >= d.u_min]
        if d.du_max is not None:
            cons += [U[:, 0] >= self.u_lo, U[:, 0] <= self.u_hi]
            if N > 1:
                cons += [cp.abs(U[:, 1:] - U[:, :-1]) <= d.du_max]
        # ---- bounded signals (deviations from their operating values), stages 1..N ----
        for r_, c in enumerate(d.constraints):
            s = c.c @ X[:, 1:] + c.d @ U   # x_k with u_{k−1}
            w = c.width * Sg[r_, :] if c.soft else 0.0
            if np.isfinite(c.upper):
                cons += [s <= c.upper + w]
            if np.isfinite(c.lower):
                cons += [s >= c.lower - w]
        # ---- cost ----
        e = d.reference_row().reshape(n_x, 1)
        Lq, Ls, Lr = _sqrt_psd(d.Q), _sqrt_psd(d.S), _sqrt_psd(d.R)
        dev = X - e @ cp.reshape(self.r, (1, 1), order="F") @ np.ones((1, N + 1))
        cost = cp.sum_squares(Lq @ dev[:, :N]) + cp.sum_squares(Ls @ dev[:, N]) + cp.sum_squares(Lr @ U)
        if n_s:
            cost += d.slack_l1 * cp.sum(Sg) + d.slack_l2 * cp.sum_squares(Sg)
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        self._X, self._U, self._S = X, U, Sg

    def solve(self, x, reference: float | None = None, u_prev=None, solver: str = "CLARABEL",
              solver_opts: dict | None = None) -> CvxpySolution:
        """Solve at absolute state ``x`` (n_x,), absolute setpoint ``reference`` of the reference state (None
        = the operating point, as in :class:`~designs.mpc_osqp.OsqpMPC`) and last applied force
        ``u_prev`` (None = no rate window on the first move). ``solver_opts`` None means
        :data:`CLARABEL_TIGHT` for Clarabel and the solver's defaults otherwise."""
        d = self.design
        self.x0.value = np.asarray(x, float) - d.model.x_op
        self.r.value = 0.0 if reference is None or d.position_index is None else (
            float(reference) - d.model.x_op[d.position_index])
        if u_prev is None:   # a window the force bounds already imply: inactive, well scaled
            span = d.u_max - d.u_min
            self.u_lo.value, self.u_hi.value = np.full(d.n_u, -span), np.full(d.n_u, span)
        else:
            c = np.asarray(u_prev, float).reshape(-1) - d.model.u_op
            self.u_lo.value, self.u_hi.value = c - d.du_max, c + d.du_max
        if solver_opts is None:
            solver_opts = CLARABEL_TIGHT if solver == "CLARABEL" else {}
        self.problem.solve(solver=solver, **solver_opts)
        status = self.problem.status
        if self._U.value is None:
            nan = np.full
            return CvxpySolution(nan(d.n_u, np.nan), nan((d.horizon + 1, d.n_x), np.nan),
                                 nan((d.horizon, d.n_u), np.nan), nan((d.horizon, len(d.constraints)), np.nan), status)
        u_pred = self._U.value.T + d.model.u_op
        slack = self._S.value.T if self._S is not None else np.zeros((d.horizon, 0))
        return CvxpySolution(u=u_pred[0].copy(), x_pred=self._X.value.T + d.model.x_op, u_pred=u_pred,
                             slack=slack, status=status)


def cvxpy_solve(design: MPCDesign, x0, reference: float | None = None, u_prev=None, solver: str = "CLARABEL",
                solver_opts: dict | None = None) -> CvxpySolution:
    """Build the cvxpy problem of ``design`` and solve it once at absolute state ``x0``."""
    return CvxpyMPC(design).solve(x0, reference=reference, u_prev=u_prev, solver=solver, solver_opts=solver_opts)


def cvxpy_first_move(design: MPCDesign, x0, reference: float | None = None, u_prev=None, solver: str = "CLARABEL",
                     solver_opts: dict | None = None) -> np.ndarray:
    """The first move (absolute input (n_u,)) of the MPC at ``x0``, solved by cvxpy
    (Clarabel at tight tolerance by default): the independent check of :class:`OsqpMPC`."""
    return cvxpy_solve(design, x0, reference=reference, u_prev=u_prev, solver=solver, solver_opts=solver_opts).u
