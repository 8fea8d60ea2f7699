"""Co-simulation: the Controller protocol, FmuPlant, the master loop and the Trajectory record."""

from cosim.protocol import ControlStep, Controller

__all__ = ["ControlStep", "Controller"]
