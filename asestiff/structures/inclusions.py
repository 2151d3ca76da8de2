"""Fiber networks with rigid spherical inclusions (the paper's composite).

A packing-derived network (:func:`asestiff.structures.packing_network`) is cut
by non-overlapping spheres (disks in 2D): the parts of bonds outside every
inclusion stay, and each end that lies on an inclusion surface becomes an
*anchor* atom of that inclusion, a freely rotating joint that moves rigidly
with it (:class:`asestiff.RigidBodyFilter`).
"""

import warnings

import numpy as np
from ase import Atoms

from ..calculators.fiber import FIBER_DEFAULTS
from .display import FIBER_POINT_SYMBOLS, fiber_symbols
from .rope_packing import grow_packing
from .network import _check_common, _streams, attach_fiber_calculator, network_arrays, prune

__all__ = ["fiber_network", "place_inclusions", "hard_sphere_mc", "cut_network", "PHI_MAX", "PHI_RSA",
           "PLACEMENTS",
           "ANCHOR_SYMBOL"]

#: Largest inclusion volume (area) fraction φ0. Radius growth reaches an
#: overlap-free state well beyond these (monodisperse spheres jam near 0.64,
#: disks near 0.82), but at 0.5 (3D) half the network is already cut away
#: and the paper goes no further; 0.7 is the analogous 2D bound.
PHI_MAX = {3: 0.5, 2: 0.7}

#: ``placement='auto'`` uses random sequential addition (the paper's "randomly
#: place non-intersecting inclusions") up to these φ0 and radius growth above:
#: RSA saturates at φ ≈ 0.38 (3D) and 0.547 (2D) and slows down well before.
PHI_RSA = {3: 0.3, 2: 0.45}

#: Inclusion placements (:func:`place_inclusions`).
PLACEMENTS = ("auto", "rsa", "growth", "equilibrated")

#: Hard-sphere Monte Carlo sweeps of ``placement='equilibrated'``.
MC_SWEEPS = 200

#: Display symbol of anchors and merged nodes (:mod:`asestiff.structures.display`):
#: network nodes are ``'H'``, anchors ``'X'`` (distinct, so that ase gui colours
#: them apart; both small dots), and each inclusion centre gets the element that
#: ase gui draws at the inclusion radius (``'Ra'`` for r = 2), so that any
#: writer shows the inclusions at their true size. The model ignores symbols.
ANCHOR_SYMBOL = FIBER_POINT_SYMBOLS[2]

#: Relative margin by which grown inclusions exceed the requested radius, so
#: that the built state has strictly positive gaps: a residual overlap δ
#: would leave a repulsive force μ_R δ / (2r)² in the "stress-free" sample.
_GROWTH_MARGIN = 1e-8

#: Parts shorter than this (absolute, length units) are degenerate (an end
#: exactly on a surface, or a segment through the touching point of two
#: inclusions) and dropped even with ``min_segment=0``: a zero rest length
#: has no finite stiffness.
_DEGENERATE = 1e-12


def _unit_volume(dim):
    return 4.0 / 3.0 * np.pi if dim == 3 else np.pi


def _min_image(d, h, inv):
    """Minimum-image vectors of ``d`` (rows) in the orthogonal cell ``h``, and their shifts."""
    n = np.rint(d @ inv).astype(np.int64)
    return d - n @ h, n


