"""Linear MPC on a dual active-set solver of our own: the condensed QP, factorized at design time.

The problem is the one of :mod:`designs.mpc` (same :class:`~designs.mpc.MPCDesign`, same
scaling, same soft bounds with the exact L1 + L2 penalty). Condensing eliminates the states,
x̃_k = Φ_k x̃(t) + Γ_k ũ, so the decision vector is the N scaled moves ũ alone and the QP is

    minimize ½ ũᵀHũ + f(p)ᵀũ + Σ_i ρ₁σ_i + ρ₂σ_i²   s.t.  c_iᵀũ ≤ h_i(p) + e_i σ_i,  σ ≥ 0,

rows i: the force bounds, the rate bounds and the soft bounds of every stage (e_i = b̃_j on a
soft row, 0 on a hard one), p = (x̃(t), r, ũ_last, 1). H is constant, so everything that the
dual needs is computed here once: G = C H⁻¹ Cᵀ, H⁻¹Cᵀ, and the maps of p to the dual's linear
term w, to the unconstrained moves and to the predicted states. The slacks never become
variables: in the dual each soft row's multiplier has a breakpoint at ρ₁/e_i (below it the
bound holds exactly, above it the bound is violated by σ_i ∝ λ_i − ρ₁/e_i).

The solver (``designs/csrc/mpc_dual_as.c``, compiled at first use by :mod:`designs.native`)
is a primal active-set method on that dual, warm started from the previous multipliers
shifted by one stage; one ctypes call per step, into buffers allocated once. When the
unconstrained optimum (the LQR rollout, exact with the DARE terminal cost) violates no row it
returns it after one pass over the rows. If the kernel reports no solution, the sparse QP of
:func:`designs.mpc.build_qp` goes once to Clarabel, then ``on_failure`` applies (as mpc-osqp).
See designs/MPC.md for the choice of method and the measurements.
"""

from __future__ import annotations

import ctypes
import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.linalg as sla

from cosim.protocol import STATUS_OK, STATUS_OK_RETRY, ControlStep
from designs import native
from designs.mpc import ClarabelRetry, LinearMPCController, MPCDesign, QP_INFTY, build_qp, constraint_rows

#: Kernel statuses (``enum`` of designs/csrc/mpc_dual_as.c).
KERNEL_STATUS = {0: "solved", 1: "maximum iterations reached", 2: "infeasible", 3: "not finite"}

#: A row with this added to its w can never be violated: how the first rate row is switched
#: off before the first move is known.
_OFF = 1e30

#: Row blocks of the condensed QP, in order; each has one row per stage.
ROW_BLOCKS = ("input_upper", "input_lower", "rate_upper", "rate_lower", "soft_upper", "soft_lower")


@dataclass(frozen=True)
class CondensedQP:
    """The condensed MPC QP in the scaled moves ũ (N,), with parameter p = (x̃(t), r, ũ_last, 1).

    H (N, N) : Hessian of ½ũᵀHũ; f = Fp p
    C (m, N), h = Hp p : the rows c_iᵀũ ≤ h_i + e_i σ_i
    e (m,) : coefficient of the row's σ (0 on a hard row); σ costs ρ₁σ + ρ₂σ² (rho1, rho2)
    blocks : {name: slice of rows} for :data:`ROW_BLOCKS` present; the k-th row of a block
        belongs to stage k (inputs, rates: k = 0..N−1; soft rows: state x_{k+1}, per soft state)
    shift (m,) : the row whose previous multiplier warm starts row i (−1: none)
    Xp (n_xp, n_p + N) : predicted states [absolute units], stage by stage, = Xp [p; ũ]
    """

    H: np.ndarray
    Fp: np.ndarray
    C: np.ndarray
    Hp: np.ndarray
    e: np.ndarray
    rho1: float
    rho2: float
    blocks: dict
    shift: np.ndarray
    Xp: np.ndarray
    n_x: int

    @property
    def n(self) -> int:
        return self.H.shape[0]

    @property
    def m(self) -> int:
        return self.C.shape[0]

    @property
    def n_p(self) -> int:
        return self.Fp.shape[1]

    def parameter(self, xt0: np.ndarray, r: float, ut_last: float) -> np.ndarray:
        """p for the scaled state x̃(t), the reference deviation r and the scaled last input."""
        return np.concatenate([np.asarray(xt0, float), [r, ut_last, 1.0]])


