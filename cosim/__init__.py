"""Co-simulation: the Controller protocol, FmuPlant, the master loop and the Trajectory record."""

from cosim.protocol import ControlStep, Controller
from cosim.fmu_plant import FmuError, FmuPlant
from cosim.fmu_controller import FmuController
from cosim.master import CONTROLLER_ERROR_POLICIES, COUPLINGS, run_closed_loop
from cosim.signals import DEFAULT_SAFE_SET, Pulse, SampledNoise, Schedule, Signals, Sine, Step
from cosim.trajectory import Trajectory

__all__ = [
    "ControlStep",
    "Controller",
    "FmuError",
    "FmuPlant",
    "FmuController",
    "run_closed_loop",
    "CONTROLLER_ERROR_POLICIES",
    "COUPLINGS",
    "Schedule",
    "Signals",
    "Step",
    "Pulse",
    "Sine",
    "SampledNoise",
    "DEFAULT_SAFE_SET",
    "Trajectory",
]
