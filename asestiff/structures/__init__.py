"""Sample generation: random packings, periodic Delaunay ropes, rope-model samples,
packing-derived fiber networks and their composites with rigid inclusions."""

from .inclusions import fiber_network
from .network import packing_network
from .packing import random_packing
from .rope_packing import rope_packing
from .ropes import delaunay_ropes

__all__ = ["random_packing", "delaunay_ropes", "rope_packing", "packing_network",
           "fiber_network"]
