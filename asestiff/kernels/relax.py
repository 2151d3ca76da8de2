"""Compiled L-BFGS iterations on the term lists of any asestiff model (the optimizer's fast path).

One call runs L-BFGS iterations (two-loop direction, strong-Wolfe line search
with the round-off-safe acceptance of :class:`asestiff.LBFGS`) on flat
positions ``x`` (N·dim,) against fixed term lists ``(central, bends)``, each a
tuple of lists of that kind (:mod:`asestiff.calculators.terms`), and returns a
status code when Python has to act:

    CONVERGED (max_n |F_n| ≤ fmax), TARGET (energy ≤ target), MAX_ITER,
    REBUILD (the Verlet lists must be rebuilt before the next step),
    CHECK (every ``check_every`` iterations, for a protocol's stop test),
    LS_FAILED (three line searches in a row failed), NONFINITE,
    REFRESH (at ``refresh_at`` iterations or after a failed line search, for a new
    preconditioner).

Preconditioner: the initial inverse Hessian H0 of the two-loop recursion, the
tuple ``h0`` (:func:`no_preconditioner`, :func:`csr_preconditioner`,
:func:`lu_preconditioner`): a sparse matrix applied in CSR form (the inverse of
the Hessian's diagonal blocks), or the triangular solves of a sparse LU
factorisation of the shifted Hessian ((H + sI)⁻¹, in the factor's precision);
with neither it is (s·y / y·y) I of the newest pair, as on the Python path
without ``precon``.

Verlet safety: a trial point never moves any particle by more than
``half_skin`` from the positions ``x_ref`` the lists were built at (the step
is capped by ``half_skin − current displacement``), and REBUILD is returned
once less than a quarter of ``half_skin`` is left — so every evaluated energy
is exact, as on the Python path.

The algorithm is the one documented in :class:`asestiff.optimize.LBFGS`;
this module only removes the per-iteration Python overhead (~300 µs on a
2D N = 400 system against ~25 µs for the energy itself).
"""

import numpy as np
from numba import njit

from .lbfgs import REDUCE, two_loop_direction, two_loop_first, two_loop_second
from .rigid import generalized_forces, rigid_positions
from .bend import bend_terms_2d, bend_terms_3d
from .central import pair_terms_2d, pair_terms_3d

__all__ = ["lbfgs_iterations", "energy_gradient", "energy_gradient_virial", "objective", "identity_map", "row_norm_max", "CONVERGED", "TARGET", "MAX_ITER",
           "REBUILD", "CHECK", "LS_FAILED", "NONFINITE", "REFRESH", "csr_apply", "lu_solve",
           "apply_h0", "no_preconditioner", "csr_preconditioner", "lu_preconditioner"]

CONVERGED, TARGET, MAX_ITER, REBUILD, CHECK, LS_FAILED, NONFINITE, REFRESH = range(8)


@njit(cache=True)
def csr_apply(indptr, indices, data, v, out):
    """out = A v for A in CSR form (``indptr`` of length n + 1)."""
    for r in range(indptr.shape[0] - 1):
        acc = 0.0
        for k in range(indptr[r], indptr[r + 1]):
            acc += data[k] * v[indices[k]]
        out[r] = acc
    return out


