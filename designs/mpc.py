"""Linear MPC design: the constrained finite-horizon problem, its named layout and its scaling.

The design solves, at every sample, with x the state deviation from the operating point::

    minimize   Σ_{k=0}^{N-1} (x_k − r_k)ᵀ Q (x_k − r_k) + u_kᵀ R u_k
             + (x_N − r_N)ᵀ S (x_N − r_N)
             + Σ_{k=1}^{N} Σ_j  ρ₁ σ_{k,j} + ρ₂ σ_{k,j}²
    subject to x_0 = x(t),   x_{k+1} = A x_k + B u_k                (k = 0..N−1)
               u_min ≤ u_op + u_k ≤ u_max                         (hard: the input's bound)
               |u_k − u_{k−1}| ≤ du_max,  u_{−1} = last applied   (hard, optional)
               lo_j − w_j σ_{k,j} ≤ c_j x_k + d_j u_k ≤ hi_j + w_j σ_{k,j},  σ ≥ 0   (k = 1..N)

Each bounded signal j (:class:`SignalConstraint`, from a ``plants.problem.Bound`` on a state or
an output of the model) is s_j = c_j x + d_j u in deviation from its operating value: a state
has c_j = e_i, d_j = 0; an output its linearized rows C_j, D_j (at stage k with u_{k−1},
the input held over the interval that ends there, as in the NMPC). lo_j, hi_j are the bound's limits minus the operating value (±∞ for a side without
limit), w_j its width (``Bound.width``). A soft bound has the slack σ, the violation as a
fraction of w_j (dimensionless); a hard bound has w_j σ removed (its slack coefficient is 0),
so it holds exactly or the QP is infeasible. S is the DARE solution for (A, B, Q, R), so with
no active constraint the first move is the LQR move u = −K x. The exact L1 penalty ρ₁ makes
a soft constraint hold whenever the hard-constrained problem is feasible. r_k =
p_ref(t + k dt) e_ref carries the setpoint of the reference state (the position role) in
its unit.

Scaling: the QP is solved in x̃ = x / x_scale, ũ = u / u_scale, with x_scale and u_scale the
maximum acceptable values of Bryson's rule read backwards from the weights (1/√Q_jj, 1/√R):
Q_jj = 100 against R = 1/400 becomes Q̃ = I, R̃ = 1. A bounded signal's rows are divided by
its scale g_j (x_scale_i for a state, w_j for an output), so a state's row is x̃_{k,i} itself.
:func:`build_qp` assembles that scaled sparse QP once; :class:`QPLayout` names its pieces.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp

from cosim.protocol import STATUS_FALLBACK_LQR, STATUS_HOLD_LAST, ControlStep
from designs.linear_model import LinearModel
from designs.lqr import LQRDesign, dlqr
from designs.validation import check_cost_weights
from plants.problem import Bound


@dataclass(frozen=True)
class SignalConstraint:
    """One bounded signal of an MPC, s = c·x + d·u in deviation from its operating value.

    name : the bound's name (its metric stem); variable : the model state or output it limits
    c : (n_x,) row on the state deviation, d : (n_u,) row on the input deviation
    op : the signal's value at the operating point [its unit]
    lower, upper : limits of the deviation s (−inf / +inf: none that side)
    width : w > 0, the size of one unit of slack σ [its unit]
    soft : soft (slack σ ≥ 0 at ρ₁, ρ₂) or hard
    state_index : index of the state when the signal is a state, else None
    """

    name: str
    variable: str
    c: np.ndarray
    d: np.ndarray
    op: float
    lower: float
    upper: float
    width: float
    soft: bool
    state_index: int | None = None

    def scale(self, x_scale: np.ndarray) -> float:
        """g: the QP row of this signal is (c ⊙ x_scale, d ⊙ u_scale) / g (a state: x_scale_i)."""
        return float(x_scale[self.state_index]) if self.state_index is not None else self.width

    def excess(self, dev: float) -> float:
        """How far a deviation is outside [lower, upper], in units of the width (0 inside):
        |dev| / b − 1 for a symmetric bound |dev| ≤ b."""
        if self.lower == -self.upper:
            return max(abs(dev) / self.upper - 1.0, 0.0)
        return max(dev - self.upper, self.lower - dev, 0.0) / self.width


def signal_constraints(model: LinearModel, bounds, y_op=None) -> tuple[SignalConstraint, ...]:
    """The :class:`SignalConstraint` of each ``plants.problem.Bound`` on a state or an output
    of ``model`` (states by name first; an output through its rows of C and D, its operating
    value from ``model.y_op``). Raises ValueError naming a variable the model has not."""
    out = []
    n_x, n_u = model.n_x, model.n_u
    y_op = np.asarray(model.y_op if y_op is None else y_op, float).reshape(-1) if (
        model.y_op is not None or y_op is not None) else None
    for b in bounds:
        if not isinstance(b, Bound):
            raise ValueError(f"bounds must be plants.problem.Bound, got {b!r}")
        if b.variable in model.state_names:
            i = model.state_names.index(b.variable)
            c, d, op, index = np.eye(n_x)[i], np.zeros(n_u), float(model.x_op[i]), i
        elif b.variable in model.output_names:
            j = model.output_names.index(b.variable)
            c, d, index = np.asarray(model.C[j], float), np.asarray(model.D[j], float), None
            op = float(y_op[j]) if y_op is not None else 0.0
        else:
            raise ValueError(f"bound on {b.variable!r}: the model has no such state or output; states are "
                             f"{list(model.state_names)}, outputs {list(model.output_names)}")
        lower = -np.inf if b.min is None else b.min - op
        upper = np.inf if b.max is None else b.max - op
        out.append(SignalConstraint(name=b.name, variable=b.variable, c=c, d=d, op=op, lower=float(lower),
                                    upper=float(upper), width=float(b.width(op)), soft=b.soft, state_index=index))
    return tuple(out)


@dataclass(frozen=True)
class QPLayout:
    """Where each block lives in the decision vector z and in the constraint rows.

    z = [x̃_0 … x̃_N | ũ_0 … ũ_{N−1} | σ_1 … σ_N] with x̃_k (n_x,), ũ_k (n_u,), σ_k (n_soft,).
    Rows = [initial state + dynamics | input bounds | rate bounds | soft upper | soft lower |
    slack ≥ 0]. Each accessor returns a ``slice``; the ``*_all`` ones cover a whole block.
    ``n_soft`` counts every bounded signal (:class:`SignalConstraint`), soft or hard: a hard
    one keeps its slack, with coefficient 0 in its rows.
    """

    horizon: int
    n_x: int
    n_u: int
    n_soft: int
    has_rate: bool

    # ---- decision vector ------------------------------------------------------------------
    @property
    def n_z(self) -> int:
        return (self.horizon + 1) * self.n_x + self.horizon * self.n_u + self.horizon * self.n_soft

    @property
    def _u_start(self) -> int:
        return (self.horizon + 1) * self.n_x

    @property
    def _s_start(self) -> int:
        return self._u_start + self.horizon * self.n_u

    def x(self, k: int) -> slice:
        """Scaled state x̃_k, k = 0..N."""
        self._check_k(k, 0, self.horizon, "x")
        return slice(k * self.n_x, (k + 1) * self.n_x)

    def u(self, k: int) -> slice:
        """Scaled input ũ_k, k = 0..N−1."""
        self._check_k(k, 0, self.horizon - 1, "u")
        a = self._u_start + k * self.n_u
        return slice(a, a + self.n_u)

    def slack(self, k: int) -> slice:
        """Slacks of the soft bounds at stage k = 1..N, in units of ``MPCDesign.slack_scale``
        (σ_k = slack_scale · z[slack(k)], σ the violation as a fraction of the bound)."""
        self._check_k(k, 1, self.horizon, "slack")
        a = self._s_start + (k - 1) * self.n_soft
        return slice(a, a + self.n_soft)

    def x_all(self) -> slice:
        return slice(0, self._u_start)

    def u_all(self) -> slice:
        return slice(self._u_start, self._s_start)

    def slack_all(self) -> slice:
        return slice(self._s_start, self.n_z)

    # ---- constraint rows ------------------------------------------------------------------
    @property
    def n_rows(self) -> int:
        n = self.horizon
        return (n + 1) * self.n_x + n * self.n_u * (2 if self.has_rate else 1) + 3 * n * self.n_soft

    def row_initial(self) -> slice:
        """x̃_0 = x̃(t): the rows whose bounds carry the measured state."""
        return slice(0, self.n_x)

    def row_dynamics(self, k: int) -> slice:
        """x̃_{k+1} − Ã x̃_k − B̃ ũ_k = 0, k = 0..N−1."""
        self._check_k(k, 0, self.horizon - 1, "row_dynamics")
        return slice((k + 1) * self.n_x, (k + 2) * self.n_x)

    @property
    def _r_input(self) -> int:
        return (self.horizon + 1) * self.n_x

    @property
    def _r_rate(self) -> int:
        return self._r_input + self.horizon * self.n_u

    @property
    def _r_soft(self) -> int:
        return self._r_rate + (self.horizon * self.n_u if self.has_rate else 0)

    def row_input(self, k: int) -> slice:
        """Hard input bound on ũ_k."""
        self._check_k(k, 0, self.horizon - 1, "row_input")
        a = self._r_input + k * self.n_u
        return slice(a, a + self.n_u)

    def row_rate(self, k: int) -> slice:
        """Hard rate bound on ũ_k − ũ_{k−1}; row k = 0 carries the last applied input."""
        if not self.has_rate:
            raise ValueError("row_rate: this layout has no rate constraint (du_max=None)")
        self._check_k(k, 0, self.horizon - 1, "row_rate")
        a = self._r_rate + k * self.n_u
        return slice(a, a + self.n_u)

    def row_soft_upper(self, k: int) -> slice:
        """s̃_{k,j} − σ_{k,j} w̃_j ≤ h̃i_j for the bounded signals j, stage k = 1..N."""
        self._check_k(k, 1, self.horizon, "row_soft_upper")
        a = self._r_soft + (k - 1) * self.n_soft
        return slice(a, a + self.n_soft)

    def row_soft_lower(self, k: int) -> slice:
        """s̃_{k,j} + σ_{k,j} w̃_j ≥ l̃o_j."""
        self._check_k(k, 1, self.horizon, "row_soft_lower")
        a = self._r_soft + (self.horizon + k - 1) * self.n_soft
        return slice(a, a + self.n_soft)

    def row_slack(self, k: int) -> slice:
        """σ_k ≥ 0."""
        self._check_k(k, 1, self.horizon, "row_slack")
        a = self._r_soft + (2 * self.horizon + k - 1) * self.n_soft
        return slice(a, a + self.n_soft)

    # ---- index maps for warm starts ---------------------------------------------------------
    def shift_primal(self) -> np.ndarray:
        """Index array i ↦ source index: z_shifted = z[idx] moves every stage one step earlier
        and repeats the last stage (the shifted previous solution used as warm start)."""
        idx = np.arange(self.n_z)
        n = self.horizon
        for k in range(n + 1):
            idx[self.x(k)] = np.arange(self.n_z)[self.x(min(k + 1, n))]
        for k in range(n):
            idx[self.u(k)] = np.arange(self.n_z)[self.u(min(k + 1, n - 1))]
        for k in range(1, n + 1):
            idx[self.slack(k)] = np.arange(self.n_z)[self.slack(min(k + 1, n))]
        return idx

    def shift_dual(self) -> np.ndarray:
        """Row index array for the shifted multipliers (same convention as :meth:`shift_primal`)."""
        idx = np.arange(self.n_rows)
        rows = np.arange(self.n_rows)
        n = self.horizon
        for k in range(n):
            idx[self.row_dynamics(k)] = rows[self.row_dynamics(min(k + 1, n - 1))]
            idx[self.row_input(k)] = rows[self.row_input(min(k + 1, n - 1))]
            if self.has_rate:
                idx[self.row_rate(k)] = rows[self.row_rate(min(k + 1, n - 1))]
        idx[self.row_initial()] = rows[self.row_dynamics(0)]
        for k in range(1, n + 1):
            for acc in (self.row_soft_upper, self.row_soft_lower, self.row_slack):
                idx[acc(k)] = rows[acc(min(k + 1, n))]
        return idx

    def _check_k(self, k: int, lo: int, hi: int, what: str) -> None:
        if not lo <= k <= hi:
            raise IndexError(f"{what}({k}): stage must be in {lo}..{hi}")


@dataclass(frozen=True)
class MPCDesign:
    """A frozen linear MPC design (see the module docstring for the problem).

    Attributes
    ----------
    model : the discrete model restricted to the control input (B has one column per input)
    horizon : N, number of predicted moves
    Q, R : stage weights, (n_x, n_x), (n_u, n_u)
    S : terminal weight, the DARE solution (n_x, n_x)
    lqr : the discrete LQR design whose gain K is the unconstrained solution and the fallback
    u_min, u_max : hard input bounds [input unit] (absolute, not deviations)
    du_max : hard bound on the input change per sample [input unit] or None
    constraints : the bounded signals (states and outputs), :class:`SignalConstraint`
    slack_l1, slack_l2 : ρ₁, ρ₂ of the slack penalty (per unit fractional violation)
    x_scale, u_scale : the scaling of the QP (n_x,), (n_u,), in the states' and inputs' units
    reference_state : the state a setpoint moves
    """

    model: LinearModel
    horizon: int
    Q: np.ndarray
    R: np.ndarray
    S: np.ndarray
    lqr: LQRDesign
    u_min: float
    u_max: float
    du_max: float | None
    constraints: tuple[SignalConstraint, ...]
    slack_l1: float
    slack_l2: float
    x_scale: np.ndarray
    u_scale: np.ndarray
    reference_state: str | None = None

    @property
    def n_x(self) -> int:
        return self.model.n_x

    @property
    def n_u(self) -> int:
        return self.model.n_u

    @property
    def dt(self) -> float:
        return self.model.dt

    @property
    def layout(self) -> QPLayout:
        return QPLayout(self.horizon, self.n_x, self.n_u, len(self.constraints), self.du_max is not None)

    @property
    def soft_index(self) -> tuple[int, ...]:
        """State indices of the constraints, for code that knows only symmetric state bounds
        about the operating point (the benchmarks); ValueError for any other constraint."""
        self._check_symmetric_states()
        return tuple(c.state_index for c in self.constraints)

    @property
    def soft_bound(self) -> np.ndarray:
        """Half-widths b_j of |x_j − x_op,j| ≤ b_j (see :attr:`soft_index`)."""
        self._check_symmetric_states()
        return np.array([c.upper for c in self.constraints], float)

    def _check_symmetric_states(self) -> None:
        for c in self.constraints:
            if c.state_index is None or not c.soft or c.lower != -c.upper:
                raise ValueError(f"constraint {c.name!r} is not a symmetric soft bound on a state")

    @property
    def slack_scale(self) -> float:
        """σ per unit of the QP's slack variable: 1/ρ₁ (so the L1 term has weight 1)."""
        return 1.0 / self.slack_l1

    @property
    def position_index(self) -> int | None:
        """Index of the reference state (the one a setpoint moves), None without one."""
        return None if self.reference_state is None else self.model.state_names.index(self.reference_state)

    def reference_row(self) -> np.ndarray:
        """e (n_x,): the unit row of the reference state (zeros without one)."""
        e = np.zeros(self.n_x)
        if self.reference_state is not None:
            e[self.position_index] = 1.0
        return e


