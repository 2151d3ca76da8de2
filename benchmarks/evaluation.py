"""One energy+gradient evaluation of the compiled optimizer loop, with and without the virial.

asestiff 0.6.5 calls the pair and bend kernels with ``want_virial=False`` from
:func:`asestiff.kernels.relax.energy_gradient` (an optimizer needs energy and
forces only); 0.6.4 accumulated the virial there too. For each case of
``benchmarks/minimizers.py`` (the state relaxed as in ``benchmarks/rebuild.py``) and a
3D composite (bends too; strained affinely, not relaxed),
in CPU time, best of 7 rounds of ``--reps`` calls on the same lists (the two
taking turns within a round):

* ``loop``: :func:`~asestiff.kernels.relax.energy_gradient` as the loop calls it;
* ``with virial``: :func:`~asestiff.kernels.relax.energy_gradient_virial` with
  ``want_virial=True``, the same kernels accumulating V·σ too (what 0.6.4's loop did);
* their ratio, and whether energy and gradient are the same to the bit.

Run:  python benchmarks/evaluation.py [--cases 3d-phi0.7 ...] [--reps 2000]
"""

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))

from asestiff import LBFGS, apply_strain, fiber_network  # noqa: E402
from asestiff.kernels.relax import energy_gradient, energy_gradient_virial  # noqa: E402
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
        e_vir = energy_gradient_virial(x, dim, *terms, g_vir, vir, True)
        same = e == e_vir and np.array_equal(g, g_vir)
        loop, with_virial = best_interleaved(
            [lambda: energy_gradient(x, dim, *terms, g),
             lambda: energy_gradient_virial(x, dim, *terms, g_vir, vir, True)], args.reps)
        n_terms = terms[0][0].shape[0] + terms[1][0].shape[0] + terms[2][0].shape[0]
        print(f"{name:<26} {n_terms:6d} {loop * 1e6:8.1f} {with_virial * 1e6:15.1f} "
              f"{with_virial / loop:6.2f} {'same' if same else 'DIFFER':>8}")


if __name__ == "__main__":
    main()
