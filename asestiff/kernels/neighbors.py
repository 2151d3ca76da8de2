"""Cell-list pair search in a periodic (possibly tilted) cell, and Verlet-list helpers.

Array-name suffixes (matscipy's legend): ``_n`` per particle, ``_p`` per pair,
``_c`` Cartesian component. Vectors point from i to j:
``d_pc = x_nc[j] - x_nc[i] + shift_p @ cell``.

All kernels are dimension-generic: ``dim = x_nc.shape[1]`` is 2 or 3.

The public functions validate their arguments (shapes, dtypes, finiteness,
index ranges, a searchable cell) and raise ``ValueError`` before the numba
kernel (the same name with a leading underscore) runs: a kernel indexes
without bounds checks, so a wrong shape would read or write out of bounds.
"""

import numpy as np
from numba import njit

__all__ = ["pair_search", "centre_pairs", "max_displacement_sq", "shift_offsets",
           "bin_layout", "check_cell", "check_fractional_range", "MAX_SCAN", "MAX_TABLE"]

#: Most bins (periodic images included) that the search scans around one bin,
#: ∏ (2 reach_k + 1). A cell narrower than the cutoff needs ~ (cutoff / width)
#: images per axis, each a genuine pair (a particle meets its own images); past
#: this bound (in 3D a width below ~1/7 of the cutoff) the cell cannot be
#: searched in reasonable memory and time and :func:`bin_layout` raises.
MAX_SCAN = 4096
#: Most entries of the neighbour-bin table (bins × scanned bins): 2^22 entries are
#: 32 MiB of bin indices and 96 MiB of shifts in 3D. Bins are coarsened until the
#: table fits (coarser bins also scan fewer bins), so this bounds memory, not
#: which cells can be searched.
MAX_TABLE = 1 << 22
#: Fractional coordinates beyond 2^52 lose their position inside the cell
#: (ulp ≥ 1) and overflow the int64 image counters long before 2^63.
_MAX_FRACTIONAL = 2.0**52


