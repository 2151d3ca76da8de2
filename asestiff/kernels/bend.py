"""Bending terms: harmonic in the angle between two segments at a shared node.

A bend is ``(c, a, b)`` with segment vectors from the shared node c,
``u = x_a − x_c + off_a`` and ``v = x_b − x_c + off_b`` (``off = shift @ cell``
of the bond, with the sign that makes the segment point away from c). With
θ = atan2(|u × v|, u · v) ∈ [0, π] (a straight fiber has θ = π; never arccos,
whose derivative is infinite at 0 and π)::

    E = (k_b / 2) (θ − θ_0)²,     k_b = κ / ℓ_ijk,0,  ℓ_ijk,0 = (ℓ_ij,0 + ℓ_jk,0) / 2

(paper, H_B). With a = |u|, b = |v|, p the unit vector ⊥ u in the plane of
u, v pointing towards v, and q the unit vector ⊥ v towards u::

    ∂θ/∂u = −p / a,      ∂θ/∂v = −q / b

(magnitudes 1/a and 1/b: finite everywhere; when u ∥ v the plane, and so p
and q, is undefined and the gradient is set to zero — the energy has a cone
point there unless θ_0 is 0 or π). Second derivatives, n̂ = u × v / |u × v|
(3D only; in 2D the n̂ terms are absent)::

    ∂²θ/∂u²   = [cot θ n̂n̂ᵀ + û pᵀ + p ûᵀ] / a²
    ∂²θ/∂v²   = [cot θ n̂n̂ᵀ + v̂ qᵀ + q v̂ᵀ] / b²
    ∂²θ/∂u∂v  = −n̂n̂ᵀ / (a b sin θ)

and ∂²E = k_b [∇θ ∇θᵀ + (θ − θ_0) ∇²θ]. Forces: f_a = −∂E/∂u,
f_b = −∂E/∂v, f_c = −(f_a + f_b). Virial (V σ): Σ (∂E/∂u) ⊗ u + (∂E/∂v) ⊗ v,
symmetric because E is rotation invariant (it is symmetrised to remove
round-off), the same contract as :mod:`asestiff.kernels.central`.
"""

import numpy as np
from numba import njit

__all__ = ["bend_terms", "bend_terms_2d", "bend_terms_3d", "bend_terms_hessian",
           "bend_terms_hessian_blocks", "bend_terms_affine", "bend_angles", "angle", "angles_into"]


# Cephes' atan (S. L. Moshier): range reduction to |x| ≤ 0.66 and a rational
# approximation, relative error ≤ 2.2e-16 in IEEE double. glibc's atan2 is
# correctly rounded but ~40 ns a call (its slow paths), more than the rest of
# a bend's energy and forces together; this one is a few ns.
_ATAN_P = (-8.750608600031904122785e-1, -1.615753718733365076637e1,
           -7.500855792314704667340e1, -1.228866684490136173410e2,
           -6.485021904942025371773e1)
_ATAN_Q = (2.485846490142306297962e1, 1.650270098316988542046e2,
           4.328810604912902668951e2, 4.853903996359136964868e2,
           1.945506571482613964425e2)
_T3P8 = 2.41421356237309504880  # tan(3π/8)
_MOREBITS = 6.123233995736765886130e-17  # π/2 − fl(π/2)


@njit(cache=True)
def _atan_positive(x):
    """atan(x) for x ≥ 0 (Cephes)."""
    if x > _T3P8:
        y0 = 0.5 * np.pi
        extra = _MOREBITS
        x = -1.0 / x
    elif x <= 0.66:
        y0 = 0.0
        extra = 0.0
    else:
        y0 = 0.25 * np.pi
        extra = 0.5 * _MOREBITS
        x = (x - 1.0) / (x + 1.0)
    z = x * x
    p = (((_ATAN_P[0] * z + _ATAN_P[1]) * z + _ATAN_P[2]) * z + _ATAN_P[3]) * z + _ATAN_P[4]
    q = ((((z + _ATAN_Q[0]) * z + _ATAN_Q[1]) * z + _ATAN_Q[2]) * z + _ATAN_Q[3]) * z + _ATAN_Q[4]
    return y0 + (x * (z * p / q) + x + extra)


