"""Central pair terms: one-sided repulsion, rope-like springs, Hookean bonds.

Every term is a central pair energy φ(ℓ) over a fixed list of
``(i, j, offset)``, with ``d = x[j] - x[i] + offset`` (``offset = shift @ cell``,
precomputed when the cell changes) and ℓ = |d|:

repulsion (paper, H_repulsion), σ = r_i + r_j::

    φ(ℓ) = (μ_p / 2) (1 − ℓ/σ)²        for ℓ < σ, else 0

rope (paper, H_rope), L = λ_c ℓ_0::

    φ(ℓ) = (μ / 2) (ℓ − L)² / L          for ℓ > L, else 0

bond (fiber network, H_S), rest length ℓ_0::

    φ(ℓ) = (μ / 2) (ℓ − ℓ_0)² / ℓ_0      always active

The kernel arguments are per-term thresholds and stiffnesses so that one code
path serves all three: φ = k (ℓ − thr)² / 2 on the active branch, with
``thr = σ, k = μ_p / σ²`` for repulsion, ``thr = L, k = μ / L`` for ropes and
``thr = ℓ_0, k = μ / ℓ_0`` for bonds. The branch is the list's ``mode``:
:data:`REPULSIVE` (active for ℓ < thr), :data:`ROPE` (active for ℓ > thr) or
:data:`SPRING` (always active); at exactly ℓ = thr energy and force vanish.

Forces: f_j = −φ'(ℓ) d/ℓ, f_i = −f_j. Virial (V·σ): Σ φ'(ℓ) d_a d_b / ℓ,
tension positive. Exactly coincident centres (ℓ = 0, only possible for
repulsion) contribute their energy μ_p/2 but no force: the direction is
undefined there and zero is the symmetric, deterministic choice.
"""

import numpy as np
from numba import njit

__all__ = ["pair_terms", "pair_terms_2d", "pair_terms_3d", "pair_terms_hessian", "pair_terms_hessian_blocks", "pair_terms_affine",
           "pair_terms_near_contact", "filter_ropes", "select_ropes", "SPRING", "REPULSIVE", "ROPE"]

#: List modes: which branch of φ is active.
SPRING, REPULSIVE, ROPE = 0, 1, 2

_HASH_MULT = np.uint64(0x9E3779B97F4A7C15)


@njit(cache=True)
def pair_terms_3d(x_nc, i_p, j_p, off_pc, thr_p, k_p, mode, want_forces, f_nc, virial_cc,
                  want_virial):
    """Energy (and optionally forces and virial) of one list of central terms, 3D.

    Parameters
    ----------
    x_nc : (N, 3) float
    i_p, j_p : (P,) int64
    off_pc : (P, 3) float
        Cartesian image offsets.
    thr_p : (P,) float
        Threshold length (σ for repulsion, λ_c ℓ_0 for ropes).
    k_p : (P,) float
        Harmonic stiffness of the active branch, φ = k (ℓ − thr)² / 2.
    mode : int
        :data:`REPULSIVE`: active for ℓ < thr; :data:`ROPE`: active for
        ℓ > thr; :data:`SPRING`: always active.
    want_forces : bool
        If False, ``f_nc`` and ``virial_cc`` are not touched.
    f_nc : (N, 3) float
        Forces are *added* here.
    virial_cc : (3, 3) float
        Σ φ'(ℓ) d ⊗ d / ℓ is *added* here (if ``want_forces`` and ``want_virial``).
    want_virial : bool
        False skips the virial: the optimizer's loop needs energy and forces
        only, and the accumulations were 5–20 % of its evaluation
        (``benchmarks/evaluation.py``); energy and forces are the same to the bit.

    Returns
    -------
    energy : float
    n_active : int
        Number of terms with nonzero energy.
    signature : uint64
        Order-independent hash of the set of active term indices; it changes
        when a contact opens or closes or a rope turns taut or slack.
    """
    energy = 0.0
    n_active = 0
    signature = np.uint64(0)
    vxx = vyy = vzz = vxy = vxz = vyz = 0.0
    for a in range(i_p.shape[0]):
        i = i_p[a]
        j = j_p[a]
        dx = x_nc[j, 0] - x_nc[i, 0] + off_pc[a, 0]
        dy = x_nc[j, 1] - x_nc[i, 1] + off_pc[a, 1]
        dz = x_nc[j, 2] - x_nc[i, 2] + off_pc[a, 2]
        r2 = dx * dx + dy * dy + dz * dz
        thr = thr_p[a]
        if mode == REPULSIVE:
            if r2 >= thr * thr:
                continue
        elif mode == ROPE and r2 <= thr * thr:
            continue
        ell = np.sqrt(r2)
        stretch = ell - thr
        energy += 0.5 * k_p[a] * stretch * stretch
        n_active += 1
        signature += (np.uint64(a) + np.uint64(1)) * _HASH_MULT
        if want_forces and ell > 0.0:
            g = k_p[a] * stretch / ell
            fx = g * dx
            fy = g * dy
            fz = g * dz
            f_nc[i, 0] += fx
            f_nc[i, 1] += fy
            f_nc[i, 2] += fz
            f_nc[j, 0] -= fx
            f_nc[j, 1] -= fy
            f_nc[j, 2] -= fz
            if want_virial:
                vxx += fx * dx
                vyy += fy * dy
                vzz += fz * dz
                vxy += fx * dy
                vxz += fx * dz
                vyz += fy * dz
    if want_forces and want_virial:
        virial_cc[0, 0] += vxx
        virial_cc[1, 1] += vyy
        virial_cc[2, 2] += vzz
        virial_cc[0, 1] += vxy
        virial_cc[1, 0] += vxy
        virial_cc[0, 2] += vxz
        virial_cc[2, 0] += vxz
        virial_cc[1, 2] += vyz
        virial_cc[2, 1] += vyz
    return energy, n_active, signature


