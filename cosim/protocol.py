"""The contract between a controller and the master loop.

A controller is a small state machine: ``reset()`` before a run, then at every controller
sample ``step(t, y)`` with the (possibly noisy) measurements, returning a :class:`ControlStep`.
After saturation, rate limit and delay the master loop tells the controller what was really
applied through ``observe_applied(t, u_applied)`` (an estimator needs it; others ignore it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

#: Status strings shared by all controllers. Solvers may add their own detail in ``extras``.
STATUS_OK = "ok"                  # the control law was evaluated normally
STATUS_OK_RETRY = "ok_retry"      # the primary solver failed; the retry solver's solution was applied
STATUS_SOLVER_FAILED = "solver_failed"  # an optimiser did not return a usable solution
STATUS_HOLD_LAST = "hold_last"    # solver failed; previous command held
STATUS_FALLBACK_LQR = "fallback_lqr"  # solver failed; LQR gain applied instead
STATUS_ERROR = "error"            # the controller raised; see the master loop's policy


@dataclass(frozen=True)
class ControlStep:
    """One controller output.

    Attributes
    ----------
    u : commanded input, shape (n_u,) [N for the cart-pole's force]
    status : one of the ``STATUS_*`` strings (or a solver's own status name)
    solve_time : wall time spent computing ``u`` [s]
    extras : anything worth recording per step (iterations, estimate ``x_hat``,
        predicted horizon ``x_pred`` of shape (N+1, n_x), integrator state, ...)
    """

    u: np.ndarray
    status: str = STATUS_OK
    solve_time: float = 0.0
    extras: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Controller(Protocol):
    """What the master loop needs from a controller."""

    def reset(self) -> None:
        """Return to the initial internal state (estimates, integrators, warm starts)."""

    def step(self, t: float, y: np.ndarray) -> ControlStep:
        """Compute the command at time ``t`` [s] from measurements ``y`` (shape (n_y,))."""

    def observe_applied(self, t: float, u_applied: np.ndarray) -> None:
        """Learn the input that the plant really received from time ``t`` on."""


class StatelessObserveMixin:
    """``observe_applied`` for controllers that do not need the applied input."""

    def observe_applied(self, t: float, u_applied: np.ndarray) -> None:  # noqa: D401
        return None
