"""Shared builders, finite-difference helpers and named tolerances.

Every tolerance used by the suite is defined (and justified) here, or next to
the one test that needs a special one.
"""

import os
import sys

import numpy as np
import pytest
from ase import Atoms
from ase.calculators.fd import calculate_numerical_forces, calculate_numerical_stress

sys.path.insert(0, os.path.dirname(__file__))

from reference import reference_rope_model, threshold_margin  # noqa: E402

from asestiff import RopeCalculator, apply_strain  # noqa: E402
from asestiff.structures import delaunay_ropes, random_packing  # noqa: E402

try:
    from hypothesis import settings

    # Property tests are part of the fast suite: few, reproducible examples.
    settings.register_profile("asestiff", max_examples=25, derandomize=True, deadline=None,
                              print_blob=True)
    settings.load_profile("asestiff")
except ImportError:  # pragma: no cover - hypothesis is in the [test] extra
    pass

DIMS = (2, 3)

# -- tolerances ---------------------------------------------------------------------

#: Finite-difference step (displacement, length units, and strain). The energy is
#: piecewise quadratic in the term lengths, smooth away from thresholds: the
#: central-difference truncation error is ~ h² E''' / 6 ~ 1e-10 relative at
#: h = 1e-5 (measured: 1e-8 at h = 1e-4, scaling as h²), and the round-off error is
#: ~ ulp(E) / h ~ 1e-16 · E / 1e-5 ~ 1e-11 · E. h = 1e-5 balances the two; tests
#: assert that no term is within FD_MARGIN of its threshold.
FD_STEP = 1e-5
#: No active/inactive switch may happen inside [x - h, x + h]: a hundred steps of
#: distance from every threshold (ropes: λ_c ℓ_0, contacts: r_i + r_j).
FD_MARGIN = 100 * FD_STEP
#: The design's quality bar for finite differences (relative to the largest
#: component); the error budget above is ~1e-10, so this is not tight.
FD_RTOL = 1e-6

#: The fast kernels and the NumPy reference evaluate the same formulas in a
#: different order and build term vectors differently (shift @ cell on unwrapped
#: positions versus nearest-image rounding). Each term vector then differs by a few
#: ulp of the largest coordinate, |δd| ≲ 8 ulp(max |x|) ~ 1e-14 for |x| ≲ 100, so
#: a term's energy differs by |φ'| |δd| and the sum by ≲ Σ|φ'| · 1e-14. For the
#: systems here (φ' ≤ μ_p / σ ~ 0.5, E ~ 0.01-1 per term) that is < 1e-12 relative;
#: 1e-9 leaves three orders of magnitude for summation-order effects.
REF_RTOL = 1e-9

#: Two evaluations of the same physical configuration written differently
#: (translated, wrapped by lattice vectors, in an equivalent sheared basis) differ
#: only by the round-off of forming x_j - x_i + shift @ cell, the same few-ulp
#: argument as REF_RTOL.
ROUNDOFF_RTOL = 1e-9


# -- builders ------------------------------------------------------------------------

def load_script(path, name=None):
    """A repository script (``benchmarks/…``, ``data/…``) imported as a module, by its path
    from the repository root; scripts are not a package, so tests load them by file."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / path
    spec = importlib.util.spec_from_file_location(name or path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def make_atoms(x, h):
    """``ase.Atoms`` from positions ``x`` (N, dim) and in-plane cell ``h`` (dim, dim)."""
    x = np.asarray(x, float)
    h = np.asarray(h, float)
    n, dim = x.shape
    positions = np.zeros((n, 3))
    positions[:, :dim] = x
    cell = np.eye(3)
    cell[:dim, :dim] = h
    return Atoms(f"X{n}", positions=positions, cell=cell, pbc=(True, True, dim == 3))


def dimension(atoms):
    return 3 if atoms.pbc[2] else 2


def rope_system(dim, n=30, phi=0.5, seed=3, lambda_c=1.0, mu=0.05, mu_p=1.0, kick=0.3,
                eps=0.0, gamma=0.0):
    """Random centres (with overlaps), Delaunay ropes at rest, then random kicks.

    The kicks (Gaussian, ``kick`` per component) stretch about half of the ropes
    past λ_c ℓ_0 = ℓ_0 (λ_c = 1) and leave contacts overlapping; the strain
    (ε, γ) is then applied affinely. ``mu`` defaults to 0.05 so that rope forces
    are of the same order as contact forces and a finite-difference check of the
    total force is a real check of both terms.
    """
    atoms = random_packing(dim, n, phi, seed)
    ropes, shifts, rest = delaunay_ropes(atoms.positions, atoms.cell.array, dim)
    rng = np.random.default_rng(seed + 1000)
    atoms.positions[:, :dim] += kick * rng.standard_normal((n, dim))
    atoms.calc = RopeCalculator(atoms.arrays["radii"], ropes, rest, shifts, mu=mu, mu_p=mu_p,
                                lambda_c=lambda_c)
    if eps or gamma:
        apply_strain(atoms, eps, gamma)
    return atoms


def reference(atoms, calc=None):
    """:func:`reference.reference_rope_model` with the calculator's parameters."""
    calc = atoms.calc if calc is None else calc
    return reference_rope_model(atoms.positions, atoms.cell.array, dimension(atoms), calc.radii,
                                calc.ropes, calc.rest_lengths, calc.shifts, calc.mu, calc.mu_p,
                                calc.lambda_c)