@njit(cache=True)
def lu_solve(l_indptr, l_indices, l_data, u_indptr, u_indices, u_data, src, out_from, work, q,
             out):
    """out = A⁻¹ q for a factorisation L U = P_r A' P_c of A' = A[order][:, order].

    ``l_*``, ``u_*``: the triangles in CSC form with sorted rows, so that each column's
    diagonal is its first entry in L and its last in U (SuperLU's layout, checked by
    :func:`asestiff.optimize.factor.lu_arrays`); ``src`` and ``out_from`` fold the row
    permutation, the column permutation and the dof order: the right-hand side is
    c[k] = q[src[k]] and the result out[j] = z[out_from[j]]. ``work`` (n,) in the
    factor's precision: the solves run in it, as SuperLU's own ``solve`` does.
    """
    n = work.shape[0]
    for k in range(n):
        work[k] = q[src[k]]
    for j in range(n):  # L y = c, column by column
        k0 = l_indptr[j]
        yj = work[j] / l_data[k0]
        work[j] = yj
        for k in range(k0 + 1, l_indptr[j + 1]):
            work[l_indices[k]] -= l_data[k] * yj
    for j in range(n - 1, -1, -1):  # U z = y
        k1 = u_indptr[j + 1] - 1
        zj = work[j] / u_data[k1]
        work[j] = zj
        for k in range(u_indptr[j], k1):
            work[u_indices[k]] -= u_data[k] * zj
    for j in range(n):
        out[j] = work[out_from[j]]
    return out


@njit(cache=True)
def apply_h0(h0, q, out):
    """out = H0 q for the preconditioner tuple ``h0`` (module docstring)."""
    if h0[0].shape[0] > 0:
        csr_apply(h0[0], h0[1], h0[2], q, out)
    else:
        lu_solve(h0[3], h0[4], h0[5], h0[6], h0[7], h0[8], h0[9], h0[10], h0[11], q, out)
    return out


def _preconditioner_tuple(csr=None, lu=None, dtype=np.float64):
    i0, j0, f0 = np.zeros(0, np.int64), np.zeros(0, np.int32), np.zeros(0, dtype)
    csr = csr if csr is not None else (np.zeros(0, np.int64), i0, np.zeros(0))
    lu = lu if lu is not None else (j0, j0, f0, j0, j0, f0, i0, i0, f0)
    return tuple(csr) + tuple(lu)


def no_preconditioner(dtype=np.float64):
    """The ``h0`` tuple of no preconditioner (H0 = (s·y / y·y) I)."""
    return _preconditioner_tuple(dtype=dtype)


def csr_preconditioner(indptr, indices, data, dtype=np.float64):
    """The ``h0`` tuple of H0 = the CSR matrix ``(indptr, indices, data)`` (float64)."""
    return _preconditioner_tuple(csr=(np.ascontiguousarray(indptr, dtype=np.int64),
                                      np.ascontiguousarray(indices, dtype=np.int64),
                                      np.ascontiguousarray(data, dtype=np.float64)),
                                 dtype=dtype)


def lu_preconditioner(arrays):
    """The ``h0`` tuple of H0 = A⁻¹ from the arrays of a factorisation (the nine of
    :func:`lu_solve` from ``l_indptr`` to ``work``; :func:`asestiff.optimize.factor.lu_arrays`
    makes them from SciPy's SuperLU)."""
    return _preconditioner_tuple(lu=tuple(arrays), dtype=arrays[2].dtype)


@njit(cache=True)
def energy_gradient_virial(x, dim, central, bends, g, virial, want_virial):
    """Total energy at flat ``x``; the gradient (= −forces, flat) is written to ``g``.

    ``central`` and ``bends`` are tuples of the model's term lists of each kind
    (:class:`asestiff.calculators.terms.TermLists`), summed in that order. With
    ``want_virial`` the virial V·σ (dim, dim) is *added* into ``virial``
    (:mod:`asestiff.kernels.central`); energy and gradient do not depend on it,
    to the bit.
    """
    n = x.shape[0] // dim
    xn = x.reshape((n, dim))
    # Forces accumulate in g itself (one pass to zero, one to negate; no temporary).
    f = g.reshape((n, dim))
    f[:] = 0.0
    e = 0.0
    if dim == 2:
        for lst in central:
            e += pair_terms_2d(xn, lst[0], lst[1], lst[2], lst[3], lst[4], lst[5], True,
                               f, virial, want_virial)[0]
        for lst in bends:
            if lst[0].shape[0] > 0:
                e += bend_terms_2d(xn, lst[0], lst[1], lst[2], lst[3], lst[4], lst[5], lst[6],
                                   True, f, virial, want_virial)
    else:
        for lst in central:
            e += pair_terms_3d(xn, lst[0], lst[1], lst[2], lst[3], lst[4], lst[5], True,
                               f, virial, want_virial)[0]
        for lst in bends:
            if lst[0].shape[0] > 0:
                e += bend_terms_3d(xn, lst[0], lst[1], lst[2], lst[3], lst[4], lst[5], lst[6],
                                   True, f, virial, want_virial)
    for a in range(n * dim):
        g[a] = -g[a]
    return e