@njit(cache=True)
def pair_terms_2d(x_nc, i_p, j_p, off_pc, thr_p, k_p, mode, want_forces, f_nc, virial_cc,
                  want_virial):
    """As :func:`pair_terms_3d` for (N, 2) positions (2D, no third coordinate)."""
    energy = 0.0
    n_active = 0
    signature = np.uint64(0)
    vxx = vyy = vxy = 0.0
    for a in range(i_p.shape[0]):
        i = i_p[a]
        j = j_p[a]
        dx = x_nc[j, 0] - x_nc[i, 0] + off_pc[a, 0]
        dy = x_nc[j, 1] - x_nc[i, 1] + off_pc[a, 1]
        r2 = dx * dx + dy * dy
        thr = thr_p[a]
        if mode == REPULSIVE:
            if r2 >= thr * thr:
                continue
        elif mode == ROPE and r2 <= thr * thr:
            continue
        ell = np.sqrt(r2)
        stretch = ell - thr
        energy += 0.5 * k_p[a] * stretch * stretch
        n_active += 1
        signature += (np.uint64(a) + np.uint64(1)) * _HASH_MULT
        if want_forces and ell > 0.0:
            g = k_p[a] * stretch / ell
            fx = g * dx
            fy = g * dy
            f_nc[i, 0] += fx
            f_nc[i, 1] += fy
            f_nc[j, 0] -= fx
            f_nc[j, 1] -= fy
            if want_virial:
                vxx += fx * dx
                vyy += fy * dy
                vxy += fx * dy
    if want_forces and want_virial:
        virial_cc[0, 0] += vxx
        virial_cc[1, 1] += vyy
        virial_cc[0, 1] += vxy
        virial_cc[1, 0] += vxy
    return energy, n_active, signature


def pair_terms(x_nc, i_p, j_p, off_pc, thr_p, k_p, mode, want_forces, f_nc, virial_cc,
               want_virial=True):
    """Dispatch to :func:`pair_terms_2d` or :func:`pair_terms_3d` by ``x_nc.shape[1]``."""
    kernel = pair_terms_3d if x_nc.shape[1] == 3 else pair_terms_2d
    return kernel(x_nc, i_p, j_p, off_pc, thr_p, k_p, mode, want_forces, f_nc, virial_cc,
                  want_virial)