@njit(cache=True)
def angle(s, c):
    """θ = atan2(s, c) for s ≥ 0 (the bend angle, in [0, π])."""
    if c > 0.0:
        return _atan_positive(s / c)
    if c < 0.0:
        return np.pi - _atan_positive(s / -c)
    return 0.5 * np.pi if s > 0.0 else 0.0


@njit(cache=True, error_model="numpy")
def angles_into(s_t, c_t, theta_t):
    """θ_t = atan2(s_t, c_t) for s_t ≥ 0, as :func:`angle`, over arrays (into ``theta_t``).

    The same Cephes reduction and rational function, written without branches
    (every range computed as selects) so that the loop vectorizes: ~2.3 ns a
    bend against ~9 ns for :func:`angle` called in a loop (measured on 12 000
    bends, AVX2). The medium and large ranges reduce (s − c)/(s + c) and −c/s
    directly instead of through s/c, which rounds differently there, within the
    same ≤ 2.2e-16 relative error; in the small range, s/|c| ≤ 0.66 (nearly
    straight fibers, θ near π), the result is :func:`angle`'s bit for bit.
    """
    for t in range(s_t.shape[0]):
        s = s_t[t]
        c = c_t[t]
        sc = abs(c)
        big = s > _T3P8 * sc
        mid = s > 0.66 * sc
        num = -sc if big else (s - sc if mid else s)
        den = s if big else (s + sc if mid else sc)
        den = den if den != 0.0 else 1.0  # s = c = 0: the result is chosen below
        y0 = 0.5 * np.pi if big else (0.25 * np.pi if mid else 0.0)
        extra = _MOREBITS if big else (0.5 * _MOREBITS if mid else 0.0)
        x = num / den
        z = x * x
        p = (((_ATAN_P[0] * z + _ATAN_P[1]) * z + _ATAN_P[2]) * z + _ATAN_P[3]) * z + _ATAN_P[4]
        q = ((((z + _ATAN_Q[0]) * z + _ATAN_Q[1]) * z + _ATAN_Q[2]) * z + _ATAN_Q[3]) * z \
            + _ATAN_Q[4]
        at = y0 + (x * (z * p / q) + x + extra)
        theta_t[t] = at if c > 0.0 else (np.pi - at if c < 0.0
                                         else (0.5 * np.pi if s > 0.0 else 0.0))


@njit(cache=True, inline="always")
def _segments_3d(x_nc, c, a, b, offa_tc, offb_tc, t):
    """Components of u = x_a − x_c + off_a and v = x_b − x_c + off_b of bend t (3D)."""
    return (x_nc[a, 0] - x_nc[c, 0] + offa_tc[t, 0], x_nc[a, 1] - x_nc[c, 1] + offa_tc[t, 1],
            x_nc[a, 2] - x_nc[c, 2] + offa_tc[t, 2], x_nc[b, 0] - x_nc[c, 0] + offb_tc[t, 0],
            x_nc[b, 1] - x_nc[c, 1] + offb_tc[t, 1], x_nc[b, 2] - x_nc[c, 2] + offb_tc[t, 2])


@njit(cache=True, inline="always")
def _segments_2d(x_nc, c, a, b, offa_tc, offb_tc, t):
    """As :func:`_segments_3d` in 2D."""
    return (x_nc[a, 0] - x_nc[c, 0] + offa_tc[t, 0], x_nc[a, 1] - x_nc[c, 1] + offa_tc[t, 1],
            x_nc[b, 0] - x_nc[c, 0] + offb_tc[t, 0], x_nc[b, 1] - x_nc[c, 1] + offb_tc[t, 1])


