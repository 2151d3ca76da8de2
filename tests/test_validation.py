"""Bad input is rejected with a ``ValueError`` naming the argument, before any kernel.

Issue 11: meaningless parameters (item 3), 2D samples given ``pbc = True``
and 2D/3D mismatches (item 4), array entry points that reached numba kernels
unchecked and aborted the process or gave wrong numbers (item 6), and cells
so thin or nearly singular that the pair search exhausted memory (item 7).
"""

import numpy as np
import pytest
from conftest import make_atoms, rope_system
from test_fiber_calculator import random_network

from asestiff import FiberCalculator, RopeCalculator, UniaxialCompression, rope_packing
from asestiff.calculators.fiber import bend_triples, rest_geometry
from asestiff.kernels.neighbors import (MAX_SCAN, MAX_TABLE, bin_layout, centre_pairs,
                                        max_displacement_sq, pair_search, shift_offsets)


def _x(atoms):
    dim = 3 if atoms.pbc[2] else 2
    return np.ascontiguousarray(atoms.positions[:, :dim]), atoms.cell.array


# -- item 3: parameters -------------------------------------------------------------------

@pytest.fixture(scope="module")
def sample():
    return rope_packing(2, 30, 0.6, seed=0)


@pytest.mark.parametrize("kwargs, name", [
    (dict(fmax=np.inf), "fmax"), (dict(fmax=np.nan), "fmax"), (dict(fmax=-1e-9), "fmax"),
    (dict(fmax="1e-9"), "fmax"),
    (dict(energy_threshold=np.inf), "energy_threshold"),
    (dict(energy_threshold=np.nan), "energy_threshold"),
    (dict(energy_threshold=0.0), "energy_threshold"),
    (dict(max_iter=0), "max_iter"), (dict(max_iter=2.5), "max_iter"),
    (dict(max_iter=np.inf), "max_iter"), (dict(max_iter=np.nan), "max_iter"),
    (dict(d_eps=-np.inf), "d_eps"), (dict(d_eps=np.nan), "d_eps"), (dict(d_eps=-1.5), "d_eps"),
    (dict(eps_max=np.nan), "eps_max"), (dict(eps_max=-np.inf), "eps_max"),
    (dict(eps_max=-0.001), "eps_max"),
    (dict(refine=-1), "refine"), (dict(refine=1.5), "refine"),
    (dict(steps_after_jamming=-1), "steps_after_jamming"),
    (dict(coarsen=0), "coarsen"), (dict(coarsen=np.inf), "coarsen"),
    (dict(memory=0), "memory"),
    (dict(decide_safety=np.inf), "decide_safety"), (dict(decide_safety=0.5), "decide_safety"),
    (dict(decide_safety=np.nan), "decide_safety"),
    (dict(floppy_fraction=np.nan), "floppy_fraction"),
    (dict(repulsion_share=np.nan), "repulsion_share"),
    (dict(decide="yes"), "decide"),
])
def test_compression_parameters(sample, kwargs, name):
    with pytest.raises(ValueError, match=name):
        UniaxialCompression(sample, **kwargs)


def test_compression_accepts_integral_floats(sample):
    comp = UniaxialCompression(sample, max_iter=2e5, refine=4.0, coarsen=np.int64(2))
    assert comp.max_iter == 200_000 and comp.refine == 4 and comp.coarsen == 2


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf, -1.0, "x", None])
@pytest.mark.parametrize("make, name", [
    ("rope", "mu"), ("rope", "mu_p"), ("rope", "lambda_c"), ("rope", "skin"),
    ("fiber", "mu"), ("fiber", "kappa"), ("fiber", "mu_R"), ("fiber", "skin"),
])
def test_set_rejects_non_finite_and_negative(make, name, value):
    calc = (RopeCalculator([1.0, 1.0], [[0, 1]], [2.0]) if make == "rope"
            else FiberCalculator([[0, 1]], [1.0]))
    before = dict(calc.parameters)
    with pytest.raises(ValueError, match=name):
        calc.set(**{name: value})
    assert dict(calc.parameters) == before  # nothing half-set


