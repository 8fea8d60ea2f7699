"""The cart-pole plant: parameters, CasADi twin, and the FMU build (``python -m plants build``)."""

from plants.params import CartPoleParams
from plants.casadi_model import NonlinearModel, cartpole_model

__all__ = ["CartPoleParams", "NonlinearModel", "cartpole_model"]
