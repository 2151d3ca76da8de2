"""Slow NumPy references for the rope model (no numba, no cell lists).

Every repulsive pair is found by brute force over *all* particle pairs and
*all* periodic images that can reach the cutoff, starting from the raw
(unwrapped) positions; every rope is evaluated directly. This is deliberately
the simplest correct code, to check the fast kernels against.

Conventions are those of :mod:`asestiff.cell`: a term's vector is
``d = x[j] - x[i] + shift @ cell``, φ(ℓ) its energy, forces
``f_j = -φ'(ℓ) d/ℓ = -f_i`` and virial ``V σ = Σ φ'(ℓ) d ⊗ d / ℓ``.
"""

import itertools

import numpy as np

__all__ = ["reference_terms", "reference_rope_model", "voigt", "threshold_margin"]


def voigt(full):
    """ASE Voigt vector (xx, yy, zz, yz, xz, xy) of a (dim, dim) tensor."""
    out = np.zeros((3, 3))
    dim = len(full)
    out[:dim, :dim] = full
    return out[[0, 1, 2, 1, 0, 0], [0, 1, 2, 2, 2, 1]]


def _image_pairs(x, h, reach):
    """All (i, j, d) with i <= j and |d| < reach over all images.

    A particle and its own images (i == j, shift != 0) appear for both n and
    -n; they carry weight 1/2 so that each physical self-image pair counts
    once.
    """
    n, dim = x.shape
    inv = np.linalg.inv(h)
    # |fractional component k of v| <= |v| / width_k, width_k = 1 / |inv[:, k]|.
    frac_reach = reach * np.linalg.norm(inv, axis=0)
    kmax = np.ceil(frac_reach + 0.5).astype(int)
    grid = np.array(list(itertools.product(*[range(-k, k + 1) for k in kmax])))
    ii, jj, dd, ww = [], [], [], []
    for i in range(n):
        for j in range(i, n):
            raw = x[j] - x[i]
            # Start from the image nearest in fractional terms, then scan all
            # images that can be within reach of it.
            base = -np.rint(raw @ inv)
            d = raw + (base + grid) @ h
            ell = np.linalg.norm(d, axis=1)
            keep = ell < reach
            if i == j:
                keep &= np.any(base + grid != 0, axis=1)
            d = d[keep]
            ii.extend([i] * len(d))
            jj.extend([j] * len(d))
            dd.extend(d)
            ww.extend([0.5 if i == j else 1.0] * len(d))
    return (np.array(ii, int), np.array(jj, int), np.array(dd, float).reshape(-1, dim),
            np.array(ww, float))


def reference_terms(i, j, d, weight, thr, k, repulsive, n):
    """Energy, forces (n, dim) and virial of central terms φ = k (ℓ - thr)² / 2."""
    dim = d.shape[1]
    ell = np.linalg.norm(d, axis=1)
    active = ell < thr if repulsive else ell > thr
    stretch = np.where(active, ell - thr, 0.0)
    energy = float(np.sum(weight * 0.5 * k * stretch**2))
    dphi = np.where(active, k * stretch, 0.0)  # φ'(ℓ)
    with np.errstate(invalid="ignore", divide="ignore"):
        g = np.where(ell > 0, dphi / ell, 0.0)
    f_j = -g[:, None] * d
    forces = np.zeros((n, dim))
    np.add.at(forces, j, f_j)
    np.add.at(forces, i, -f_j)
    virial = np.einsum("p,p,pa,pb->ab", weight, g, d, d)
    return energy, forces, virial


def reference_rope_model(positions, cell, dim, radii, ropes, rest_lengths, shifts=None,
                         mu=1e-5, mu_p=1.0, lambda_c=1.0):
    """Energy parts, forces (N, dim), stress (Voigt, 6) of the rope model.

    ``positions`` (N, 3) or (N, dim), ``cell`` (3, 3) rows.
    """
    x = np.asarray(positions, float)[:, :dim]
    h = np.asarray(cell, float)[:dim, :dim]
    n = len(x)
    radii = np.asarray(radii, float)
    ropes = np.asarray(ropes, int).reshape(-1, 2)
    rest_lengths = np.asarray(rest_lengths, float)
    shifts = np.zeros((len(ropes), 3), int) if shifts is None else np.asarray(shifts, int)
    volume = abs(np.linalg.det(h))

    i, j, d, w = _image_pairs(x, h, 2.0 * radii.max())
    sigma = radii[i] + radii[j]
    e_rep, f_rep, v_rep = reference_terms(i, j, d, w, sigma, mu_p / sigma**2, True, n)

    ri, rj = ropes[:, 0], ropes[:, 1]
    rd = x[rj] - x[ri] + shifts[:, :dim] @ h
    big_l = lambda_c * rest_lengths
    e_rope, f_rope, v_rope = reference_terms(ri, rj, rd, np.ones(len(ropes)), big_l,
                                             mu / big_l, False, n)
    return dict(energy=e_rep + e_rope, energy_repulsion=e_rep, energy_rope=e_rope,
                forces=f_rep + f_rope, virial=v_rep + v_rope,
                stress=voigt((v_rep + v_rope) / volume))


def threshold_margin(positions, cell, dim, radii, ropes, rest_lengths, shifts=None,
                     lambda_c=1.0):
    """Smallest |ℓ - threshold| over all contacts within reach and all ropes.

    Finite differences of a piecewise-quadratic energy are only accurate when
    no term crosses its threshold within the step; tests assert a margin.
    """
    x = np.asarray(positions, float)[:, :dim]
    h = np.asarray(cell, float)[:dim, :dim]
    radii = np.asarray(radii, float)
    i, j, d, _ = _image_pairs(x, h, 2.0 * radii.max() + 1.0)
    margins = [np.abs(np.linalg.norm(d, axis=1) - (radii[i] + radii[j]))]
    ropes = np.asarray(ropes, int).reshape(-1, 2)
    if len(ropes):
        shifts = np.zeros((len(ropes), 3), int) if shifts is None else np.asarray(shifts, int)
        rd = x[ropes[:, 1]] - x[ropes[:, 0]] + shifts[:, :dim] @ h
        margins.append(np.abs(np.linalg.norm(rd, axis=1) - lambda_c * np.asarray(rest_lengths)))
    return float(np.min(np.concatenate(margins)))