def _float_array(value, name, ndim):
    """Contiguous finite float64 copy-if-needed of a real array with ``ndim`` axes."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiu" or arr.ndim != ndim:
        raise ValueError(f"{name} must be a real array with {ndim} axes, got dtype "
                         f"{arr.dtype} and shape {arr.shape}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def check_cell(cell):
    """``ValueError`` for a singular or nearly singular (dim, dim) cell (the search's test)."""
    volume = abs(float(np.linalg.det(cell)))
    scale = float(np.prod(np.linalg.norm(cell, axis=1)))
    if not volume > 1e-14 * scale:
        raise ValueError(f"cell is singular or nearly so (|det| = {volume:.3g}, product of "
                         f"the row lengths {scale:.3g}): {cell.tolist()}")


def _check_positions_and_cell(x_nc, cell):
    """Validated contiguous ``x_nc`` (N, dim), ``cell`` (dim, dim) and its inverse."""
    x_nc = _float_array(x_nc, "x_nc", 2)
    n, dim = x_nc.shape
    if dim not in (2, 3):
        raise ValueError(f"x_nc must have shape (N, 2) or (N, 3), got {x_nc.shape}")
    cell = _float_array(cell, "cell", 2)
    if cell.shape != (dim, dim):
        raise ValueError(f"cell must have shape ({dim}, {dim}) for (N, {dim}) positions, "
                         f"got {cell.shape}")
    check_cell(cell)
    inv = np.linalg.inv(cell)
    if n and np.max(np.abs(x_nc @ inv)) >= _MAX_FRACTIONAL:
        raise ValueError("x_nc: positions more than 2^52 cells away from the origin lose "
                         "their place inside the cell")
    return x_nc, cell, inv


def bin_layout(cell, rc, n):
    """Bins per axis and bins scanned per side for a cell-list search, both (dim,) int64.

    Parameters
    ----------
    cell : (dim, dim) float
        Lattice vectors as rows (non-singular).
    rc : float
        Largest pair cutoff (> 0).
    n : int
        Number of particles (at most ~2 bins per particle).

    Raises ``ValueError`` (naming ``cell``) when covering the cutoff sphere would
    scan more than :data:`MAX_SCAN` bins, i.e. when a perpendicular width of the
    cell is far below the cutoff. Cost: O(dim²) and a few coarsening passes
    (each halves a bin count), independent of the cell's shape.
    """
    cell = np.asarray(cell, dtype=float)
    dim = cell.shape[0]
    inv = np.linalg.inv(cell)
    # Perpendicular widths: V / |face area| = 1 / |column k of inv|.
    width = 1.0 / np.linalg.norm(inv, axis=0)
    # Whatever the bins, the search must reach rc / width_k cells along axis k.
    need = np.ceil(rc / width)
    scan = float(np.prod(2.0 * need + 1.0))
    if not scan <= MAX_SCAN:
        raise ValueError(
            f"cell: perpendicular widths {np.array2string(width, precision=4)} are too small "
            f"for the pair cutoff {rc:.4g} (a search would scan {scan:.3g} periodic images per "
            f"particle, more than {MAX_SCAN}); the cell is too thin or nearly singular for "
            "this interaction range")
    nb = np.clip(np.floor(np.minimum(width / rc, 1024.0)), 1, 1024).astype(np.int64)
    # Never more bins than ~2 per particle: a dilute system (box >> cutoff) would
    # otherwise allocate up to 1024^dim bins (GBs in 3D) to hold a few particles.
    bins_max = 2.0 * n + 1.0
    total_bins = float(np.prod(nb.astype(float)))
    if total_bins > bins_max:
        scale = (bins_max / total_bins) ** (1.0 / dim)
        nb = np.maximum((nb * scale).astype(np.int64), 1)

    def reach_of(nb):
        # Bins to scan on each side so that the whole cutoff sphere is covered.
        return np.ceil(rc / (width / nb)).astype(np.int64)

    reach = reach_of(nb)
    while float(np.prod(nb.astype(float))) * float(np.prod(2.0 * reach + 1.0)) > MAX_TABLE:
        k = int(np.argmax(nb))  # nb = 1 everywhere leaves a table of at most MAX_SCAN
        nb[k] = max(nb[k] // 2, 1)
        reach = reach_of(nb)
    return nb, reach


def pair_search(x_nc, cell, cutoff_n, skin):
    """All pairs closer than ``cutoff_n[i] + cutoff_n[j] + skin``, each once.

    Parameters
    ----------
    x_nc : (N, dim) float64
        Positions, not necessarily inside the cell (finite, within 2^52 cells
        of the origin).
    cell : (dim, dim) float64
        Lattice vectors as rows; should be reduced (see
        :func:`asestiff.cell.reduced_cell`) so that the search scans few bins.
    cutoff_n : (N,) float
        Per-particle interaction radius (≥ 0; the particle radius for contacts).
    skin : float
        Verlet skin added to every pair cutoff (≥ 0).

    Returns
    -------
    i_p, j_p : (P,) int64
    shift_pc : (P, dim) int64
        Lattice shifts such that ``x[j] - x[i] + shift @ cell`` is the pair
        vector; valid for the unwrapped input positions. A particle's pairs
        with its own images (i == j, nonzero shift) are included once each.

    Raises
    ------
    ValueError
        Arrays of the wrong shape, type or with non-finite entries, a
        singular cell, or a cell too thin for the cutoff (:func:`bin_layout`),
        before any kernel runs.
    """
    x_nc, cell, _ = _check_positions_and_cell(x_nc, cell)
    n, dim = x_nc.shape
    cutoff_n = np.ascontiguousarray(cutoff_n, dtype=float)
    if cutoff_n.shape != (n,):
        raise ValueError(f"cutoff_n must have shape ({n},), got {cutoff_n.shape}")
    if not np.all(np.isfinite(cutoff_n)) or np.any(cutoff_n < 0):
        raise ValueError("cutoff_n must be finite and >= 0")
    skin = float(skin)
    if not (np.isfinite(skin) and skin >= 0):
        raise ValueError(f"skin must be finite and >= 0, got {skin}")
    rc = 2.0 * float(cutoff_n.max(initial=0.0)) + skin
    if n == 0 or rc <= 0.0:  # pairs need r < rc: none
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, dim), np.int64)
    nb, reach = bin_layout(cell, rc, n)
    return _pair_search(x_nc, cell, cutoff_n, skin, nb, reach)


