"""Controller kinds: the parameters each accepts in an experiment file, and its factory.

A factory turns a :class:`DesignContext` (the design model, discretized at the control period,
the common weights and the constraints) plus the kind's parameters into a :class:`Built`: the
cosim ``Controller``, the design-order states it measures, and a JSON summary of the design
for the manifest: ``gains``, ``poles`` (closed loop at the control period, z-plane, [[re, im], ...]),
``poles_continuous`` (s-plane poles of the continuous design with the same weights or poles, where
one exists), ``margins`` ({"sampled": ..., "continuous": ...} of the loop broken at the plant
input: the linear law at the operating point with its integrators, filter or PID states, the
sampled one with the experiment's computation delay, :mod:`designs.loops`) and ``nyquist`` (the
sampled loop's frequency response and exclusion disk, for the report's Nyquist plot), for every
kind with a linear law (:attr:`Kind.linear_law`). ``designs`` is imported inside the factories
only, so reading and validating experiment files stays light.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

from experiments.checks import check_matrix, check_number, check_weight
from plants.interface import cartpole_layout

FAILURE_POLICIES = ("raise", "hold_last", "fallback_lqr")


@dataclass(frozen=True)
class ParamSpec:
    """One parameter of a controller kind.

    type : "Q" (n×n weight over plant.states, PSD; also a table state = weight), "R" (1×1
        weight, PD), "number", "positive", "int", "choice", "measured" (list of FMU states or
        outputs), "stds" (table measured name -> std > 0), "poles" (n numbers or [re, im]
        pairs, s-plane [1/s]), "string"
    default : value when the key is absent (None: the experiment's default, e.g. [cost] Q)
    doc : one line for the README
    """

    type: str
    default: Any = None
    doc: str = ""
    choices: tuple[str, ...] = ()
    required: bool = False

    def check(self, t, key: str, plant=None) -> Any:
        """Validate ``t.data[key]`` (t is an :class:`experiments.checks.Table`); return the value."""

        path = t.key(key)
        if key not in t.data:
            if self.required:
                t.require(key)
            return self.default
        v = t.data[key]
        if self.type == "Q":
            return [list(r) for r in check_weight(t, path, v, _state_names(plant))]
        if self.type == "R":
            return [list(r) for r in check_matrix(t, path, v, 1, definite=True)]
        if self.type in ("number", "positive"):
            return check_number(t, path, v, positive=self.type == "positive")
        if self.type == "int":
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                t.fail(path, f"must be an integer >= 1, got {v!r}", "an integer >= 1")
            return v
        if self.type in ("choice", "string"):
            if not isinstance(v, str):
                t.fail(path, f"must be a string, got {v!r}", ", ".join(self.choices) or "a string")
            if self.choices and v not in self.choices:
                t.fail(path, f"unknown value {v!r}", ", ".join(self.choices))
            return v
        if self.type == "measured":
            allowed = _measurable(plant)
            if not isinstance(v, list) or not v or not all(isinstance(s, str) for s in v):
                t.fail(path, f"must be a non-empty list of state or output names, got {v!r}", ", ".join(allowed))
            for i, s in enumerate(v):
                if s not in allowed:
                    t.fail(f"{path}[{i}]", f"{s!r} is not one of plant.states or the FMU's outputs",
                           ", ".join(allowed))
            if len(set(v)) != len(v):
                t.fail(path, f"has duplicates {v!r}", "distinct state names")
            return list(v)
        if self.type == "stds":
            allowed = _measurable(plant)
            if not isinstance(v, dict):
                t.fail(path, f"must be a table name = std, got {v!r}", ", ".join(allowed))
            out = {}
            for s, std in v.items():
                if s not in allowed:
                    t.fail(f"{path}.{s}", f"{s!r} is not one of plant.states or the FMU's outputs",
                           ", ".join(allowed))
                out[s] = check_number(t, f"{path}.{s}", std, positive=True)
            return out
        if self.type == "poles":
            n = len(_state_names(plant))
            what = f"{n} s-plane poles [1/s] (one per state): numbers or [re, im] pairs (conjugates listed both), Re < 0"
            if not isinstance(v, list) or len(v) != n:
                t.fail(path, f"must list {n} poles (plant.states has {n}), got {v!r}", what)
            poles = []
            for i, p in enumerate(v):
                if isinstance(p, list) and len(p) == 2:
                    re, im = (check_number(t, f"{path}[{i}]", c) for c in p)
                else:
                    re, im = check_number(t, f"{path}[{i}]", p), 0.0
                if re >= 0:
                    t.fail(f"{path}[{i}]", f"pole {complex(re, im)} is not stable", what)
                poles.append([re, im])
            zs = np.array([complex(*p) for p in poles])
            if not np.allclose(np.sort_complex(zs), np.sort_complex(zs.conj())):
                t.fail(path, "complex poles are not in conjugate pairs", what)
            return poles
        raise AssertionError(self.type)


def _state_names(plant) -> tuple[str, ...]:
    """plant.states of the file being read (the cart-pole's when checking without a plant)."""
    if plant is None:
        from plants.interface import cartpole_interface

        return cartpole_interface().states
    return tuple(plant.states)


def _measurable(plant) -> tuple[str, ...]:
    states = _state_names(plant)
    outputs = tuple(getattr(plant, "fmu_outputs", ()) or ())
    return states + tuple(n for n in outputs if n not in states)


@dataclass(frozen=True)
class DesignContext:
    """Everything a factory needs (all built by the runner from the run's description).

    problem : the run's :class:`plants.problem.Problem` (the plant interface in FMU terms:
        roles, operating point, units; the [cost] weights; the bounds keyed by variable)
    linear : continuous LinearModel of the design model at the operating point: states
        ``plant.states``, input the control input (none for a plant without input), outputs
        the states followed by the measured and the bounded outputs that are not states (C, D
        linearized)
    linear_d : its exact ZOH discretization at ``control_period``
    nonlinear : the CasADi twin with the design parameters (None for design.model = "fmu")
    fmu_path : the plant FMU (what design.model = "fmu" imports into CasADi for the NMPC)
    control_period : [s]
    reference : position setpoint as a function of time [s] (None = regulation)
    delay_periods : the computation delay of the run [samples] (the margins' loops contain it)
    """

    linear: Any
    linear_d: Any
    nonlinear: Any
    control_period: float
    reference: Callable[[float], float] | None
    problem: Any
    fmu_path: str | None = None
    design_parameters: Mapping[str, float] | None = None
    delay_periods: int = 0

    @property
    def plant(self):
        """The plant interface (:class:`plants.interface.PlantInterface`)."""
        return self.problem.plant

    @property
    def Q(self) -> np.ndarray:
        """The experiment's [cost] Q, default of every kind's Q."""
        return np.asarray(self.problem.Q, dtype=float)

    @property
    def R(self) -> np.ndarray:
        """The experiment's [cost] R (1, 1), default of every kind's R."""
        return np.asarray(self.problem.R, dtype=float)

    @property
    def u_max(self) -> float | None:
        """|u| ≤ u_max: the control input's bound (its saturation) [input unit], None = none."""
        return self.problem.u_max

    @property
    def du_max(self) -> float | None:
        """The rate bound per control period [input unit], None = none."""
        return None if self.problem.rate is None else self.problem.rate * self.control_period


@dataclass(frozen=True)
class Built:
    """A controller ready to run: measured = the FMU names (states or outputs) it reads, in order."""

    controller: Any
    measured: tuple[str, ...]
    design: dict


@dataclass(frozen=True)
class Kind:
    """A controller kind: its parameters, an extra cross-check, and its factory."""

    params: Mapping[str, ParamSpec]
    factory: Callable[[DesignContext, Mapping[str, Any]], Built]
    doc: str
    needs: tuple[str, ...] = ()      # constraints this kind requires (e.g. "force" for MPC)
    casadi_only: bool = False
    needs_input: bool = True         # moves a control input (all kinds but open-loop)
    roles: tuple[str, ...] = ()      # plant roles it reads ("position", "angle")
    cartpole_only: bool = False      # assumes the cart-pole's 4-state layout (cascade PID)
    fmu_derivatives: bool = False    # on design.model = "fmu": needs the FMU's directional derivatives
    linear_model: bool = True        # designs on the linearization (all kinds but open-loop)
    linear_law: bool = True          # a linear feedback law at the operating point (margins exist)

    def check(self, params, *, plant, design, constraints):
        """None if consistent with the rest of the file, else (key, problem, allowed)."""
        if self.needs_input and getattr(plant, "input", "F") is None:
            return ("kind", "needs a control input; the plant has none",
                    "kind = 'open-loop' for a plant without inputs")
        for role in self.roles:
            if getattr(plant, role, role) is None:
                return ("kind", f"needs the plant's {role} (plant.{role})", f"set plant.{role}, or another kind")
        if self.cartpole_only and plant is not None and not cartpole_layout(
                plant.states, plant.position, plant.angle, [plant.op(s) for s in plant.states]):
            return ("kind", "is written for the cart-pole's layout only (4 states: position, its rate, angle, "
                    "its rate; operating point 0)", "lqr, lqi, lqg, pole-placement, mpc-osqp for other plants")
        for c in self.needs:   # "force": a bound on the control input
            if constraints.u_max(getattr(plant, "input", None)) is None:
                return ("kind", f"needs a [constraints] {c} limit",
                        f"set constraints.{c} (or a bound on the input in [constraints.bounds]), or another kind")
        if self.casadi_only and design.model != "casadi":
            return ("kind", "needs the CasADi twin of the plant (design.model = 'casadi')",
                    "design.model = 'casadi', or a linear kind")
        if self.linear_model and design.model == "fmu" and plant is not None and hasattr(plant, "fmu_model_exchange"):
            if not plant.fmu_model_exchange:
                return ("kind", f"designs on a linearization, but {plant.fmu.stem} has no Model Exchange interface",
                        "an FMU with Model Exchange, design.model = 'casadi' for the cart-pole, or kind = 'open-loop'")
            if sorted(plant.states) != sorted(plant.fmu_continuous_states):
                return ("kind", f"designs on the linearization in plant.states {list(plant.states)}, which are not the "
                        "FMU's continuous states", "plant.states = the names "
                        + ", ".join(plant.fmu_continuous_states) + " in design order, or kind = 'open-loop'")
        if self.fmu_derivatives and design.model == "fmu" and not getattr(plant, "fmu_directional", True):
            return ("kind", "needs the CasADi twin (design.model = 'casadi') or an FMU with directional derivatives "
                    f"for CasADi's FMU import; {plant.fmu.stem} has none",
                    "design.model = 'casadi', or a linear kind")
        if "solver" in self.params and params.get("solver") is not None:
            from designs.nmpc_casadi import SOLVERS

            if params["solver"] not in SOLVERS:
                return ("solver", f"unknown value {params['solver']!r}", ", ".join(SOLVERS))
        return None


# --------------------------------------------------------------------------- helpers

def _weights(ctx: DesignContext, params) -> tuple[np.ndarray, np.ndarray]:
    Q = ctx.Q if params.get("Q") is None else np.asarray(params["Q"], dtype=float)
    R = ctx.R if params.get("R") is None else np.asarray(params["R"], dtype=float)
    return Q, R


def _poles(p) -> list[list[float]]:
    return [[float(z.real), float(z.imag)] for z in np.atleast_1d(np.asarray(p, dtype=complex))]


#: Margins already computed in this process, by loop matrices and sample time: every run of a
#: controller shares its design, and the frequency sweep is the costliest part of setting a run up.
_MARGINS: dict[bytes, dict] = {}


def _cached_margins(arrays, compute: Callable[[], dict]) -> dict:
    """``compute()`` once per distinct tuple of ``arrays`` (bytes of each, shapes included)."""
    parts = []
    for a in arrays:
        a = np.asarray(a, dtype=float)
        parts += [np.asarray(a.shape, dtype=np.int64).tobytes(), a.tobytes()]
    key = b"|".join(parts)
    if key not in _MARGINS:
        _MARGINS[key] = compute()
    return copy.deepcopy(_MARGINS[key])


def _variants(**loops: Callable[[], Any]) -> dict:
    """{label: Margins.as_dict()} per loop; a loop whose margins are undefined records its error."""
    out = {}
    for label, make in loops.items():
        try:
            out[label] = make().as_dict()
        except Exception as exc:  # margins of an unstable loop etc.: recorded, not fatal
            out[label] = {"error": str(exc)}
    return out


def _loop(ctx: DesignContext, law, continuous: Callable[[], Any] | None = None) -> dict:
    """{"margins": {"sampled": ..., "continuous": ...}, "nyquist": ...} of ``law``'s loop broken
    at the plant input: sampled at the control period with the run's computation delay
    (:func:`designs.loops.sampled_loop`) and, where ``continuous`` gives them, the margins of the
    same law on the continuous plant. ``nyquist`` is None when the sampled loop has no margins."""
    from designs.analysis import sampled_margins
    from designs.loops import sampled_loop

    try:
        loop = sampled_loop(ctx.linear_d, law, ctx.delay_periods)
    except ValueError as exc:     # not single-input, ...: recorded, not fatal
        return {"margins": {"sampled": {"error": str(exc)}}, "nyquist": None}

    def compute() -> dict:
        loops = {"sampled": lambda: sampled_margins(loop)}
        if continuous is not None:
            loops["continuous"] = continuous
        margins = _variants(**loops)
        return {"margins": margins, "nyquist": _nyquist(loop, margins["sampled"])}

    return _cached_margins((loop.A, loop.B, loop.K, loop.dt, loop.delay_periods, ctx.linear.A, ctx.linear.B),
                           compute)


#: Frequencies of a recorded Nyquist curve, and its significant digits.
NYQUIST_POINTS = 240
NYQUIST_DIGITS = 5


def _nyquist(loop, sampled: dict) -> dict | None:
    """The sampled loop's L(e^{jωT}) on :data:`NYQUIST_POINTS` frequencies up to π/T and the
    exclusion disk of its disk margin ({"center", "radius"} on the real axis, None for α ≥ 2)."""
    from designs.analysis import exclusion_disk, nyquist_response

    if "error" in sampled:
        return None
    w, L = nyquist_response(loop.A, loop.B, loop.K, loop.dt, n=NYQUIST_POINTS)
    r = lambda values: [float(f"{v:.{NYQUIST_DIGITS}g}") for v in values]
    disk = exclusion_disk(sampled["disk_margin"])
    return {"w_rad_s": r(w), "re": r(L.real), "im": r(L.imag),
            "disk": None if disk is None else {"center": disk[0], "radius": disk[1]},
            "disk_margin": sampled["disk_margin"], "delay_periods": loop.delay_periods, "dt": loop.dt}


def _state_feedback(ctx: DesignContext, K) -> dict:
    """:func:`_loop` of u = −K x, with the same gain on the continuous plant."""
    from designs.analysis import margins
    from designs.loops import state_feedback_law

    K = np.asarray(K, dtype=float)
    return _loop(ctx, state_feedback_law(K), continuous=lambda: margins(ctx.linear, K))


def _continuous_augmented(ctx: DesignContext, C_track) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the continuous plant with error integrators q̇ = C_t x (the analogue of the
    sampled q[k+1] = q[k] + dt C_t x[k] that :func:`designs.lqi.lqi` designs on)."""
    n_x, n_t = ctx.linear.n_x, C_track.shape[0]
    A = np.block([[ctx.linear.A, np.zeros((n_x, n_t))], [C_track, np.zeros((n_t, n_t))]])
    B = np.vstack([ctx.linear.B, np.zeros((n_t, ctx.linear.n_u))])
    return A, B


def _lqi_loop(ctx: DesignContext, d) -> dict:
    """:func:`_loop` of the integral LQR with its integrators (:func:`designs.loops.integral_law`),
    and of the same gain [Kx Ki] on the continuous plant with continuous integrators."""
    from designs import loop_margins
    from designs.loops import integral_law

    A_c, B_c = _continuous_augmented(ctx, d.C_track)
    return _loop(ctx, integral_law(d), continuous=lambda: loop_margins(A_c, B_c, d.K))


def _continuous_lqr_poles(A, B, Q, R) -> list[list[float]] | None:
    """s-plane poles of the continuous LQR with the same weights (None if it does not exist)."""
    from designs import lqr

    try:
        return _poles(lqr(A, B, Q, R).poles)
    except ValueError:
        return None


def _with_continuous(summary: dict, poles_continuous: list[list[float]] | None) -> dict:
    """Add ``poles_continuous`` (s-plane, [[re, im], ...]) next to the sampled ``poles`` if known."""
    if poles_continuous is not None:
        summary["poles_continuous"] = poles_continuous
    return summary


def _gain_dict(**gains) -> dict:
    return {k: np.asarray(v, dtype=float).tolist() for k, v in gains.items()}


def _mpc_design(ctx: DesignContext, params, Q, R):
    """The linear MPC design of the run: the input's bound hard, every other bound of the problem
    (states and outputs, soft or hard) a constraint, the position the reference state."""
    from designs.mpc import mpc_design

    return mpc_design(ctx.linear_d, params["horizon"], Q, R, ctx.u_max, bounds=ctx.problem.signal_bounds,
                      du_max=ctx.du_max, control_input=ctx.plant.control_input, reference_state=_position(ctx))


def _position(ctx: DesignContext) -> str:
    """The state a setpoint moves (the plant's position; its first state when it has none and
    there is no reference to follow)."""
    return ctx.plant.position or ctx.plant.states[0]


# --------------------------------------------------------------------------- factories

def build_lqr(ctx: DesignContext, params) -> Built:
    """Discrete LQR on the ZOH model: u = u_op − K (x − x_ref), K from the DARE with Q, R."""
    from designs import StateFeedbackController, dlqr

    Q, R = _weights(ctx, params)
    d = dlqr(ctx.linear_d.A, ctx.linear_d.B, Q, R, dt=ctx.control_period)
    ctrl = StateFeedbackController(d, ctx.linear_d, u_max=ctx.u_max, reference=ctx.reference,
                                   reference_state=_position(ctx))
    summary = {"gains": _gain_dict(K=d.K), "poles": _poles(d.poles), **_state_feedback(ctx, d.K)}
    return Built(ctrl, ctx.plant.states, _with_continuous(summary, _continuous_lqr_poles(ctx.linear.A, ctx.linear.B, Q, R)))


def build_pole_placement(ctx: DesignContext, params) -> Built:
    """State feedback placing the sampled closed loop at z = exp(s · period) for the n s-plane poles."""
    from designs import StateFeedbackController, place

    s = np.array([complex(*p) for p in params["poles"]])
    d = place(ctx.linear_d.A, ctx.linear_d.B, np.exp(s * ctx.control_period), dt=ctx.control_period)
    ctrl = StateFeedbackController(d, ctx.linear_d, u_max=ctx.u_max, reference=ctx.reference,
                                   reference_state=_position(ctx))
    summary = {"gains": _gain_dict(K=d.K), "poles": _poles(d.poles), **_state_feedback(ctx, d.K),
               "poles_continuous": _poles(place(ctx.linear.A, ctx.linear.B, s).poles)}
    return Built(ctrl, ctx.plant.states, summary)


def build_lqi(ctx: DesignContext, params) -> Built:
    """Discrete integral LQR on the position with anti-windup."""
    from designs import LQIController, lqi

    Q, R = _weights(ctx, params)
    d = lqi(ctx.linear, Q, R, params["q_int"], dt=ctx.control_period, tracked=(ctx.plant.position,))
    ctrl = LQIController(d, u_max=ctx.u_max, reference=ctx.reference, anti_windup=params["anti_windup"])
    summary = {"gains": _gain_dict(K=d.K, Kx=d.Kx, Ki=d.Ki), "poles": _poles(d.poles),
               **_lqi_loop(ctx, d)}
    A_c, B_c = _continuous_augmented(ctx, d.C_track)
    return Built(ctrl, ctx.plant.states, _with_continuous(summary, _continuous_lqr_poles(
        A_c, B_c, np.block([[d.Q, np.zeros((d.Q.shape[0], d.Q_int.shape[0]))],
                            [np.zeros((d.Q_int.shape[0], d.Q.shape[0])), d.Q_int]]), d.R)))


def build_lqg(ctx: DesignContext, params) -> Built:
    """Discrete LQR on a steady-state Kalman estimate from the measured variables (states or
    FMU outputs; default plant.measured)."""
    from designs import LQGController, dlqr, kalman
    from designs.loops import lqg_law

    Q, R = _weights(ctx, params)
    measured = tuple(params["measured"] or ctx.plant.measured)
    stds = params["measurement_std"] or {}
    V = [stds.get(m, 1e-3) ** 2 for m in measured]
    reg = dlqr(ctx.linear_d.A, ctx.linear_d.B, Q, R, dt=ctx.control_period)
    kf = kalman(ctx.linear_d, V, force_noise_var=params["force_noise_std"] ** 2, measured=measured,
                force_input=ctx.plant.control_input)
    ctrl = LQGController(reg, kf, u_max=ctx.u_max, reference=ctx.reference, form=params["form"],
                         reference_state=_position(ctx))
    # the loop with the filter in it (the LQR's margins are not the LQG's)
    summary = {"gains": _gain_dict(K=reg.K, M=kf.M), "poles": _poles(reg.poles),
               "estimator_poles": _poles(kf.poles), **_loop(ctx, lqg_law(reg.K, kf, params["form"]))}
    return Built(ctrl, measured, _with_continuous(summary, _continuous_lqr_poles(ctx.linear.A, ctx.linear.B, Q, R)))


def build_mpc_osqp(ctx: DesignContext, params) -> Built:
    """Constrained linear MPC solved by OSQP (the input's bound hard, every other bound of the
    problem a soft or hard constraint on its state or, linearized, its output)."""
    from designs.mpc_osqp import OsqpMPC

    Q, R = _weights(ctx, params)
    d = _mpc_design(ctx, params, Q, R)
    ctrl = OsqpMPC(d, reference=ctx.reference, on_failure=params["on_failure"])
    summary = {"gains": _gain_dict(K_unconstrained=d.lqr.K), "poles": _poles(d.lqr.poles), "horizon": d.horizon,
               **_state_feedback(ctx, d.lqr.K)}
    return Built(ctrl, ctx.plant.states, _with_continuous(summary, _continuous_lqr_poles(ctx.linear.A, ctx.linear.B, Q, R)))


def build_mpc_active_set(ctx: DesignContext, params) -> Built:
    """Constrained linear MPC (the mpc-osqp problem) on a dual active-set solver of the condensed
    QP, factorized at design time and warm started from the shifted previous multipliers."""
    from designs.mpc_active_set import ActiveSetMPC

    Q, R = _weights(ctx, params)
    d = _mpc_design(ctx, params, Q, R)
    ctrl = ActiveSetMPC(d, reference=ctx.reference, on_failure=params["on_failure"])
    summary = {"gains": _gain_dict(K_unconstrained=d.lqr.K), "poles": _poles(d.lqr.poles), "horizon": d.horizon,
               **_state_feedback(ctx, d.lqr.K)}
    return Built(ctrl, ctx.plant.states, _with_continuous(summary, _continuous_lqr_poles(ctx.linear.A, ctx.linear.B, Q, R)))


def build_nmpc_casadi(ctx: DesignContext, params) -> Built:
    """Nonlinear MPC (multiple shooting, RK4) on the linear MPC's design, predicting with the
    CasADi twin (design.model = "casadi") or with CasADi's import of the FMU itself
    (design.model = "fmu": ``casadi.DaeBuilder``, needs Model Exchange with directional
    derivatives), about the operating point."""
    from designs.nmpc_casadi import NonlinearMPC

    Q, R = _weights(ctx, params)
    d = _mpc_design(ctx, params, Q, R)
    model = ctx.nonlinear
    if model is None:
        from designs.fmu_casadi import fmu_model

        model = fmu_model(ctx.fmu_path, ctx.plant.states, ctx.plant.inputs, ctx.plant.control_input,
                          parameters=ctx.design_parameters)
    kwargs = {} if params["solver"] is None else {"solver": params["solver"]}
    ctrl = NonlinearMPC.from_design(model, d, on_failure=params["on_failure"],
                                    reference=ctx.reference, **kwargs)
    return Built(ctrl, ctx.plant.states, {"gains": {}, "poles": [], "horizon": params["horizon"],
                                          "solver": ctrl.solver_name, "retry_solver": ", ".join(ctrl.retry_solvers) or "none",
                                          "margins": {}})


def build_open_loop(ctx: DesignContext, params) -> Built:
    """No feedback: the operating-point input u_op (the trim) held for the whole run; measures
    nothing. A baseline for any plant, the only kind for a plant without inputs."""
    from designs.controllers import OpenLoopController

    ctrl = OpenLoopController(np.asarray(ctx.plant.u_op, dtype=float))
    poles = np.linalg.eigvals(ctx.linear_d.A) if ctx.linear_d is not None else []   # the plant's own
    return Built(ctrl, (), {"gains": {}, "poles": _poles(poles) if len(poles) else [],
                            "u_op": list(ctx.plant.u_op), "margins": {}})


def build_pid(ctx: DesignContext, params) -> Built:
    """Cascade PID on the position and the angle only: angle loop inside a position loop
    (derivative filter, clamping anti-windup). Written for the cart-pole's 4-state layout.
    Default gains: the pole-placement baseline mapped to the cascade."""
    from designs import PIDController, place
    from designs.pid import CascadePIDTuning, PIDGains, cascade_from_state_feedback
    from designs.pole_placement import DEFAULT_POLES

    base = cascade_from_state_feedback(place(ctx.linear.A, ctx.linear.B, DEFAULT_POLES).K)

    def loop(g: PIDGains, suffix: str) -> PIDGains:
        pick = lambda name, default: default if params.get(f"{name}_{suffix}") is None else params[f"{name}_{suffix}"]
        return PIDGains(kp=pick("kp", g.kp), ki=pick("ki", g.ki), kd=pick("kd", g.kd),
                        tf=g.tf if params.get("tf") is None else params["tf"])

    tuning = CascadePIDTuning(angle=loop(base.angle, "theta"), position=loop(base.position, "x"),
                              theta_ref_max=base.theta_ref_max if params.get("theta_ref_max") is None
                              else params["theta_ref_max"])
    measured = (ctx.plant.position, ctx.plant.angle)
    ctrl = PIDController(tuning, ctx.control_period, u_max=ctx.u_max, reference=ctx.reference,
                         y_names=measured, position=measured[0], angle=measured[1])
    gains = {f"{k}_{loop_}": getattr(getattr(tuning, g), k) for g, loop_ in (("angle", "theta"), ("position", "x"))
             for k in ("kp", "ki", "kd", "tf")}
    return Built(ctrl, measured, {"gains": gains, "poles": _pid_poles(ctx, tuning),
                                  "theta_ref_max": tuning.theta_ref_max, **_pid_loop(ctx, tuning, measured)})


def _pid_poles(ctx: DesignContext, tuning) -> list[list[float]]:
    """z-plane poles of the unsaturated cascade PID loop with the ZOH plant (plant + controller states)."""
    from designs import pid_loop

    A_ol, B_ol, K_ol = pid_loop(tuning, ctx.linear_d)
    p = np.linalg.eigvals(A_ol - B_ol @ K_ol)
    return _poles(p[np.lexsort((p.imag, p.real))])


def _pid_loop(ctx: DesignContext, tuning, measured: tuple[str, str]) -> dict:
    """:func:`_loop` of the sampled cascade PID (filters and integrators in the loop,
    :func:`designs.loops.pid_law`) reading the ``measured`` (position, angle) states; the
    cascade is a sampled design, so no continuous variant."""
    from designs.loops import pid_law

    rows = np.eye(len(ctx.plant.states))[[ctx.plant.states.index(m) for m in measured]]
    return _loop(ctx, pid_law(tuning, ctx.control_period, rows))


_QR = {"Q": ParamSpec("Q", None, "state weight (default [cost] Q)"),
       "R": ParamSpec("R", None, "force weight (default [cost] R)")}
_ON_FAILURE = ParamSpec("choice", "fallback_lqr", "policy on solver failure", FAILURE_POLICIES)

KINDS: dict[str, Kind] = {
    "lqr": Kind(dict(_QR), build_lqr, build_lqr.__doc__),
    "pole-placement": Kind(
        {"poles": ParamSpec("poles", None, "continuous-time closed-loop poles [1/s]", required=True)},
        build_pole_placement, build_pole_placement.__doc__),
    "lqi": Kind({**_QR,
                 "q_int": ParamSpec("positive", 10.0, "weight on the integral of the cart error [1/(m² s²)]"),
                 "anti_windup": ParamSpec("choice", "clamping", "anti-windup scheme",
                                          ("clamping", "back-calculation"))},
                build_lqi, build_lqi.__doc__, roles=("position",)),
    "lqg": Kind({**_QR,
                 "measured": ParamSpec("measured", None, "measured states or FMU outputs (default plant.measured)"),
                 "measurement_std": ParamSpec("stds", None, "design std per measured variable (default 1e-3)"),
                 "force_noise_std": ParamSpec("positive", 1.0, "design process noise: random input std [input unit]"),
                 "form": ParamSpec("choice", "current", "estimator form", ("current", "predictor"))},
                build_lqg, build_lqg.__doc__),
    "mpc-osqp": Kind({**_QR, "horizon": ParamSpec("int", 20, "prediction horizon N [samples]"),
                      "on_failure": _ON_FAILURE},
                     build_mpc_osqp, build_mpc_osqp.__doc__, needs=("force",)),
    "mpc-active-set": Kind({**_QR, "horizon": ParamSpec("int", 20, "prediction horizon N [samples]"),
                            "on_failure": _ON_FAILURE},
                           build_mpc_active_set, build_mpc_active_set.__doc__, needs=("force",)),
    "nmpc-casadi": Kind({**_QR, "horizon": ParamSpec("int", 15, "prediction horizon N [samples]"),
                         "solver": ParamSpec("string", None, "CasADi solver (default: the MPC module's)"),
                         "on_failure": _ON_FAILURE},
                        build_nmpc_casadi, build_nmpc_casadi.__doc__, needs=("force",), fmu_derivatives=True,
                        linear_law=False),
    "pid": Kind({**{k: ParamSpec("number", None, f"cascade PID gain {k} (default: the baseline tuning)")
                    for k in ("kp_theta", "ki_theta", "kd_theta", "kp_x", "ki_x", "kd_x")},
                 "tf": ParamSpec("positive", None, "derivative filter time constant [s] (default 0.01)"),
                 "theta_ref_max": ParamSpec("positive", None, "limit of the angle setpoint [rad] (default 0.3)")},
                build_pid, build_pid.__doc__, roles=("position", "angle"), cartpole_only=True),
    "open-loop": Kind({}, build_open_loop, build_open_loop.__doc__, needs_input=False, linear_model=False,
                      linear_law=False),
}

#: Kinds that apply no feedback (baselines); every other kind is a feedback controller.
BASELINE_KINDS: tuple[str, ...] = ("open-loop",)
FEEDBACK_KINDS: tuple[str, ...] = tuple(k for k in KINDS if k not in BASELINE_KINDS)
