"""FiberCalculator: finite differences, Hessian, Ξ, the NumPy reference, bad input.

The test networks are random and small (built here, independent of the
builders): nodes in a periodic box, bonds to every neighbour within a cutoff
(minimum-image shifts), bends at every pair of bonds at a node, rest lengths
and angles perturbed from the built state so that every term is loaded, and two
overlapping inclusion centres with two anchors each, so that both kinds of
repulsion (H_R,a and H_R,b) are active.
"""

import itertools

import numpy as np
import pytest
from conftest import (FD_RTOL, FD_STEP, REF_RTOL, assert_close_scaled, make_atoms,
                      numerical_forces, numerical_stress)
from reference_fiber import reference_fiber_model

from asestiff import FiberCalculator, apply_strain
from asestiff.calculators.fiber import bend_triples, rest_geometry

#: One-sided terms must be this far from their thresholds for a central
#: difference of step FD_STEP not to straddle a switch (100 steps).
FD_MARGIN = 100 * FD_STEP


def random_network(dim, seed=0, n=24, box=4.0, cutoff=1.5, radius=1.1, perturb=True):
    rng = np.random.default_rng(seed)
    h = box * np.eye(dim)
    x = rng.uniform(0, box, (n, dim))
    bonds, shifts = [], []
    for i, j in itertools.combinations(range(n), 2):
        d = x[j] - x[i]
        s = -np.rint(d / box)
        if np.linalg.norm(d + s * box) < cutoff:
            bonds.append((i, j))
            shifts.append(np.concatenate([s, np.zeros(3 - dim)]).astype(int))
    bonds = np.array(bonds)
    shifts = np.array(shifts)
    pairs = [(a, b) for a, b in itertools.combinations(range(len(bonds)), 2)
             if len(set(bonds[a]) & set(bonds[b])) == 1]
    # Two centres (overlapping each other) and two anchors each (nodes 0-3).
    c0 = rng.uniform(0, box, dim)
    c1 = c0 + np.r_[1.6, 0.4, 0.2][:dim]
    x = np.vstack([x, c0, c1])
    body = -np.ones(n + 2, int)
    body[[0, 1, n]] = 0
    body[[2, 3, n + 1]] = 1
    inclusions = dict(centres=np.array([n, n + 1]), radii=np.array([radius, 0.9 * radius]),
                      body=body)
    atoms = make_atoms(x, h)
    rest, angles = rest_geometry(atoms.positions, atoms.cell.array, bonds, shifts, pairs)
    if perturb:
        rest = rest * rng.uniform(0.8, 1.2, len(rest))
        angles = np.clip(angles + rng.uniform(-0.3, 0.3, len(angles)), 0.0, np.pi)
    atoms.calc = FiberCalculator(bonds, rest, shifts, np.array(pairs), angles, mu=1.0,
                                 kappa=0.3, mu_R=2.0, inclusions=inclusions)
    return atoms


def loaded_network(dim, seed=0, eps=-0.1, gamma=0.15):
    atoms = random_network(dim, seed)
    apply_strain(atoms, eps, gamma)
    return atoms


def repulsion_margin(atoms):
    """Smallest |u − σ| over centre pairs and centre-atom pairs (all near images)."""
    calc = atoms.calc
    dim = 3 if atoms.pbc[2] else 2
    x = atoms.positions[:, :dim]
    h = atoms.cell.array[:dim, :dim]
    inc = calc.inclusions
    best = np.inf
    for m, cm in enumerate(inc["centres"]):
        for a in range(len(x)):
            if a == cm or inc["body"][a] == m:
                continue
            sigma = inc["radii"][m] + (inc["radii"][list(inc["centres"]).index(a)]
                                       if a in inc["centres"] else 0.0)
            for img in itertools.product((-1, 0, 1), repeat=dim):
                u = np.linalg.norm(x[a] - x[cm] + np.array(img) @ h)
                best = min(best, abs(u - sigma))
    return best


