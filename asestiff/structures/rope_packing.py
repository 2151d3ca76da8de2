"""The paper's rope-model samples: grown packings tied by Delaunay ropes."""

import numpy as np

from ..calculators import RopeCalculator
from ..calculators.base import as_float_array, integer_at_least
from ..cell import cell_volume
from ..optimize import LBFGS
from .packing import default_radii, random_packing
from .ropes import delaunay_ropes

__all__ = ["rope_packing", "grow_packing", "PHI_MAX", "GROWTH_ENERGY_TOL"]

#: Largest φ0 accepted per dimension. Radius growth from random centres must
#: end in an overlap-free state, which exists only below random close packing
#: (φ_j ≈ 0.64 for spheres, 0.84 for the 1:1.4 disks); close to it the final
#: relaxation slows without bound, so we stop a little short.
PHI_MAX = {3: 0.62, 2: 0.82}

#: A grown packing counts as overlap-free when E/N ≤ this (with μ_p = 1 the
#: largest remaining overlap is then below sqrt(2e-24) ≈ 1.4e-12 of a contact
#: distance) — in practice L-BFGS lands on E = 0 exactly, since the energy is
#: exactly zero once every overlap has opened.
GROWTH_ENERGY_TOL = 1e-24


def grow_packing(atoms, radii, steps=20, fmax=1e-13, max_iter=100_000):
    """Grow radii from 0 to ``radii`` in ``steps`` steps, relaxing after each.

    The radii scale as s_k = (k/steps)^(1/dim) (equal steps in volume
    fraction); each intermediate relaxation stops as soon as E/N ≤ 1e-16
    (its overlaps are then below 1e-8 of a contact distance, and the next
    growth step dominates them), the last one at E/N ≤
    :data:`GROWTH_ENERGY_TOL` or ``fmax`` (a contact with force f holds
    f²σ²/(2μ_p) of energy, so fmax = 1e-13 is what E/N ≤ 1e-24 needs).

    Parameters
    ----------
    atoms : ase.Atoms
        Centres (modified in place).
    radii : (N,) float
        Final radii.

    Returns
    -------
    dict
        ``energy_per_particle``, ``max_overlap`` (largest (σ − ℓ)/σ), ``iterations``.

    Raises
    ------
    RuntimeError
        If the final relaxation does not reach an overlap-free state.
    """
    radii = np.asarray(radii, dtype=float)
    n = len(atoms)
    dim = 3 if atoms.pbc[2] else 2
    no_ropes = np.zeros((0, 2), np.int64)
    iterations = 0
    for k in range(1, steps + 1):
        last = k == steps
        scale = (k / steps) ** (1.0 / dim)
        atoms.calc = RopeCalculator(scale * radii, no_ropes, np.zeros(0))
        opt = LBFGS(atoms)
        target = n * (GROWTH_ENERGY_TOL if last else 1e-16)
        opt.run(fmax=fmax if last else 1e-8, steps=max_iter, energy_target=target)
        iterations += opt.result.nit
    energy = opt.result.energy
    if energy > n * GROWTH_ENERGY_TOL:
        raise RuntimeError(f"radius growth ended with E/N = {energy / n:.3e} > "
                           f"{GROWTH_ENERGY_TOL:.0e}: no overlap-free state found "
                           f"({opt.result.message})")
    return dict(energy_per_particle=energy / n, max_overlap=_max_overlap(atoms, radii, dim),
                iterations=iterations)


def _max_overlap(atoms, radii, dim):
    x = np.ascontiguousarray(atoms.positions[:, :dim])
    i, j, off, sigma = atoms.calc.term_list("energy_repulsion", x, atoms.cell.array)[:4]
    if len(i) == 0:
        return 0.0
    d = x[j] - x[i] + off
    return float(max(0.0, np.max((sigma - np.linalg.norm(d, axis=1)) / sigma)))


