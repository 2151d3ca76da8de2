"""Numerical stress tests: degenerate geometry, thresholds, extreme stiffness
ratios and energy scales, extreme cells, far-away images, determinism.

Each case must give finite, deterministic results that match finite
differences where the energy is smooth (never NaN, never a hang).
"""

import numpy as np
import pytest

from conftest import (
    FD_MARGIN,
    FD_RTOL,
    FD_STEP,
    REF_RTOL,
    ROUNDOFF_RTOL,
    assert_close_scaled,
    dimension,
    make_atoms,
    margin,
    numerical_forces,
    numerical_stress,
    reference,
    rope_system,
)

from asestiff import RopeCalculator
from asestiff.structures import delaunay_ropes, random_packing

NO_ROPES = np.zeros((0, 2), np.int64)

#: Closed forms evaluated from the same stored ℓ: a handful of flops, a few ulp.
ANALYTIC_RTOL = 1e-12


def _all_finite(atoms):
    results = [atoms.get_potential_energy(), atoms.get_forces(), atoms.get_stress(),
               atoms.calc.get_hessian(atoms).toarray()]
    return all(np.all(np.isfinite(r)) for r in results)


def _fd_gradient(atoms, getter, h=FD_STEP):
    """−∂getter/∂x by central differences, (N, dim)."""
    dim = dimension(atoms)
    x0 = atoms.positions.copy()
    out = np.zeros((len(atoms), dim))
    try:
        for a in range(len(atoms)):
            for c in range(dim):
                vals = []
                for sign in (1.0, -1.0):
                    x = x0.copy()
                    x[a, c] += sign * h
                    atoms.positions = x
                    vals.append(getter(atoms))
                out[a, c] = -(vals[0] - vals[1]) / (2 * h)
    finally:
        atoms.positions = x0
    return out


# -- degenerate geometry -----------------------------------------------------------------

@pytest.mark.parametrize("mu_p", [1.0, 2.5])
def test_coincident_centres(dim, mu_p):
    """ℓ = 0: energy μ_p/2 (1 - 0)², force zero (direction undefined), no NaN."""
    x = np.full((3, dim), 4.0)
    x[2, 0] = 9.0  # a third, isolated particle
    atoms = make_atoms(x, 20.0 * np.eye(dim))
    atoms.calc = RopeCalculator([1.0, 1.2, 1.0], [[0, 1]], [1.0], mu_p=mu_p)
    assert atoms.get_potential_energy() == mu_p / 2
    assert atoms.calc.results["energy_rope"] == 0.0  # a rope of length 0 is slack
    assert np.all(atoms.get_forces() == 0.0)
    assert np.all(atoms.get_stress() == 0.0)
    assert _all_finite(atoms)


def test_coincident_centres_in_a_packing(dim):
    """A coincident pair inside a packing: everything else still matches FD."""
    atoms = rope_system(dim, n=30, seed=3, gamma=0.3)
    atoms.positions[1] = atoms.positions[0]
    # The coincident pair contributes μ_p/2 and no force, so FD (which sees a
    # smooth quadratic in |d| → |h|, a kink at 0) is checked on the others only.
    forces = atoms.get_forces()[:, :dim]
    assert _all_finite(atoms)
    ref = reference(atoms)
    assert atoms.get_potential_energy() == pytest.approx(ref["energy"], rel=REF_RTOL)
    fd = numerical_forces(atoms)
    assert_close_scaled(forces[2:], fd[2:], FD_RTOL, "forces")


def test_all_particles_at_one_point(dim):
    n = 6
    atoms = make_atoms(np.full((n, dim), 1.5), 10.0 * np.eye(dim))
    atoms.calc = RopeCalculator(np.ones(n), NO_ROPES, [])
    assert atoms.get_potential_energy() == pytest.approx(n * (n - 1) / 2 * 0.5, rel=1e-15)
    assert np.all(atoms.get_forces() == 0) and _all_finite(atoms)