def test_test_networks_load_every_term(dim):
    atoms = loaded_network(dim)
    calc = atoms.calc
    atoms.get_potential_energy()
    for part in ("energy_stretch", "energy_bend", "energy_repulsion"):
        assert calc.results[part] > 1e-4, part
    n_pair = calc.evaluate(np.ascontiguousarray(atoms.positions[:, :dim]),
                           atoms.cell.array)["n_active"]["energy_repulsion"]
    assert n_pair >= 2  # the two centres overlap each other and at least one node
    assert repulsion_margin(atoms) > FD_MARGIN


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_energy_matches_numpy_reference(dim, seed):
    atoms = loaded_network(dim, seed)
    calc = atoms.calc
    ref = reference_fiber_model(atoms.positions, atoms.cell.array, dim, calc.bonds,
                                calc.rest_lengths, calc.shifts, calc.bend_pairs, calc.rest_angles,
                                calc.parameters["mu"], calc.parameters["kappa"],
                                calc.parameters["mu_R"], calc.inclusions)
    atoms.get_potential_energy()
    for key, value in ref.items():
        assert calc.results[key] == pytest.approx(value, rel=REF_RTOL, abs=1e-14), key


@pytest.mark.parametrize("seed", [0, 1])
def test_forces_match_finite_differences(dim, seed):
    atoms = loaded_network(dim, seed)
    assert repulsion_margin(atoms) > FD_MARGIN
    forces = atoms.get_forces()[:, :dim]
    assert_close_scaled(forces, numerical_forces(atoms), FD_RTOL, "forces")


@pytest.mark.parametrize("seed", [0, 1])
def test_stress_matches_finite_differences(dim, seed):
    atoms = loaded_network(dim, seed)
    assert_close_scaled(atoms.get_stress(), numerical_stress(atoms), FD_RTOL, "stress")


def test_hessian_columns_match_force_differences(dim):
    atoms = loaded_network(dim)
    calc = atoms.calc
    hess = calc.get_hessian(atoms).toarray()
    assert np.allclose(hess, hess.T, rtol=0, atol=1e-12 * np.abs(hess).max())
    n = len(atoms)
    numeric = np.zeros_like(hess)
    for a in range(n):
        for c in range(dim):
            col = []
            for sign in (1, -1):
                atoms.positions[a, c] += sign * FD_STEP
                col.append(-atoms.get_forces()[:, :dim].ravel())
                atoms.positions[a, c] -= sign * FD_STEP
            numeric[:, dim * a + c] = (col[0] - col[1]) / (2 * FD_STEP)
    assert_close_scaled(hess, numeric, FD_RTOL, "hessian")


def _affine_shear(atoms, dg):
    """Shear by dγ about the current state, positions carried affinely."""
    dim = 3 if atoms.pbc[2] else 2
    new = atoms.copy()
    new.calc = atoms.calc
    lam = np.eye(dim)
    lam[0, dim - 1] = dg
    cell = new.cell.array.copy()
    cell[:dim, :dim] = cell[:dim, :dim] @ lam.T
    new.set_cell(cell, scale_atoms=True)
    return new


def test_nonaffine_force_and_born_term_match_finite_differences(dim):
    atoms = loaded_network(dim)
    calc = atoms.calc
    xi, born = calc.nonaffine_force(atoms)
    h = 1e-5
    f_plus = _affine_shear(atoms, h).get_forces()[:, :dim]
    f_minus = _affine_shear(atoms, -h).get_forces()[:, :dim]
    # Ξ = ∂/∂γ (∂H/∂x) along the affine path = −∂F/∂γ.
    assert_close_scaled(xi, -(f_plus - f_minus) / (2 * h), FD_RTOL, "Xi")
    energies = [_affine_shear(atoms, s * h).get_potential_energy() for s in (1, 0, -1)]
    d2 = (energies[0] - 2 * energies[1] + energies[2]) / h**2
    # Second differences lose ~ulp(E)/h² ≈ 1e-6 relative: tolerance 1e-4.
    assert born == pytest.approx(d2, rel=1e-4)
    # The mixed partial the other way round: ∂(V σ_shear)/∂x = Ξ + Gᵀ∇H
    # (the positions of the shear derivative are the reference ones).
    voigt = 4 if dim == 3 else 5
    volume = atoms.get_volume() if dim == 3 else abs(np.linalg.det(atoms.cell.array[:2, :2]))
    grad = -atoms.get_forces()[:, :dim]
    expected = xi.copy()
    expected[:, dim - 1] += grad[:, 0]
    numeric = np.zeros_like(xi)
    for a in range(len(atoms)):
        for c in range(dim):
            vals = []
            for sign in (1, -1):
                atoms.positions[a, c] += sign * FD_STEP
                vals.append(volume * atoms.get_stress()[voigt])
                atoms.positions[a, c] -= sign * FD_STEP
            numeric[a, c] = (vals[0] - vals[1]) / (2 * FD_STEP)
    assert_close_scaled(numeric, expected, FD_RTOL, "d(V sigma)/dx")


