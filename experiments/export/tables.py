"""One variable table per exported controller kind, from the design's numbers.

Each ``<kind>_table`` reads a built controller (``experiments.registry.Built``) and returns the
groups of a sampled model (:func:`plants.variables.make_table`): inputs named as the plant
variables the controller measures plus ``ref`` (the position setpoint, absolute), the output
named as the plant's control input, the design's numbers as parameters (matrices row-major as
``A[i,j]``), the discrete states the C keeps, and the sizes the C is written for. The C of
each kind lives in ``designs/c`` next to the Python controllers it reproduces.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

C_DIR = Path(__file__).resolve().parents[1].parent / "designs" / "c"
#: The dual active-set kernel of the Python ``mpc-active-set``, included as it is by ``mpc.c``.
MPC_KERNEL = C_DIR.parent / "csrc" / "mpc_dual_as.c"
#: Input limit written when the design has none (the largest double): no saturation.
NO_LIMIT = sys.float_info.max


@dataclass(frozen=True)
class ControllerGroups:
    """What :func:`plants.variables.make_table` needs for one controller."""

    sources: tuple[str, ...]
    groups: dict
    constants: dict
    work_size: int
    sample_period: float
    inputs: tuple[str, ...]
    output: str
    description: str
    includes: tuple[Path, ...] = ()   # files the sources #include, shipped next to them



def _scalar(name: str, value: float, description: str, unit: str = "", **bounds) -> dict:
    entry = {"name": name, "start": float(value), "description": description, "unit": unit}
    entry.update({k: v for k, v in bounds.items() if v is not None})
    return entry


def _array(name: str, values, description: str, unit: str = "") -> list[dict]:
    a = np.asarray(values, dtype=float)
    if a.ndim == 1:
        return [_scalar(f"{name}[{i + 1}]", v, description, unit) for i, v in enumerate(a)]
    return [_scalar(f"{name}[{i + 1},{j + 1}]", a[i, j], description, unit)
            for i in range(a.shape[0]) for j in range(a.shape[1])]


def _input_unit(ctx) -> str:
    """The plant's control input's unit, as the FMU declares it (none when it declares none)."""
    return _unit(ctx.plant.unit(ctx.plant.control_input))


def _state_units(ctx) -> list[str]:
    return [_unit(ctx.plant.unit(s)) for s in ctx.plant.states]


def _common_parameters(ctx, dt: float, u_max: float | None, x_op, u_op: float) -> list[dict]:
    u = _input_unit(ctx)
    return [
        _scalar("dt", dt, "sample period of the controller", "s", min=0.0, min_exclusive=True),
        _scalar("u_max", NO_LIMIT if u_max is None else u_max, "saturation of the command |u| <= u_max "
                "(the largest double: none)", u, min=0.0, min_exclusive=True),
        *_states_array("x_op", x_op, "operating point of", ctx),
        _scalar("u_op", u_op, "input at the operating point", u),
    ]


def _states_array(name: str, values, what: str, ctx) -> list[dict]:
    """One entry per state, ``name[i]`` described as ``<what> <state>`` in the state's unit."""
    return [_scalar(f"{name}[{i + 1}]", float(v), f"{what} {s}", unit)
            for i, (v, s, unit) in enumerate(zip(np.asarray(values, float).reshape(-1), ctx.plant.states,
                                                 _state_units(ctx)))]


def _io(ctx, measured: tuple[str, ...], output: str):
    """Inputs named as the plant variables measured, plus ``ref`` (the position setpoint,
    starting at the operating point's position); the output named as the plant's input."""
    iface = ctx.plant
    units = dict(getattr(iface, "units", {}) or {})
    position = _reference_state(ctx)
    ref0 = float(iface.x_op[iface.states.index(position)])
    inputs = [{"name": n, "start": 0.0, "unit": _unit(units.get(n, "")), "description": f"measured plant variable {n}"}
              for n in measured]
    inputs.append({"name": "ref", "start": ref0, "unit": _unit(units.get(position, "")),
                   "description": f"setpoint of {position} (absolute)"})
    outputs = [{"name": output, "start": 0.0, "unit": _unit(units.get(output, "")),
                "description": "command, saturated to +-u_max"}]
    return inputs, outputs


