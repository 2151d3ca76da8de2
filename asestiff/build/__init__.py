"""Sample generation: random packings and periodic Delaunay ropes."""

from .packing import random_packing
from .ropes import delaunay_ropes

__all__ = ["random_packing", "delaunay_ropes"]
