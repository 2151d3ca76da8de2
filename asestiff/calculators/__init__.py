"""ASE calculators: parameters and Atoms in, kernel calls, results out.

A model is a set of terms (:mod:`asestiff.calculators.terms`): the rope model's
:class:`RepulsionTerm` and :class:`RopeTerm`, the fiber model's
:class:`InclusionRepulsionTerm`, :class:`StretchTerm` and :class:`BendTerm`.
"""

from .base import StiffCalculator, VerletList
from .fiber import (FIBER_DEFAULTS, BendTerm, FiberCalculator, InclusionRepulsionTerm,
                    StretchTerm, rest_geometry)
from .rope import RepulsionTerm, RopeCalculator, RopeTerm
from .terms import BuildContext, Term, TermLists

__all__ = ["StiffCalculator", "VerletList", "RopeCalculator", "FiberCalculator", "rest_geometry",
           "Term", "TermLists", "BuildContext", "RepulsionTerm", "RopeTerm",
           "InclusionRepulsionTerm", "StretchTerm", "BendTerm", "FIBER_DEFAULTS"]