def _positive_or_none(name: str, value) -> float | None:
    if value is None:
        return None
    v = float(value)
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a positive finite number or None, got {value!r}")
    return v


def mpc_design(
    model_d: LinearModel,
    horizon: int,
    Q,
    R,
    u_max: float,
    *,
    bounds=(),
    du_max: float | None = None,
    u_min: float | None = None,
    control_input: str | None = None,
    reference_state: str | None = None,
    slack_l1: float = 1.0e3,
    slack_l2: float = 10.0,
    x_scale=None,
    u_scale=None,
) -> MPCDesign:
    """Design a constrained linear MPC (problem in the module docstring).

    Parameters
    ----------
    model_d : discrete LinearModel (dt > 0 [s]) in deviation variables around (x_op, u_op)
    horizon : N ≥ 1, number of predicted moves
    Q : (n_x, n_x) symmetric PSD stage weight on the states
    R : (1, 1) positive weight on the input [1/input unit²]
    u_max : upper input bound [input unit] (> 0); the lower bound is −u_max unless ``u_min`` is given
    bounds : ``plants.problem.Bound`` on states or outputs of the model (absolute limits, soft
        or hard); each becomes a :class:`SignalConstraint`
    du_max : hard bound on |u_k − u_{k−1}| [input unit per sample] (None = no rate bound)
    u_min : lower input bound [input unit] (< u_max); default −u_max
    control_input : name of the model input that the MPC moves (default its first); other
        inputs are dropped
    reference_state : the state a setpoint moves (default: the model's first state)
    slack_l1, slack_l2 : ρ₁ > 0, ρ₂ ≥ 0 of the slack penalty (σ = violation / width)
    x_scale, u_scale : override the Bryson scaling, (n_x,) [state units] and (1,) [input unit]

    Raises
    ------
    ValueError naming the parameter: N < 1, a continuous model, bounds on unknown variables,
    weights of the wrong size or definiteness, or hard input bounds that exclude u_op.
    """
    if not isinstance(model_d, LinearModel) or not model_d.is_discrete:
        raise ValueError("model_d must be a discrete LinearModel (dt > 0); use discretize(model, dt)")
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ValueError(f"horizon must be an integer >= 1, got {horizon!r}")
    if control_input is None:
        control_input = model_d.input_names[0]
    if control_input not in model_d.input_names:
        raise ValueError(f"control_input {control_input!r} is not an input of model_d; inputs are {list(model_d.input_names)}")
    j = model_d.input_names.index(control_input)
    model = LinearModel(
        A=model_d.A, B=model_d.B[:, [j]], C=model_d.C, D=model_d.D[:, [j]], dt=model_d.dt,
        x_op=np.asarray(model_d.x_op, float), u_op=np.asarray(model_d.u_op, float).reshape(-1)[[j]],
        state_names=model_d.state_names, input_names=(control_input,), output_names=model_d.output_names,
        y_op=model_d.y_op,
    )
    n_x = model.n_x
    Q, R = check_cost_weights(Q, R, model.state_names, control_input)

    u_max_v = _positive_or_none("u_max", u_max)
    if u_max_v is None:
        raise ValueError("u_max must be a positive finite number [input unit], got None")
    u_min_v = -u_max_v if u_min is None else float(u_min)
    if not np.isfinite(u_min_v) or u_min_v >= u_max_v:
        raise ValueError(f"u_min must be finite and < u_max={u_max_v}, got {u_min!r}")
    u_op = float(model.u_op[0])
    if not u_min_v <= u_op <= u_max_v:
        raise ValueError(f"u_max/u_min: hard input bounds [{u_min_v}, {u_max_v}] exclude the operating-point input u_op={u_op} (infeasible)")
    du_v = _positive_or_none("du_max", du_max)
    if reference_state is None:
        reference_state = model.state_names[0]
    if reference_state not in model.state_names:
        raise ValueError(f"reference_state: model has no state {reference_state!r}; states are {list(model.state_names)}")
    constraints = signal_constraints(model, bounds)

    for name, value, strict in (("slack_l1", slack_l1, True), ("slack_l2", slack_l2, False)):
        v = float(value)
        if not np.isfinite(v) or v < 0 or (strict and v == 0):
            raise ValueError(f"{name} must be a finite number {'> 0' if strict else '>= 0'}, got {value!r}")

    if x_scale is None:
        # Bryson's rule read backwards: Q_jj = 1/x_max,j² → x_max,j = 1/√Q_jj; a state with no
        # weight is scaled by the width of its bound if it has one, else left in its own unit.
        diag = np.diag(Q)
        xs = np.ones(n_x)
        for c in constraints:
            if c.state_index is not None:
                xs[c.state_index] = c.width
        xs = np.where(diag > 0, 1.0 / np.sqrt(np.where(diag > 0, diag, 1.0)), xs)
    else:
        xs = np.asarray(x_scale, float).reshape(-1)
        if xs.shape != (n_x,) or np.any(~np.isfinite(xs)) or np.any(xs <= 0):
            raise ValueError(f"x_scale must be {n_x} positive finite numbers, got {x_scale!r}")
    if u_scale is None:
        us = np.array([1.0 / np.sqrt(R[0, 0])])   # Bryson: R = 1/u_max²
    else:
        us = np.asarray(u_scale, float).reshape(-1)
        if us.shape != (1,) or not np.isfinite(us[0]) or us[0] <= 0:
            raise ValueError(f"u_scale must be one positive finite number [input unit], got {u_scale!r}")

    lqr_d = dlqr(model.A, model.B, Q, R, dt=model.dt)
    return MPCDesign(
        model=model, horizon=int(horizon), Q=Q, R=R, S=lqr_d.S, lqr=lqr_d,
        u_min=u_min_v, u_max=u_max_v, du_max=du_v, constraints=constraints,
        slack_l1=float(slack_l1), slack_l2=float(slack_l2), x_scale=xs, u_scale=us,
        reference_state=reference_state,
    )


