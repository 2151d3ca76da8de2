"""Cell geometry (asestiff.cell) and sample builders (asestiff.structures)."""

import numpy as np
import pytest
from ase import Atoms
from hypothesis import given, settings, strategies as st

from conftest import make_atoms

from asestiff import apply_strain, deformation_gradient
from asestiff.structures import delaunay_ropes, random_packing
from asestiff.structures.packing import box_length, default_radii
from asestiff.cell import (
    cell_volume,
    check_strain,
    reduced_cell,
    strained_cell,
    system_dimension,
)

#: Products and inverses of O(1) 3x3 matrices: a few ulp.
LINALG_RTOL = 1e-13


# -- deformation gradient ---------------------------------------------------------------

def test_deformation_gradient_3d():
    lam = deformation_gradient(0.3, -0.2, 3)
    expected = np.array([[1, 0, 0.3 * 0.8], [0, 1, 0], [0, 0, 0.8]])
    np.testing.assert_allclose(lam, expected, rtol=LINALG_RTOL, atol=0)
    # S(γ) · U(ε) by definition.
    s = np.eye(3)
    s[0, 2] = 0.3
    np.testing.assert_allclose(lam, s @ np.diag([1, 1, 0.8]), rtol=LINALG_RTOL, atol=0)


def test_deformation_gradient_2d():
    lam = deformation_gradient(-0.5, 0.1, 2)
    s = np.array([[1.0, -0.5], [0.0, 1.0]])
    np.testing.assert_allclose(lam, s @ np.diag([1.0, 1.1]), rtol=LINALG_RTOL, atol=0)


def test_strained_cell_is_cell0_lambda_t(dim):
    cell0 = np.diag([3.0, 4.0, 5.0 if dim == 3 else 1.0])
    cell = strained_cell(cell0, -0.25, 0.5, dim)
    lam = deformation_gradient(0.5, -0.25, dim)
    np.testing.assert_allclose(cell[:dim, :dim], cell0[:dim, :dim] @ lam.T, rtol=LINALG_RTOL)
    if dim == 2:
        np.testing.assert_array_equal(cell[2], [0, 0, 1])
    # Uniaxial axis is the last periodic one; its length shrinks by 1 + ε.
    assert cell_volume(cell, dim) == pytest.approx(0.75 * cell_volume(cell0, dim), rel=LINALG_RTOL)


@pytest.mark.parametrize("eps", [-1.0, -1.5, np.nan, np.inf])
def test_bad_eps_rejected(eps):
    with pytest.raises(ValueError, match="eps"):
        check_strain(eps)
    with pytest.raises(ValueError, match="eps"):
        deformation_gradient(0.0, eps)
    atoms = random_packing(3, 4, 0.3, 0)
    with pytest.raises(ValueError, match="eps"):
        apply_strain(atoms, eps)


def test_bad_gamma_and_dim_rejected():
    with pytest.raises(ValueError, match="gamma"):
        check_strain(0.0, np.nan)
    with pytest.raises(ValueError, match="dim"):
        deformation_gradient(0.0, 0.0, 4)


# -- apply_strain ---------------------------------------------------------------------------

def test_apply_strain_moves_positions_affinely(dim):
    atoms = random_packing(dim, 30, 0.5, 1)
    x0 = atoms.positions.copy()
    cell0 = atoms.cell.array.copy()
    apply_strain(atoms, -0.1, 0.2)
    lam = np.eye(3)
    lam[:dim, :dim] = deformation_gradient(0.2, -0.1, dim)
    np.testing.assert_allclose(atoms.cell.array, cell0 @ lam.T, rtol=LINALG_RTOL, atol=1e-14)
    np.testing.assert_allclose(atoms.positions, x0 @ lam.T, rtol=LINALG_RTOL, atol=1e-12)
    np.testing.assert_array_equal(atoms.info["reference_cell"], cell0)
    if dim == 2:
        assert np.all(atoms.positions[:, 2] == 0)