@njit(cache=True)
def energy_gradient(x, dim, central, bends, g):
    """Total energy at flat ``x``; the gradient (= −forces, flat) is written to ``g``.

    The optimizer's evaluation: no virial (an optimizer needs none, and its
    accumulation was 5-20 % of an evaluation, ``benchmarks/evaluation.py``).
    """
    return energy_gradient_virial(x, dim, central, bends, g, np.zeros((dim, dim)), False)


def identity_map(dim):
    """The ``rigid`` argument of :func:`objective` for plain atoms (q = x)."""
    return (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64),
            np.zeros(0, np.int64), np.zeros((0, dim)), np.zeros((0, dim, dim)))


@njit(cache=True)
def objective(q, dim, rigid, central, bends, xa, g):
    """Energy at the generalized coordinates ``q``; gradient into ``g``, atom positions into ``xa``.

    ``rigid = (free_n, centre_k, anchor_a, body_a, b_ac, orient_k)`` is the
    rigid map of :mod:`asestiff.kernels.rigid` (dof vector ``q``), or
    :func:`identity_map` (all arrays empty: ``q`` are the atom positions).
    """
    free_n, centre_k, anchor_a, body_a, b_ac, orient_k = rigid
    if free_n.shape[0] == 0 and centre_k.shape[0] == 0:
        for a in range(q.shape[0]):
            xa[a] = q[a]
        return energy_gradient(q, dim, central, bends, g)
    rigid_positions(q, dim, free_n, centre_k, anchor_a, body_a, b_ac, orient_k, xa)
    ga = np.empty(xa.shape[0])
    e = energy_gradient(xa, dim, central, bends, ga)
    # Linear in its force argument: the atom gradient gives the generalized gradient.
    generalized_forces(q, xa, ga, dim, free_n, centre_k, anchor_a, body_a, g)
    return e


