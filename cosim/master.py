"""The master loop: a sampled controller against an FMU plant, as the block diagram reads.

Per controller sample j (at communication point k = j m, time t_k = start + k h)::

    y_j      = h(x(t_k)) + v_k                         measurement (seeded noise v)
    c_j      = controller.step(t_k, y_j).u             commanded input
    r_j      = c_{j-d}   (u_initial while j < d)       computation delay of d periods
    u_j      = u_{j-1} + clip(sat(r_j) - u_{j-1}, ±ρ T) saturation |u| <= u_max, slew ρ [1/s]
    controller.observe_applied(t_k, u_j)
    for the m communication steps of the period:        zero-order hold of u_j
        fmu inputs <- (u_j, d_k); fmu.doStep(t_k, h); x(t_{k+1}) <- fmu

``coupling`` (:data:`COUPLINGS`) says when u_j reaches the plant. ``"controller-first"`` (the
default): on [t_k, t_k + m h), as above — the controller steps first and the plant sees its
command of the same instant. ``"jacobi"`` — what a standard co-simulation master does with a
plant FMU and a controller FMU that both step from the values exchanged at the previous
communication point: the controller's command of the sample at t_k is an output after its
step [t_k, t_k + h), so the plant receives it from t_k + h on; on [t_k, t_k + h) it still has
u_{j-1} (u_initial before the first command). One step, h = communication step::

    controller-first                       jacobi
    t_k: y_k -> C -> u_j                   t_k: plant <- u_{j-1},  C <- y_k  (exchange)
         plant <- u_j                            C.doStep: u_j ready at t_k + h
         plant.doStep [t_k, t_k + h)            plant.doStep [t_k, t_k + h) on u_{j-1}

The run stops early and is marked failed — it never raises for a plant or controller fault —
when the FMU returns an error, a value is not finite, a state leaves the safe set, or (with the
default policy) the controller raises or returns an unusable command.
"""

from __future__ import annotations

import dataclasses
import math
import platform
import time as _time
from typing import Any, Mapping, Sequence

import fmpy
import numpy as np

from cosim.fmu_plant import FmuError, FmuPlant
from cosim.protocol import STATUS_ERROR, Controller, StatelessObserveMixin
from cosim.signals import Schedule, Signals
from cosim.trajectory import Trajectory

__all__ = ["run_closed_loop", "CONTROLLER_ERROR_POLICIES", "COUPLINGS"]

#: When the command of a controller sample reaches the plant (see the module docstring).
COUPLINGS = ("controller-first", "jacobi")

#: What to do when ``controller.step`` raises or returns an unusable command:
#: "fail" stops the run and marks it failed; "hold_last" records status "error" and holds the
#: previous command (``u_initial`` before the first one).
CONTROLLER_ERROR_POLICIES = ("fail", "hold_last")

_MAX_RECORDED_ERRORS = 20


class _ControllerFault(Exception):
    """The controller's command could not be used (raised, wrong shape, not finite)."""


def _versions() -> dict[str, str]:
    return {"python": platform.python_version(), "numpy": np.__version__, "fmpy": fmpy.__version__}


def _as_params(value) -> dict | None:
    if value is None:
        return None
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {k: v for k, v in dataclasses.asdict(value).items()}
    return dict(value)


