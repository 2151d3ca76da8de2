"""The L-BFGS algorithm of :class:`asestiff.LBFGS`, once, as a resumable state machine.

:func:`lbfgs_advance` runs the iterations (two-loop direction, the
preconditioner H0, the step cap, the strong-Wolfe line search with its
round-off-safe acceptance, the curvature rule of the memory and the stopping
tests) and returns whenever it needs the energy and gradient at a trial point
(EVALUATE, *reverse communication*) or Python has to act (a status, below).
Whoever evaluates the objective drives it: the compiled loop of
:func:`asestiff.kernels.relax.lbfgs_iterations` on asestiff's term lists,
without returning to Python, and :meth:`asestiff.LBFGS.irun` on any ASE
Optimizable, one return per evaluation. So there is one L-BFGS, whichever
objective it minimises.

Status codes: CONVERGED (max row norm of the gradient ≤ fmax), TARGET (energy
≤ target), MAX_ITER, REBUILD (the Verlet lists must be rebuilt before the next
step), CHECK (every ``check_every`` iterations), LS_FAILED (three line searches
in a row failed), NONFINITE, REFRESH (at ``refresh_at`` iterations or after a
failed line search, for a new preconditioner), EVALUATE.

The two-loop kernels work on a ring buffer: ``s_kn``, ``y_kn`` hold the last m
pairs in ring order, ``ring`` = [count, next], and ``order_k`` lists their
slots from oldest to newest. The preconditioner is the tuple ``h0``
(:func:`no_preconditioner`, :func:`csr_preconditioner`,
:func:`lu_preconditioner`).
"""

import numpy as np
from numba import njit

#: Reductions may be reassociated so that numba vectorizes them (4-8 lanes): the
#: dots of the two-loop recursion are then no longer the cost of an iteration
#: (m = 20 pairs of N = 3000 vectors: 40 serial dots, as much as an evaluation).
#: No 'nnan'/'ninf': callers test the results for finiteness.
REDUCE = {"reassoc", "contract"}

__all__ = ["two_loop_first", "two_loop_second", "two_loop_direction", "lbfgs_advance",
           "lbfgs_direction", "push_pair", "new_workspace", "geometry", "settings", "refresh", "csr_apply", "lu_solve",
           "apply_h0", "no_preconditioner", "csr_preconditioner", "lu_preconditioner",
           "row_norm_max", "CONVERGED", "TARGET", "MAX_ITER", "REBUILD", "CHECK", "LS_FAILED",
           "NONFINITE", "REFRESH", "EVALUATE"]

CONVERGED, TARGET, MAX_ITER, REBUILD, CHECK, LS_FAILED, NONFINITE, REFRESH, EVALUATE = range(9)


@njit(cache=True, fastmath=REDUCE)
def two_loop_first(g_n, s_kn, y_kn, rho_k, order_k, alpha_k):
    """First loop: q = g − Σ α_k y_k (newest to oldest); fills ``alpha_k``."""
    q = g_n.copy()
    n = q.shape[0]
    for idx in range(order_k.shape[0] - 1, -1, -1):
        k = order_k[idx]
        acc = 0.0
        for a in range(n):
            acc += s_kn[k, a] * q[a]
        alpha = rho_k[k] * acc
        alpha_k[k] = alpha
        for a in range(n):
            q[a] -= alpha * y_kn[k, a]
    return q


@njit(cache=True, fastmath=REDUCE)
def two_loop_second(r_n, s_kn, y_kn, rho_k, order_k, alpha_k):
    """Second loop (oldest to newest) on r = H0 q, in place; returns −r (the direction)."""
    n = r_n.shape[0]
    for idx in range(order_k.shape[0]):
        k = order_k[idx]
        acc = 0.0
        for a in range(n):
            acc += y_kn[k, a] * r_n[a]
        beta = rho_k[k] * acc
        coef = alpha_k[k] - beta
        for a in range(n):
            r_n[a] += coef * s_kn[k, a]
    for a in range(n):
        r_n[a] = -r_n[a]
    return r_n