def test_rope_rest_length_bounds(dim):
    x = np.array([[5.0, 5.0, 5.0], [7.0, 5.0, 5.0]])[:, :dim]
    atoms = make_atoms(x, 20.0 * np.eye(dim))
    with pytest.raises(ValueError, match="rest_lengths"):
        RopeCalculator([0.5, 0.5], [[0, 1]], [5e-324])
    # The smallest accepted rest length gives a huge but finite energy ...
    atoms.calc = RopeCalculator([0.5, 0.5], [[0, 1]], [1e-300])
    e = atoms.get_potential_energy()
    assert np.isfinite(e) and e == pytest.approx(0.5 * 1e-5 * 2.0**2 / 1e-300, rel=1e-12)
    # ... but moduli that make μ / (λ_c ℓ_0) overflow are rejected at evaluation.
    for change in (dict(mu=1e10), dict(lambda_c=1e-20)):
        atoms.calc = RopeCalculator([0.5, 0.5], [[0, 1]], [1e-300])
        atoms.calc.set(**change)
        with pytest.raises(ValueError, match="rest_lengths"):
            atoms.get_potential_energy()


def test_radii_too_small_for_mu_p():
    atoms = make_atoms(np.array([[1.0, 1.0], [1.0, 1.0 + 1e-200]]), 5.0 * np.eye(2))
    atoms.calc = RopeCalculator([1e-200, 1e-200], np.zeros((0, 2), int), [])
    with pytest.raises(ValueError, match="radii"):
        atoms.get_potential_energy()


def test_fiber_rest_length_bounds():
    atoms = make_atoms(np.array([[1.0, 1.0], [2.0, 1.0], [2.0, 2.0]]), 6.0 * np.eye(2))
    atoms.calc = FiberCalculator([[0, 1], [1, 2]], [1e-300, 1.0], bend_pairs=[[0, 1]],
                                 rest_angles=[1.0], mu=1e10)
    with pytest.raises(ValueError, match="rest_lengths"):
        atoms.get_potential_energy()


# -- item 4: 2D samples and dimension mismatches ----------------------------------------------

def test_2d_sample_with_pbc_true_is_rejected():
    atoms = rope_packing(2, 30, 0.6, seed=0)
    e2d = atoms.get_potential_energy()
    bad = atoms.copy()
    bad.calc = RopeCalculator(atoms.calc.radii, atoms.calc.ropes, atoms.calc.rest_lengths,
                              atoms.calc.shifts)
    bad.pbc = True
    with pytest.raises(ValueError, match="looks like a 2D sample"):
        bad.get_potential_energy()
    # The same sample in a cell thick enough for no self-overlap is a valid 3D
    # monolayer, with the energy of the 2D sample (no term crosses z).
    thick = bad.copy()
    thick.calc = bad.calc.copy()
    cell = thick.cell.array.copy()
    cell[2, 2] = 10.0
    thick.set_cell(cell)
    assert thick.get_potential_energy() == pytest.approx(e2d, rel=1e-12, abs=1e-30)


def test_2d_network_with_inclusions_and_pbc_true_is_rejected():
    atoms = random_network(2)
    atoms.get_potential_energy()
    bad = atoms.copy()
    bad.calc = FiberCalculator(atoms.calc.bonds, atoms.calc.rest_lengths, atoms.calc.shifts,
                               atoms.calc.bend_pairs, atoms.calc.rest_angles,
                               inclusions=atoms.calc.inclusions)
    bad.pbc = True
    with pytest.raises(ValueError, match="2D sample"):
        bad.get_potential_energy()


