"""Packing-derived networks and fiber composites (asestiff.structures.network, .inclusions).

Small seeded samples (3D L = 6-8, 2D L = 12-16): each build takes ~0.1-1 s.
"""

import numpy as np
import pytest

from asestiff.structures import fiber_network, packing_network
from asestiff.structures.inclusions import PHI_MAX
from asestiff.structures.network import Z0_TARGET, dilute

#: The builder compresses the packing until |z0 − z0_target| ≤ z0_tol = 0.1
#: (its default); one contact more or less changes z0 by 2/N ≈ 0.004 at
#: N = 512, so 0.1 is a real target, and every seed tried lands within it.
Z0_TOL = 0.1

#: Dilution stops within 0.05 of the target z (one removal changes z by
#: ~2/N ≈ 0.005 at N ≈ 480).
Z_TOL = 0.05

#: Geometric identities that are exact up to round-off of O(10) flops on
#: coordinates of size ≤ L ~ 10: 1e-9 is far above it and far below any
#: physical length (the shortest kept segment is ~0.1).
GEOM_TOL = 1e-9

#: A stress-free sample: each term vanishes to round-off (measured 0.0).
E_TOL_PER_ATOM = 1e-20
F_TOL = 1e-12

CASES = {3: dict(L=8, z=4.0), 2: dict(L=16, z=3.5)}


@pytest.fixture(scope="module", params=[3, 2], ids=["3d", "2d"])
def network(request):
    dim = request.param
    return dim, packing_network(dim=dim, seed=0, **CASES[dim])


def _dim(atoms):
    return 3 if atoms.pbc[2] else 2


def _vectors(atoms):
    calc = atoms.calc
    dim = _dim(atoms)
    x = atoms.positions[:, :dim]
    h = atoms.cell.array[:dim, :dim]
    return x[calc.bonds[:, 1]] - x[calc.bonds[:, 0]] + calc.shifts[:, :dim] @ h


def _degrees(atoms):
    return np.bincount(atoms.calc.bonds.ravel(), minlength=len(atoms))


def _min_image(d, h):
    return d - np.rint(d @ np.linalg.inv(h)) @ h


# -- packing-derived networks ------------------------------------------------------


def test_connectivity(network):
    dim, atoms = network
    info = atoms.info
    assert abs(info["z0"] - Z0_TARGET[dim]) <= Z0_TOL
    assert abs(info["z"] - CASES[dim]["z"]) <= Z_TOL
    # z is counted over the nodes that remain: 2M / N.
    assert info["z"] == pytest.approx(2 * len(atoms.calc.bonds) / len(atoms), rel=1e-15)
    assert _degrees(atoms).min() >= 2  # no dangling ends, no isolated nodes


def test_cell_and_density(network):
    dim, atoms = network
    L = CASES[dim]["L"]
    assert tuple(atoms.pbc) == (True, True, dim == 3)
    expected = np.diag([L, L, L if dim == 3 else 1.0]).astype(float)
    np.testing.assert_allclose(atoms.cell.array, expected, rtol=1e-14)
    # L^dim packing particles in volume L^dim; rattlers and dilution remove a few.
    assert atoms.info["n_particles"] == L**dim
    assert atoms.info["n_nodes0"] <= L**dim and len(atoms) < atoms.info["n_nodes0"]
    if dim == 2:
        assert np.all(atoms.positions[:, 2] == 0.0)
    assert set(atoms.get_chemical_symbols()) == {"H"}  # display symbol of nodes
    assert np.all(atoms.arrays["body"] == -1)


def test_bond_images(network):
    dim, atoms = network
    d = _vectors(atoms)
    length = np.linalg.norm(d, axis=1)
    # The rest lengths are the built lengths with the stored shifts ...
    np.testing.assert_allclose(atoms.calc.rest_lengths, length, rtol=0, atol=GEOM_TOL)
    # ... and the shift is the short image: a contact of two radii ≤ 0.7 (in
    # packing units) is never longer than ~1.4 mean bond lengths.
    h = atoms.cell.array[:dim, :dim]
    np.testing.assert_allclose(np.linalg.norm(_min_image(d, h), axis=1), length,
                               rtol=0, atol=GEOM_TOL)
    assert length.max() < 1.5 * atoms.info["mean_bond_length"]
    assert atoms.info["mean_bond_length"] == pytest.approx(length.mean(), rel=1e-12)


