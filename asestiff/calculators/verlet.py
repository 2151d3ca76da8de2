"""Term lists valid near the positions they were built at (:class:`VerletList`)."""

from contextlib import contextmanager

import numpy as np

from ..kernels.neighbors import max_displacement_sq

__all__ = ["VerletList"]


class VerletList:
    """Term lists valid near the positions and in the cell they were built for.

    Pair lists include every pair within cutoff + ``skin``; they stay exact
    while no particle has moved more than ``skin / 2`` from :attr:`x_ref` and
    the cell is unchanged. The optimizer's compiled loop relies on exactly
    this contract: it caps its steps by ``skin / 2 − max displacement`` and
    calls :meth:`rebuild` when the margin runs out.

    Parameters
    ----------
    build : callable
        ``build(x_nc, cell, skin) -> lists`` (a model's
        :class:`~asestiff.calculators.terms.TermLists`).
    skin : float
        Default skin (length).

    Attributes
    ----------
    terms : TermLists or None
        The lists of the last build.
    x_ref : (N, dim) float
        Positions of the last build.
    skin : float
        Skin of the last build (a build may widen it, see :meth:`rebuild`).
    n_builds : int
        Builds since the list was created or invalidated.
    """

    def __init__(self, build, skin, limit=None):
        self._build = build
        self.default_skin = float(skin)
        self._limit = limit
        self.invalidate()

    def __setstate__(self, state):
        # A path checkpointed by an older asestiff resumes here (its rows keep their task
        # keys across versions of the same pin): attributes it did not have get their
        # defaults, and lists from before terms (a (pairs, bonds, bends) tuple, not the
        # compiled loop's (central, bends)) are forgotten; the next use rebuilds them.
        self.__dict__.update(state)
        self.__dict__.setdefault("_pinned", False)
        if self.terms is not None and not hasattr(self.terms, "by_name"):
            self.invalidate()

    def invalidate(self):
        """Forget the lists (after a topology or parameter change)."""
        self._pinned = False
        self.terms = None
        self.x_ref = None
        self.cell = None
        self.skin = self.default_skin
        self.n_builds = 0

    def valid(self, x_nc, cell):
        """True if the lists are exact for ``x_nc`` in ``cell``."""
        return (self.terms is not None and self.x_ref.shape == x_nc.shape
                and np.array_equal(self.cell, cell)
                and max_displacement_sq(x_nc, self.x_ref) <= (0.5 * self.skin) ** 2)

    def skin_for(self, cell, dim):
        """The default skin, or 0.9 of the ``limit(cell, dim)`` given at construction
        where that is smaller (a cell so thin that the default skin cannot be built in
        it: lists with a narrower skin are as exact, only rebuilt more often)."""
        skin = self.default_skin
        if self._limit is not None:
            limit = self._limit(np.asarray(cell, dtype=float), dim)
            if 0 < limit <= skin:
                skin = 0.9 * limit
        return skin

    def ensure(self, x_nc, cell):
        """The lists for ``x_nc`` in ``cell``, rebuilt only if needed (never while
        :meth:`pinned`)."""
        if not self._pinned and not self.valid(x_nc, cell):
            self.rebuild(x_nc, cell)
        return self.terms

    @contextmanager
    def pinned(self):
        """Within this block :meth:`ensure` keeps the current lists. For a caller that
        knows them exact at the point it evaluates: the compiled loop's points lie within
        ``skin / 2`` of :attr:`x_ref`, up to the round-off by which a step capped at
        exactly ``skin / 2`` can exceed it, and an observer's evaluation there must not
        rebuild the lists under the loop (another skin: another path)."""
        self._pinned, before = True, self._pinned
        try:
            yield self
        finally:
            self._pinned = before

    def rebuild(self, x_nc, cell, skin=None):
        """Build the lists at ``x_nc`` (with ``skin``, default :meth:`skin_for` the cell)."""
        cell = np.array(cell, dtype=float)
        skin = self.skin_for(cell, np.shape(x_nc)[-1]) if skin is None else float(skin)
        self.terms = self._build(x_nc, cell, skin)
        self.x_ref = np.array(x_nc, dtype=float)
        self.cell = cell
        self.skin = skin
        self.n_builds += 1
        return self.terms