def test_array_entry_points_keep_the_dimension(dim):
    atoms = rope_system(dim, n=20, seed=1)
    calc = atoms.calc
    x, cell = _x(atoms)
    calc.evaluate(x, cell)
    other = 5 - dim
    x_other = np.zeros((len(x), other))
    x_other[:, :min(dim, other)] = x[:, :min(dim, other)]
    cell_other = np.eye(3) * 10.0 if other == 3 else np.diag([10.0, 10.0, 1.0])
    for method in (calc.evaluate, calc.hessian, calc.affine_response):
        with pytest.raises(ValueError, match=f"{dim}D system"):
            method(np.ascontiguousarray(x_other), cell_other)
    # An (N, 3) array in a 2D-shaped cell, for a fresh calculator: caught as well.
    if dim == 2:
        fresh = calc.copy()
        fresh._s_ref = None
        x3 = np.zeros((len(x), 3))
        x3[:, :2] = x
        with pytest.raises(ValueError, match="2D sample"):
            fresh.evaluate(x3, cell)


# -- item 6: array entry points -----------------------------------------------------------------

def _systems(dim):
    rope = rope_system(dim, n=20, seed=1)
    fiber = random_network(dim)
    return [rope, fiber]


@pytest.mark.parametrize("kind", [0, 1], ids=["rope", "fiber"])
def test_calculator_arrays_are_checked(dim, kind):
    atoms = _systems(dim)[kind]
    calc = atoms.calc
    x, cell = _x(atoms)
    good = calc.evaluate(x, cell, stress=True)
    n = len(x)
    bad_inputs = [
        (x[:-1], cell, "x_nc"), (np.vstack([x, x[:1]]), cell, "x_nc"),
        (np.zeros((n, 1)), cell, "x_nc"), (np.zeros((n, 4)), cell, "x_nc"),
        (x.astype(np.float32), cell, "x_nc"), (x.astype(np.int64), cell, "x_nc"),
        (x.tolist(), cell, "x_nc"), (x.ravel(), cell, "x_nc"),
        (np.where(np.arange(n)[:, None] == 3, np.nan, x), cell, "x_nc"),
        (x, cell[:2, :2], "cell"), (x, cell.ravel(), "cell"),
        (x, np.where(np.eye(3, dtype=bool), np.nan, cell), "cell"),
        (x, np.diag([10.0, 10.0, 0.0]) if dim == 3 else np.diag([10.0, 0.0, 1.0]), "cell"),
    ]
    for method in (calc.evaluate, calc.hessian, calc.affine_response):
        for xb, cb, name in bad_inputs:
            with pytest.raises(ValueError, match=name):
                method(xb, cb)
    # The Verlet list's public rebuild and the image flags check as well.
    for xb, cb, name in bad_inputs[:9]:
        with pytest.raises(ValueError, match=name):
            calc.verlet.rebuild(xb, cb)
    with pytest.raises(ValueError, match="x_nc"):
        calc.image_flags_at(x[:-1], cell)
    # Non-contiguous input is accepted and gives the same numbers.
    wide = np.zeros((n, 2 * dim))
    wide[:, ::2] = x
    strided = wide[:, ::2]
    assert not strided.flags.c_contiguous
    out = calc.evaluate(strided, cell, stress=True)
    assert out["energy"] == good["energy"]
    np.testing.assert_array_equal(out["forces"], good["forces"])
    assert calc.evaluate(np.asfortranarray(x), cell)["energy"] == good["energy"]