def test_built_state_is_stress_free(dim):
    atoms = random_network(dim, perturb=False)
    atoms.calc.set(mu_R=0.0)  # the random centres overlap nodes; the rest is built at rest
    assert atoms.get_potential_energy() == pytest.approx(0.0, abs=1e-26)
    assert np.abs(atoms.get_forces()).max() < 1e-12


def test_translation_invariance(dim):
    atoms = loaded_network(dim)
    e0 = atoms.get_potential_energy()
    f0 = atoms.get_forces().copy()
    atoms.positions[:, :dim] += np.r_[0.37, -1.9, 2.3][:dim]
    assert atoms.get_potential_energy() == pytest.approx(e0, rel=1e-12)
    assert np.allclose(atoms.get_forces(), f0, atol=1e-12 * np.abs(f0).max())


@pytest.mark.parametrize("theta0", [np.pi, 0.5 * np.pi])
def test_straight_and_folded_bends_are_finite(dim, theta0):
    """Three collinear atoms: θ = π exactly; and folded back: θ = 0."""
    for far in (2.0, 0.5):  # x_b at +2 (θ = π) or +0.5 (on the same side: θ = 0)
        x = np.zeros((3, dim))
        x[0, 0], x[1, 0], x[2, 0] = 1.0, 0.0, -1.0 if far == 2.0 else 0.5
        x += 2.0
        atoms = make_atoms(x, 6.0 * np.eye(dim))
        atoms.calc = FiberCalculator([[1, 0], [1, 2]], [1.0, 1.0], bend_pairs=[[0, 1]],
                                     rest_angles=[theta0], kappa=1.0)
        e = atoms.get_potential_energy()
        f = atoms.get_forces()
        assert np.isfinite(e) and np.all(np.isfinite(f))
        theta = np.pi if far == 2.0 else 0.0
        assert e == pytest.approx(0.5 * (theta - theta0) ** 2 / 1.0 + 0.5 * 0.5**2 * (far != 2.0),
                                  rel=1e-12)
        # Deterministic, and the Hessian is finite.
        assert np.array_equal(f, atoms.calc.get_forces(atoms.copy()))
        assert np.all(np.isfinite(atoms.calc.get_hessian(atoms).toarray()))


def test_near_straight_bend_matches_finite_differences(dim):
    x = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [-1.0, 1e-3, 5e-4]])[:, :dim] + 2.0
    atoms = make_atoms(x, 6.0 * np.eye(dim))
    atoms.calc = FiberCalculator([[1, 0], [1, 2]], [1.0, 1.0], bend_pairs=[[0, 1]],
                                 rest_angles=[2.0], kappa=1.0)
    assert_close_scaled(atoms.get_forces()[:, :dim], numerical_forces(atoms, h=1e-7), 1e-5,
                        "forces near theta = pi")


def test_bend_triples_orientation():
    bonds = np.array([[0, 1], [2, 1], [1, 3]])
    shifts = np.array([[1, 0, 0], [0, 1, 0], [0, 0, -1]])
    c, a, b, sa, sb = bend_triples(bonds, shifts, np.array([[0, 1], [1, 2]]))
    assert list(c) == [1, 1] and list(a) == [0, 2] and list(b) == [2, 3]
    # Segment from the shared atom: reversed bonds flip their shift.
    assert sa.tolist() == [[-1, 0, 0], [0, -1, 0]] and sb.tolist() == [[0, -1, 0], [0, 0, -1]]


@pytest.mark.parametrize("kwargs, name", [
    (dict(bonds=[[0, 5]], n_atoms=2), "bonds"),
    (dict(bonds=[[0, 0]]), "bonds"),
    (dict(rest_lengths=[0.0]), "rest_lengths"),
    (dict(rest_lengths=[5e-324]), "rest_lengths"),
    (dict(rest_lengths=[np.nan]), "rest_lengths"),
    (dict(bend_pairs=[[0, 0]], rest_angles=[1.0]), "bend_pairs"),
    (dict(bend_pairs=[[0, 3]], rest_angles=[1.0]), "bend_pairs"),
    (dict(bend_pairs=[[0, 0]]), "rest_angles"),
    (dict(mu=-1.0), "mu"),
    (dict(kappa=np.inf), "kappa"),
    (dict(inclusions=dict(centres=[2], radii=[1.0], body=[-1, -1])), "centres"),
    (dict(inclusions=dict(centres=[2], radii=[1.0], body=[-1, -1, 1])), "body"),
    (dict(inclusions=dict(centres=[2], radii=[0.0], body=[-1, -1, 0])), "radii"),
])
def test_bad_input_names_the_argument(kwargs, name):
    args = dict(bonds=[[0, 1]], rest_lengths=[1.0])
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        FiberCalculator(**args)


