"""Slow, independent NumPy reference of the fiber-network energy (explicit loops).

Written from the paper's equations, not from the kernels: bonds by their
shifts, bends by finding the shared atom of the two bonds here, θ by arccos of
the normalised dot product (fine away from 0 and π, which the random test
configurations are), repulsion by brute force over the 3^dim nearest images.
"""

import itertools

import numpy as np


def reference_fiber_model(positions, cell, dim, bonds, rest_lengths, shifts, bend_pairs,
                          rest_angles, mu, kappa, mu_R, inclusions):
    x = np.asarray(positions, float)[:, :dim]
    h = np.asarray(cell, float)[:dim, :dim]
    e_s = 0.0
    for (i, j), l0, s in zip(bonds, rest_lengths, shifts):
        d = x[j] - x[i] + np.asarray(s[:dim]) @ h
        e_s += 0.5 * mu * (np.linalg.norm(d) - l0) ** 2 / l0
    e_b = 0.0
    for (k1, k2), t0 in zip(bend_pairs, rest_angles):
        segs = []
        (i1, j1), (i2, j2) = bonds[k1], bonds[k2]
        shared = {i1, j1} & {i2, j2}
        assert len(shared) == 1
        c = shared.pop()
        for k in (k1, k2):
            i, j = bonds[k]
            s = np.asarray(shifts[k][:dim]) @ h
            segs.append(x[j] - x[i] + s if i == c else x[i] - x[j] - s)
        u, v = segs
        cos = u @ v / (np.linalg.norm(u) * np.linalg.norm(v))
        theta = np.arccos(np.clip(cos, -1.0, 1.0))
        ell = 0.5 * (rest_lengths[k1] + rest_lengths[k2])
        e_b += 0.5 * kappa * (theta - t0) ** 2 / ell
    e_r = 0.0
    if inclusions is not None:
        centres, radii, body = inclusions["centres"], inclusions["radii"], inclusions["body"]
        images = [np.array(n) @ h for n in itertools.product((-1, 0, 1), repeat=dim)]
        for m, cm in enumerate(centres):
            for a in range(len(x)):
                if a == cm or body[a] == m:
                    continue
                if a in centres:
                    n = list(centres).index(a)
                    if n < m:
                        continue
                    sigma = radii[m] + radii[n]
                else:
                    sigma = radii[m]
                for img in images:
                    u = np.linalg.norm(x[a] - x[cm] + img)
                    if u < sigma:
                        e_r += 0.5 * mu_R * (1 - u / sigma) ** 2
    return dict(energy_stretch=e_s, energy_bend=e_b, energy_repulsion=e_r,
                energy=e_s + e_b + e_r)