@njit(cache=True)
def _pair_search(x_nc, cell, cutoff_n, skin, nb, reach):
    """The cell-list kernel of :func:`pair_search` (bins ``nb``, scan ``reach`` per side).

    Pairs come ordered by i, then by scanned bin offset, then by j's place
    in its bin: the order of asestiff ≤ 0.3's search, kept because network
    builders draw from contact lists by index (same seed, same network).
    The search itself runs bin by bin (each pair met once, from its first
    particle in bin order) and a counting sort restores the order.
    """
    table_bin, table_shift = _bin_table(nb, reach)
    return _pair_search_table(x_nc, cell, cutoff_n, skin, nb, reach, table_bin, table_shift)


@njit(cache=True)
def _pair_search_table(x_nc, cell, cutoff_n, skin, nb, reach, table_bin, table_shift):
    """:func:`_pair_search` with the neighbour-bin table of :func:`_bin_table(nb, reach)` given.

    The table depends on the bin layout only, so a caller that searches one
    cell many times (the Verlet list) builds it once.
    """
    n, dim = x_nc.shape
    order, count, bin_n, w_nc, img_nc = _bin_particles(x_nc, cell, nb)
    # The fill kernel never reallocates (a buffer swap inside its loop costs numba
    # 3x the search); it counts past a full buffer, and one refill sizes it exactly.
    cap = 8 * n + 16
    while True:
        owner_p = np.empty(cap, np.int64)
        other_p = np.empty(cap, np.int64)
        key_p = np.empty(cap, np.int64)
        shift_pc = np.empty((cap, dim), np.int64)
        npairs = _fill_pairs(w_nc, img_nc, order, count, table_bin, table_shift, cell,
                             cutoff_n, skin, nb[dim - 1], 2 * reach[dim - 1] + 1,
                             owner_p, other_p, key_p, shift_pc)
        if npairs <= cap:
            return _order_pairs(owner_p, other_p, key_p, shift_pc, npairs, n)
        cap = npairs


@njit(cache=True)
def _bin_particles(x_nc, cell, nb):
    """Bins of the wrapped positions, counting-sorted.

    Returns ``order`` (particles by bin, stable), ``count`` (bin b holds
    ``order[count[b]:count[b + 1]]``), ``bin_n``, the wrapped Cartesian
    positions ``w_nc`` and the image ``img_nc`` each came from
    (x = w + img @ cell).
    """
    n, dim = x_nc.shape
    inv = np.linalg.inv(cell)
    img_nc = np.empty((n, dim), np.int64)
    w_nc = np.empty((n, dim))
    bin_n = np.empty(n, np.int64)
    if dim == 3:
        _bin_3d(x_nc, inv, cell, nb, img_nc, w_nc, bin_n)
    else:
        _bin_any(x_nc, inv, cell, nb, img_nc, w_nc, bin_n)
    nbins = 1
    for k in range(dim):
        nbins *= nb[k]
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
    return order, count, bin_n, w_nc, img_nc


