"""One run, from its resolved description to metrics: what a batch worker executes.

``execute_run(task)`` builds the run's closed loop (:func:`build_closed_loop`: the design model,
the controller, the FMU plant (extracted once per worker process and reset between runs; freed
by :func:`close_plants` at the end of the batch or when the process exits), the schedule and
the signals), simulates it with ``cosim.run_closed_loop`` and computes the metrics. It never raises: a design or set-up error
becomes a failed run with its reason, so one bad run cannot lose the others' results.
"""

from __future__ import annotations

import multiprocessing.util
import time
import traceback
from dataclasses import dataclass
from typing import Any

import numpy as np

from experiments.capture import captured_output
from experiments.failures import classify_exception, classify_reason
from experiments.margins import margin_metrics
from experiments.metrics import MetricSettings, compute_metrics, failed_metrics, setpoint_values
from experiments.registry import KINDS, DesignContext
from plants.problem import problem_from_run


class MeasuredPrefix:
    """A controller that reads the first ``n`` of the plant's recorded outputs: the plant also
    records bounded outputs the controller does not measure (for their violation metrics)."""

    def __init__(self, controller, n: int) -> None:
        self.inner, self.n = controller, int(n)

    def reset(self) -> None:
        self.inner.reset()

    def step(self, t: float, y):
        return self.inner.step(t, y[: self.n])

    def observe_applied(self, t: float, u_applied) -> None:
        observe = getattr(self.inner, "observe_applied", None)
        if observe is not None:
            observe(t, u_applied)

#: FmuPlant instances of this worker process, by (fmu path, names): extracted once, reset per run.
_PLANTS: dict[tuple, Any] = {}
_CLOSE_AT_EXIT: list = []   # the exit finalizer of this process, once registered


def close_plants() -> None:
    """Terminate and free every cached FMU instance of this process and forget it.

    Called by the serial batch when it ends, and registered as an exit finalizer of every
    process that opens a plant (pool workers leave through ``os._exit`` and skip ``atexit``,
    but run multiprocessing's exit finalizers; so does the main process). The priority puts
    it before the FmuPlant's own removal of its extracted files. Idempotent."""
    while _PLANTS:
        _, plant = _PLANTS.popitem()
        try:
            plant.close()
        except Exception:  # noqa: BLE001 -- freeing at exit must not mask the batch's result
            pass


def metric_settings(run: dict, problem=None) -> MetricSettings:
    """The :class:`MetricSettings` of a resolved run: its problem (``problem``, else the run's own,
    :func:`plants.problem.problem_from_run`) and the settling rules of the file."""
    st = run["settling"]
    if problem is None:
        problem = problem_from_run(run, run_fmu_path(run))
    return MetricSettings(
        problem=problem, control_period=run["control_period"],
        setpoints=tuple((float(a), float(b)) for a, b in run["scenario"]["setpoints"]),
        band=st["band"], x_abs=st["x_abs"], theta_abs=st["theta_abs"], final_window=st["final_window"],
    )


def run_fmu_path(run: dict) -> str:
    """The plant FMU of a resolved run, as a path from the working directory."""
    return str(run["plant"]["fmu"])


def reference_function(setpoints, before: float = 0.0):
    """t [s] -> position setpoint (:func:`experiments.metrics.setpoint_values`, the same
    definition the metrics use); None if there are no steps."""
    steps = tuple((float(a), float(b)) for a, b in setpoints)
    if not steps:
        return None

    def reference(t: float) -> float:
        return float(setpoint_values(steps, t, before=before))

    return reference