def run_closed_loop(
    plant: FmuPlant,
    controller: Controller,
    schedule: Schedule,
    signals: Signals | None = None,
    x0: Sequence[float] | None = None,
    *,
    parameters: Mapping[str, float] | None = None,
    design_parameters: Any = None,
    on_controller_error: str = "fail",
    reference_names: Sequence[str] | None = None,
    record_predictions: int = 8,
    meta: Mapping[str, Any] | None = None,
    coupling: str = "controller-first",
) -> Trajectory:
    """Simulate ``controller`` in closed loop with ``plant`` and record everything.

    Parameters
    ----------
    plant : the FMU; it is ``reset`` here (same instance, no re-extraction)
    controller : implements :class:`cosim.protocol.Controller`; receives ``y`` of shape (n_y,)
        in ``plant.output_names`` order and must return ``u`` of shape (n_u,)
    schedule : time grid (duration, controller period, communication step, start) [s]
    signals : noise, disturbances, actuator limits, delay, safe set; default: none of them and
        the default safe set (:data:`cosim.signals.DEFAULT_SAFE_SET`)
    x0 : initial state in ``plant.state_names`` order, shape (n_x,); None = FMU start values
    parameters : plant (FMU) parameter values for this run, by name — the *true* plant, set
        independently of what the design assumed
    design_parameters : what the design believed (mapping or dataclass such as
        ``CartPoleParams``); recorded in ``meta["design_parameters"]`` next to
        ``meta["plant_parameters"]``
    on_controller_error : one of :data:`CONTROLLER_ERROR_POLICIES`
    reference_names : names of the components of ``ControlStep.extras["reference"]``
        (default ``r0, r1, ...``; a run names its position's, ``experiments.execute``)
    record_predictions : at this many evenly spaced controller samples, a predicted horizon
        ``ControlStep.extras["x_pred"]`` (shape (N+1, n_x), one row per controller period) is
        stored in ``meta["predictions"]`` as ``{"t": t [s], "dt": control_period [s], "x": rows}``;
        0 stores none
    meta : extra JSON-serializable provenance merged into ``Trajectory.meta``
    coupling : one of :data:`COUPLINGS`; ``"jacobi"`` delays every command by one
        communication step (``Trajectory.u`` is what the plant received at each step)

    Returns
    -------
    Trajectory
        on the communication grid ``t_k = start + k h`` (k = 0..n_steps, truncated at the last
        good sample when the run failed) and the controller grid ``t_ctrl``.

    Raises
    ------
    ValueError
        for inconsistent arguments (names, sizes, policy). Plant and controller faults do not
        raise; they end the run with ``success=False`` and a ``failure_reason``.
    """
    wall_start = _time.perf_counter()
    signals = Signals() if signals is None else signals
    if not isinstance(schedule, Schedule):
        raise ValueError(f"schedule must be a cosim.Schedule, got {type(schedule).__name__}")
    if not isinstance(signals, Signals):
        raise ValueError(f"signals must be a cosim.Signals, got {type(signals).__name__}")
    if isinstance(record_predictions, bool) or not isinstance(record_predictions, int) or record_predictions < 0:
        raise ValueError(f"record_predictions must be an integer >= 0, got {record_predictions!r}")
    if coupling not in COUPLINGS:
        raise ValueError(f"coupling must be one of {COUPLINGS}, got {coupling!r}")
    if on_controller_error not in CONTROLLER_ERROR_POLICIES:
        raise ValueError(f"on_controller_error must be one of {CONTROLLER_ERROR_POLICIES}, got {on_controller_error!r}")
    if x0 is not None:
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.size != plant.n_x:
            raise ValueError(f"x0 has {x0.size} values, expected {plant.n_x} for states {list(plant.state_names)}")

    n_u, n_d, n_x = plant.n_u, plant.n_d, plant.n_x
    h = schedule.comm_step
    start = schedule.start
    m = schedule.steps_per_control
    n_steps = schedule.n_steps
    n_ctrl = schedule.n_control
    t_grid = schedule.times()
    n_samples = n_steps + 1

    # ---- signals resolved once, before the loop (names checked here -> ValueError)
    safe = signals.resolved_safe_set(plant.state_names)
    safe_checks = tuple((plant.state_names.index(n), lo, hi, n) for n, (lo, hi) in safe.items())
    noise = signals.measurement_noise(plant.output_names, n_samples)
    has_noise = bool(np.any(noise != 0.0))
    dist_table = signals.disturbance_table(plant.disturbance_names, t_grid)
    has_dist = bool(signals.disturbances) and n_d > 0
    dist_rows = dist_table.tolist() if has_dist else None
    u_max = signals.per_input("u_max", n_u)
    rate = signals.per_input("rate_limit", n_u)
    du_max = None if rate is None else (rate * schedule.control_period).tolist()
    u_lo = None if u_max is None else (-u_max).tolist()
    u_hi = None if u_max is None else u_max.tolist()
    u_init = signals.per_input("u_initial", n_u).tolist()
    delay = signals.delay_periods
    out_idx = plant.output_index
    u_shape = (n_u,)
    hold_last = on_controller_error == "hold_last"
    predict_at = set(np.linspace(0, n_ctrl - 1, record_predictions).round().astype(int).tolist()) \
        if record_predictions else set()
    predictions: list = []

    meta_out: dict[str, Any] = {
        "fmu": plant.describe(),
        "schedule": schedule.as_dict(),
        "signals": signals.as_dict(),
        "safe_set": {n: list(b) for n, b in safe.items()},
        "x0": None if x0 is None else x0.tolist(),
        "design_parameters": _as_params(design_parameters),
        "controller_class": type(controller).__module__ + "." + type(controller).__qualname__,
        "on_controller_error": on_controller_error,
        "coupling": coupling,
        "seeds": {"signals": signals.seed},
        "versions": _versions(),
    }

    # ---- recording buffers (python lists filled in place; arrays built once at the end)
    rows: list = [None] * n_samples
    cmd_rec: list = []      # per controller sample: commanded u (list of n_u floats)
    app_rec: list = []      # per controller sample: applied u
    status_rec: list = []
    solve_rec: list = []
    xhat_rec: list = []
    ref_rec: list = []
    ctrl_errors: list = []
    failure = ""
    last_good = -1          # index of the last recorded good sample

    try:
        plant.reset(x0=None if x0 is None else x0.tolist(), parameters=parameters, start_time=start,
                    inputs=u_init + (dist_table[0].tolist() if n_d else []))
        hot = plant.hot_path()
    except FmuError as exc:
        failure = f"fmu_error: {exc}"
        hot = None
    meta_out["plant_parameters"] = dict(plant.parameters)

    if hot is not None:
        try:
            controller.reset()
        except Exception as exc:  # noqa: BLE001 - any controller fault ends the run cleanly
            failure = f"controller_error: reset() raised {type(exc).__name__}: {exc}"

    if hot is not None and not failure:
        buf = hot.inputs
        set_inputs = hot.set_inputs
        do_step = hot.do_step
        read = hot.read
        step = controller.step
        # a controller that inherits the no-op observe_applied does not need to be told
        observe = None if getattr(type(controller), "observe_applied", None) is StatelessObserveMixin.observe_applied \
            else controller.observe_applied
        isfinite = math.isfinite
        ndarray = np.ndarray
        perf = _time.perf_counter
        y_is_all = tuple(out_idx) == tuple(range(len(plant.read_names)))
        limits = u_hi is not None or du_max is not None

        vals = read()
        if vals is None:
            failure = f"fmu_error: {plant.status_message('getReal(states, outputs)', 3, start)}"
        else:
            rows[0] = vals
            failure = _check_sample(vals, safe_checks, start, plant)
        if vals is not None and not failure.startswith("non_finite"):
            last_good = 0  # a start outside the safe set is recorded, then the run stops

        prev_cmd = list(u_init)
        applied = list(u_init)
        jacobi = coupling == "jacobi"
        pending = [list(u_init)] * delay  # commands on their way to the plant

        j = 0
        while not failure and j < n_ctrl:
            k0 = j * m
            t = start + k0 * h
            vals = rows[k0]

            # ---------------- controller sample: y -> step -> delay -> limits -> hold
            y = np.array(vals) if y_is_all else np.array([vals[i] for i in out_idx])
            if has_noise:
                y += noise[k0]
            x_hat = None
            ref = None
            t0 = perf()
            try:
                cs = step(t, y)
                u = cs.u
                if type(u) is ndarray and u.shape == u_shape:
                    cmd = u.tolist()
                else:
                    u = np.asarray(u, dtype=float)
                    if u.size != n_u:
                        raise _ControllerFault(f"returned u of shape {np.shape(cs.u)}, expected ({n_u},)")
                    cmd = u.reshape(-1).tolist()
                if not all(map(isfinite, cmd)):
                    raise _ControllerFault(f"returned a non-finite command {cmd}")
                status = cs.status
                extras = cs.extras
                if extras:
                    x_hat = extras.get("x_hat")
                    ref = extras.get("reference")
                    if j in predict_at and extras.get("x_pred") is not None:
                        _keep_prediction(predictions, t, schedule.control_period, extras["x_pred"], n_x)
            except Exception as exc:  # noqa: BLE001 - any controller fault is recorded, never raised
                elapsed = perf() - t0
                what = str(exc) if isinstance(exc, _ControllerFault) else f"step() raised {type(exc).__name__}: {exc}"
                if len(ctrl_errors) < _MAX_RECORDED_ERRORS:
                    ctrl_errors.append(f"t={t:.9g}: {what}")
                status_rec.append(STATUS_ERROR)
                solve_rec.append(elapsed)
                xhat_rec.append(None)
                ref_rec.append(None)
                if not hold_last:
                    cmd_rec.append(prev_cmd)
                    app_rec.append(applied)
                    failure = f"controller_error at t={t:.9g} s: {what}"
                    break
                cmd = prev_cmd
            else:
                solve_rec.append(perf() - t0)
                status_rec.append(status)
                xhat_rec.append(x_hat)
                ref_rec.append(ref)
            prev_cmd = cmd
            cmd_rec.append(cmd)

            if delay:
                pending.append(cmd)
                target = pending.pop(0)
            else:
                target = cmd
            if limits:
                new = []
                for i in range(n_u):
                    v = target[i]
                    if u_hi is not None:
                        v = u_lo[i] if v < u_lo[i] else u_hi[i] if v > u_hi[i] else v
                    if du_max is not None:
                        dv = v - applied[i]
                        lim = du_max[i]
                        v = applied[i] + (-lim if dv < -lim else lim if dv > lim else dv)
                    new.append(v)
                applied = new
            else:
                applied = target
            app_rec.append(applied)
            if observe is not None:
                try:
                    observe(t, np.array(applied))
                except Exception as exc:  # noqa: BLE001
                    what = f"observe_applied() raised {type(exc).__name__}: {exc}"
                    if len(ctrl_errors) < _MAX_RECORDED_ERRORS:
                        ctrl_errors.append(f"t={t:.9g}: {what}")
                    if not hold_last:
                        status_rec[-1] = STATUS_ERROR
                        failure = f"controller_error at t={t:.9g} s: {what}"
                        break

            # jacobi: the first communication step of the period still has the previous command
            buf[:n_u] = (app_rec[-2] if len(app_rec) > 1 else u_init) if jacobi else applied
            if not has_dist:
                st = set_inputs()
                if st > 1:
                    failure = f"fmu_error: {plant.status_message('setReal(inputs)', st, t)}"
                    break

            # ---------------- communication steps of this period (the hot loop)
            k_end = k0 + m if k0 + m < n_steps else n_steps
            for k in range(k0, k_end):
                tk = start + k * h
                if jacobi and k == k0 + 1:
                    buf[:n_u] = applied
                    if not has_dist:
                        st = set_inputs()
                        if st > 1:
                            failure = f"fmu_error: {plant.status_message('setReal(inputs)', st, tk)}"
                            break
                if has_dist:
                    buf[n_u:] = dist_rows[k]
                    st = set_inputs()
                    if st > 1:
                        failure = f"fmu_error: {plant.status_message('setReal(inputs)', st, tk)}"
                        break
                st = do_step(tk, h)
                if st > 1:
                    failure = f"fmu_error: {plant.status_message('doStep', st, tk)}"
                    break
                vals = read()
                if vals is None:
                    failure = f"fmu_error: {plant.status_message('getReal(states, outputs)', 3, tk + h)}"
                    break
                rows[k + 1] = vals
                # one sum tests all values at once; only when it is not finite (a non-finite
                # value, or finite values whose sum overflows) are they looked at one by one
                if not isfinite(sum(vals)):
                    failure = _check_sample(vals, (), start + (k + 1) * h, plant)
                    if failure:
                        break
                for i, lo, hi, name in safe_checks:
                    v = vals[i]
                    if v < lo or v > hi:
                        failure = _safe_reason(name, v, lo, hi, start + (k + 1) * h)
                        break
                last_good = k + 1
                if failure:
                    break
            j += 1

    # ---- assemble the record
    K = last_good + 1
    J = len(cmd_rec)
    values = np.array(rows[:K], dtype=float).reshape(K, len(plant.read_names))
    hold = np.minimum(np.arange(K) // m, max(J - 1, 0))  # controller sample held at each k
    if J:
        u_cmd = np.array(cmd_rec, dtype=float).reshape(J, n_u)[hold]
        u = np.array(app_rec, dtype=float).reshape(J, n_u)[hold]
        if coupling == "jacobi":  # at t_j the plant still had the command of sample j - 1
            first = (np.arange(K) % m == 0) & (np.arange(K) // m >= 1)
            u[first] = np.array(app_rec, dtype=float).reshape(J, n_u)[np.arange(K)[first] // m - 1]
            if K:
                u[0] = u_init
    else:
        u_cmd = np.tile(np.array(u_init, dtype=float), (K, 1))
        u = u_cmd.copy()
    notes: list[str] = []
    x_hat, _ = _per_sample(xhat_rec, n_x, hold, "x_hat", notes)
    reference, n_r = _per_sample(ref_rec, None, hold, "reference", notes)
    if reference_names is None:
        reference_names = tuple(f"r{i}" for i in range(n_r))
    elif len(reference_names) != n_r:
        notes.append(f"reference_names {list(reference_names)} do not match {n_r} reference component(s)")
        reference_names = tuple(f"r{i}" for i in range(n_r))

    meta_out["controller_errors"] = ctrl_errors
    if predictions:
        meta_out["predictions"] = predictions
    if notes:
        meta_out["notes"] = notes
    meta_out["steps_completed"] = max(K - 1, 0)
    meta_out["steps_planned"] = n_steps
    meta_out["wall_time_s"] = _time.perf_counter() - wall_start
    if meta:
        meta_out.update(dict(meta))

    return Trajectory(
        t=t_grid[:K].copy(),
        x=values[:, list(plant.state_index)],
        y=values[:, list(out_idx)] + noise[:K],
        u_cmd=u_cmd,
        u=u,
        d=dist_table[:K].copy(),
        x_hat=x_hat,
        reference=reference,
        t_ctrl=start + np.arange(J) * m * h,
        status=np.array(status_rec, dtype=str) if status_rec else np.zeros(0, dtype="<U1"),
        solve_time=np.array(solve_rec, dtype=float),
        names={
            "state_names": tuple(plant.state_names),
            "output_names": tuple(plant.output_names),
            "input_names": tuple(plant.input_names),
            "disturbance_names": tuple(plant.disturbance_names),
            "reference_names": tuple(reference_names),
        },
        success=not failure,
        failure_reason=failure,
        meta=meta_out,
    )


def _per_sample(values: list, width: int | None, hold: np.ndarray, what: str, notes: list) -> tuple[np.ndarray, int]:
    """Per-controller-sample vectors (None where absent) held on the communication grid.

    Returns an array (K, width) with NaN where a sample gave nothing, and the width; ``width``
    None takes the size of the first vector given (0 when none was).
    """
    if width is None:
        first = next((v for v in values if v is not None), None)
        width = 0 if first is None else int(np.asarray(first).size)
    table = np.full((max(len(values), 1), width), np.nan)
    for j, v in enumerate(values):
        if v is None:
            continue
        v = np.asarray(v, dtype=float).reshape(-1)
        if v.size != width:
            notes.append(f"extras[{what!r}] has {v.size} values, expected {width}; not recorded")
            break
        table[j] = v
    return table[hold], width


def _keep_prediction(predictions: list, t: float, dt: float, x_pred, n_x: int) -> None:
    """Store a predicted horizon (N+1, n_x) if it has the plant's state width and is finite."""
    xp = np.asarray(x_pred, dtype=float)
    if xp.ndim == 2 and xp.shape[1] == n_x and np.all(np.isfinite(xp)):
        predictions.append({"t": t, "dt": dt, "x": xp.tolist()})


def _check_sample(vals: list, safe_checks, t: float, plant: FmuPlant) -> str:
    """Failure text for a sample with non-finite values or outside the safe set, else ''."""
    for name, v in zip(plant.read_names, vals):
        if not math.isfinite(v):
            return f"non_finite: {name} = {v} at t={t:.9g} s{plant._last_message()}"
    for i, lo, hi, name in safe_checks:
        v = vals[i]
        if v < lo or v > hi:
            return _safe_reason(name, v, lo, hi, t)
    return ""


def _safe_reason(name: str, v: float, lo: float, hi: float, t: float) -> str:
    return f"safe_set: {name} = {v:.6g} left [{lo:.6g}, {hi:.6g}] at t={t:.9g} s"