def place_inclusions(cell, dim, count, radius, rng, placement="auto", phi0=None,
                     max_attempts=100_000):
    """Centres of ``count`` non-overlapping spheres (disks) of one radius.

    Parameters
    ----------
    cell : (3, 3) float
        Orthogonal periodic cell (rows).
    dim : {2, 3}
    count : int
    radius : float
    rng : numpy.random.Generator
    placement : {'auto', 'rsa', 'growth', 'equilibrated'}
        ``'rsa'``: random sequential addition (uniform trial centres, kept if
        no overlap; at most ``max_attempts`` trials per sphere). ``'growth'``:
        uniform centres, radii grown from 0 with a relaxation of their
        harmonic repulsion after each step
        (:func:`asestiff.structures.rope_packing.grow_packing`), as the rope
        model's packings: the spheres end touching. ``'equilibrated'``: growth,
        then :func:`hard_sphere_mc` (no touching pairs left; above the RSA limit
        the closest to the paper's random non-intersecting placement).
        ``'auto'``: RSA for φ0 ≤ :data:`PHI_RSA`, growth above.
    phi0 : float, optional
        Only for ``'auto'``.

    Returns
    -------
    centres : (count, 3) float
        Wrapped into the cell; every centre distance (minimum image, self
        images included) is ≥ 2 ``radius``.
    method : str
        ``'rsa'`` or ``'growth'``.
    """
    if placement not in PLACEMENTS:
        raise ValueError(f"placement must be one of {PLACEMENTS}, got {placement!r}")
    h = np.asarray(cell, dtype=float)[:dim, :dim]
    inv = np.linalg.inv(h)
    if placement == "auto":
        placement = "rsa" if phi0 is None or phi0 <= PHI_RSA[dim] else "growth"
    centres = np.zeros((count, 3))
    if count == 0:
        return centres, placement
    diameter_sq = (2.0 * radius) ** 2
    if placement == "rsa":
        placed = np.zeros((0, dim))
        for k in range(count):
            for _ in range(max_attempts):
                trial = rng.uniform(0.0, 1.0, size=dim) @ h
                d, _ = _min_image(placed - trial, h, inv)
                if np.all(np.einsum("kc,kc->k", d, d) >= diameter_sq):
                    break
            else:
                raise RuntimeError(f"phi0: random sequential addition placed only {k} of "
                                   f"{count} inclusions in {max_attempts} trials each; "
                                   "use placement='growth'")
            placed = np.vstack([placed, trial])
        centres[:, :dim] = placed
    else:
        atoms = Atoms(f"X{count}" if count > 1 else "X",
                      positions=np.pad(rng.uniform(0.0, 1.0, size=(count, dim)) @ h,
                                       ((0, 0), (0, 3 - dim))),
                      cell=cell, pbc=(True, True, dim == 3))
        grow_packing(atoms, np.full(count, radius * (1.0 + _GROWTH_MARGIN)))
        frac = atoms.positions[:, :dim] @ inv
        centres[:, :dim] = (frac - np.floor(frac)) @ h
        if placement == "equilibrated":
            centres[:, :dim] = hard_sphere_mc(centres[:, :dim], h, radius, rng)
    gap = _min_centre_distance(centres[:, :dim], h, inv) - 2.0 * radius
    if gap < 0:
        raise RuntimeError(f"inclusions overlap by {-gap:.3e} after {placement} placement")
    return centres, placement


def hard_sphere_mc(x, h, radius, rng, sweeps=MC_SWEEPS, acceptance=0.4):
    """Equilibrate non-overlapping spheres (disks) of one radius by hard-sphere Monte Carlo.

    Radius growth leaves its spheres touching (gaps down to ~1e-8 σ at φ0 = 0.4 in
    3D: two dozen pairs within 1e-3 σ), which a strain of 1e-3 closes; random
    non-intersecting placement, the paper's rule, has no such contacts. ``sweeps``
    sweeps of single-sphere trial displacements, uniform in a cube (square) of side
    2δ, rejected on any overlap (periodic images included); δ is adapted during the
    first half towards the ``acceptance`` rate and then kept fixed (detailed balance).

    Parameters
    ----------
    x : (K, dim) float
        Centres without overlap, in the orthogonal cell ``h`` (rows, (dim, dim)).
    radius : float
    rng : numpy.random.Generator

    Returns
    -------
    (K, dim) float
        The centres, wrapped into the cell, every distance ≥ 2 ``radius``.
    """
    x = np.array(x, dtype=float)
    count, dim = x.shape
    inv = np.linalg.inv(h)
    diameter_sq = (2.0 * radius) ** 2
    step = 0.1 * radius
    for sweep in range(sweeps):
        accepted = 0
        for k in rng.permutation(count):
            trial = x[k] + rng.uniform(-step, step, size=dim)
            d, _ = _min_image(np.delete(x, k, axis=0) - trial, h, inv)
            if np.all(np.einsum("kc,kc->k", d, d) >= diameter_sq):
                x[k] = trial
                accepted += 1
        if sweep < sweeps // 2:
            step *= float(np.clip((accepted / count + 0.05) / (acceptance + 0.05), 0.5, 1.5))
    frac = x @ inv
    return (frac - np.floor(frac)) @ h