@njit(cache=True)
def bend_terms_3d(x_nc, c_t, a_t, b_t, offa_tc, offb_tc, theta0_t, kb_t, want_forces, f_nc,
                  virial_cc, want_virial):
    """Energy (and optionally forces and virial) of a list of bends, 3D.

    Parameters
    ----------
    x_nc : (N, 3) float
    c_t, a_t, b_t : (T,) int64
        Shared node and the far ends of the two segments.
    offa_tc, offb_tc : (T, 3) float
        Cartesian image offsets of the segments c→a and c→b.
    theta0_t : (T,) float
        Rest angles in [0, π].
    kb_t : (T,) float
        Stiffness κ / ℓ_ijk,0.
    want_forces : bool
    f_nc, virial_cc : (N, 3), (3, 3) float
        Forces and Σ (∂E/∂d) ⊗ d are *added* here.
    want_virial : bool
        False leaves ``virial_cc`` untouched (the optimizer's loop); energy
        and forces are the same to the bit.

    Returns
    -------
    energy : float
    """
    nt = c_t.shape[0]
    # Three passes: s = |u × v| and u · v of every bend, then all angles at once
    # (angles_into vectorizes; the angle was half of this kernel's time), then the
    # energies and forces.
    s_t = np.empty(nt)
    uv_t = np.empty(nt)
    for t in range(nt):
        c = c_t[t]
        a = a_t[t]
        b = b_t[t]
        ux, uy, uz, vx, vy, vz = _segments_3d(x_nc, c, a, b, offa_tc, offb_tc, t)
        nx = uy * vz - uz * vy
        ny = uz * vx - ux * vz
        nz = ux * vy - uy * vx
        s_t[t] = np.sqrt(nx * nx + ny * ny + nz * nz)
        uv_t[t] = ux * vx + uy * vy + uz * vz
    theta_t = np.empty(nt)
    angles_into(s_t, uv_t, theta_t)
    energy = 0.0
    w00 = w11 = w22 = w01 = w10 = w02 = w20 = w12 = w21 = 0.0
    for t in range(nt):
        dth = theta_t[t] - theta0_t[t]
        energy += 0.5 * kb_t[t] * dth * dth
        if not want_forces:
            continue
        c = c_t[t]
        a = a_t[t]
        b = b_t[t]
        ux, uy, uz, vx, vy, vz = _segments_3d(x_nc, c, a, b, offa_tc, offb_tc, t)
        s = s_t[t]
        uv = uv_t[t]
        uu = ux * ux + uy * uy + uz * uz
        vv = vx * vx + vy * vy + vz * vz
        if uu == 0.0 or vv == 0.0:
            continue
        g = kb_t[t] * dth
        # v⊥ = v − (u·v/u²) u has norm s/a; ∂E/∂u = −g p / a = −g v⊥ / (a |v⊥|) = −g v⊥ / s.
        if s <= 0.0:
            continue
        cu = uv / uu
        cv = uv / vv
        gs = -g / s
        eux = gs * (vx - cu * ux)
        euy = gs * (vy - cu * uy)
        euz = gs * (vz - cu * uz)
        evx = gs * (ux - cv * vx)
        evy = gs * (uy - cv * vy)
        evz = gs * (uz - cv * vz)
        f_nc[a, 0] -= eux
        f_nc[a, 1] -= euy
        f_nc[a, 2] -= euz
        f_nc[b, 0] -= evx
        f_nc[b, 1] -= evy
        f_nc[b, 2] -= evz
        f_nc[c, 0] += eux + evx
        f_nc[c, 1] += euy + evy
        f_nc[c, 2] += euz + evz
        # Scalar accumulators (an array here is reloaded after every force store,
        # which may alias it).
        if want_virial:
            w00 += eux * ux + evx * vx
            w11 += euy * uy + evy * vy
            w22 += euz * uz + evz * vz
            w01 += eux * uy + evx * vy
            w10 += euy * ux + evy * vx
            w02 += eux * uz + evx * vz
            w20 += euz * ux + evz * vx
            w12 += euy * uz + evy * vz
            w21 += euz * uy + evz * vy
    if want_forces and want_virial:
        virial_cc[0, 0] += w00
        virial_cc[1, 1] += w11
        virial_cc[2, 2] += w22
        virial_cc[0, 1] += 0.5 * (w01 + w10)
        virial_cc[1, 0] += 0.5 * (w01 + w10)
        virial_cc[0, 2] += 0.5 * (w02 + w20)
        virial_cc[2, 0] += 0.5 * (w02 + w20)
        virial_cc[1, 2] += 0.5 * (w12 + w21)
        virial_cc[2, 1] += 0.5 * (w12 + w21)
    return energy


