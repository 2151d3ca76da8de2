"""The cell-list pair search against a brute-force search and a reference of its order."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from asestiff.kernels.neighbors import bin_layout, pair_search


def reference_pairs(x, cell, cutoff, skin):
    """The documented result, written the slow way: for each i, each scanned bin offset
    (last axis fastest), each j of that bin in index order, j ≥ i (self-images: first
    nonzero shift component positive)."""
    n, dim = x.shape
    if n == 0:
        return []
    rc = 2.0 * cutoff.max() + skin
    nb, reach = bin_layout(cell, rc, n)
    s = x @ np.linalg.inv(cell)
    img = np.floor(s).astype(int)
    frac = s - img
    bins = np.minimum((frac * nb).astype(int), nb - 1)
    w = frac @ cell
    members = {}
    for i in range(n):
        members.setdefault(tuple(bins[i]), []).append(i)
    out = []
    for i in range(n):
        for off in itertools.product(*[range(-r, r + 1) for r in reach]):
            bb = bins[i] + np.array(off)
            shift = bb // nb
            for j in members.get(tuple(bb - shift * nb), []):
                if j < i:
                    continue
                if j == i:
                    nz = shift[shift != 0]
                    if not (nz.size and nz[0] > 0):
                        continue
                d = w[j] - w[i] + shift @ cell
                if d @ d < (cutoff[i] + cutoff[j] + skin) ** 2:
                    out.append((i, j) + tuple(shift - img[j] + img[i]))
    return out


def brute_force_set(x, cell, cutoff, skin, images=3):
    """Every (i, j, shift) with |x_j − x_i + shift @ cell| < cutoff, each pair once."""
    n, dim = x.shape
    out = set()
    for shift in itertools.product(range(-images, images + 1), repeat=dim):
        shift = np.array(shift)
        d = x[None, :, :] - x[:, None, :] + shift @ cell
        r2 = np.einsum("ijc,ijc->ij", d, d)
        rc = cutoff[:, None] + cutoff[None, :] + skin
        for i, j in zip(*np.nonzero(r2 < rc**2)):
            if i == j and not shift.any():
                continue
            key = (i, j) + tuple(shift)
            mirror = (j, i) + tuple(-shift)
            if mirror not in out:
                out.add(key)
    return out


@settings(max_examples=40, deadline=None)
@given(dim=st.sampled_from([2, 3]), n=st.integers(0, 40), seed=st.integers(0, 2**31 - 1),
       tilt=st.floats(0.0, 0.4), skin=st.sampled_from([0.0, 0.3]))
def test_pairs_in_the_documented_order_and_complete(dim, n, seed, tilt, skin):
    rng = np.random.default_rng(seed)
    length = rng.uniform(2.5, 6.0)
    cell = np.eye(dim) * length
    cell[1, 0] = tilt * length  # a sheared (Lees-Edwards) cell
    x = rng.uniform(-length, 2 * length, (n, dim))  # unwrapped
    cutoff = rng.uniform(0.2, 0.6, n)
    i, j, shift = pair_search(x, cell, cutoff, skin)
    found = [(a, b) + tuple(s) for a, b, s in zip(i, j, shift)]
    assert found == reference_pairs(x, cell, cutoff, skin)
    canon = set()
    for a, b, *s in found:
        key, mirror = (a, b) + tuple(s), (b, a) + tuple(-np.array(s))
        canon.add(min(key, mirror) if a == b else key)
    brute = {min(k, (k[1], k[0]) + tuple(-np.array(k[2:]))) if k[0] == k[1] else
             (k if k[0] < k[1] else (k[1], k[0]) + tuple(-np.array(k[2:])))
             for k in brute_force_set(x, cell, cutoff, skin)}
    assert canon == brute


@pytest.mark.parametrize("dim", [2, 3])
def test_a_buffer_overflow_is_refilled(dim):
    # Dense overlapping particles: far more pairs than the first buffer (8 N + 16) holds.
    rng = np.random.default_rng(0)
    cell = np.eye(dim) * 3.0
    x = rng.uniform(0, 3.0, (60, dim))
    cutoff = np.full(60, 1.2)
    i, j, shift = pair_search(x, cell, cutoff, 0.0)
    assert len(i) > 8 * 60 + 16
    assert [(a, b) + tuple(s) for a, b, s in zip(i, j, shift)] == reference_pairs(
        x, cell, cutoff, 0.0)



@settings(max_examples=15, deadline=None)
@given(dim=st.sampled_from([2, 3]), seed=st.integers(0, 2**31 - 1), tilt=st.floats(0.0, 0.4),
       bins_last=st.integers(3, 7))
def test_rows_of_bins_give_the_documented_order(dim, seed, tilt, bins_last):
    # Boxes several cutoffs long along the last axis: away from its boundary the search
    # scans rows of consecutive bins as one range, next to it bin by bin.
    rng = np.random.default_rng(seed)
    cutoff = rng.uniform(0.3, 0.5, 150 if dim == 3 else 80)
    rc = 2.0 * cutoff.max() + 0.3
    lengths = np.full(dim, 3.2 * rc)
    lengths[-1] = (bins_last + 0.5) * rc
    cell = np.diag(lengths)
    cell[1, 0] = tilt * lengths[1]
    x = rng.uniform(-1.0, 2.0, (len(cutoff), dim)) @ cell
    nb, reach = bin_layout(cell, rc, len(x))
    assert nb[-1] >= 2 * reach[-1] + 1  # some bins are interior rows
    i, j, shift = pair_search(x, cell, cutoff, 0.3)
    assert [(a, b) + tuple(s) for a, b, s in zip(i, j, shift)] == reference_pairs(
        x, cell, cutoff, 0.3)

def offsets_in_order(shift, cell):
    """``shift @ cell`` summed the documented way: per entry from 0.0, over k in order."""
    out = np.empty(shift.shape)
    for a, row in enumerate(shift):
        for c in range(cell.shape[1]):
            acc = 0.0
            for k in range(cell.shape[0]):
                acc += float(row[k]) * float(cell[k, c])
            out[a, c] = acc
    return out


def same_bits(a, b):
    """Equal values and equal signs (so also of zeros)."""
    return np.array_equal(a, b) and np.array_equal(np.signbit(a), np.signbit(b))


@settings(max_examples=40, deadline=None)
@given(dim=st.sampled_from([2, 3]), m=st.integers(0, 60), seed=st.integers(0, 2**31 - 1))
def test_offset_kernels_and_rope_selection_bit_for_bit(dim, m, seed):
    # The Verlet build's kernels spell the products out per dimension (asestiff 0.6.3);
    # results must stay those of the summation loops, or relaxations change.
    from asestiff.calculators.base import image_shifts
    from asestiff.kernels.central import filter_ropes, select_ropes
    from asestiff.kernels.neighbors import (_basis_shift_offsets, _image_offsets,
                                            _shift_offsets)

    rng = np.random.default_rng(seed)
    n = 12
    cell = rng.normal(size=(dim, dim)) + 4.0 * np.eye(dim)
    cell[rng.random((dim, dim)) < 0.3] = -0.0  # signed zeros in the cell
    shift = rng.integers(-3, 4, (m, dim))
    assert same_bits(_shift_offsets(shift, cell), offsets_in_order(shift, cell))
    transform = np.eye(dim, dtype=np.int64)
    transform[0, dim - 1] = rng.integers(-2, 3)
    assert same_bits(_basis_shift_offsets(shift, transform, cell),
                     offsets_in_order(shift @ transform, cell))
    i_m, j_m = rng.integers(0, n, m), rng.integers(0, n, m)
    flags = rng.integers(-2, 3, (n, dim))
    shift3 = np.concatenate([shift, np.zeros((m, 3 - dim), np.int64)], axis=1)
    s = image_shifts(shift3, i_m, j_m, flags)
    assert same_bits(_image_offsets(shift3, i_m, j_m, flags, cell), offsets_in_order(s, cell))
    x = rng.uniform(-2.0, 2.0, (n, dim)) @ cell
    thr, k, skin = rng.uniform(0.5, 6.0, m), rng.uniform(0.1, 1.0, m), 0.3
    off = offsets_in_order(s, cell)
    keep = filter_ropes(x, i_m, j_m, off, thr, skin)
    got = select_ropes(x, i_m, j_m, shift3, flags, cell, thr, k, skin)
    for a, b in zip(got, (i_m[keep], j_m[keep], off[keep], thr[keep], k[keep])):
        assert same_bits(a, b) if a.dtype.kind == "f" else np.array_equal(a, b)


@settings(max_examples=30, deadline=None)
@given(dim=st.sampled_from([2, 3]), n=st.integers(1, 40), seed=st.integers(0, 2**31 - 1))
def test_binning_bit_for_bit(dim, n, seed):
    # Wrapped positions enter every pair distance of the search: the per-dimension
    # code must give the loops' bits.
    from numba import njit

    from asestiff.kernels.neighbors import _bin_particles

    rng = np.random.default_rng(seed)
    cell = rng.normal(size=(dim, dim)) + 5.0 * np.eye(dim)
    x = rng.uniform(-3.0, 3.0, (n, dim)) @ cell
    nb = rng.integers(1, 6, dim)
    order, count, bins, w, img = _bin_particles(x, cell, nb)
    inv = njit(lambda h: np.linalg.inv(h))(cell)  # the kernel's inverse (numba's, not NumPy's)
    for i in range(n):
        frac = np.empty(dim)
        b = 0
        for kk in range(dim):
            acc = 0.0
            for c in range(dim):
                acc += float(x[i, c]) * float(inv[c, kk])
            f = np.floor(acc)
            assert img[i, kk] == int(f)
            frac[kk] = acc - f
            b = b * nb[kk] + min(int(frac[kk] * nb[kk]), nb[kk] - 1)
        assert bins[i] == b
        assert same_bits(w[i], offsets_in_order(frac[None, :], cell)[0])
    assert np.array_equal(order, np.argsort(bins, kind="stable"))
    assert np.array_equal(count, np.concatenate([[0], np.cumsum(np.bincount(bins, minlength=int(np.prod(nb))))]))