def _unit(unit: str) -> str:
    """A unit our unit table can express, else none (the FMU stays valid; the name says it)."""
    from plants.codegen import base_units

    try:
        base_units(unit)
    except ValueError:
        return ""
    return unit


def _reference_state(ctx) -> str:
    """The state a setpoint moves: the plant's position (its first state when it has none)."""
    return ctx.plant.position or ctx.plant.states[0]


def _constants(ctx, n_measured: int, **extra) -> dict:
    return {"NX": len(ctx.plant.states), "NY": n_measured,
            "REF_STATE": ctx.plant.states.index(_reference_state(ctx)), **extra}


def _check_single_input(u_op, who: str) -> float:
    u_op = np.asarray(u_op, dtype=float).reshape(-1)
    if u_op.size != 1:
        raise ValueError(f"{who}: only single-input designs are exported, got {u_op.size} inputs")
    return float(u_op[0])


def state_feedback_table(built, ctx, measured_fmu, output) -> ControllerGroups:
    c = built.controller
    inputs, outputs = _io(ctx, measured_fmu, output)
    params = _common_parameters(ctx, ctx.control_period, c.u_max, c.model.x_op, _check_single_input(c.model.u_op, "K"))
    params += _array("K", np.asarray(c.K).reshape(-1), "state-feedback gain u = u_op - K (x - x_ref)")
    return ControllerGroups(("state_feedback.c",), {"inputs": inputs, "outputs": outputs, "parameters": params},
                            _constants(ctx, len(measured_fmu)), 0, ctx.control_period, tuple(measured_fmu), output,
                            "state feedback u = sat(u_op - K (x - x_ref))")


def lqi_table(built, ctx, measured_fmu, output) -> ControllerGroups:
    c = built.controller
    d = c.design
    if d.C_track.shape[0] != 1 or d.tracked[0] != _reference_state(ctx):
        raise ValueError("lqi: only the position as the one tracked output is exported")
    inputs, outputs = _io(ctx, measured_fmu, output)
    codes = {"clamping": 0, "back-calculation": 1, "none": 2}
    params = _common_parameters(ctx, d.dt, c.u_max, d.model_d.x_op, _check_single_input(d.model_d.u_op, "lqi"))
    params += _array("Kx", d.Kx.reshape(-1), "state part of the gain")
    params += [_scalar("Ki", float(d.Ki[0, 0]), "integrator gain")]
    params += _array("C_track", d.C_track.reshape(-1), "row selecting the tracked output from x")
    params += [_scalar("anti_windup", codes[c.anti_windup], "0 clamping, 1 back-calculation, 2 none", min=0.0, max=2.0),
               _scalar("tracking_time", c.tracking_time, "back-calculation time constant", "s", min=0.0,
                       min_exclusive=True)]
    discrete = [{"name": "q", "start": 0.0, "description": "integral of the position error [position unit s]"}]
    return ControllerGroups(("lqi.c",), {"inputs": inputs, "outputs": outputs, "parameters": params,
                                         "discrete": discrete},
                            _constants(ctx, len(measured_fmu)), 2, d.dt, tuple(measured_fmu), output,
                            "integral LQR u = sat(u_op - Kx (x - x_ref) - Ki q) with anti-windup")


def lqg_table(built, ctx, measured_fmu, output) -> ControllerGroups:
    c = built.controller
    kd = c.kalman_design
    md = kd.model_d
    if md.n_u != 1:
        raise ValueError(f"lqg: only single-input filters are exported, got inputs {list(md.input_names)}")
    inputs, outputs = _io(ctx, measured_fmu, output)
    params = _common_parameters(ctx, kd.dt, c.u_max, md.x_op, _check_single_input(md.u_op, "lqg"))
    params += _array("K", np.asarray(c.K).reshape(-1), "state-feedback gain on the estimate")
    params += _array("Ad", md.A, "discrete model x[k+1] = Ad x[k] + Bd u[k] (deviations)")
    params += _array("Bd", md.B.reshape(-1), "discrete input column")
    params += _array("C", md.C, "measured rows y = C x")
    params += _array("M", kd.M, "current-estimator (measurement-update) gain")
    params += [_scalar("form", 0.0 if c.filter.form == "current" else 1.0,
                       "0: control from x_hat[k|k] (current), 1: from x_hat[k|k-1] (predictor)", min=0.0, max=1.0)]
    discrete = [{"name": f"x_hat[{i + 1}]", "start": 0.0,
                 "description": f"a-priori estimate of {s} (x_hat[k|k-1])"} for i, s in enumerate(md.state_names)]
    return ControllerGroups(("lqg.c",), {"inputs": inputs, "outputs": outputs, "parameters": params,
                                         "discrete": discrete},
                            _constants(ctx, len(measured_fmu)), len(md.state_names), kd.dt, tuple(measured_fmu), output,
                            "steady-state Kalman filter + state feedback (LQG)")


