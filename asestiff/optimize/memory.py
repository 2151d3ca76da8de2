"""The L-BFGS memory: the last m pairs (s, y) in a ring buffer, and the two-loop direction."""

import numpy as np

from ..calculators.base import integer_at_least
from ..kernels import lbfgs as _kl

__all__ = ["LBFGSMemory"]


class LBFGSMemory:
    """Limited-memory inverse-Hessian approximation (Nocedal & Wright, Alg. 7.4).

    The state the algorithm (:func:`asestiff.kernels.lbfgs.lbfgs_advance`) keeps across
    iterations: :attr:`arrays` = ``(s_kn, y_kn, rho_k, alpha_k, ring)`` with the last
    ``memory`` pairs in ring order and ``ring`` = [count, next]. :meth:`update` and
    :meth:`direction` are the algorithm's own kernels (its curvature rule and two-loop
    recursion), for scripts and tests that drive the memory by hand.

    Parameters
    ----------
    memory : int
        Number of (s, y) pairs kept.
    """

    def __init__(self, memory=20):
        self.memory = integer_at_least(memory, "memory", 1)
        self.arrays = None

    def start(self, ndof):
        """Empty ring buffers for vectors of ``ndof`` entries; returns :attr:`arrays`."""
        m = self.memory
        self.arrays = (np.zeros((m, ndof)), np.zeros((m, ndof)), np.zeros(m), np.zeros(m),
                       np.zeros(2, np.int64))
        return self.arrays

    def reset(self):
        """Forget every pair."""
        if self.arrays is not None:
            self.arrays[4][:] = 0

    def __len__(self):
        return 0 if self.arrays is None else int(self.arrays[4][0])

    def update(self, s, y):
        """Add the pair (s, y); skipped (returns False) unless the curvature s·y > 0
        (:func:`asestiff.kernels.lbfgs.push_pair`)."""
        s = np.ascontiguousarray(s, dtype=float).ravel()
        y = np.ascontiguousarray(y, dtype=float).ravel()
        if self.arrays is None or self.arrays[0].shape[1] != s.size:
            self.start(s.size)
        zero = np.zeros_like(s)
        s_kn, y_kn, rho_k, _, ring = self.arrays
        return bool(_kl.push_pair(s, zero, y, zero, s_kn, y_kn, rho_k, ring))

    def direction(self, g, h0=None):
        """Search direction −H g (two-loop recursion; H0 the preconditioner tuple ``h0``
        of :mod:`asestiff.kernels.lbfgs`, default (s·y / y·y) I of the newest pair).
        A direction that is not downhill empties the memory and is −H0 g."""
        g = np.ascontiguousarray(g, dtype=float).ravel()
        if self.arrays is None or self.arrays[0].shape[1] != g.size:
            self.start(g.size)
        h0 = _kl.no_preconditioner() if h0 is None else h0
        p = np.empty_like(g)
        _kl.lbfgs_direction(g, p, *self.arrays, np.empty(self.memory, np.int64), h0)
        return p