# -- exactly at thresholds -----------------------------------------------------------------

def _exact_direction(dim):
    """A direction with exact ℓ: (3, 4)/5 in the plane, (2, 3, 6)/7 in 3D."""
    return (np.array([3.0, 4.0]) / 5.0, 5.0) if dim == 2 else (np.array([2.0, 3.0, 6.0]), 7.0)


def test_rope_exactly_at_slack_length(dim):
    vec, ell = _exact_direction(dim)
    if dim == 2:
        vec, ell = 5.0 * vec, 5.0  # (3, 4): ℓ = 5 exactly
    x = np.array([np.full(dim, 2.0), 2.0 + vec])
    atoms = make_atoms(x, 30.0 * np.eye(dim))
    # λ_c ℓ_0 = 2.5 × 2 = 5 (or 7) exactly.
    atoms.calc = RopeCalculator([0.5, 0.5], [[0, 1]], [ell / 2.5], mu=1.0, lambda_c=2.5)
    assert atoms.get_potential_energy() == 0.0
    assert np.all(atoms.get_forces() == 0.0) and np.all(atoms.get_stress() == 0.0)
    assert not atoms.calc.get_hessian(atoms).toarray().any()


def test_delaunay_ropes_at_rest_are_slack(dim):
    """Ropes built at their current lengths (λ_c = 1): at the threshold to round-off."""
    atoms = random_packing(dim, 100, 0.3, 2)
    ropes, shifts, rest = delaunay_ropes(atoms.positions, atoms.cell.array, dim)
    mu = 1e-5
    atoms.calc = RopeCalculator(np.full(len(atoms), 1e-3), ropes, rest, shifts, mu=mu)
    e = atoms.get_potential_energy()
    # ℓ and λ_c ℓ_0 agree to a few ulp (different summation order of |d|²), so a
    # rope is at most ~ 4 ulp(ℓ) ~ 1e-15 ℓ taut: energy ≤ M μ (1e-15)² ℓ / 2.
    assert 0.0 <= e <= len(ropes) * mu * (1e-15) ** 2 * rest.max()
    assert np.max(np.abs(atoms.get_forces())) <= mu * 1e-15
    assert _all_finite(atoms)


def test_contact_exactly_at_touching(dim):
    vec, ell = _exact_direction(dim)
    if dim == 2:
        vec, ell = 5.0 * vec, 5.0
    x = np.array([np.full(dim, 2.0), 2.0 + vec])
    atoms = make_atoms(x, 30.0 * np.eye(dim))
    atoms.calc = RopeCalculator([ell / 2, ell / 2], NO_ROPES, [])
    assert atoms.get_potential_energy() == 0.0
    assert np.all(atoms.get_forces() == 0.0) and np.all(atoms.get_stress() == 0.0)
    # Slightly closer (1e-9, well above the resolution ulp(ℓ) ~ 1e-15 of ℓ
    # itself): a tiny positive energy and a repulsive force.
    atoms.positions[1, 0] -= 1e-9
    assert atoms.get_potential_energy() > 0.0
    assert atoms.get_forces()[1, 0] > 0.0


def test_lattice_exactly_at_touching(dim):
    """A square/cubic crystal of touching unit spheres: exactly zero everywhere."""
    k = 4
    grid = np.array(np.meshgrid(*[np.arange(k)] * dim, indexing="ij")).reshape(dim, -1).T
    atoms = make_atoms(2.0 * grid + 0.5, 2.0 * k * np.eye(dim))
    atoms.calc = RopeCalculator(np.ones(len(grid)), NO_ROPES, [])
    assert atoms.get_potential_energy() == 0.0
    assert np.all(atoms.get_forces() == 0.0) and np.all(atoms.get_stress() == 0.0)
    # Scaled down by one part in 1e6: every contact overlaps by δ/σ = 1e-6 and the
    # forces cancel. The scaled positions are rounded by ulp(L), so each overlap
    # carries an error of ~ulp(2) / 2e-6 ~ 2e-10 relative (hence rel=1e-8 on E),
    # and the residual force is that rounding times the contact stiffness
    # μ_p/σ², at most a few ulp(L) (2 contacts per axis, both rounded).
    box = 2.0 * k
    atoms.set_cell(atoms.cell * (1 - 1e-6), scale_atoms=True)
    n_contacts = len(grid) * dim
    e = atoms.get_potential_energy()
    assert e == pytest.approx(n_contacts * 0.5 * (1e-6) ** 2, rel=1e-8)
    assert np.max(np.abs(atoms.get_forces())) <= 4 * np.spacing(box) * 1.0 / 2.0**2 * 2