def test_apply_strain_increments_keep_nonaffine_displacements(dim):
    """Total strains are measured from the reference cell; each call maps the
    current positions by the increment only."""
    atoms = random_packing(dim, 20, 0.5, 2)
    cell0 = atoms.cell.array.copy()
    apply_strain(atoms, -0.1)
    kick = np.zeros(3)
    kick[0] = 0.37
    atoms.positions[0] += kick  # a "relaxation" step
    x1 = atoms.positions.copy()
    apply_strain(atoms, -0.2, 0.1)
    np.testing.assert_allclose(atoms.cell.array, strained_cell(cell0, -0.2, 0.1, dim),
                               rtol=LINALG_RTOL, atol=1e-14)
    # increment = Λ(0.1, -0.2) Λ(0, -0.1)^-1
    inc = deformation_gradient(0.1, -0.2, dim) @ np.linalg.inv(deformation_gradient(0.0, -0.1, dim))
    np.testing.assert_allclose(atoms.positions[:, :dim], x1[:, :dim] @ inc.T, rtol=LINALG_RTOL,
                               atol=1e-12)
    # Straining back to zero restores the reference cell.
    apply_strain(atoms, 0.0)
    np.testing.assert_allclose(atoms.cell.array, cell0, rtol=LINALG_RTOL, atol=1e-14)


def test_apply_strain_explicit_reference_cell():
    atoms = random_packing(3, 10, 0.4, 3)
    ref = atoms.cell.array * 2.0
    cell = apply_strain(atoms, -0.5, 0.0, reference_cell=ref)
    np.testing.assert_allclose(cell, ref @ np.diag([1.0, 1.0, 0.5]), rtol=LINALG_RTOL)
    assert "reference_cell" not in atoms.info


def test_apply_strain_rejects_non_periodic():
    atoms = Atoms("X2", positions=[[0, 0, 0], [1, 0, 0]], cell=np.eye(3) * 5, pbc=False)
    with pytest.raises(ValueError, match="pbc"):
        apply_strain(atoms, -0.1)


# -- system_dimension / volume -------------------------------------------------------------

def test_system_dimension():
    assert system_dimension(np.eye(3), (True, True, True)) == 3
    assert system_dimension(np.eye(3), (True, True, False)) == 2
    assert system_dimension(np.eye(3), True) == 3
    with pytest.raises(ValueError, match="pbc"):
        system_dimension(np.eye(3), (False, False, False))
    with pytest.raises(ValueError, match="pbc"):
        system_dimension(np.eye(3), (True, False, True))
    bad = np.eye(3)
    bad[2] = (0, 0, 2)
    with pytest.raises(ValueError, match="cell"):
        system_dimension(bad, (True, True, False))
    bad = np.eye(3)
    bad[0, 2] = 0.5
    with pytest.raises(ValueError, match="cell"):
        system_dimension(bad, (True, True, False))
    with pytest.raises(ValueError, match="cell"):
        system_dimension(np.zeros((3, 3)), True)
    with pytest.raises(ValueError, match="cell"):
        system_dimension(np.full((3, 3), np.nan), True)


def test_cell_volume_is_positive_area_in_2d():
    cell = np.array([[2.0, 0, 0], [1.0, -3.0, 0], [0, 0, 1]])
    assert cell_volume(cell, 2) == pytest.approx(6.0, rel=LINALG_RTOL)
    assert cell_volume(cell, 3) == pytest.approx(6.0, rel=LINALG_RTOL)


# -- reduced_cell ------------------------------------------------------------------------------

