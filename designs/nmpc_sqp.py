"""SQP of our own for the NMPC: condensed exact-Hessian QPs solved by the active-set kernel.

The NLP is :mod:`designs.nmpc_casadi`'s, in its scaled variables, with the states eliminated
(single shooting: x̃_{k+1} = F(x̃_k, ũ_k), x̃_0 the measured state), so the decision vector is
the N moves ũ and the soft bounds are rows on the predicted states::

    minimize   J(ũ) + Σ_i ρ₁σ_i + ρ₂σ_i²
    subject to ũ_min ≤ ũ_k ≤ ũ_max,  |ũ_k − ũ_{k−1}| ≤ dF̃ (optional, ũ_{−1} the last input),
               ±(x̃_{k,j}(ũ) − x̃_op,j) ≤ b̃_j (1 + σ_i),  σ ≥ 0

with J the NMPC's cost. It has the optimum of the multiple-shooting NLP (the same problem with
the dynamics as equality constraints), and the rows of the linear MPC's condensed QP
(:func:`designs.mpc_active_set.condense`): the same blocks in the same order, so the dual
active-set kernel of ``designs/csrc/mpc_dual_as.c`` solves each SQP subproblem, warm started
from the previous subproblem's multipliers (within a sample) or from the previous sample's,
shifted by one stage.

One SQP iteration at ũ, with multipliers ν of the soft rows (upper minus lower):

1. rollout and stage Jacobians [A_k B_k] = ∂F/∂(x̃, ũ) at (x̃_k, ũ_k): one call of a CasADi
   fold generated as C (:func:`designs.native.compile_casadi`);
2. in C (``designs/csrc/nmpc_condense.c``): sensitivities Γ_k = ∂x̃_k/∂ũ (Γ_0 = 0,
   Γ_{k+1} = A_k Γ_k + B_k e_kᵀ), the gradient g = ∇J, the soft rows' Jacobian (rows of Γ_k)
   and the costates λ_N = ∇_x l_N + ν_N, λ_k = ∇_x l_k + ν_k + A_kᵀλ_{k+1};
3. the stage Hessians ∇²_{(x,u)}(λ_{k+1}ᵀF) (a generated CasADi map), then in C the exact
   Hessian of the Lagrangian J + νᵀs(ũ),
   H = Σ_k T_kᵀ (∇²(λ_{k+1}ᵀF) + ∇²l_k) T_k + Γ_NᵀS̃Γ_N, T_k = [Γ_k; e_kᵀ],
   made definite where it is not (:meth:`CondensedSQP._factor_and_dual`: μ(c_iᵀd − h_i)² on
   the rows taken as active, which is zero there, then mirrored eigenvalues), and the
   kernel's data G = C H⁻¹Cᵀ, w, H⁻¹Cᵀ from the distinct rows;
4. the QP in the step d, ½dᵀHd + gᵀd + Σ ρ₁σ + ρ₂σ² over the linearized rows, by the kernel;
5. a backtracking line search on the exact penalty function J(ũ) + Σ_i ρ₁σ_i(ũ) + ρ₂σ_i(ũ)²
   (the NLP itself with σ eliminated), from the full step.

It stops when a full step ends at a KKT point (:meth:`CondensedSQP._kkt_point`: CasADi's
stationarity and primal tests at CasADi's tolerances) or is shorter than ``tol_step``.
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from designs import native
from designs.mpc_active_set import _OFF, _Kernel, condense, dual_data, dual_variables, kernel_solve

#: Status of a converged solve (the name CasADi's SQP gives it, so statuses read alike).
SOLVED = "Solve_Succeeded"

#: Default stop: a full step no longer than this in the scaled moves (ũ = u / u_scale).
TOL_STEP = 1e-6

#: A scaled move this close to its bound counts as at the bound.
BOUND_TOL = 1e-9

#: Stop tests at a full step (as designs.nmpc_casadi.SQP_TOL_DU and SQP_TOL_PR): stationarity
#: of the Lagrangian and the soft rows' departure from their linearization, scaled units.
TOL_DU = 1e-6
TOL_PR = 1e-8

#: Weight of the convexification on the active rows, relative to the largest diagonal entry
#: of the Hessian, when weight 1 leaves it indefinite: large enough that the free moves'
#: curvature decides definiteness (NonlinearMPC at the Monte Carlo swing state needs it).
CONVEX_WEIGHT = 100.0

#: SQP iterations (QPs) per sample before the solve is reported as failed.
MAX_ITER = 30

#: Backtracking: sufficient-decrease constant and the smallest step tried.
ARMIJO = 1e-4
ALPHA_MIN = 1e-6


@dataclass
class SQPResult:
    """One solve: ``ok``; ``status`` text; ``iterations`` (QPs); ``u`` the scaled moves (N,);
    ``X`` the scaled predicted states (N+1, n_x); ``sigma_max`` the largest fractional
    violation of a soft bound over the prediction."""

    ok: bool
    status: str
    iterations: int
    u: np.ndarray
    X: np.ndarray
    sigma_max: float


class CondensedSQP:
    """The SQP above for one NMPC problem (see the module docstring).

    Parameters
    ----------
    F : CasADi Function (x̃ (n_x,), ũ (1,)) → x̃⁺, the scaled interval map; must expand to SX
    design : the :class:`~designs.mpc.MPCDesign` whose rows (blocks, order, soft bounds,
        slack penalty, scaling) the problem has
    Qt, St : (n_x, n_x) scaled stage and terminal weights; Rt : scaled input weight
    xop_t : scaled operating point (n_x,); uop_t : scaled operating input
    ipos : index of the position state (the reference moves it)
    ut_min, ut_max : scaled input bounds; dut : scaled rate bound or None
    tol_step : a full step this short (scaled moves) ends the solve
    max_iter : QPs per solve before it is reported as failed
    kernel_tol : the QP kernel's tolerance on a row's violation (scaled units)

    ``solve`` returns an :class:`SQPResult`; the kernel's multipliers are kept between calls
    (the next sample shifts them) until :meth:`reset`.
    """

    def __init__(self, F: ca.Function, design, Qt, St, Rt: float, xop_t, uop_t: float, ipos: int,
                 ut_min: float, ut_max: float, dut: float | None, *, tol_step: float = TOL_STEP,
                 max_iter: int = MAX_ITER, kernel_tol: float = 1e-10) -> None:
        if not (isinstance(tol_step, (int, float)) and math.isfinite(tol_step) and tol_step > 0):
            raise ValueError(f"tol_step must be a positive number, got {tol_step!r}")
        self.N = N = design.horizon
        self.n = n = design.n_x
        self.Qt2 = 2.0 * np.asarray(Qt, float)
        self.St2 = 2.0 * np.asarray(St, float)
        self.Rt = float(Rt)
        self.xop_t = np.asarray(xop_t, float)
        self.uop_t = float(uop_t)
        self.ipos = int(ipos)
        self.ut_min, self.ut_max = float(ut_min), float(ut_max)
        self.dut = dut
        self.tol_step, self.max_iter = float(tol_step), int(max_iter)
        self.soft = np.asarray(design.soft_index, dtype=int)
        self.n_s = n_s = self.soft.size
        self.bt = np.asarray(design.soft_bound, float) / np.asarray(design.x_scale, float)[self.soft]
        self.rho1, self.rho2 = float(design.slack_l1), float(design.slack_l2)
        self._build_functions(F)

        # the rows: the linear design's condensed QP gives the layout, e and the shift map
        cq = condense(design)
        self.blocks = cq.blocks
        m = self.m = cq.m
        self._C = np.ascontiguousarray(cq.C.copy())          # input and rate rows stay as they are
        self._soft_up = cq.blocks.get("soft_upper")
        self._soft_lo = cq.blocks.get("soft_lower")
        dd = dual_data(cq)            # the breakpoints and curvatures of the soft rows (ρ₂ > 0 checked)
        self._brk, self._curv, self._sgain = dd.brk, dd.curv, dd.sgain
        self._shift = np.ascontiguousarray(cq.shift, dtype=np.int32)
        self._vrow, self._vbeta, self._work, self._iwork = dual_variables(cq.e)
        n_v = self._vrow.size
        # kernel data rewritten every iteration, in place (the kernel keeps the pointers)
        self._G = np.zeros((m, m))
        self._Wp = np.zeros((m, 1))
        self._Zp = np.zeros((N, 1))
        self._Yt = np.zeros((m, N))
        self._Xp = np.zeros((1, 1 + N))
        k = self._kernel = _Kernel()
        k.n, k.m, k.n_p, k.n_xp, k.max_iter, k.tol = N, m, 1, 0, 1000, float(kernel_tol)
        k.n_v = n_v
        for name, arr in (("G", self._G), ("Wp", self._Wp), ("Zp", self._Zp), ("Yt", self._Yt),
                          ("Xp", self._Xp), ("brk", self._brk), ("curv", self._curv), ("sgain", self._sgain),
                          ("shift", self._shift), ("vrow", self._vrow), ("vbeta", self._vbeta)):
            setattr(k, name, arr.ctypes.data)
        for name, arr in {**self._work, **self._iwork}.items():
            setattr(k, name, arr.ctypes.data)
        self._kernel_ptr = ctypes.addressof(k)
        self._fn = kernel_solve()
        self._one = np.ones(1)
        self._d = np.zeros(N)
        self._info = np.zeros(3)
        self._xdummy = np.zeros(1)
        self._w_on = np.zeros(m)
        self._w_first = np.zeros(m)
        for name in ("rate_upper", "rate_lower"):
            if name in self.blocks:
                self._w_first[self.blocks[name].start] = _OFF
        self._have_duals = False
        self._build_condensing()
        self._duals_own = False

    def _build_condensing(self) -> None:
        """Buffers and ctypes argument lists of designs/csrc/nmpc_condense.c, set up once."""
        N, n, n_s, m = self.N, self.n, self.n_s, self.m
        rate = self.dut is not None
        r = N + (N if rate else 0) + N * n_s              # distinct rows: I, D, soft (Js)
        V = np.zeros((r, N))
        V[:N] = np.eye(N)
        if rate:
            V[N:2 * N] = np.eye(N) - np.eye(N, k=-1)
        off = N + (N if rate else 0)
        self._soft_v = slice(off, r)
        urow = np.zeros(m, dtype=np.int32)
        sign = np.zeros(m)
        for name, base, sg in (("input_upper", 0, 1.0), ("input_lower", 0, -1.0), ("rate_upper", N, 1.0),
                               ("rate_lower", N, -1.0), ("soft_upper", off, 1.0), ("soft_lower", off, -1.0)):
            if name in self.blocks:
                sl = self.blocks[name]
                urow[sl] = base + np.arange(sl.stop - sl.start)
                sign[sl] = sg
        # the constant rows are those of the linear condensed QP
        hard = np.concatenate([np.arange(self.blocks[k].start, self.blocks[k].stop) for k in
                               ("input_upper", "input_lower", "rate_upper", "rate_lower") if k in self.blocks])
        if not np.array_equal(self._C[hard], sign[hard, None] * V[urow[hard]]):
            raise AssertionError("the row layout of designs.mpc_active_set.condense changed")
        c = np.ascontiguousarray
        b = self._buf = {
            "X": np.zeros((N + 1, n)), "u": np.zeros(N), "xref": np.zeros(n), "nu": np.zeros(max(N * n_s, 1)),
            "Gam": np.zeros((N + 1, n, N)), "g": np.zeros(N), "costate": np.zeros((N + 1, n)),
            "M": np.zeros((N, n + 1, n + 1)), "h": np.zeros(m), "act_w": np.zeros(r), "act_h": np.zeros(r),
            "act_w_bounds": np.zeros(r), "act_h_bounds": np.zeros(r), "act_w_all": np.zeros(r), "act_h_all": np.zeros(r),
            "V": V, "urow": urow, "sign": sign, "soft": c(self.soft, dtype=np.int32),
            "Q2": c(self.Qt2), "S2": c(self.St2),
            "H": np.zeros((N, N)), "L": np.zeros((N, N)), "Hinv": np.zeros((N, N)), "Z": np.zeros((r, N)),
            "Gu": np.zeros((r, r)), "P": np.zeros((n + 1, N)), "tmp": np.zeros(2 * N + r)}
        self._Mq = np.zeros((N, n + 1, n + 1))
        self._Mq[1:, :n, :n] = self.Qt2
        self._Mq[:, n, n] = 2.0 * self.Rt
        lib = native.load("nmpc_condense")
        P, I, D = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
        sens = lib.nmpc_sensitivities
        sens.restype = None
        sens.argtypes = [I, I, I, P, P, P, P, P, P, P, D, D, P, P, P, P, P]
        ptr = lambda a: a.ctypes.data    # noqa: E731
        self._sens = sens
        self._sens_args = (N, n, n_s, ptr(b["soft"]), ptr(b["X"]), self._f_roll_jac.outputs[1].ctypes.data,
                           ptr(b["u"]), ptr(b["xref"]), ptr(b["Q2"]), ptr(b["S2"]), 2.0 * self.Rt, self.uop_t,
                           ptr(b["nu"]), ptr(b["Gam"]), ptr(b["g"]), ptr(V) + off * N * 8, ptr(b["costate"]))
        hess = lib.nmpc_hessian
        hess.restype = ctypes.c_double
        hess.argtypes = [I, I, P, P, P, I, P, P, D, P, P]
        self._hessian = hess
        self._hessian_args = (N, n, ptr(b["Gam"]), ptr(b["M"]), ptr(b["S2"]), r, ptr(V), ptr(b["act_w"]),
                              CONVEX_WEIGHT, ptr(b["H"]), ptr(b["P"]))
        dual = lib.nmpc_dual_data
        dual.restype = ctypes.c_int
        dual.argtypes = [I, P, D, I, P, P, I, P, P, P, P, P, P, P, P, P, P, P, P, P]
        self._dual = dual
        self._dual_head = (N, ptr(b["H"]))
        self._dual_tail = (r, ptr(V), ptr(b["act_h"]), m, ptr(urow), ptr(sign), ptr(b["h"]), ptr(b["g"]),
                           ptr(self._G), ptr(self._Wp), ptr(self._Zp), ptr(self._Yt),
                           ptr(b["L"]), ptr(b["Hinv"]), ptr(b["Z"]), ptr(b["Gu"]), ptr(b["tmp"]))

    # ---- CasADi functions, generated as C once ----------------------------------------------
    def _build_functions(self, F: ca.Function) -> None:
        """Three functions of the stage map, compiled together (designs.native.compile_casadi):
        the rollout with the stage Jacobians (a fold over the N stages), the rollout alone
        (line search), and the stage Hessians ∇²(λᵀF) (a map over the stages)."""
        N, n = self.N, self.n
        xs = ca.SX.sym("x", n)
        us = ca.SX.sym("u", 1)
        lam = ca.SX.sym("lam", n)
        xu = ca.vertcat(xs, us)
        fx = F(xs, us)
        stage = ca.Function("nmpc_stage", [xs, us], [fx, ca.densify(ca.jacobian(fx, xu))])
        step = ca.Function("nmpc_step", [xs, us], [fx])
        hess = ca.Function("nmpc_stage_hess1", [xs, us, lam], [ca.densify(ca.hessian(ca.dot(lam, fx), xu)[0])])
        x0 = ca.MX.sym("x0", n)
        U = ca.MX.sym("U", 1, N)
        Xk = ca.MX.sym("X", n, N)
        Lk = ca.MX.sym("L", n, N)
        # named wrappers: CasADi may name a fold or a map after its parts
        fns = [ca.Function("nmpc_rollout_jac", [x0, U], stage.mapaccum(N)(x0, U)),
               ca.Function("nmpc_rollout", [x0, U], [step.mapaccum(N)(x0, U)]),
               ca.Function("nmpc_stage_hess", [Xk, U, Lk], [hess.map(N)(Xk, U, Lk)])]
        from designs.native import compile_casadi

        compiled = compile_casadi("nmpc_sqp", fns)
        self._f_roll_jac = compiled["nmpc_rollout_jac"]      # in (x0 (1, n), U (N, 1)) out (X (N, n), AB (N(n+1), n))
        self._f_roll = compiled["nmpc_rollout"]              # in (x0, U) out X (N, n)
        self._f_hess = compiled["nmpc_stage_hess"]           # in (X_k (N, n), U (N, 1), Λ (N, n)) out (N(n+1), n+1)

    # ---- pieces --------------------------------------------------------------------------------
    def _cost_and_soft(self, X: np.ndarray, u: np.ndarray, xref: np.ndarray):
        """J at the rollout X (N+1, n) and the soft deviations s (N, n_s)."""
        dev = X - xref
        J = float(np.einsum("ki,ij,kj->", dev[:-1], self.Qt2, dev[:-1])) * 0.5
        J += 0.5 * float(dev[-1] @ self.St2 @ dev[-1])
        du = u - self.uop_t
        J += self.Rt * float(du @ du)
        return J, X[1:, self.soft] - self.xop_t[self.soft]

    def _penalty(self, s: np.ndarray) -> float:
        """Σ ρ₁σ + ρ₂σ² with σ = max(0, |s| / b̃ − 1) (the smaller side is never violated)."""
        if not self.n_s:
            return 0.0
        sig = np.maximum(np.abs(s) / self.bt - 1.0, 0.0)
        return float(self.rho1 * sig.sum() + self.rho2 * (sig * sig).sum())

    def _rollout(self, u: np.ndarray, x0: np.ndarray, with_jac: bool) -> np.ndarray:
        """X (N+1, n) from x̃_0 under the moves ``u``; with the stage Jacobians in
        ``self._f_roll_jac.outputs[1]`` when ``with_jac``."""
        f = self._f_roll_jac if with_jac else self._f_roll
        f.inputs[0][0] = x0
        f.inputs[1][:, 0] = u
        f()
        X = np.empty((self.N + 1, self.n))
        X[0] = x0
        X[1:] = f.outputs[0]
        return X

    def merit(self, u: np.ndarray, x0: np.ndarray, xref: np.ndarray) -> tuple[float, np.ndarray]:
        """The exact penalty function J(ũ) + Σ ρ₁σ + ρ₂σ² and the rollout it came from."""
        X = self._rollout(u, x0, with_jac=False)
        J, s = self._cost_and_soft(X, u, xref)
        return J + self._penalty(s), X

    def reset(self) -> None:
        """Forget the multipliers: the next solve starts the kernel cold."""
        self._have_duals = False
        self._duals_own = False
        self._work["x_prev"][:] = 0.0

    def set_row_multipliers(self, x_prev: np.ndarray) -> None:
        """Start the next solve from the kernel variables ``x_prev`` (the linear MPC kernel's:
        the same rows), unshifted."""
        self._work["x_prev"][:] = x_prev
        self._have_duals = True
        self._duals_own = True

    def _row_lambdas(self) -> tuple[np.ndarray, np.ndarray]:
        """λ of every row (α + β on a soft row) from the kernel's last solution, and whether
        the row is violated (β > 0: its slack is positive)."""
        x = self._work["x_prev"]
        lam = x[: self.m].copy()
        violated = np.zeros(self.m, dtype=bool)
        beta = self._vbeta >= 0
        lam[beta] += x[self._vbeta[beta]]
        violated[beta] = x[self._vbeta[beta]] > 0.0
        return lam, violated

    def derivatives(self, u: np.ndarray, x0: np.ndarray, r_t: float, nu: np.ndarray):
        """The condensed quantities at the moves ``u`` (N,) from the scaled state ``x0``, with
        soft multipliers ``nu`` (N, n_s) (upper minus lower row): J, ∇J (N,), the soft rows'
        values s (N, n_s) and Jacobian (N·n_s, N), and the exact Hessian of J + νᵀs (N, N),
        unconvexified. What one SQP iteration computes, for checks against another method."""
        N, n, n_s = self.N, self.n, self.n_s
        b = self._buf
        xref = self.xop_t.copy()
        xref[self.ipos] = r_t
        u = np.asarray(u, float)
        X = self._rollout(u, np.asarray(x0, float), with_jac=True)
        b["X"][:] = X
        b["u"][:] = u
        b["xref"][:] = xref
        if n_s:
            b["nu"][:] = np.asarray(nu, float).reshape(-1)
        self._sens(*self._sens_args)
        fh = self._f_hess
        fh.inputs[0][:] = X[:-1]
        fh.inputs[1][:, 0] = u
        fh.inputs[2][:] = b["costate"][1:]
        fh()
        np.add(fh.outputs[0].reshape(N, n + 1, n + 1), self._Mq, out=b["M"])
        b["act_w"][:] = 0.0
        self._hessian(*self._hessian_args[:8], 1.0, *self._hessian_args[9:])
        J, s = self._cost_and_soft(X, u, xref)
        return J, b["g"].copy(), s, b["V"][self._soft_v].copy(), b["H"].copy()

    # ---- the solve -------------------------------------------------------------------------------
    def solve(self, x0: np.ndarray, r_t: float, u_guess: np.ndarray, ut_last: float | None,
              shifted_duals: bool) -> SQPResult:
        """Solve from the scaled state ``x0`` with the scaled position reference ``r_t``,
        starting at the moves ``u_guess`` (N,). ``ut_last`` is the scaled last input (None:
        not known, the first rate rows are off). ``shifted_duals``: the stored multipliers are
        the previous sample's (shift them) unless :meth:`set_row_multipliers` gave this
        problem's own."""
        N, n, m, n_s = self.N, self.n, self.m, self.n_s
        b = self._buf
        xref = b["xref"]
        xref[:] = self.xop_t
        xref[self.ipos] = r_t
        x0 = np.asarray(x0, float)
        u = np.clip(np.asarray(u_guess, float), self.ut_min, self.ut_max)
        warm = 0
        if self._have_duals:
            warm = 1 if shifted_duals and not self._duals_own else 2
        self._duals_own = False
        w_add = self._w_on.ctypes.data if (self.dut is None or ut_last is not None) else self._w_first.ctypes.data
        status = "Maximum_Iterations_Exceeded"
        it = 0
        merit_u = None
        X = self._rollout(u, x0, with_jac=True)
        lam, violated = self._row_lambdas() if self._have_duals else (np.zeros(m), np.zeros(m, dtype=bool))
        if warm == 1:
            src = np.maximum(self._shift, 0)
            lam = np.where(self._shift >= 0, lam[src], 0.0)
            violated = np.where(self._shift >= 0, violated[src], False)
        AB = self._f_roll_jac.outputs[1]
        fh = self._f_hess
        Js = b["V"][self._soft_v]                     # a view: the sensitivities write the soft rows there
        s_lin = None
        while it < self.max_iter:
            it += 1
            if n_s:
                b["nu"][:] = (lam[self._soft_up] - lam[self._soft_lo])
            b["X"][:] = X
            b["u"][:] = u
            self._sens(*self._sens_args)
            J, s = self._cost_and_soft(X, u, xref)
            if merit_u is None:
                merit_u = J + self._penalty(s)
            if s_lin is not None and self._kkt_point(s, s_lin, lam):
                status = SOLVED
                it -= 1                       # no QP at this iterate
                break
            fh.inputs[0][:] = X[:-1]
            fh.inputs[1][:, 0] = u
            fh.inputs[2][:] = b["costate"][1:]
            fh()
            np.add(fh.outputs[0].reshape(N, n + 1, n + 1), self._Mq, out=b["M"])
            b["h"][:] = self._rows_rhs(u, s, ut_last)
            self._active_rows(u, lam, violated)
            if not self._factor_and_dual():
                status = "Hessian not positive definite"
                break
            code = self._fn(self._kernel_ptr, self._one.ctypes.data, w_add, warm, self._d.ctypes.data,
                            self._xdummy.ctypes.data, self._info.ctypes.data)
            if code != 0:
                status = f"QP: kernel status {code}"
                self._have_duals = False
                break
            self._have_duals = True
            warm = 2
            lam, violated = self._row_lambdas()
            d = self._d
            step = float(np.abs(d).max())
            if step <= self.tol_step:
                # a step this short is taken whole: the merit changes by rounding only
                u = np.clip(u + d, self.ut_min, self.ut_max)
                X = X + np.einsum("kin,n->ki", b["Gam"], d)        # first order; the error is O(‖d‖²)
                status = SOLVED
                break
            # line search on the exact penalty function
            g = b["g"]
            s_step = s + (Js @ d).reshape(s.shape) if n_s else s
            pred = float(g @ d) + self._penalty(s_step) - self._penalty(s)
            alpha = 1.0
            while True:
                u_try = np.clip(u + alpha * d, self.ut_min, self.ut_max)
                merit_try, X_try = self.merit(u_try, x0, xref)
                if merit_try <= merit_u + ARMIJO * alpha * min(pred, 0.0) or alpha <= ALPHA_MIN:
                    break
                alpha *= 0.5
            u = u_try
            merit_u = merit_try
            X = self._rollout(u, x0, with_jac=True)
            s_lin = s_step if alpha == 1.0 else None     # a full step: test the KKT conditions there
        ok = status == SOLVED
        _, s = self._cost_and_soft(X, u, xref)
        sig = np.maximum(np.abs(s) / self.bt - 1.0, 0.0) if n_s else np.zeros(0)
        return SQPResult(ok=ok, status=status, iterations=it, u=u, X=X,
                         sigma_max=float(sig.max()) if sig.size else 0.0)

    def _factor_and_dual(self) -> bool:
        """Assemble H, make it definite and compute the kernel's data; False if that fails.

        In order, until H is definite: the force bounds the moves sit on convexified with
        weight 1 (relative to max |H_ii|); every active row with weight 1; every active row with
        :data:`CONVEX_WEIGHT`, which decouples the moves held by their rows from the free ones;
        the eigenvalues mirrored (:func:`_mirror`). A weight slows only the moves whose rows
        leave the active set, so the least that works is used."""
        b = self._buf
        mu = 1.0
        for rows, weight in (("bounds", 1.0), ("all", 1.0), ("all", CONVEX_WEIGHT)):
            b["act_w"][:] = b[f"act_w_{rows}"]
            b["act_h"][:] = b[f"act_h_{rows}"]
            mu = self._hessian(*self._hessian_args[:8], weight, *self._hessian_args[9:]) * weight
            if self._dual(*self._dual_head, mu, *self._dual_tail) == 0:
                return True
        return _mirror(b["H"], mu) and self._dual(*self._dual_head, mu, *self._dual_tail) == 0

    def _active_rows(self, u: np.ndarray, lam: np.ndarray, violated: np.ndarray) -> None:
        """The rows the convexification of nmpc_dual_data takes as active: a force bound the
        move sits on, and a row whose multiplier is positive while its bound holds exactly
        (a hard row with λ > 0, a soft row with λ > 0 and no slack)."""
        b = self._buf
        active = (lam > 0.0) & ~violated
        bounds = np.zeros(self.m, dtype=bool)
        for name, at in (("input_upper", u >= self.ut_max - BOUND_TOL), ("input_lower", u <= self.ut_min + BOUND_TOL)):
            bounds[self.blocks[name]] = at
        r = b["V"].shape[0]
        for rows, mask in (("bounds", bounds), ("all", active | bounds)):
            w = mask.astype(float)
            b[f"act_w_{rows}"][:] = np.bincount(b["urow"], weights=w, minlength=r)
            b[f"act_h_{rows}"][:] = np.bincount(b["urow"], weights=w * b["sign"] * b["h"], minlength=r)

    def _kkt_point(self, s: np.ndarray, s_lin: np.ndarray, lam: np.ndarray) -> bool:
        """After a full step: whether ũ is a KKT point of the NLP with the last QP's row
        multipliers λ — stationarity ‖∇J + Σ_i λ_i ∇c_i‖∞ ≤ :data:`TOL_DU` with the row
        gradients at ũ (the sensitivities just computed), and the soft rows within
        :data:`TOL_PR` of their linearization (complementarity holds on the linearized rows
        by the QP). The same tests and tolerances as CasADi's SQP on the multiple-shooting NLP."""
        b = self._buf
        if self.n_s and float(np.abs(s - s_lin).max()) > TOL_PR:
            return False
        nu_rows = np.bincount(b["urow"], weights=b["sign"] * lam, minlength=b["V"].shape[0])
        grad = b["g"] + b["V"].T @ nu_rows
        return float(np.abs(grad).max()) <= TOL_DU

    def _rows_rhs(self, u: np.ndarray, s: np.ndarray, ut_last: float | None) -> np.ndarray:
        """h of the rows c_iᵀd ≤ h_i + e_iσ_i linearized at ũ (block order of condense())."""
        parts = [self.ut_max - u, u - self.ut_min]
        if self.dut is not None:
            prev = np.concatenate([[0.0 if ut_last is None else ut_last], u[:-1]])
            du = u - prev
            parts += [self.dut - du, self.dut + du]
        if self.n_s:
            flat = s.reshape(-1)
            b = np.tile(self.bt, self.N)
            parts += [b - flat, b + flat]
        return np.concatenate(parts)


def _mirror(H: np.ndarray, mu: float) -> bool:
    """Make the symmetric H positive definite in place: its eigenvalues mirrored (|λ|), none
    below 1e-8·μ. The Newton step is kept where the curvature is positive, and a direction of
    negative curvature is taken with its own magnitude (the "mirror" regularization of
    structure-exploiting NMPC solvers). False if H is not finite."""
    if not np.all(np.isfinite(H)):
        return False
    lam, Qm = np.linalg.eigh(H)
    lam = np.maximum(np.abs(lam), 1e-8 * mu)
    H[:] = (Qm * lam) @ Qm.T
    return True
