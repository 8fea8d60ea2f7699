"""Run an exported controller FMU against the plant FMU, next to the Python controller it came from.

``closed_loop(setup(config, name), controller=...)`` simulates one controller of an experiment
in the master loop exactly as a run does (:func:`experiments.execute.build_closed_loop`: design,
plant, schedule, signals of the scenario), with
either the Python controller of the registry (``controller=None``) or any other
:class:`cosim.protocol.Controller` (e.g. a :class:`cosim.FmuController` of the exported FMU).
Used by the tests and the benchmark that hold the FMUs equal to their Python twins.
"""

from __future__ import annotations

from cosim import FmuController, Signals
from experiments.config import ExperimentConfig, base_run
from experiments.execute import ClosedLoop, build_closed_loop


def setup(config: ExperimentConfig, name: str, scenario: int = 0) -> ClosedLoop:
    """The closed loop of controller ``name`` in the ``scenario``-th scenario with the first
    seed, as that controller's run builds it (:func:`experiments.execute.build_closed_loop`)."""
    c = next(c for c in config.controllers if c.name == name)
    run = base_run(config, c, config.scenarios[scenario], config.seeds[0])
    return build_closed_loop(run, str(config.plant.fmu))


def closed_loop(s: ClosedLoop, controller=None, *, coupling: str = "controller-first", noise: bool = True):
    """The Trajectory of ``controller`` (default the Python one) in the run ``s``.

    ``noise=False`` drops the scenario's measurement noise and disturbances (keeps the
    actuator saturation, rate limit and delay), as an engine without signal sources sees it.
    """
    signals = s.signals
    if not noise:
        signals = Signals(u_max=signals.u_max, rate_limit=signals.rate_limit, delay_periods=signals.delay_periods,
                          safe_set=None if signals.safe_set is None else dict(signals.safe_set))
    return s.simulate(controller, signals=signals, coupling=coupling)


def fmu_controller(s: ClosedLoop, entry: dict, fmi3: bool = False) -> FmuController:
    """The FMU of an export.json entry as a controller of run ``s`` (its reference included)."""
    return FmuController(entry["fmu3" if fmi3 else "fmu"], inputs=entry["inputs"][:-1], output=entry["outputs"][0],
                         reference=s.context.reference)
