"""Cell-list pair search in a periodic (possibly tilted) cell, and Verlet-list helpers.

Array-name suffixes (matscipy's legend): ``_n`` per particle, ``_p`` per pair,
``_c`` Cartesian component. Vectors point from i to j:
``d_pc = x_nc[j] - x_nc[i] + shift_p @ cell``.

All kernels are dimension-generic: ``dim = x_nc.shape[1]`` is 2 or 3.
"""

import numpy as np
from numba import njit

__all__ = ["pair_search", "centre_pairs", "max_displacement_sq", "shift_offsets"]


@njit(cache=True)
def pair_search(x_nc, cell, cutoff_n, skin):
    """All pairs closer than ``cutoff_n[i] + cutoff_n[j] + skin``, each once.

    Parameters
    ----------
    x_nc : (N, dim) float
        Positions, not necessarily inside the cell.
    cell : (dim, dim) float
        Lattice vectors as rows; should be reduced (see
        :func:`asestiff.cell.reduced_cell`) so that the search scans few bins.
    cutoff_n : (N,) float
        Per-particle interaction radius (the particle radius for contacts).
    skin : float
        Verlet skin added to every pair cutoff.

    Returns
    -------
    i_p, j_p : (P,) int64
    shift_pc : (P, dim) int64
        Lattice shifts such that ``x[j] - x[i] + shift @ cell`` is the pair
        vector; valid for the unwrapped input positions.
    """
    n, dim = x_nc.shape
    inv = np.linalg.inv(cell)
    rmax = 0.0
    for i in range(n):
        if cutoff_n[i] > rmax:
            rmax = cutoff_n[i]
    rc = 2.0 * rmax + skin
    # Perpendicular widths of the cell: V / |face area| = 1 / |row k of inv.T|.
    nb = np.empty(dim, np.int64)
    reach = np.empty(dim, np.int64)
    width_k = np.empty(dim)
    bins_total = 1.0
    for k in range(dim):
        norm = 0.0
        for c in range(dim):
            norm += inv[c, k] * inv[c, k]
        width = 1.0 / np.sqrt(norm)
        width_k[k] = width
        nbk = int(width / rc)
        if nbk < 1:
            nbk = 1
        if nbk > 1024:
            nbk = 1024
        nb[k] = nbk
        bins_total *= nbk
    # Never more bins than ~2 per particle: a dilute system (box >> cutoff) would
    # otherwise allocate up to 1024^dim bins (GBs in 3D) to hold a few particles.
    bins_max = 2.0 * n + 1.0
    if bins_total > bins_max:
        scale = (bins_max / bins_total) ** (1.0 / dim)
        for k in range(dim):
            nbk = int(nb[k] * scale)
            nb[k] = nbk if nbk > 1 else 1
    for k in range(dim):
        # Bins to scan on each side so that the whole cutoff sphere is covered.
        reach[k] = int(np.ceil(rc / (width_k[k] / nb[k])))
    # Wrapped fractional coordinates and the image each particle came from.
    s_nc = x_nc @ inv
    img_nc = np.empty((n, dim), np.int64)
    w_nc = np.empty((n, dim))
    bin_n = np.empty(n, np.int64)
    for i in range(n):
        b = 0
        for k in range(dim):
            f = np.floor(s_nc[i, k])
            img_nc[i, k] = int(f)
            s = s_nc[i, k] - f
            bk = int(s * nb[k])
            if bk >= nb[k]:
                bk = nb[k] - 1
            b = b * nb[k] + bk
            s_nc[i, k] = s
        bin_n[i] = b
    for i in range(n):
        for c in range(dim):
            acc = 0.0
            for k in range(dim):
                acc += s_nc[i, k] * cell[k, c]
            w_nc[i, c] = acc
    nbins = 1
    for k in range(dim):
        nbins *= nb[k]
    # Linked cells as counting-sorted arrays.
    count = np.zeros(nbins + 1, np.int64)
    for i in range(n):
        count[bin_n[i] + 1] += 1
    for b in range(nbins):
        count[b + 1] += count[b]
    order = np.empty(n, np.int64)
    fill = count[:-1].copy()
    for i in range(n):
        order[fill[bin_n[i]]] = i
        fill[bin_n[i]] += 1

    cap = 16 * n + 16
    i_p = np.empty(cap, np.int64)
    j_p = np.empty(cap, np.int64)
    shift_pc = np.empty((cap, dim), np.int64)
    npairs = 0
    bidx = np.empty(dim, np.int64)
    off = np.empty(dim, np.int64)
    nshift = np.empty(dim, np.int64)
    dvec = np.empty(dim)
    span = np.empty(dim, np.int64)
    total = 1
    for k in range(dim):
        span[k] = 2 * reach[k] + 1
        total *= span[k]
    # Neighbour bins and their lattice shifts, tabulated once per bin: the
    # integer divisions of the bin arithmetic then leave the particle loop.
    table_bin = np.empty((nbins, total), np.int64)
    table_shift = np.empty((nbins, total, dim), np.int64)
    for b0 in range(nbins):
        b = b0
        for k in range(dim - 1, -1, -1):
            bidx[k] = b % nb[k]
            b //= nb[k]
        for t in range(total):
            tt = t
            for k in range(dim - 1, -1, -1):
                off[k] = tt % span[k] - reach[k]
                tt //= span[k]
            nbin = 0
            for k in range(dim):
                bb = bidx[k] + off[k]
                q = bb // nb[k]  # floor division: negative bins map to shift -1
                table_shift[b0, t, k] = q
                nbin = nbin * nb[k] + (bb - q * nb[k])
            table_bin[b0, t] = nbin
    for i in range(n):
        b = bin_n[i]
        for t in range(total):
            nbin = table_bin[b, t]
            for k in range(dim):
                nshift[k] = table_shift[b, t, k]
            for jj in range(count[nbin], count[nbin + 1]):
                j = order[jj]
                if j < i:
                    continue
                if j == i:
                    # A particle meets its own images only for a positive shift,
                    # so each self-image pair is counted once.
                    positive = False
                    zero = True
                    for k in range(dim):
                        if zero and nshift[k] != 0:
                            zero = False
                            positive = nshift[k] > 0
                    if not positive:
                        continue
                r2 = 0.0
                for c in range(dim):
                    acc = w_nc[j, c] - w_nc[i, c]
                    for k in range(dim):
                        acc += nshift[k] * cell[k, c]
                    dvec[c] = acc
                    r2 += acc * acc
                rcut = cutoff_n[i] + cutoff_n[j] + skin
                if r2 < rcut * rcut:
                    if npairs == cap:
                        cap *= 2
                        i_p = _grow1(i_p, cap)
                        j_p = _grow1(j_p, cap)
                        shift_pc = _grow2(shift_pc, cap)
                    i_p[npairs] = i
                    j_p[npairs] = j
                    # Back to unwrapped positions: w = x - img @ cell.
                    for k in range(dim):
                        shift_pc[npairs, k] = nshift[k] - img_nc[j, k] + img_nc[i, k]
                    npairs += 1
    return i_p[:npairs].copy(), j_p[:npairs].copy(), shift_pc[:npairs].copy()