@pytest.mark.parametrize("gamma", [-1.0, -0.7, 0.0, 0.49, 1.0, 3.0])
def test_reduced_cell_spans_the_same_lattice(dim, gamma):
    cell = strained_cell(np.diag([4.0, 5.0, 6.0 if dim == 3 else 1.0]), -0.3, gamma, dim)
    reduced, transform = reduced_cell(cell, dim)
    h = cell[:dim, :dim]
    assert transform.dtype.kind == "i"
    assert abs(round(np.linalg.det(transform))) == 1
    # (reduced == transform @ h holds by construction, so checking it tests nothing.)
    # What can fail: the basis must actually be reduced. The shortest nonzero
    # lattice vector (brute force over n @ h, |n_k| <= 6, enough for |γ| <= 3 here)
    # is a combination of the reduced rows with coefficients in {-1, 0, 1} (in 2D a
    # Lagrange-Gauss basis has it as a row); an unreduced sheared basis needs
    # larger coefficients.
    grid = np.array(np.meshgrid(*[np.arange(-6, 7)] * dim)).reshape(dim, -1).T
    grid = grid[np.any(grid != 0, axis=1)]
    shortest = np.min(np.linalg.norm(grid @ h, axis=1))
    small = np.array(np.meshgrid(*[np.arange(-1, 2)] * dim)).reshape(dim, -1).T
    small = small[np.any(small != 0, axis=1)]
    assert np.min(np.linalg.norm(small @ reduced, axis=1)) == pytest.approx(shortest,
                                                                            rel=LINALG_RTOL)
    if dim == 2:
        a, b = reduced
        assert a @ a <= b @ b * (1 + 1e-12) and abs(a @ b) <= 0.5 * (a @ a) * (1 + 1e-12)
        assert np.linalg.norm(a) == pytest.approx(shortest, rel=LINALG_RTOL)
    # Orthogonality defect ∏|b_k| / V: at most 2/√3 for a Gauss-reduced 2D basis; the
    # sheared orthorhombic 3D lattices here reduce to ≤ 1.11 (measured), while the
    # unreduced cells reach 1.41 (γ = ±1) and 3.16 (γ = 3).
    defect = np.prod(np.linalg.norm(reduced, axis=1)) / abs(np.linalg.det(reduced))
    assert defect <= 2.0 / np.sqrt(3.0) + 1e-12
    # And the original basis is an integer combination of the reduced one.
    back = h @ np.linalg.inv(reduced)
    np.testing.assert_allclose(back, np.rint(back), rtol=0, atol=1e-9)
    # Reduced vectors are never longer than the shortest lattice vector needs:
    # the perpendicular widths of the reduced cell are at least those of the
    # original (the pair search relies on this to scan few bins).
    def widths(m):
        return 1.0 / np.linalg.norm(np.linalg.inv(m), axis=0)

    assert np.all(np.sort(widths(reduced)) >= np.sort(widths(h)).min() * (1 - 1e-12))
    assert abs(np.linalg.det(reduced)) == pytest.approx(abs(np.linalg.det(h)), rel=LINALG_RTOL)


def test_unit_shear_reduces_to_the_unsheared_box(dim):
    cell0 = np.diag([5.0, 5.0, 5.0 if dim == 3 else 1.0])
    for gamma in (1.0, -1.0):
        reduced, _ = reduced_cell(strained_cell(cell0, 0.0, gamma, dim), dim)
        # Same lattice as the square/cubic box: rows are ±(axis vectors).
        np.testing.assert_allclose(np.sort(np.abs(reduced).ravel()),
                                   np.sort(np.abs(cell0[:dim, :dim]).ravel()), atol=1e-12)


# -- build ----------------------------------------------------------------------------------------

def test_random_packing_reproducible_and_correct(dim):
    a = random_packing(dim, 50, 0.55, seed=4)
    b = random_packing(dim, 50, 0.55, seed=4)
    c = random_packing(dim, 50, 0.55, seed=5)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert not np.array_equal(a.positions, c.positions)
    radii = a.arrays["radii"]
    np.testing.assert_array_equal(radii, default_radii(dim, 50))
    unit = np.pi if dim == 2 else 4.0 * np.pi / 3.0
    volume = cell_volume(a.cell.array, dim)
    assert np.sum(unit * radii**dim) / volume == pytest.approx(0.55, rel=LINALG_RTOL)
    assert system_dimension(a.cell.array, a.pbc) == dim
    if dim == 2:
        assert np.all(a.positions[:, 2] == 0)
        assert sorted(set(radii)) == [1.0, 1.4] and np.sum(radii == 1.0) == 25
    else:
        assert np.all(radii == 1.0)
    frac = a.get_scaled_positions(wrap=False)[:, :dim]
    assert np.all((frac >= 0) & (frac < 1))