@njit(cache=True)
def bend_terms_2d(x_nc, c_t, a_t, b_t, offa_tc, offb_tc, theta0_t, kb_t, want_forces, f_nc,
                  virial_cc, want_virial):
    """As :func:`bend_terms_3d` for (N, 2) positions."""
    nt = c_t.shape[0]
    # The three passes of bend_terms_3d (the angles vectorized).
    s_t = np.empty(nt)
    uv_t = np.empty(nt)
    for t in range(nt):
        c = c_t[t]
        a = a_t[t]
        b = b_t[t]
        ux, uy, vx, vy = _segments_2d(x_nc, c, a, b, offa_tc, offb_tc, t)
        s_t[t] = abs(ux * vy - uy * vx)
        uv_t[t] = ux * vx + uy * vy
    theta_t = np.empty(nt)
    angles_into(s_t, uv_t, theta_t)
    energy = 0.0
    w00 = w11 = w01 = w10 = 0.0
    for t in range(nt):
        dth = theta_t[t] - theta0_t[t]
        energy += 0.5 * kb_t[t] * dth * dth
        if not want_forces:
            continue
        c = c_t[t]
        a = a_t[t]
        b = b_t[t]
        ux, uy, vx, vy = _segments_2d(x_nc, c, a, b, offa_tc, offb_tc, t)
        s = s_t[t]
        uv = uv_t[t]
        uu = ux * ux + uy * uy
        vv = vx * vx + vy * vy
        if uu == 0.0 or vv == 0.0 or s <= 0.0:
            continue
        g = kb_t[t] * dth
        cu = uv / uu
        cv = uv / vv
        gs = -g / s
        eux = gs * (vx - cu * ux)
        euy = gs * (vy - cu * uy)
        evx = gs * (ux - cv * vx)
        evy = gs * (uy - cv * vy)
        f_nc[a, 0] -= eux
        f_nc[a, 1] -= euy
        f_nc[b, 0] -= evx
        f_nc[b, 1] -= evy
        f_nc[c, 0] += eux + evx
        f_nc[c, 1] += euy + evy
        if want_virial:
            w00 += eux * ux + evx * vx
            w11 += euy * uy + evy * vy
            w01 += eux * uy + evx * vy
            w10 += euy * ux + evy * vx
    if want_forces and want_virial:
        virial_cc[0, 0] += w00
        virial_cc[1, 1] += w11
        virial_cc[0, 1] += 0.5 * (w01 + w10)
        virial_cc[1, 0] += 0.5 * (w01 + w10)
    return energy


def bend_terms(x_nc, c_t, a_t, b_t, offa_tc, offb_tc, theta0_t, kb_t, want_forces, f_nc,
               virial_cc, want_virial=True):
    """Dispatch to :func:`bend_terms_2d` or :func:`bend_terms_3d` by ``x_nc.shape[1]``."""
    kernel = bend_terms_3d if x_nc.shape[1] == 3 else bend_terms_2d
    return kernel(x_nc, c_t, a_t, b_t, offa_tc, offb_tc, theta0_t, kb_t, want_forces, f_nc,
                  virial_cc, want_virial)


@njit(cache=True)
def _segments(x_nc, c, a, b, offa, offb, u, v):
    dim = x_nc.shape[1]
    for k in range(dim):
        u[k] = x_nc[a, k] - x_nc[c, k] + offa[k]
        v[k] = x_nc[b, k] - x_nc[c, k] + offb[k]


