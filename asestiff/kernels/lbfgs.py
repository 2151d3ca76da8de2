"""L-BFGS two-loop recursion over a ring buffer (Nocedal & Wright, Alg. 7.4).

Pure array kernels so that an optimizer iteration costs one energy/force
evaluation plus O(m n) arithmetic, without Python-level vector operations.
``s_kn``, ``y_kn`` hold the last m pairs in ring order; ``order_k`` lists
their slots from oldest to newest.
"""

from numba import njit

#: Reductions may be reassociated so that numba vectorizes them (4-8 lanes): the
#: dots of the two-loop recursion are then no longer the cost of an iteration
#: (m = 20 pairs of N = 3000 vectors: 40 serial dots, as much as an evaluation).
#: No 'nnan'/'ninf': callers test the results for finiteness.
REDUCE = {"reassoc", "contract"}

__all__ = ["two_loop_first", "two_loop_second", "two_loop_direction"]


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


@njit(cache=True, fastmath=REDUCE)
def two_loop_direction(g_n, s_kn, y_kn, rho_k, order_k, alpha_k, p_n):
    """The direction −H g into ``p_n``, H0 = (s·y / y·y) I of the newest pair (``order_k[-1]``).

    :func:`two_loop_first`, the scaling and :func:`two_loop_second` in one
    buffer and 2m + 1 passes instead of 4m + 2: each pass applies one pair's
    update and takes the next pair's dot product with the updated vector (the
    compiled optimizer loop calls it every iteration; at N·dim = 3000 the
    two-loop of m = 5 pairs costs a quarter of an energy evaluation).
    """
    n = g_n.shape[0]
    count = order_k.shape[0]
    k = order_k[count - 1]
    acc = 0.0
    for a in range(n):
        p_n[a] = g_n[a]
        acc += s_kn[k, a] * g_n[a]
    for idx in range(count - 1, -1, -1):
        k = order_k[idx]
        alpha = rho_k[k] * acc
        alpha_k[k] = alpha
        acc = 0.0
        if idx > 0:
            kn = order_k[idx - 1]
            for a in range(n):
                q = p_n[a] - alpha * y_kn[k, a]
                p_n[a] = q
                acc += s_kn[kn, a] * q
        else:
            kn = order_k[count - 1]  # newest: y·y and y·q for the scaled second loop
            yy = 0.0
            for a in range(n):
                q = p_n[a] - alpha * y_kn[k, a]
                p_n[a] = q
                yy += y_kn[kn, a] * y_kn[kn, a]
    newest = order_k[count - 1]
    scale = 1.0 / (rho_k[newest] * yy)
    k = order_k[0]
    acc = 0.0
    for a in range(n):
        q = p_n[a] * scale
        p_n[a] = q
        acc += y_kn[k, a] * q
    for idx in range(count):
        k = order_k[idx]
        coef = alpha_k[k] - rho_k[k] * acc
        acc = 0.0
        if idx < count - 1:
            kn = order_k[idx + 1]
            for a in range(n):
                r = p_n[a] + coef * s_kn[k, a]
                p_n[a] = r
                acc += y_kn[kn, a] * r
        else:
            for a in range(n):
                p_n[a] = -(p_n[a] + coef * s_kn[k, a])