@njit(cache=True)
def _bin_3d(x_nc, inv, cell, nb, img_nc, w_nc, bin_n):
    """:func:`_bin_any` for 3D, spelled out (the loops over a runtime dim cost ~3x);
    the same sums in the same order from 0.0, so the same bits."""
    n = x_nc.shape[0]
    nb0, nb1, nb2 = nb[0], nb[1], nb[2]
    for i in range(n):
        x0, x1, x2 = x_nc[i, 0], x_nc[i, 1], x_nc[i, 2]
        f0 = 0.0 + x0 * inv[0, 0] + x1 * inv[1, 0] + x2 * inv[2, 0]
        f1 = 0.0 + x0 * inv[0, 1] + x1 * inv[1, 1] + x2 * inv[2, 1]
        f2 = 0.0 + x0 * inv[0, 2] + x1 * inv[1, 2] + x2 * inv[2, 2]
        g0, g1, g2 = np.floor(f0), np.floor(f1), np.floor(f2)
        img_nc[i, 0] = int(g0)
        img_nc[i, 1] = int(g1)
        img_nc[i, 2] = int(g2)
        s0, s1, s2 = f0 - g0, f1 - g1, f2 - g2
        b0 = min(int(s0 * nb0), nb0 - 1)
        b1 = min(int(s1 * nb1), nb1 - 1)
        b2 = min(int(s2 * nb2), nb2 - 1)
        bin_n[i] = (b0 * nb1 + b1) * nb2 + b2
        w_nc[i, 0] = 0.0 + s0 * cell[0, 0] + s1 * cell[1, 0] + s2 * cell[2, 0]
        w_nc[i, 1] = 0.0 + s0 * cell[0, 1] + s1 * cell[1, 1] + s2 * cell[2, 1]
        w_nc[i, 2] = 0.0 + s0 * cell[0, 2] + s1 * cell[1, 2] + s2 * cell[2, 2]


@njit(cache=True)
def _bin_any(x_nc, inv, cell, nb, img_nc, w_nc, bin_n):
    """Image, wrapped position and bin of every particle (into the last three arrays)."""
    n, dim = x_nc.shape
    s = np.empty(dim)
    for i in range(n):
        b = 0
        for k in range(dim):
            acc = 0.0
            for c in range(dim):
                acc += x_nc[i, c] * inv[c, k]
            f = np.floor(acc)
            img_nc[i, k] = int(f)
            s[k] = acc - f
            bk = int(s[k] * nb[k])
            if bk >= nb[k]:
                bk = nb[k] - 1
            b = b * nb[k] + bk
        bin_n[i] = b
        for c in range(dim):
            acc = 0.0
            for k in range(dim):
                acc += s[k] * cell[k, c]
            w_nc[i, c] = acc


@njit(cache=True)
def _bin_table(nb, reach):
    """Neighbour bins and their lattice shifts: ``table_bin[b, t]``, ``table_shift[b, t]``.

    t runs over the (2 reach_k + 1) offsets per axis, last axis fastest.
    Built from per-axis tables with odometer counters: no integer division
    per entry (the divisions cost as much as the search).
    """
    dim = nb.shape[0]
    span = np.empty(dim, np.int64)
    total = 1
    nbins = 1
    smax = 1
    nmax = 1
    for k in range(dim):
        span[k] = 2 * reach[k] + 1
        total *= span[k]
        nbins *= nb[k]
        smax = max(smax, span[k])
        nmax = max(nmax, nb[k])
    # Axis k: coordinate bk scanned at offset o -> wrapped coordinate and shift
    # (floor division: negative coordinates map to shift -1).
    axis_bin = np.empty((dim, nmax, smax), np.int64)
    axis_shift = np.empty((dim, nmax, smax), np.int64)
    for k in range(dim):
        for bk in range(nb[k]):
            for o in range(span[k]):
                bb = bk + o - reach[k]
                q = bb // nb[k]
                axis_shift[k, bk, o] = q
                axis_bin[k, bk, o] = bb - q * nb[k]
    stride = np.empty(dim, np.int64)
    st = 1
    for k in range(dim - 1, -1, -1):
        stride[k] = st
        st *= nb[k]
    table_bin = np.empty((nbins, total), np.int64)
    table_shift = np.empty((nbins, total, dim), np.int64)
    bidx = np.zeros(dim, np.int64)
    off = np.zeros(dim, np.int64)
    for b0 in range(nbins):
        if b0 > 0:
            _odometer(bidx, nb)
        off[:] = 0
        for t in range(total):
            if t > 0:
                _odometer(off, span)
            nbin = 0
            for k in range(dim):
                table_shift[b0, t, k] = axis_shift[k, bidx[k], off[k]]
                nbin += axis_bin[k, bidx[k], off[k]] * stride[k]
            table_bin[b0, t] = nbin
    return table_bin, table_shift