# -- extreme stiffness ratio and energy scales --------------------------------------------

def test_stiffness_ratio_1e8(dim):
    """μ/μ_p = 1e-8: the rope forces survive next to contacts 1e8 times stiffer."""
    atoms = rope_system(dim, n=30, seed=3, mu=1e-8, gamma=0.3)
    calc = atoms.calc
    forces = atoms.get_forces()[:, :dim].copy()
    assert calc.results["energy_rope"] > 0 and calc.results["energy_repulsion"] > 0
    assert margin(atoms) > FD_MARGIN
    # The total, dominated by contacts.
    assert_close_scaled(forces, numerical_forces(atoms), FD_RTOL, "total forces")
    # The rope part on its own scale (1e-8 smaller): F - F(μ = 0) against the FD of
    # energy_rope. Its round-off is that of the rope energy, not of the total.
    contacts_only = atoms.copy()
    contacts_only.calc = RopeCalculator(calc.radii, calc.ropes, calc.rest_lengths, calc.shifts,
                                        mu=0.0, mu_p=calc.mu_p, lambda_c=calc.lambda_c)
    rope_forces = forces - contacts_only.get_forces()[:, :dim]
    fd_rope = _fd_gradient(atoms, lambda a: a.calc.get_property("energy_rope", a))
    assert np.max(np.abs(fd_rope)) < 1e-6 * np.max(np.abs(forces))
    # Subtracting two totals of size |F| leaves ~ulp(|F|) ~ 1e-17 absolute, i.e.
    # ~1e-8 relative to rope forces ~1e-9: FD_RTOL still holds with margin.
    assert_close_scaled(rope_forces, fd_rope, FD_RTOL, "rope forces")


def test_energy_1e_minus_20_per_particle_scaled_moduli(dim):
    """Tiny energies from tiny moduli: floating point is scale invariant, so FD and
    reference agree to the usual relative tolerances (no hidden absolute epsilons)."""
    atoms = rope_system(dim, n=30, seed=3, mu=5e-22, mu_p=1e-20, gamma=0.3)
    e = atoms.get_potential_energy()
    assert 1e-22 < e / len(atoms) < 1e-19
    assert atoms.calc.results["energy_rope"] > 0
    assert margin(atoms) > FD_MARGIN
    assert_close_scaled(atoms.get_forces()[:, :dim], numerical_forces(atoms), FD_RTOL, "forces")
    assert_close_scaled(atoms.get_stress(), numerical_stress(atoms), FD_RTOL, "stress")
    assert e == pytest.approx(reference(atoms)["energy"], rel=REF_RTOL, abs=0)


