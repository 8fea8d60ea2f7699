"""Stability margins as metric columns of metrics.csv: properties of a run's design, not of its
trajectory.

Each is read from the margins of the run's sampled loop broken at the plant input (the
design summary's ``margins["sampled"]``, :func:`designs.analysis.loop_margins` on
:func:`designs.loops.sampled_loop`): the controller's linear law at the operating point, the
zero-order-hold plant at the control period and the experiment's computation delay of
``delay_periods`` samples. A margin is undefined (NaN) with one reason:

* ``no linear law`` — the kind has no linear law at the operating point (the nonlinear MPC,
  whose move is the solution of an NLP; the open-loop baseline, which has no loop);
* ``loop unstable`` — the sampled loop with its delay is unstable at the nominal gain (or is not
  single-input), so it has no margins; the design summary records why;
* ``run failed`` — the run failed before it had a design (a setup error).

A margin of a run that failed later (it left the track, the solver gave up) is still its
design's, and defined.
"""

from __future__ import annotations

import math
from typing import Mapping

#: Reasons an undefined margin column gives (see the module docstring); RUN_FAILED is the
#: words of :data:`experiments.metrics.RUN_FAILED` (which imports this module).
NO_LINEAR_LAW = "no linear law"
LOOP_UNSTABLE = "loop unstable"
RUN_FAILED = "run failed"

#: column -> (key in ``Margins.as_dict()``, unit, better, definition)
_COLUMNS: dict[str, tuple[str, str, str, str]] = {
    "gain_margin_low": (
        "gm_low", "1", "lower",
        "Lowest gain k at the plant input that keeps the sampled loop stable (the loop broken at "
        "the plant input, ZOH plant at the control period, the computation delay of delay_periods "
        "samples in the loop; the loop of the linear law at the operating point: state feedback, "
        "the LQI's integrators, the LQG's filter, the PID's filters and integrators, the MPCs' "
        "unconstrained law). The plant is open-loop unstable, so the stable gains are an interval "
        "(gain_margin_low, gain_margin_high) around 1; a lower end is better. NaN: no linear law, "
        "loop unstable, or run failed (no design)."),
    "gain_margin_high": (
        "gm_high", "1", "higher",
        "Highest gain k at the plant input that keeps the sampled loop stable (the upper end of "
        "the interval of gain_margin_low; a sampled loop has a finite one, set by the phase "
        "crossover at the Nyquist frequency or below)."),
    "phase_margin_deg": (
        "pm_deg", "deg", "higher",
        "Phase margin of the sampled loop broken at the plant input: the smallest |180° + ∠L| "
        "over the gain crossovers |L(e^{jωT})| = 1, the computation delay included in L."),
    "disk_margin": (
        "disk_margin", "1", "higher",
        "Balanced disk margin α = 1 / max_ω |S − 1/2| of the sampled loop (S = 1/(1 + L)): the "
        "loop stays stable for simultaneous gain and phase changes at the plant input within "
        "gains [(1 − α/2)/(1 + α/2), (1 + α/2)/(1 − α/2)] and phases ±2 atan(α/2)."),
    "delay_margin_s": (
        "delay_margin_s", "s", "higher",
        "Delay margin [s]: the extra input delay the sampled loop tolerates on top of its "
        "computation delay, min over the gain crossovers of the phase lag φ ∈ [0, 2π) that "
        "takes L to −1 divided by the crossover frequency (PM/ω_c), the continuous delay margin "
        "of the discrete loop's frequency response: exact for a delay of whole samples, an "
        "approximation in between. Each sample of delay_periods takes T from it."),
}

#: The margin columns of metrics.csv, in order (after the trajectory metrics).
MARGIN_COLUMNS: tuple[str, ...] = tuple(_COLUMNS)


def margin_metrics(design: Mapping) -> dict[str, float]:
    """{margin column: value} from a run's design summary (NaN where it has no sampled margins)."""
    margins = design.get("margins") if isinstance(design, Mapping) else None
    sampled = margins.get("sampled") if isinstance(margins, Mapping) else None
    out = {}
    for column, (key, _, _, _) in _COLUMNS.items():
        value = sampled.get(key) if isinstance(sampled, Mapping) else None
        out[column] = float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else math.nan
    return out


#: The controller kinds without a linear law at the operating point: the registry's kinds with
#: ``linear_law = False`` (a test holds them equal; the reports read this module without the
#: registry).
NO_LINEAR_LAW_KINDS = ("nmpc-casadi", "open-loop")


def has_linear_law(kind: str | None) -> bool:
    """Whether a controller kind has a linear law at the operating point (None: unknown, yes)."""
    return kind not in NO_LINEAR_LAW_KINDS


def margin_undefined_reason(kind: str | None, failure_reason: str = "") -> str:
    """Why a margin column of a run of ``kind`` is undefined (module docstring); a
    ``failure_reason`` starting "setup_error" means the run never had a design."""
    if not has_linear_law(kind):
        return NO_LINEAR_LAW
    return RUN_FAILED if str(failure_reason).startswith("setup_error") else LOOP_UNSTABLE


def margin_definitions(start: int) -> dict[str, dict[str, object]]:
    """{column: {"unit", "doc", "better", "undefined", "order"}} of the margin columns, their
    ``order`` counted from ``start`` (their place in metrics.csv)."""
    return {column: {"unit": unit, "doc": doc, "better": better,
                     "undefined": [NO_LINEAR_LAW, LOOP_UNSTABLE, RUN_FAILED], "order": start + i}
            for i, (column, (_, unit, better, doc)) in enumerate(_COLUMNS.items())}