def _min_centre_distance(x, h, inv):
    """Smallest distance between two centres or a centre and its own image."""
    best = float(np.min(np.linalg.norm(h, axis=1)))  # self images
    for k in range(len(x) - 1):
        d, _ = _min_image(x[k + 1:] - x[k], h, inv)
        best = min(best, float(np.sqrt(np.min(np.einsum("kc,kc->k", d, d)))))
    return best


def _hits(x, h, inv, bonds, shifts, centres, radius):
    """Every (bond, inclusion image) intersection of the network's segments.

    Segment b runs from P = x_i to Q = x_j + s @ h, P + t D with t ∈ [0, 1].
    For inclusion k at image n (centre C = c_k + n @ h, n in the frame of
    node i), |P + t D − C|² = r² has roots t1 < t2.

    Returns
    -------
    list of (b, k, n, t1, t2, in_i, in_j)
        ``in_i``/``in_j``: node i / node j lies inside that image (computed
        exactly as :func:`_inside_nodes` does, so that both agree bitwise).
    """
    dim = h.shape[0]
    i, j = bonds[:, 0], bonds[:, 1]
    s = shifts[:, :dim]
    p = x[i]
    q = x[j] + s @ h
    dvec = q - p
    mid = 0.5 * (p + q)
    a = np.einsum("bc,bc->b", dvec, dvec)
    widths = 1.0 / np.linalg.norm(inv, axis=0)
    # One image of each sphere can meet a segment unless the cell is narrower
    # than 2r + ℓ (then test the neighbouring images as well).
    one_image = np.min(widths) > 2.0 * radius + np.sqrt(a.max(initial=0.0)) + 1e-9
    grid = np.zeros((1, dim), np.int64) if one_image else np.array(
        np.meshgrid(*[[-1, 0, 1]] * dim, indexing="ij")).reshape(dim, -1).T
    r2 = radius * radius
    out = []
    for k, c in enumerate(centres[:, :dim]):
        n0 = np.rint((mid - c) @ inv).astype(np.int64)
        for g in grid:
            n = n0 + g
            cimg = c + n @ h
            w = p - cimg
            b = 2.0 * np.einsum("bc,bc->b", dvec, w)
            cc = np.einsum("bc,bc->b", w, w) - r2
            disc = b * b - 4.0 * a * cc
            root = np.sqrt(np.maximum(disc, 0.0))
            t1 = (-b - root) / (2.0 * a)
            t2 = (-b + root) / (2.0 * a)
            hit = (disc > 0) & (t1 < 1.0) & (t2 > 0.0)
            for bb in np.flatnonzero(hit):
                nb = n[bb]
                in_i = _sq_dist(x[i[bb]], c, nb, h) <= r2
                in_j = _sq_dist(x[j[bb]], c, nb - s[bb], h) <= r2
                out.append((int(bb), k, nb.copy(), float(t1[bb]), float(t2[bb]),
                            bool(in_i), bool(in_j)))
    return out


def _sq_dist(xn, c, n, h):
    """|x − (c + n @ h)|², the one formula for "node inside an inclusion image"."""
    w = xn - (c + n @ h)
    return float(w @ w)


def _inside_nodes(x, h, inv, centres, radius):
    """(N,) bool: node inside (or on) some inclusion (its nearest image)."""
    inside = np.zeros(len(x), bool)
    r2 = radius * radius
    for c in centres:
        n = np.rint((x - c) @ inv).astype(np.int64)
        w = x - (c + n @ h)
        inside |= np.einsum("nc,nc->n", w, w) <= r2
    return inside