@njit(cache=True)
def _active_vector(x_nc, i, j, off_c, thr, mode, d):
    """Fill ``d`` = x_j − x_i + off; return ℓ² if the term is active, else 0.

    Coincident centres (ℓ = 0) also return 0: they have no direction, so no
    curvature is assigned (as their force is zero in :func:`pair_terms_3d`).
    """
    r2 = 0.0
    for c in range(x_nc.shape[1]):
        dc = x_nc[j, c] - x_nc[i, c] + off_c[c]
        d[c] = dc
        r2 += dc * dc
    if mode == REPULSIVE:
        if r2 >= thr * thr:
            return 0.0
    elif mode == ROPE and r2 <= thr * thr:
        return 0.0
    return r2


@njit(cache=True)
def _stiffness_block(d, r2, thr, k, psd, blk):
    """K = φ'' n nᵀ + (φ'/ℓ)(I − n nᵀ) of one active term (d = x_j − x_i + off, r2 = |d|²)
    into ``blk`` (dim, dim); ``psd`` drops a negative geometric term φ'/ℓ < 0."""
    ell = np.sqrt(r2)
    tangential = k * (ell - thr) / ell
    if psd and tangential < 0.0:
        tangential = 0.0
    dim = d.shape[0]
    for c in range(dim):
        for e in range(dim):
            nn = d[c] * d[e] / r2
            blk[c, e] = k * nn + tangential * ((1.0 if c == e else 0.0) - nn)


@njit(cache=True)
def pair_terms_hessian(x_nc, i_p, j_p, off_pc, thr_p, k_p, mode, psd):
    """COO entries of the exact Hessian of one list of central terms.

    For an active term, with n = d/ℓ, the 2×2 block structure is
    K = φ'' n nᵀ + (φ'/ℓ)(I − n nᵀ) on (i,i) and (j,j), −K on (i,j), (j,i);
    inactive terms contribute nothing. Returns ``rows, cols, vals`` for a
    ``(dim N, dim N)`` matrix (degree of freedom ``dim * n + c``); duplicates
    are meant to be summed (``scipy.sparse.coo_matrix(...).tocsr()``).

    With ``psd=True`` negative geometric terms φ'/ℓ < 0 (compressed contacts)
    are dropped, which makes every block positive semidefinite: the
    preconditioner of the optimizer needs that, the exact Hessian does not.
    """
    dim = x_nc.shape[1]
    npair = i_p.shape[0]
    nblock = dim * dim
    rows = np.empty(4 * nblock * npair, np.int64)
    cols = np.empty(4 * nblock * npair, np.int64)
    vals = np.empty(4 * nblock * npair)
    m = 0
    d = np.empty(dim)
    blk = np.empty((dim, dim))
    for a in range(npair):
        i = i_p[a]
        j = j_p[a]
        thr = thr_p[a]
        r2 = _active_vector(x_nc, i, j, off_pc[a], thr, mode, d)
        if r2 <= 0.0:
            continue
        _stiffness_block(d, r2, thr, k_p[a], psd, blk)
        for c in range(dim):
            for e in range(dim):
                v = blk[c, e]
                rows[m] = dim * i + c
                cols[m] = dim * i + e
                vals[m] = v
                rows[m + 1] = dim * j + c
                cols[m + 1] = dim * j + e
                vals[m + 1] = v
                rows[m + 2] = dim * i + c
                cols[m + 2] = dim * j + e
                vals[m + 2] = -v
                rows[m + 3] = dim * j + c
                cols[m + 3] = dim * i + e
                vals[m + 3] = -v
                m += 4
    return rows[:m], cols[:m], vals[:m]


@njit(cache=True)
def pair_terms_hessian_blocks(x_nc, i_p, j_p, off_pc, thr_p, k_p, mode, psd, blocks_ndd):
    """Add the diagonal blocks ∂²φ/∂x_i∂x_i of one list of central terms to ``blocks_ndd``.

    The (i, i) and (j, j) blocks K of :func:`pair_terms_hessian` (same ``psd``
    rule), accumulated into ``blocks_ndd`` (N, dim, dim) in place: the
    block-Jacobi part of the Hessian, at the cost of one pass over the terms
    instead of the 4 dim² triplets per term of the full matrix.
    """
    dim = x_nc.shape[1]
    d = np.empty(dim)
    blk = np.empty((dim, dim))
    for a in range(i_p.shape[0]):
        i = i_p[a]
        j = j_p[a]
        thr = thr_p[a]
        r2 = _active_vector(x_nc, i, j, off_pc[a], thr, mode, d)
        if r2 <= 0.0:
            continue
        _stiffness_block(d, r2, thr, k_p[a], psd, blk)
        for c in range(dim):
            for e in range(dim):
                blocks_ndd[i, c, e] += blk[c, e]
                blocks_ndd[j, c, e] += blk[c, e]


