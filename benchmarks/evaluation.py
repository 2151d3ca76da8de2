"""One energy+gradient evaluation of the compiled optimizer loop, with and without the virial.

asestiff 0.6.5 calls the pair and bend kernels with ``want_virial=False`` from
:func:`asestiff.kernels.relax.energy_gradient` (an optimizer needs energy and
forces only); 0.6.4 accumulated the virial there too. For each case of
``benchmarks/minimizers.py`` (the state relaxed as in ``benchmarks/rebuild.py``) and a
3D composite (bends too; strained affinely, not relaxed),
in CPU time, best of 7 rounds of ``--reps`` calls on the same lists (the two
taking turns within a round):

* ``loop``: :func:`~asestiff.kernels.relax.energy_gradient` as the loop calls it;
* ``with virial``: the same kernels with ``want_virial=True`` (0.6.4's loop);
* their ratio, and whether energy and gradient are the same to the bit.

Run:  python benchmarks/evaluation.py [--cases 3d-phi0.7 ...] [--reps 2000]
"""

import argparse
import os
import sys
import time

import numpy as np
from numba import njit

sys.path.insert(0, os.path.dirname(__file__))

from asestiff import LBFGS, apply_strain, fiber_network  # noqa: E402
from asestiff.kernels.bend import bend_terms_2d, bend_terms_3d  # noqa: E402
from asestiff.kernels.central import pair_terms_2d, pair_terms_3d  # noqa: E402
from asestiff.kernels.relax import energy_gradient  # noqa: E402
from minimizers import CASES, FMAX  # noqa: E402


def best_interleaved(calls, reps, rounds=7):
    """Smallest mean CPU seconds of each of ``calls`` over ``rounds`` rounds of ``reps``
    calls, the calls taking turns within each round (a slow spell of a shared
    machine then slows both, not one)."""
    for call in calls:
        call()
    best = [np.inf] * len(calls)
    for _ in range(rounds):
        for k, call in enumerate(calls):
            t = time.process_time()
            for _ in range(reps):
                call()
            best[k] = min(best[k], (time.process_time() - t) / reps)
    return best


@njit(cache=True)
def energy_gradient_with_virial(x, dim, pairs, bonds, bends, g, vir):
    """:func:`energy_gradient` as in asestiff 0.6.4: the virial accumulated into ``vir``."""
    n = x.shape[0] // dim
    xn = x.reshape((n, dim))
    f = g.reshape((n, dim))
    f[:] = 0.0
    vir[:] = 0.0
    if dim == 2:
        e = pair_terms_2d(xn, pairs[0], pairs[1], pairs[2], pairs[3], pairs[4], pairs[5], True,
                          f, vir, True)[0]
        e += pair_terms_2d(xn, bonds[0], bonds[1], bonds[2], bonds[3], bonds[4], bonds[5], True,
                           f, vir, True)[0]
        if bends[0].shape[0] > 0:
            e += bend_terms_2d(xn, bends[0], bends[1], bends[2], bends[3], bends[4], bends[5],
                               bends[6], True, f, vir, True)
    else:
        e = pair_terms_3d(xn, pairs[0], pairs[1], pairs[2], pairs[3], pairs[4], pairs[5], True,
                          f, vir, True)[0]
        e += pair_terms_3d(xn, bonds[0], bonds[1], bonds[2], bonds[3], bonds[4], bonds[5], True,
                           f, vir, True)[0]
        if bends[0].shape[0] > 0:
            e += bend_terms_3d(xn, bends[0], bends[1], bends[2], bends[3], bends[4], bends[5],
                               bends[6], True, f, vir, True)
    for a in range(n * dim):
        g[a] = -g[a]
    return e


def fiber_case(L=10):
    """A 3D composite (z = 4, φ0 = 0.4; bonds, bends, repulsion), affinely strained to
    ε = −0.02 so that every kind of term is loaded."""
    atoms = fiber_network(z=4, phi0=0.4, L=L, dim=3, seed=0)
    apply_strain(atoms, -0.02)
    return atoms


ALL_CASES = dict(CASES, **{"fiber-3d-L10": fiber_case})


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=list(ALL_CASES), choices=list(ALL_CASES))
    parser.add_argument("--reps", type=int, default=2000)
    args = parser.parse_args(argv)
    print(f"# machine: {os.uname().machine}, {os.cpu_count()} cores; CPU time, best of 7 "
          "interleaved rounds")
    print(f"{'case':<26} {'terms':>6} {'loop us':>8} {'with virial us':>15} {'ratio':>6} "
          f"{'bitwise':>8}")
    for name in args.cases:
        atoms = ALL_CASES[name]()
        if name in CASES and not name.endswith("eps_c"):
            LBFGS(atoms).run(fmax=FMAX, steps=100_000)
        calc = atoms.calc
        dim = calc.check_atoms(atoms)
        x = np.ascontiguousarray(atoms.positions[:, :dim]).ravel().copy()
        terms = calc.verlet.ensure(x.reshape(-1, dim), atoms.cell.array)
        g, g_vir, vir = np.empty_like(x), np.empty_like(x), np.zeros((dim, dim))
        e = energy_gradient(x, dim, *terms, g)
        e_vir = energy_gradient_with_virial(x, dim, *terms, g_vir, vir)
        same = e == e_vir and np.array_equal(g, g_vir)
        loop, with_virial = best_interleaved(
            [lambda: energy_gradient(x, dim, *terms, g),
             lambda: energy_gradient_with_virial(x, dim, *terms, g_vir, vir)], args.reps)
        n_terms = terms[0][0].shape[0] + terms[1][0].shape[0] + terms[2][0].shape[0]
        print(f"{name:<26} {n_terms:6d} {loop * 1e6:8.1f} {with_virial * 1e6:15.1f} "
              f"{with_virial / loop:6.2f} {'same' if same else 'DIFFER':>8}")


if __name__ == "__main__":
    main()