def condense(design: MPCDesign) -> CondensedQP:
    """Eliminate the states of the scaled MPC QP of ``design`` (the cost of :func:`build_qp`)."""
    if design.n_u != 1:
        raise ValueError("condense: one control input expected")
    N, n_x = design.horizon, design.n_x
    Dx, Du = design.x_scale, design.u_scale
    A_t = design.model.A * (1.0 / Dx)[:, None] * Dx[None, :]
    B_t = (design.model.B * (1.0 / Dx)[:, None] * Du[None, :]).reshape(n_x)
    Q_t = design.Q * np.outer(Dx, Dx)
    S_t = design.S * np.outer(Dx, Dx)
    R_t = float(design.R[0, 0] * Du[0] ** 2)
    n_p = n_x + 3
    i_r, i_ul, i_one = n_x, n_x + 1, n_x + 2

    # x̃_k = Φ_k x̃0 + Γ_k ũ, k = 0..N
    Phi = np.zeros((N + 1, n_x, n_x))
    Gam = np.zeros((N + 1, n_x, N))
    Phi[0] = np.eye(n_x)
    for k in range(N):
        Phi[k + 1] = A_t @ Phi[k]
        Gam[k + 1] = A_t @ Gam[k]
        Gam[k + 1][:, k] = B_t
    # cost Σ (x̃_k − r̃e)ᵀW_k(x̃_k − r̃e) + R̃ũ_k², r̃ = r / Dx_pos: ½ũᵀHũ + (Fx x̃0 + Fr r)ᵀũ
    e_pos = design.reference_row() / Dx
    H = 2.0 * R_t * np.eye(N)
    Fp = np.zeros((N, n_p))
    for k in range(1, N + 1):
        W = S_t if k == N else Q_t
        GW = Gam[k].T @ W
        H += 2.0 * GW @ Gam[k]
        Fp[:, :n_x] += 2.0 * GW @ Phi[k]
        Fp[:, i_r] -= 2.0 * GW @ e_pos
    H = 0.5 * (H + H.T)

    rows_C, rows_H, rows_e, blocks, shift = [], [], [], {}, []

    def block(name: str, C_b: np.ndarray, H_b: np.ndarray, e_b: np.ndarray, per_stage: int) -> None:
        start = sum(len(c) for c in rows_C)
        count = C_b.shape[0]
        blocks[name] = slice(start, start + count)
        rows_C.append(C_b)
        rows_H.append(H_b)
        rows_e.append(e_b)
        stage_rows = count // per_stage
        for i in range(count):
            # row i of a block is stage i // per_stage; it inherits stage + 1's multiplier
            shift.append(start + i + per_stage if i // per_stage < stage_rows - 1 else -1)

    # hard force bounds: ũ_k ≤ ub, −ũ_k ≤ −lb
    u_op = float(design.model.u_op[0])
    ub, lb = (design.u_max - u_op) / Du[0], (design.u_min - u_op) / Du[0]
    I = np.eye(N)
    Hc = np.zeros((N, n_p))
    Hc[:, i_one] = ub
    block("input_upper", I, Hc, np.zeros(N), 1)
    Hc = np.zeros((N, n_p))
    Hc[:, i_one] = -lb
    block("input_lower", -I, Hc, np.zeros(N), 1)
    # hard rate bounds: ũ_k − ũ_{k−1} ≤ d, ũ_{−1} = ũ_last
    if design.du_max is not None:
        d = design.du_max / Du[0]
        D = I - np.eye(N, k=-1)
        Hc = np.zeros((N, n_p))
        Hc[:, i_one] = d
        Hc[0, i_ul] = 1.0
        block("rate_upper", D, Hc, np.zeros(N), 1)
        Hc = np.zeros((N, n_p))
        Hc[:, i_one] = d
        Hc[0, i_ul] = -1.0
        block("rate_lower", -D, Hc, np.zeros(N), 1)
    # bounded signals s̃_k = Cs x̃_k + Ds ũ_{k−1} at k = 1..N, in the sparse QP's
    # scaling: s̃ ≤ h̃i + w̃ σ and −s̃ ≤ −l̃o + w̃ σ (w̃ = 0 for a hard bound; an absent side is
    # QP_INFTY, a row that never binds)
    n_s = len(design.constraints)
    if n_s:
        Cs, Ds, lo_t, hi_t, w_t = constraint_rows(design)
        lo_t = np.maximum(lo_t, -QP_INFTY)
        hi_t = np.minimum(hi_t, QP_INFTY)
        for sign, name, limit in ((1.0, "soft_upper", hi_t), (-1.0, "soft_lower", -lo_t)):
            C_b = np.zeros((N * n_s, N))
            H_b = np.zeros((N * n_s, n_p))
            e_b = np.zeros(N * n_s)
            for k in range(1, N + 1):
                rows_k = Cs @ Gam[k]
                rows_k[:, k - 1] += Ds[:, 0]
                for r_ in range(n_s):
                    i = (k - 1) * n_s + r_
                    C_b[i] = sign * rows_k[r_]
                    H_b[i, :n_x] = -sign * (Cs[r_] @ Phi[k])
                    H_b[i, i_one] = limit[r_]
                    e_b[i] = w_t[r_]
            block(name, C_b, H_b, e_b, n_s)

    # predicted states in absolute units: x_op + Dx ⊙ (Φ_k x̃0 + Γ_k ũ)
    Xp = np.zeros(((N + 1) * n_x, n_p + N))
    for k in range(N + 1):
        rows = slice(k * n_x, (k + 1) * n_x)
        Xp[rows, :n_x] = Dx[:, None] * Phi[k]
        Xp[rows, i_one] = design.model.x_op
        Xp[rows, n_p:] = Dx[:, None] * Gam[k]
    return CondensedQP(H=H, Fp=Fp, C=np.vstack(rows_C), Hp=np.vstack(rows_H), e=np.concatenate(rows_e),
                       rho1=design.slack_l1, rho2=design.slack_l2, blocks=blocks,
                       shift=np.array(shift, dtype=np.int32), Xp=Xp, n_x=n_x)


def dual_variables(e: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict, dict]:
    """The kernel's variables for rows with σ coefficients ``e`` (m,): one per row (λ, or
    α ≤ ρ₁/e on a soft row), then one β per soft row. Returns vrow (n_v,: the row of each
    variable), vbeta (m,: a soft row's β, −1 for a hard row) and the kernel's work buffers
    (doubles, ints) by the names of ``mpc_das``."""
    m = e.size
    soft_rows = np.flatnonzero(e > 0)
    n_v = m + soft_rows.size
    vrow = np.ascontiguousarray(np.concatenate([np.arange(m), soft_rows]), dtype=np.int32)
    vbeta = np.full(m, -1, dtype=np.int32)
    vbeta[soft_rows] = m + np.arange(soft_rows.size, dtype=np.int32)
    work = {name: np.zeros(size) for name, size in
            (("x", n_v), ("x_prev", n_v), ("w", m), ("y", n_v), ("dir", n_v), ("L", n_v * n_v), ("grad", m))}
    iwork = {name: np.zeros(n_v, dtype=np.int32) for name in ("free_idx", "where")}
    return vrow, vbeta, work, iwork


def kernel_solve():
    """``mpc_das_solve(kernel*, p, w_add, warm, z, x_pred, info) -> status`` of the compiled
    kernel (designs/csrc/mpc_dual_as.c), its ctypes signature set."""
    fn = native.load("mpc_dual_as").mpc_das_solve
    fn.restype = ctypes.c_int
    fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int,
                   ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    return fn


class _Kernel(ctypes.Structure):
    """Mirror of ``mpc_das`` in designs/csrc/mpc_dual_as.c."""

    _fields_ = [("n", ctypes.c_int), ("m", ctypes.c_int), ("n_p", ctypes.c_int), ("n_xp", ctypes.c_int),
                ("max_iter", ctypes.c_int), ("tol", ctypes.c_double)] + [
                   (name, ctypes.c_void_p) for name in
                   ("G", "Wp", "Zp", "Yt", "Xp", "brk", "curv", "sgain", "shift")] + [
                ("n_v", ctypes.c_int)] + [
                   (name, ctypes.c_void_p) for name in
                   ("vrow", "vbeta", "x", "x_prev", "w", "y", "dir", "L", "grad", "free_idx", "where")]


@dataclass(frozen=True)
class DualData:
    """The design-time arrays of the dual (C-contiguous, as the kernel reads them)."""

    G: np.ndarray
    Wp: np.ndarray
    Zp: np.ndarray
    Yt: np.ndarray
    brk: np.ndarray
    curv: np.ndarray
    sgain: np.ndarray


def dual_data(cq: CondensedQP) -> DualData:
    """G = C H⁻¹ Cᵀ, w = (Hp + C H⁻¹ Fp) p, z_unconstrained = −H⁻¹Fp p, H⁻¹Cᵀ, breakpoints."""
    if cq.rho2 <= 0.0 and np.any(cq.e > 0):
        raise ValueError("slack_l2 must be > 0 for the active-set MPC (its soft rows need ρ₂ > 0)")
    cho = sla.cho_factor(cq.H, lower=True)
    Y = sla.cho_solve(cho, cq.C.T)                  # H⁻¹Cᵀ (n, m)
    HiF = sla.cho_solve(cho, cq.Fp)                 # H⁻¹Fp (n, n_p)
    G = cq.C @ Y
    G = 0.5 * (G + G.T)
    soft = cq.e > 0
    e = np.where(soft, cq.e, 1.0)
    brk = np.where(soft, cq.rho1 / e, np.inf)
    rho2 = cq.rho2 if cq.rho2 > 0 else 1.0
    curv = np.where(soft, e**2 / (2.0 * rho2), 0.0)
    sgain = np.where(soft, e / (2.0 * rho2), 0.0)
    c = np.ascontiguousarray
    return DualData(G=c(G), Wp=c(cq.Hp + cq.C @ HiF), Zp=c(-HiF), Yt=c(Y.T), brk=c(brk), curv=c(curv),
                    sgain=c(sgain))


class ActiveSetMPC(LinearMPCController):
    """Constrained linear MPC (see :mod:`designs.mpc`) on the condensed dual active-set kernel.

    Parameters
    ----------
    design : MPCDesign (slack_l2 > 0 when there are soft bounds)
    reference : setpoint of the reference state as a function of time [s], held over the horizon
    on_failure : "raise", "hold_last" or "fallback_lqr", as :class:`designs.mpc_osqp.OsqpMPC`
    max_iter : active-set iterations per step before the kernel gives up (then the Clarabel
        retry, then ``on_failure``)
    tol : largest accepted violation of a row in the scaled units (1 = u_scale N or the
        state's x_scale)
    retry : solve the sparse QP with Clarabel when the kernel returns no solution

    ``step(t, y)`` takes the full state in design order and returns a ControlStep whose extras
    hold ``iterations`` (active-set iterations), ``solver_status``, ``solver`` ("active-set",
    "clarabel" or "none"), ``x_pred``, ``slack_max``, ``violation_now``, ``active_rows``
    (size of the final free set).
    """

    solver_label = "active-set"

    def __init__(self, design: MPCDesign, reference: Callable[[float], float] | None = None,
                 on_failure: str = "fallback_lqr", max_iter: int = 1000, tol: float = 1e-10,
                 retry: bool = True) -> None:
        super().__init__(design, reference, on_failure)
        if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
            raise ValueError(f"max_iter must be an integer >= 1, got {max_iter!r}")
        if not (isinstance(tol, (int, float)) and math.isfinite(tol) and tol > 0):
            raise ValueError(f"tol must be a positive number, got {tol!r}")
        self.cq = cq = condense(design)
        self.dual = dd = dual_data(cq)
        self._fn = kernel_solve()
        n, m = cq.n, cq.m
        self._n_xp = cq.Xp.shape[0]
        self._Xp = np.ascontiguousarray(cq.Xp)
        self._shift = np.ascontiguousarray(cq.shift, dtype=np.int32)
        self._vrow, self._vbeta, self._work, self._iwork = dual_variables(cq.e)
        n_v = self._vrow.size
        k = self._kernel = _Kernel()
        k.n, k.m, k.n_p, k.n_xp, k.max_iter, k.tol = n, m, cq.n_p, self._n_xp, int(max_iter), float(tol)
        k.n_v = n_v
        k.vrow = self._vrow.ctypes.data
        k.vbeta = self._vbeta.ctypes.data
        for name in ("G", "Wp", "Zp", "Yt", "brk", "curv", "sgain"):
            setattr(k, name, getattr(dd, name).ctypes.data)
        k.Xp = self._Xp.ctypes.data
        k.shift = self._shift.ctypes.data
        for name, arr in {**self._work, **self._iwork}.items():
            setattr(k, name, arr.ctypes.data)
        self._kernel_ptr = ctypes.addressof(k)
        # per-step buffers
        self._p = np.zeros(cq.n_p)
        self._p[-1] = 1.0
        self._z = np.zeros(n)
        self._info = np.zeros(3)
        self._w_on = np.zeros(m)
        self._w_first = np.zeros(m)          # before the first move: the first rate rows off
        for name in ("rate_upper", "rate_lower"):
            if name in cq.blocks:
                self._w_first[cq.blocks[name].start] = _OFF
        self._ptr = {name: arr.ctypes.data for name, arr in
                     (("p", self._p), ("z", self._z), ("info", self._info), ("w_on", self._w_on),
                      ("w_first", self._w_first))}
        self._n_x = cq.n_x
        self._ut_scale = 1.0 / float(design.u_scale[0])
        self._u_scale = float(design.u_scale[0])
        self._xp_shape = (design.horizon + 1, design.n_x)
        self._has_rate = design.du_max is not None
        self._retry_qp = build_qp(design) if retry else None
        self._retry = ClarabelRetry(self._retry_qp.P, self._retry_qp.A) if retry else None
        self.reset()

    # ---- Controller protocol -------------------------------------------------------------
    def reset(self) -> None:
        """Cold start: no multipliers, no last input."""
        self._warm = 0
        self._work["x_prev"][:] = 0.0
        self._forget_inputs()

    def step(self, t: float, y) -> ControlStep:
        return self._step(t, y, self._warm)

    def set_multipliers(self, lam: np.ndarray) -> None:
        """Start the next step from the row multipliers ``lam`` (m,) ≥ 0 of the condensed rows
        (:attr:`CondensedQP.blocks` order), unshifted: how another solver's approximate duals
        seed an exact active-set solve."""
        lam = np.maximum(np.asarray(lam, float).reshape(-1), 0.0)
        xp = self._work["x_prev"]
        m = self.cq.m
        alpha = np.minimum(lam, self.dual.brk)
        xp[:m] = alpha
        beta_rows = self._vrow[m:]
        xp[m:] = lam[beta_rows] - alpha[beta_rows]
        self._warm = 2

    def _step(self, t: float, y, warm: int) -> ControlStep:
        t0 = time.perf_counter()
        y = np.asarray(y, dtype=float)
        x0 = y - self._x_op
        if not math.isfinite(x0.sum()):
            return self._failure(t0, x0, "non-finite state", -1)
        p = self._p
        n_x = self._n_x
        np.multiply(x0, self._inv_xs, out=p[:n_x])
        r_abs, r = self._reference_dev(t)
        p[n_x] = r
        w_add = self._ptr["w_on"]
        if self._has_rate:
            last = self._last_input()
            if last is None:
                w_add = self._ptr["w_first"]
                p[n_x + 1] = 0.0
            else:
                p[n_x + 1] = (last.item(0) - self._u_op.item(0)) * self._ut_scale
        x_pred = np.empty(self._xp_shape)
        code = self._fn(self._kernel_ptr, self._ptr["p"], w_add, warm, self._ptr["z"],
                        x_pred.ctypes.data, self._ptr["info"])
        info = self._info
        iterations = int(info[0])
        if code == 0:
            self._warm = 1
            # the force bound holds exactly at the optimum; the clip removes rounding (~1e-15 N)
            u_cmd = np.clip(self._u_op + self._z[0] * self._u_scale, self.design.u_min, self.design.u_max)
            extras = {"iterations": iterations, "solver_status": "solved", "solver": self.solver_label,
                      "x_pred": x_pred, "slack_max": info.item(1), "violation_now": self._violation(y),
                      "active_rows": int(info[2])}
            return self._solved(t0, u_cmd, STATUS_OK, extras, r_abs)
        self._warm = 0
        status = KERNEL_STATUS.get(code, f"status {code}")
        if self._retry is None:
            return self._failure(t0, x0, status, iterations)
        return self._clarabel(t0, x0, y, r, r_abs, status, iterations)

    # ---- helpers --------------------------------------------------------------------------
    def _clarabel(self, t0, x0, y, r, r_abs, status, iterations) -> ControlStep:
        """The sparse QP of :func:`build_qp` at this state, solved by Clarabel."""
        qp, L, d = self._retry_qp, self._retry_qp.layout, self.design
        l = np.clip(qp.l, -QP_INFTY, QP_INFTY)
        u = np.clip(qp.u, -QP_INFTY, QP_INFTY)
        xt0 = x0 * self._inv_xs
        l[L.row_initial()] = xt0
        u[L.row_initial()] = xt0
        last = self._last_input()
        if L.has_rate and last is not None:
            c = (last - self._u_op) / d.u_scale
            lim = d.du_max / d.u_scale
            l[L.row_rate(0)] = c - lim
            u[L.row_rate(0)] = c + lim
        q = qp.q0 + qp.q_ref.sum(axis=1) * r
        try:
            solved, r_status, _, z, _ = self._retry.solve(q, l, u)
        except Exception as exc:   # noqa: BLE001 -- a solver fault is a failed solve, not a crash
            solved, r_status = False, f"exception: {exc}"
        status = f"active-set: {status}; clarabel: {r_status}"
        if not solved:
            return self._failure(t0, x0, status, iterations)
        u_cmd = self._u_op + z[L.u(0)] * d.u_scale
        x_pred = z[L.x_all()].reshape(self._xp_shape) * d.x_scale + self._x_op
        slack = z[L.slack_all()]
        extras = {"iterations": int(iterations), "solver_status": status, "solver": "clarabel",
                  "x_pred": x_pred, "slack_max": float(slack.max()) * d.slack_scale if slack.size else 0.0,
                  "violation_now": self._violation(y), "active_rows": -1}
        return self._solved(t0, u_cmd, STATUS_OK_RETRY, extras, r_abs)