@njit(cache=True)
def pair_terms_near_contact(x_nc, i_p, j_p, off_pc, thr_p, mode, reach):
    """The terms of a :data:`REPULSIVE` list in contact or within ``reach`` of it.

    A term is returned if 0 < ℓ < thr (1 + ``reach``), i.e. its relative gap
    ℓ/thr − 1 (negative: overlapping) is below ``reach``; lists of another mode
    return nothing (their one-sided branch is not a contact). Returns ``a`` (P,)
    the term indices, in list order, ``gap`` (P,) and ``d`` (P, dim) = x_j − x_i + off.
    """
    dim = x_nc.shape[1]
    n = i_p.shape[0] if mode == REPULSIVE else 0
    a_p = np.empty(n, np.int64)
    gap_p = np.empty(n)
    d_pc = np.empty((n, dim))
    m = 0
    for a in range(n):
        r2 = 0.0
        for c in range(dim):
            dc = x_nc[j_p[a], c] - x_nc[i_p[a], c] + off_pc[a, c]
            d_pc[m, c] = dc
            r2 += dc * dc
        lim = thr_p[a] * (1.0 + reach)
        if r2 > 0.0 and r2 < lim * lim:
            a_p[m] = a
            gap_p[m] = np.sqrt(r2) / thr_p[a] - 1.0
            m += 1
    return a_p[:m].copy(), gap_p[:m].copy(), d_pc[:m].copy()


@njit(cache=True)
def filter_ropes(x_nc, i_p, j_p, off_pc, thr_p, skin):
    """Indices of ropes that may turn taut before the next Verlet rebuild.

    Until a rebuild no particle moves more than ``skin / 2``, so a rope length
    grows by at most ``skin``; ropes shorter than ``thr - skin`` now stay slack.
    """
    dim = x_nc.shape[1]
    keep = np.empty(i_p.shape[0], np.int64)
    m = 0
    for a in range(i_p.shape[0]):
        r2 = 0.0
        for c in range(dim):
            dc = x_nc[j_p[a], c] - x_nc[i_p[a], c] + off_pc[a, c]
            r2 += dc * dc
        lim = thr_p[a] - skin
        if lim <= 0.0 or r2 > lim * lim:
            keep[m] = a
            m += 1
    return keep[:m].copy()


