"""Figures as a plug-in: a protocol's ``plot()`` names its figure, a backend draws it.

STYLE.md asks both that a protocol offer ``plot(ax=None)`` and that imports run one
way (protocols → plot). So a protocol imports no figure code: its ``plot`` calls
:func:`draw` with the figure's name, and the drawing functions are registered here by
the figure backend, :mod:`asestiff.plot` by default, when it is imported (pandas'
``DataFrame.plot`` finds its plotting backend the same way). :func:`draw` imports the
backend named by :data:`BACKEND` on first use, so ``comp.plot()`` works in a script
that never imported :mod:`asestiff.plot`, and matplotlib is loaded only then.
"""

import importlib

__all__ = ["BACKEND", "register", "draw", "names"]

#: The module that registers the figures on import (a dotted name).
BACKEND = "asestiff.plot"

_FIGURES = {}


def register(name, function):
    """Make ``function(result, **options)`` the figure ``name``; returns ``function``."""
    if not callable(function):
        raise TypeError(f"figure {name!r}: function must be callable, got {function!r}")
    _FIGURES[str(name)] = function
    return function


def names():
    """The figures registered so far (sorted)."""
    return sorted(_FIGURES)


def draw(name, result, **options):
    """Draw figure ``name`` of ``result``; returns what the figure function returns (its
    Axes). The backend (:data:`BACKEND`) is imported if it has not registered ``name``."""
    if name not in _FIGURES:
        importlib.import_module(BACKEND)
    try:
        function = _FIGURES[name]
    except KeyError:
        raise LookupError(f"the figure backend {BACKEND!r} draws no figure {name!r} "
                          f"(it draws {', '.join(names()) or 'none'})") from None
    return function(result, **options)
