"""The factorised-Hessian stage on the compiled loop against the Python loop, and the block
stage's memory at the default handover (issues 27 and 28).

From the strained state of ``composite_step.py`` (3D L = 15, φ0 = 0.4, seed 3, ε −0.02 →
−0.03; its ``--cache``), side by side in one process:

* the exact-Hessian stage (``LBFGS(precon='exact')``, memory 10, shift 1e-4, age 50) to
  fmax 1e-10 on the compiled loop and on the Python loop (``_python_loop``, the reference
  implementation), from the block stage's 1e-6 (the default's tail) and from the warm-up's
  1e-4 (asestiff 0.8's stage);
* the block stage from the warm-up to 1e-6 with memory 20, 30 and 40, then the exact tail.

Prints iterations, evaluations per iteration, factorisations, the final energy (which
minimum) and the wall time.

    python benchmarks/composite_step.py --repeat 1 --settings "block-Jacobi stage"  # the cache
    python benchmarks/exact_stage.py --repeat 2
"""

import argparse
import os
import pickle
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from block_tuning import fresh  # noqa: E402


def warm(path):
    path.optimizer(memory=5).run(fmax=1e-4, steps=20000)


def block(path, memory=20, fmax=1e-6):
    opt = path.optimizer(precon="block", memory=memory, precon_max_age=50)
    opt.run(fmax=fmax, steps=50000)
    return opt.result


def exact(path, python):
    opt = path.optimizer(precon="exact", memory=10, precon_shift=1e-4, precon_max_age=50)
    opt._python_loop = python
    t = time.perf_counter()
    opt.run(fmax=1e-10, steps=50000)
    return opt.result, time.perf_counter() - t


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--state", default=os.path.join("results", "composite_step",
                                                   "L15_phi0.4_s3_eps-0.02_d0.01.pkl"))
    p.add_argument("--repeat", type=int, default=2)
    args = p.parse_args(argv)
    with open(args.state, "rb") as f:
        atoms, state = pickle.load(f)
    print("| exact stage from | loop | it | evaluations/it | factorisations | energy | s |")
    print("|---|---|---|---|---|---|---|")
    for _ in range(args.repeat):
        for start in ("block 1e-6", "warm-up 1e-4"):
            for python in (True, False):
                path = fresh(atoms, state)
                warm(path)
                if start.startswith("block"):
                    block(path)
                res, seconds = exact(path, python)
                print(f"| {start} | {'Python' if python else 'compiled'} | {res.nit} | "
                      f"{res.nfev / max(res.nit, 1):.2f} | {res.n_factorizations} | "
                      f"{res.energy:.12g} | {seconds:.3f} |", flush=True)
    print()
    print("| block memory | block it | evaluations/it | exact tail it | energy | block s | "
          "step s (warm-up excluded) |")
    print("|---|---|---|---|---|---|---|")
    for _ in range(args.repeat):
        for memory in (20, 30, 40):
            path = fresh(atoms, state)
            warm(path)
            t = time.perf_counter()
            rb = block(path, memory)
            tb = time.perf_counter() - t
            res, _ = exact(path, False)
            print(f"| {memory} | {rb.nit} | {rb.nfev / rb.nit:.2f} | {res.nit} | "
                  f"{res.energy:.12g} | {tb:.2f} | {time.perf_counter() - t:.2f} |",
                  flush=True)


if __name__ == "__main__":
    main()
