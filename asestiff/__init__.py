"""asestiff: mechanics of stiff particles embedded in fibrous networks.

Conventions (units, cells, strain, stress sign) are written once, in
:mod:`asestiff.cell`.
"""

__version__ = "0.3.0"

from .build import rope_packing
from .calculators import FiberCalculator, RopeCalculator
from .cell import apply_strain, deformation_gradient
from .optimize import LBFGS, OptimizeResult
from .protocols import PhaseDiagram, UniaxialCompression

__all__ = [
    "RopeCalculator",
    "FiberCalculator",
    "LBFGS",
    "rope_packing",
    "UniaxialCompression",
    "PhaseDiagram",
    "OptimizeResult",
    "apply_strain",
    "deformation_gradient",
    "__version__",
]