@pytest.mark.parametrize("kind", ["rope", "contact"])
def test_energy_1e_minus_20_per_particle_tiny_stretch(dim, kind):
    """Tiny energies from tiny stretches (1e-7 rope, 3e-10 overlap) at O(1) moduli.

    Finite differences are not meaningful here (the step would have to be below
    the stretch, where ulp(x)/h ~ 1e-6), so the closed form is the check. The
    stored ℓ is exact (Sterbenz: x_j - x_i with x_j ≈ x_i), and so is ℓ - thr.
    """
    x = np.full((2, dim), 2.0)
    if kind == "rope":
        mu, big_l, s = 1e-5, 3.0, 1.1e-7
        x[1, 0] = 5.0 + s
        ell = x[1, 0] - x[0, 0]
        calc = RopeCalculator([0.25, 0.25], [[0, 1]], [big_l], mu=mu)
        phi = 0.5 * mu * (ell - big_l) ** 2 / big_l
        dphi = mu * (ell - big_l) / big_l
    else:
        sigma = 2.0
        x[1, 0] = 4.0 - 2.83e-10
        ell = x[1, 0] - x[0, 0]
        calc = RopeCalculator([1.0, 1.0], NO_ROPES, [])
        phi = 0.5 * (1 - ell / sigma) ** 2
        dphi = -(1 - ell / sigma) / sigma
    atoms = make_atoms(x, 20.0 * np.eye(dim))
    atoms.calc = calc
    e = atoms.get_potential_energy()
    assert 0.5e-20 < e / 2 < 2e-20
    assert e == pytest.approx(phi, rel=ANALYTIC_RTOL, abs=0)
    f = atoms.get_forces()
    assert f[1, 0] == pytest.approx(-dphi, rel=ANALYTIC_RTOL, abs=0)
    assert f[0, 0] == -f[1, 0] and np.all(f[:, 1:] == 0)
    assert atoms.get_stress()[0] == pytest.approx(dphi * ell / 20.0**dim, rel=ANALYTIC_RTOL)


# -- extreme cells ----------------------------------------------------------------------------

#: Seeds for which no term lies within FD_MARGIN of its threshold and some ropes
#: are taut (found once; the configurations are deterministic).
EXTREME = {
    (2, -0.6, 0.0): 3, (2, 0.0, 1.0): 3, (2, 0.0, -1.0): 3, (2, -0.6, 1.0): 3,
    (2, -0.6, -1.0): 3,
    (3, -0.6, 0.0): 7, (3, 0.0, 1.0): 3, (3, 0.0, -1.0): 10, (3, -0.6, 1.0): 7,
    (3, -0.6, -1.0): 6,
}


@pytest.mark.parametrize("eps, gamma", [(-0.6, 0.0), (0.0, 1.0), (0.0, -1.0), (-0.6, 1.0),
                                        (-0.6, -1.0)])
def test_extreme_cells(dim, eps, gamma):
    atoms = rope_system(dim, n=30, seed=EXTREME[dim, eps, gamma], eps=eps, gamma=gamma)
    e = atoms.get_potential_energy()
    calc = atoms.calc
    assert calc.results["energy_rope"] > 0 and calc.results["energy_repulsion"] > 0
    assert margin(atoms) > FD_MARGIN
    ref = reference(atoms)
    assert e == pytest.approx(ref["energy"], rel=REF_RTOL, abs=0)
    assert_close_scaled(atoms.get_forces()[:, :dim], ref["forces"], REF_RTOL, "forces vs ref")
    assert_close_scaled(atoms.get_forces()[:, :dim], numerical_forces(atoms), FD_RTOL, "forces")
    assert_close_scaled(atoms.get_stress(), numerical_stress(atoms), FD_RTOL, "stress")


# -- far-away images ---------------------------------------------------------------------------

