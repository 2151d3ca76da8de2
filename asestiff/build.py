"""Deprecated: the old name of :mod:`asestiff.structures` (asestiff ≤ 0.8).

The samples' folder was ``asestiff/build/``, a name that packagers, linters and code
viewers take for a build output and skip. ``import asestiff.build`` and
``from asestiff.build.network import ...`` keep working through this alias (with a
DeprecationWarning); new code imports :mod:`asestiff.structures`.
"""

import sys
import warnings

from . import structures as _structures
from .structures import *  # noqa: F401,F403
from .structures import display, inclusions, network, packing, rope_packing, ropes  # noqa: F401

__all__ = list(_structures.__all__) if hasattr(_structures, "__all__") else []

for _name in ("display", "inclusions", "network", "packing", "rope_packing", "ropes"):
    sys.modules[f"{__name__}.{_name}"] = getattr(_structures, _name)

warnings.warn("asestiff.build is now asestiff.structures; the old name will go",
              DeprecationWarning, stacklevel=2)
