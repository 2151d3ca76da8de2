"""asestiff: mechanics of stiff particles embedded in fibrous networks.

Conventions (units, cells, strain, stress sign) are written once, in
:mod:`asestiff.cell`.
"""

__version__ = "0.1.0"

from .calculators import RopeCalculator
from .cell import apply_strain, deformation_gradient
from .optimize import LBFGS, OptimizeResult

__all__ = [
    "RopeCalculator",
    "LBFGS",
    "OptimizeResult",
    "apply_strain",
    "deformation_gradient",
    "__version__",
]
