"""Rigid-body maps for :class:`asestiff.RigidBodyFilter` (numba, no ASE).

Generalized coordinates ``q`` are one flat float64 vector (the *dof vector*),
in three blocks::

    q = [ free nodes (n_free · dim) | centres (K · dim) | rotations (K · n_rot) ]

with ``n_rot = 3`` in 3D (a rotation vector ω per body) and ``n_rot = 1`` in 2D
(an angle θ about z). Atom positions and forces are flat ``(N · dim,)``
vectors, index ``dim * n + c``, as in the optimizer's compiled loop.

The rigid map of an anchor ``a`` of body ``k`` is::

    x_a = c_k + R(ω_k) Q_k b_a

with ``b_a`` the body-frame offset (fixed), ``Q_k`` the orientation at the
last rebase, and R the rotation of ``ω_k`` (Rodrigues; R(θ) in 2D). The
generalized force on ω_k is the exact gradient −∂E/∂ω_k = J_l(ω_k)ᵀ τ_k, with
τ_k = Σ_a (x_a − c_k) × F_a and J_l the left Jacobian of SO(3)::

    J_l(ω) = I + (1 − cos θ)/θ² [ω]× + (θ − sin θ)/θ³ [ω]×²,   θ = |ω|,

because R(ω + δ) = exp([J_l(ω) δ]×) R(ω) + O(δ²). In 2D it is the torque τ_z.

Array names: ``_a`` per anchor, ``_k`` per body, ``_n`` per free node.
"""

import numpy as np
from numba import njit

__all__ = ["rigid_positions", "generalized_forces", "body_matrices", "dof_count"]


@njit(cache=True)
def dof_count(n_free, n_body, dim):
    """Length of the dof vector: ``(n_free + K) dim + K n_rot``."""
    return (n_free + n_body) * dim + n_body * (3 if dim == 3 else 1)


@njit(cache=True)
def _sinc(t):
    """sin(t)/t, exact at t = 0 (no cancellation anywhere else)."""
    if t == 0.0:
        return 1.0
    return np.sin(t) / t


@njit(cache=True)
def _jacobian_coefficients(theta):
    """a = (1 − cos θ)/θ², b = (θ − sin θ)/θ³ without cancellation.

    a uses 1 − cos θ = 2 sin²(θ/2). b cancels for small θ (θ − sin θ ~ θ³/6),
    so below θ = 0.5 its Taylor series is summed: the first omitted term,
    θ¹²/15!, is < 2e-16 of b there; above, the direct formula loses at most
    ~ε/(θ − sin θ) ~ 5e-15 relative.
    """
    s = _sinc(0.5 * theta)
    a = 0.5 * s * s
    if theta < 0.5:
        t2 = theta * theta
        b = 0.0
        term = 1.0 / 6.0
        for k in range(6):  # Σ_k (−θ²)^k / (2k + 3)!
            b += term
            term *= -t2 / ((2 * k + 4) * (2 * k + 5))
    else:
        b = (theta - np.sin(theta)) / theta**3
    return a, b


@njit(cache=True)
def _rotation_3d(wx, wy, wz, out):
    """Rodrigues: R = I + sinc θ [ω]× + (1 − cos θ)/θ² [ω]×², written to ``out`` (3, 3)."""
    theta = np.sqrt(wx * wx + wy * wy + wz * wz)
    s = _sinc(theta)
    h = _sinc(0.5 * theta)
    c = 0.5 * h * h
    out[0, 0] = 1.0 - c * (wy * wy + wz * wz)
    out[1, 1] = 1.0 - c * (wx * wx + wz * wz)
    out[2, 2] = 1.0 - c * (wx * wx + wy * wy)
    out[0, 1] = -s * wz + c * wx * wy
    out[1, 0] = s * wz + c * wx * wy
    out[0, 2] = s * wy + c * wx * wz
    out[2, 0] = -s * wy + c * wx * wz
    out[1, 2] = -s * wx + c * wy * wz
    out[2, 1] = s * wx + c * wy * wz


@njit(cache=True)
def body_matrices(q, dim, n_free, orient_k, m_k):
    """Current rotation of every body, M_k = R(ω_k) Q_k, into ``m_k`` (K, dim, dim).

    Parameters
    ----------
    q : (ndof,) float
        Dof vector.
    dim : {2, 3}
    n_free : int
        Number of free nodes.
    orient_k : (K, dim, dim) float
        Orientations Q_k at the last rebase.
    m_k : (K, dim, dim) float
        Output.
    """
    nk = orient_k.shape[0]
    orot = (n_free + nk) * dim
    r = np.empty((dim, dim))
    for k in range(nk):
        if dim == 3:
            _rotation_3d(q[orot + 3 * k], q[orot + 3 * k + 1], q[orot + 3 * k + 2], r)
        else:
            t = q[orot + k]
            c, s = np.cos(t), np.sin(t)
            r[0, 0] = c
            r[0, 1] = -s
            r[1, 0] = s
            r[1, 1] = c
        for i in range(dim):
            for j in range(dim):
                acc = 0.0
                for m in range(dim):
                    acc += r[i, m] * orient_k[k, m, j]
                m_k[k, i, j] = acc


