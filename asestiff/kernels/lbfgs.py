"""L-BFGS two-loop recursion over a ring buffer (Nocedal & Wright, Alg. 7.4).

Pure array kernels so that an optimizer iteration costs one energy/force
evaluation plus O(m n) arithmetic, without Python-level vector operations.
``s_kn``, ``y_kn`` hold the last m pairs in ring order; ``order_k`` lists
their slots from oldest to newest.
"""

import numpy as np
from numba import njit

#: Reductions may be reassociated so that numba vectorizes them (4-8 lanes): the
#: dots of the two-loop recursion are then no longer the cost of an iteration
#: (m = 20 pairs of N = 3000 vectors: 40 serial dots, as much as an evaluation).
#: No 'nnan'/'ninf': callers test the results for finiteness.
REDUCE = {"reassoc", "contract"}

__all__ = ["two_loop_first", "two_loop_second"]


@njit(cache=True, fastmath=REDUCE)
def two_loop_first(g_n, s_kn, y_kn, rho_k, order_k, alpha_k):
    """First loop: q = g − Σ α_k y_k (newest to oldest); fills ``alpha_k``."""
    q = g_n.copy()
    n = q.shape[0]
    for idx in range(order_k.shape[0] - 1, -1, -1):
        k = order_k[idx]
        acc = 0.0
        for a in range(n):
            acc += s_kn[k, a] * q[a]
        alpha = rho_k[k] * acc
        alpha_k[k] = alpha
        for a in range(n):
            q[a] -= alpha * y_kn[k, a]
    return q


@njit(cache=True, fastmath=REDUCE)
def two_loop_second(r_n, s_kn, y_kn, rho_k, order_k, alpha_k):
    """Second loop (oldest to newest) on r = H0 q, in place; returns −r (the direction)."""
    n = r_n.shape[0]
    for idx in range(order_k.shape[0]):
        k = order_k[idx]
        acc = 0.0
        for a in range(n):
            acc += y_kn[k, a] * r_n[a]
        beta = rho_k[k] * acc
        coef = alpha_k[k] - beta
        for a in range(n):
            r_n[a] += coef * s_kn[k, a]
    for a in range(n):
        r_n[a] = -r_n[a]
    return r_n
