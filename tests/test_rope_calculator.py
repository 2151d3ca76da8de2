"""RopeCalculator: finite differences, NumPy reference, invariances, analytic cases,
Hessian and input validation."""

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import assume, given
from hypothesis import strategies as st

from conftest import (
    FD_MARGIN,
    FD_RTOL,
    FD_STEP,
    REF_RTOL,
    ROUNDOFF_RTOL,
    assert_close_scaled,
    make_atoms,
    margin,
    numerical_forces,
    numerical_stress,
    reference,
    rope_system,
)

from asestiff import RopeCalculator, apply_strain
from asestiff.cell import strained_cell

NO_ROPES = np.zeros((0, 2), np.int64)

#: Two-particle cases against closed forms: a handful of flops each, so a few ulp.
ANALYTIC_RTOL = 1e-12

STRAINS = {"compressed": (-0.2, 0.0), "sheared": (0.0, 0.3)}


# -- 1. finite differences -----------------------------------------------------------

@pytest.fixture(params=sorted(STRAINS))
def strained_system(request, dim):
    eps, gamma = STRAINS[request.param]
    atoms = rope_system(dim, n=30, seed=3, eps=eps, gamma=gamma)
    calc = atoms.calc
    atoms.get_potential_energy()
    # Both terms must be active, or the check would test only one of them.
    assert calc.results["energy_rope"] > 0
    assert calc.results["energy_repulsion"] > 0
    assert margin(atoms) > FD_MARGIN
    return atoms


def test_forces_match_finite_differences(strained_system):
    atoms = strained_system
    dim = 3 if atoms.pbc[2] else 2
    forces = atoms.get_forces()
    assert np.all(forces[:, dim:] == 0)
    assert_close_scaled(forces[:, :dim], numerical_forces(atoms), FD_RTOL, "forces")


def test_stress_matches_finite_differences(strained_system):
    atoms = strained_system
    stress = atoms.get_stress()
    fd = numerical_stress(atoms)
    assert_close_scaled(stress, fd, FD_RTOL, "stress")
    if not atoms.pbc[2]:
        # A 2D system has no out-of-plane stress.
        assert np.all(stress[[2, 3, 4]] == 0)


def test_energy_parts_sum(strained_system):
    atoms = strained_system
    calc = atoms.calc
    e = atoms.get_potential_energy()
    assert calc.get_property("energy_rope", atoms) + calc.get_property(
        "energy_repulsion", atoms) == pytest.approx(e, rel=1e-15)
    assert atoms.get_potential_energy(force_consistent=True) == e


# -- 2. NumPy reference on random configurations -------------------------------------

def _random_case(dim, seed, n, phi, tilt, gamma, box_offsets, log_mu, lambda_c, rope_factor):
    rng = np.random.default_rng(seed)
    radii = rng.uniform(0.5, 1.5, n)
    vol_unit = np.pi if dim == 2 else 4.0 * np.pi / 3.0
    length = (np.sum(vol_unit * radii**dim) / phi) ** (1.0 / dim)
    a = np.eye(dim) + tilt * rng.uniform(-1.0, 1.0, (dim, dim)) * (1 - np.eye(dim))
    det = np.linalg.det(a)
    if det < 0.3:
        return None  # too close to a degenerate cell; the caller rejects the example
    h = length * a / det ** (1.0 / dim)
    full = np.eye(3)
    full[:dim, :dim] = h
    full = strained_cell(full, 0.0, gamma, dim)  # Lees-Edwards shear on top
    h = full[:dim, :dim]
    # Unwrapped: up to box_offsets boxes away along each lattice vector.
    x = rng.uniform(0.0, 1.0, (n, dim)) @ h
    x += rng.integers(-box_offsets, box_offsets + 1, (n, dim)) @ h
    m = int(rope_factor * n)
    ropes = rng.integers(0, n, (m, 2))
    shifts = np.zeros((m, 3), np.int64)
    shifts[:, :dim] = rng.integers(-1, 2, (m, dim))
    vec = x[ropes[:, 1]] - x[ropes[:, 0]] + shifts[:, :dim] @ h
    ell = np.linalg.norm(vec, axis=1)
    # Rest lengths around the current lengths: some ropes taut, some slack.
    rest = np.maximum(ell, 0.1) / (lambda_c * rng.uniform(0.7, 1.3, m))
    atoms = make_atoms(x, h)
    atoms.calc = RopeCalculator(radii, ropes, rest, shifts, mu=10.0**log_mu, mu_p=1.0,
                                lambda_c=lambda_c)
    return atoms