@njit(cache=True)
def _odometer(digits, base):
    """Advance mixed-radix ``digits`` by one, last digit fastest."""
    k = digits.shape[0] - 1
    digits[k] += 1
    while k > 0 and digits[k] == base[k]:
        digits[k] = 0
        k -= 1
        digits[k] += 1


@njit(cache=True)
def _fill_pairs(w_nc, img_nc, order, count, table_bin, table_shift, cell, cutoff_n, skin,
                nb_last, span_last, owner_p, other_p, key_p, shift_pc):
    """Pairs into the buffers while they fit; returns how many there are.

    Each pair is met once, from the particle earlier in bin order (sorted
    index a < c, or a == c for a particle's own images), and stored for its
    owner, the smaller particle index (as the pair vector's origin), with
    ``key_p`` = (owner's scan offset) × N + (other's sorted index): the
    order the owner's own scan would have met it in (:func:`_order_pairs`).

    ``nb_last`` bins along the last axis, ``span_last`` scanned offsets along
    it (2 reach + 1, the fastest index of the table's offsets). Away from
    that axis's periodic boundary the ``span_last`` bins of one row of
    offsets are consecutive, in sorted order too, under one shift: they are
    scanned as one range of particles (a third of the bin pairs in 3D; the
    same pairs, distances and keys as bin by bin).
    """
    n, dim = w_nc.shape
    cap = owner_p.shape[0]
    nbins, total = table_bin.shape
    # Wrapped positions in bin order, one array per axis (the scans read them in
    # sequence; per-axis arrays make the inner loop ~20 % faster than rows), and
    # the cutoffs likewise. In 2D the third axis is zero and adds exact zeros.
    wx = np.empty(n)
    wy = np.empty(n)
    wz = np.zeros(n)
    cs_n = np.empty(n)
    for a in range(n):
        o = order[a]
        wx[a] = w_nc[o, 0]
        wy[a] = w_nc[o, 1]
        if dim == 3:
            wz[a] = w_nc[o, 2]
        cs_n[a] = cutoff_n[o]
    bin_a = np.empty(n, np.int64)  # the bin of each particle in sorted order
    for b in range(nbins):
        for a in range(count[b], count[b + 1]):
            bin_a[a] = b
    reach_last = span_last // 2
    npairs = 0
    toff = np.empty(dim)
    # Range by range (a row of bins, or one bin; the shift and Cartesian offset once
    # per range, not per particle); the distances are computed as (w_j − w_i) +
    # offset, as the search always has, so borderline pairs stay as they were.
    for b0 in range(nbins):
        first, last = count[b0], count[b0 + 1]
        if first == last:
            continue
        # Rows only away from the last axis's boundary (none if nb_last < span_last).
        bl = b0 % nb_last
        width = span_last if reach_last <= bl < nb_last - reach_last else 1
        for tr in range(0, total, width):
            # Offsets tr .. tr + width - 1: bins nbin .. nbin + width - 1, one shift.
            nbin = table_bin[b0, tr]
            lo, hi = count[nbin], count[nbin + width]
            if hi <= first or lo == hi:
                continue
            positive = False
            zero = True
            for k in range(dim):
                if zero and table_shift[b0, tr, k] != 0:
                    zero = False
                    positive = table_shift[b0, tr, k] > 0
            t0 = t1 = t2 = 0.0  # a zero shift's offset, 0.0 + (±0.0) = +0.0: most bin pairs
            if not zero:
                for c in range(dim):
                    acc = 0.0
                    for k in range(dim):
                        acc += table_shift[b0, tr, k] * cell[k, c]
                    toff[c] = acc
                t0 = toff[0]
                t1 = toff[1]
                if dim == 3:
                    t2 = toff[2]
            for a in range(first, last):
                start = max(lo, a)
                if start == a and not positive:
                    # A particle meets its own images only for a positive shift,
                    # so each self-image pair is counted once.
                    start = a + 1
                if start >= hi:
                    continue
                xa0 = wx[a]
                xa1 = wy[a]
                xa2 = wz[a]
                ri = cs_n[a] + skin
                for cc in range(start, hi):
                    # Spelled out (a loop over c costs as much as the test), and three
                    # terms in 2D too: there d2 = 0 and r2 gains an exact + 0.0.
                    d0 = wx[cc] - xa0 + t0
                    d1 = wy[cc] - xa1 + t1
                    d2 = wz[cc] - xa2 + t2
                    r2 = d0 * d0 + d1 * d1 + d2 * d2
                    rcut = ri + cs_n[cc]
                    if r2 < rcut * rcut:
                        if npairs < cap:
                            t = tr + bin_a[cc] - nbin  # the scan offset of cc's bin
                            # Back to unwrapped positions: w = x - img @ cell.
                            i = order[a]
                            j = order[cc]
                            if i <= j:
                                owner_p[npairs] = i
                                other_p[npairs] = j
                                key_p[npairs] = t * n + cc
                                for k in range(dim):
                                    shift_pc[npairs, k] = table_shift[b0, t, k] - img_nc[j, k] + img_nc[i, k]
                            else:  # seen from j: the mirrored offset, shift negated
                                owner_p[npairs] = j
                                other_p[npairs] = i
                                key_p[npairs] = (total - 1 - t) * n + a
                                for k in range(dim):
                                    shift_pc[npairs, k] = -table_shift[b0, t, k] - img_nc[i, k] + img_nc[j, k]
                        npairs += 1
    return npairs


