"""Checks of a parsed experiment against what its runs can actually do, made on load.

- **Parameter ranges.** Every parameter value that reaches the FMU or the design model —
  ``[plant.parameters]``, each scenario's ``plant_parameters``, ``[design.parameters]`` and
  every sweep value — lies within the ``min`` / ``max`` that the FMU's own modelDescription
  declares for it (``CartPole.fmu``: masses and lengths > 0, friction >= 0, integration
  step > 0, ...). The rule reads only the FMU, so it holds for any FMU.
- **Size.** The number of runs is at most :data:`MAX_RUNS` per experiment, and the memory
  one run needs is estimated (:func:`run_bytes`) and refused above :data:`MAX_RUN_BYTES`, with
  the estimate in the message, so that a horizon of 10 000 or a ``comm_step`` of 1e-300 is a
  message on load, not a ``MemoryError`` minutes later.
- **Delay.** ``delay_periods`` is shorter than the run, or the controller never acts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Mapping

if TYPE_CHECKING:
    from experiments.config import ExperimentConfig

#: Largest number of runs of one experiment.
MAX_RUNS = 100_000
#: Largest estimated memory of one run [bytes] (every local worker holds one run at a time).
MAX_RUN_BYTES = 4 * 2**30
#: Estimated bytes per communication sample: the master's row of plant values as Python
#: floats plus the recorded arrays (x, y, u_cmd, u, d, x_hat, reference), noise and disturbance
#: tables, with room for copies.
BYTES_PER_SAMPLE = 1024
#: Estimated bytes per controller sample: status text, solve time, estimate, prediction.
BYTES_PER_CONTROL_SAMPLE = 1024
#: Controller parameters holding a prediction horizon [samples].
HORIZON_PARAMS = ("horizon",)


@dataclass(frozen=True)
class Bounds:
    """Declared range of one FMU variable (None = unbounded on that side)."""

    min: float | None
    max: float | None

    def allows(self, value: float) -> bool:
        return (self.min is None or value >= self.min) and (self.max is None or value <= self.max)

    def text(self, name: str) -> str:
        # a strict "> 0" is declared as the next double above 0 (FMI bounds are inclusive)
        strict_zero = self.min is not None and self.min > 0 and math.nextafter(self.min, -math.inf) == 0.0
        lo = "" if self.min is None else "0 < " if strict_zero else f"{self.min!r} <= "
        hi = "" if self.max is None else f" <= {self.max!r}"
        return f"{lo}{name}{hi}"


@lru_cache(maxsize=16)
def _fmu_bounds(path: str, mtime_ns: int) -> dict[str, Bounds]:
    from fmpy import read_model_description

    md = read_model_description(path)
    out = {}
    for v in md.modelVariables:
        if v.causality != "parameter":
            continue
        lo = None if v.min is None else float(v.min)
        hi = None if v.max is None else float(v.max)
        out[v.name] = Bounds(lo, hi)
        if v.dimensions:  # an FMI 3 array's range holds for each element (A[1,2])
            from plants.elements import element_names

            out.update(dict.fromkeys(element_names(v), Bounds(lo, hi)))
    return out


def parameter_bounds(fmu: Path) -> dict[str, Bounds]:
    """Declared ``min``/``max`` of each parameter of ``fmu`` (its modelDescription.xml)."""
    fmu = Path(fmu)
    return _fmu_bounds(str(fmu), fmu.stat().st_mtime_ns)


def run_count(config: "ExperimentConfig") -> int:
    """controllers × scenarios × sweep points × seeds, without expanding the runs."""
    sweep = config.sweep
    if sweep is None:
        points = 1
    elif sweep.kind == "grid":
        points = math.prod(len(v) for v in sweep.parameters.values())
    else:
        points = sweep.draws
    return len(config.controllers) * len(config.scenarios) * points * len(config.seeds)


def horizon_bytes(horizon: int, n_x: int, n_u: int = 1) -> float:
    """Estimated bytes of a horizon-N predictive controller: its dense ``(n_z, N + 1)``
    reference table (``designs.mpc``, ``n_z = (N + 1) n_x + N n_u`` plus slacks, taken as
    ``N (n_x + n_u + 1) + n_x``) in doubles, twice (the table and one product of it)."""
    n = float(min(horizon, 10**18))    # an integer too large for a float needs too much anyway
    n_z = n * (n_x + n_u + 1) + n_x
    return 2.0 * 8.0 * n_z * (n + 1)


def run_bytes(duration: float, comm_step: float, control_period: float, horizon: int | None,
              n_x: int = 4) -> float:
    """Estimated peak memory of one run [bytes] (see the module docstring)."""
    samples = duration / comm_step + 1
    control = duration / control_period + 1
    total = samples * BYTES_PER_SAMPLE + control * BYTES_PER_CONTROL_SAMPLE
    if horizon:
        total += horizon_bytes(horizon, n_x)
    return total


def _gib(b: float) -> str:
    return f"{b / 2**30:.3g} GiB" if b < 1e30 else f"{b:.3g} bytes"


def check_limits(config: "ExperimentConfig", fail) -> None:
    """Raise through ``fail(path, problem, allowed)`` on the first value that no run of
    ``config`` could use (see the module docstring)."""
    n = run_count(config)
    if n > MAX_RUNS:
        fail("sweep" if config.sweep is not None else "seeds",
             f"the experiment expands to {n} runs", f"at most {MAX_RUNS} runs per experiment")
    n_ctrl = config.duration / config.control_period
    if config.delay_periods >= n_ctrl:
        fail("delay_periods", f"{config.delay_periods} periods of {config.control_period!r} s are not "
             f"shorter than the run ({config.duration!r} s)", f"0 <= delay_periods < {int(round(n_ctrl))}")
    _check_memory(config, fail)
    _check_parameters(config, fail)


def _sweep_values(config: "ExperimentConfig", path: str) -> list[float]:
    from experiments.config import sweep_points

    spec = config.sweep.parameters[path]
    if config.sweep.kind == "grid":
        return list(spec)
    (dist, (a, b)), = spec.items()
    if dist == "uniform":
        return [a, b]
    return [pt[path] for pt in sweep_points(config.sweep)]


def _check_memory(config: "ExperimentConfig", fail) -> None:
    horizons = [(f"controllers[{i}].{k}", int(c.params[k])) for i, c in enumerate(config.controllers)
                for k in HORIZON_PARAMS if isinstance(c.params.get(k), int)]
    swept: dict[str, float] = {}
    if config.sweep is not None:
        for path in config.sweep.parameters:
            if path in ("duration", "comm_step", "control_period") or path.endswith(".horizon"):
                swept[path] = max(_sweep_values(config, path), key=abs)
    duration = max(config.duration, swept.get("duration", 0.0))
    comm = config.comm_step
    period = config.control_period
    worst = max([h for _, h in horizons] + [int(v) for p, v in swept.items() if p.endswith(".horizon")] + [0])
    where = next((p for p, h in horizons if h == worst), "duration")
    estimate = run_bytes(duration, comm, period, worst or None, n_x=len(config.plant.states))
    if estimate > MAX_RUN_BYTES:
        samples = duration / comm + 1
        fail(where if worst and horizon_bytes(worst, len(config.plant.states)) > estimate / 2 else "comm_step",
             f"one run would need about {_gib(estimate)} of memory ({samples:.3g} communication samples "
             f"of {comm!r} s over {duration!r} s" + (f", horizon {worst}" if worst else "") + ")",
             f"an estimate <= {_gib(MAX_RUN_BYTES)} per run: a shorter duration or horizon, a larger comm_step")


def check_parameter_values(fmu: Path, items, fail) -> None:
    """Each ``(key path prefix, {name: value})`` of ``items`` against the ranges ``fmu``
    declares; raise through ``fail`` on the first value outside."""
    bounds = parameter_bounds(fmu)
    for prefix, params in items:
        for name, value in params.items():
            b = bounds.get(name)
            if b is not None and not b.allows(float(value)):
                fail(f"{prefix}.{name}" if not prefix.startswith("sweep.") else prefix,
                     f"{float(value)!r} is outside the range the FMU declares for {name!r}",
                     b.text(name) + f" (min/max of {name} in {Path(fmu).name}'s modelDescription.xml)")


def _check_parameters(config: "ExperimentConfig", fail) -> None:
    items: list[tuple[str, Mapping[str, float]]] = [("plant.parameters", config.plant.parameters),
                                                    ("design.parameters", config.design.parameters)]
    items += [(f"scenarios[{i}].plant_parameters", s.plant_parameters) for i, s in enumerate(config.scenarios)]
    if config.sweep is not None:
        for path in config.sweep.parameters:
            parts = path.split(".")
            if len(parts) == 3 and parts[:2] in (["plant", "parameters"], ["design", "parameters"]):
                items += [(f"sweep.parameters.{path!r}", {parts[2]: v}) for v in _sweep_values(config, path)]
    check_parameter_values(config.plant.fmu, items, fail)
