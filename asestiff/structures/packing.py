"""Random particle configurations in periodic boxes."""

import numpy as np
from ase import Atoms

from .display import rope_symbols

__all__ = ["random_packing", "box_length", "default_radii"]


def default_radii(dim, n):
    """Radii of the paper's systems: monodisperse 1 (3D); 50:50 of 1 and 1.4 (2D)."""
    if dim == 3:
        return np.ones(n)
    if dim == 2:
        radii = np.ones(n)
        radii[n // 2:] = 1.4
        return radii
    raise ValueError(f"dim must be 2 or 3, got {dim}")


def box_length(radii, phi, dim):
    """Side L of the cubic (square) box in which ``radii`` fill fraction ``phi``."""
    if not 0 < phi < 1:
        raise ValueError(f"phi must be in (0, 1), got {phi}")
    radii = np.asarray(radii, dtype=float)
    if dim == 3:
        volume = np.sum(4.0 / 3.0 * np.pi * radii**3)
    else:
        volume = np.sum(np.pi * radii**2)
    return (volume / phi) ** (1.0 / dim)


def random_packing(dim, n, phi, seed, radii=None):
    """Uniformly random centres (overlaps allowed) in a periodic box of fill ``phi``.

    Parameters
    ----------
    dim : {2, 3}
    n : int
        Number of particles.
    phi : float
        Volume (area) fraction Σ v_i / L^dim.
    seed : int
        Seed of ``numpy.random.default_rng``.
    radii : (n,) float, optional
        Default :func:`default_radii`.

    Returns
    -------
    ase.Atoms
        With ``atoms.arrays['radii']`` set, display symbols for them
        (:mod:`asestiff.structures.display`) and no calculator. 2D systems
        follow the conventions of :mod:`asestiff.cell`.
    """
    if int(n) < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    n = int(n)
    radii = default_radii(dim, n) if radii is None else np.asarray(radii, dtype=float)
    if radii.shape != (n,):
        raise ValueError(f"radii must have shape ({n},), got {radii.shape}")
    length = box_length(radii, phi, dim)
    rng = np.random.default_rng(seed)
    positions = np.zeros((n, 3))
    positions[:, :dim] = rng.uniform(0.0, length, size=(n, dim))
    cell = np.diag([length, length, length if dim == 3 else 1.0])
    atoms = Atoms(rope_symbols(radii), positions=positions, cell=cell,
                  pbc=(True, True, dim == 3))
    atoms.arrays["radii"] = radii.copy()
    return atoms