def constraint_rows(design: MPCDesign) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The bounded signals in the QP's scaling: (Cs (n_s, n_x), Ds (n_s, n_u), lower (n_s,),
    upper (n_s,), width (n_s,)) with s̃ = Cs x̃ + Ds ũ and lower − w̃ σ ≤ s̃ ≤ upper + w̃ σ;
    width 0 for a hard bound. A state's row is exactly the unit row of x̃_i."""
    Dx, Du = design.x_scale, design.u_scale
    n_s = len(design.constraints)
    Cs, Ds = np.zeros((n_s, design.n_x)), np.zeros((n_s, design.n_u))
    lo, hi, coeff = np.zeros(n_s), np.zeros(n_s), np.zeros(n_s)
    for r, c in enumerate(design.constraints):
        g = c.scale(Dx)
        if c.state_index is not None:
            Cs[r, c.state_index] = 1.0
        else:
            Cs[r] = c.c * Dx / g
            Ds[r] = c.d * Du / g
        lo[r], hi[r] = c.lower / g, c.upper / g
        coeff[r] = c.width / g if c.soft else 0.0
    return Cs, Ds, lo, hi, coeff


@dataclass(frozen=True)
class ScaledQP:
    """The MPC as  minimize ½ zᵀPz + qᵀz  subject to  l ≤ A z ≤ u  in scaled variables.

    ``l`` and ``u`` are templates for x(t) = x_op, no reference and no previous input; the
    controller overwrites the rows named by the layout. The linear term is
    q = q_ref @ r with r the reference state's setpoint deviation at stages 0..N (q is 0 for r = 0).
    """

    P: sp.csc_matrix
    A: sp.csc_matrix
    l: np.ndarray
    u: np.ndarray
    q0: np.ndarray
    q_ref: np.ndarray
    layout: QPLayout
    cost_scale: float


