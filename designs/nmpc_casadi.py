"""Nonlinear MPC on the CasADi twin: multiple shooting, RK4 per interval, soft state bounds.

At every sample it solves, with F(x, u) one control interval of RK4 (``substeps`` steps) on
the nonlinear plant ẋ = f(x, u, p)::

    minimize   Σ_{k=0}^{N-1} (x_k − r)ᵀ Q (x_k − r) + (u_k − u_op)ᵀ R (u_k − u_op) + (x_N − r)ᵀ S (x_N − r)
             + Σ_{k=1}^{N} Σ_j  ρ₁ σ_{k,j} + ρ₂ σ_{k,j}²
    subject to x_0 = x(t),  x_{k+1} = F(x_k, u_k),  u_min ≤ u_k ≤ u_max,
               |u_k − u_{k−1}| ≤ du_max,  u_{−1} = last applied force   (optional)
               |x_{k,j} − x_op,j| ≤ b_j (1 + σ_{k,j}),  σ ≥ 0  (soft: position, angle)

with r the operating point x_op whose position entry is the setpoint. S is the DARE solution
of the model linearized at (x_op, u_op) and discretized (ZOH) with dt, so near
upright the problem is the linear MPC of :mod:`designs.mpc` up to the RK4-vs-ZOH difference
and the nonlinearity. The NLP is built once, in Bryson-scaled variables (x̃ = x / x_scale,
ũ = u / u_scale, as the linear MPC), with the measured state and the reference as parameters;
each step warm starts from the previous primal and dual solution shifted by one stage.

Variables are stored stage by stage, w = [x̃_0, ũ_0, σ_1, x̃_1, ũ_1, σ_2, …, x̃_N], and the soft
bound on x_{k+1} is written on F(x_k, u_k) so that every constraint of stage k involves only
stage-k variables (the structure FATROP detects).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import casadi as ca
import numpy as np

from cosim.protocol import STATUS_OK, STATUS_OK_RETRY, ControlStep
from designs.linear_model import discretize
from designs.linearize import linearize
from designs.native import quiet_c_output
from designs.mpc import MPCDesign, apply_failure_policy, check_failure_policy, mpc_design
from plants.casadi_model import NonlinearModel, rk4

#: Solver choices. "sqp-<qp>" is CasADi's sqpmethod with that QP solver; "rti-<qp>" is the
#: real-time iteration (one SQP step per sample, warm started); "ipopt", "fatrop" interior point.
#: "sqp-active-set" is our own SQP on the condensed problem (designs/nmpc_sqp.py), its QPs
#: solved by the mpc-active-set kernel; it needs a model that expands to SX (the CasADi twin).
SOLVERS = ("sqp-active-set", "ipopt", "fatrop", "sqp-qrqp", "sqp-osqp", "sqp-hpipm", "sqp-qpoases",
           "rti-qrqp", "rti-osqp", "rti-hpipm", "rti-qpoases")

#: The solver of our own (not a CasADi plugin).
OWN_SQP = "sqp-active-set"

#: The default, chosen by ``python -m benchmarks`` (see designs/MPC.md), for a model that
#: expands to SX (the CasADi twin); :data:`FMU_SOLVER` for one that does not (an FMU import).
DEFAULT_SOLVER = "sqp-active-set"
FMU_SOLVER = "sqp-hpipm"

#: The default retry chain. "sqp-osqp" (exact-Hessian SQP, OSQP's QPs polished) converged on
#: the hard states tried far outside a soft bound where HPIPM's line search stalled, but its
#: line search is itself marginal on some states: from x = [0.3, 0.5, 0.3, −0.5], |F| ≤ 5 N
#: (N = 20) it took 2 to 17 iterations over states 0.01 apart on one machine and stopped on
#: "Search_Direction_Becomes_Too_Small" on another with the same package versions. IPOPT
#: (interior point, its own filter line search) converged from all of them in 5–11 iterations,
#: so it ends the chain: a step fails only when every solver of the chain has failed.
RETRY_SOLVERS = ("sqp-osqp", "ipopt")

#: Dual (stationarity) tolerance of the SQP solvers, in the scaled variables (ũ = u / u_scale,
#: u_scale = 1/√R = 20 N for R = 1/400). From θ = 0.3 rad with the track bound active
#: (large_tilt) HPIPM's QP multipliers leave a stationarity residual of ~1e-7 against a cost
#: gradient of ~3e2 (1e-3 per unit σ on the slacks), so at 1e-8 the SQP kept taking steps of
#: ‖d‖ ~ 1e-14 and ended in "Search_Direction_Becomes_Too_Small", then the OSQP retry ran
#: into max_iter for ~1 s. With R̃ = 1 a residual of 1e-6 moves ũ by ≲ 1e-6 (≲ 2e-5 N).
SQP_TOL_DU = 1e-6

#: Primal tolerance of the SQP solvers (scaled variables).
SQP_TOL_PR = 1e-8

#: CasADi's sqpmethod status when the line search gets a QP step ‖d‖∞ below its
#: ``min_step_size`` (1e-10). See :meth:`NonlinearMPC._stalled_but_converged`.
STALL_STATUS = "Search_Direction_Becomes_Too_Small"


@dataclass(frozen=True)
class StageLayout:
    """Named pieces of w = [x̃_0, ũ_0, σ_1, …, x̃_{N−1}, ũ_{N−1}, σ_N, x̃_N] (index arrays)."""

    horizon: int
    n_x: int
    n_u: int
    n_soft: int

    @property
    def block(self) -> int:
        return self.n_x + self.n_u + self.n_soft

    @property
    def n_w(self) -> int:
        return self.horizon * self.block + self.n_x

    def x(self, k: int) -> slice:
        a = k * self.block
        return slice(a, a + self.n_x)

    def u(self, k: int) -> slice:
        a = k * self.block + self.n_x
        return slice(a, a + self.n_u)

    def slack(self, k: int) -> slice:
        """σ_k, the fractional violation of the soft bounds at x_k, k = 1..N."""
        a = (k - 1) * self.block + self.n_x + self.n_u
        return slice(a, a + self.n_soft)

    def all_x(self) -> np.ndarray:
        return np.concatenate([np.arange(self.n_w)[self.x(k)] for k in range(self.horizon + 1)])

    def all_slack(self) -> np.ndarray:
        if not self.n_soft:
            return np.zeros(0, dtype=int)
        return np.concatenate([np.arange(self.n_w)[self.slack(k)] for k in range(1, self.horizon + 1)])

    def shift(self) -> np.ndarray:
        """w_shifted = w[idx]: every stage one step earlier, the last stage repeated."""
        idx = np.arange(self.n_w)
        b = self.block
        idx[: (self.horizon - 1) * b] += b
        last = np.arange((self.horizon - 1) * b, self.horizon * b)
        idx[last] = last
        return idx


def _own_sqp_bounds(design: MPCDesign) -> bool:
    """Whether the condensed SQP of designs/nmpc_sqp.py takes the design's bounds: symmetric
    soft bounds on states about the operating point (it has no rows for outputs or hard bounds)."""
    return all(c.state_index is not None and c.soft and c.lower == -c.upper for c in design.constraints)


class NonlinearMPC:
    """Nonlinear MPC (module docstring) as a cosim Controller.

    Parameters
    ----------
    model : a NonlinearModel: the CasADi twin (``plants.cartpole_model()``) or CasADi's import
        of an FMU (:func:`designs.fmu_casadi.fmu_model`); only its control input is moved,
        the other inputs are held at 0
    dt : control period [s]
    horizon : N ≥ 1
    Q : (n_x, n_x) PSD stage weight; R : (1, 1) positive weight [1/input unit²]
    u_max : input bound [input unit]; |u| ≤ u_max hard
    bounds : ``plants.problem.Bound`` on states or outputs of the model's linearization, soft
        or hard, as in :func:`designs.mpc.mpc_design` (an output through its linearized C, D)
    solver : one of :data:`SOLVERS`; None (default): :data:`DEFAULT_SOLVER` when the model
        expands to SX (and slack_l2 > 0 if there are soft bounds), else :data:`FMU_SOLVER`
    on_failure : "raise", "hold_last" or "fallback_lqr" (u = −K x clipped, K of the DARE)
    reference : setpoint of ``reference_state`` as a function of time [s], held over the horizon
    substeps : RK4 steps per control interval
    slack_l1, slack_l2 : ρ₁, ρ₂ of the slack penalty, as in :func:`designs.mpc.mpc_design`
    hessian : for the SQP and RTI solvers, "exact" (default: Hessian of the Lagrangian) or
        "gauss-newton" (the constant Hessian of the quadratic cost: always convex QPs, but only
        linear convergence, so tight tolerances take many iterations)
    retry_solver : the retry chain: one solver name or a sequence of names from :data:`SOLVERS`,
        tried in order when ``solver`` fails, each on the multiple-shooting NLP from the same
        guess (None or () = none); the first that converges gives the move, with status
        ``ok_retry`` (:data:`cosim.protocol.STATUS_OK_RETRY`), and ``extras["solver_status"]``
        lists every solver tried with its status ("sqp-active-set: …; sqp-osqp: …; ipopt: …").
        The default :data:`RETRY_SOLVERS` (see there)
    retry_options : extra options of the retry solvers, by solver name (e.g.
        ``{"ipopt": {"ipopt": {"tol": 1e-10}}}``), merged as ``solver_options`` is
    du_max : hard bound on |u_k − u_{k−1}| [input unit per sample] (None = none), u_{−1} the
        last applied input. The previous force is carried as an extra state, u_{k−1} = z_k,
        z_{k+1} = u_k, so the bound stays within one stage
    solver_options : extra options merged into the CasADi solver options (e.g. a tiny
        ``max_iter`` to force failures in tests)
    x_op, u_op : operating point (default zeros), in the model's state order and (1,) for the
        control input; the design linearizes there
    reference_state : the state a setpoint moves (default: the model's first state)

    ``step(t, y)`` takes the full state (the model's states) and returns a ControlStep with extras
    ``iterations``, ``solver_status``, ``x_pred`` (N+1, n_x), ``slack_max`` (largest predicted
    fractional violation) and ``violation_now``.
    """

    def __init__(self, model: NonlinearModel, dt: float, horizon: int, Q, R, u_max: float,
                 bounds=(), solver: str | None = None, on_failure: str = "fallback_lqr",
                 reference: Callable[[float], float] | None = None, *, substeps: int = 1,
                 slack_l1: float = 1.0e3, slack_l2: float = 10.0, hessian: str = "exact",
                 retry_solver: str | tuple[str, ...] | None = RETRY_SOLVERS, du_max: float | None = None,
                 solver_options: dict | None = None, retry_options: dict | None = None, x_op=None, u_op=None,
                 reference_state: str | None = None) -> None:
        if not isinstance(model, NonlinearModel):
            raise ValueError("model must be a NonlinearModel (plants.cartpole_model())")
        if not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        lin_d = discretize(linearize(model, x_op=x_op, u_op=u_op, inputs=(model.control_input,)), float(dt))
        design = mpc_design(lin_d, horizon, Q, R, u_max, bounds=bounds, du_max=du_max,
                            control_input=model.control_input, slack_l1=slack_l1, slack_l2=slack_l2,
                            reference_state=reference_state)
        self._init_from_design(model, design, solver, on_failure, reference, substeps, hessian,
                               retry_solver, solver_options, retry_options)

    @classmethod
    def from_design(cls, model: NonlinearModel, design: MPCDesign, *, solver: str | None = None,
                    on_failure: str = "fallback_lqr", reference: Callable[[float], float] | None = None,
                    substeps: int = 1, hessian: str = "exact",
                    retry_solver: str | tuple[str, ...] | None = RETRY_SOLVERS,
                    solver_options: dict | None = None, retry_options: dict | None = None) -> "NonlinearMPC":
        """The NMPC of a linear :class:`~designs.mpc.MPCDesign`: the same horizon, period, weights,
        terminal cost S, force, rate and soft bounds, slack penalty and Bryson scaling, with the
        dynamics of the nonlinear ``model`` instead of the design's linear model."""
        if not isinstance(model, NonlinearModel):
            raise ValueError("model must be a NonlinearModel (plants.cartpole_model())")
        if not isinstance(design, MPCDesign):
            raise ValueError("design must be an MPCDesign (designs.mpc.mpc_design)")
        self = cls.__new__(cls)
        self._init_from_design(model, design, solver, on_failure, reference, substeps, hessian,
                               retry_solver, solver_options, retry_options)
        return self

    def _init_from_design(self, model, design: MPCDesign, solver, on_failure, reference, substeps,
                          hessian, retry_solver, solver_options, retry_options) -> None:
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        if solver is None:
            # the own SQP needs C of the model, bounds that are symmetric soft bounds on states
            # (its kernel's rows) and, with them, ρ₂ > 0
            fits = _expands_to_sx(model.f) and _own_sqp_bounds(design) and (
                design.slack_l2 > 0 or not design.constraints)
            solver = DEFAULT_SOLVER if fits else FMU_SOLVER
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        if hessian not in ("gauss-newton", "exact"):
            raise ValueError(f"hessian must be 'gauss-newton' or 'exact', got {hessian!r}")
        chain = _chain_of(retry_solver)
        retry_options = {} if retry_options is None else retry_options
        if not isinstance(retry_options, dict) or any(k not in chain for k in retry_options):
            raise ValueError(f"retry_options must be a dict keyed by solvers of the retry chain {chain}, "
                             f"got {retry_options!r}")
        if tuple(design.model.state_names) != tuple(model.state_names):
            raise ValueError(f"design states {design.model.state_names} differ from the model's {model.state_names}")
        self.design = design
        self.x_op = np.asarray(design.model.x_op, float)
        self.u_op = np.asarray(design.model.u_op, float).reshape(1)
        # the state a setpoint moves; without one the reference is the operating point and any
        # index serves (r = x_op there)
        self._ipos = design.position_index if design.position_index is not None else 0
        self.hessian = hessian
        #: the retry chain, in order (the primary solver left out)
        self.retry_solvers = tuple(name for name in chain if name != solver)
        self.on_failure = check_failure_policy(on_failure)
        n_x = model.n_x
        self.model, self.dt, self.horizon = model, design.dt, design.horizon
        self.Q, self.R, self.u_max, self.u_min = design.Q, design.R, design.u_max, design.u_min
        self.du_max = design.du_max
        self.constraints = design.constraints
        self.solver_name, self.reference, self.substeps = solver, reference, int(substeps)
        self.lqr = design.lqr
        self.S = design.S
        self.x_scale = np.asarray(design.x_scale, float)
        self.u_scale = float(design.u_scale[0])
        slack_l1, slack_l2 = design.slack_l1, design.slack_l2
        self._n_plant = n_x
        n_xa = n_x + (1 if self.du_max is not None else 0)   # + previous force, scaled
        self.layout = StageLayout(self.horizon, n_xa, 1, len(self.constraints))
        self._build(float(slack_l1), float(slack_l2), solver_options or {}, retry_options)
        # the cold start's first guess: the linear MPC of the same design (not with ρ₂ = 0,
        # which the active-set kernel does not take)
        self._linear = None
        if slack_l2 > 0 or not self.constraints:
            from designs.mpc_active_set import ActiveSetMPC

            self._linear = ActiveSetMPC(design, reference=reference, on_failure="hold_last", retry=False)
        self._shift = self.layout.shift()
        self._x_idx = self.layout.all_x()
        self._s_idx = self.layout.all_slack()
        self._u0 = self.layout.u(0)
        self._x0 = self.layout.x(0)
        self.reset()

    # ---- NLP, built once -------------------------------------------------------------------
    def _build(self, rho1: float, rho2: float, extra: dict, retry_extra: dict) -> None:
        L = self.layout
        N, n_s = L.horizon, L.n_soft
        n_x, n_xa = self._n_plant, L.n_x
        rate = self.du_max is not None
        dut = self.du_max / self.u_scale if rate else 0.0
        xs, us = self.x_scale, self.u_scale
        p_vec = self.model.params.as_vector()
        n_in = self.model.n_u
        j_in = self.model.input_names.index(self.model.control_input)

        # RK4 interval map F(x̃, ũ) in scaled variables
        xt = ca.SX.sym("x", n_x)
        ut = ca.SX.sym("u", 1)
        x = xt * ca.DM(xs)
        u_full = [0.0] * n_in
        u_full[j_in] = ut[0] * us
        u_full = ca.vertcat(*u_full)
        xk = rk4(self.model.f, x, u_full, p_vec, self.dt, self.substeps)
        F = ca.Function("F", [xt, ut], [xk / ca.DM(xs)])
        self._F = F

        # ---- decision variables and parameters ----
        w = ca.SX.sym("w", L.n_w)
        p = ca.SX.sym("p", 1)                  # r̃; x̃_0 = x̃(t) is fixed through its bounds
        r_t = p[0]
        ipos = self._ipos
        e = ca.DM(self.design.reference_row())
        xop_t = self.x_op / xs
        uop_t = float(self.u_op[0] / us)
        x_ref = ca.DM(xop_t) + e * (r_t - float(xop_t[ipos]))   # x_op with the position at r
        Qt = ca.DM(self.Q * np.outer(xs, xs))
        St = ca.DM(self.S * np.outer(xs, xs))
        Rt = float(self.R[0, 0] * us * us)
        # bounded signals: a state's row on x̃_{k+1} about x̃_op (bounds ÷ x_scale), an output's
        # linearized row c·(x − x_op) + d·(u_k − u_op) (bounds ÷ its width); w̃ 0 when hard
        rows = []
        for c in self.constraints:
            g_ = c.scale(xs)
            w_ = c.width / g_ if c.soft else 0.0
            rows.append((c, g_, float(c.lower / g_), float(c.upper / g_), float(w_)))

        # ---- cost, dynamics, constraints (stage by stage) ----
        J = 0
        g, lbg, ubg, equality = [], [], [], []
        for k in range(N):
            xa_k, uk_ = w[L.x(k)], w[L.u(k)]
            xk_ = xa_k[:n_x]
            dev = xk_ - x_ref
            J += ca.bilin(Qt, dev, dev) + Rt * (uk_[0] - uop_t) ** 2
            xnext = F(xk_, uk_)
            g.append(w[L.x(k + 1)][:n_x] - xnext)
            if rate:
                g.append(w[L.x(k + 1)][n_x] - uk_[0])      # carry u_k as the next "previous force"
            lbg += [0.0] * n_xa
            ubg += [0.0] * n_xa
            equality += [True] * n_xa
            if n_s:
                sk = w[L.slack(k + 1)]
                J += rho1 * ca.sum1(sk) + rho2 * ca.sumsqr(sk)
                for r_, (c, g_, lo_, hi_, w_) in enumerate(rows):
                    if c.state_index is not None:
                        i = c.state_index
                        sig_k = xnext[i] - float(xop_t[i])
                    else:
                        sig_k = (ca.dot(ca.DM(c.c * xs), xnext - ca.DM(xop_t))
                                 + float(c.d[0] * us) * (uk_[0] - uop_t)) / g_
                    g.append(sig_k - w_ * sk[r_])
                    lbg.append(-np.inf)
                    ubg.append(hi_)
                    g.append(sig_k + w_ * sk[r_])
                    lbg.append(lo_)
                    ubg.append(np.inf)
                    equality += [False, False]
            if rate:
                g.append(uk_[0] - xa_k[n_x])
                lbg.append(-dut)
                ubg.append(dut)
                equality.append(False)
        devN = w[L.x(N)][:n_x] - x_ref
        J += ca.bilin(St, devN, devN)
        g = ca.vertcat(*g)
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        self._per_stage = len(lbg) // N
        self._row_rate0 = self._per_stage - 1 if rate else None
        self._dut = dut
        lbw = np.full(L.n_w, -np.inf)
        ubw = np.full(L.n_w, np.inf)
        for k in range(N):
            lbw[L.u(k)] = self.u_min / us
            ubw[L.u(k)] = self.u_max / us
            if n_s:
                lbw[L.slack(k + 1)] = 0.0
        self._lbw, self._ubw = lbw, ubw

        self._nlp = {"x": w, "p": p, "f": J, "g": g}
        self._grad_f = ca.Function("nmpc_grad_f", [w, p], [ca.gradient(J, w)])
        self._g_fun = ca.Function("nmpc_g", [w, p], [g])
        self._equality = equality
        self._sqp = None
        self._K_scaled = (np.asarray(self.lqr.K, float).reshape(-1) * self.x_scale / self.u_scale)[None, :]
        if self.solver_name == OWN_SQP:
            self._sqp = self._make_own_sqp(Qt, St, Rt, xop_t, uop_t, ipos, extra)
            self._solver = None
        else:
            self._solver = self._make_solver(self.solver_name, extra)
        self._retries = [(name, self._make_solver(name, retry_extra.get(name, {}))) for name in self.retry_solvers]

    def _make_own_sqp(self, Qt, St, Rt, xop_t, uop_t, ipos, extra: dict):
        """The condensed SQP of designs/nmpc_sqp.py on this NLP (``extra``: its keyword options,
        e.g. ``tol_step``, ``max_iter``)."""
        from designs.nmpc_sqp import CondensedSQP

        if not isinstance(self._F, ca.Function) or not _expands_to_sx(self.model.f):
            raise ValueError(f"solver {OWN_SQP!r} needs a model that expands to SX (the CasADi twin); "
                             "for an FMU import use 'sqp-hpipm'")
        us = self.u_scale
        return CondensedSQP(self._F, self.design, np.asarray(Qt), np.asarray(St), Rt, np.asarray(xop_t),
                            uop_t, ipos, self.u_min / us, self.u_max / us,
                            None if self.du_max is None else self.du_max / us, **extra)

    def _make_solver(self, name: str, extra: dict) -> ca.Function:
        """The CasADi solver ``name`` (one of :data:`SOLVERS`) on the NLP built by ``_build``."""
        nlp, equality = self._nlp, self._equality
        w, p, J, g = nlp["x"], nlp["p"], nlp["f"], nlp["g"]
        if name == "ipopt":
            plugin = "ipopt"
            opts = {"expand": True, "print_time": False,
                    "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-8, "max_iter": 200,
                              "warm_start_init_point": "yes", "mu_init": 1e-5,
                              "warm_start_bound_push": 1e-8, "warm_start_mult_bound_push": 1e-8}}
        elif name == "fatrop":
            plugin = "fatrop"
            opts = {"expand": True, "print_time": False, "structure_detection": "auto",
                    "equality": equality, "fatrop": {"print_level": 0, "tol": 1e-8, "mu_init": 1e-5}}
        else:
            kind, qp = name.split("-")
            plugin = "sqpmethod"
            qp_opts = {"qrqp": {"print_iter": False, "print_header": False, "error_on_fail": False},
                       "osqp": {"osqp": {"verbose": False, "eps_abs": 1e-8, "eps_rel": 1e-8, "polishing": True},
                                "error_on_fail": False, "warm_start_primal": True, "warm_start_dual": True},
                       "hpipm": {"hpipm": {"warm_start": True, "mode": "robust"}, "error_on_fail": False},
                       "qpoases": {"printLevel": "none", "error_on_fail": False, "sparse": True}}[qp]
            opts = {"expand": True, "print_time": False, "print_header": False, "print_iteration": False,
                    "print_status": False, "qpsol": qp, "qpsol_options": qp_opts,
                    "max_iter": 1 if kind == "rti" else 50, "tol_pr": SQP_TOL_PR, "tol_du": SQP_TOL_DU,
                    "error_on_fail": False}
            if self.hessian == "gauss-newton" and kind in ("sqp", "rti"):
                lam_f = ca.SX.sym("lam_f")
                lam_g = ca.SX.sym("lam_g", g.shape[0])
                H = lam_f * ca.hessian(J, w)[0]
                opts["hess_lag"] = ca.Function("gn_hess", [w, p, lam_f, lam_g], [H],
                                               ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
        _merge(opts, extra)
        return ca.nlpsol(f"nmpc_{name.replace('-', '_')}", plugin, nlp, opts)

    # ---- Controller protocol -------------------------------------------------------------
    def reset(self) -> None:
        """Cold start: the warm start becomes the upright equilibrium, the last input 0."""
        self._w = np.zeros(self.layout.n_w)
        self._lam_x = np.zeros(self.layout.n_w)
        self._lam_g = np.zeros(self._lbg.size)
        self._have_ws = False
        self._u_applied: np.ndarray | None = None
        self._u_cmd_last: np.ndarray | None = None
        self._u_moves: np.ndarray | None = None      # the own SQP's last scaled moves (N,)
        if getattr(self, "_sqp", None) is not None:
            self._sqp.reset()

    def observe_applied(self, t: float, u_applied) -> None:
        self._u_applied = np.asarray(u_applied, float).reshape(-1)[:1].copy()

    def step(self, t: float, y) -> ControlStep:
        t0 = time.perf_counter()
        x = np.asarray(y, dtype=float).reshape(-1)
        if x.shape != (self._n_plant,) or not np.all(np.isfinite(x)):
            return self._failure(t0, x, "non-finite state", -1)
        r = 0.0 if self.reference is None else float(self.reference(t))
        ipos = self._ipos
        if self.reference is None:
            r = float(self.x_op[ipos])
        p = r / self.x_scale[ipos]
        if self._sqp is not None:
            return self._step_own_sqp(t0, t, x, r, p)
        args = self._casadi_args(t, x, p, warm=self._have_ws)
        ok, status, iterations, sol = self._solve_accepting_kkt_stall(self._solver, self.solver_name, args)
        used = self.solver_name
        if not ok and self._retries:
            status = f"{self.solver_name}: {status}"
            ok, used, status, iterations, sol = self._retry_chain(args, status, max(iterations, 0))
        if not ok:
            self._have_ws = False
            return self._failure(t0, x, status, iterations)
        self._w = np.asarray(sol["x"]).reshape(-1)
        self._lam_x = np.asarray(sol["lam_x"]).reshape(-1)
        self._lam_g = np.asarray(sol["lam_g"]).reshape(-1)
        self._have_ws = True
        status_step = STATUS_OK if used == self.solver_name else STATUS_OK_RETRY
        return self._casadi_step(t0, sol, x, r, status_step, status, iterations, used)

    def _casadi_args(self, t: float, x: np.ndarray, p: float, warm: bool) -> dict:
        """The arguments of a CasADi solver call on the multiple-shooting NLP at state ``x``
        (reference parameter ``p``): x̃_0 fixed through its bounds, the first rate row's window
        from the last input, and the guess — the previous solution shifted (``warm``) or the
        linear MPC's cold guess with consistent bound multipliers."""
        xt0 = x / self.x_scale
        lbg, ubg = self._lbg, self._ubg
        if self._row_rate0 is not None:
            last = self._u_applied if self._u_applied is not None else self._u_cmd_last
            known = last is not None
            xt0 = np.append(xt0, last[0] / self.u_scale if known else 0.0)
            # no previous force yet: a window the force bounds already imply (finite, inactive)
            window = self._dut if known else (self.u_max - self.u_min) / self.u_scale
            lbg[self._row_rate0] = -window
            ubg[self._row_rate0] = window
        lbw, ubw = self._lbw, self._ubw
        lbw[self._x0] = xt0
        ubw[self._x0] = xt0
        if warm:
            w0 = self._shifted_guess(xt0)
            lam_x0 = self._lam_x[self._shift]
            lam_g0 = self._shift_dual(self._lam_g)
        else:
            w0 = self._cold_guess(t, x, xt0)
            lam_x0 = self._cold_bound_multipliers(w0, p)
            lam_g0 = self._lam_g
        w0[self.layout.x(0)] = xt0
        return dict(x0=w0, p=p, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg, lam_x0=lam_x0, lam_g0=lam_g0)

    def _casadi_step(self, t0: float, sol, x: np.ndarray, r: float, status_step: str, status: str,
                     iterations: int, used: str) -> ControlStep:
        """The ControlStep of a CasADi solution ``sol`` of the multiple-shooting NLP."""
        w = np.asarray(sol["x"]).reshape(-1)
        # an interior-point solver may end past a bound by its bound relaxation (IPOPT: ~1e-8
        # relative, 2e-7 N at u_scale = 20 N); the move is the bound then
        u = np.clip(np.array([w[self._u0][0] * self.u_scale]), self.u_min, self.u_max)
        self._u_cmd_last = u
        x_pred = w[self._x_idx].reshape(-1, self.layout.n_x)[:, : self._n_plant] * self.x_scale
        slack = w[self._s_idx]
        extras = {"iterations": iterations, "solver_status": status, "solver": used, "x_pred": x_pred,
                  "slack_max": float(slack.max()) if slack.size else 0.0,
                  "violation_now": self._violation(x)}
        if self.reference is not None:
            extras["reference"] = np.array([r])
        return ControlStep(u=u, status=status_step, solve_time=time.perf_counter() - t0, extras=extras)

    def _step_own_sqp(self, t0: float, t: float, x: np.ndarray, r: float, r_t: float) -> ControlStep:
        """One sample with the condensed SQP (:data:`OWN_SQP`): warm from the previous moves
        shifted by one stage and the kernel's shifted multipliers, or, cold, from the linear
        MPC's moves and multipliers (the same rows); the retry solver (multiple shooting) and
        then ``on_failure`` when it does not converge."""
        sqp = self._sqp
        xt0 = x / self.x_scale
        last = self._u_applied if self._u_applied is not None else self._u_cmd_last
        ut_last = None if last is None else float(last[0]) / self.u_scale
        if self._have_ws and self._u_moves is not None:
            # the previous moves one stage on; the freed last one from the LQR law at the
            # predicted terminal state (the terminal cost is its value function)
            tail = self.u_op[0] / self.u_scale - self._K_scaled @ (self._x_moves[-1] - self.x_op / self.x_scale)
            guess = np.concatenate([self._u_moves[1:], np.clip(tail, self.u_min / self.u_scale, self.u_max / self.u_scale)])
            res = sqp.solve(xt0, r_t, guess, ut_last, shifted_duals=True)
        else:
            guess = self._linear_moves(t, x)
            res = sqp.solve(xt0, r_t, guess, ut_last, shifted_duals=False)
        if res.ok:
            self._have_ws = True
            self._u_moves = res.u
            self._x_moves = res.X
            u = np.array([res.u[0] * self.u_scale])
            self._u_cmd_last = u
            extras = {"iterations": res.iterations, "solver_status": res.status, "solver": OWN_SQP,
                      "x_pred": res.X * self.x_scale, "slack_max": res.sigma_max,
                      "violation_now": self._violation(x)}
            if self.reference is not None:
                extras["reference"] = np.array([r])
            return ControlStep(u=u, status=STATUS_OK, solve_time=time.perf_counter() - t0, extras=extras)
        self._have_ws = False
        self._u_moves = None
        sqp.reset()
        if not self._retries:
            return self._failure(t0, x, res.status, res.iterations)
        # the retry chain: the multiple-shooting NLP from the linear MPC's cold guess
        args = self._casadi_args(t, x, r_t, warm=False)
        ok, used, status, iterations, sol = self._retry_chain(args, f"{OWN_SQP}: {res.status}", res.iterations)
        if not ok:
            return self._failure(t0, x, status, iterations)
        return self._casadi_step(t0, sol, x, r, STATUS_OK_RETRY, status, iterations, used)

    def _retry_chain(self, args: dict, status: str, iterations: int):
        """The retry solvers in order on the NLP call ``args`` until one converges: (usable,
        the solver that gave the solution, the status of every solver tried ("a: …; b: …"),
        total iterations, solution). ``status``, ``iterations``: the primary solver's."""
        ok, used, sol = False, self.solver_name, None
        for name, solver in self._retries:
            ok, r_status, r_iter, sol = self._solve_accepting_kkt_stall(solver, name, args)
            status = f"{status}; {name}: {r_status}"
            iterations += max(r_iter, 0)
            used = name
            if ok:
                break
        return ok, used, status, iterations, sol

    def _linear_moves(self, t: float, x: np.ndarray) -> np.ndarray:
        """The cold start of the own SQP: the linear MPC's optimal moves on the same design (and
        its multipliers handed to the SQP's kernel: the rows are the same), or all zeros."""
        s = self._linear_step(t, x)
        if s is not None:
            self._sqp.set_row_multipliers(self._linear._work["x_prev"])
            return self._linear._z + self.u_op[0] / self.u_scale
        return np.full(self.horizon, self.u_op[0] / self.u_scale)

    def _linear_step(self, t: float, x: np.ndarray) -> ControlStep | None:
        """The linear MPC of the same design (mpc-active-set, exact in ~0.1 ms) solved cold at
        ``x``, with the last input known; None when there is none or its kernel fails."""
        lin = self._linear
        if lin is None or (self.reference is None) != (lin.reference is None):
            return None
        lin.reset()
        last = self._u_applied if self._u_applied is not None else self._u_cmd_last
        if last is not None:
            lin.observe_applied(t, last)
        s = lin.step(t, x)
        return s if s.extras.get("solver") == lin.solver_label else None

    # ---- helpers --------------------------------------------------------------------------
    def _cold_guess(self, t: float, x: np.ndarray, xt0: np.ndarray) -> np.ndarray:
        """The first guess without a previous solution: the linear MPC's optimum on the same
        design — its predicted states, moves and soft-bound violations — or, if that fails,
        the measured state held over the horizon."""
        L, n = self.layout, self._n_plant
        w0 = np.zeros(L.n_w)
        lin = self._linear
        s = self._linear_step(t, x)
        if s is not None:
            xs = s.extras["x_pred"] / self.x_scale
            u = lin._z
            for k in range(self.horizon + 1):
                w0[L.x(k)][:n] = xs[k]
                if L.n_x > n:                     # previous force of the rate bound
                    w0[L.x(k)][n] = u[k - 1] if k > 0 else xt0[n]
            for k in range(self.horizon):
                w0[L.u(k)] = u[k]
                if L.n_soft:
                    dx = s.extras["x_pred"][k + 1] - self.x_op
                    w0[L.slack(k + 1)] = [c.excess(float(c.c @ dx)) for c in self.constraints]
            return w0
        for k in range(self.horizon + 1):
            w0[L.x(k)] = xt0
        return w0

    def _shifted_guess(self, xt0: np.ndarray) -> np.ndarray:
        """The previous solution one stage on, the last stage repeated."""
        return self._w[self._shift]

    @staticmethod
    def _solve(solver: ca.Function, name: str, args: dict):
        """Call ``solver``; (usable, status, iterations, solution). A real-time iteration that
        stops after its one SQP step is usable; any other solver must report success.

        A fault inside the solver (CasADi raises RuntimeError, e.g. OSQP failing to factorize
        the KKT matrix of an indefinite QP far from upright) is a failed solve, not an
        exception of ``step``: its status is "exception: <last line of the message>"."""
        try:
            with quiet_c_output():     # CasADi dumps a failing QP's matrices on stdout
                sol = solver(**args)
        except Exception as exc:   # noqa: BLE001 -- any solver fault is data, see docstring
            return False, f"exception: {_last_line(exc)}", _iter_count(solver), None
        stats = solver.stats()
        status = str(stats.get("return_status", "unknown"))
        iterations = int(stats.get("iter_count", -1))
        ok = bool(stats.get("success", False))
        if name.startswith("rti") and status == "Maximum_Iterations_Exceeded":
            ok = True
        ok = ok and bool(np.all(np.isfinite(np.asarray(sol["x"]))))
        return ok, status, iterations, sol

    def _solve_accepting_kkt_stall(self, solver: ca.Function, name: str, args: dict):
        """:meth:`_solve`, with an SQP stop on :data:`STALL_STATUS` at a KKT point taken as a
        solution (:meth:`_stalled_but_converged`; its status then says so)."""
        ok, status, iterations, sol = self._solve(solver, name, args)
        if not ok and status == STALL_STATUS and self._stalled_but_converged(sol, args):
            ok, status = True, f"{STALL_STATUS} (a KKT point: zero step, primal feasible)"
        return ok, status, iterations, sol

    def _stalled_but_converged(self, sol, args: dict) -> bool:
        """Whether an SQP that stopped on :data:`STALL_STATUS` ended at a solution.

        The stop means the QP at the last iterate w returned a step d ≈ 0 (‖d‖∞ < 1e-10). A QP
        whose solution is d = 0 states the NLP's KKT conditions at w, so w is a KKT point to
        the QP solver's accuracy, when w is also primal feasible; the SQP stopped only because
        its own dual test, made with the QP's multipliers, stayed above :data:`SQP_TOL_DU`
        (HPIPM's multipliers are accurate to ~1e-7 relative against a cost gradient of ~1e2).
        Primal feasibility is checked here on w itself: every bound and constraint within
        :data:`SQP_TOL_PR`. Measured on the Monte Carlo starts where HPIPM stalls (θ0 = ±0.29,
        ±0.3 rad, |F| ≤ 20 N, N = 15): the accepted first move equals IPOPT's at tol 1e-12 to
        2e-7 N, as close as HPIPM's converged moves are (tests/designs/test_nmpc.py)."""
        if sol is None:
            return False
        w = np.asarray(sol["x"]).reshape(-1)
        g = np.asarray(self._g_fun(w, args["p"])).reshape(-1)
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(g))):
            return False
        tol = SQP_TOL_PR
        bounds = np.maximum(args["lbx"] - w, w - args["ubx"]).max(initial=0.0)
        rows = np.maximum(args["lbg"] - g, g - args["ubg"]).max(initial=0.0)
        return bool(bounds <= tol and rows <= tol)

    def _cold_bound_multipliers(self, w0: np.ndarray, p: float) -> np.ndarray:
        """Bound multipliers consistent with a cold start whose slacks sit at 0: λ_s = −∂J/∂s.

        With zero multipliers the exact L1 penalty's gradient looks like a dual residual, so a
        cold start that is already optimal (at rest at the setpoint) makes a zero SQP step and
        stops as "Search_Direction_Becomes_Too_Small" instead of converging."""
        lam = np.zeros_like(self._lam_x)
        if self._s_idx.size:
            grad = np.asarray(self._grad_f(w0, p)).reshape(-1)
            lam[self._s_idx] = -grad[self._s_idx]
        return lam

    def _shift_dual(self, lam_g: np.ndarray) -> np.ndarray:
        """Constraint multipliers one stage earlier: rows are [stage 0 | … | stage N−1]."""
        per = self._per_stage
        out = lam_g.copy()
        out.reshape(self.horizon, per)[:-1] = lam_g.reshape(self.horizon, per)[1:]
        return out

    def _violation(self, x: np.ndarray) -> float:
        """The largest excess of a bounded signal at the measured state, in units of its width."""
        dx = x - self.x_op
        return float(max([0.0] + [c.excess(float(c.c @ dx)) for c in self.constraints]))

    def _failure(self, t0: float, x: np.ndarray, status: str, iterations: int) -> ControlStep:
        extras = {"iterations": int(iterations), "solver_status": status, "solver": "none",
                  "x_pred": np.full((self.horizon + 1, self._n_plant), np.nan),
                  "slack_max": float("nan"), "violation_now": float("nan")}
        x0 = x if x.shape == (self._n_plant,) else np.full(self._n_plant, np.nan)
        return apply_failure_policy(
            self.on_failure, status, x0 - self.x_op, self.lqr.K, self.u_op, self.u_min, self.u_max,
            self._u_applied if self._u_applied is not None else self._u_cmd_last, extras, t0)