@pytest.mark.parametrize("boxes", [50, 1000])
def test_particles_many_boxes_away(dim, boxes):
    """Unwrapped positions many boxes away give the wrapped configuration's results."""
    atoms = rope_system(dim, n=40, seed=4, gamma=0.4)
    calc = atoms.calc
    rng = np.random.default_rng(2)
    m = np.zeros((len(atoms), 3), np.int64)
    m[:, :dim] = rng.integers(-boxes, boxes + 1, (len(atoms), dim))
    far = atoms.copy()
    far.positions += m @ atoms.cell.array
    shifts = calc.shifts + m[calc.ropes[:, 0]] - m[calc.ropes[:, 1]]
    far.calc = RopeCalculator(calc.radii, calc.ropes, calc.rest_lengths, shifts, mu=calc.mu,
                              lambda_c=calc.lambda_c)
    e0, f0 = atoms.get_potential_energy(), atoms.get_forces()
    e1, f1 = far.get_potential_energy(), far.get_forces()
    # Storing x + m @ cell rounds it by ulp(|x|) ~ 2e-16 boxes × L: the physical
    # configuration itself moves by δx ~ 1e-13 (50 boxes) or 2e-12 (1000 boxes);
    # E moves by ≲ N |F| δx ≲ 1e-10 relative: scale ROUNDOFF_RTOL by boxes / 50.
    rtol = ROUNDOFF_RTOL * max(1.0, boxes / 50)
    assert e1 == pytest.approx(e0, rel=rtol, abs=0)
    assert_close_scaled(f1, f0, rtol, "forces")
    assert_close_scaled(far.get_stress(), atoms.get_stress(), rtol, "stress")
    assert far.calc.results["energy_rope"] == pytest.approx(calc.results["energy_rope"], rel=rtol)


# -- determinism ---------------------------------------------------------------------------------

def _results(atoms):
    calc = atoms.calc
    return (atoms.get_potential_energy(), atoms.get_forces().copy(), atoms.get_stress().copy(),
            calc.results["energy_rope"], calc.results["energy_repulsion"],
            calc.get_hessian(atoms).toarray())


def _identical(a, b):
    return all(np.array_equal(x, y) for x, y in zip(a, b))


def test_deterministic(dim):
    a = rope_system(dim, n=60, seed=9, eps=-0.1, gamma=0.5)
    b = rope_system(dim, n=60, seed=9, eps=-0.1, gamma=0.5)
    first = _results(a)
    assert _identical(first, _results(b)), "two calculators on the same input differ"
    a.calc.reset()
    assert _identical(first, _results(a)), "a reset calculator differs from its first result"
    c = a.copy()
    c.calc = RopeCalculator(a.calc.radii, a.calc.ropes, a.calc.rest_lengths, a.calc.shifts,
                            mu=a.calc.mu, lambda_c=a.calc.lambda_c)
    assert _identical(first, _results(c))


# -- dilute systems ------------------------------------------------------------------------------

@pytest.mark.parametrize("box", [1e3, 1e6])
def test_dilute_huge_box(dim, box):
    """A few particles in a box 1e3-1e6 times wider than the cutoff: no bin
    explosion (memory or time), and the contacts and ropes that exist are found."""
    rng = np.random.default_rng(0)
    x = rng.uniform(0.0, box, (8, dim))
    x[1] = x[0]
    x[1, 0] += 0.015  # overlaps particle 0 (σ = 0.02)
    x[3] = x[2]
    x[3, -1] -= 0.019  # overlaps particle 2 ...
    x[2] -= box * np.eye(dim)[0]  # ... through a periodic image
    x[5] = x[4]
    x[5, 0] += 0.7  # a taut rope (λ_c ℓ_0 = 0.5 < ℓ)
    atoms = make_atoms(x, box * np.eye(dim))
    atoms.calc = RopeCalculator(np.full(8, 0.01), [[4, 5]], [0.5], mu=1.0)
    ref = reference(atoms)
    assert ref["energy_repulsion"] > 0 and ref["energy_rope"] > 0
    # REF_RTOL assumed |x| ≲ 100; the error of a term vector grows with ulp(|x|),
    # so the tolerance scales with box / 100 (1e-5 at 1e6: ulp(1e6) ~ 1e-10
    # against overlaps of ~1e-3 is ~1e-7 relative, still 100 times below).
    rtol = REF_RTOL * box / 1e2
    for key in ("energy_rope", "energy_repulsion"):
        atoms.get_potential_energy()
        assert atoms.calc.results[key] == pytest.approx(ref[key], rel=rtol, abs=0), key
    assert_close_scaled(atoms.get_forces()[:, :dim], ref["forces"], rtol, "forces")
