"""The bend kernels' angle function against NumPy's arctan2."""

import numpy as np
from numba import njit

from asestiff.kernels.bend import angle


@njit
def _scalar_angles(s, c):
    """:func:`angle` of each pair, in a compiled loop (as the kernels call it)."""
    out = np.empty(s.shape[0])
    for i in range(s.shape[0]):
        out[i] = angle(s[i], c[i])
    return out


def test_bend_angle_matches_arctan2_to_two_ulp():
    """The kernels' atan2 (Cephes' atan) against NumPy's on 10⁶ random (s ≥ 0, c) pairs."""
    rng = np.random.default_rng(0)
    n = 1_000_000
    s = np.abs(rng.standard_normal(n)) * 10.0 ** rng.uniform(-8, 3, n)
    c = rng.standard_normal(n) * 10.0 ** rng.uniform(-8, 3, n)
    s[:3], c[:3] = (0.0, 0.0, 1.0), (0.0, -1.0, 0.0)  # θ = 0, π, π/2 exactly
    ref = np.arctan2(s, c)
    got = _scalar_angles(s, c)
    assert got[0] == 0.0 and got[1] == np.pi and got[2] == 0.5 * np.pi
    ulp = np.abs(got - ref) / np.spacing(np.maximum(np.abs(ref), np.finfo(float).tiny))
    assert ulp.max() <= 2.0


def test_vectorized_angles_match_arctan2_and_the_scalar_angle():
    """``angles_into`` (branch-free, the bend kernels' path) against NumPy's arctan2 to 2 ulp
    on 10⁶ pairs over 11 decades, the special points exactly, and bit for bit equal to
    :func:`angle` where both take the small range (s ≤ 0.66 |c|: nearly straight fibers)."""
    from asestiff.kernels.bend import angles_into

    rng = np.random.default_rng(1)
    n = 1_000_000
    s = np.abs(rng.standard_normal(n)) * 10.0 ** rng.uniform(-8, 3, n)
    c = rng.standard_normal(n) * 10.0 ** rng.uniform(-8, 3, n)
    s[:4], c[:4] = (0.0, 0.0, 1.0, 0.0), (0.0, -1.0, 0.0, 1.0)  # θ = 0, π, π/2, 0
    got = np.empty(n)
    angles_into(s, c, got)
    assert got[0] == 0.0 and got[1] == np.pi and got[2] == 0.5 * np.pi and got[3] == 0.0
    ref = np.arctan2(s, c)
    ulp = np.abs(got - ref) / np.spacing(np.maximum(np.abs(ref), np.finfo(float).tiny))
    assert ulp.max() <= 2.0
    small = s <= 0.66 * np.abs(c)
    assert small.sum() > n // 4
    np.testing.assert_array_equal(got[small], _scalar_angles(s, c)[small])
