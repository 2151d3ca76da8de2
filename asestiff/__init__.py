"""asestiff: mechanics of stiff particles embedded in fibrous networks.

Conventions (units, cells, strain, stress sign) are written once, in
:mod:`asestiff.cell`.
"""

from ._version import __version__

from .structures import fiber_network, packing_network, rope_packing
from .calculators import FiberCalculator, RopeCalculator
from .cell import apply_strain, deformation_gradient
from .optimize import LBFGS, OptimizeResult
from .protocols import (PhaseDiagram, QuasistaticPath, Rheology, RheologySweep, ShearModulus,
                        UniaxialCompression, nonaffinity)
from .protocols.stiffening import ShearStiffening
from .rigid import RigidBodyFilter

__all__ = [
    "RopeCalculator",
    "FiberCalculator",
    "LBFGS",
    "rope_packing",
    "fiber_network",
    "packing_network",
    "RigidBodyFilter",
    "QuasistaticPath",
    "ShearModulus",
    "ShearStiffening",
    "UniaxialCompression",
    "PhaseDiagram",
    "Rheology",
    "RheologySweep",
    "nonaffinity",
    "OptimizeResult",
    "apply_strain",
    "deformation_gradient",
    "__version__",
]