def build_qp(design: MPCDesign, normalize_cost: bool = False) -> ScaledQP:
    """Assemble the scaled sparse QP of ``design`` once (P symmetric, A and P in CSC).

    With ``normalize_cost`` the cost is divided by ``cost_scale`` = max diagonal of the scaled
    P (same minimizer). The default keeps the Bryson-scaled cost (Q̃ = 2I, R̃ = 2) as it is: the
    terminal weight dominates the maximum, and dividing by it flattens the cost in ũ so that
    OSQP's dual tolerance no longer bounds the error of the force.
    """
    L = design.layout
    N, n_x, n_u, n_s = L.horizon, L.n_x, L.n_u, L.n_soft
    Dx, Du = design.x_scale, design.u_scale
    A_t = design.model.A * (1.0 / Dx)[:, None] * Dx[None, :]   # Dx⁻¹ A Dx
    B_t = design.model.B * (1.0 / Dx)[:, None] * Du[None, :]   # Dx⁻¹ B Du
    Q_t = design.Q * np.outer(Dx, Dx)
    S_t = design.S * np.outer(Dx, Dx)
    R_t = design.R * np.outer(Du, Du)

    # slacks enter as s = σ / sig with sig = 1/ρ₁, so the L1 term is Σ s with unit weight:
    # a linear cost of size ρ₁ would otherwise set OSQP's relative dual tolerance
    sig = design.slack_scale
    # ---- cost: ½zᵀPz = Σ x̃ᵀQ̃x̃ + x̃_NᵀS̃x̃_N + Σ ũᵀR̃ũ + ρ₂ Σ σ² ----
    blocks = [2.0 * Q_t] * N + [2.0 * S_t] + [2.0 * R_t] * N
    if n_s:
        blocks.append(2.0 * design.slack_l2 * sig**2 * np.eye(N * n_s))
    P = sp.block_diag(blocks, format="csc")
    q0 = np.zeros(L.n_z)
    if n_s:
        q0[L.slack_all()] = design.slack_l1 * sig   # = 1: ρ₁σ = s
    # reference: −2 Q̃ r̃_k on x̃_k, with r̃_k = e_ref · r_k / Dx_ref
    e = design.reference_row() / Dx
    q_ref = np.zeros((L.n_z, N + 1))
    for k in range(N + 1):
        W = S_t if k == N else Q_t
        q_ref[L.x(k), k] = -2.0 * W @ e
    cost_scale = float(max(P.diagonal().max(), 1e-12)) if normalize_cost else 1.0
    P = (P / cost_scale).tocsc()
    q0 = q0 / cost_scale
    q_ref = q_ref / cost_scale

    # ---- constraints ----
    rows = []
    # initial state and dynamics: x̃_0 = x̃(t); x̃_{k+1} − Ã x̃_k − B̃ ũ_k = 0
    Ax_dyn = sp.eye((N + 1) * n_x) - sp.kron(sp.eye(N + 1, k=-1), A_t)
    Au_dyn = sp.vstack([sp.csc_matrix((n_x, N * n_u)), sp.kron(sp.eye(N), -B_t)])
    As_dyn = sp.csc_matrix(((N + 1) * n_x, N * n_s))
    rows.append(sp.hstack([Ax_dyn, Au_dyn, As_dyn]))
    l_parts = [np.zeros((N + 1) * n_x)]
    u_parts = [np.zeros((N + 1) * n_x)]
    # hard input bounds
    u_op = design.model.u_op
    rows.append(sp.hstack([sp.csc_matrix((N * n_u, (N + 1) * n_x)), sp.eye(N * n_u), sp.csc_matrix((N * n_u, N * n_s))]))
    l_parts.append(np.tile((design.u_min - u_op) / Du, N))
    u_parts.append(np.tile((design.u_max - u_op) / Du, N))
    # hard rate bounds: ũ_k − ũ_{k−1}; row 0 is ũ_0 with bounds around the last input
    if design.du_max is not None:
        D = sp.eye(N * n_u) - sp.eye(N * n_u, k=-n_u)
        rows.append(sp.hstack([sp.csc_matrix((N * n_u, (N + 1) * n_x)), D, sp.csc_matrix((N * n_u, N * n_s))]))
        lim = np.tile(design.du_max / Du, N)
        lo, hi = -lim.copy(), lim.copy()
        lo[:n_u], hi[:n_u] = -np.inf, np.inf   # no previous input known yet
        l_parts.append(lo)
        u_parts.append(hi)
    # bounded signals: s̃_j ∓ σ w̃_j within [l̃o_j, h̃i_j], σ ≥ 0 (σ in fractions of the width;
    # a hard bound's coefficient is 0); stage k reads x̃_k and ũ_{k−1}
    if n_s:
        sel, Ds, lo_t, hi_t, w_t = constraint_rows(design)
        coeff = w_t * sig
        Sx = sp.hstack([sp.csc_matrix((N * n_s, n_x)), sp.kron(sp.eye(N), sel)])
        Zu = sp.kron(sp.eye(N), Ds) if np.any(Ds) else sp.csc_matrix((N * n_s, N * n_u))
        Bs = sp.kron(sp.eye(N), sp.diags(coeff))
        rows.append(sp.hstack([Sx, Zu, -Bs]))
        l_parts.append(np.full(N * n_s, -np.inf))
        u_parts.append(np.tile(hi_t, N))
        rows.append(sp.hstack([Sx, Zu, Bs]))
        l_parts.append(np.tile(lo_t, N))
        u_parts.append(np.full(N * n_s, np.inf))
        rows.append(sp.hstack([sp.csc_matrix((N * n_s, (N + 1) * n_x + N * n_u)), sp.eye(N * n_s)]))
        l_parts.append(np.zeros(N * n_s))
        u_parts.append(np.full(N * n_s, np.inf))
    A = sp.vstack(rows, format="csc")
    A.eliminate_zeros()
    P.eliminate_zeros()
    l = np.concatenate(l_parts)
    u = np.concatenate(u_parts)
    assert A.shape == (L.n_rows, L.n_z), (A.shape, L.n_rows, L.n_z)
    return ScaledQP(P=P, A=A, l=l, u=u, q0=q0, q_ref=q_ref, layout=L, cost_scale=cost_scale)