@njit(cache=True)
def row_norm_max(v, dim, head):
    """Largest row norm of ``v``: rows of ``dim`` entries up to ``head``, then rows of
    3 (3D) or 1 (2D) entries (the rotations of rigid bodies)."""
    best = 0.0
    if dim == 3:  # spelled out: a loop over c costs a third more
        for i in range(head // 3):
            acc = v[3 * i] * v[3 * i] + v[3 * i + 1] * v[3 * i + 1] + v[3 * i + 2] * v[3 * i + 2]
            if acc > best:
                best = acc
    else:
        for i in range(head // dim):
            acc = 0.0
            for c in range(dim):
                acc += v[dim * i + c] ** 2
            if acc > best:
                best = acc
    width = 3 if dim == 3 else 1
    for i in range((v.shape[0] - head) // width):
        acc = 0.0
        for c in range(width):
            acc += v[head + width * i + c] ** 2
        if acc > best:
            best = acc
    return np.sqrt(best)


@njit(cache=True)
def _displacement_max(x, x_ref, dim):
    best = 0.0
    n = x.shape[0] // dim
    if dim == 3:
        for i in range(n):
            d0 = x[3 * i] - x_ref[3 * i]
            d1 = x[3 * i + 1] - x_ref[3 * i + 1]
            d2 = x[3 * i + 2] - x_ref[3 * i + 2]
            acc = d0 * d0 + d1 * d1 + d2 * d2
            if acc > best:
                best = acc
        return np.sqrt(best)
    for i in range(n):
        acc = 0.0
        for c in range(dim):
            acc += (x[dim * i + c] - x_ref[dim * i + c]) ** 2
        if acc > best:
            best = acc
    return np.sqrt(best)


@njit(cache=True, fastmath=REDUCE)
def _dot(a, b):
    acc = 0.0
    for k in range(a.shape[0]):
        acc += a[k] * b[k]
    return acc


@njit(cache=True, fastmath=REDUCE)
def _store_pair(xt, x, gt, g, s_n, y_n):
    """s = xt − x, y = gt − g into ``s_n``, ``y_n``; returns s·y, s·s, y·y."""
    sy = 0.0
    ss = 0.0
    yy = 0.0
    for a in range(x.shape[0]):
        s = xt[a] - x[a]
        y = gt[a] - g[a]
        s_n[a] = s
        y_n[a] = y
        sy += s * y
        ss += s * s
        yy += y * y
    return sy, ss, yy


@njit(cache=True)
def _interpolate(a0, f0, d0, a1, f1, d1, use_energy):
    if use_energy:
        d = a1 - a0
        e1 = d0 + d1 - 3.0 * (f0 - f1) / (a0 - a1)
        disc = e1 * e1 - d0 * d1
        if disc >= 0 and d != 0:
            e2 = np.sqrt(disc) if d > 0 else -np.sqrt(disc)
            denom = d1 - d0 + 2.0 * e2
            if denom != 0:
                return a1 - d * (d1 + e2 - e1) / denom
    if d1 != d0:
        return a0 - d0 * (a1 - a0) / (d1 - d0)
    return 0.5 * (a0 + a1)


@njit(cache=True)
def _trial(x, p, alpha, xt, gt, xat, f0, df0, tol_f, c1, dim, rigid, central, bends,
           identity):
    """Energy f, slope df at x + α p (into xt, gt; atoms into xat); round-off flag; descent test.

    ``identity``: the rigid map is the identity and ``xat`` is ``xt`` itself.
    """
    for a in range(x.shape[0]):
        xt[a] = x[a] + alpha * p[a]
    if identity:  # the coordinates are the atom positions
        f = energy_gradient(xt, dim, central, bends, gt)
    else:
        f = objective(xt, dim, rigid, central, bends, xat, gt)
    df = _dot(gt, p)
    rnd = abs(f - f0) <= tol_f
    desc = np.isfinite(f) and (f <= f0 + c1 * alpha * df0 or (rnd and df <= (2 * c1 - 1) * df0))
    return f, df, rnd, desc


@njit(cache=True)
def _steepest(g, p, precon, h0):
    """p = −H0 g (−g without a preconditioner)."""
    if precon:
        apply_h0(h0, g, p)
        for a in range(g.shape[0]):
            p[a] = -p[a]
    else:
        for a in range(g.shape[0]):
            p[a] = -g[a]


@njit(cache=True)
def lbfgs_iterations(x, g, e0, dim, rigid, central, bends, xa, head, lipschitz, s_kn, y_kn,
                     rho_k, alpha_k, ring, x_ref, half_skin, fmax, target, maxstep, max_iter,
                     check_every, c1, c2, max_ls, out, counters, h0, refresh_at,
                     refresh_on_failure):
    """Run L-BFGS iterations from (x, g, e0) in place until a status is reached.

    ``x`` are the generalized coordinates of ``rigid`` (:func:`objective`),
    ``xa`` the atom positions of the current point (updated in place),
    ``x_ref`` the atom positions the term lists were built at. Row norms
    (fmax, step caps) follow :func:`row_norm_max` with ``head``; an atom moves
    by at most ``lipschitz`` × the largest row of a step (1 for plain atoms,
    1 + the largest anchor lever arm with rigid bodies), which is how steps
    are kept within the Verlet skin. ``ring`` = [count, next] of the (s, y)
    ring buffer ``s_kn``, ``y_kn``, ``rho_k`` (kept across calls);
    ``counters`` = [nit, nfev, failures] (accumulated); ``out`` =
    [energy, fmax] on return. ``h0``: the preconditioner (module docstring);
    ``refresh_at`` > 0 returns REFRESH once ``counters[0]`` reaches it, and
    ``refresh_on_failure`` after a failed line search short of the third (for a
    new preconditioner at the current point). Returns the status.

    The current, trial and best points live in three sets of buffers whose
    roles are swapped, not copied, when a point is accepted or kept as the
    best; ``x``, ``g``, ``xa`` receive the current point once, on return. For
    plain atoms (the identity map) the atom positions are the coordinates
    themselves and are not kept apart.
    """
    ndof = x.shape[0]
    m = s_kn.shape[0]
    identity = rigid[0].shape[0] == 0 and rigid[1].shape[0] == 0
    precon = h0[0].shape[0] > 0 or h0[3].shape[0] > 0
    p = np.empty(ndof)
    xc, gc = x, g
    xt, gt = np.empty(ndof), np.empty(ndof)
    xb, gb = np.empty(ndof), np.empty(ndof)
    if identity:
        xac, xat, xab = xc, xt, xb
    else:
        xac, xat, xab = xa, np.empty(xa.shape[0]), np.empty(xa.shape[0])
    order = np.empty(m, np.int64)
    e = e0
    out[0] = e
    out[1] = row_norm_max(gc, dim, head)
    status = -1
    while status < 0:
        # -- direction: two-loop recursion, H0 = the preconditioner or (s·y / y·y) I --
        count = ring[0]
        if count == 0:
            _steepest(gc, p, precon, h0)
        elif precon:
            for k in range(count):
                order[k] = (ring[1] - count + k) % m
            q = two_loop_first(gc, s_kn, y_kn, rho_k, order[:count], alpha_k)
            apply_h0(h0, q, p)
            two_loop_second(p, s_kn, y_kn, rho_k, order[:count], alpha_k)
        else:
            for k in range(count):
                order[k] = (ring[1] - count + k) % m
            two_loop_direction(gc, s_kn, y_kn, rho_k, order[:count], alpha_k, p)
        slope = _dot(gc, p)
        if not (slope < 0 and np.isfinite(slope)):
            ring[0] = 0
            _steepest(gc, p, precon, h0)
            slope = _dot(gc, p)
        # -- step cap: maxstep and the Verlet skin ---------------------------------
        allowed = half_skin - _displacement_max(xac, x_ref, dim)
        if allowed < 0.25 * half_skin:
            status = REBUILD
            break
        pnorm = row_norm_max(p, dim, head)
        amax = min(maxstep, allowed / lipschitz) / max(pnorm, 1e-300)
        # A preconditioned direction has the Hessian's scale; steepest descent has
        # none (the first step is maxstep long).
        alpha = amax if ring[0] == 0 and not precon else min(1.0, amax)
        # -- strong-Wolfe line search (N&W Alg. 3.5/3.6, round-off safe) -----------
        # A point kept as the best swaps buffers with the trial point (the next
        # trial overwrites the old best's buffers): no copies.
        f0, df0 = e, slope
        tol_f = 1e-10 * abs(f0)
        a_prev, f_prev, df_prev = 0.0, f0, df0
        have_best = False
        ok = False
        zoom = False
        a_lo = f_lo = df_lo = a_hi = f_hi = df_hi = 0.0
        f_acc = 0.0
        f_best = 0.0
        for it in range(max_ls):
            f, df, rnd, desc = _trial(xc, p, alpha, xt, gt, xat, f0, df0, tol_f, c1, dim, rigid,
                                      central, bends, identity)
            counters[1] += 1
            if not desc or (it > 0 and f >= f_prev and not rnd):
                a_lo, f_lo, df_lo = a_prev, f_prev, df_prev
                a_hi, f_hi, df_hi = alpha, f, df
                zoom = True
                break
            if abs(df) <= -c2 * df0 or alpha >= amax * (1 - 1e-12):
                ok = True
                f_acc = f
                break
            xb, xt = xt, xb
            gb, gt = gt, gb
            xab, xat = xat, xab
            f_best = f
            have_best = True
            if df >= 0:
                a_lo, f_lo, df_lo = alpha, f, df
                a_hi, f_hi, df_hi = a_prev, f_prev, df_prev
                zoom = True
                break
            a_prev, f_prev, df_prev = alpha, f, df
            alpha = min(4.0 * alpha, amax)
        if zoom:
            for _ in range(max_ls):
                width = a_hi - a_lo
                if abs(width) <= 1e-14 * max(abs(a_lo), abs(a_hi)):
                    break
                use_energy = np.isfinite(f_hi) and not (abs(f_lo - f0) <= tol_f
                                                        and abs(f_hi - f0) <= tol_f)
                a = _interpolate(a_lo, f_lo, df_lo, a_hi, f_hi, df_hi, use_energy)
                lo_b = min(a_lo + 0.1 * width, a_hi - 0.1 * width)
                hi_b = max(a_lo + 0.1 * width, a_hi - 0.1 * width)
                if not (lo_b <= a <= hi_b):
                    a = 0.5 * (a_lo + a_hi)
                f, df, rnd, desc = _trial(xc, p, a, xt, gt, xat, f0, df0, tol_f, c1, dim, rigid,
                                          central, bends, identity)
                counters[1] += 1
                if not desc or (f >= f_lo and not rnd and a_lo != 0.0):
                    a_hi, f_hi, df_hi = a, f, df
                else:
                    if abs(df) <= -c2 * df0:
                        ok = True
                        f_acc = f
                        break
                    if df * (a_hi - a_lo) >= 0:
                        a_hi, f_hi, df_hi = a_lo, f_lo, df_lo
                    a_lo, f_lo, df_lo = a, f, df
                    xb, xt = xt, xb
                    gb, gt = gt, gb
                    xab, xat = xat, xab
                    f_best = f
                    have_best = True
        if not ok and have_best:
            # No strong-Wolfe point was isolated, but this one decreases the energy.
            xb, xt = xt, xb
            gb, gt = gt, gb
            xab, xat = xat, xab
            f_acc = f_best
            ok = True
        if not ok:
            counters[2] += 1
            ring[0] = 0
            if counters[2] >= 3:
                status = LS_FAILED
            elif not np.isfinite(f_hi):
                status = NONFINITE
            elif refresh_on_failure:
                status = REFRESH
            continue
        counters[2] = 0
        # -- memory update (curvature condition) ----------------------------------
        k = ring[1]
        sy, ss, yy = _store_pair(xt, xc, gt, gc, s_kn[k], y_kn[k])
        if sy > 1e-300 and sy > 1e-14 * np.sqrt(ss) * np.sqrt(yy):
            rho_k[k] = 1.0 / sy
            ring[1] = (k + 1) % m
            ring[0] = min(ring[0] + 1, m)
        # The trial point becomes the current one; the old current buffers the next trial's.
        xc, xt = xt, xc
        gc, gt = gt, gc
        xac, xat = xat, xac
        e = f_acc
        counters[0] += 1
        fm = row_norm_max(gc, dim, head)
        out[0] = e
        out[1] = fm
        if fm <= fmax:
            status = CONVERGED
        elif e <= target:
            status = TARGET
        elif counters[0] >= max_iter:
            status = MAX_ITER
        elif check_every > 0 and counters[0] % check_every == 0:
            status = CHECK
        elif refresh_at > 0 and counters[0] >= refresh_at:
            status = REFRESH
    # Whichever buffers hold the current point now (a self-copy costs one pass per call).
    x[:] = xc
    g[:] = gc
    xa[:] = xac
    return status