def design_context(run: dict, fmu_path: str, linear: bool = True) -> DesignContext:
    """Linearize the design model at the operating point and discretize it at the control period
    (with ``linear=False``, for a kind that needs no model, only where the FMU allows it)."""
    from dataclasses import replace

    from designs import discretize, linearize, linearize_fmu

    design = run["design"]
    problem = problem_from_run(run, fmu_path)
    iface = problem.plant
    nonlinear = None
    if design["model"] == "casadi":
        # The twin's states are the cart-pole's (position, velocity, angle, rate): plant.states
        # in design order name them, so the FMU's names are the model's.
        from plants import CartPoleParams, cartpole_model

        nonlinear = cartpole_model(CartPoleParams(**design["parameters"]))
        lin = linearize(nonlinear, x_op=iface.x_op, u_op=iface.u_op, inputs=(nonlinear.control_input,))
        lin = replace(lin, state_names=iface.states, input_names=iface.inputs, output_names=iface.states)
    else:
        extra = tuple(dict.fromkeys(m for m in iface.measured + problem.monitored_outputs()
                                    if m not in iface.states))
        try:
            lin = linearize_fmu(fmu_path, states=iface.states, inputs=iface.inputs, outputs=iface.states + extra,
                                parameters=design["parameters"], x_op=iface.x_op, u_op=iface.u_op)
        except ValueError:
            if linear:
                raise
            lin = None   # no Model Exchange, or states that are not the FMU's: nothing to design on
    return DesignContext(
        linear=lin, linear_d=None if lin is None else discretize(lin, run["control_period"]), nonlinear=nonlinear,
        control_period=run["control_period"], problem=problem, fmu_path=fmu_path,
        design_parameters=dict(design["parameters"]), delay_periods=int(run.get("delay_periods", 0)),
        reference=reference_function(run["scenario"]["setpoints"],
                                     before=iface.op(iface.position) if iface.position else 0.0),
    )


def _plant(run: dict, fmu_path: str, iface, outputs: tuple[str, ...]):
    from cosim import FmuPlant

    key = (fmu_path, iface.states, iface.inputs, iface.disturbance_inputs, outputs)
    if key not in _PLANTS:
        if not _CLOSE_AT_EXIT:
            _CLOSE_AT_EXIT.append(multiprocessing.util.Finalize(None, close_plants, exitpriority=10))
        _PLANTS[key] = FmuPlant.from_interface(fmu_path, iface, outputs=outputs)
    _PLANTS[key].interface = iface
    return _PLANTS[key]


def _signals(run: dict, problem, outputs: tuple[str, ...]):
    from cosim import Pulse, SampledNoise, Signals, Sine, Step

    sc = run["scenario"]
    profiles: dict[str, list] = {}
    for d in sc["disturbances"]:
        kind = d["kind"]
        if kind == "step":
            prof = Step(time=d.get("time", 0.0), amplitude=d["amplitude"])
        elif kind == "pulse":
            prof = Pulse(start=d["start"], duration=d["duration"], amplitude=d["amplitude"])
        elif kind == "sine":
            prof = Sine(amplitude=d["amplitude"], frequency=d["frequency"], phase=d.get("phase", 0.0),
                        offset=d.get("offset", 0.0), start=d.get("start", 0.0))
        else:
            prof = SampledNoise(std=d["std"], period=d.get("period", run["comm_step"]), start=d.get("start", 0.0))
        profiles.setdefault(d["input"], []).append(prof)
    noise = {k: v for k, v in sc["noise"].items() if k in outputs and v > 0}
    return Signals(noise_std=noise, seed=run["seed"], disturbances=profiles, u_max=problem.u_max,
                   rate_limit=problem.rate, delay_periods=run["delay_periods"],
                   safe_set=problem.plant.safe_bounds())


def execute_run(task: dict) -> dict:
    """Run one task ``{"key", "run", "fmu_path", "fmu_sha256"}``; never raises.

    Returns ``{"key", "metrics": {metric column: value}, "success", "failure_reason",
    "failure_class", "design": {kind, gains, poles, margins, ...}, "trajectory": Trajectory | None,
    "wall_time_s", "roles": {"position": label, "angle": label}, "output"}``: ``failure_class``
    is None for a success, else "permanent" or "environment" (:mod:`experiments.failures`);
    role labels as :meth:`plants.interface.PlantInterface.deviation_label` writes them;
    ``output`` is whatever the run printed on file descriptors 1 and 2 (solver messages),
    captured (:mod:`experiments.capture`) instead of reaching the terminal.
    """
    with captured_output() as out:
        result = _execute_run(task)
    result["output"] = out.text
    return result


