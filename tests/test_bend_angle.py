"""The bend kernels' angle function against NumPy's arctan2."""

import numpy as np


def test_bend_angle_matches_arctan2_to_two_ulp():
    """The kernels' atan2 (Cephes' atan) against NumPy's on 10⁶ random (s ≥ 0, c) pairs."""
    from numba import njit

    from asestiff.kernels.bend import angle

    @njit
    def angles(s, c):
        out = np.empty(s.shape[0])
        for i in range(s.shape[0]):
            out[i] = angle(s[i], c[i])
        return out

    rng = np.random.default_rng(0)
    n = 1_000_000
    s = np.abs(rng.standard_normal(n)) * 10.0 ** rng.uniform(-8, 3, n)
    c = rng.standard_normal(n) * 10.0 ** rng.uniform(-8, 3, n)
    s[:3], c[:3] = (0.0, 0.0, 1.0), (0.0, -1.0, 0.0)  # θ = 0, π, π/2 exactly
    ref = np.arctan2(s, c)
    got = angles(s, c)
    assert got[0] == 0.0 and got[1] == np.pi and got[2] == 0.5 * np.pi
    ulp = np.abs(got - ref) / np.spacing(np.maximum(np.abs(ref), np.finfo(float).tiny))
    assert ulp.max() <= 2.0