def test_pair_search_checks_its_arrays(dim):
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 10, (50, dim))
    h = 10.0 * np.eye(dim)
    r = np.full(50, 0.5)
    i, j, s = pair_search(x, h, r, 0.3)
    assert len(i) > 0 and s.shape == (len(i), dim)
    # Lists and integer arrays are converted, the same pairs found.
    i2, _, _ = pair_search(x.tolist(), h.astype(int), r.tolist(), 0.3)
    np.testing.assert_array_equal(i, i2)
    for args, name in [((x, h, r[:-1], 0.3), "cutoff_n"), ((x, h, -r, 0.3), "cutoff_n"),
                       ((x, h, r, -0.1), "skin"), ((x, h, r, np.nan), "skin"),
                       ((x, np.eye(3 if dim == 2 else 2), r, 0.3), "cell"),
                       ((x[:, :1], h, r, 0.3), "x_nc"),
                       ((np.where(x > 9.9, np.nan, x), h, r, 0.3), "x_nc"),
                       ((x.astype(complex), h, r, 0.3), "x_nc"),
                       ((x + 1e18, h, r, 0.3), "x_nc"),
                       ((x, np.zeros((dim, dim)), r, 0.3), "cell")]:
        with pytest.raises(ValueError, match=name):
            pair_search(*args)
    # Zero cutoff: nothing to find, no division by zero.
    assert len(pair_search(x, h, np.zeros(50), 0.0)[0]) == 0


def test_other_neighbour_helpers_check_their_arrays():
    x = np.random.default_rng(1).uniform(0, 5, (6, 3))
    h = 5.0 * np.eye(3)
    body = np.array([-1, -1, 0, -1, -1, 1])
    i, j, s, thr = centre_pairs(x, np.array([2, 5]), np.array([1.0, 1.0]), body, h, 0.3, True)
    assert np.all(i != j)
    for args, name in [((x, np.array([2, 6]), np.ones(2), body, h, 0.3, True), "centres_k"),
                       ((x, np.array([2, 5]), np.ones(3), body, h, 0.3, True), "radii_k"),
                       ((x, np.array([2, 5]), np.ones(2), body[:-1], h, 0.3, True), "body_n"),
                       ((x, np.array([2, 5]), np.ones(2), body + 2, h, 0.3, True), "body_n"),
                       ((x, np.array([2.0, 5.0]), np.ones(2), body, h, 0.3, True), "centres_k")]:
        with pytest.raises(ValueError, match=name):
            centre_pairs(*args)
    with pytest.raises(ValueError, match="shift_pc"):
        shift_offsets(np.zeros((4, 3), np.int64), np.eye(2))
    with pytest.raises(ValueError, match="shift_pc"):
        shift_offsets(np.zeros((4, 3)), np.eye(3))
    with pytest.raises(ValueError, match="x0_nc"):
        max_displacement_sq(x, x[:-1])
    assert np.isnan(max_displacement_sq(np.where(x > 4, np.nan, x), x))


def test_rest_geometry_and_bend_triples_check_their_arrays():
    atoms = random_network(3, perturb=False)
    calc = atoms.calc
    args = [atoms.positions, atoms.cell.array, calc.bonds, calc.shifts, calc.bend_pairs]
    rest, angles = rest_geometry(*args)
    np.testing.assert_allclose(rest, calc.rest_lengths, rtol=1e-12)
    # 2D systems may pass their in-plane columns only.
    net2 = random_network(2, perturb=False)
    c2 = net2.calc
    r2, a2 = rest_geometry(net2.positions[:, :2], net2.cell.array, c2.bonds, c2.shifts,
                           c2.bend_pairs)
    np.testing.assert_allclose(r2, c2.rest_lengths, rtol=1e-12)
    np.testing.assert_allclose(a2, c2.rest_angles, rtol=1e-12)
    n, m = len(atoms), len(calc.bonds)
    cases = [(0, atoms.positions[:, :1], "positions"), (0, np.full((n, 3), np.nan), "positions"),
             (1, np.eye(2), "cell"), (2, calc.bonds + n, "bonds"),
             (2, calc.bonds[:, :1], "bonds"), (3, calc.shifts[:-1], "shifts"),
             (4, calc.bend_pairs + m, "bend_pairs"), (4, -calc.bend_pairs - 1, "bend_pairs")]
    for k, value, name in cases:
        bad = list(args)
        bad[k] = value
        with pytest.raises(ValueError, match=name):
            rest_geometry(*bad)
    with pytest.raises(ValueError, match="bend_pairs"):
        bend_triples(calc.bonds, calc.shifts, calc.bend_pairs + m)
    with pytest.raises(ValueError, match="shifts"):
        bend_triples(calc.bonds, calc.shifts[:, :2], calc.bend_pairs)