def _chain_of(retry_solver) -> tuple[str, ...]:
    """The retry chain as a tuple of solver names from ``retry_solver`` (a name, a sequence of
    names or None); ValueError naming ``retry_solver`` for anything else."""
    chain = () if retry_solver is None else (retry_solver,) if isinstance(retry_solver, str) else retry_solver
    try:
        chain = tuple(chain)
    except TypeError:
        chain = (retry_solver,)
    if any(name not in SOLVERS for name in chain) or len(set(chain)) != len(chain):
        raise ValueError(f"retry_solver must be None, one of {SOLVERS} or a sequence of distinct "
                         f"ones, got {retry_solver!r}")
    return chain


def _expands_to_sx(f: ca.Function) -> bool:
    """Whether ``f`` expands to an SXFunction of elementary operations only, so that it can
    be generated as C: no call left inside (an FMU import, a callback, an external)."""
    try:
        fe = f.expand()
    except Exception:   # noqa: BLE001 -- CasADi raises for what it cannot expand
        return False
    return not any(fe.instruction_id(k) == ca.OP_CALL for k in range(fe.n_instructions()))


def _last_line(exc: BaseException) -> str:
    """The last non-empty line of an exception message (CasADi puts the cause there)."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[-1] if lines else type(exc).__name__


def _iter_count(solver: ca.Function) -> int:
    """Iterations of the last call, or -1 when the solver kept no statistics."""
    try:
        return int(solver.stats().get("iter_count", -1))
    except Exception:   # noqa: BLE001 -- stats of an aborted call may be missing
        return -1


def _merge(base: dict, extra: dict) -> None:
    """Merge ``extra`` into ``base`` one level deep for nested option dicts."""
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            base[k] = {**base[k], **v}
        else:
            base[k] = v
