"""Alias of :mod:`asestiff.plot.stiffening` (where asestiff 0.9.0.dev0 moved these figures)."""
from .plot.stiffening import *  # noqa: F401,F403
from .plot.stiffening import __all__  # noqa: F401