@pytest.mark.parametrize("phi", [0.0, 1.0, -0.1, 1.5])
def test_random_packing_bad_phi(phi):
    with pytest.raises(ValueError, match="phi"):
        random_packing(3, 10, phi, 0)
    with pytest.raises(ValueError, match="phi"):
        box_length(np.ones(3), phi, 3)


def test_random_packing_bad_n_and_radii():
    with pytest.raises(ValueError, match="n"):
        random_packing(3, 0, 0.5, 0)
    with pytest.raises(ValueError, match="radii"):
        random_packing(3, 5, 0.5, 0, radii=np.ones(4))
    with pytest.raises(ValueError, match="dim"):
        random_packing(4, 5, 0.5, 0)


def test_random_packing_single_particle(dim):
    """One particle: the box has the requested packing fraction, the particle lies
    inside it (z = 0 in 2D), and the seed decides where."""
    atoms = random_packing(dim, 1, 0.3, 0)
    assert len(atoms) == 1
    assert system_dimension(atoms.cell.array, atoms.pbc) == dim
    radii = atoms.arrays["radii"]
    np.testing.assert_array_equal(radii, default_radii(dim, 1))
    unit = np.pi if dim == 2 else 4.0 * np.pi / 3.0
    assert unit * radii[0] ** dim / cell_volume(atoms.cell.array, dim) == pytest.approx(
        0.3, rel=LINALG_RTOL)
    frac = atoms.get_scaled_positions(wrap=False)[0, :dim]
    assert np.all((frac >= 0) & (frac < 1))
    if dim == 2:
        assert atoms.positions[0, 2] == 0.0
    np.testing.assert_array_equal(atoms.positions, random_packing(dim, 1, 0.3, 0).positions)
    assert not np.allclose(atoms.positions, random_packing(dim, 1, 0.3, 1).positions)


def _delaunay_checks(atoms, dim, ropes, shifts, rest):
    n = len(atoms)
    assert ropes.dtype == np.int64 and shifts.dtype == np.int64
    assert ropes.shape[1] == 2 and shifts.shape == (len(ropes), 3)
    assert np.all(shifts[:, dim:] == 0)
    assert np.all(ropes[:, 0] < ropes[:, 1])
    keys = {(i, j, *s) for (i, j), s in zip(ropes.tolist(), shifts.tolist())}
    assert len(keys) == len(ropes), "duplicate ropes"
    # Rest lengths are the rope lengths in the given (unwrapped) positions.
    h = atoms.cell.array[:dim, :dim]
    x = atoms.positions[:, :dim]
    vec = x[ropes[:, 1]] - x[ropes[:, 0]] + shifts[:, :dim] @ h
    np.testing.assert_allclose(np.linalg.norm(vec, axis=1), rest, rtol=1e-12)
    # Every particle is connected, and no edge spans half a box: the periodic
    # triangulation of a large sample has short, local edges.
    assert set(ropes.ravel()) == set(range(n))
    assert rest.max() < 0.5 * np.min(1.0 / np.linalg.norm(np.linalg.inv(h), axis=0))
    # Mean degree of a Delaunay triangulation: 6 in 2D (Euler), ~15.5 in 3D.
    degree = 2 * len(ropes) / n
    if dim == 2:
        assert degree == pytest.approx(6.0, abs=1e-9)
    else:
        assert 14.0 < degree < 17.0


def test_delaunay_ropes(dim):
    atoms = random_packing(dim, 200, 0.5, 8)
    ropes, shifts, rest = delaunay_ropes(atoms.positions, atoms.cell.array, dim)
    _delaunay_checks(atoms, dim, ropes, shifts, rest)