# -- item 7: thin and nearly singular cells -----------------------------------------------------

def _thinned(cell, dim, kind):
    cell = cell.copy()
    if kind == "thin":  # the last lattice vector shrunk to 1e-6 of its length
        cell[dim - 1] *= 1e-6
    else:  # nearly singular: the last vector in the plane of the others, to 1e-9
        cell[dim - 1] = cell[:dim - 1].sum(axis=0) + 1e-9 * cell[dim - 1]
    return cell


@pytest.mark.parametrize("kind", ["thin", "singular"])
@pytest.mark.parametrize("skin", [0.3, 0.0])
def test_thin_or_singular_cells_raise(dim, kind, skin):
    atoms = rope_system(dim, n=30, seed=2)
    atoms.calc.set(skin=skin)
    atoms.get_potential_energy()
    atoms.set_cell(_thinned(atoms.cell.array, dim, kind), scale_atoms=True)
    with pytest.raises(ValueError, match="cell"):
        atoms.get_potential_energy()
    x, cell = _x(atoms)
    with pytest.raises(ValueError, match="cell"):
        pair_search(x, cell[:dim, :dim], atoms.calc.radii, skin)


def test_fiber_thin_cell_raises(dim):
    atoms = random_network(dim)
    atoms.get_potential_energy()
    atoms.set_cell(_thinned(atoms.cell.array, dim, "thin"), scale_atoms=True)
    with pytest.raises(ValueError, match="cell"):
        atoms.get_potential_energy()


def test_bin_layout_bounds():
    # Many particles in a big box: bins are coarsened until the table fits.
    nb, reach = bin_layout(1000.0 * np.eye(3), 2.3, 10**7)
    assert np.prod(nb) * np.prod(2 * reach + 1) <= MAX_TABLE
    # A small box that needs a few images per particle is searched ...
    nb, reach = bin_layout(1.0 * np.eye(3), 2.3, 3)
    assert np.all(nb == 1) and np.prod(2 * reach + 1) <= MAX_SCAN
    # ... one that needs more than MAX_SCAN is refused, naming the cell.
    with pytest.raises(ValueError, match="cell"):
        bin_layout(np.diag([10.0, 10.0, 1e-3]), 2.3, 100)


def test_points_and_lines_in_a_thin_3d_cell_are_not_called_2d():
    """Only a sheet of particles is taken for a 2D sample: one particle, or all at one
    point, in a small 3D box meet their own images as periodic physics demands."""
    for x in (np.array([[0.5, 0.5, 0.5]]), np.full((3, 3), 0.5)):
        atoms = make_atoms(x, 1.5 * np.eye(3))
        atoms.calc = RopeCalculator(np.ones(len(x)), np.zeros((0, 2), int), [])
        assert atoms.get_potential_energy() > 0


@pytest.mark.parametrize("kwargs, name", [
    (dict(seed=-1), "seed"), (dict(seed=1.5), "seed"), (dict(radii=-np.ones(20)), "radii"),
    (dict(radii=np.ones(3)), "radii"), (dict(mu=-1.0), "mu"), (dict(mu_p=np.nan), "mu_p"),
    (dict(growth_steps=0), "growth_steps"), (dict(dim=3, n=4), "n = 4")])
def test_rope_packing_names_the_bad_argument(kwargs, name):
    """Before the growth's work where it can (the calculator's own parameter checks)."""
    args = dict(dim=2, n=20, phi0=0.5, seed=0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        rope_packing(**args)