def pid_table(built, ctx, measured_fmu, output) -> ControllerGroups:
    c = built.controller
    if tuple(built.measured) != (ctx.plant.position, ctx.plant.angle):
        raise ValueError(f"pid: the exported cascade reads the position and the angle, got {list(built.measured)}")
    inputs, outputs = _io(ctx, measured_fmu, output)
    t = c.tuning
    params = [
        _scalar("dt", c.dt, "sample period of the controller", "s", min=0.0, min_exclusive=True),
        _scalar("u_max", NO_LIMIT if c.u_max is None else c.u_max, "saturation |u| <= u_max", _input_unit(ctx),
                min=0.0, min_exclusive=True),
        _scalar("u_op", c.u_op, "input at the operating point", _input_unit(ctx)),
    ]
    for loop, g in (("x", t.position), ("theta", t.angle)):
        params += [_scalar(f"kp_{loop}", g.kp, f"proportional gain of the {loop} loop"),
                   _scalar(f"ki_{loop}", g.ki, f"integral gain of the {loop} loop"),
                   _scalar(f"kd_{loop}", g.kd, f"derivative gain of the {loop} loop"),
                   _scalar(f"tf_{loop}", g.tf, f"derivative filter time constant of the {loop} loop", "s",
                           min=0.0)]
    params += [_scalar("theta_ref_max", t.theta_ref_max, "limit of the angle setpoint", "rad", min=0.0,
                       min_exclusive=True),
               _scalar("anti_windup", 0.0 if c.anti_windup == "clamping" else 1.0, "0 clamping, 1 none",
                       min=0.0, max=1.0)]
    discrete = [{"name": n, "start": 0.0, "description": d} for n, d in (
        ("i_pos", "integral of r - x [m s]"), ("i_ang", "integral of theta - theta_ref [rad s]"),
        ("x_prev", "last cart position [m]"), ("theta_prev", "last angle [rad]"),
        ("d_x", "filtered derivative of x [m/s]"), ("d_theta", "filtered derivative of theta [rad/s]"),
        ("started", "1 once a sample was taken"))]
    return ControllerGroups(("pid.c",), {"inputs": inputs, "outputs": outputs, "parameters": params,
                                         "discrete": discrete},
                            _constants(ctx, 2), 4, c.dt, tuple(measured_fmu), output,
                            "cascade PID: angle loop inside a cart-position loop")


def _mpc_work_doubles(N: int, n_x: int, n_soft: int, rate: bool) -> int:
    """An upper bound of sizeof(MpcWork) in doubles (mpc.c checks it when compiling)."""
    n_p = n_x + 3
    m = 2 * N + (2 * N if rate else 0) + 2 * N * n_soft
    n_v = m + 2 * N * n_soft
    return (m * m + n_v * n_v + 3 * m * N + 2 * m * n_p + 3 * N * n_p + N * N + 12 * m + 8 * n_v
            + (N + 1) * n_x * (n_x + N) + 4 * N + 256)