# ============================================================================================
# Shared by the MPC controllers: failure policy, the Clarabel retry, the LQR rollout, and the
# step protocol (state scaling, reference, last input, soft-bound measures, ControlStep).
# ============================================================================================

#: What a controller does when its solver does not return a solution.
FAILURE_POLICIES = ("raise", "hold_last", "fallback_lqr")

#: Bounds beyond this magnitude mean "no bound" (OSQP_INFTY; Clarabel gets no row for them).
QP_INFTY = 1e30


class MPCSolverError(RuntimeError):
    """The MPC solver returned no usable solution and the failure policy is ``raise``."""


def check_failure_policy(on_failure: str) -> str:
    if on_failure not in FAILURE_POLICIES:
        raise ValueError(f"on_failure must be one of {FAILURE_POLICIES}, got {on_failure!r}")
    return on_failure


def apply_failure_policy(policy: str, solver_status: str, x0: np.ndarray, K: np.ndarray,
                         u_op: np.ndarray, u_min: float, u_max: float, u_last: np.ndarray | None,
                         extras: dict, t0: float) -> ControlStep:
    """The ControlStep for a failed solve under ``policy`` (shared by the MPC controllers).

    ``fallback_lqr`` applies u = u_op − K x0 clipped to [u_min, u_max]; if x0 is not finite it
    cannot, and holds the last input instead (status ``hold_last``, extras["fallback"] says why).
    ``hold_last`` repeats ``u_last`` (u_op before the first move).
    """
    if policy == "raise":
        raise MPCSolverError(f"MPC solver failed: {solver_status}")
    hold = u_op.copy() if u_last is None else np.asarray(u_last, float).copy()
    if policy == "fallback_lqr":
        u = np.clip(u_op - K @ x0, u_min, u_max)
        if np.all(np.isfinite(u)):
            return ControlStep(u=u, status=STATUS_FALLBACK_LQR, solve_time=time.perf_counter() - t0, extras=extras)
        extras = dict(extras, fallback="state not finite: LQR move undefined, held last input")
    return ControlStep(u=hold, status=STATUS_HOLD_LAST, solve_time=time.perf_counter() - t0, extras=extras)


