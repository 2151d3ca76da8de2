"""FIRE 2.0 in numba on asestiff's kernels: the strongest plain peer of asestiff.LBFGS.

Guénolé et al., Comput. Mater. Sci. 175, 109584 (2020), Algorithm 2 (FIRE 2.0
with semi-implicit Euler, the "initial delay" and a half step back when
P = F·v ≤ 0), unit masses, on exactly the energy and gradient the L-BFGS
compiled loop uses (:func:`asestiff.kernels.relax.objective`, with rigid
bodies through the same rigid map), the same Verlet-list contract (every
step keeps atoms within half a skin of the list's reference; Python rebuilds
the lists when asked) and the same stopping test (largest row force ≤ fmax).
So a comparison with asestiff.LBFGS isolates the algorithm. Not part of the
package: a benchmark peer.

Parameters (paper's defaults): N_delay = 20, f_inc = 1.1, f_dec = 0.5,
α_start = 0.25, f_α = 0.99, dt_max = 10 dt_0, dt_min = 0.02 dt_0,
N_P<0,max = 2000. dt_0 is the one scene-dependent choice (stable Euler needs
dt < 2/√k_max): :func:`fire_relax` takes it, and the benchmarks try several and
keep the fastest, so the peer is tuned, not handicapped. A step never moves a
row by more than ``maxstep`` (as in ASE's FIRE).
"""

import time

import numpy as np
from numba import njit

from asestiff.kernels.relax import objective, row_norm_max

__all__ = ["fire_relax", "fire_iterations"]

CONVERGED, MAX_ITER, REBUILD, NONFINITE, STALLED = range(5)


