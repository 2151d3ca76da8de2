"""Ropes along the Delaunay triangulation of particle centres in a periodic cell."""

import numpy as np
from scipy.spatial import Delaunay

from ..cell import reduced_cell

__all__ = ["delaunay_ropes"]


def delaunay_ropes(positions, cell, dim, images=1, halo=0.3):
    """Edges of the periodic Delaunay triangulation, each once, with image shifts.

    The centres are wrapped into the *reduced* cell (the same lattice with
    nearly orthogonal vectors, :func:`asestiff.cell.reduced_cell`, so that a
    strongly sheared Lees-Edwards cell is handled like an unsheared one) and
    triangulated together with their images in the (2 ``images`` + 1)^dim
    neighbouring cells; an edge is kept when one end lies in the central cell,
    and ``(i, j, shift)`` and ``(j, i, -shift)`` are merged. With the default
    ``images=1`` this is valid when the reduced cell is not much thinner than
    a few mean spacings (true for the paper's N ~ 1000 boxes).

    Only the images within ``halo`` (in fractional units of the reduced cell)
    of the central cell are triangulated first: 1.6^dim instead of 3^dim
    copies at the default 0.3 (3D N = 1000: 4 100 points instead of 27 000,
    0.12 s instead of 0.9-1.0 s; ``benchmarks/ropes.py``). The result is kept
    only if it is certain to be the same: every simplex with a vertex in the
    central cell must have its circumsphere inside the halo, where every
    point is present, so that it is empty in the full periodic set too (the
    Delaunay test of a simplex sees only the points inside its sphere); these
    simplices then cover a neighbourhood of each central vertex and so are
    its whole star. Otherwise (small or thin cells) the full set of images is
    triangulated. ``halo=None`` always takes the full set. For centres in
    general position (grown packings) both give the same ropes to the bit;
    for degenerate ones (lattices: co-spherical centres) either is a valid
    Delaunay triangulation, not necessarily the same one.

    Parameters
    ----------
    positions : (N, 3) float
    cell : (3, 3) float
    dim : {2, 3}
    images : int
        Layers of periodic images around the central cell (>= 1).
    halo : float or None
        Width of the first attempt's layer of images, in (0, ``images``).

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
    if halo is not None and not 0 < float(halo) < int(images):
        raise ValueError(f"halo must lie in (0, images = {int(images)}) or be None, got {halo}")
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
    # Every point: its particle, the offset of its image, its fractional coordinates.
    particle = np.tile(np.arange(n), len(grid))
    offset = np.repeat(grid, n, axis=0)
    points = frac[particle] + offset
    keys = None
    if halo is not None:
        inside = np.all((points >= -halo) & (points < 1 + halo), axis=1)
        keys = _periodic_edges(points[inside] @ reduced, particle[inside], offset[inside], n,
                               reduced, halo=float(halo))
    if keys is None:
        keys = _periodic_edges(points @ reduced, particle, offset, n, reduced)
    if np.any(keys[:, 0] == keys[:, 1]):
        raise ValueError("cell: box too small for a periodic Delaunay triangulation")
    ropes = keys[:, :2].astype(np.int64)
    # Shift in terms of the unwrapped input positions, in the original basis.
    wrapped_shift = (keys[:, 2:] - img[ropes[:, 1]] + img[ropes[:, 0]]) @ transform
    shifts = np.zeros((len(keys), 3), np.int64)
    shifts[:, :dim] = wrapped_shift
    vec = x[ropes[:, 1]] - x[ropes[:, 0]] + wrapped_shift @ h
    return ropes, shifts, np.linalg.norm(vec, axis=1)


def _periodic_edges(pts, particle, offset, n, reduced, halo=None):
    """Sorted unique ``(i, j, shift)`` rows (i ≤ j, shift in the reduced basis) of the
    Delaunay edges with an end in the central cell, from the Cartesian points ``pts``
    (the first n: the central cell's, in order), which are images ``offset`` of
    ``particle``. With ``halo``, None unless every simplex with a central vertex has its
    circumsphere inside [−halo, 1 + halo)^dim (fractional), the region all of whose
    points are given."""
    dim = reduced.shape[0]
    simplices = Delaunay(pts).simplices
    if halo is not None:
        central = simplices[np.any(simplices < n, axis=1)]
        if not _spheres_inside(pts[central], reduced, -halo, 1 + halo):
            return None
    a, b = np.triu_indices(dim + 1, k=1)
    edges = np.concatenate([simplices[:, [p, q]] for p, q in zip(a, b)])
    edges = edges[(edges[:, 0] < n) | (edges[:, 1] < n)]
    i, j = particle[edges[:, 0]], particle[edges[:, 1]]
    shift = offset[edges[:, 1]] - offset[edges[:, 0]]
    # Canonical orientation i < j; an edge seen from both ends is then one key.
    swap = i > j
    i2 = np.where(swap, j, i)
    j2 = np.where(swap, i, j)
    shift = np.where(swap[:, None], -shift, shift)
    keys = np.concatenate([i2[:, None], j2[:, None], shift], axis=1)
    return np.unique(keys, axis=0)


def _spheres_inside(vertices, reduced, lo, hi):
    """Whether the circumsphere of every simplex, (S, dim + 1, dim) Cartesian vertices,
    lies inside the region lo ≤ fractional coordinate ≤ hi of the basis ``reduced``
    (rows), with a margin for round-off."""
    origin = vertices[:, 0]
    edge = vertices[:, 1:] - origin[:, None]
    # Circumcentre c = origin + u: 2 e_k · u = |e_k|² for every edge e_k.
    rhs = 0.5 * np.einsum("ska,ska->sk", edge, edge)
    try:
        u = np.linalg.solve(edge, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:  # a flat simplex: no certificate
        return False
    radius = np.linalg.norm(u, axis=1)
    inverse = np.linalg.inv(reduced)
    centre = (origin + u) @ inverse
    # Distance between the lattice planes of fractional coordinate a: 1/|column a of inv|.
    spacing = 1.0 / np.linalg.norm(inverse, axis=0)
    room = np.minimum(centre - lo, hi - centre) * spacing
    size = np.abs(reduced).sum()
    ok = np.isfinite(radius) & np.all(room > radius[:, None] * (1 + 1e-9) + 1e-12 * size, axis=1)
    return bool(np.all(ok))