def test_bend_pairs_every_pair_at_a_node(network):
    _, atoms = network
    calc = atoms.calc
    deg = _degrees(atoms)
    assert len(calc.bend_pairs) == int(np.sum(deg * (deg - 1) // 2))
    b1, b2 = calc.bonds[calc.bend_pairs[:, 0]], calc.bonds[calc.bend_pairs[:, 1]]
    shared = (b1[:, :, None] == b2[:, None, :]).sum(axis=(1, 2))
    assert np.all(shared == 1)
    # Rest angle: unsigned angle between the two segments from the shared node.
    d = _vectors(atoms)
    angles = []
    for (p, q), (i1, j1) in zip(calc.bend_pairs, b1):
        shared_atom = i1 if i1 in calc.bonds[q] else j1
        u = d[p] if calc.bonds[p, 0] == shared_atom else -d[p]
        v = d[q] if calc.bonds[q, 0] == shared_atom else -d[q]
        cross = np.cross(np.pad(u, (0, 3 - len(u))), np.pad(v, (0, 3 - len(v))))
        angles.append(np.arctan2(np.linalg.norm(cross), u @ v))
    np.testing.assert_allclose(calc.rest_angles, angles, rtol=0, atol=GEOM_TOL)


def test_stress_free(network):
    _, atoms = network
    assert abs(atoms.get_potential_energy()) < E_TOL_PER_ATOM * len(atoms)
    assert np.abs(atoms.get_forces()).max() < F_TOL
    for part in ("energy_stretch", "energy_bend", "energy_repulsion"):
        assert abs(atoms.calc.get_property(part, atoms)) < E_TOL_PER_ATOM * len(atoms)


def test_reproducible_and_nested():
    a = packing_network(dim=3, L=6, z=4.0, seed=3)
    b = packing_network(dim=3, L=6, z=4.0, seed=3)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.calc.bonds, b.calc.bonds)
    np.testing.assert_array_equal(a.calc.shifts, b.calc.shifts)
    c = packing_network(dim=3, L=6, z=4.0, seed=4)
    assert len(c) != len(a) or not np.array_equal(c.positions, a.positions)
    # The packing does not depend on z (separate random streams).
    d = packing_network(dim=3, L=6, z=3.5, seed=3)
    assert d.info["z0"] == a.info["z0"]
    assert abs(d.info["z"] - 3.5) <= Z_TOL and len(d) < len(a)


def test_dilute_prunes_to_target():
    # A square lattice (z = 4) diluted to z = 3.
    n = 20
    idx = np.arange(n * n).reshape(n, n)
    bonds = np.concatenate([np.stack([idx.ravel(), np.roll(idx, -1, 0).ravel()], 1),
                            np.stack([idx.ravel(), np.roll(idx, -1, 1).ravel()], 1)])
    nodes, kept, z = dilute(n * n, bonds, 3.0, np.random.default_rng(1))
    deg = np.bincount(bonds[kept].ravel(), minlength=n * n)
    assert np.all(deg[nodes] >= 2) and np.all(deg[~nodes] == 0)
    assert z == pytest.approx(2 * kept.sum() / nodes.sum())
    assert abs(z - 3.0) <= Z_TOL


@pytest.mark.parametrize("kwargs, name", [
    (dict(z=8.5), "z"), (dict(z=2.0), "z"), (dict(z=1.5), "z"), (dict(L=2), "L"),
    (dict(L=6.5), "L"), (dict(dim=4), "dim"), (dict(dim=2, z=5.5), "z"),
])
def test_network_bad_input(kwargs, name):
    args = dict(dim=3, L=6, z=4.0) | kwargs
    with pytest.raises(ValueError, match=name):
        packing_network(**args)


# -- composites ----------------------------------------------------------------------

COMPOSITES = {
    "3d-0.3": dict(dim=3, L=8, z=4.0, phi0=0.3),
    "3d-0.5": dict(dim=3, L=8, z=4.0, phi0=0.5),
    "2d-0.5": dict(dim=2, L=16, z=3.5, phi0=0.5),
}


@pytest.fixture(scope="module", params=list(COMPOSITES))
def composite(request):
    return fiber_network(seed=0, **COMPOSITES[request.param])


def _centres(atoms):
    return np.flatnonzero(atoms.arrays["kind"] == 3)


def test_composite_layout(composite):
    atoms = composite
    body, kind = atoms.arrays["body"], atoms.arrays["kind"]
    centres = _centres(atoms)
    count = atoms.info["n_inclusions"]
    assert count >= 1 and len(centres) == count
    # Nodes, then anchors (merged nodes first), then centres.
    assert np.all(np.diff(kind) >= 0)
    np.testing.assert_array_equal(centres, len(atoms) - count + np.arange(count))
    np.testing.assert_array_equal(body[centres], np.arange(count))
    np.testing.assert_array_equal(atoms.calc.inclusions["centres"], centres)
    assert np.all((body == -1) == (kind == 0))
    symbols = np.array(atoms.get_chemical_symbols())
    # display symbols: nodes H, anchors X, centres the element ase gui draws at r = 2
    assert set(symbols[kind == 0]) == {"H"} and set(symbols[kind == 3]) == {"Ra"}
    assert set(symbols[(kind == 1) | (kind == 2)]) <= {"X"}
    radius = atoms.arrays["radius"]
    assert np.all(radius[centres] == atoms.info["radius"]) and np.all(radius[kind != 3] == 0)


def test_inclusions_placed_without_overlap(composite):
    atoms = composite
    dim = _dim(atoms)
    h = atoms.cell.array[:dim, :dim]
    r = atoms.info["radius"]
    x = atoms.positions[_centres(atoms), :dim]
    for k in range(len(x) - 1):
        d = np.linalg.norm(_min_image(x[k + 1:] - x[k], h), axis=1)
        assert d.min() >= 2 * r - GEOM_TOL
    v = (4 / 3 * np.pi if dim == 3 else np.pi) * r**dim
    volume = atoms.info["L"] ** dim
    assert atoms.info["phi0"] == pytest.approx(len(x) * v / volume, rel=1e-12)
    assert abs(atoms.info["phi0"] - atoms.info["phi0_target"]) <= 0.5 * v / volume


def test_anchors_and_nodes(composite):
    atoms = composite
    dim = _dim(atoms)
    h = atoms.cell.array[:dim, :dim]
    r, smin = atoms.info["radius"], atoms.info["min_segment"]
    body, kind = atoms.arrays["body"], atoms.arrays["kind"]
    x = atoms.positions[:, :dim]
    centres = _centres(atoms)
    # Anchors sit on their own surface, next to their centre (no image shift:
    # the rigid-body filter uses the plain offsets x_a − x_c).
    anchors = np.flatnonzero(kind == 2)
    dist = np.linalg.norm(x[anchors] - x[centres[body[anchors]]], axis=1)
    np.testing.assert_allclose(dist, r, rtol=0, atol=GEOM_TOL)
    merged = np.flatnonzero(kind == 1)
    dist = np.linalg.norm(x[merged] - x[centres[body[merged]]], axis=1)
    assert np.all(dist > r) and np.all(dist < r + smin)
    assert atoms.info["n_merged"] >= len(merged)
    # No free node inside (or on) any inclusion, nearest image.
    free = np.flatnonzero(kind == 0)
    for c in x[centres]:
        assert np.linalg.norm(_min_image(x[free] - c, h), axis=1).min() > r
    deg = _degrees(atoms)
    assert np.all(deg[free] >= 2)
    assert np.all(deg[anchors] == 1)  # one anchor per cut
    assert np.all(deg[merged] >= 1) and np.all(deg[centres] == 0)


def test_topology_rules(composite):
    atoms = composite
    calc = atoms.calc
    body = atoms.arrays["body"]
    # Bending only at free nodes: the shared atom of every pair has body −1.
    b1, b2 = calc.bonds[calc.bend_pairs[:, 0]], calc.bonds[calc.bend_pairs[:, 1]]
    shared = np.where((b1[:, 0] == b2[:, 0]) | (b1[:, 0] == b2[:, 1]), b1[:, 0], b1[:, 1])
    assert np.all(body[shared] == -1)
    deg_free = _degrees(atoms)[body == -1]
    assert len(calc.bend_pairs) == int(np.sum(deg_free * (deg_free - 1) // 2))
    # No rigid part: no bond between two atoms of one body in the same image.
    bi, bj = body[calc.bonds[:, 0]], body[calc.bonds[:, 1]]
    same = (bi >= 0) & (bi == bj)
    assert not np.any(same & np.all(calc.shifts == 0, axis=1))
    # Shifts are right: every part is at most as long as the network's bonds.
    length = np.linalg.norm(_vectors(atoms), axis=1)
    np.testing.assert_allclose(calc.rest_lengths, length, rtol=0, atol=GEOM_TOL)
    assert length.max() < 1.5 * atoms.info["mean_bond_length"]
    # The short-segment rule: nothing shorter than min_segment is left.
    assert atoms.info["shortest_segment"] == pytest.approx(length.min(), rel=1e-12)
    assert length.min() >= atoms.info["min_segment"]
    assert atoms.info["min_segment"] == pytest.approx(0.1 * atoms.info["mean_bond_length"])


def test_composite_stress_free(composite):
    atoms = composite
    assert abs(atoms.get_potential_energy()) < E_TOL_PER_ATOM * len(atoms)
    assert np.abs(atoms.get_forces()).max() < F_TOL
    for part in ("energy_stretch", "energy_bend", "energy_repulsion"):
        assert abs(atoms.calc.get_property(part, atoms)) < E_TOL_PER_ATOM * len(atoms)


def test_literal_cut_leaves_short_segments():
    literal = fiber_network(z=4.0, phi0=0.3, L=8, dim=3, seed=0, min_segment=0.0)
    default = fiber_network(z=4.0, phi0=0.3, L=8, dim=3, seed=0)
    assert literal.info["n_merged"] == 0 and np.all(literal.arrays["kind"] != 1)
    # Same network and inclusions, so the same cuts; only the short parts differ.
    assert literal.info["n_cut_bonds"] == default.info["n_cut_bonds"]
    assert literal.info["shortest_segment"] < 0.1 * default.info["min_segment"]
    assert default.info["shortest_segment"] >= default.info["min_segment"]
    assert default.info["n_merged"] > 0
    assert abs(literal.get_potential_energy()) < E_TOL_PER_ATOM * len(literal)


def test_unattached_inclusions_only_repel():
    atoms = fiber_network(z=4.0, phi0=0.3, L=8, dim=3, seed=0, attached=False)
    body, kind = atoms.arrays["body"], atoms.arrays["kind"]
    assert set(np.unique(kind)) == {0, 3}
    centres = _centres(atoms)
    assert np.all(body[centres] == np.arange(len(centres))) and np.all(body[kind == 0] == -1)
    calc = atoms.calc
    assert _degrees(atoms)[kind == 0].min() >= 2
    # No bond meets an inclusion: the closest point of each segment is outside.
    h = atoms.cell.array
    p = atoms.positions[calc.bonds[:, 0]]
    d = _vectors(atoms)
    r = atoms.info["radius"]
    for c in atoms.positions[centres]:
        w = _min_image(p - c, h)
        t = np.clip(-np.einsum("bc,bc->b", w, d) / np.einsum("bc,bc->b", d, d), 0, 1)
        assert np.linalg.norm(w + t[:, None] * d, axis=1).min() > r
    assert abs(atoms.get_potential_energy()) < E_TOL_PER_ATOM * len(atoms)


def test_no_inclusions():
    atoms = fiber_network(z=4.0, phi0=0.0, L=6, dim=3, seed=0)
    assert np.all(atoms.arrays["body"] == -1) and atoms.calc.inclusions is None
    assert atoms.info["n_inclusions"] == 0 and atoms.info["phi0"] == 0.0
    bare = packing_network(dim=3, L=6, z=4.0, seed=0)
    np.testing.assert_array_equal(atoms.positions, bare.positions)
    np.testing.assert_array_equal(atoms.calc.bonds, bare.calc.bonds)


@pytest.mark.parametrize("kwargs, name", [
    (dict(phi0=-0.1), "phi0"), (dict(phi0=PHI_MAX[3] + 0.01), "phi0"),
    (dict(dim=2, L=12, z=3.5, phi0=PHI_MAX[2] + 0.01), "phi0"),
    (dict(radius=0.0), "radius"), (dict(radius=3.0), "radius"),
    (dict(min_segment=-1.0), "min_segment"), (dict(z=8.5), "z"), (dict(z=2.0), "z"),
    (dict(L=2), "L"), (dict(seed=-1), "seed"), (dict(seed=1.5), "seed"),
    (dict(attached="no"), "attached"),
])
def test_composite_bad_input(kwargs, name):
    args = dict(z=4.0, phi0=0.3, L=6, dim=3) | kwargs
    with pytest.raises(ValueError, match=name):
        fiber_network(**args)


@pytest.mark.parametrize("dim", [2, 3])
def test_a_small_box_without_inclusions_needs_no_radius_below_half_of_it(dim):
    """fiber_network(L=4, phi0=0) refused the (unused) default radius 2 = L/2 in 0.7."""
    atoms = fiber_network(z=4.0 if dim == 3 else 3.5, phi0=0.0, L=4, dim=dim, seed=0)
    assert atoms.info["n_inclusions"] == 0 and len(atoms.calc.bonds) > 0
    with pytest.raises(ValueError, match="radius"):  # with inclusions it still must be < L/2
        fiber_network(z=4.0, phi0=0.3, L=4, dim=3, seed=0)


def test_equilibrated_placement_leaves_no_touching_inclusions():
    # Radius growth ends with spheres touching; hard-sphere Monte Carlo moves them apart
    # without overlap (3D, φ0 = 0.5, 50 spheres of radius 2 in a box of side 15).
    from asestiff.structures.inclusions import _min_image, place_inclusions

    cell = np.diag([15.0, 15.0, 15.0])
    inv = np.linalg.inv(cell)

    def gaps(c):
        out = []
        for k in range(len(c)):
            d, _ = _min_image(np.delete(c, k, axis=0) - c[k], cell, inv)
            out.append(np.sqrt((d**2).sum(axis=1)).min() - 4.0)
        return np.array(out)

    grown, m1 = place_inclusions(cell, 3, 50, 2.0, np.random.default_rng(0), placement="growth")
    eq, m2 = place_inclusions(cell, 3, 50, 2.0, np.random.default_rng(0),
                              placement="equilibrated")
    assert (m1, m2) == ("growth", "equilibrated")
    g1, g2 = gaps(grown[:, :3]), gaps(eq[:, :3])
    assert g2.min() >= 0 and np.all((eq[:, :3] >= 0) & (eq[:, :3] < 15.0))
    assert (g1 < 4e-3).sum() > 20 and (g2 < 4e-3).sum() < 10
    again, _ = place_inclusions(cell, 3, 50, 2.0, np.random.default_rng(0),
                                placement="equilibrated")
    np.testing.assert_array_equal(again, eq)  # reproducible by seed


def test_the_old_package_name_is_a_warned_alias():
    """asestiff ≤ 0.8's ``asestiff.build`` (renamed ``asestiff.structures``: tools skip
    folders named build) still imports, submodules included, with a DeprecationWarning."""
    import importlib
    import sys
    import warnings

    import asestiff.structures
    import asestiff.structures.network
    import asestiff.structures.inclusions

    sys.modules.pop("asestiff.build", None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        old = importlib.import_module("asestiff.build")
    assert any(issubclass(w.category, DeprecationWarning) for w in caught)
    assert old.fiber_network is asestiff.structures.fiber_network
    from asestiff.build.inclusions import fiber_network
    from asestiff.build.network import packing_network
    assert fiber_network is asestiff.structures.inclusions.fiber_network
    assert packing_network is asestiff.structures.network.packing_network
