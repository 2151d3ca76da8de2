"""RigidBodyFilter: exact generalized forces and Hessian, rigidity, relaxations
through ASE's and asestiff's optimizers, strain, the shear mixed derivative,
bad input.

The systems are hand-made prestressed rope lattices (RopeCalculator, λ_c < 1 so
every rope is taut) in which two lattice sites are rigid bodies: a centre and
2·dim anchors on a sphere of radius 0.6, each rope at a body ending on the
anchor facing its neighbour. One extra free node overlaps a body (contacts with
its centre and anchors), and each body's centre overlaps its own anchors (an
internal interaction the filter must see as constant). Atom order is shuffled,
so nothing may assume that nodes, anchors and centres come in blocks.
"""

import itertools

import numpy as np
import pytest
from ase import Atoms
from ase.io import read
from ase.optimize import BFGS, FIRE
from ase.optimize import LBFGS as ASELBFGS
from conftest import assert_close_scaled, margin
from scipy.spatial.transform import Rotation

from asestiff import LBFGS, RopeCalculator
from asestiff.cell import apply_strain as atoms_apply_strain
from asestiff.cell import strained_cell
from asestiff.kernels.rigid import _jacobian_coefficients
from asestiff.rigid import RigidBodyFilter

#: Central-difference step (the brief's h = 1e-6). Energies here are ~0.1 with
#: ~100 terms, so round-off is ~1e-16 and the difference quotient carries
#: ~1e-16 / 1e-6 = 1e-10 absolute error; truncation is ~h² E''' ~ 1e-12. Forces
#: and Hessian entries are ~1e-2 … 1, so the error is < 1e-8 relative.
FD_H = 1e-6
#: Relative tolerance (to the largest component) for every finite-difference
#: check: two orders above the error budget above, far below any real mistake
#: (a missing J_l or geometric term is an O(0.1) relative error).
FD_RTOL = 1e-6
#: No rope or contact may cross its threshold within ±h.
FD_MARGIN = 100 * FD_H
#: Body shapes: the rigid map applies one orthogonal matrix (orthonormal to
#: ~1e-16) to fixed offsets of length 0.6 around coordinates ≲ 10, so
#: distances are reproduced to a few ulp of 10, ~1e-14.
RIGID_ATOL = 1e-12


