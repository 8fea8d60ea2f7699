"""Pure design functions: a plant model in, a frozen design out; controllers built from designs."""

from designs.linear_model import LinearModel, discretize
from designs.lqr import LQRDesign, bryson, dlqr, lqr

__all__ = ["LinearModel", "discretize", "LQRDesign", "bryson", "dlqr", "lqr"]