def rope_packing(dim, n=None, phi0=0.3, seed=0, lambda_c=1.0, mu=1e-5, mu_p=1.0,
                 growth_steps=20, radii=None):
    """A rope-model sample as in the paper (Methods, "Generation of coarse-grained rope model").

    Random centres in a periodic box sized for ``phi0``; radii grown from 0
    with an L-BFGS relaxation after each step until the packing is
    overlap-free (E/N ≤ :data:`GROWTH_ENERGY_TOL`); ropes along the periodic
    Delaunay triangulation of the centres, rest lengths = centre distances.

    Parameters
    ----------
    dim : {2, 3}
    n : int, optional
        Particles; default 1000 (3D) or 900 (2D), the paper's sizes. At least
        4, and enough that no particle is its own neighbour in the periodic
        Delaunay triangulation (in 3D that fails for n ≤ 5 and for most
        seeds at n = 6, 7; ``ValueError`` names ``n``).
    phi0 : float
        Initial volume (area) fraction, in (0, PHI_MAX[dim]].
    seed : int
        Seed of the random centres; the sample is a deterministic function
        of (dim, n, phi0, seed, growth_steps) on a given machine.
    lambda_c, mu, mu_p : float
        Rope slack, rope modulus, repulsive modulus (calculator parameters).
    growth_steps : int
        Radius-growth steps.
    radii : (n,) float, optional
        Default: monodisperse 1 (3D), 50:50 of 1 and 1.4 (2D).

    Returns
    -------
    ase.Atoms
        With a :class:`~asestiff.RopeCalculator` attached,
        ``atoms.arrays['radii']``, and ``atoms.info`` holding dim, phi0, seed,
        lambda_c and the growth record (``packing``). The chemical symbols
        are display symbols (set by :func:`~asestiff.structures.random_packing`,
        :mod:`asestiff.structures.display`: Si for radius 1, Ti for 1.4), so that
        ``ase gui`` draws true sizes whatever wrote the atoms; the model
        ignores them.
    """
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    n = (1000 if dim == 3 else 900) if n is None else n
    if int(n) != n or n < 4:
        raise ValueError(f"n must be an integer >= 4, got {n!r}")
    n = int(n)
    phi0 = float(phi0)
    if not 0 < phi0 <= PHI_MAX[dim]:
        raise ValueError(f"phi0 must lie in (0, {PHI_MAX[dim]}] in {dim}D (radius growth "
                         f"cannot reach an overlap-free packing near jamming), got {phi0}")
    if not lambda_c > 0:
        raise ValueError(f"lambda_c must be > 0, got {lambda_c}")
    growth_steps = integer_at_least(growth_steps, "growth_steps", 1)
    seed = integer_at_least(seed, "seed", 0)
    if radii is None:
        radii = default_radii(dim, n)
    else:
        radii = as_float_array(radii, "radii", (n,))
        if np.any(radii <= 0):
            raise ValueError("radii must be > 0")
    # The calculator's own checks of mu, mu_p and lambda_c, before the growth's work.
    RopeCalculator(radii, np.zeros((0, 2), np.int64), np.zeros(0), mu=mu, mu_p=mu_p,
                   lambda_c=lambda_c)
    atoms = random_packing(dim, n, phi0, seed=seed, radii=radii)
    record = grow_packing(atoms, radii, steps=growth_steps)
    try:
        ropes, shifts, rest = delaunay_ropes(atoms.positions, atoms.cell.array, dim)
    except ValueError as exc:
        if "too small" not in str(exc):
            raise
        raise ValueError(f"n = {n} particles are too few for this seed: in the periodic "
                         f"Delaunay triangulation a particle is its own neighbour across "
                         f"the box (a rope to its own image); use more particles") from None
    atoms.calc = RopeCalculator(radii, ropes, rest, shifts, mu=mu, mu_p=mu_p,
                                lambda_c=lambda_c)
    # The shifts were written for these positions (some lie outside the cell): say
    # so, or a wrap before the first evaluation would tie ropes to other images.
    atoms.calc.set_reference(atoms)
    volume = cell_volume(atoms.cell.array, dim)
    atoms.info.update(dim=dim, phi0=phi0, seed=int(seed), lambda_c=float(lambda_c),
                      packing=record, volume0=volume)
    return atoms