@njit(cache=True)
def _dots(u, v):
    """u·u, v·v, u·v of the two segments of a bend."""
    uu = 0.0
    vv = 0.0
    uv = 0.0
    for k in range(u.shape[0]):
        uu += u[k] * u[k]
        vv += v[k] * v[k]
        uv += u[k] * v[k]
    return uu, vv, uv


@njit(cache=True)
def _local_hessian(u, v, theta0, kb, m, gauss_newton=False):
    """∂²E/∂(u, v)² of one bend into ``m`` (2 dim, 2 dim); returns False if undefined.

    ``gauss_newton=True`` keeps only k_b ∇θ ∇θᵀ (positive semidefinite; the
    term (θ − θ_0) ∇²θ is dropped), for preconditioners.

    Undefined (zero-length segment, or u ∥ v where the plane of the bend is
    not defined): ``m`` is zeroed.
    """
    dim = u.shape[0]
    m[:, :] = 0.0
    uu, vv, uv = _dots(u, v)
    if uu == 0.0 or vv == 0.0:
        return False
    a = np.sqrt(uu)
    b = np.sqrt(vv)
    n = np.zeros(3)
    if dim == 3:
        n[0] = u[1] * v[2] - u[2] * v[1]
        n[1] = u[2] * v[0] - u[0] * v[2]
        n[2] = u[0] * v[1] - u[1] * v[0]
        s = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    else:
        s = abs(u[0] * v[1] - u[1] * v[0])
    if s <= 0.0:
        return False
    theta = angle(s, uv)
    dth = 0.0 if gauss_newton else theta - theta0
    sin_t = s / (a * b)
    cot_t = uv / s
    for k in range(3):
        n[k] /= s
    p = np.empty(dim)
    q = np.empty(dim)
    uh = np.empty(dim)
    vh = np.empty(dim)
    for k in range(dim):
        # |v⊥| = s / a, so p = v⊥ a / s.
        p[k] = (v[k] - uv / uu * u[k]) * a / s
        q[k] = (u[k] - uv / vv * v[k]) * b / s
        uh[k] = u[k] / a
        vh[k] = v[k] / b
    for r in range(dim):
        gu_r = -p[r] / a
        gv_r = -q[r] / b
        for c in range(dim):
            gu_c = -p[c] / a
            gv_c = -q[c] / b
            huu = (uh[r] * p[c] + p[r] * uh[c]) / uu
            hvv = (vh[r] * q[c] + q[r] * vh[c]) / vv
            huv = 0.0
            if dim == 3:
                nn = n[r] * n[c]
                huu += cot_t * nn / uu
                hvv += cot_t * nn / vv
                huv = -nn / (a * b * sin_t)
            m[r, c] = kb * (gu_r * gu_c + dth * huu)
            m[dim + r, dim + c] = kb * (gv_r * gv_c + dth * hvv)
            m[r, dim + c] = kb * (gu_r * gv_c + dth * huv)
            m[dim + c, r] = m[r, dim + c]
    return True