def mpc_table(built, ctx, measured_fmu, output, params_cfg) -> ControllerGroups:
    """The MPC's numbers come from its frozen design (:class:`designs.mpc.MPCDesign`), the
    controller's ``design``."""
    from designs.mpc import MPCDesign

    d = getattr(built.controller, "design", None)
    if not isinstance(d, MPCDesign):
        raise ValueError("mpc: the controller carries no MPCDesign to export")
    max_iter, tol = _kernel_settings(built.controller)
    inputs, outputs = _io(ctx, measured_fmu, output)
    m = d.model
    u = _input_unit(ctx)
    params = [
        _scalar("dt", d.dt, "sample period of the controller", "s", min=0.0, min_exclusive=True),
        *_states_array("x_op", m.x_op, "operating point of", ctx),
        _scalar("u_op", _check_single_input(m.u_op, "mpc"), "input at the operating point", u),
        *_array("A", m.A, "discrete model x[k+1] = A x[k] + B u[k] (deviations)"),
        *_array("B", m.B.reshape(-1), "discrete input column"),
        *_array("Q", d.Q, "stage weight on the states"),
        _scalar("R", float(d.R[0, 0]), "stage weight on the input", min=0.0, min_exclusive=True),
        *_array("S", d.S, "terminal weight (DARE solution)"),
        *_array("K", d.lqr.K.reshape(-1), "LQR gain of the fallback"),
        _scalar("u_min", d.u_min, "lower input bound (hard)", u),
        _scalar("u_max", d.u_max, "upper input bound (hard)", u),
        _scalar("du_max", 1.0 if d.du_max is None else d.du_max,
                "bound on the input change per sample (used when built with a rate bound)", u,
                min=0.0, min_exclusive=True),
        _scalar("slack_l1", d.slack_l1, "L1 weight of the soft-bound slacks", min=0.0, min_exclusive=True),
        _scalar("slack_l2", d.slack_l2, "L2 weight of the soft-bound slacks", min=0.0, min_exclusive=True),
        *_states_array("x_scale", d.x_scale, "scaling in the QP (x~ = (x - x_op) / x_scale) of", ctx),
        _scalar("u_scale", float(d.u_scale[0]), "scaling of the input in the QP", u, min=0.0, min_exclusive=True),
        _scalar("qp_max_iter", max_iter, "active-set iterations per sample before the LQR fallback", min=1.0),
        _scalar("qp_tol", tol, "largest accepted violation of a QP row (scaled units)", min=0.0,
                min_exclusive=True),
    ]
    params += _bound_parameters(d, ctx)
    discrete = [
        {"name": "u_prev", "start": 0.0, "unit": u, "description": "the last command"},
        {"name": "has_prev", "start": 0.0, "description": "1 once a command was given"},
        {"name": "solver_status", "start": 0.0,
         "description": "0 QP solved with active rows, 1 the unconstrained optimum was feasible, 2 LQR fallback"},
        {"name": "iterations", "start": 0.0, "description": "active-set iterations of the last sample"},
    ]
    if d.position_index != ctx.plant.states.index(_reference_state(ctx)):
        raise ValueError("mpc: the design's reference state is not the plant's position")
    constants = _constants(ctx, len(measured_fmu), HORIZON=d.horizon, NBOUND=len(d.constraints),
                           NBOUND_SOFT=sum(1 for c in d.constraints if c.soft), HAS_RATE=int(d.du_max is not None))
    return ControllerGroups(("mpc.c",), {"inputs": inputs, "outputs": outputs, "parameters": params,
                                         "discrete": discrete},
                            constants, _mpc_work_doubles(d.horizon, d.n_x, len(d.constraints), d.du_max is not None),
                            d.dt, tuple(measured_fmu), output,
                            f"linear MPC, horizon {d.horizon}, condensed QP solved by the dual active-set kernel",
                            includes=(MPC_KERNEL,))