def _composite(dim, seed=0, n_side=3, spacing=2.0, rho=0.6, lambda_c=0.8, mu=0.05):
    """A prestressed rope lattice with two rigid bodies (module docstring).

    Returns ``atoms`` (RopeCalculator attached, ``atoms.arrays['body']``) and
    the centres (K,).
    """
    rng = np.random.default_rng(seed)
    box = spacing * n_side
    grid = np.array(list(itertools.product(range(n_side), repeat=dim)))
    sites = spacing * (grid + 0.5)
    n_sites = len(sites)
    body_sites = {0: 0, n_sites // 2: 1}  # (0, …, 0) and the middle: not neighbours
    dirs = np.concatenate([np.eye(dim), -np.eye(dim)])  # 2·dim anchor directions
    pos, kind, body, radii = [], [], [], []
    site_atom, anchor_of = {}, {}
    for s, x in enumerate(sites):
        if s in body_sites:
            k = body_sites[s]
            if dim == 3:
                rot = Rotation.from_rotvec(0.3 * rng.standard_normal(3)).as_matrix()
            else:
                t = 0.3 * rng.standard_normal()
                rot = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
            site_atom[s] = len(pos)
            pos.append(x), kind.append("Li"), body.append(k), radii.append(0.7)
            for d in dirs:
                anchor_of[s, tuple(d)] = len(pos)
                pos.append(x + rho * rot @ d), kind.append("He"), body.append(k)
                radii.append(0.2)
        else:
            site_atom[s] = len(pos)
            pos.append(x), kind.append("H"), body.append(-1), radii.append(0.7)
    pos = np.array(pos)
    ropes, shifts = [], []
    index = {tuple(g): s for s, g in enumerate(grid)}
    for s, g in enumerate(grid):
        for d in range(dim):
            step = np.zeros(dim, int)
            step[d] = 1
            gt = g + step
            shift = gt // n_side
            t = index[tuple(gt % n_side)]
            i = anchor_of.get((s, tuple(step)), site_atom[s])
            j = anchor_of.get((t, tuple(-step)), site_atom[t])
            ropes.append((i, j))
            sh = np.zeros(3, int)
            sh[:dim] = shift
            shifts.append(sh)
    ropes, shifts = np.array(ropes), np.array(shifts)
    cell = np.eye(3)
    cell[:dim, :dim] *= box
    rest = np.linalg.norm(pos[ropes[:, 1]] - pos[ropes[:, 0]] + shifts[:, :dim] @ cell[:dim, :dim],
                          axis=1)
    # One extra node pressed into body 1: contacts with its centre and anchors.
    u = rng.standard_normal(dim)
    c1 = pos[[a for a, b in enumerate(body) if b == 1 and kind[a] == "Li"][0]]
    pos = np.vstack([pos, c1 + 1.0 * u / np.linalg.norm(u)])
    kind.append("H"), body.append(-1), radii.append(0.7)
    body, radii = np.array(body), np.array(radii)
    # Kicks: free nodes and whole bodies (translations) off the lattice.
    n = len(pos)
    free = body == -1
    pos[free] += 0.1 * rng.standard_normal((free.sum(), dim))
    for k in (0, 1):
        pos[body == k] += 0.05 * rng.standard_normal(dim)
    # Shuffle the atom order (and every index with it).
    perm = rng.permutation(n)
    inv = np.argsort(perm)
    pos, body, radii = pos[perm], body[perm], radii[perm]
    kind = [kind[p] for p in perm]
    ropes = inv[ropes]
    positions = np.zeros((n, 3))
    positions[:, :dim] = pos
    atoms = Atoms(kind, positions=positions, cell=cell, pbc=(True, True, dim == 3))
    atoms.arrays["body"] = body
    atoms.calc = RopeCalculator(radii, ropes, rest, shifts, mu=mu, mu_p=1.0, lambda_c=lambda_c)
    centres = np.array([np.flatnonzero((body == k) & (np.array(kind) == "Li"))[0] for k in (0, 1)])
    return atoms, centres


def _random_rotations(filt, angle, seed):
    """Rows with every body turned by |ω| = ``angle`` about a random axis."""
    rng = np.random.default_rng(seed)
    rows = filt.get_positions()
    for k in range(filt.n_bodies):
        row = filt.n_free + filt.n_bodies + k
        if filt.dim == 3:
            w = rng.standard_normal(3)
            rows[row] = angle * w / np.linalg.norm(w)
        else:
            rows[row] = (0.0, 0.0, angle * rng.choice([-1.0, 1.0]))
    return rows


def _body_distances(atoms):
    """Pairwise distances within each body (concatenated, fixed order)."""
    body = atoms.arrays["body"]
    out = []
    for k in range(body.max() + 1):
        x = atoms.positions[body == k]
        out.append(np.linalg.norm(x[:, None] - x[None], axis=-1).ravel())
    return np.concatenate(out)


def _numerical_generalized_forces(filt, h=FD_H):
    """−∂E/∂(row component) by central differences, rows (n_rows, 3)."""
    rows0 = filt.get_positions()
    out = np.zeros_like(rows0)
    for idx in np.ndindex(rows0.shape):
        e = []
        for sign in (1.0, -1.0):
            rows = rows0.copy()
            rows[idx] += sign * h
            filt.set_positions(rows)
            e.append(filt.get_potential_energy())
        out[idx] = -(e[0] - e[1]) / (2 * h)
    filt.set_positions(rows0)
    return out


# -- kernels -------------------------------------------------------------------------

def test_jacobian_coefficients_match_closed_form():
    # a = (1 − cos θ)/θ², b = (θ − sin θ)/θ³; the closed forms are accurate for
    # θ ≳ 0.1 (cancellation ~ε/θ² < 1e-13 there), where both branches are used.
    for theta in (0.1, 0.3, 0.4999, 0.5, 1.0, 3.0, 6.0):
        a, b = _jacobian_coefficients(theta)
        assert a == pytest.approx((1 - np.cos(theta)) / theta**2, rel=1e-12)
        assert b == pytest.approx((theta - np.sin(theta)) / theta**3, rel=1e-12)
    assert _jacobian_coefficients(0.0) == (0.5, pytest.approx(1 / 6, rel=1e-15))


# -- exact gradient ------------------------------------------------------------------

@pytest.mark.parametrize("angle", [0.0, 0.3, 2.0])
def test_forces_are_the_exact_gradient(dim, angle):
    atoms, centres = _composite(dim)
    filt = RigidBodyFilter(atoms, centres)
    filt.set_positions(_random_rotations(filt, angle, seed=1))
    assert margin(atoms) > FD_MARGIN
    forces = filt.get_forces()
    # Every kind of row carries force: nodes, bodies, rotations.
    nf, k = filt.n_free, filt.n_bodies
    assert np.abs(forces[nf + k:]).max() > 1e-3
    assert np.abs(forces[nf:nf + k]).max() > 1e-3
    assert_close_scaled(forces, _numerical_generalized_forces(filt), FD_RTOL, "filter forces")
    if dim == 2:  # the unused components are exactly inert
        assert np.all(forces[: nf + k, 2] == 0) and np.all(forces[nf + k:, :2] == 0)


def test_torque_at_zero_rotation(dim):
    atoms, centres = _composite(dim)
    filt = RigidBodyFilter(atoms, centres)
    f = atoms.get_forces()
    rows = filt.get_forces()
    body = atoms.arrays["body"]
    for k, c in enumerate(centres):
        r = atoms.positions[body == k] - atoms.positions[c]
        tau = np.cross(r, f[body == k]).sum(axis=0)
        want = tau if dim == 3 else np.array([0.0, 0.0, tau[2]])
        np.testing.assert_allclose(rows[filt.n_free + 2 + k], want, rtol=0, atol=1e-15)
        np.testing.assert_allclose(rows[filt.n_free + k], f[body == k].sum(axis=0),
                                   rtol=0, atol=1e-15)
    np.testing.assert_array_equal(rows[: filt.n_free], f[filt.free_indices])


# -- Hessian ----------------------------------------------------------------------------

def test_hessian_matches_finite_differences_of_forces(dim):
    atoms, centres = _composite(dim)
    filt = RigidBodyFilter(atoms, centres)
    # Turn the bodies first: get_hessian must rebase to ω = 0 on its own.
    filt.set_positions(_random_rotations(filt, 0.4, seed=2))
    assert margin(atoms) > FD_MARGIN
    hess = filt.get_hessian().toarray()
    assert hess.shape == (filt.ndof, filt.ndof)
    assert np.all(filt.get_dofs()[(filt.n_free + filt.n_bodies) * dim:] == 0)
    q0 = filt.get_dofs()
    numeric = np.zeros_like(hess)
    for j in range(filt.ndof):
        g = []
        for sign in (1.0, -1.0):
            q = q0.copy()
            q[j] += sign * FD_H
            filt.set_dofs(q)
            g.append(-filt.get_generalized_forces())
        numeric[:, j] = (g[0] - g[1]) / (2 * FD_H)
    filt.set_dofs(q0)
    assert_close_scaled(hess, numeric, FD_RTOL, "filter Hessian")
    np.testing.assert_allclose(hess, hess.T, rtol=0, atol=1e-14 * np.abs(hess).max())
    # The state is off balance, so the geometric term is part of what was checked.
    j = filt.jacobian(rebase=False)
    h_x = atoms.calc.get_hessian(atoms)
    gauss_newton = (j.T @ h_x @ j).toarray()
    assert np.abs(hess - gauss_newton).max() > 1e3 * FD_RTOL * np.abs(hess).max()


def test_hessian_without_rebase_refuses_rotated_state(dim):
    atoms, centres = _composite(dim)
    filt = RigidBodyFilter(atoms, centres)
    filt.set_positions(_random_rotations(filt, 0.4, seed=2))
    with pytest.raises(ValueError, match="rebase"):
        filt.get_hessian(rebase=False)


# -- rigidity and invariance ---------------------------------------------------------

def test_bodies_stay_rigid_under_large_rotations(dim):
    atoms, centres = _composite(dim)
    filt = RigidBodyFilter(atoms, centres)
    d0 = _body_distances(atoms)
    for angle, seed in ((2.5, 3), (3.1, 4), (6.0, 5)):
        filt.set_positions(_random_rotations(filt, angle, seed))
        np.testing.assert_allclose(_body_distances(atoms), d0, rtol=0, atol=RIGID_ATOL)
        filt.rebase()
        np.testing.assert_allclose(_body_distances(atoms), d0, rtol=0, atol=RIGID_ATOL)
    # 2D anchors never leave the plane.
    if dim == 2:
        assert np.all(atoms.positions[:, 2] == 0.0)


def test_isolated_body_energy_is_invariant(dim):
    """One body alone (its centre overlaps its anchors): energy constant under rigid motion."""
    atoms, centres = _composite(dim)
    body = atoms.arrays["body"]
    keep = np.flatnonzero(body == 0)
    calc = atoms.calc
    lone = atoms[keep]
    lone.arrays["body"] = np.zeros(len(keep), np.int64)
    lone.calc = RopeCalculator(calc.radii[keep], np.zeros((0, 2), int), np.zeros(0),
                               mu=calc.mu, mu_p=calc.mu_p, lambda_c=calc.lambda_c)
    centre = int(np.flatnonzero(keep == centres[0])[0])
    filt = RigidBodyFilter(lone, [centre])
    e0 = filt.get_potential_energy()
    assert e0 > 1e-3  # the internal overlaps are real
    rng = np.random.default_rng(7)
    for angle in (0.3, 2.0, 5.0):
        rows = _random_rotations(filt, angle, seed=int(rng.integers(100)))
        rows[0, :dim] += rng.standard_normal(dim)  # and a translation
        filt.set_positions(rows)
        # Round-off of ~10 contact terms of size ~0.1: 1e-13 relative is ample.
        assert filt.get_potential_energy() == pytest.approx(e0, rel=1e-13)
        np.testing.assert_allclose(filt.get_forces(), 0.0, rtol=0, atol=1e-14)


def test_rebase_keeps_the_physical_state(dim):
    atoms, centres = _composite(dim)
    filt = RigidBodyFilter(atoms, centres)
    filt.set_positions(_random_rotations(filt, 1.3, seed=8))
    x0 = atoms.positions.copy()
    e0 = filt.get_potential_energy()
    filt.rebase()
    rows = filt.get_positions()
    assert np.all(rows[filt.n_free + filt.n_bodies:] == 0)
    np.testing.assert_allclose(atoms.positions, x0, rtol=0, atol=1e-14)
    assert filt.get_potential_energy() == pytest.approx(e0, rel=1e-12)


# -- relaxations ----------------------------------------------------------------------

#: Both relaxations stop at fmax = 1e-8; the energy left above the minimum is
#: ~ fmax² / k_min per mode with k_min ≳ 1e-3 (rope tension over length), i.e.
#: < 1e-12 in total against E ~ 0.1: the minima agree to 1e-10 relative.
RELAX_FMAX = 1e-8
RELAX_RTOL = 1e-10


def _relaxed(dim, optimizer, fmax=RELAX_FMAX):
    atoms, centres = _composite(dim)
    filt = RigidBodyFilter(atoms, centres)
    d0 = _body_distances(atoms)
    if optimizer in ("asestiff", "asestiff-python"):
        opt = LBFGS(filt)
        if optimizer == "asestiff-python":
            opt._python_loop = True  # the Python loop, for the comparison
        ok = opt.run(fmax=fmax, steps=5000)
    else:
        opt = optimizer(filt, logfile=None)
        ok = opt.run(fmax=fmax, steps=20_000)
    assert ok, optimizer
    assert np.linalg.norm(filt.get_forces(), axis=1).max() <= fmax
    # Rigid to round-off accumulated over thousands of steps (each applies
    # one orthogonal matrix to the same fixed offsets: no accumulation).
    np.testing.assert_allclose(_body_distances(atoms), d0, rtol=0, atol=1e-10)
    return filt.get_potential_energy()


def test_relaxations_reach_the_same_minimum(dim):
    # asestiff.LBFGS runs its compiled loop on a filter over an asestiff
    # calculator unless observers are attached; both loops are checked.
    e_lbfgs = _relaxed(dim, "asestiff")
    e_python = _relaxed(dim, "asestiff-python")
    e_fire = _relaxed(dim, FIRE)
    assert e_lbfgs > 1e-3  # prestressed: a real minimum, not a floppy zero
    assert e_fire == pytest.approx(e_lbfgs, rel=RELAX_RTOL)
    assert e_python == pytest.approx(e_lbfgs, rel=RELAX_RTOL)


#: ASE's BFGS needs thousands of steps (each an eigendecomposition) below
#: fmax ~ 1e-6 here, so it stops there; its energy is then within 5e-11
#: relative of the minimum (measured, 2D and 3D), checked at 1e-9.
BFGS_FMAX = 1e-6
BFGS_RTOL = 1e-9


@pytest.mark.parametrize("optimizer, fmax, rtol",
                         [(ASELBFGS, RELAX_FMAX, RELAX_RTOL), (BFGS, BFGS_FMAX, BFGS_RTOL)],
                         ids=["ase-LBFGS", "ase-BFGS"])
def test_ase_quasi_newton_optimizers(dim, optimizer, fmax, rtol):
    e = _relaxed(dim, optimizer, fmax)
    assert e == pytest.approx(_relaxed(dim, "asestiff"), rel=rtol)


def test_trajectories_record_the_atoms(dim, tmp_path):
    atoms, centres = _composite(dim)
    filt = RigidBodyFilter(atoms, centres)
    FIRE(filt, logfile=None, trajectory=str(tmp_path / "fire.traj")).run(fmax=1e-3, steps=5)
    LBFGS(filt, trajectory=str(tmp_path / "lbfgs.traj")).run(fmax=1e-3, steps=5)
    for name in ("fire.traj", "lbfgs.traj"):
        frames = read(tmp_path / name, ":")
        assert len(frames) > 1 and len(frames[-1]) == len(atoms)
    np.testing.assert_allclose(frames[-1].positions, atoms.positions, rtol=0, atol=1e-15)


# -- strain -----------------------------------------------------------------------------

def test_apply_strain_moves_centres_affinely_and_anchors_rigidly(dim):
    atoms, centres = _composite(dim)
    filt = RigidBodyFilter(atoms, centres)
    filt.set_positions(_random_rotations(filt, 0.7, seed=9))
    ref = atoms.cell.array.copy()
    x0 = atoms.positions.copy()
    cell = filt.apply_strain(-0.1, 0.2)
    np.testing.assert_array_equal(atoms.info["reference_cell"], ref)
    np.testing.assert_allclose(cell, strained_cell(ref, -0.1, 0.2, dim), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(atoms.cell.array, cell)
    # Free nodes and centres: exactly where the all-atom affine map puts them.
    affine = atoms.copy()
    affine.positions[:] = x0
    affine.set_cell(ref)
    atoms_apply_strain(affine, -0.1, 0.2, reference_cell=ref)
    moved = np.concatenate([filt.free_indices, centres])
    np.testing.assert_allclose(atoms.positions[moved], affine.positions[moved], rtol=0, atol=1e-14)
    # Anchors: unchanged offsets from their (moved) centre, orientation kept.
    a, c = filt.anchors, centres[filt.anchor_body]
    np.testing.assert_allclose(atoms.positions[a] - atoms.positions[c], x0[a] - x0[c],
                               rtol=0, atol=1e-14)
    assert np.abs(affine.positions[a] - atoms.positions[a]).max() > 1e-2  # not sheared
    rows = filt.get_positions()
    assert np.all(rows[filt.n_free + filt.n_bodies:] == _random_rotations(filt, 0.7, 9)[
        filt.n_free + filt.n_bodies:])
    # The second call measures strain from the stored reference: back to it.
    filt.apply_strain(0.0, 0.0)
    np.testing.assert_allclose(atoms.cell.array, ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(atoms.positions, x0, rtol=0, atol=1e-13)


def test_moving_atoms_behind_the_filter_is_caught(dim):
    atoms, centres = _composite(dim)
    filt = RigidBodyFilter(atoms, centres)
    atoms_apply_strain(atoms, 0.0, 0.1)  # shears the anchors too
    with pytest.raises(RuntimeError, match="outside the filter"):
        filt.get_positions()


# -- shear mixed derivative ---------------------------------------------------------------

def _shear(cell0, g, dim):
    return strained_cell(cell0, 0.0, g, dim)


def test_nonaffine_force_and_born_correction(dim):
    """Ξ̃ and ΔB against finite differences along the filter's own affine path."""
    atoms, centres = _composite(dim)
    filt = RigidBodyFilter(atoms, centres)
    filt.set_positions(_random_rotations(filt, 0.4, seed=10))
    filt.rebase()
    assert margin(atoms) > FD_MARGIN
    cell0 = atoms.cell.array.copy()
    x0 = atoms.positions.copy()
    # Ξ along the all-atom affine path (cell and every atom by S(γ)), on a copy.
    copy = atoms.copy()
    copy.calc = RopeCalculator(atoms.calc.radii, atoms.calc.ropes, atoms.calc.rest_lengths,
                               atoms.calc.shifts, mu=atoms.calc.mu, mu_p=1.0,
                               lambda_c=atoms.calc.lambda_c)

    def all_atoms(g):
        copy.positions[:] = x0
        copy.set_cell(cell0)
        copy.set_cell(_shear(cell0, g, dim), scale_atoms=True)
        return copy.get_potential_energy(), -copy.get_forces()[:, :dim]

    def filter_path(g):
        atoms.set_cell(cell0)
        atoms.positions[:] = x0
        filt.apply_strain(0.0, g, reference_cell=cell0)
        return filt.get_potential_energy(), -filt.get_generalized_forces()

    xi = (all_atoms(FD_H)[1] - all_atoms(-FD_H)[1]) / (2 * FD_H)
    want = (filter_path(FD_H)[1] - filter_path(-FD_H)[1]) / (2 * FD_H)
    filter_path(0.0)
    got = filt.nonaffine_force(xi)
    assert_close_scaled(got, want, FD_RTOL, "nonaffine force")
    # The anchors' rigid rule matters: Jᵀ Ξ alone is wrong.
    naive = filt.jacobian(rebase=False).T @ xi.ravel()
    assert np.abs(naive - want).max() > 1e-2 * np.abs(want).max()
    # Second derivatives along both paths; step 1e-4: round-off ~1e-16 E / h²
    # ~ 1e-9, truncation ~ h² E'''' ~ 1e-9, against ΔB ~ 1e-2.
    h = 1e-4
    b_atoms = (all_atoms(h)[0] - 2 * all_atoms(0.0)[0] + all_atoms(-h)[0]) / h**2
    b_filter = (filter_path(h)[0] - 2 * filter_path(0.0)[0] + filter_path(-h)[0]) / h**2
    filter_path(0.0)
    correction = filt.born_correction(xi)
    assert abs(correction) > 1e-3
    assert correction == pytest.approx(b_filter - b_atoms, rel=1e-5)


# -- dof helpers and bad input ---------------------------------------------------------------

def test_dof_vector_round_trip(dim):
    atoms, centres = _composite(dim)
    filt = RigidBodyFilter(atoms, centres)
    rows = _random_rotations(filt, 0.5, seed=11)
    q = filt.to_dofs(rows)
    n_rot = 3 if dim == 3 else 1
    assert q.shape == (filt.ndof,) == ((filt.n_free + 2) * dim + 2 * n_rot,)
    np.testing.assert_array_equal(filt.from_dofs(q), rows)
    filt.set_dofs(q)
    np.testing.assert_array_equal(filt.get_positions(), rows)
    assert len(filt) == filt.n_free + 4


def test_centres_default_to_the_calculators_inclusions(dim):
    atoms, centres = _composite(dim)
    atoms.calc.inclusions = dict(centres=centres, radii=np.full(2, 0.6),
                                 body=atoms.arrays["body"])
    filt = RigidBodyFilter(atoms)
    np.testing.assert_array_equal(filt.centres, centres)


def test_bad_input(dim):
    atoms, centres = _composite(dim)
    body = atoms.arrays["body"].copy()
    with pytest.raises(ValueError, match="centres"):
        RigidBodyFilter(atoms)  # RopeCalculator has no inclusions
    with pytest.raises(ValueError, match="centres"):
        RigidBodyFilter(atoms, centres[::-1])  # body[centres[k]] != k
    with pytest.raises(ValueError, match="centres"):
        RigidBodyFilter(atoms, [centres[0], int(np.flatnonzero(body == -1)[0])])
    with pytest.raises(ValueError, match="body"):
        RigidBodyFilter(atoms, centres[:1])  # body 1 has no centre
    atoms.arrays["body"] = body.astype(float)
    with pytest.raises(ValueError, match="body"):
        RigidBodyFilter(atoms, centres)
    del atoms.arrays["body"]
    with pytest.raises(ValueError, match="body"):
        RigidBodyFilter(atoms, centres)  # no body array anywhere
    # A body array of the wrong length (ASE's arrays cannot hold one, the
    # calculator's inclusions can).
    atoms.calc.inclusions = dict(centres=centres, body=body[:-1])
    with pytest.raises(ValueError, match=r"body must have shape"):
        RigidBodyFilter(atoms, centres)
    atoms.arrays["body"] = body
    filt = RigidBodyFilter(atoms, centres)
    with pytest.raises(ValueError, match="positions"):
        filt.set_positions(np.zeros((len(filt) + 1, 3)))
    rows = filt.get_positions()
    rows[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        filt.set_positions(rows)
    with pytest.raises(ValueError, match="xi_atoms"):
        filt.nonaffine_force(np.zeros((3, dim)))
