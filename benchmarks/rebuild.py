"""One Verlet-list rebuild against one evaluation, at a fixed state (issue 10: "a rebuild ≤ 10
evaluations").

For each case of ``benchmarks/minimizers.py`` the state is relaxed (the packings
and the rope-stretched state to fmax = 1e-10 with asestiff.LBFGS; the critical
rope state is taken as built), then, in CPU time (the machine may be shared), best
of 5 rounds:

* ``rebuild``: :meth:`VerletList.rebuild` at the calculator's skin (0.3), checks,
  image flags, contact pair search, offsets and rope selection included;
* ``evaluation``: one energy+gradient evaluation of the compiled loop on those
  lists (:func:`minimizers.evaluation_cpu`);
* their ratio, and the pair-search kernel by part (binning, the pair fill, the
  ordering sort) in µs.

Run:  python benchmarks/rebuild.py [--cases 3d-phi0.7 ...]
"""

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))

from asestiff import LBFGS  # noqa: E402
from asestiff.kernels import neighbors  # noqa: E402
from minimizers import CASES, FMAX, evaluation_cpu  # noqa: E402


def best_cpu(call, reps, rounds=5):
    """Smallest mean CPU seconds of ``call()`` over ``rounds`` rounds of ``reps`` calls."""
    call()
    best = np.inf
    for _ in range(rounds):
        t = time.process_time()
        for _ in range(reps):
            call()
        best = min(best, (time.process_time() - t) / reps)
    return best


def pair_search_parts(atoms, skin, reps):
    """CPU µs of the contact search's binning, fill and ordering at ``atoms``."""
    calc = atoms.calc
    dim = calc.check_atoms(atoms)
    x = np.ascontiguousarray(atoms.positions[:, :dim])
    geometry = calc.geometry(atoms.cell.array, dim)
    reduced = geometry.reduced[0]
    radii = np.ascontiguousarray(calc.radii, dtype=float)
    nb, reach, table_bin, table_shift = geometry.layout(2.0 * radii.max() + skin, len(x))
    order, count, _, w, img = neighbors._bin_particles(x, reduced, nb)
    cap = 8 * len(x) + 16
    buffers = (np.empty(cap, np.int64), np.empty(cap, np.int64), np.empty(cap, np.int64),
               np.empty((cap, dim), np.int64))

    def fill():
        return neighbors._fill_pairs(w, img, order, count, table_bin, table_shift, reduced,
                                     radii, skin, nb[-1], 2 * reach[-1] + 1, *buffers)

    npairs = fill()
    if npairs > cap:
        return None
    return dict(bin=best_cpu(lambda: neighbors._bin_particles(x, reduced, nb), reps) * 1e6,
                fill=best_cpu(fill, reps) * 1e6,
                order=best_cpu(lambda: neighbors._order_pairs(*buffers, npairs, len(x)),
                               reps) * 1e6,
                pairs=npairs)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    parser.add_argument("--reps", type=int, default=300)
    args = parser.parse_args(argv)
    print(f"# machine: {os.uname().machine}, {os.cpu_count()} cores; CPU time, best of 5 rounds")
    print(f"{'case':<26} {'N':>5} {'pairs':>6} {'ropes':>6} {'rebuild ms':>10} {'eval us':>8} "
          f"{'ratio':>6} {'bin us':>7} {'fill us':>8} {'order us':>8}")
    for name in args.cases:
        atoms = CASES[name]()
        if not name.endswith("eps_c"):
            LBFGS(atoms).run(fmax=FMAX, steps=100_000)
        calc = atoms.calc
        dim = calc.check_atoms(atoms)
        x = np.ascontiguousarray(atoms.positions[:, :dim]).copy()
        cell = atoms.cell.array.copy()
        verlet = calc.verlet
        rebuild = best_cpu(lambda: verlet.rebuild(x, cell), args.reps)
        evaluation = min(evaluation_cpu(atoms) for _ in range(3))
        pairs = len(verlet.terms.by_name["energy_repulsion"][0])
        ropes = len(verlet.terms.by_name["energy_rope"][0])
        parts = pair_search_parts(atoms, verlet.skin, args.reps) or {}
        print(f"{name:<26} {len(atoms):5d} {pairs:6d} {ropes:6d} {rebuild * 1e3:10.3f} "
              f"{evaluation * 1e6:8.1f} {rebuild / evaluation:6.1f} "
              f"{parts.get('bin', np.nan):7.1f} {parts.get('fill', np.nan):8.1f} "
              f"{parts.get('order', np.nan):8.1f}")


if __name__ == "__main__":
    main()