@njit(cache=True)
def select_ropes(x_nc, i_m, j_m, shift_mc, flags_nc, cell, thr_m, k_m, skin):
    """The rope list of one Verlet build: image offsets and :func:`filter_ropes` in one pass.

    Offsets are ``(shift − n_j + n_i) @ cell`` for the image flags ``flags_nc``
    (:mod:`asestiff.calculators.base`); ropes shorter than ``thr − skin`` are
    dropped, as by :func:`filter_ropes`. Returns contiguous
    ``(i, j, off, thr, k)`` of the kept ropes, in their order: bit for bit the
    arrays of the image-shift, offset, filter and gather steps done apart,
    without their five temporaries.
    """
    dim = x_nc.shape[1]
    m = i_m.shape[0]
    keep = np.empty(m, np.int64)
    off_mc = np.empty((m, dim))
    # Spelled out per dimension (loops over a runtime dim cost ~4x here); the sums
    # are those of the loops, in order from 0.0 (0.0 + x == x for r2 ≥ 0, and the
    # offsets are :func:`asestiff.kernels.neighbors._shift_offsets`' bit for bit).
    c00 = cell[0, 0]
    c01 = cell[0, 1]
    c10 = cell[1, 0]
    c11 = cell[1, 1]
    c02 = c12 = c20 = c21 = c22 = 0.0
    if dim == 3:
        c02 = cell[0, 2]
        c12 = cell[1, 2]
        c20 = cell[2, 0]
        c21 = cell[2, 1]
        c22 = cell[2, 2]
    n_keep = 0
    for a in range(m):
        i = i_m[a]
        j = j_m[a]
        s0 = float(shift_mc[a, 0] - flags_nc[j, 0] + flags_nc[i, 0])
        s1 = float(shift_mc[a, 1] - flags_nc[j, 1] + flags_nc[i, 1])
        if dim == 3:
            s2 = float(shift_mc[a, 2] - flags_nc[j, 2] + flags_nc[i, 2])
            o0 = 0.0 + s0 * c00 + s1 * c10 + s2 * c20
            o1 = 0.0 + s0 * c01 + s1 * c11 + s2 * c21
            o2 = 0.0 + s0 * c02 + s1 * c12 + s2 * c22
            off_mc[n_keep, 0] = o0
            off_mc[n_keep, 1] = o1
            off_mc[n_keep, 2] = o2
            d0 = x_nc[j, 0] - x_nc[i, 0] + o0
            d1 = x_nc[j, 1] - x_nc[i, 1] + o1
            d2 = x_nc[j, 2] - x_nc[i, 2] + o2
            r2 = d0 * d0 + d1 * d1 + d2 * d2
        else:
            o0 = 0.0 + s0 * c00 + s1 * c10
            o1 = 0.0 + s0 * c01 + s1 * c11
            off_mc[n_keep, 0] = o0
            off_mc[n_keep, 1] = o1
            d0 = x_nc[j, 0] - x_nc[i, 0] + o0
            d1 = x_nc[j, 1] - x_nc[i, 1] + o1
            r2 = d0 * d0 + d1 * d1
        lim = thr_m[a] - skin
        # Branch-free: about half the ropes are kept, in no order a predictor learns.
        keep[n_keep] = a
        n_keep += (lim <= 0.0) | (r2 > lim * lim)
    i_out = np.empty(n_keep, np.int64)
    j_out = np.empty(n_keep, np.int64)
    thr_out = np.empty(n_keep)
    k_out = np.empty(n_keep)
    for b in range(n_keep):
        a = keep[b]
        i_out[b] = i_m[a]
        j_out[b] = j_m[a]
        thr_out[b] = thr_m[a]
        k_out[b] = k_m[a]
    return i_out, j_out, off_mc[:n_keep].copy(), thr_out, k_out


@njit(cache=True)
def pair_terms_affine(x_nc, i_p, j_p, off_pc, thr_p, k_p, mode, axis, xi_nc):
    """Nonaffine force Ξ = ∂²H/∂x∂γ (added to ``xi_nc``) and the affine term ∂²H/∂γ².

    Simple shear γ of x along ``axis`` maps every term vector as
    ∂d/∂γ = G d with (G d)_x = d_axis (G² = 0, so d is linear in γ). With the
    term's Hessian K = ∂²φ/∂d∂d (see :func:`pair_terms_hessian`),
    Ξ_j += K G d, Ξ_i −= K G d, and ∂²H/∂γ² = Σ (G d)ᵀ K (G d).

    Returns
    -------
    born : float
        ∂²H/∂γ² at fixed (affinely moved) positions.
    """
    dim = x_nc.shape[1]
    born = 0.0
    d = np.empty(dim)
    for a in range(i_p.shape[0]):
        i = i_p[a]
        j = j_p[a]
        thr = thr_p[a]
        r2 = _active_vector(x_nc, i, j, off_pc[a], thr, mode, d)
        if r2 <= 0.0:
            continue
        ell = np.sqrt(r2)
        k = k_p[a]
        tangential = k * (ell - thr) / ell
        gd = d[axis]  # (G d) = gd e_x
        # K (G d) = gd K[:, 0]
        for c in range(dim):
            nn = d[c] * d[0] / r2
            kc0 = k * nn + tangential * ((1.0 if c == 0 else 0.0) - nn)
            xi_nc[j, c] += gd * kc0
            xi_nc[i, c] -= gd * kc0
            if c == 0:
                born += gd * gd * kc0
    return born