class ClarabelRetry:
    """The scaled sparse QP of :func:`build_qp` solved by Clarabel (interior point): slower,
    but it converges where a first-order or active-set solver gives up — typically far outside
    a soft bound, where many slacks are active (LP-like). l ≤ Az ≤ u becomes Az + s = b with s
    in {0} (equality rows) or s ≥ 0.

    The Clarabel solver is set up once per pattern of equality / finite-bound rows (the
    pattern changes only when a rate row gets its first bounds) and then only ``q`` and ``b``
    are updated, which skips the symbolic factorization on every retry."""

    def __init__(self, P, A, settings: dict | None = None) -> None:
        import clarabel

        self._clarabel = clarabel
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
        clarabel = self._clarabel
        eq = l == u
        up = ~eq & (u < QP_INFTY)
        lo = ~eq & (l > -QP_INFTY)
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


@dataclass(frozen=True)
class LQRRollout:
    """The unconstrained solution of the scaled sparse QP as an affine map of x̃(t).

    With the DARE terminal cost the LQR rollout x̃_{k+1} = (Ã − B̃K̃) x̃_k, ũ_k = −K̃ x̃_k is the
    QP's exact optimum whenever it violates no inequality row and the reference is at the
    operating point: z = Φ x̃(t), y = Ψ x̃(t) + y_c (dynamics multipliers = costates −2 S̃ x̃_{k+1},
    slack rows −ρ₁). ``PhiPsiA`` = [Φ; Ψ; A_ineq Φ] gives the rollout, its duals and its
    inequality rows (``rows_ineq``) in one product. ``tail_*`` extend a shifted solution by one
    LQR move from x̃_{N−1}: ũ_{N−1}, x̃_N and the costate of x̃_N.
    """

    Phi: np.ndarray
    Psi: np.ndarray
    y_c: np.ndarray
    PhiPsiA: np.ndarray
    rows_ineq: slice
    tail_u: np.ndarray
    tail_x: np.ndarray
    tail_y: np.ndarray


