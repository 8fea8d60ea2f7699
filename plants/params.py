"""Physical parameters of the cart-pole, shared by the C FMU, the CasADi twin and the designs."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass


@dataclass(frozen=True)
class CartPoleParams:
    """Parameters of the nonlinear cart-pole (defaults are the FMU's defaults).

    Attributes
    ----------
    M : cart mass [kg]
    m : pole mass [kg]
    l : distance from the pivot to the pole's centre of mass [m]
    J : pole inertia about its centre of mass [kg m^2]
    b_cart : viscous friction of the cart [N s/m]
    b_pole : viscous friction at the pivot [N m s/rad]
    g : gravitational acceleration [m/s^2]
    """

    M: float = 1.0
    m: float = 0.1
    l: float = 0.5
    J: float = 0.0
    b_cart: float = 0.0
    b_pole: float = 0.0
    g: float = 9.81

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"CartPoleParams.{field.name} must be a finite number, got {value!r}")
        for name in ("M", "m", "l"):
            if getattr(self, name) <= 0:
                raise ValueError(f"CartPoleParams.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("J", "b_cart", "b_pole"):
            if getattr(self, name) < 0:
                raise ValueError(f"CartPoleParams.{name} must be >= 0, got {getattr(self, name)!r}")

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """Parameter names in the order of the CasADi twin's parameter vector ``p``."""
        return tuple(f.name for f in dataclasses.fields(cls))

    def as_vector(self) -> list[float]:
        """Values in the order of :meth:`names`."""
        return [float(getattr(self, n)) for n in self.names()]

    def as_dict(self) -> dict[str, float]:
        return {n: float(getattr(self, n)) for n in self.names()}

    def replace(self, **changes: float) -> "CartPoleParams":
        unknown = set(changes) - set(self.names())
        if unknown:
            raise ValueError(f"unknown CartPoleParams field(s) {sorted(unknown)}; allowed: {list(self.names())}")
        return dataclasses.replace(self, **changes)