@njit(cache=True)
def _order_pairs(owner_p, other_p, key_p, shift_pc, npairs, n):
    """The first ``npairs`` pairs sorted by owner, then key (counting sort, then insertion)."""
    dim = shift_pc.shape[1]
    start = np.zeros(n + 1, np.int64)
    for p in range(npairs):
        start[owner_p[p] + 1] += 1
    for i in range(n):
        start[i + 1] += start[i]
    fill = start[:-1].copy()
    i_p = np.empty(npairs, np.int64)
    j_p = np.empty(npairs, np.int64)
    key = np.empty(npairs, np.int64)
    out_pc = np.empty((npairs, dim), np.int64)
    for p in range(npairs):
        q = fill[owner_p[p]]
        fill[owner_p[p]] += 1
        i_p[q] = owner_p[p]
        j_p[q] = other_p[p]
        key[q] = key_p[p]
        for k in range(dim):
            out_pc[q, k] = shift_pc[p, k]
    sq = np.empty(dim, np.int64)
    for i in range(n):  # a few pairs per particle: insertion sort
        for q in range(start[i] + 1, start[i + 1]):
            kq = key[q]
            jq = j_p[q]
            r = q - 1
            while r >= start[i] and key[r] > kq:
                r -= 1
            if r + 1 < q:
                for k in range(dim):
                    sq[k] = out_pc[q, k]
                for u in range(q, r + 1, -1):
                    key[u] = key[u - 1]
                    j_p[u] = j_p[u - 1]
                    for k in range(dim):
                        out_pc[u, k] = out_pc[u - 1, k]
                key[r + 1] = kq
                j_p[r + 1] = jq
                for k in range(dim):
                    out_pc[r + 1, k] = sq[k]
    return i_p, j_p, out_pc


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


def max_displacement_sq(x_nc, x0_nc):
    """Largest squared displacement ``max_n |x_n - x0_n|²`` of two (N, dim) float64 arrays.

    NaN anywhere gives NaN (so that a Verlet check ``<= bound`` fails).
    """
    if not (isinstance(x_nc, np.ndarray) and isinstance(x0_nc, np.ndarray)
            and x_nc.dtype == np.float64 and x0_nc.dtype == np.float64
            and x_nc.ndim == 2 and x_nc.shape == x0_nc.shape):
        raise ValueError("x_nc and x0_nc must be float64 arrays of one shape (N, dim), got "
                         f"{getattr(x_nc, 'shape', None)} and {getattr(x0_nc, 'shape', None)}")
    return _max_displacement_sq(np.ascontiguousarray(x_nc), np.ascontiguousarray(x0_nc))


@njit(cache=True)
def _max_displacement_sq(x_nc, x0_nc):
    n, dim = x_nc.shape
    best = 0.0
    for i in range(n):
        r2 = 0.0
        for c in range(dim):
            d = x_nc[i, c] - x0_nc[i, c]
            r2 += d * d
        if not r2 <= best:  # also NaN
            best = r2
            if np.isnan(r2):
                return r2
    return best


