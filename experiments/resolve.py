"""The resolve step after parsing: what an experiment needs the FMU's equations for.

Parsing (:func:`experiments.config.parse_experiment`) reads the file and the FMU's
modelDescription, and evaluates nothing. :func:`resolve_operating_point` then trims the plant
at its operating point: u_op = argmin ‖f(x_op, u)‖ on the FMU's Model Exchange derivatives
(unless ``[plant.operating_point]`` gives the input), checked to be an equilibrium within
:data:`TRIM_TOLERANCE`. ``experiments.config.load_experiment`` does both.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

from experiments.checks import Table

if TYPE_CHECKING:
    from experiments.config import ExperimentConfig

#: Largest max_i |ẋ_i| [state units/s] accepted at the operating point after the trim solve.
TRIM_TOLERANCE = 1e-6


def trim_accepted(residual: float) -> bool:
    """Whether a trim residual max_i |ẋ_i| makes the operating point an equilibrium: finite and
    at most :data:`TRIM_TOLERANCE` (a NaN residual — derivatives the FMU cannot evaluate
    there — is no equilibrium)."""
    return residual <= TRIM_TOLERANCE


def resolve_operating_point(config: "ExperimentConfig") -> "ExperimentConfig":
    """``config`` with its plant trimmed: ``plant.u_op`` the trim solve's input (or the given one,
    checked) and ``plant.trim_residual`` max |ẋ| there. Needs Model Exchange and ``plant.states``
    equal to the FMU's continuous states; otherwise the operating point is taken as given.

    Raises :class:`experiments.checks.ConfigError` naming ``plant.operating_point`` when the FMU
    cannot be evaluated there or the point is no equilibrium."""
    plant = config.plant
    if not plant.fmu_model_exchange or sorted(plant.states) != sorted(plant.fmu_continuous_states):
        return config
    from designs.linearize import trim_fmu

    top = Table(config.source, "", {})
    given = plant.input is not None and plant.u_op_given
    inputs = () if plant.input is None else (plant.input,)
    x_op = [plant.op(s) for s in plant.states]
    where = "plant.operating_point"
    try:
        u_op, residual, worst = trim_fmu(plant.fmu, plant.states, inputs, x_op, plant.parameters,
                                         u_guess=plant.u_op, solve=not given)
    except Exception as exc:  # noqa: BLE001 -- an FMU that refuses: reported as a bad file
        top.fail(where, f"cannot evaluate the FMU's derivatives there ({type(exc).__name__}: {exc})",
                 "an operating point the FMU accepts")
    if not trim_accepted(residual):
        how = (f"at the given {plant.input} = {plant.u_op[0]!r}" if given else
               f"after the trim solve for {', '.join(inputs)}" if inputs else "(the plant has no input)")
        top.fail(where, f"is not an equilibrium: max |der| = {residual:.6g} (der({worst})) {how}",
                 f"values of plant.states where f(x_op, u_op) = 0 within {TRIM_TOLERANCE:g}")
    return replace(config, plant=replace(plant, u_op=tuple(float(v) for v in u_op), trim_residual=residual))