@njit(cache=True)
def bend_terms_hessian(x_nc, c_t, a_t, b_t, offa_tc, offb_tc, theta0_t, kb_t, psd):
    """COO entries of the exact Hessian of a list of bends (duplicates summed later).

    ``psd=True``: the Gauss-Newton part k_b ∇θ ∇θᵀ only (positive
    semidefinite), for preconditioners.

    With M the local Hessian in (u, v) (module docstring) and u = x_a − x_c,
    v = x_b − x_c, the atom blocks are (a, a) = M_uu, (a, b) = M_uv,
    (b, b) = M_vv, (a, c) = −(M_uu + M_uv), (b, c) = −(M_vu + M_vv),
    (c, c) = ΣM, and their transposes. Degree of freedom ``dim * n + k``.
    Bends whose plane is undefined (u ∥ v) contribute nothing.
    """
    dim = x_nc.shape[1]
    nt = c_t.shape[0]
    size = 9 * dim * dim * nt
    rows = np.empty(size, np.int64)
    cols = np.empty(size, np.int64)
    vals = np.empty(size)
    u = np.empty(dim)
    v = np.empty(dim)
    m = np.empty((2 * dim, 2 * dim))
    # T maps (x_a, x_b, x_c) to (u, v): u = x_a − x_c, v = x_b − x_c.
    tmat = np.array([[1.0, 0.0, -1.0], [0.0, 1.0, -1.0]])
    atom = np.empty(3, np.int64)
    cnt = 0
    for t in range(nt):
        _segments(x_nc, c_t[t], a_t[t], b_t[t], offa_tc[t], offb_tc[t], u, v)
        if not _local_hessian(u, v, theta0_t[t], kb_t[t], m, psd):
            continue
        atom[0] = a_t[t]
        atom[1] = b_t[t]
        atom[2] = c_t[t]
        for I in range(3):
            for J in range(3):
                for r in range(dim):
                    for c in range(dim):
                        val = 0.0
                        for P in range(2):
                            tp = tmat[P, I]
                            if tp == 0.0:
                                continue
                            for Q in range(2):
                                tq = tmat[Q, J]
                                if tq != 0.0:
                                    val += tp * tq * m[P * dim + r, Q * dim + c]
                        rows[cnt] = dim * atom[I] + r
                        cols[cnt] = dim * atom[J] + c
                        vals[cnt] = val
                        cnt += 1
    return rows[:cnt], cols[:cnt], vals[:cnt]


@njit(cache=True)
def _bend_gradient(u, v, gu, gv):
    """∇θ with respect to u and v into ``gu``, ``gv``; False where θ's plane is undefined."""
    dim = u.shape[0]
    uu, vv, uv = _dots(u, v)
    if uu == 0.0 or vv == 0.0:
        return False
    if dim == 3:
        nx = u[1] * v[2] - u[2] * v[1]
        ny = u[2] * v[0] - u[0] * v[2]
        nz = u[0] * v[1] - u[1] * v[0]
        s = np.sqrt(nx * nx + ny * ny + nz * nz)
    else:
        s = abs(u[0] * v[1] - u[1] * v[0])
    if s <= 0.0:
        return False
    for k in range(dim):
        gu[k] = -(v[k] - uv / uu * u[k]) / s
        gv[k] = -(u[k] - uv / vv * v[k]) / s
    return True


@njit(cache=True)
def _add_outer(blocks_ndd, a, b, c, gu, gv, kb):
    """blocks[a] += k_b gu guᵀ, blocks[b] += k_b gv gvᵀ, blocks[c] += k_b (gu+gv)(gu+gv)ᵀ."""
    dim = gu.shape[0]
    for r in range(dim):
        for e in range(dim):
            blocks_ndd[a, r, e] += kb * gu[r] * gu[e]
            blocks_ndd[b, r, e] += kb * gv[r] * gv[e]
            blocks_ndd[c, r, e] += kb * (gu[r] + gv[r]) * (gu[e] + gv[e])


