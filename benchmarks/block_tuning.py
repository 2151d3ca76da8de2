"""The block-Jacobi stage's parameters, one at a time, on issue 27's step (issue 27, item 1).

From the strained state of ``composite_step.py`` (3D L = 15, φ0 = 0.4, seed 3, ε −0.02 →
−0.03; its ``--cache``), each run: the plain compiled warm-up to ``warm``, then
``LBFGS(precon='block')`` with the given memory, refresh age and eigenvalue floor to
fmax 1e-10 (no exact-Hessian tail), one process, one after the other. Then the handover:
the block stage to 1e-6 or 1e-7 and the exact-Hessian stage after it, which is what
``QuasistaticPath(precon='block')`` does. Prints iterations, evaluations per iteration,
refreshes, the final energy (which minimum) and the wall time.

    python benchmarks/composite_step.py --repeat 1 --settings "block-Jacobi stage"  # the cache
    python benchmarks/block_tuning.py
"""

import argparse
import glob
import os
import pickle
import time

from asestiff import QuasistaticPath


def fresh(atoms, state):
    a = atoms.copy()
    a.calc = atoms.calc.copy()
    p = QuasistaticPath(a, precon="block")
    p.restore(state)
    return p


def tuned(atoms, state, memory=20, age=50, floor=0.1, warm=1e-4):
    p = fresh(atoms, state)
    t = time.perf_counter()
    o = p.optimizer(memory=5)
    o.run(fmax=warm, steps=20000)
    nwarm = o.result.nit
    o = p.optimizer(precon="block", memory=memory, precon_max_age=age, precon_floor=floor)
    calls = []
    build = o.block_inverse
    o.block_inverse = lambda x: calls.append(1) or build(x)
    o.run(fmax=1e-10, steps=50000)
    r = o.result
    print(f"| {memory} | {age} | {floor:g} | {warm:g} | {nwarm} | {r.nit} | "
          f"{r.nfev / max(r.nit, 1):.2f} | {len(calls)} | {r.energy:.12g} | "
          f"{time.perf_counter() - t:.2f} |", flush=True)


def handover(atoms, state, block_fmax):
    p = fresh(atoms, state)
    t = time.perf_counter()
    o = p.optimizer(memory=5)
    o.run(fmax=1e-4, steps=20000)
    o = p.optimizer(precon="block", memory=20, precon_max_age=50)
    o.run(fmax=block_fmax, steps=50000)
    nblock, tblock = o.result.nit, time.perf_counter() - t
    o = p.optimizer(precon="exact", memory=10, precon_shift=1e-4, precon_max_age=50)
    o.run(fmax=1e-10, steps=50000)
    r = o.result
    print(f"| {block_fmax:g} | {nblock} | {r.nit} ({r.nfev / max(r.nit, 1):.2f}) | "
          f"{r.n_factorizations} | {r.energy:.12g} | {tblock:.2f} | "
          f"{time.perf_counter() - t:.2f} |", flush=True)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--state", default=os.path.join("results", "composite_step",
                                                   "L15_phi0.4_s3_eps-0.02_d0.01.pkl"))
    args = p.parse_args(argv)
    if not os.path.exists(args.state):
        raise SystemExit(f"--state {args.state} not found (run composite_step.py first); "
                         f"cached: {glob.glob('results/composite_step/*.pkl')}")
    with open(args.state, "rb") as f:
        atoms, state = pickle.load(f)
    print("| memory | age | floor | warm-up fmax | warm-up it | block it | evaluations/it | "
          "refreshes | energy | s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for kw in [dict(), dict(floor=0.3), dict(floor=0.03), dict(age=20), dict(age=100),
               dict(age=200), dict(memory=10), dict(memory=40), dict(warm=3e-4),
               dict(warm=1e-3)]:
        tuned(atoms, state, **kw)
    print("\n| block stage to | block it | exact tail it (evaluations/it) | factorisations | "
          "energy | s to the handover | s in all |")
    print("|---|---|---|---|---|---|---|")
    for f in (1e-5, 1e-6, 1e-7):
        handover(atoms, state, f)


if __name__ == "__main__":
    main()