def test_delaunay_ropes_unwrapped_positions(dim):
    """Shifts refer to the unwrapped input positions, in a sheared cell."""
    atoms = random_packing(dim, 200, 0.5, 9)
    apply_strain(atoms, -0.1, 0.4)
    ropes0, shifts0, rest0 = delaunay_ropes(atoms.positions, atoms.cell.array, dim)
    rng = np.random.default_rng(0)
    m = np.zeros((len(atoms), 3), np.int64)
    m[:, :dim] = rng.integers(-5, 6, (len(atoms), dim))
    moved = atoms.copy()
    moved.positions += m @ atoms.cell.array
    ropes, shifts, rest = delaunay_ropes(moved.positions, moved.cell.array, dim)
    _delaunay_checks(moved, dim, ropes, shifts, rest)
    np.testing.assert_array_equal(ropes, ropes0)
    np.testing.assert_array_equal(shifts, shifts0 + m[ropes0[:, 0]] - m[ropes0[:, 1]])
    np.testing.assert_allclose(rest, rest0, rtol=1e-12)


def test_delaunay_ropes_tiny_box_is_an_error():
    atoms = make_atoms(np.array([[0.5, 0.5], [1.5, 1.2]]), 2.0 * np.eye(2))
    with pytest.raises(ValueError, match="cell"):
        delaunay_ropes(atoms.positions, atoms.cell.array, 2)


def _same_ropes(a, b):
    return all(np.array_equal(x, y) for x, y in zip(a, b))


@pytest.mark.parametrize("n", [20, 60, 200])
@pytest.mark.parametrize("gamma", [0.0, 0.4, 3.0])
def test_delaunay_ropes_halo_gives_the_full_triangulation(dim, n, gamma):
    """The halo's triangulation, when its certificate holds, is the full one, to the bit;
    when it does not (few particles, thin cells) the full set of images is taken."""
    atoms = random_packing(dim, n, 0.5, n + 7)
    apply_strain(atoms, -0.2, gamma)
    full = delaunay_ropes(atoms.positions, atoms.cell.array, dim, halo=None)
    assert _same_ropes(delaunay_ropes(atoms.positions, atoms.cell.array, dim), full)
    assert _same_ropes(delaunay_ropes(atoms.positions, atoms.cell.array, dim, halo=0.05), full)


@given(dim=st.sampled_from([2, 3]), n=st.integers(30, 120), seed=st.integers(0, 2**16),
       halo=st.floats(0.05, 0.9))
@settings(max_examples=25, deadline=None)
def test_delaunay_ropes_halo_property(dim, n, seed, halo):
    """Uniform random centres in a unit cell: any halo width gives the full triangulation."""
    rng = np.random.default_rng(seed)
    cell = np.eye(3)
    x = np.zeros((n, 3))
    x[:, :dim] = rng.random((n, dim))
    full = delaunay_ropes(x, cell, dim, halo=None)
    assert _same_ropes(delaunay_ropes(x, cell, dim, halo=halo), full)


