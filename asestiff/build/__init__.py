"""Sample generation: random packings, periodic Delaunay ropes, rope-model samples."""

from .packing import random_packing
from .rope_packing import rope_packing
from .ropes import delaunay_ropes

__all__ = ["random_packing", "delaunay_ropes", "rope_packing"]
