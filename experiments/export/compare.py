"""Run an exported controller FMU against the plant FMU, next to the Python controller it came from.

``closed_loop(config, name, controller=...)`` simulates one controller of an experiment in the
master loop exactly as a run does (design, plant, schedule, signals of the scenario), with
either the Python controller of the registry (``controller=None``) or any other
:class:`cosim.protocol.Controller` (e.g. a :class:`cosim.FmuController` of the exported FMU).
Used by the tests and the benchmark that hold the FMUs equal to their Python twins.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from cosim import FmuController, Schedule, Signals, run_closed_loop
from experiments.config import ExperimentConfig, base_run


@dataclass(frozen=True)
class Setup:
    """A controller's run, resolved: the built Python controller, its design context, the run
    description, the plant (extracted once per process) and what it needs to run."""

    built: Any
    ctx: Any
    run: dict
    plant: Any
    outputs: tuple[str, ...]
    schedule: Schedule
    x0: list[float]


def setup(config: ExperimentConfig, name: str, scenario: int = 0) -> Setup:
    from experiments.execute import _plant, design_context
    from experiments.registry import KINDS

    c = next(c for c in config.controllers if c.name == name)
    run = base_run(config, c, config.scenarios[scenario], config.seeds[0])
    ctx = design_context(run, str(config.plant.fmu), linear=KINDS[c.kind].linear_model)
    built = KINDS[c.kind].factory(ctx, c.params)
    states = tuple(run["plant"]["states"])
    outputs = tuple(built.measured)
    plant = _plant(run, str(config.plant.fmu), ctx.plant, outputs)
    schedule = Schedule(duration=run["duration"], control_period=run["control_period"], comm_step=run["comm_step"])
    return Setup(built, ctx, run, plant, outputs, schedule, [run["scenario"]["x0"][s] for s in states])


def closed_loop(s: Setup, controller=None, *, coupling: str = "controller-first", noise: bool = True):
    """The Trajectory of ``controller`` (default the Python one) in the run ``s``.

    ``noise=False`` drops the scenario's measurement noise and disturbances (keeps the
    actuator saturation, rate limit and delay), as an engine without signal sources sees it.
    """
    from experiments.execute import _signals

    signals = _signals(s.run, s.ctx.plant, s.outputs)
    if not noise:
        signals = Signals(u_max=signals.u_max, rate_limit=signals.rate_limit, delay_periods=signals.delay_periods,
                          safe_set=None if signals.safe_set is None else dict(signals.safe_set))
    return run_closed_loop(s.plant, s.built.controller if controller is None else controller, s.schedule, signals,
                           x0=s.x0, parameters=s.run["plant"]["parameters"], coupling=coupling)


def fmu_controller(s: Setup, entry: dict, fmi3: bool = False) -> FmuController:
    """The FMU of an export.json entry as a controller of run ``s`` (its reference included)."""
    return FmuController(entry["fmu3" if fmi3 else "fmu"], inputs=entry["inputs"][:-1], output=entry["outputs"][0],
                         reference=s.ctx.reference)