def test_circumsphere_certificate():
    """The halo's test on simplices whose circumspheres are known."""
    from asestiff.structures.ropes import _spheres_inside

    square = np.eye(2)
    # Right triangle: circumcentre at the hypotenuse's midpoint (0.5, 0.5), radius √2/2.
    tri = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]])
    r = np.sqrt(0.5)
    assert _spheres_inside(tri, square, 0.5 - r - 1e-6, 0.5 + r + 1e-6)
    assert not _spheres_inside(tri, square, 0.5 - r + 1e-6, 0.5 + r + 1e-6)
    assert not _spheres_inside(tri, square, 0.5 - r - 1e-6, 0.5 + r - 1e-6)
    # Regular tetrahedron of the cube's alternate corners: centre (½, ½, ½), radius √3/2.
    tet = np.array([[[0.0, 0, 0], [1, 1, 0], [1, 0, 1], [0, 1, 1]]])
    r = np.sqrt(3) / 2
    assert _spheres_inside(tet, np.eye(3), 0.5 - r - 1e-6, 0.5 + r + 1e-6)
    assert not _spheres_inside(tet, np.eye(3), 0.5 - r + 1e-6, 0.5 + r + 1e-6)
    # A sheared basis: the room is measured between lattice planes, not along the axes.
    sheared = np.array([[1.0, 0.0], [1.0, 1.0]])
    x = np.array([[[0.5, 0.5], [0.5 + 1e-3, 0.5], [0.5, 0.5 + 1e-3]]]) @ sheared
    assert _spheres_inside(x, sheared, 0.49, 0.51)
    # Degenerate (flat) simplices never pass.
    flat = np.array([[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]])
    assert not _spheres_inside(flat, square, -10, 10)


@pytest.mark.parametrize("halo", [0.0, -0.1, 1.0, float("nan")])
def test_delaunay_ropes_bad_halo(halo):
    atoms = random_packing(2, 50, 0.5, 1)
    with pytest.raises(ValueError, match="halo"):
        delaunay_ropes(atoms.positions, atoms.cell.array, 2, halo=halo)


@pytest.mark.parametrize("gamma", [3.0, -5.0])
def test_delaunay_ropes_strongly_sheared_cell(dim, gamma):
    """Strongly sheared (thin) cells are triangulated in their reduced basis.

    In 2D the periodic triangulation has exactly 3N edges (Euler on the torus);
    in both dimensions one layer of images gives the same ropes as two.
    """
    atoms = random_packing(dim, 50, 0.5, 1)
    apply_strain(atoms, 0.0, gamma)
    ropes, shifts, rest = delaunay_ropes(atoms.positions, atoms.cell.array, dim)
    ropes2, shifts2, _ = delaunay_ropes(atoms.positions, atoms.cell.array, dim, images=2)

    def keys(r, s):
        return {(i, j, *t) for (i, j), t in zip(r.tolist(), s.tolist())}

    assert keys(ropes, shifts) == keys(ropes2, shifts2)
    if dim == 2:
        assert len(ropes) == 3 * len(atoms)
    h = atoms.cell.array[:dim, :dim]
    vec = atoms.positions[ropes[:, 1], :dim] - atoms.positions[ropes[:, 0], :dim] \
        + shifts[:, :dim] @ h
    np.testing.assert_allclose(np.linalg.norm(vec, axis=1), rest, rtol=1e-12)


def test_delaunay_ropes_bad_images():
    atoms = random_packing(2, 20, 0.5, 1)
    with pytest.raises(ValueError, match="images"):
        delaunay_ropes(atoms.positions, atoms.cell.array, 2, images=0)


def test_the_reference_cell_rule_is_stated_once():
    """reference_cell_of: the given cell, else atoms.info['reference_cell'], else the current
    cell; record=True stores it on first use (apply_strain's rule), record=False does not."""
    from asestiff.cell import reference_cell_of

    atoms = Atoms("H2", positions=[[0, 0, 0], [1, 1, 1]], cell=np.diag([4.0, 5.0, 6.0]),
                  pbc=True)
    np.testing.assert_array_equal(reference_cell_of(atoms), atoms.cell.array)
    assert "reference_cell" not in atoms.info
    given = np.diag([2.0, 3.0, 4.0])
    np.testing.assert_array_equal(reference_cell_of(atoms, given), given)
    assert "reference_cell" not in atoms.info
    first = reference_cell_of(atoms, record=True)
    np.testing.assert_array_equal(atoms.info["reference_cell"], first)
    atoms.set_cell(np.diag([4.0, 5.0, 5.5]), scale_atoms=True)
    np.testing.assert_array_equal(reference_cell_of(atoms), first)  # the stored one wins
    with pytest.raises(ValueError):
        reference_cell_of(atoms, np.zeros((3, 3)))
