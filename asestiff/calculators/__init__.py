"""ASE calculators: parameters and Atoms in, kernel calls, results out."""

from .base import StiffCalculator, VerletList
from .fiber import FiberCalculator, rest_geometry
from .rope import RopeCalculator

__all__ = ["StiffCalculator", "VerletList", "RopeCalculator", "FiberCalculator", "rest_geometry"]