@njit(cache=True)
def _grow1(a, cap):
    out = np.empty(cap, a.dtype)
    out[: a.shape[0]] = a
    return out


@njit(cache=True)
def _grow2(a, cap):
    out = np.empty((cap, a.shape[1]), a.dtype)
    out[: a.shape[0]] = a
    return out


@njit(cache=True)
def max_displacement_sq(x_nc, x0_nc):
    """Largest squared displacement ``max_n |x_n - x0_n|²``."""
    n, dim = x_nc.shape
    best = 0.0
    for i in range(n):
        r2 = 0.0
        for c in range(dim):
            d = x_nc[i, c] - x0_nc[i, c]
            r2 += d * d
        if r2 > best:
            best = r2
    return best


@njit(cache=True)
def shift_offsets(shift_pc, cell):
    """Cartesian offsets ``shift_pc @ cell`` for integer shifts, shape (P, dim)."""
    p, dim = shift_pc.shape
    out = np.zeros((p, dim))
    for a in range(p):
        for c in range(dim):
            acc = 0.0
            for k in range(dim):
                acc += shift_pc[a, k] * cell[k, c]
            out[a, c] = acc
    return out


@njit(cache=True)
def centre_pairs(x_nc, centres_k, radii_k, body_n, cell, skin, all_images):
    """Pairs of an inclusion centre with every other atom that it may repel.

    Inclusions are few (tens) and large, network nodes many and point-like,
    so a cell list sized for the inclusions would scan every node anyway:
    this loops over (centre, atom) pairs directly, O(K N).

    Parameters
    ----------
    x_nc : (N, dim) float
        Positions (unwrapped is fine).
    centres_k : (K,) int64
        Atom index of the centre of inclusion k.
    radii_k : (K,) float
        Inclusion radii.
    body_n : (N,) int64
        −1 for a free node, k for the centre and anchors of inclusion k.
    cell : (dim, dim) float
        Lattice vectors as rows (reduced).
    skin : float
    all_images : bool
        Also test the images next to the nearest one (needed when a cutoff
        exceeds half the narrowest width of the cell).

    Returns
    -------
    i_p, j_p : (P,) int64
        Centre atom and partner.
    shift_pc : (P, dim) int64
        Shifts for the unwrapped positions: d = x_j − x_i + shift @ cell.
    thr_p : (P,) float
        Contact distance: r_m + r_n for two centres, r_m for a centre and any
        other atom (H_R,a and H_R,b of the paper). A centre never repels the
        anchors of its own inclusion.
    """
    n, dim = x_nc.shape
    nk = centres_k.shape[0]
    inv = np.linalg.inv(cell)
    s_nc = x_nc @ inv
    cap = 64 * nk + 16
    i_p = np.empty(cap, np.int64)
    j_p = np.empty(cap, np.int64)
    shift_pc = np.empty((cap, dim), np.int64)
    thr_p = np.empty(cap)
    npairs = 0
    base = np.empty(dim, np.int64)
    shift = np.empty(dim, np.int64)
    span = 3 if all_images else 1
    total = span ** dim
    for k in range(nk):
        i = centres_k[k]
        for j in range(n):
            if j == i:
                continue
            bj = body_n[j]
            if bj == k:
                continue
            thr = radii_k[k]
            if bj >= 0 and centres_k[bj] == j:
                if bj < k:
                    continue  # centre pairs once
                thr += radii_k[bj]
            rc = thr + skin
            for c in range(dim):
                base[c] = -int(np.floor(s_nc[j, c] - s_nc[i, c] + 0.5))
            for t in range(total):
                tt = t
                for c in range(dim):
                    shift[c] = base[c] + (tt % span) - (span // 2)
                    tt //= span
                r2 = 0.0
                for c in range(dim):
                    acc = 0.0
                    for e in range(dim):
                        acc += (s_nc[j, e] - s_nc[i, e] + shift[e]) * cell[e, c]
                    r2 += acc * acc
                if r2 < rc * rc:
                    if npairs == cap:
                        cap *= 2
                        i_p = _grow1(i_p, cap)
                        j_p = _grow1(j_p, cap)
                        shift_pc = _grow2(shift_pc, cap)
                        thr_new = np.empty(cap)
                        thr_new[:npairs] = thr_p[:npairs]
                        thr_p = thr_new
                    i_p[npairs] = i
                    j_p[npairs] = j
                    for c in range(dim):
                        shift_pc[npairs, c] = shift[c]
                    thr_p[npairs] = thr
                    npairs += 1
    return i_p[:npairs].copy(), j_p[:npairs].copy(), shift_pc[:npairs].copy(), thr_p[:npairs].copy()