@dataclass(frozen=True)
class ClosedLoop:
    """One run's closed loop, built and ready to simulate (what :func:`build_closed_loop` returns).

    run : the resolved run description (``experiments.config.expand_runs``)
    context : the :class:`~experiments.registry.DesignContext` the controller was designed in
        (``context.plant`` the plant interface, ``context.reference`` the setpoint function)
    built : the registry's :class:`~experiments.registry.Built` (controller, measured names, design)
    plant : the :class:`cosim.FmuPlant` of this process (extracted once, reset by each simulation)
    schedule : duration, control period and communication step [s]
    signals : the scenario's noise, disturbances, actuator limits, delay and safe set
    x0 : initial state in ``context.plant.states`` order, shape (n_x,)
    monitored : bounded outputs the plant records after the controller's (for their metrics),
        which the controller does not read
    """

    run: dict
    context: DesignContext
    built: Any
    plant: Any
    schedule: Any
    signals: Any
    x0: tuple[float, ...]
    monitored: tuple[str, ...] = ()

    @property
    def outputs(self) -> tuple[str, ...]:
        """The FMU names the controller reads, in its input order."""
        return tuple(self.built.measured)

    def simulate(self, controller=None, *, signals=None, coupling: str | None = None, meta=None):
        """The :class:`cosim.Trajectory` of ``controller`` (default: the run's own, ``built``)
        in this loop; ``signals`` and ``coupling`` default to the run's."""
        from cosim import run_closed_loop

        run = self.run
        controller = self.built.controller if controller is None else controller
        if self.monitored:
            controller = MeasuredPrefix(controller, len(self.outputs))
        return run_closed_loop(
            self.plant, controller, self.schedule,
            self.signals if signals is None else signals, x0=list(self.x0),
            parameters=run["plant"]["parameters"], design_parameters=run["design"]["parameters"],
            on_controller_error=run["on_controller_error"],
            coupling=run.get("coupling", "controller-first") if coupling is None else coupling, meta=meta,
            reference_names=(self.context.plant.position or self.context.plant.states[0],))


def build_closed_loop(run: dict, fmu_path: str) -> ClosedLoop:
    """Design the run's controller, open its plant and set up its signals: the closed loop of
    one resolved run, as a batch worker simulates it (raises on a design or set-up error)."""
    from cosim import Schedule

    ctl = run["controller"]
    ctx = design_context(run, fmu_path, linear=KINDS[ctl["kind"]].linear_model)
    built = KINDS[ctl["kind"]].factory(ctx, ctl["params"])
    iface = ctx.plant
    outputs = tuple(built.measured)
    monitored = tuple(m for m in ctx.problem.monitored_outputs() if m not in outputs)
    plant = _plant(run, fmu_path, iface, outputs + monitored)
    schedule = Schedule(duration=run["duration"], control_period=run["control_period"],
                        comm_step=run["comm_step"])
    return ClosedLoop(run=run, context=ctx, built=built, plant=plant, schedule=schedule,
                      signals=_signals(run, ctx.problem, outputs + monitored),
                      x0=tuple(float(run["scenario"]["x0"][s]) for s in iface.states), monitored=monitored)


def _execute_run(task: dict) -> dict:
    wall = time.perf_counter()
    run = task["run"]
    design_info: dict = {}
    traj = None
    roles: dict = {}
    try:
        ctl = run["controller"]
        loop = build_closed_loop(run, task["fmu_path"])
        problem = loop.context.problem
        iface = problem.plant
        roles = {r: iface.deviation_label(getattr(iface, r)) for r in ("position", "angle") if getattr(iface, r)}
        design_info = {"kind": ctl["kind"], **loop.built.design}
        traj = loop.simulate(meta={
            "experiment": run["experiment"], "controller": ctl["name"], "kind": ctl["kind"],
            "scenario": run["scenario"]["name"], "seed": run["seed"], "run_key": task["key"],
            "sweep": run["sweep"], "fmu_sha256": task["fmu_sha256"], "plant": iface.as_dict(),
            **({"bounds": [b.as_dict() for b in problem.bounds]} if problem.bounds else {})})
        metrics = {**compute_metrics(traj, metric_settings(run, problem)), **margin_metrics(design_info)}
        success, reason = bool(traj.success), str(traj.failure_reason)
        failure_class = classify_reason(success, reason)
    except Exception as exc:  # a design that cannot be made, a bad combination, memory, ...
        metrics = failed_metrics(tuple(run["constraints"].get("bounds") or ()))
        success = False
        reason = f"setup_error: {type(exc).__name__}: {exc}"
        failure_class = classify_exception(exc)
        design_info.setdefault("error", traceback.format_exc(limit=4))
        traj = None
    return {"key": task["key"], "metrics": metrics, "success": success, "failure_reason": reason,
            "failure_class": failure_class, "design": design_info, "trajectory": traj,
            "wall_time_s": time.perf_counter() - wall, "roles": roles}