def lqr_rollout(design: MPCDesign, qp: ScaledQP) -> LQRRollout:
    """The :class:`LQRRollout` of ``design`` in the layout and scaling of ``qp``."""
    L = qp.layout
    Dx, Du = design.x_scale, design.u_scale
    K_t = design.lqr.K * (1.0 / Du)[:, None] * Dx[None, :]
    A_t = design.model.A * (1.0 / Dx)[:, None] * Dx[None, :]
    B_t = design.model.B * (1.0 / Dx)[:, None] * Du[None, :]
    costate = -2.0 * (design.S * np.outer(Dx, Dx)) / qp.cost_scale

    def rollout(xt0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z = np.zeros(L.n_z)
        y = np.zeros(L.n_rows)
        x = xt0
        y[L.row_initial()] = costate @ x
        for k in range(L.horizon):
            z[L.x(k)] = x
            u = -K_t @ x
            z[L.u(k)] = u
            x = A_t @ x + B_t @ u
            y[L.row_dynamics(k)] = costate @ x
            if L.n_soft:
                y[L.row_slack(k + 1)] = -qp.q0[L.slack(k + 1)]
        z[L.x(L.horizon)] = x
        return z, y

    z_c, y_c = rollout(np.zeros(design.n_x))
    cols = [rollout(e) for e in np.eye(design.n_x)]
    Phi = np.column_stack([c[0] - z_c for c in cols])
    Psi = np.column_stack([c[1] - y_c for c in cols])
    rows_ineq = slice(L.row_input(0).start, L.n_rows)
    A_ineq_Phi = qp.A.tocsr()[rows_ineq] @ Phi
    tail_x = A_t - B_t @ K_t
    return LQRRollout(Phi=Phi, Psi=Psi, y_c=y_c, PhiPsiA=np.vstack([Phi, Psi, A_ineq_Phi]),
                      rows_ineq=rows_ineq, tail_u=-K_t, tail_x=tail_x, tail_y=costate @ tail_x)


class LinearMPCController:
    """The step protocol shared by the linear MPC controllers (one :class:`MPCDesign`).

    A subclass solves; this class owns what is not the solver: the failure policy, the
    scaling of the measured state, the reference, the last applied input (for the rate
    bound), the soft-bound measures and the ControlStep with its extras (``iterations``,
    ``solver_status``, ``solver``, ``x_pred`` (N+1, n_x) [absolute state units], ``slack_max``
    (largest predicted σ), ``violation_now`` (σ of the measured state), ``reference``).
    """

    def __init__(self, design: MPCDesign, reference: Callable[[float], float] | None,
                 on_failure: str) -> None:
        self.design = design
        self.reference = reference
        self.on_failure = check_failure_policy(on_failure)
        self._inv_xs = 1.0 / design.x_scale
        self._x_op = np.asarray(design.model.x_op, float)
        self._u_op = np.asarray(design.model.u_op, float)
        self._ipos = design.position_index
        self._ref_op = 0.0 if self._ipos is None else float(self._x_op[self._ipos])
        # (state index, 1/width, operating value, lower, upper) of the bounds on states, and the
        # same with the state row c for the outputs (measured through c·(x − x_op))
        self._state_bounds = [(c.state_index, 1.0 / c.width, c.lower, c.upper)
                              for c in design.constraints if c.state_index is not None]
        self._output_bounds = [(c.c, 1.0 / c.width, c.lower, c.upper)
                               for c in design.constraints if c.state_index is None]
        self._K = design.lqr.K
        self._u_applied: np.ndarray | None = None
        self._u_cmd_last: np.ndarray | None = None

    def observe_applied(self, t: float, u_applied) -> None:
        self._u_applied = np.asarray(u_applied, float).reshape(-1)[: self.design.n_u].copy()

    def _forget_inputs(self) -> None:
        self._u_applied = None
        self._u_cmd_last = None

    def _last_input(self) -> np.ndarray | None:
        """The force the rate bound is measured from: the applied one if known, else the last
        command (None before the first move)."""
        return self._u_applied if self._u_applied is not None else self._u_cmd_last

    def _reference_dev(self, t: float) -> tuple[float, float]:
        """(absolute setpoint of the reference state, its deviation from the operating point) at time t."""
        if self.reference is None or self._ipos is None:
            return self._ref_op, 0.0
        r_abs = float(self.reference(t))
        return r_abs, r_abs - self._ref_op

    def _violation(self, y: np.ndarray) -> float:
        """σ of the measured state: the largest excess of a bounded signal beyond its limits, in
        units of its width (outputs through their linearized row on the state), ≥ 0."""
        worst = 0.0
        for i, inv_w, lo, hi in self._state_bounds:
            dev = y.item(i) - self._x_op.item(i)
            v = max(dev - hi, lo - dev) * inv_w
            if v > worst:
                worst = v
        if self._output_bounds:
            dx = np.asarray(y, float)[: self.design.n_x] - self._x_op
            for c, inv_w, lo, hi in self._output_bounds:
                dev = float(c @ dx)
                worst = max(worst, max(dev - hi, lo - dev) * inv_w)
        return worst

    def _solved(self, t0: float, u_cmd: np.ndarray, status: str, extras: dict, r_abs: float) -> ControlStep:
        self._u_cmd_last = u_cmd
        if self.reference is not None:
            extras["reference"] = np.array([r_abs])
        return ControlStep(u=u_cmd, status=status, solve_time=time.perf_counter() - t0, extras=extras)

    def _failure(self, t0: float, x0: np.ndarray, solver_status: str, iterations: int) -> ControlStep:
        extras = {
            "iterations": int(iterations), "solver_status": solver_status, "solver": "none",
            "x_pred": np.full((self.design.horizon + 1, self.design.n_x), np.nan),
            "slack_max": float("nan"), "violation_now": float("nan"),
        }
        return apply_failure_policy(
            self.on_failure, solver_status, x0, self._K, self._u_op, self.design.u_min,
            self.design.u_max, self._last_input(), extras, t0,
        )


#: Clarabel settings of the reference solution (benchmarks, tests): gaps and feasibility 1e-12.
#: The QP is Bryson-scaled already; Clarabel's own equilibration on top of it left the first
#: move up to 3.6e-6 N off the exact (LQR) solution at an unconstrained state far from
#: upright (v = −2.3 m/s, ω = 2.3 rad/s), 2e-8 N without it and with tight iterative refinement.
CLARABEL_REFERENCE: dict = dict(tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12, tol_ktratio=1e-10,
                                max_iter=400, equilibrate_enable=False, iterative_refinement_reltol=1e-16,
                                iterative_refinement_abstol=1e-16, iterative_refinement_max_iter=50)


class ClarabelReference:
    """The reference solution of a design: its scaled sparse QP (:func:`build_qp`) solved by
    Clarabel at :data:`CLARABEL_REFERENCE`, independent of any warm start. ``solve(x, u_prev,
    reference)`` takes the absolute state (n_x,), the last applied input (None: no rate
    window on the first move) and the reference state's absolute setpoint (None: the operating point);
    it returns (first move [input unit], status, z). "AlmostSolved" (Clarabel's reduced accuracy,
    reached at 1e-12 on some states) is accepted; any other status raises."""

    def __init__(self, design: MPCDesign, settings: dict | None = None) -> None:
        self.design = design
        self.qp = build_qp(design)
        self._solver = ClarabelRetry(self.qp.P, self.qp.A, {**CLARABEL_REFERENCE, **(settings or {})})

    def solve(self, x, u_prev=None, reference: float | None = None) -> tuple[float, str, np.ndarray]:
        d, qp, L = self.design, self.qp, self.qp.layout
        l = np.clip(qp.l, -QP_INFTY, QP_INFTY)
        u = np.clip(qp.u, -QP_INFTY, QP_INFTY)
        xt = (np.asarray(x, float) - d.model.x_op) / d.x_scale
        l[L.row_initial()] = xt
        u[L.row_initial()] = xt
        if L.has_rate and u_prev is not None:
            c = (np.atleast_1d(np.asarray(u_prev, float)) - d.model.u_op) / d.u_scale
            lim = d.du_max / d.u_scale
            l[L.row_rate(0)] = c - lim
            u[L.row_rate(0)] = c + lim
        r = 0.0 if reference is None or d.position_index is None else (
            float(reference) - float(d.model.x_op[d.position_index]))
        q = qp.q0 + qp.q_ref.sum(axis=1) * r
        solved, status, _, z, _ = self._solver.solve(q, l, u)
        if not solved and status != "AlmostSolved":
            raise RuntimeError(f"Clarabel reference: {status}")
        return float(d.model.u_op[0] + z[L.u(0)][0] * d.u_scale[0]), status, z

    def active(self, z: np.ndarray, x, u_prev=None, tol: float = 1e-7) -> dict[str, bool]:
        """Which inequalities hold with equality (or are violated, for soft bounds) at the
        reference optimum z: {"input", "rate", <each constraint's name>} (tol in scaled units),
        the constraints by the names the design gave them."""
        d, L = self.design, self.qp.layout
        Du = float(d.u_scale[0])
        u = d.model.u_op[0] + np.array([z[L.u(k)][0] for k in range(L.horizon)]) * Du
        out = {"input": bool(np.any(u >= d.u_max - tol * Du) or np.any(u <= d.u_min + tol * Du))}
        out["rate"] = False
        if d.du_max is not None:
            prev = np.concatenate([[np.nan if u_prev is None else float(np.atleast_1d(u_prev)[0])], u[:-1]])
            du = np.abs(u - prev)
            out["rate"] = bool(np.nanmax(du) >= d.du_max - tol * Du) if np.any(np.isfinite(du)) else False
        xs = z[L.x_all()].reshape(L.horizon + 1, d.n_x) * d.x_scale
        us = np.array([z[L.u(k)] for k in range(L.horizon)]) * d.u_scale
        for c in d.constraints:
            s = xs[1:] @ c.c + us @ c.d
            g = c.scale(d.x_scale)
            out[c.name] = bool(np.any(s >= c.upper - tol * g) or np.any(s <= c.lower + tol * g))
        return out

    def is_hard(self, z: np.ndarray, x, u_prev=None, tol: float = 1e-7) -> bool:
        """A step is hard when any inequality is active at the reference optimum."""
        return any(self.active(z, x, u_prev, tol).values())
