"""ASE calculators: parameters and Atoms in, kernel calls, results out."""

from .rope import RopeCalculator

__all__ = ["RopeCalculator"]