def _assert_matches_reference(atoms):
    dim = 3 if atoms.pbc[2] else 2
    ref = reference(atoms)
    calc = atoms.calc
    energy = atoms.get_potential_energy()
    for key in ("energy_rope", "energy_repulsion"):
        assert calc.results[key] == pytest.approx(ref[key], rel=REF_RTOL, abs=0), key
    assert energy == pytest.approx(ref["energy"], rel=REF_RTOL, abs=0)
    forces = atoms.get_forces()[:, :dim]
    scale = np.max(np.abs(ref["forces"]))
    assert np.max(np.abs(forces - ref["forces"])) <= REF_RTOL * scale
    stress = atoms.get_stress()
    assert np.max(np.abs(stress - ref["stress"])) <= REF_RTOL * np.max(np.abs(ref["stress"]))


@given(dim=st.sampled_from([2, 3]), seed=st.integers(0, 2**32 - 1), n=st.integers(2, 40),
       phi=st.floats(0.2, 1.2), tilt=st.floats(0.0, 0.5), gamma=st.floats(-1.0, 1.0),
       box_offsets=st.integers(0, 5), log_mu=st.floats(-5.0, 0.0),
       lambda_c=st.floats(0.8, 1.5), rope_factor=st.floats(0.0, 3.0))
def test_matches_numpy_reference(dim, seed, n, phi, tilt, gamma, box_offsets, log_mu, lambda_c,
                                 rope_factor):
    atoms = _random_case(dim, seed, n, phi, tilt, gamma, box_offsets, log_mu, lambda_c,
                         rope_factor)
    assume(atoms is not None)
    _assert_matches_reference(atoms)


def test_reference_cases_are_nontrivial(dim):
    """The property test's generator does produce overlaps, taut ropes and tiny boxes."""
    atoms = _random_case(dim, 1, 3, 1.2, 0.5, 1.0, 5, -2.0, 1.0, 3.0)
    assert atoms is not None
    ref = reference(atoms)
    assert ref["energy_rope"] > 0 and ref["energy_repulsion"] > 0
    _assert_matches_reference(atoms)


# -- 3. invariances -------------------------------------------------------------------

def _evaluate(atoms):
    return (atoms.get_potential_energy(), atoms.get_forces().copy(), atoms.get_stress().copy(),
            atoms.calc.results["energy_rope"], atoms.calc.results["energy_repulsion"])


def _assert_same(a, b):
    e_a, f_a, s_a, rope_a, rep_a = a
    e_b, f_b, s_b, rope_b, rep_b = b
    assert e_b == pytest.approx(e_a, rel=ROUNDOFF_RTOL, abs=0)
    assert rope_b == pytest.approx(rope_a, rel=ROUNDOFF_RTOL, abs=0)
    assert rep_b == pytest.approx(rep_a, rel=ROUNDOFF_RTOL, abs=0)
    assert_close_scaled(f_b, f_a, ROUNDOFF_RTOL, "forces")
    assert_close_scaled(s_b, s_a, ROUNDOFF_RTOL, "stress")


def test_translation_invariance(dim):
    atoms = rope_system(dim, n=40, seed=5, gamma=0.2)
    before = _evaluate(atoms)
    assert before[3] > 0 and before[4] > 0
    shift = np.zeros(3)
    shift[:dim] = np.random.default_rng(0).uniform(-30, 30, dim)
    atoms.positions += shift
    _assert_same(before, _evaluate(atoms))