@njit(cache=True, fastmath=REDUCE)
def two_loop_direction(g_n, s_kn, y_kn, rho_k, order_k, alpha_k, p_n):
    """The direction −H g into ``p_n``, H0 = (s·y / y·y) I of the newest pair (``order_k[-1]``).

    :func:`two_loop_first`, the scaling and :func:`two_loop_second` in one
    buffer and 2m + 1 passes instead of 4m + 2: each pass applies one pair's
    update and takes the next pair's dot product with the updated vector (the
    compiled optimizer loop calls it every iteration; at N·dim = 3000 the
    two-loop of m = 5 pairs costs a quarter of an energy evaluation).
    """
    n = g_n.shape[0]
    count = order_k.shape[0]
    k = order_k[count - 1]
    acc = 0.0
    for a in range(n):
        p_n[a] = g_n[a]
        acc += s_kn[k, a] * g_n[a]
    for idx in range(count - 1, -1, -1):
        k = order_k[idx]
        alpha = rho_k[k] * acc
        alpha_k[k] = alpha
        acc = 0.0
        if idx > 0:
            kn = order_k[idx - 1]
            for a in range(n):
                q = p_n[a] - alpha * y_kn[k, a]
                p_n[a] = q
                acc += s_kn[kn, a] * q
        else:
            kn = order_k[count - 1]  # newest: y·y and y·q for the scaled second loop
            yy = 0.0
            for a in range(n):
                q = p_n[a] - alpha * y_kn[k, a]
                p_n[a] = q
                yy += y_kn[kn, a] * y_kn[kn, a]
    newest = order_k[count - 1]
    scale = 1.0 / (rho_k[newest] * yy)
    k = order_k[0]
    acc = 0.0
    for a in range(n):
        q = p_n[a] * scale
        p_n[a] = q
        acc += y_kn[k, a] * q
    for idx in range(count):
        k = order_k[idx]
        coef = alpha_k[k] - rho_k[k] * acc
        acc = 0.0
        if idx < count - 1:
            kn = order_k[idx + 1]
            for a in range(n):
                r = p_n[a] + coef * s_kn[k, a]
                p_n[a] = r
                acc += y_kn[kn, a] * r
        else:
            for a in range(n):
                p_n[a] = -(p_n[a] + coef * s_kn[k, a])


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
def lbfgs_direction(g, p, s_kn, y_kn, rho_k, alpha_k, ring, order, h0):
    """The search direction p = −H g (two-loop recursion, H0 the preconditioner ``h0``
    or (s·y / y·y) I of the newest pair); returns the slope g·p.

    A direction that is not downhill (round-off in a stale memory) empties the memory
    (``ring[0] = 0``) and falls back to −H0 g.
    """
    m = s_kn.shape[0]
    precon = h0[0].shape[0] > 0 or h0[3].shape[0] > 0
    count = ring[0]
    if count == 0:
        _steepest(g, p, precon, h0)
    else:
        for k in range(count):
            order[k] = (ring[1] - count + k) % m
        if precon:
            q = two_loop_first(g, s_kn, y_kn, rho_k, order[:count], alpha_k)
            apply_h0(h0, q, p)
            two_loop_second(p, s_kn, y_kn, rho_k, order[:count], alpha_k)
        else:
            two_loop_direction(g, s_kn, y_kn, rho_k, order[:count], alpha_k, p)
    slope = _dot(g, p)
    if not (slope < 0 and np.isfinite(slope)):
        ring[0] = 0
        _steepest(g, p, precon, h0)
        slope = _dot(g, p)
    return slope


@njit(cache=True)
def push_pair(x_new, x, g_new, g, s_kn, y_kn, rho_k, ring):
    """Store s = x_new − x, y = g_new − g in the ring if the curvature s·y is positive
    (s·y > 1e-14 |s| |y|, and above underflow); returns whether it was stored."""
    m = s_kn.shape[0]
    k = ring[1]
    sy, ss, yy = _store_pair(x_new, x, g_new, g, s_kn[k], y_kn[k])
    if sy > 1e-300 and sy > 1e-14 * np.sqrt(ss) * np.sqrt(yy):
        rho_k[k] = 1.0 / sy
        ring[1] = (k + 1) % m
        ring[0] = min(ring[0] + 1, m)
        return True
    return False


