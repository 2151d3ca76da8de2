"""The pure L-BFGS state: the last m pairs (s, y) and the two-loop recursion."""

import numpy as np

from ..calculators.base import integer_at_least
from ..kernels.lbfgs import two_loop_first, two_loop_second

__all__ = ["LBFGSMemory"]


class LBFGSMemory:
    """Limited-memory inverse-Hessian approximation (Nocedal & Wright, Alg. 7.4).

    The last ``memory`` pairs live in a ring buffer; the two loops run in
    numba (:mod:`asestiff.kernels.lbfgs`).

    Parameters
    ----------
    memory : int
        Number of (s, y) pairs kept.
    """

    def __init__(self, memory=20):
        self.memory = integer_at_least(memory, "memory", 1)
        self._s = self._y = None
        self.reset()

    def reset(self):
        self._count = 0
        self._next = 0

    def __len__(self):
        return self._count

    def _order(self):
        m = self.memory
        return np.array([(self._next - self._count + k) % m for k in range(self._count)],
                        dtype=np.int64)

    def update(self, s, y):
        """Add a pair; skipped (returns False) unless the curvature s·y > 0."""
        sy = float(s @ y)
        if not (sy > 1e-300 and sy > 1e-14 * np.linalg.norm(s) * np.linalg.norm(y)):
            return False
        if self._s is None or self._s.shape[1] != s.size:
            self._s = np.zeros((self.memory, s.size))
            self._y = np.zeros((self.memory, s.size))
            self._rho = np.zeros(self.memory)
            self._alpha = np.zeros(self.memory)
            self.reset()
        k = self._next
        self._s[k] = s
        self._y[k] = y
        self._rho[k] = 1.0 / sy
        self._next = (k + 1) % self.memory
        self._count = min(self._count + 1, self.memory)
        self._newest = k
        return True

    def direction(self, g, apply_h0=None):
        """Search direction −H g (two-loop recursion).

        ``apply_h0(q)`` applies the initial inverse Hessian (a preconditioner);
        without it H0 = γ I with γ = s·y / y·y of the newest pair.
        """
        if self._count == 0:
            return -(apply_h0(g) if apply_h0 is not None else g)
        order = self._order()
        q = two_loop_first(g, self._s, self._y, self._rho, order, self._alpha)
        if apply_h0 is not None:
            r = np.ascontiguousarray(apply_h0(q), dtype=float)
        else:
            y = self._y[self._newest]
            r = q * (1.0 / (self._rho[self._newest] * (y @ y)))
        return two_loop_second(r, self._s, self._y, self._rho, order, self._alpha)