@njit(cache=True)
def rigid_positions(q, dim, free_n, centre_k, anchor_a, body_a, b_ac, orient_k, x):
    """Atom positions from generalized coordinates (the rigid map).

    Parameters
    ----------
    q : (ndof,) float
        Dof vector (module docstring).
    dim : {2, 3}
    free_n : (n_free,) int64
        Atom index of each free node, in dof order.
    centre_k : (K,) int64
        Atom index of each body's centre.
    anchor_a : (A,) int64
        Atom index of each anchor.
    body_a : (A,) int64
        Body of each anchor.
    b_ac : (A, dim) float
        Body-frame offsets.
    orient_k : (K, dim, dim) float
        Orientations Q_k at the last rebase.
    x : (N · dim,) float
        Output: every atom named above is written; others are left alone.
    """
    nf = free_n.shape[0]
    nk = centre_k.shape[0]
    oc = nf * dim
    for j in range(nf):
        i = free_n[j]
        for c in range(dim):
            x[dim * i + c] = q[dim * j + c]
    for k in range(nk):
        i = centre_k[k]
        for c in range(dim):
            x[dim * i + c] = q[oc + dim * k + c]
    m_k = np.empty((nk, dim, dim))
    body_matrices(q, dim, nf, orient_k, m_k)
    for a in range(anchor_a.shape[0]):
        k = body_a[a]
        i = anchor_a[a]
        for c in range(dim):
            acc = 0.0
            for d in range(dim):
                acc += m_k[k, c, d] * b_ac[a, d]
            x[dim * i + c] = q[oc + dim * k + c] + acc


@njit(cache=True)
def generalized_forces(q, x, f, dim, free_n, centre_k, anchor_a, body_a, out):
    """Generalized forces −∂E/∂q from atom forces (linear in ``f``).

    Pass the atom gradient instead of ``f`` to get the generalized gradient.

    Parameters
    ----------
    q : (ndof,) float
        Dof vector (only the rotations are read: they set J_l).
    x : (N · dim,) float
        Atom positions, consistent with ``q`` (lever arms x_a − c_k).
    f : (N · dim,) float
        Atom forces.
    dim, free_n, centre_k, anchor_a, body_a
        As in :func:`rigid_positions`.
    out : (ndof,) float
        Output: free-node forces, total force on each body (centre included),
        then J_l(ω_k)ᵀ τ_k (3D) or τ_z (2D).
    """
    nf = free_n.shape[0]
    nk = centre_k.shape[0]
    oc = nf * dim
    orot = (nf + nk) * dim
    for j in range(out.shape[0]):
        out[j] = 0.0
    for j in range(nf):
        i = free_n[j]
        for c in range(dim):
            out[dim * j + c] = f[dim * i + c]
    for k in range(nk):
        i = centre_k[k]
        for c in range(dim):
            out[oc + dim * k + c] += f[dim * i + c]
    nr = 3 if dim == 3 else 1
    tau = np.zeros((nk, 3))
    for a in range(anchor_a.shape[0]):
        k = body_a[a]
        i = anchor_a[a]
        ic = centre_k[k]
        for c in range(dim):
            out[oc + dim * k + c] += f[dim * i + c]
        rx = x[dim * i] - x[dim * ic]
        ry = x[dim * i + 1] - x[dim * ic + 1]
        fx = f[dim * i]
        fy = f[dim * i + 1]
        if dim == 3:
            rz = x[dim * i + 2] - x[dim * ic + 2]
            fz = f[dim * i + 2]
            tau[k, 0] += ry * fz - rz * fy
            tau[k, 1] += rz * fx - rx * fz
        tau[k, 2] += rx * fy - ry * fx
    for k in range(nk):
        if dim == 2:
            out[orot + k] = tau[k, 2]
            continue
        wx, wy, wz = q[orot + nr * k], q[orot + nr * k + 1], q[orot + nr * k + 2]
        a, b = _jacobian_coefficients(np.sqrt(wx * wx + wy * wy + wz * wz))
        tx, ty, tz = tau[k, 0], tau[k, 1], tau[k, 2]
        # J_lᵀ τ = τ − a ω × τ + b ω × (ω × τ)   ([ω]×ᵀ = −[ω]×, [ω]×² symmetric)
        cx = wy * tz - wz * ty
        cy = wz * tx - wx * tz
        cz = wx * ty - wy * tx
        ccx = wy * cz - wz * cy
        ccy = wz * cx - wx * cz
        ccz = wx * cy - wy * cx
        out[orot + 3 * k] = tx - a * cx + b * ccx
        out[orot + 3 * k + 1] = ty - a * cy + b * ccy
        out[orot + 3 * k + 2] = tz - a * cz + b * ccz