@njit(cache=True)
def _max_disp(xa, x_ref, dim):
    best = 0.0
    for i in range(xa.shape[0] // dim):
        acc = 0.0
        for c in range(dim):
            acc += (xa[dim * i + c] - x_ref[dim * i + c]) ** 2
        best = max(best, acc)
    return np.sqrt(best)


@njit(cache=True)
def fire_iterations(x, g, v, state, dim, rigid, central, bends, xa, head, lipschitz, x_ref,
                    half_skin, fmax, max_iter, maxstep, dt0, out, counters):
    """FIRE 2.0 steps in place until converged, the iteration cap, or a list rebuild.

    ``state`` = [dt, α] and ``counters`` = [nit, nfev, n_pos, n_neg] persist
    across calls; ``out`` = [energy, fmax].
    """
    n_delay, f_inc, f_dec, a_start, f_a, n_neg_max = 20, 1.1, 0.5, 0.25, 0.99, 2000
    dt_max, dt_min = 10.0 * dt0, 0.02 * dt0
    ndof = x.shape[0]
    xt = np.empty(ndof)
    xat = np.empty(xa.shape[0])
    dt, alpha = state[0], state[1]
    while True:
        if counters[0] >= max_iter:
            state[0], state[1] = dt, alpha
            return MAX_ITER
        # P = F·v with F = −g
        p_dot = 0.0
        for a in range(ndof):
            p_dot -= g[a] * v[a]
        if p_dot > 0.0:
            counters[2] += 1
            counters[3] = 0
            if counters[2] > n_delay:
                dt = min(dt * f_inc, dt_max)
                alpha *= f_a
        else:
            counters[2] = 0
            counters[3] += 1
            if counters[3] > n_neg_max:
                state[0], state[1] = dt, alpha
                return STALLED
            if counters[0] >= n_delay:
                dt = max(dt * f_dec, dt_min)
                alpha = a_start
            for a in range(ndof):
                x[a] -= 0.5 * dt * v[a]
                v[a] = 0.0
        # semi-implicit Euler with velocity mixing
        fn = 0.0
        for a in range(ndof):
            v[a] -= dt * g[a]
            fn += g[a] * g[a]
        fn = np.sqrt(fn)
        if fn > 0.0:
            vn = 0.0
            for a in range(ndof):
                vn += v[a] * v[a]
            vn = np.sqrt(vn)
            for a in range(ndof):
                v[a] = (1.0 - alpha) * v[a] - alpha * vn * g[a] / fn
        # step, capped by maxstep and the Verlet skin
        step = dt * row_norm_max(v, dim, head)
        allowed = half_skin - _max_disp(xa, x_ref, dim)
        if allowed < 0.25 * half_skin:
            state[0], state[1] = dt, alpha
            return REBUILD
        cap = min(maxstep, allowed / lipschitz)
        scale = dt if step <= cap else dt * cap / step
        for a in range(ndof):
            xt[a] = x[a] + scale * v[a]
        e = objective(xt, dim, rigid, central, bends, xat, g)
        counters[1] += 1
        counters[0] += 1
        x[:] = xt
        xa[:] = xat
        out[0] = e
        if not np.isfinite(e):
            return NONFINITE
        fm = row_norm_max(g, dim, head)
        out[1] = fm
        if fm <= fmax:
            state[0], state[1] = dt, alpha
            return CONVERGED


def fire_relax(target, fmax=1e-10, steps=1_000_000, dt0=0.1, maxstep=None, budget=None,
               chunk=20_000):
    """Relax ``target`` (Atoms or RigidBodyFilter with an asestiff calculator) by FIRE 2.0.

    ``budget`` (wall seconds, optional) stops the run between chunks of at most
    ``chunk`` steps once it is spent, so a benchmark gives the peer its whole
    budget instead of a step cap guessed from a probe run.

    Uses asestiff.LBFGS's objective adapters (the compiled view: generalized
    coordinates, rigid map, row layout) so both optimizers see one problem.

    Returns
    -------
    dict with ``converged``, ``nit``, ``nfev``, ``fmax``, ``energy``, ``seconds``.
    """
    from asestiff import LBFGS

    start = time.perf_counter()
    obj = LBFGS(target)._obj  # the same objective adapter the compiled L-BFGS uses
    calc, dim, cell, n = obj.calc, obj.dim, obj.cell, obj.n
    if maxstep is None:
        maxstep = 0.1 * (abs(np.linalg.det(cell[:dim, :dim])) / n) ** (1.0 / dim)
    x, xa, rigid, head, lipschitz = obj.compiled_start()
    verlet = calc.verlet
    terms = verlet.ensure(xa.reshape(n, dim), cell)
    g = np.empty_like(x)
    e = objective(x, dim, rigid, *terms, xa, g)
    v = np.zeros_like(x)
    state = np.array([dt0, 0.25])
    counters = np.zeros(4, np.int64)
    out = np.array([e, row_norm_max(g, dim, head)])
    status = CONVERGED if out[1] <= fmax else None
    while status is None:
        cap = int(steps) if budget is None else min(int(steps), int(counters[0]) + int(chunk))
        status = fire_iterations(x, g, v, state, dim, rigid, *terms, xa, head, lipschitz,
                                 verlet.x_ref.ravel(), 0.5 * verlet.skin, float(fmax), cap,
                                 float(maxstep), float(dt0), out, counters)
        in_budget = budget is None or time.perf_counter() - start < budget
        if status == MAX_ITER and counters[0] < steps and in_budget:
            status = None  # a chunk ended, not the run
        elif status == REBUILD and in_budget:
            terms = verlet.rebuild(xa.reshape(n, dim), cell)
            # The gradient stays exact: the old lists held at x (within half a skin).
            status = None
        # A REBUILD past the budget ends the run too: with a large dt0 every capped step
        # can need a rebuild, and the chunks' budget test was never reached (dt0 = 1 on
        # 3d-phi0.7 ran for minutes, one rebuild per step, until this test).
    final = calc.evaluate(xa.reshape(n, dim), cell, forces=True)
    obj.compiled_finish(x, xa, final)
    return dict(converged=status == CONVERGED, nit=int(counters[0]), nfev=int(counters[1]) + 1,
                fmax=float(out[1]), energy=float(out[0]), seconds=time.perf_counter() - start,
                status=int(status))