def _bound_parameters(d, ctx) -> list[dict]:
    """Every bounded signal of the MPC (:class:`designs.mpc.SignalConstraint`, in the design's
    order), one array per quantity (the C indexes each array from its first element): its row c
    on the state deviation (``bound_row[j,i]``) and d on the input's, its deviation limits,
    width, QP scale and softness, each described with the variable it limits."""
    cs = d.constraints
    if not cs:
        return []
    BIG = NO_LIMIT
    unit = [_unit(ctx.plant.unit(c.variable)) for c in cs]
    out = [_scalar(f"bound_row[{j + 1},{i + 1}]", float(v), f"{c.variable}: row on the deviation of {s}")
           for j, c in enumerate(cs) for i, (v, s) in enumerate(zip(c.c, ctx.plant.states))]
    out += [_scalar(f"bound_d[{j + 1}]", float(c.d[0]), f"{c.variable}: row on the input's deviation (an output's D)")
            for j, c in enumerate(cs)]
    out += [_scalar(f"bound_lower[{j + 1}]", max(c.lower, -BIG), f"{c.variable}: lower limit of its deviation from "
                    f"{c.op!r} (the largest double: none)", unit[j]) for j, c in enumerate(cs)]
    out += [_scalar(f"bound_upper[{j + 1}]", min(c.upper, BIG), f"{c.variable}: upper limit of its deviation from "
                    f"{c.op!r} (the largest double: none)", unit[j]) for j, c in enumerate(cs)]
    out += [_scalar(f"bound_width[{j + 1}]", c.width, f"{c.variable}: one unit of slack (a soft bound's violation "
                    "as a fraction of it)", unit[j], min=0.0, min_exclusive=True) for j, c in enumerate(cs)]
    out += [_scalar(f"bound_scale[{j + 1}]", c.scale(d.x_scale), f"{c.variable}: scale of its rows in the QP",
                    unit[j], min=0.0, min_exclusive=True) for j, c in enumerate(cs)]
    out += [_scalar(f"bound_soft[{j + 1}]", 1.0 if c.soft else 0.0, f"{c.variable}: 1 soft (slack), 0 hard",
                    min=0.0, max=1.0) for j, c in enumerate(cs)]
    return out


def _kernel_settings(controller) -> tuple[float, float]:
    """The active-set kernel's iteration limit and tolerance: the controller's own when it is an
    ActiveSetMPC, else ActiveSetMPC's defaults (``mpc-osqp`` exports to the same kernel)."""
    import inspect

    from designs.mpc_active_set import ActiveSetMPC

    if isinstance(controller, ActiveSetMPC):
        k = controller._kernel
        return float(k.max_iter), float(k.tol)
    sig = inspect.signature(ActiveSetMPC.__init__).parameters
    return float(sig["max_iter"].default), float(sig["tol"].default)


#: kind -> table builder; kinds not listed are not exported (the reason: :func:`not_exported`).
TABLES: dict[str, Callable[..., ControllerGroups]] = {
    "lqr": state_feedback_table,
    "pole-placement": state_feedback_table,
    "lqi": lqi_table,
    "lqg": lqg_table,
    "pid": pid_table,
    "mpc-osqp": mpc_table,
    "mpc-active-set": mpc_table,  # the same MPCDesign; the FMU carries its own QP solver
}

def not_exported(kind: str, params: dict[str, Any]) -> str:
    """Why a kind is not exported (\"\" when it is)."""
    if kind in TABLES:
        return ""
    if kind == "nmpc-casadi":
        from designs.nmpc_casadi import DEFAULT_SOLVER

        solver = params.get("solver") or DEFAULT_SOLVER
        if solver == "sqp-active-set":
            return ("not exported: its SQP's parts are C (the condensing, the active-set QP kernel, the "
                    "derivatives CasADi generates as code), but its iteration (line search, stop test) is "
                    "Python, and the exporter does not build NMPC FMUs yet")
        if solver == "sqp-qrqp":
            return ("not exported: CasADi can generate C for sqpmethod with its own qrqp, but the exporter does "
                    "not build NMPC FMUs yet")
        return (f"not exported: its NLP solver {solver!r} is (or calls) a library that CasADi interfaces as a "
                "plugin, and CasADi's C code generation does not generate plugin solvers")
    return f"kind {kind!r} has no exported form"


def controller_groups(kind: str, built, ctx, measured_fmu: tuple[str, ...], output: str,
                      params: dict[str, Any]) -> ControllerGroups:
    """The groups of ``kind``'s table; ValueError for a kind or design that cannot be exported."""
    if kind not in TABLES:
        raise ValueError(not_exported(kind, params))
    if TABLES[kind] is mpc_table:
        return mpc_table(built, ctx, measured_fmu, output, params)
    return TABLES[kind](built, ctx, measured_fmu, output)