def cut_network(positions, cell, bonds, shifts, centres, radius, dim, min_segment=0.0,
                attached=True):
    """Cut a network by inclusions: the topology of :func:`fiber_network`.

    Parameters
    ----------
    positions : (N, 3) float
        Network nodes.
    cell : (3, 3) float
        Orthogonal periodic cell.
    bonds : (M, 2) int
    shifts : (M, 3) int
    centres : (K, 3) float
        Inclusion centres (non-overlapping).
    radius : float
    dim : {2, 3}
    min_segment : float
        Node–anchor parts shorter than this merge the node into the
        inclusion; parts shorter than this between two inclusions are
        dropped (see :func:`fiber_network`). 0 is the literal construction.
    attached : bool
        False: no anchors; nodes inside and bonds that meet an inclusion are
        removed, then dangling ends and isolated nodes pruned.

    Returns
    -------
    dict
        ``positions`` (N', 3), ``bonds`` (M', 2), ``shifts`` (M', 3),
        ``body`` (N',) int64 (−1 free node, k anchor or centre of inclusion k),
        ``kind`` (N',) int8 (0 node, 1 merged node, 2 anchor, 3 centre),
        ``centres`` (K,) atom indices, ``stats`` (counts for ``atoms.info``).
    """
    x3 = np.asarray(positions, dtype=float)
    cell = np.asarray(cell, dtype=float)
    h = cell[:dim, :dim]
    inv = np.linalg.inv(h)
    x = np.ascontiguousarray(x3[:, :dim])
    bonds = np.asarray(bonds, dtype=np.int64).reshape(-1, 2)
    shifts = np.asarray(shifts, dtype=np.int64).reshape(-1, 3)
    centres = np.asarray(centres, dtype=float).reshape(-1, 3)
    n, m = len(x), len(bonds)
    inside = _inside_nodes(x, h, inv, centres[:, :dim], radius)
    hits = _hits(x, h, inv, bonds, shifts, centres, radius)
    met = np.zeros(m, bool)  # the segment meets an inclusion
    crosses = np.zeros(m, bool)  # ... and crosses a surface (not wholly inside)
    for b, _, _, _, _, in_i, in_j in hits:
        met[b] = True
        crosses[b] |= not (in_i and in_j)
    stats = dict(n_cut_bonds=int(crosses.sum()), n_removed_bonds=int((met & ~crosses).sum()),
                 n_inside_nodes=int(inside.sum()),
                 n_short_parts=0, n_merged=0, n_anchors=0, n_short_dropped=0, n_degenerate=0,
                 n_pruned_nodes=0)
    if not attached:
        alive_nodes, alive_bonds = prune(n, bonds, ~inside, ~met)
        stats["n_pruned_nodes"] = int((~inside).sum() - alive_nodes.sum())
        keep_bonds = bonds[alive_bonds]
        index = np.full(n, -1, np.int64)
        index[alive_nodes] = np.arange(alive_nodes.sum())
        new_pos = np.zeros((alive_nodes.sum(), 3))
        new_pos[:, :dim] = x[alive_nodes]
        return _with_centres(new_pos, index[keep_bonds], shifts[alive_bonds],
                             np.full(len(new_pos), -1, np.int64),
                             np.zeros(len(new_pos), np.int8), centres, dim, stats)

    # -- pieces: the parts of each bond outside every inclusion ---------------------
    # An end is ('node', atom, frame) or ('anchor', k, n, t): frame / n are the
    # lattice shifts of the node / inclusion image in the frame of the bond's
    # node i, so x_end = x_atom + frame @ h.
    by_bond = {}
    for b, k, nimg, t1, t2, in_i, in_j in hits:
        by_bond.setdefault(b, []).append((t1, t2, k, nimg, in_i, in_j))
    pieces = []  # (b, end_a, end_b, t_a, t_b)
    for b in range(m):
        i, j = bonds[b]
        s = shifts[b, :dim]
        node_i = ("node", int(i), np.zeros(dim, np.int64))
        node_j = ("node", int(j), s.copy())
        if b not in by_bond:
            if not (inside[i] or inside[j]):
                pieces.append((b, node_i, node_j, 0.0, 1.0))
            continue
        cur, t_cur = (None, 0.0) if inside[i] else (node_i, 0.0)
        for t1, t2, k, nimg, in_i, in_j in sorted(by_bond[b], key=lambda r: r[0]):
            t1 = 0.0 if in_i else max(t1, 0.0)
            t2 = 1.0 if in_j else min(t2, 1.0)
            if cur is not None:
                pieces.append((b, cur, ("anchor", k, nimg, t1), t_cur, t1))
            cur, t_cur = (None, t2) if in_j else (("anchor", k, nimg, t2), t2)
        if cur is not None and not inside[j]:
            pieces.append((b, cur, node_j, t_cur, 1.0))
    lengths_b = np.linalg.norm(x[bonds[:, 1]] - x[bonds[:, 0]] + shifts[:, :dim] @ h, axis=1)

    # -- merging: a node at the end of a short node–anchor part joins that body ------
    merge = {}  # node -> (length, k, image of k in the node's own frame)
    for b, ea, eb, ta, tb in pieces:
        kinds = (ea[0], eb[0])
        if kinds not in (("node", "anchor"), ("anchor", "node")):
            continue
        length = (tb - ta) * lengths_b[b]
        if not length < min_segment:
            continue
        stats["n_short_parts"] += 1
        node, anchor = (ea, eb) if ea[0] == "node" else (eb, ea)
        rel = anchor[2] - node[2]
        if node[1] not in merge or length < merge[node[1]][0]:
            merge[node[1]] = (length, anchor[1], rel)
    stats["n_merged"] = len(merge)

    # -- atoms: free nodes, merged nodes, anchors (one per kept anchor end) ----------
    free_nodes = [v for v in range(n) if not inside[v] and v not in merge]
    merged_nodes = sorted(merge)
    index = np.full(n, -1, np.int64)
    index[free_nodes] = np.arange(len(free_nodes))
    index[merged_nodes] = len(free_nodes) + np.arange(len(merged_nodes))
    pos = [x[v] for v in free_nodes]
    body = [-1] * len(free_nodes)
    kind = [0] * len(free_nodes)
    node_frame = {}  # merged node -> lattice shift by which it was moved
    for v in merged_nodes:
        _, k, rel = merge[v]
        # Moved to the image next to its centre, as every atom of a body is,
        # so that the rigid-body filter sees short body-frame offsets.
        pos.append(x[v] - rel @ h)
        node_frame[v] = rel
        body.append(k)
        kind.append(1)

    def atom_of(end, b):
        """Atom index and frame shift of a piece end; creates anchors."""
        if end[0] == "node":
            v = end[1]
            return int(index[v]), end[2] + node_frame.get(v, 0)
        _, k, nimg, t = end
        i = bonds[b, 0]
        d = x[bonds[b, 1]] - x[i] + shifts[b, :dim] @ h
        cimg = centres[k, :dim] + nimg @ h
        # The anchor sits next to its centre (x_c + offset), |offset| = r.
        pos.append(centres[k, :dim] + ((x[i] - cimg) + t * d))
        body.append(k)
        kind.append(2)
        return len(pos) - 1, nimg

    new_bonds, new_shifts = [], []
    for b, ea, eb, ta, tb in pieces:
        length = (tb - ta) * lengths_b[b]
        if length <= _DEGENERATE:
            stats["n_degenerate"] += 1
            continue
        body_a = merge[ea[1]][1] if ea[0] == "node" and ea[1] in merge else (
            ea[1] if ea[0] == "anchor" else -1)
        body_b = merge[eb[1]][1] if eb[0] == "node" and eb[1] in merge else (
            eb[1] if eb[0] == "anchor" else -1)
        if body_a >= 0 and body_b >= 0 and body_a != body_b and length < min_segment:
            # A short part between two inclusions (anchor or merged node at
            # each end; after merging no short part has a free end): there is
            # no node left to merge, and the tether between two nearly
            # touching inclusions would be the stiffest spring of the sample.
            stats["n_short_dropped"] += 1
            continue
        # Frame shifts without creating anchors yet (a rigid part creates none).
        fa = ea[2] + node_frame.get(ea[1], 0) if ea[0] == "node" else ea[2]
        fb = eb[2] + node_frame.get(eb[1], 0) if eb[0] == "node" else eb[2]
        if body_a >= 0 and body_a == body_b and np.all(fb == fa):
            continue  # both ends move with the same rigid body
        a, fa = atom_of(ea, b)
        c, fb = atom_of(eb, b)
        new_bonds.append((a, c))
        sh = np.zeros(3, np.int64)
        sh[:dim] = fb - fa
        new_shifts.append(sh)
    body = np.array(body, np.int64)
    kind = np.array(kind, np.int8)
    new_pos = np.zeros((len(pos), 3))
    new_pos[:, :dim] = np.array(pos).reshape(-1, dim)
    new_bonds = np.array(new_bonds, np.int64).reshape(-1, 2)
    new_shifts = np.array(new_shifts, np.int64).reshape(-1, 3)
    # A merged node whose bonds were all rigid parts of its body carries nothing.
    deg = np.bincount(new_bonds.ravel(), minlength=len(new_pos))
    keep = (deg > 0) | (kind == 0)
    if not keep.all():
        remap = np.full(len(new_pos), -1, np.int64)
        remap[keep] = np.arange(keep.sum())
        new_pos, body, kind = new_pos[keep], body[keep], kind[keep]
        new_bonds = remap[new_bonds]
    stats["n_merged_kept"] = int(np.sum(kind == 1))
    stats["n_anchors"] = int(np.sum(kind == 2))
    return _with_centres(new_pos, new_bonds, new_shifts, body, kind, centres, dim, stats)