# The machine's workspace: integer slots (wi) and real slots (wr) of its state between
# returns, and the three points (rows of xs, gs, xas) whose roles CUR (the current point),
# TRIAL (the point to evaluate) and BEST (the best point of the line search so far) are
# permuted, never copied, as points are accepted or kept.
PHASE, LS_IT, CUR, TRIAL, BEST, HAVE_BEST = range(6)
(E, F0, DF0, TOL_F, ALPHA, AMAX, A_PREV, F_PREV, DF_PREV, A_LO, F_LO, DF_LO, A_HI, F_HI, DF_HI,
 F_BEST, F_TRIAL) = range(17)
_N_INT, _N_REAL = 6, 17
_DIRECTION, _BRACKET, _ZOOM = 0, 1, 2
_NEXT, _ACCEPT, _FINISH, _ZOOM_NEXT = 0, 1, 2, 3


def geometry(dim, head, lipschitz=1.0, x_ref=None, half_skin=np.inf):
    """The ``geometry`` tuple of :func:`lbfgs_advance`, typed as the kernels take it (no
    Verlet cap by default: ``x_ref`` is then a placeholder)."""
    x_ref = np.zeros(0) if x_ref is None else np.ascontiguousarray(x_ref, dtype=float).ravel()
    return int(dim), int(head), float(lipschitz), x_ref, float(half_skin)


def settings(fmax, target=-np.inf, maxstep=0.2, max_iter=np.iinfo(np.int64).max, check_every=0,
             c1=1e-4, c2=0.9, max_ls=40):
    """The ``settings`` tuple of :func:`lbfgs_advance`, typed as the kernels take it."""
    return (float(fmax), float(target), float(maxstep), int(max_iter), int(check_every),
            float(c1), float(c2), int(max_ls))


def refresh(at=0, on_failure=False):
    """The ``refresh`` tuple of :func:`lbfgs_advance`."""
    return int(at), bool(on_failure)


@njit(cache=True)
def new_workspace(x, g, e):
    """``(wi, wr, xs, gs)`` of a machine at the point (x, g) with energy e (flat arrays)."""
    wi = np.zeros(_N_INT, np.int64)
    wi[CUR] = 0
    wi[TRIAL] = 1
    wi[BEST] = 2
    wr = np.zeros(_N_REAL)
    wr[E] = e
    xs, gs = np.empty((3, x.shape[0])), np.empty((3, x.shape[0]))
    xs[0] = x
    gs[0] = g
    return wi, wr, xs, gs


@njit(cache=True)
def _request(wi, wr, xs, p, alpha, counters):
    """Ask for the energy and gradient at x + α p (into the TRIAL row)."""
    xt, xc = xs[wi[TRIAL]], xs[wi[CUR]]
    for a in range(xc.shape[0]):
        xt[a] = xc[a] + alpha * p[a]
    wr[ALPHA] = alpha
    counters[1] += 1
    return EVALUATE


@njit(cache=True)
def _swap(wi, i, j):
    wi[i], wi[j] = wi[j], wi[i]