def test_atoms_mismatch_and_thin_cell_are_rejected():
    atoms = random_network(3)
    calc = atoms.calc
    with pytest.raises(ValueError, match="particles"):
        calc.get_potential_energy(atoms[:-1])
    thin = atoms.copy()
    thin.calc = calc
    thin.set_cell(np.diag([4.0, 4.0, 1.5]), scale_atoms=True)
    with pytest.raises(ValueError, match="cell"):
        thin.get_potential_energy()
    with pytest.raises(ValueError, match="x_nc"):
        calc.evaluate(np.zeros((3, 3)), atoms.cell.array)


@pytest.mark.parametrize("change", [dict(mu=2.5), dict(kappa=0.05), dict(mu_R=7.0),
                                    dict(mu=0.5, kappa=1.0, mu_R=0.5)],
                         ids=lambda c: ",".join(c))
def test_set_then_evaluate_matches_a_fresh_calculator(dim, change):
    """``calc.set(...)`` after an evaluation gives the results of a fresh calculator
    with the new parameters and of the NumPy reference."""
    atoms = loaded_network(dim)
    calc = atoms.calc
    e0 = atoms.get_potential_energy()
    calc.set(**change)
    e1 = atoms.get_potential_energy()
    f1, s1 = atoms.get_forces().copy(), atoms.get_stress().copy()
    assert e1 != pytest.approx(e0, rel=1e-6), "the change changes nothing"
    fresh = atoms.copy()
    fresh.calc = FiberCalculator(calc.bonds, calc.rest_lengths, calc.shifts, calc.bend_pairs,
                                 calc.rest_angles, inclusions=calc.inclusions,
                                 **{k: calc.parameters[k] for k in ("mu", "kappa", "mu_R")})
    assert fresh.get_potential_energy() == e1
    np.testing.assert_array_equal(fresh.get_forces(), f1)
    np.testing.assert_array_equal(fresh.get_stress(), s1)
    p = calc.parameters
    ref = reference_fiber_model(atoms.positions, atoms.cell.array, dim, calc.bonds,
                                calc.rest_lengths, calc.shifts, calc.bend_pairs, calc.rest_angles,
                                p["mu"], p["kappa"], p["mu_R"], calc.inclusions)
    for part in ("energy_stretch", "energy_bend", "energy_repulsion"):
        assert calc.results[part] == pytest.approx(ref[part], rel=REF_RTOL), part


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_optimizer_kernel_is_the_calculator_to_the_bit(dim, seed):
    """Bonds, bends and repulsion: the compiled loop's energy and gradient (no virial)
    equal the calculator's energy and −forces exactly."""
    from asestiff.kernels.relax import energy_gradient, energy_gradient_virial

    atoms = loaded_network(dim, seed)
    calc = atoms.calc
    x_nc = np.ascontiguousarray(atoms.positions[:, :dim])
    out = calc.evaluate(x_nc, atoms.cell.array)
    assert out["energy_bend"] > 0 and out["n_active"]["energy_repulsion"] > 0
    terms = calc.verlet.ensure(x_nc, atoms.cell.array)
    g = np.empty(x_nc.size)
    energy = energy_gradient(x_nc.ravel().copy(), dim, *terms, g)
    assert energy == out["energy"]
    assert np.array_equal(g.reshape(-1, dim), -out["forces"])
    # With the virial asked for: the calculator's virial, and nothing else moves.
    virial, g_virial = np.zeros((dim, dim)), np.empty(x_nc.size)
    assert energy_gradient_virial(x_nc.ravel().copy(), dim, *terms, g_virial, virial,
                                  True) == energy
    assert np.array_equal(g_virial, g)
    assert np.array_equal(virial, out["virial"]) and np.abs(virial).max() > 0