def _with_centres(pos, bonds, shifts, body, kind, centres, dim, stats):
    """Append one centre atom per inclusion (after all other atoms)."""
    count = len(centres)
    first = len(pos)
    cpos = np.zeros((count, 3))
    cpos[:, :dim] = centres[:, :dim]
    return dict(positions=np.vstack([pos, cpos]), bonds=bonds, shifts=shifts,
                body=np.concatenate([body, np.arange(count, dtype=np.int64)]),
                kind=np.concatenate([kind, np.full(count, 3, np.int8)]),
                centres=first + np.arange(count, dtype=np.int64), stats=stats)


def fiber_network(z=4.0, phi0=0.3, L=15, dim=3, seed=0, radius=2.0,
                  kappa=FIBER_DEFAULTS["kappa"], mu=FIBER_DEFAULTS["mu"],
                  mu_R=FIBER_DEFAULTS["mu_R"], attached=True, min_segment=None, placement="auto",
                  z0_target=None, **network_options):
    """A packing-derived fiber network with rigid inclusions (paper, Methods).

    1. The network: :func:`asestiff.structures.packing_network` (dim, L, z, seed).
    2. K = round(φ0 V / v) inclusions of volume v = 4/3 π r³ (area π r²)
       placed without overlap (:func:`place_inclusions`: random sequential
       addition up to φ0 = :data:`PHI_RSA`, radius growth above).
       ``atoms.info['phi0']`` is the realised K v / V.
    3. Cutting (``attached=True``): every bond segment x_i → x_j + s·cell is
       intersected with every inclusion (periodic images included). The
       parts outside all inclusions stay; a part's end on a surface is a new
       **anchor** atom of that inclusion (one per cut), a freely rotating
       joint (no bending at anchors) that moves rigidly with the inclusion.
       Nodes inside an inclusion are removed with the parts inside. A part
       between two atoms of one inclusion is rigid and dropped; between
       anchors of different inclusions it is kept.
    4. **Short parts.** Cutting leaves parts of any length down to ~0: at
       L = 10, z = 4, φ0 = 0.4, r = 2, 43 of 533 cut bonds left parts
       shorter than 0.05 (the shortest 0.004). A part's stiffness is μ/ℓ0,
       so such a part is up to ~250 times stiffer than a typical bond, and
       relaxations stall on it (here, L = 15, z = 4, seed 0, literal cut:
       72 of 1505 cut bonds leave parts < 0.05 at φ0 = 0.3, shortest 0.001;
       146 of 1840 at φ0 = 0.4, shortest 0.0008). Hence: when a part from a
       node i (outside) to an anchor is shorter than ``min_segment``, node i
       itself joins the inclusion as an anchor (it keeps its position, up to
       the lattice translation that puts it next to its centre, and its other
       bonds, and becomes a free joint: its bending pairs go, and its parts to
       other atoms of the same inclusion are rigid and dropped), instead of a
       short bond; a node with short parts to two inclusions joins the
       nearer. A part shorter than ``min_segment`` between two different
       inclusions (anchor or merged node at both ends) has no node left to
       merge: it is dropped (the two inclusions nearly touch; their repulsion
       holds the gap). With the default no part shorter than
       ``min_segment`` remains (L = 15, φ0 = 0.3: 100 merged nodes, 1
       dropped part; φ0 = 0.4: 146 merged, 25 dropped, most between grown
       inclusions that nearly touch). ``min_segment=0`` gives the literal
       construction. ``atoms.info`` records ``n_cut_bonds`` (bonds crossing
       a surface), ``n_short_parts`` (node–anchor parts below
       ``min_segment``), ``n_merged``, ``n_short_dropped``,
       ``n_short_kept`` (parts below ``min_segment`` left: 0, a check) and
       ``shortest_segment`` (the shortest rest length of the sample).
    5. ``attached=False``: inclusions only repel the network. Nodes inside an
       inclusion and bonds that meet one are removed, then dangling ends and
       isolated nodes are pruned (repeatedly); only centres belong to bodies.
    6. A stress-free :class:`~asestiff.FiberCalculator` with bending on every
       pair of bonds at a free node and rest lengths/angles of the built
       state: nodes lie outside every inclusion, anchors on their own
       surface (not repelled by their own centre), inclusions do not overlap
       (grown ones with a gap of ~1e-8 r), so the energy is 0 as built.

    Parameters
    ----------
    z : float
        Network connectivity (before cutting), 2 < z < z0.
    phi0 : float
        Inclusion volume (area) fraction, in [0, :data:`PHI_MAX`]; 0 gives
        the bare network (``body`` = −1, no inclusions).
    L : int
        Box side (≥ 3); N = L^dim packing particles at number density 1.
    dim : {2, 3}
    seed : int
        Packing, dilution and inclusion placement come from independent
        streams of this seed.
    radius : float
        Inclusion radius (< L/2 when phi0 > 0, so that no inclusion meets its
        own image).
    kappa, mu, mu_R : float
        Calculator moduli.
    attached : bool
        Anchor the network to the inclusions (the paper) or not.
    min_segment : float, optional
        Default 0.1 × the network's mean bond length
        (``atoms.info['min_segment']`` records the value used).
    placement : {'auto', 'rsa', 'growth', 'equilibrated'}
        See :func:`place_inclusions`.
    z0_target, **network_options
        Passed to :func:`asestiff.structures.network.network_arrays`.

    Returns
    -------
    ase.Atoms
        Free nodes (symbol ``'H'``), then anchors (``'X'``: merged nodes
        first, then cut anchors), then one centre per inclusion (the element
        ase gui draws at the inclusion radius, ``'Ra'`` for r = 2; centre of
        inclusion k at ``centres[k]``); the symbols are for display only
        (:mod:`asestiff.structures.display`). ``atoms.arrays['body']``
        (int: −1 free node, k for the anchors and centre of inclusion k),
        ``atoms.arrays['radius']`` (inclusion radius at centres, else 0),
        ``atoms.arrays['kind']`` (0 node, 1 merged node, 2 anchor, 3 centre).
        ``atoms.info``: the network's keys (z0, z, L, seed,
        mean_bond_length, …) and ``phi0`` (realised), ``phi0_target``,
        ``n_inclusions``, ``radius``, ``placement``, ``attached``,
        ``min_segment``, ``n_cut_bonds``, ``n_inside_nodes``, ``n_merged``,
        ``n_anchors``, ``n_short_dropped``, ``shortest_segment``.

    Raises
    ------
    ValueError
        Naming the argument: phi0 outside [0, PHI_MAX], radius ≤ 0 or
        (with inclusions, phi0 > 0) ≥ L/2, min_segment < 0, and the checks of
        :func:`~asestiff.structures.packing_network` (z, L, dim).
    """
    L = _check_common(dim, L)
    if not isinstance(attached, (bool, np.bool_)):
        raise ValueError(f"attached must be True or False, got {attached!r}")
    phi0 = float(phi0)
    if not 0.0 <= phi0 <= PHI_MAX[dim]:
        raise ValueError(f"phi0 must lie in [0, {PHI_MAX[dim]}] in {dim}D, got {phi0}")
    radius = float(radius)
    if not radius > 0.0:
        raise ValueError(f"radius must be > 0, got {radius}")
    if phi0 > 0 and not radius < 0.5 * L:
        # Without inclusions (phi0 = 0) no sphere can meet its own image.
        raise ValueError(f"radius must lie in (0, L/2 = {0.5 * L}) so that an inclusion "
                         f"does not meet its own image, got {radius}")
    if min_segment is not None and not float(min_segment) >= 0.0:
        raise ValueError(f"min_segment must be >= 0, got {min_segment}")
    net = network_arrays(dim, L, z, seed, z0_target=z0_target, **network_options)
    info = dict(net["info"])
    min_segment = (0.1 * info["mean_bond_length"] if min_segment is None
                   else float(min_segment))
    volume = float(L**dim)
    v_incl = _unit_volume(dim) * radius**dim
    count = int(round(phi0 * volume / v_incl))
    if phi0 > 0 and count == 0:
        warnings.warn(f"phi0 = {phi0} is less than half an inclusion in this box: none placed",
                      RuntimeWarning, stacklevel=2)
    _, _, rng_inclusions = _streams(seed)
    centres, method = place_inclusions(net["cell"], dim, count, radius, rng_inclusions,
                                       placement=placement, phi0=phi0)
    out = cut_network(net["positions"], net["cell"], net["bonds"], net["shifts"], centres,
                      radius, dim, min_segment=min_segment, attached=attached)
    radius_n = np.zeros(len(out["positions"]))
    radius_n[out["centres"]] = radius
    atoms = Atoms(symbols=fiber_symbols(radius_n, out["kind"]), positions=out["positions"],
                  cell=net["cell"], pbc=(True, True, dim == 3))
    atoms.arrays["body"] = out["body"]
    atoms.arrays["kind"] = out["kind"]
    atoms.arrays["radius"] = radius_n
    bonds, shifts = out["bonds"], out["shifts"]
    lengths = np.linalg.norm(atoms.positions[bonds[:, 1]] - atoms.positions[bonds[:, 0]]
                             + shifts @ atoms.cell.array, axis=1)
    info.update(out["stats"], phi0=count * v_incl / volume, phi0_target=phi0,
                n_inclusions=count, radius=radius, placement=method, attached=bool(attached),
                min_segment=min_segment, n_short_kept=int(np.sum(lengths < min_segment)),
                shortest_segment=float(lengths.min()) if len(lengths) else float("nan"))
    atoms.info.update(info)
    inclusions = None
    if count:
        inclusions = dict(centres=out["centres"], radii=np.full(count, radius),
                          body=out["body"])
    attach_fiber_calculator(atoms, bonds, shifts, out["body"] == -1, mu, kappa, mu_R=mu_R,
                            inclusions=inclusions)
    return atoms