def test_lattice_wrap_with_shifts(dim):
    atoms = rope_system(dim, n=40, seed=6, eps=-0.1, gamma=0.3)
    before = _evaluate(atoms)
    calc = atoms.calc
    rng = np.random.default_rng(1)
    n = len(atoms)
    m_nc = np.zeros((n, 3), np.int64)
    moved = rng.choice(n, n // 2, replace=False)
    m_nc[moved, :dim] = rng.integers(-3, 4, (len(moved), dim))
    atoms.positions += m_nc @ atoms.cell.array
    # d = x_j - x_i + s @ cell is unchanged when s -> s + m_i - m_j.
    i, j = calc.ropes[:, 0], calc.ropes[:, 1]
    shifts = calc.shifts + m_nc[i] - m_nc[j]
    atoms.calc = RopeCalculator(calc.radii, calc.ropes, calc.rest_lengths, shifts, mu=calc.mu,
                                mu_p=calc.mu_p, lambda_c=calc.lambda_c)
    assert np.any(shifts != calc.shifts)
    _assert_same(before, _evaluate(atoms))


@pytest.mark.parametrize("gamma", [1.0, -1.0])
def test_unit_shear_is_the_same_lattice(dim, gamma):
    """A square/cubic box sheared by γ = ±1 spans the same lattice as γ = 0."""
    atoms = rope_system(dim, n=40, seed=7)
    before = _evaluate(atoms)
    assert before[3] > 0 and before[4] > 0
    x0 = atoms.positions.copy()
    h0 = atoms.cell.array[:dim, :dim].copy()
    sheared = atoms.copy()
    apply_strain(sheared, 0.0, gamma)
    h1 = sheared.cell.array[:dim, :dim]
    assert not np.allclose(h1, h0)
    sheared.positions = x0  # the same points; apply_strain moved them affinely
    # h1 = t @ h0 with t unimodular; s @ h0 = (s @ inv(t)) @ h1.
    t = np.rint(h1 @ np.linalg.inv(h0)).astype(np.int64)
    np.testing.assert_allclose(t @ h0, h1, rtol=0, atol=1e-12 * np.abs(h0).max())
    assert abs(round(np.linalg.det(t))) == 1
    calc = atoms.calc
    shifts = np.zeros_like(calc.shifts)
    shifts[:, :dim] = np.rint(calc.shifts[:, :dim] @ np.linalg.inv(t)).astype(np.int64)
    sheared.calc = RopeCalculator(calc.radii, calc.ropes, calc.rest_lengths, shifts, mu=calc.mu,
                                  mu_p=calc.mu_p, lambda_c=calc.lambda_c)
    _assert_same(before, _evaluate(sheared))
    # Repulsion alone needs no shifts at all.
    rep0 = atoms.copy()
    rep0.calc = RopeCalculator(calc.radii, NO_ROPES, np.zeros(0))
    rep1 = sheared.copy()
    rep1.calc = RopeCalculator(calc.radii, NO_ROPES, np.zeros(0))
    _assert_same(_evaluate(rep0), _evaluate(rep1))


# -- 4. two-particle analytic cases ----------------------------------------------------

BOX = 20.0  # large enough that no image of the pair interacts


def _pair(dim, xi, xj, radii, ropes=NO_ROPES, rest=(), shifts=None, **kw):
    x = np.full((2, dim), 5.0)
    x[0, 0], x[1, 0] = xi, xj
    atoms = make_atoms(x, BOX * np.eye(dim))
    atoms.calc = RopeCalculator(radii, ropes, np.asarray(rest, float), shifts, **kw)
    return atoms


def _expected_pair(dim, ell, phi, dphi, sign):
    """Energy φ, forces and stress of one term along ±x (sign: direction of d)."""
    forces = np.zeros((2, 3))
    forces[1, 0] = -dphi * sign  # f_j = -φ' d/ℓ
    forces[0, 0] = -forces[1, 0]
    stress = np.zeros(6)
    stress[0] = dphi * ell / BOX**dim
    return phi, forces, stress


def _check_pair(atoms, expected):
    phi, forces, stress = expected
    assert atoms.get_potential_energy() == pytest.approx(phi, rel=ANALYTIC_RTOL, abs=0)
    np.testing.assert_allclose(atoms.get_forces(), forces, rtol=ANALYTIC_RTOL, atol=0)
    np.testing.assert_allclose(atoms.get_stress(), stress, rtol=ANALYTIC_RTOL, atol=0)


@pytest.mark.parametrize("ell", [0.5, 1.7, 2.25, 2.5, 2.75, 4.0])
@pytest.mark.parametrize("mu_p", [1.0, 3.0])
def test_two_particle_repulsion(dim, ell, mu_p):
    # Dyadic values so that positions, σ = 1 + 1.5 and ℓ are exact.
    radii = [1.0, 1.5]
    sigma = 2.5
    atoms = _pair(dim, 5.0, 5.0 + ell, radii, mu_p=mu_p)
    if ell < sigma:
        phi = 0.5 * mu_p * (1 - ell / sigma) ** 2
        dphi = -mu_p / sigma * (1 - ell / sigma)
        assert phi > 0
    else:
        phi = dphi = 0.0
    _check_pair(atoms, _expected_pair(dim, ell, phi, dphi, 1.0))
    assert atoms.calc.results["energy_rope"] == 0
    if ell >= sigma:  # at and beyond touching: exactly nothing
        assert atoms.get_potential_energy() == 0.0
        assert np.all(atoms.get_forces() == 0.0) and np.all(atoms.get_stress() == 0.0)


@pytest.mark.parametrize("ell", [1.0, 2.5, 3.0, 3.5, 5.0])
def test_two_particle_rope(dim, ell):
    # ℓ_0 = 2, λ_c = 1.5: slack length L = 3 exactly; radii small, no contact.
    mu, rest, lam = 1e-5, 2.0, 1.5
    big_l = 3.0
    atoms = _pair(dim, 5.0, 5.0 + ell, [0.25, 0.25], [[0, 1]], [rest], mu=mu, lambda_c=lam)
    if ell > big_l:
        phi = 0.5 * mu * (ell - big_l) ** 2 / big_l
        dphi = mu * (ell - big_l) / big_l
    else:
        phi = dphi = 0.0
    _check_pair(atoms, _expected_pair(dim, ell, phi, dphi, 1.0))
    assert atoms.calc.results["energy_repulsion"] == 0
    if ell <= big_l:  # slack and exactly at the slack length: exactly nothing
        assert atoms.get_potential_energy() == 0.0
        assert np.all(atoms.get_forces() == 0.0) and np.all(atoms.get_stress() == 0.0)


def test_two_particle_rope_through_boundary(dim):
    """A rope through the periodic boundary (shift -1 along x): d points along -x."""
    mu, big_l = 1e-5, 3.0
    shifts = np.zeros((1, 3), np.int64)
    shifts[0, 0] = -1
    # d = 16.5 - 0.5 - 20 = -4, ℓ = 4.
    atoms = _pair(dim, 0.5, 16.5, [0.25, 0.25], [[0, 1]], [big_l], shifts, mu=mu)
    ell = 4.0
    phi = 0.5 * mu * (ell - big_l) ** 2 / big_l
    dphi = mu * (ell - big_l) / big_l
    _check_pair(atoms, _expected_pair(dim, ell, phi, dphi, -1.0))
    # Tension pulls j toward i through the boundary, i.e. along +x.
    assert atoms.get_forces()[1, 0] > 0 and atoms.get_stress()[0] > 0


# -- 5. Hessian -------------------------------------------------------------------------

#: The Hessian is assembled from symmetric blocks; summing duplicates in COO -> CSR
#: may add them in different orders for (a, b) and (b, a): a few ulp of the largest
#: entry at most.
HESSIAN_SYMMETRY_RTOL = 1e-14


def test_hessian_matches_finite_differences(dim):
    atoms = rope_system(dim, n=20, seed=13, eps=-0.1, gamma=0.2)
    atoms.get_potential_energy()
    assert atoms.calc.results["energy_rope"] > 0 and atoms.calc.results["energy_repulsion"] > 0
    assert margin(atoms) > FD_MARGIN
    n = len(atoms)
    hess = atoms.calc.get_hessian(atoms)
    assert sp.issparse(hess) and hess.shape == (dim * n, dim * n)
    dense = hess.toarray()
    fd = np.zeros_like(dense)
    x0 = atoms.positions.copy()
    for a in range(n):
        for c in range(dim):
            f = []
            for sign in (1.0, -1.0):
                x = x0.copy()
                x[a, c] += sign * FD_STEP
                atoms.positions = x
                f.append(atoms.get_forces()[:, :dim].ravel())
            fd[:, dim * a + c] = -(f[0] - f[1]) / (2 * FD_STEP)
    atoms.positions = x0
    # Central differences of forces: truncation ~ h² F''' and round-off
    # ~ ulp(F) / h ~ 1e-11, both far below FD_RTOL.
    assert_close_scaled(dense, fd, FD_RTOL, "hessian")
    assert np.max(np.abs(dense - dense.T)) <= HESSIAN_SYMMETRY_RTOL * np.max(np.abs(dense))
    # Both terms are represented: some ropes are taut, so the rope-only blocks
    # (pairs of particles without contact) are nonzero.
    assert np.count_nonzero(dense) > 0


def test_hessian_of_slack_open_system_is_zero(dim):
    atoms = _pair(dim, 5.0, 8.0, [1.0, 1.0], [[0, 1]], [4.0])
    hess = atoms.calc.get_hessian(atoms)
    assert hess.shape == (2 * dim, 2 * dim)
    assert not hess.toarray().any()


# -- 7. bad input ----------------------------------------------------------------------

def _good(dim=3):
    atoms = _pair(dim, 5.0, 7.0, [1.0, 1.0], [[0, 1]], [2.0])
    return atoms, dict(radii=[1.0, 1.0], ropes=[[0, 1]], rest_lengths=[2.0])


def test_nan_positions_rejected(dim):
    atoms, _ = _good(dim)
    atoms.positions[0, 0] = np.nan
    with pytest.raises(ValueError, match="positions"):
        atoms.get_potential_energy()


def test_radii_atoms_mismatch_rejected(dim):
    atoms, _ = _good(dim)
    atoms.calc = RopeCalculator([1.0, 1.0, 1.0], NO_ROPES, [])
    with pytest.raises(ValueError, match="radii"):
        atoms.get_potential_energy()


@pytest.mark.parametrize("change, name", [
    (dict(rest_lengths=[2.0, 3.0]), "rest_lengths"),
    (dict(shifts=np.zeros((2, 3), int)), "shifts"),
    (dict(shifts=np.zeros((1, 2), int)), "shifts"),
    (dict(shifts=[[0.5, 0, 0]]), "shifts"),
    (dict(radii=[1.0, -1.0]), "radii"),
    (dict(radii=[1.0, np.nan]), "radii"),
    (dict(rest_lengths=[-2.0]), "rest_lengths"),
    (dict(ropes=[[0, 2]]), "ropes"),
    (dict(ropes=[[-1, 1]]), "ropes"),
    (dict(ropes=[[0, 1, 1]]), "ropes"),
    (dict(mu=-1.0), "mu"),
    (dict(mu_p=-1.0), "mu_p"),
    (dict(mu=np.nan), "mu"),
    (dict(lambda_c=0.0), "lambda_c"),
    (dict(lambda_c=-1.0), "lambda_c"),
])
def test_bad_calculator_arguments(change, name):
    _, kwargs = _good()
    kwargs.update(change)
    with pytest.raises(ValueError, match=name):
        RopeCalculator(**kwargs)


def test_bad_set_arguments():
    atoms, _ = _good()
    with pytest.raises(ValueError, match="lambda_c"):
        atoms.calc.set(lambda_c=0.0)
    with pytest.raises(ValueError, match="mu_p"):
        atoms.calc.set(mu_p=-1e-3)
    with pytest.raises(TypeError, match="nonsense"):
        atoms.calc.set(nonsense=1.0)


def test_unknown_keyword_is_type_error():
    _, kwargs = _good()
    with pytest.raises(TypeError, match="nonsense"):
        RopeCalculator(**kwargs, nonsense=1.0)


@pytest.mark.parametrize("pbc", [False, (True, False, True), (False, False, False)])
def test_non_periodic_cell_rejected(pbc):
    atoms, _ = _good(3)
    atoms.pbc = pbc
    with pytest.raises(ValueError, match="pbc"):
        atoms.get_potential_energy()


def test_2d_out_of_plane_rejected():
    atoms, _ = _good(2)
    atoms.positions[0, 2] = 0.1
    with pytest.raises(ValueError, match="positions"):
        atoms.get_potential_energy()
    atoms, _ = _good(2)
    atoms.calc = RopeCalculator([1.0, 1.0], [[0, 1]], [2.0], [[0, 0, 1]])
    with pytest.raises(ValueError, match="shifts"):
        atoms.get_potential_energy()


# -- 8. parameter changes after evaluation ---------------------------------------------------

@pytest.mark.parametrize("change", [dict(lambda_c=1.25), dict(lambda_c=0.85), dict(mu=0.2),
                                    dict(mu_p=2.5), dict(mu=1e-3, mu_p=0.5, lambda_c=1.1)],
                         ids=lambda c: ",".join(c))
def test_set_then_evaluate_matches_a_fresh_calculator(dim, change):
    """``calc.set(...)`` after an evaluation: the same results as a calculator built
    with the new parameters, and as the NumPy reference (the term lists built
    with the old parameters must not survive the change)."""
    atoms = rope_system(dim, n=30, seed=3, eps=-0.1)
    calc = atoms.calc
    before = _evaluate(atoms)
    calc.set(**change)
    after = _evaluate(atoms)
    fresh = atoms.copy()
    params = dict(mu=calc.mu, mu_p=calc.mu_p, lambda_c=calc.lambda_c)
    fresh.calc = RopeCalculator(calc.radii, calc.ropes, calc.rest_lengths, calc.shifts,
                                **params)
    expected = _evaluate(fresh)
    assert after[0] != pytest.approx(before[0], rel=1e-6), "the change changes nothing"
    assert after[0] == expected[0] and after[3] == expected[3] and after[4] == expected[4]
    np.testing.assert_array_equal(after[1], expected[1])
    np.testing.assert_array_equal(after[2], expected[2])
    _assert_matches_reference(atoms)


def test_verlet_lists_follow_moves_of_half_a_skin(dim):
    """Lists are exact while no particle moved more than skin/2 (and rebuilt after).

    Two particles just outside the pair list (σ + skin + 0.01) each move 0.7 skin
    towards the other: more than half a skin, so the lists must be rebuilt, and the
    particles now overlap by 0.4 skin − 0.01.
    """
    skin = 0.3
    sigma = 2.0
    gap = sigma + skin + 0.01
    atoms = _pair(dim, 5.0, 5.0 + gap, [1.0, 1.0], skin=skin)
    assert atoms.get_potential_energy() == 0.0
    assert atoms.calc.evaluate(np.ascontiguousarray(atoms.positions[:, :dim]),
                               atoms.cell.array)["n_active"]["energy_repulsion"] == 0
    atoms.positions[0, 0] += 0.7 * skin
    atoms.positions[1, 0] -= 0.7 * skin
    ell = gap - 1.4 * skin
    expected = 0.5 * (1 - ell / sigma) ** 2
    assert atoms.get_potential_energy() == pytest.approx(expected, rel=ANALYTIC_RTOL)
    # Within half a skin: the old lists stay (no rebuild) and stay exact.
    builds = atoms.calc.n_list_builds
    atoms.positions[0, 0] -= 0.2 * skin
    ell += 0.2 * skin
    assert ell < sigma
    assert atoms.get_potential_energy() == pytest.approx(0.5 * (1 - ell / sigma) ** 2,
                                                         rel=ANALYTIC_RTOL)
    assert atoms.calc.n_list_builds == builds


def _loop_energy_gradient(atoms):
    """Energy and gradient of the compiled optimizer loop's kernel (no virial) at ``atoms``."""
    from asestiff.kernels.relax import energy_gradient

    calc = atoms.calc
    dim = 3 if atoms.pbc[2] else 2
    x_nc = np.ascontiguousarray(atoms.positions[:, :dim])
    terms = calc.verlet.ensure(x_nc, atoms.cell.array)
    g = np.empty(x_nc.size)
    return energy_gradient(x_nc.ravel().copy(), dim, *terms, g), g.reshape(-1, dim)


@given(dim=st.sampled_from([2, 3]), seed=st.integers(0, 2**32 - 1), n=st.integers(2, 40),
       phi=st.floats(0.2, 1.2), tilt=st.floats(0.0, 0.5), gamma=st.floats(-1.0, 1.0),
       box_offsets=st.integers(0, 5), log_mu=st.floats(-5.0, 0.0),
       lambda_c=st.floats(0.8, 1.5), rope_factor=st.floats(0.0, 3.0))
def test_optimizer_kernel_is_the_calculator_to_the_bit(dim, seed, n, phi, tilt, gamma,
                                                       box_offsets, log_mu, lambda_c,
                                                       rope_factor):
    """The compiled loop skips the virial (asestiff 0.6.5); energy and forces stay the
    calculator's exactly, so relaxations are unchanged bit for bit."""
    atoms = _random_case(dim, seed, n, phi, tilt, gamma, box_offsets, log_mu, lambda_c,
                         rope_factor)
    assume(atoms is not None)
    x_nc = np.ascontiguousarray(atoms.positions[:, :dim])
    out = atoms.calc.evaluate(x_nc, atoms.cell.array)
    energy, gradient = _loop_energy_gradient(atoms)
    assert energy == out["energy"]
    assert np.array_equal(gradient, -out["forces"])


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_lengths_scale_as_the_model_says(dim, scale):
    """Units are dimensionless: all lengths × s leave the repulsion (a function of ℓ/σ)
    as it is and multiply the rope energy (μ/L (ℓ − L)²/2) by s, at any s. In 3D
    s = 1e-3 makes a cell below spglib's absolute tolerance (1e-5) for its reduction."""
    from conftest import rope_system

    atoms = rope_system(dim, eps=-0.1, gamma=0.3)
    atoms.get_potential_energy()
    parts = {k: atoms.calc.results[k] for k in ("energy_rope", "energy_repulsion")}
    assert all(v > 0 for v in parts.values())
    calc = atoms.calc
    scaled = atoms.copy()
    scaled.set_cell(atoms.cell.array * scale if dim == 3
                    else np.diag([scale, scale, 1.0]) @ atoms.cell.array,
                    scale_atoms=True)
    scaled.calc = RopeCalculator(calc.radii * scale, calc.ropes, calc.rest_lengths * scale,
                                 calc.shifts, mu=calc.mu, mu_p=calc.mu_p, lambda_c=calc.lambda_c)
    scaled.get_potential_energy()
    got = scaled.calc.results
    assert got["energy_repulsion"] == pytest.approx(parts["energy_repulsion"], rel=1e-10)
    assert got["energy_rope"] == pytest.approx(scale * parts["energy_rope"], rel=1e-10)
