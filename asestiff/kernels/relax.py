"""The objectives of asestiff's models on their term lists, and the compiled L-BFGS loop.

:func:`energy_gradient` (and :func:`energy_gradient_virial`) sum every term kind's
compiled law over its lists ``(central, bends)``, each a tuple of lists of that kind
(:mod:`asestiff.calculators.terms`), at flat positions ``x`` (N·dim,);
:func:`objective` is the same in the generalized coordinates of rigid bodies.

:func:`lbfgs_iterations` drives the one L-BFGS algorithm
(:func:`asestiff.kernels.lbfgs.lbfgs_advance`) on them without returning to Python
for an evaluation: it returns only with a status (module docstring of
:mod:`asestiff.kernels.lbfgs`) when Python has to act (converged, a Verlet rebuild,
a protocol's stop test, a new preconditioner).

Verlet safety: a trial point never moves any particle by more than
``half_skin`` from the positions ``x_ref`` the lists were built at (the step
is capped by ``half_skin − current displacement``), and REBUILD is returned
once less than a quarter of ``half_skin`` is left — so every evaluated energy
is exact, as when the calculator keeps its own lists.

Compiled, an iteration costs no Python overhead (~300 µs on a 2D N = 400 system
against ~25 µs for the energy itself).
"""

import numpy as np
from numba import njit

from .lbfgs import (CHECK, CONVERGED, EVALUATE, F_TRIAL, LS_FAILED, MAX_ITER, NONFINITE,
                    REBUILD, REFRESH, TARGET, TRIAL, CUR, apply_h0, csr_apply,
                    csr_preconditioner, lbfgs_advance, lu_preconditioner, lu_solve,
                    new_workspace, no_preconditioner, row_norm_max)
from .rigid import generalized_forces, rigid_positions
from .bend import bend_terms_2d, bend_terms_3d
from .central import pair_terms_2d, pair_terms_3d

__all__ = ["lbfgs_iterations", "energy_gradient", "energy_gradient_virial", "objective",
           "identity_map", "row_norm_max", "CONVERGED", "TARGET", "MAX_ITER", "REBUILD",
           "CHECK", "LS_FAILED", "NONFINITE", "REFRESH", "EVALUATE", "csr_apply", "lu_solve",
           "apply_h0", "no_preconditioner", "csr_preconditioner", "lu_preconditioner"]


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
def _driver_state(x, g, e0, xa, identity, m):
    """The machine's workspace (:func:`asestiff.kernels.lbfgs.new_workspace`) in the
    compiled loop, and the atom rows: the coordinates themselves for plain atoms."""
    wi, wr, xs, gs = new_workspace(x, g, e0)
    if identity:
        xas = xs
    else:
        xas = np.empty((3, xa.shape[0]))
        xas[0] = xa
    return wi, wr, xs, gs, xas, np.empty(x.shape[0]), np.empty(m, np.int64)


@njit(cache=True)
def lbfgs_iterations(x, g, e0, xa, model, memory, geometry, settings, h0, refresh, out,
                     counters):
    """Run L-BFGS iterations from (x, g, e0) in place until a status is reached.

    ``x`` are the generalized coordinates of the rigid map (:func:`objective`), ``xa``
    the atom positions of the current point (updated in place), ``model`` =
    ``(rigid, central, bends)`` the rigid map and the term lists. The other arguments
    are :func:`asestiff.kernels.lbfgs.lbfgs_advance`'s: ``memory`` the ring buffer (kept
    across calls), ``geometry`` = (dim, head, lipschitz, x_ref, half_skin) with ``x_ref``
    the atom positions the lists were built at, ``settings``, the preconditioner ``h0``,
    ``refresh``, ``out`` = [energy, fmax] on return and ``counters`` = [nit, nfev,
    failures] (accumulated). Every evaluation the algorithm asks for is made here,
    compiled; ``x``, ``g``, ``xa`` receive the current point on return. Returns the
    status.
    """
    rigid, central, bends = model
    dim, head = geometry[0], geometry[1]
    identity = rigid[0].shape[0] == 0 and rigid[1].shape[0] == 0
    state = _driver_state(x, g, e0, xa, identity, memory[0].shape[0])
    wi, wr, xs, gs, xas = state[0], state[1], state[2], state[3], state[4]
    out[0] = e0
    out[1] = row_norm_max(g, dim, head)
    while True:
        status = lbfgs_advance(state, memory, geometry, settings, h0, refresh, out, counters)
        if status != EVALUATE:
            break
        t = wi[TRIAL]
        if identity:  # the coordinates are the atom positions
            wr[F_TRIAL] = energy_gradient(xs[t], dim, central, bends, gs[t])
        else:
            wr[F_TRIAL] = objective(xs[t], dim, rigid, central, bends, xas[t], gs[t])
    c = wi[CUR]
    x[:] = xs[c]
    g[:] = gs[c]
    xa[:] = xas[c]
    return status