def shift_offsets(shift_pc, cell):
    """Cartesian offsets ``shift_pc @ cell`` for integer shifts (P, dim) and a (dim, dim) cell."""
    shift_pc = np.asarray(shift_pc)
    cell = np.asarray(cell)
    if (shift_pc.ndim != 2 or shift_pc.dtype.kind not in "iu" or cell.ndim != 2
            or cell.shape != (shift_pc.shape[1], shift_pc.shape[1]) or cell.dtype.kind not in "fiu"):
        raise ValueError(f"shift_pc must be integers of shape (P, dim) and cell real of shape "
                         f"(dim, dim), got {shift_pc.dtype} {shift_pc.shape} and {cell.dtype} "
                         f"{cell.shape}")
    return _shift_offsets(np.ascontiguousarray(shift_pc, dtype=np.int64),
                          np.ascontiguousarray(cell, dtype=np.float64))


@njit(cache=True)
def _shift_offsets(shift_pc, cell):
    """``shift_pc @ cell`` for (P, dim) integer shifts, each entry summed over k in order
    from 0.0: the one summation every offset here uses (the Verlet build's pair and
    rope offsets agree with it bit for bit).

    Written out per dimension: a helper call per row (or a row slice) cost numba
    ~15x this loop, in reference counting of the arrays passed.
    """
    p, dim = shift_pc.shape
    out = np.empty((p, dim))
    if dim == 3:
        c00, c01, c02 = cell[0, 0], cell[0, 1], cell[0, 2]
        c10, c11, c12 = cell[1, 0], cell[1, 1], cell[1, 2]
        c20, c21, c22 = cell[2, 0], cell[2, 1], cell[2, 2]
        for a in range(p):
            s0 = float(shift_pc[a, 0])
            s1 = float(shift_pc[a, 1])
            s2 = float(shift_pc[a, 2])
            out[a, 0] = 0.0 + s0 * c00 + s1 * c10 + s2 * c20
            out[a, 1] = 0.0 + s0 * c01 + s1 * c11 + s2 * c21
            out[a, 2] = 0.0 + s0 * c02 + s1 * c12 + s2 * c22
    elif dim == 2:
        c00, c01 = cell[0, 0], cell[0, 1]
        c10, c11 = cell[1, 0], cell[1, 1]
        for a in range(p):
            s0 = float(shift_pc[a, 0])
            s1 = float(shift_pc[a, 1])
            out[a, 0] = 0.0 + s0 * c00 + s1 * c10
            out[a, 1] = 0.0 + s0 * c01 + s1 * c11
    else:
        for a in range(p):
            for c in range(dim):
                acc = 0.0
                for k in range(dim):
                    acc += shift_pc[a, k] * cell[k, c]
                out[a, c] = acc
    return out


@njit(cache=True)
def _basis_shift_offsets(shift_pc, transform, cell):
    """``(shift_pc @ transform) @ cell``: offsets of shifts found in a reduced basis.

    The integer product is exact, and the offsets are :func:`_shift_offsets`'
    of it, so the result is bit for bit that of
    ``shift_offsets(shift_pc @ transform, cell)``.
    """
    p, dim = shift_pc.shape
    s_pc = np.empty((p, dim), np.int64)
    for a in range(p):
        for k in range(dim):
            acc = 0
            for e in range(dim):
                acc += shift_pc[a, e] * transform[e, k]
            s_pc[a, k] = acc
    return _shift_offsets(s_pc, cell)


@njit(cache=True)
def _image_offsets(shift_mc, i_m, j_m, flags_nc, cell):
    """Offsets ``(shift − n_j + n_i) @ cell`` of fixed terms i → j for image flags ``flags_nc``.

    ``shift_mc`` (M, ≥ dim) int64, ``flags_nc`` (N, dim) int64, ``cell``
    (dim, dim): :func:`_shift_offsets` of the corrected shifts, bit for bit
    ``shift_offsets(image_shifts(...), cell)``
    (:func:`asestiff.calculators.base.image_shifts`).
    """
    m = i_m.shape[0]
    dim = cell.shape[0]
    s_mc = np.empty((m, dim), np.int64)
    for a in range(m):
        i = i_m[a]
        j = j_m[a]
        for k in range(dim):
            s_mc[a, k] = shift_mc[a, k] - flags_nc[j, k] + flags_nc[i, k]
    return _shift_offsets(s_mc, cell)


