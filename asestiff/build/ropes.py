"""Ropes along the Delaunay triangulation of particle centres in a periodic cell."""

import numpy as np
from scipy.spatial import Delaunay

from ..cell import reduced_cell

__all__ = ["delaunay_ropes"]


def delaunay_ropes(positions, cell, dim, images=1):
    """Edges of the periodic Delaunay triangulation, each once, with image shifts.

    The centres are wrapped into the *reduced* cell (the same lattice with
    nearly orthogonal vectors, :func:`asestiff.cell.reduced_cell`, so that a
    strongly sheared Lees-Edwards cell is handled like an unsheared one) and
    triangulated together with their images in the (2 ``images`` + 1)^dim
    neighbouring cells; an edge is kept when one end lies in the central cell,
    and ``(i, j, shift)`` and ``(j, i, -shift)`` are merged. With the default
    ``images=1`` this is valid when the reduced cell is not much thinner than
    a few mean spacings (true for the paper's N ~ 1000 boxes).

    Parameters
    ----------
    positions : (N, 3) float
    cell : (3, 3) float
    dim : {2, 3}
    images : int
        Layers of periodic images around the central cell (>= 1).

    Returns
    -------
    ropes : (M, 2) int64
    shifts : (M, 3) int64
        ``x[j] - x[i] + shift @ cell`` is the rope vector for the given
        (unwrapped) positions.
    rest_lengths : (M,) float
        Current lengths.
    """
    if int(images) < 1:
        raise ValueError(f"images must be >= 1, got {images}")
    x = np.asarray(positions, dtype=float)[:, :dim]
    h = np.asarray(cell, dtype=float)[:dim, :dim]
    n = len(x)
    # Work in the reduced basis; shifts n_red map back as n_red @ transform.
    reduced, transform = reduced_cell(cell, dim)
    frac = x @ np.linalg.inv(reduced)
    img = np.floor(frac).astype(np.int64)
    frac -= img
    layer = np.arange(-int(images), int(images) + 1)
    grid = np.array(np.meshgrid(*[layer] * dim, indexing="ij")).reshape(dim, -1).T
    # Central image first so that indices < n are the originals.
    grid = grid[np.argsort(np.any(grid != 0, axis=1), kind="stable")]
    pts = np.concatenate([(frac + g) @ reduced for g in grid])
    tri = Delaunay(pts)
    simplices = tri.simplices
    a, b = np.triu_indices(dim + 1, k=1)
    edges = np.concatenate([simplices[:, [p, q]] for p, q in zip(a, b)])
    edges = edges[(edges[:, 0] < n) | (edges[:, 1] < n)]
    i, j = edges[:, 0] % n, edges[:, 1] % n
    si, sj = grid[edges[:, 0] // n], grid[edges[:, 1] // n]
    shift = sj - si
    # Canonical orientation i < j; an edge seen from both ends is then one key.
    swap = i > j
    i2 = np.where(swap, j, i)
    j2 = np.where(swap, i, j)
    shift = np.where(swap[:, None], -shift, shift)
    keys = np.concatenate([i2[:, None], j2[:, None], shift], axis=1)
    keys = np.unique(keys, axis=0)
    if np.any(keys[:, 0] == keys[:, 1]):
        raise ValueError("cell: box too small for a periodic Delaunay triangulation")
    ropes = keys[:, :2].astype(np.int64)
    # Shift in terms of the unwrapped input positions, in the original basis.
    wrapped_shift = (keys[:, 2:] - img[ropes[:, 1]] + img[ropes[:, 0]]) @ transform
    shifts = np.zeros((len(keys), 3), np.int64)
    shifts[:, :dim] = wrapped_shift
    vec = x[ropes[:, 1]] - x[ropes[:, 0]] + wrapped_shift @ h
    return ropes, shifts, np.linalg.norm(vec, axis=1)
