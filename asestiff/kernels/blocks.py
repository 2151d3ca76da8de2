"""Small dense blocks of the block-Jacobi preconditioner (numba, no ASE).

The optimizer's ``precon='block'`` (:class:`asestiff.LBFGS`) needs, every few
dozen iterations, the inverse of a few thousand symmetric 3×3 (or 1×1, 2×2)
blocks with their eigenvalues floored, and, through a rigid-body filter, the
rotation blocks Jᵀ B J of each body. NumPy's batched ``eigh`` and ``einsum``
took 7 of the 9 ms of a refresh at 3D L = 15; these loops take a fraction of
that, without temporaries.

Array names: ``_kww`` a stack of k blocks of width w, ``_a`` per anchor.
"""

import numpy as np
from numba import njit

__all__ = ["block_eigh", "floored_inverse_blocks", "floored_blocks", "rotation_blocks",
           "contact_clusters"]


@njit(cache=True)
def _jacobi_eigh(a, w, v):
    """Eigen-decomposition of the symmetric ``a`` (n, n) by cyclic Jacobi rotations.

    ``a`` is overwritten; eigenvalues into ``w`` (n,), eigenvectors into the
    columns of ``v`` (n, n). Stops when the off-diagonal part is below 1e-15
    of the Frobenius norm (quadratic convergence: 4-6 sweeps for n = 3).
    """
    n = a.shape[0]
    for i in range(n):
        for j in range(n):
            v[i, j] = 1.0 if i == j else 0.0
    scale = 0.0
    for i in range(n):
        for j in range(n):
            scale += a[i, j] * a[i, j]
    for _ in range(50):
        off = 0.0
        for i in range(n):
            for j in range(i + 1, n):
                off += a[i, j] * a[i, j]
        if off <= 1e-30 * scale or off == 0.0:
            break
        for p in range(n):
            for q in range(p + 1, n):
                apq = a[p, q]
                if apq == 0.0:
                    continue
                theta = (a[q, q] - a[p, p]) / (2.0 * apq)
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):  # A ← A R (columns p, q)
                    akp = a[k, p]
                    akq = a[k, q]
                    a[k, p] = c * akp - s * akq
                    a[k, q] = s * akp + c * akq
                for k in range(n):  # A ← Rᵀ A (rows p, q)
                    apk = a[p, k]
                    aqk = a[q, k]
                    a[p, k] = c * apk - s * aqk
                    a[q, k] = s * apk + c * aqk
                for k in range(n):
                    vkp = v[k, p]
                    vkq = v[k, q]
                    v[k, p] = c * vkp - s * vkq
                    v[k, q] = s * vkp + c * vkq
    for i in range(n):
        w[i] = a[i, i]


@njit(cache=True)
def block_eigh(blocks_kww):
    """Eigenvalues ``(k, w)`` and eigenvectors ``(k, w, w)`` (columns) of symmetric blocks."""
    k, n = blocks_kww.shape[0], blocks_kww.shape[1]
    w_kw = np.empty((k, n))
    v_kww = np.empty((k, n, n))
    a = np.empty((n, n))
    for b in range(k):
        for i in range(n):
            for j in range(n):
                a[i, j] = blocks_kww[b, i, j]
        _jacobi_eigh(a, w_kw[b], v_kww[b])
    return w_kw, v_kww


@njit(cache=True)
def _floored(w_kw, v_kww, floor, typical, inverse, out_kww):
    """V diag(f(max(|λ|, lower))) Vᵀ per block, f(λ) = 1/λ if ``inverse`` else λ."""
    k, n = w_kw.shape[0], w_kw.shape[1]
    lam = np.empty(n)
    for b in range(k):
        top = 0.0
        for i in range(n):
            top = max(top, abs(w_kw[b, i]))
        lower = floor * (top if top > 0.0 else typical)
        for i in range(n):
            lam[i] = max(abs(w_kw[b, i]), lower)
            if inverse:
                lam[i] = 1.0 / lam[i]
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for m in range(n):
                    acc += v_kww[b, i, m] * lam[m] * v_kww[b, j, m]
                out_kww[b, i, j] = acc
    return out_kww


@njit(cache=True)
def floored_inverse_blocks(w_kw, v_kww, floor, typical, out_kww):
    """V diag(1 / max(|λ|, lower)) Vᵀ per block, lower = ``floor`` × the block's largest |λ|.

    From :func:`block_eigh`'s ``w_kw``, ``v_kww``. A block with no stiffness at all
    (largest |λ| = 0) is floored at ``floor`` × ``typical`` instead. The result is
    symmetric positive definite.
    """
    return _floored(w_kw, v_kww, floor, typical, True, out_kww)


@njit(cache=True)
def floored_blocks(w_kw, v_kww, floor, typical, out_kww):
    """V diag(max(|λ|, lower)) Vᵀ per block: the matrices whose inverses
    :func:`floored_inverse_blocks` gives (same ``lower``), for a factorisation."""
    return _floored(w_kw, v_kww, floor, typical, False, out_kww)


@njit(cache=True)
def _root(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@njit(cache=True)
def contact_clusters(n, a_p, b_p):
    """(n,) int64: the cluster of each of ``n`` items joined by the pairs (a_p, b_p), each
    cluster labelled by its smallest item (union–find; independent of the pairs' order)."""
    parent = np.arange(n)
    for p in range(a_p.shape[0]):
        ra = _root(parent, a_p[p])
        rb = _root(parent, b_p[p])
        if ra < rb:
            parent[rb] = ra
        elif rb < ra:
            parent[ra] = rb
    label = np.empty(n, np.int64)
    for i in range(n):
        label[i] = _root(parent, i)
    return label


@njit(cache=True)
def rotation_blocks(atom_ndd, anchor_a, body_a, lever_ac, out_kww):
    """Add Jᵀ B J of each anchor's atom block to its body's rotation block, in place.

    J is the small-rotation Jacobian of the rigid map: −[r]× in 3D (δx = δω × r,
    ``out_kww`` (K, 3, 3)), (−r_y, r_x) in 2D (δx = δθ ẑ × r, ``out_kww`` (K, 1, 1)),
    with r = ``lever_ac`` the anchor's lever arm from its body's centre.
    """
    dim = lever_ac.shape[1]
    jac = np.zeros((dim, out_kww.shape[1]))
    for a in range(anchor_a.shape[0]):
        r = lever_ac[a]
        if dim == 3:
            jac[0, 0], jac[0, 1], jac[0, 2] = 0.0, r[2], -r[1]
            jac[1, 0], jac[1, 1], jac[1, 2] = -r[2], 0.0, r[0]
            jac[2, 0], jac[2, 1], jac[2, 2] = r[1], -r[0], 0.0
        else:
            jac[0, 0] = -r[1]
            jac[1, 0] = r[0]
        blk = atom_ndd[anchor_a[a]]
        k = body_a[a]
        width = out_kww.shape[1]
        for i in range(width):
            for m in range(width):
                acc = 0.0
                for j in range(dim):
                    for l in range(dim):
                        acc += jac[j, i] * blk[j, l] * jac[l, m]
                out_kww[k, i, m] += acc
    return out_kww