@njit(cache=True)
def _fractional_abs_max(x_nc, inv):
    """``max |x_nc @ inv|`` (0 for no particles): how far from the origin, in cells."""
    n, dim = x_nc.shape
    best = 0.0
    if dim == 3:  # spelled out, the same sums (a loop over a runtime dim costs ~3x)
        for i in range(n):
            x0, x1, x2 = x_nc[i, 0], x_nc[i, 1], x_nc[i, 2]
            for k in range(3):
                acc = abs(0.0 + x0 * inv[0, k] + x1 * inv[1, k] + x2 * inv[2, k])
                if acc > best:
                    best = acc
        return best
    for i in range(n):
        for k in range(dim):
            acc = 0.0
            for c in range(dim):
                acc += x_nc[i, c] * inv[c, k]
            acc = abs(acc)
            if acc > best:
                best = acc
    return best


def check_fractional_range(x_nc, inv):
    """``ValueError`` if a position lies 2^52 cells or more from the origin (``inv`` = cell⁻¹)."""
    if _fractional_abs_max(x_nc, inv) >= _MAX_FRACTIONAL:
        raise ValueError("x_nc: positions more than 2^52 cells away from the origin lose "
                         "their place inside the cell")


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

    Raises ``ValueError`` for arrays of the wrong shape or type, indices out
    of range or a singular cell, before the kernel runs.
    """
    x_nc, cell, _ = _check_positions_and_cell(x_nc, cell)
    n, dim = x_nc.shape
    centres_k = np.asarray(centres_k)
    body_n = np.asarray(body_n)
    if centres_k.ndim != 1 or centres_k.dtype.kind not in "iu":
        raise ValueError(f"centres_k must be a 1D integer array, got {centres_k.dtype} "
                         f"{centres_k.shape}")
    nk = len(centres_k)
    if nk and (centres_k.min() < 0 or centres_k.max() >= n):
        raise ValueError(f"centres_k index atoms outside 0..{n - 1}")
    radii_k = np.ascontiguousarray(radii_k, dtype=float)
    if radii_k.shape != (nk,) or not np.all(np.isfinite(radii_k)) or np.any(radii_k <= 0):
        raise ValueError(f"radii_k must be {nk} finite radii > 0, got shape {radii_k.shape}")
    if body_n.shape != (n,) or body_n.dtype.kind not in "iu":
        raise ValueError(f"body_n must be ({n},) integers, got {body_n.dtype} {body_n.shape}")
    if n and (body_n.min() < -1 or body_n.max() >= nk):
        raise ValueError(f"body_n must lie in -1..{nk - 1}")
    skin = float(skin)
    if not (np.isfinite(skin) and skin >= 0):
        raise ValueError(f"skin must be finite and >= 0, got {skin}")
    return _centre_pairs(x_nc, np.ascontiguousarray(centres_k, dtype=np.int64), radii_k,
                         np.ascontiguousarray(body_n, dtype=np.int64), cell, skin,
                         bool(all_images))


@njit(cache=True)
def _centre_pairs(x_nc, centres_k, radii_k, body_n, cell, skin, all_images):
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
    width = np.empty(dim)
    for c in range(dim):
        norm = 0.0
        for e in range(dim):
            norm += inv[e, c] * inv[e, c]
        width[c] = 1.0 / np.sqrt(norm)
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
            far = False
            for c in range(dim):
                f = s_nc[j, c] - s_nc[i, c]
                base[c] = -int(np.floor(f + 0.5))
                # |d| ≥ |f_c| × the spacing of lattice planes c: most partners of
                # a centre are rejected here, before the distance (exact test).
                if not all_images and abs(f + base[c]) * width[c] >= rc:
                    far = True
            if far:
                continue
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