def margin(atoms):
    calc = atoms.calc
    return threshold_margin(atoms.positions, atoms.cell.array, dimension(atoms), calc.radii,
                            calc.ropes, calc.rest_lengths, calc.shifts, calc.lambda_c)


# -- finite differences ------------------------------------------------------------

def numerical_forces(atoms, h=FD_STEP):
    """−∂E/∂x by central differences (ASE), in-plane components only in 2D: (N, dim)."""
    return calculate_numerical_forces(atoms, eps=h, icarts=range(dimension(atoms)))


def numerical_stress_2d(atoms, h=FD_STEP):
    """(1/V) ∂E/∂ε for a 2D cell, Voigt (6,), by central differences.

    ASE's ``calculate_numerical_stress`` also strains the out-of-plane axis, which
    a 2D cell rejects; here only ε_xx, ε_yy and ε_xy = ε_yx of ``cell[:2, :2]`` are
    varied (atoms scaled with the cell), as ASE does in 3D.
    """
    cell0 = atoms.cell.array.copy()
    volume = abs(np.linalg.det(cell0[:2, :2]))
    sigma = np.zeros((3, 3))
    try:
        for a, b in ((0, 0), (1, 1), (0, 1)):
            energies = []
            for sign in (1.0, -1.0):
                strain = np.eye(2)
                if a == b:
                    strain[a, a] += sign * h
                else:  # symmetric shear: total engineering strain h
                    strain[a, b] = strain[b, a] = sign * 0.5 * h
                cell = cell0.copy()
                cell[:2, :2] = cell0[:2, :2] @ strain
                atoms.set_cell(cell, scale_atoms=True)
                energies.append(atoms.get_potential_energy())
            sigma[a, b] = sigma[b, a] = (energies[0] - energies[1]) / (2 * h * volume)
    finally:
        atoms.set_cell(cell0, scale_atoms=True)
    return sigma[[0, 1, 2, 1, 0, 0], [0, 1, 2, 2, 2, 1]]


def numerical_stress(atoms, h=FD_STEP):
    """(1/V) ∂E/∂ε, Voigt (6,): ASE's helper in 3D, :func:`numerical_stress_2d` in 2D."""
    if dimension(atoms) == 3:
        return calculate_numerical_stress(atoms, eps=h, voigt=True)
    return numerical_stress_2d(atoms, h)


def assert_close_scaled(actual, expected, rtol, what=""):
    """|actual - expected| ≤ rtol · max|expected| componentwise (a scale-aware test).

    Components much smaller than the largest carry an absolute error of the
    largest one's size (round-off of the total energy), so the scale is global.
    """
    actual = np.asarray(actual, float)
    expected = np.asarray(expected, float)
    assert actual.shape == expected.shape, (what, actual.shape, expected.shape)
    assert np.all(np.isfinite(actual)), what
    scale = np.max(np.abs(expected))
    assert scale > 0, f"{what}: reference is identically zero, the test checks nothing"
    err = np.max(np.abs(actual - expected))
    assert err <= rtol * scale, f"{what}: max error {err:.3e} > {rtol:.1e} x scale {scale:.3e}"


@pytest.fixture(params=DIMS, ids=lambda d: f"{d}D")
def dim(request):
    return request.param