@njit(cache=True)
def lbfgs_advance(state, memory, geometry, settings, h0, refresh, out, counters):
    """Advance L-BFGS until it needs an evaluation (EVALUATE) or returns a status.

    ``state`` = ``(wi, wr, xs, gs, xas, p, order)``: :func:`new_workspace`'s arrays (the
    current point is row ``wi[CUR]``), the atom positions ``xas`` of the three points (the
    objective's business: the Verlet distance is measured on them; ``xs`` itself when
    they are the coordinates) and scratch ``p`` (ndof,), ``order`` (m,) int. On EVALUATE
    the caller writes the energy at ``xs[wi[TRIAL]]`` to ``wr[F_TRIAL]``, its gradient to
    ``gs[wi[TRIAL]]`` (and the atom positions to ``xas[wi[TRIAL]]``) and calls again.
    ``memory`` = ``(s_kn, y_kn, rho_k, alpha_k, ring)`` (:class:`asestiff.optimize.LBFGSMemory`).

    ``geometry`` = ``(dim, head, lipschitz, x_ref, half_skin)`` (:func:`geometry`): row
    norms (fmax, step caps) follow :func:`row_norm_max` with ``dim``, ``head``; an atom
    moves by at most ``lipschitz`` × the largest row of a step, so no trial point moves
    an atom more than ``half_skin`` from ``x_ref`` (``np.inf`` when the objective keeps
    its own lists): REBUILD is returned once less than a quarter of it is left.
    ``settings`` = ``(fmax, target, maxstep, max_iter, check_every, c1, c2, max_ls)``
    (:func:`settings`). ``refresh`` = ``(refresh_at, refresh_on_failure)``: REFRESH once
    ``counters[0]`` reaches ``refresh_at`` > 0, and after a failed line search short of
    the third if ``refresh_on_failure``. ``counters`` = [nit, nfev, failures]
    (accumulated); ``out`` = [energy, fmax] of the current point after an iteration.
    The tests after an accepted step run in the order CONVERGED, TARGET, MAX_ITER,
    CHECK, REFRESH (fmax < 0 never converges: a caller with a norm of its own tests it
    at CHECK).

    Line search: Nocedal & Wright Alg. 3.5/3.6 with trial α = 1 (steepest descent
    without H0: the step of ``maxstep``), capped; the descent test is Armijo, or, with
    the energy change below round-off (1e-10 |f0|), the approximate Wolfe test on
    slopes of Hager & Zhang, and the bracket is then refined by secants on slopes
    (:class:`asestiff.LBFGS`).
    """
    wi, wr, xs, gs, xas, p, order = state
    s_kn, y_kn, rho_k, alpha_k, ring = memory
    dim, head, lipschitz, x_ref, half_skin = geometry
    fmax, target, maxstep, max_iter, check_every, c1, c2, max_ls = settings
    refresh_at, refresh_on_failure = refresh
    precon = h0[0].shape[0] > 0 or h0[3].shape[0] > 0
    while True:
        phase = wi[PHASE]
        if phase == _DIRECTION:
            c = wi[CUR]
            slope = lbfgs_direction(gs[c], p, s_kn, y_kn, rho_k, alpha_k, ring, order, h0)
            allowed = np.inf
            if half_skin < np.inf:
                allowed = half_skin - _displacement_max(xas[c], x_ref, dim)
                if allowed < 0.25 * half_skin:
                    return REBUILD
            pnorm = row_norm_max(p, dim, head)
            amax = min(maxstep, allowed / lipschitz) / max(pnorm, 1e-300)
            # A preconditioned direction has the Hessian's scale; steepest descent has
            # none (the first step is maxstep long).
            alpha = amax if ring[0] == 0 and not precon else min(1.0, amax)
            e = wr[E]
            wr[F0], wr[DF0], wr[TOL_F], wr[AMAX] = e, slope, 1e-10 * abs(e), amax
            wr[A_PREV], wr[F_PREV], wr[DF_PREV] = 0.0, e, slope
            for k in range(A_LO, F_BEST + 1):
                wr[k] = 0.0
            wi[HAVE_BEST] = 0
            wi[LS_IT] = 0
            wi[PHASE] = _BRACKET
            if max_ls > 0:
                return _request(wi, wr, xs, p, alpha, counters)
            outcome = _FINISH
        else:
            # -- the trial point's energy and slope, and the descent test ----------
            t = wi[TRIAL]
            f, alpha = wr[F_TRIAL], wr[ALPHA]
            f0, df0, tol_f = wr[F0], wr[DF0], wr[TOL_F]
            df = _dot(gs[t], p)
            rnd = abs(f - f0) <= tol_f
            desc = np.isfinite(f) and (f <= f0 + c1 * alpha * df0
                                       or (rnd and df <= (2 * c1 - 1) * df0))
            outcome = _NEXT
            if phase == _BRACKET:
                if not desc or (wi[LS_IT] > 0 and f >= wr[F_PREV] and not rnd):
                    wr[A_LO], wr[F_LO], wr[DF_LO] = wr[A_PREV], wr[F_PREV], wr[DF_PREV]
                    wr[A_HI], wr[F_HI], wr[DF_HI] = alpha, f, df
                    outcome = _ZOOM_NEXT
                elif abs(df) <= -c2 * df0 or alpha >= wr[AMAX] * (1 - 1e-12):
                    outcome = _ACCEPT
                else:
                    # Kept as the best: the trial's buffers become the best's (no copy).
                    _swap(wi, BEST, TRIAL)
                    wr[F_BEST] = f
                    wi[HAVE_BEST] = 1
                    if df >= 0:
                        wr[A_LO], wr[F_LO], wr[DF_LO] = alpha, f, df
                        wr[A_HI], wr[F_HI], wr[DF_HI] = wr[A_PREV], wr[F_PREV], wr[DF_PREV]
                        outcome = _ZOOM_NEXT
                    else:
                        wr[A_PREV], wr[F_PREV], wr[DF_PREV] = alpha, f, df
                        alpha = min(4.0 * alpha, wr[AMAX])
                        wi[LS_IT] += 1
                        if wi[LS_IT] < max_ls:
                            return _request(wi, wr, xs, p, alpha, counters)
                        outcome = _FINISH
                if outcome == _ZOOM_NEXT:
                    wi[PHASE] = _ZOOM
                    wi[LS_IT] = 0
            else:  # zoom: the trial point lies in the bracket [a_lo, a_hi]
                if not desc or (f >= wr[F_LO] and not rnd and wr[A_LO] != 0.0):
                    wr[A_HI], wr[F_HI], wr[DF_HI] = alpha, f, df
                elif abs(df) <= -c2 * df0:
                    outcome = _ACCEPT
                else:
                    if df * (wr[A_HI] - wr[A_LO]) >= 0:
                        wr[A_HI], wr[F_HI], wr[DF_HI] = wr[A_LO], wr[F_LO], wr[DF_LO]
                    wr[A_LO], wr[F_LO], wr[DF_LO] = alpha, f, df
                    _swap(wi, BEST, TRIAL)
                    wr[F_BEST] = f
                    wi[HAVE_BEST] = 1
                if outcome != _ACCEPT:
                    wi[LS_IT] += 1
                    outcome = _ZOOM_NEXT
            if outcome == _ZOOM_NEXT:
                outcome = _FINISH
                if wi[LS_IT] < max_ls:
                    a_lo, a_hi = wr[A_LO], wr[A_HI]
                    width = a_hi - a_lo
                    if abs(width) > 1e-14 * max(abs(a_lo), abs(a_hi)):
                        f_lo, f_hi = wr[F_LO], wr[F_HI]
                        use_energy = np.isfinite(f_hi) and not (abs(f_lo - f0) <= tol_f
                                                                and abs(f_hi - f0) <= tol_f)
                        a = _interpolate(a_lo, f_lo, wr[DF_LO], a_hi, f_hi, wr[DF_HI],
                                         use_energy)
                        lo_b = min(a_lo + 0.1 * width, a_hi - 0.1 * width)
                        hi_b = max(a_lo + 0.1 * width, a_hi - 0.1 * width)
                        if not (lo_b <= a <= hi_b):
                            a = 0.5 * (a_lo + a_hi)
                        return _request(wi, wr, xs, p, a, counters)
        f_acc = wr[F_TRIAL]
        if outcome == _FINISH:
            if wi[HAVE_BEST] == 0:
                # -- a failed line search: from the same point, without the memory --
                wi[PHASE] = _DIRECTION
                counters[2] += 1
                ring[0] = 0
                if counters[2] >= 3:
                    return LS_FAILED
                if not np.isfinite(wr[F_HI]):
                    return NONFINITE
                if refresh_on_failure:
                    return REFRESH
                continue
            # No strong-Wolfe point was isolated, but this one decreases the energy.
            _swap(wi, BEST, TRIAL)
            f_acc = wr[F_BEST]
        # -- accepted: memory update (curvature condition), the tests -----------------
        counters[2] = 0
        c, t = wi[CUR], wi[TRIAL]
        push_pair(xs[t], xs[c], gs[t], gs[c], s_kn, y_kn, rho_k, ring)
        _swap(wi, CUR, TRIAL)  # the old current buffers are the next trial's
        wr[E] = f_acc
        counters[0] += 1
        fm = row_norm_max(gs[t], dim, head)
        out[0] = f_acc
        out[1] = fm
        wi[PHASE] = _DIRECTION
        if fm <= fmax:
            return CONVERGED
        if f_acc <= target:
            return TARGET
        if counters[0] >= max_iter:
            return MAX_ITER
        if check_every > 0 and counters[0] % check_every == 0:
            return CHECK
        if refresh_at > 0 and counters[0] >= refresh_at:
            return REFRESH