@njit(cache=True)
def bend_terms_hessian_blocks(x_nc, c_t, a_t, b_t, offa_tc, offb_tc, theta0_t, kb_t, psd,
                              blocks_ndd):
    """Add the diagonal atom blocks of the bends' Hessian to ``blocks_ndd`` (N, dim, dim).

    The (a, a) = M_uu, (b, b) = M_vv and (c, c) = M_uu + M_uv + M_vu + M_vv
    blocks of :func:`bend_terms_hessian` (same ``psd`` rule), in place.
    """
    dim = x_nc.shape[1]
    u = np.empty(dim)
    v = np.empty(dim)
    m = np.empty((2 * dim, 2 * dim))
    gu = np.empty(dim)
    gv = np.empty(dim)
    for t in range(c_t.shape[0]):
        _segments(x_nc, c_t[t], a_t[t], b_t[t], offa_tc[t], offb_tc[t], u, v)
        if psd:
            # Gauss-Newton: M = k_b ∇θ ∇θᵀ with ∇_u θ = −(v − (u·v/u·u) u)/s and
            # ∇_v θ = −(u − (u·v/v·v) v)/s, s = |u × v|; so the blocks are rank one
            # and (c, c) is k_b (∇_u θ + ∇_v θ)(…)ᵀ. Written out here because
            # _local_hessian's scratch arrays cost more than the arithmetic.
            if _bend_gradient(u, v, gu, gv):
                _add_outer(blocks_ndd, a_t[t], b_t[t], c_t[t], gu, gv, kb_t[t])
            continue
        if not _local_hessian(u, v, theta0_t[t], kb_t[t], m, psd):
            continue
        a = a_t[t]
        b = b_t[t]
        c = c_t[t]
        for r in range(dim):
            for e in range(dim):
                muu = m[r, e]
                mvv = m[dim + r, dim + e]
                blocks_ndd[a, r, e] += muu
                blocks_ndd[b, r, e] += mvv
                blocks_ndd[c, r, e] += muu + mvv + m[r, dim + e] + m[dim + r, e]
    return blocks_ndd


@njit(cache=True)
def bend_terms_affine(x_nc, c_t, a_t, b_t, offa_tc, offb_tc, theta0_t, kb_t, axis, xi_nc):
    """Ξ = ∂²H/∂x∂γ of the bends (added to ``xi_nc``) and their ∂²H/∂γ².

    Under simple shear ∂u/∂γ = G u, ∂v/∂γ = G v with (G d)_x = d_axis, so
    Ξ_a = M_uu Gu + M_uv Gv, Ξ_b = M_vu Gu + M_vv Gv, Ξ_c = −(Ξ_a + Ξ_b), and
    ∂²H/∂γ² = (Gu, Gv)ᵀ M (Gu, Gv) (G² = 0).
    """
    dim = x_nc.shape[1]
    u = np.empty(dim)
    v = np.empty(dim)
    m = np.empty((2 * dim, 2 * dim))
    born = 0.0
    for t in range(c_t.shape[0]):
        _segments(x_nc, c_t[t], a_t[t], b_t[t], offa_tc[t], offb_tc[t], u, v)
        if not _local_hessian(u, v, theta0_t[t], kb_t[t], m):
            continue
        gu = u[axis]  # G u = gu e_x
        gv = v[axis]
        a = a_t[t]
        b = b_t[t]
        c = c_t[t]
        for r in range(dim):
            xa = m[r, 0] * gu + m[r, dim] * gv
            xb = m[dim + r, 0] * gu + m[dim + r, dim] * gv
            xi_nc[a, r] += xa
            xi_nc[b, r] += xb
            xi_nc[c, r] -= xa + xb
        born += gu * gu * m[0, 0] + 2.0 * gu * gv * m[0, dim] + gv * gv * m[dim, dim]
    return born


@njit(cache=True)
def bend_angles(x_nc, c_t, a_t, b_t, offa_tc, offb_tc):
    """Angles θ = atan2(|u × v|, u · v) of a list of bends, shape (T,)."""
    dim = x_nc.shape[1]
    out = np.empty(c_t.shape[0])
    u = np.empty(dim)
    v = np.empty(dim)
    for t in range(c_t.shape[0]):
        _segments(x_nc, c_t[t], a_t[t], b_t[t], offa_tc[t], offb_tc[t], u, v)
        uv = 0.0
        for k in range(dim):
            uv += u[k] * v[k]
        if dim == 3:
            nx = u[1] * v[2] - u[2] * v[1]
            ny = u[2] * v[0] - u[0] * v[2]
            nz = u[0] * v[1] - u[1] * v[0]
            s = np.sqrt(nx * nx + ny * ny + nz * nz)
        else:
            s = abs(u[0] * v[1] - u[1] * v[0])
        out[t] = angle(s, uv)
    return out
