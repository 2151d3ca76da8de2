"""One composite strain step, relaxed to fmax = 1e-10 by each relaxation setting, side by side.

Issue 27's benchmark: 3D L = 15, z = 4, κ = 1e-4 composites (default φ0 = 0.4, seed 3, the step
ε −0.02 → −0.03), every setting started from the same strained state (saved once in
``--cache``), in one process, one after the other, ``--repeat`` times in turn, so that the
ratios are taken on the same machine under the same load. Prints, per setting, iterations
of the warm-up and of the preconditioned stage, evaluations per preconditioned iteration,
factorisations, the final energy (which minimum it reached) and the median wall time.

    python benchmarks/composite_step.py                       # the issue's step
    python benchmarks/composite_step.py --phi0 0.3 --eps0 -0.10 --seed 1
    python benchmarks/composite_step.py --phi0 0 --eps0 0.10 --seed 0    # extension
"""

import argparse
import os
import pickle
import statistics
import time

from asestiff import QuasistaticPath, fiber_network

#: The relaxation settings compared (QuasistaticPath options), each spelled out in full
#: so that a change of defaults does not change what a row means; 'asestiff 0.7' is 0.7's
#: default, 'asestiff 0.8' 0.8's (with pymetis installed).
SETTINGS = {
    "asestiff 0.7": dict(precon="exact", precon_order="mmd", precon_dtype="float64"),
    "asestiff 0.8": dict(precon="exact", precon_order="metis", precon_dtype="float32"),
    "metis order": dict(precon="exact", precon_order="metis", precon_dtype="float64"),
    "0.8, warm-up 3e-5": dict(precon="exact", precon_order="metis", precon_dtype="float32", warmup_fmax=3e-5),
    "0.8, warm-up 1e-5": dict(precon="exact", precon_order="metis", precon_dtype="float32", warmup_fmax=1e-5),
    "0.8, warm-up 1e-6": dict(precon="exact", precon_order="metis", precon_dtype="float32", warmup_fmax=1e-6,
                              warmup=200_000),
    "compiled only": dict(precon="exact", precon_order="metis", precon_dtype="float32", warmup_fmax=1e-10,
                          warmup=1_000_000),
    "compiled only, memory 20": dict(precon="exact", precon_order="metis", precon_dtype="float32",
                                     warmup_fmax=1e-10, warmup=1_000_000, memory=20),
    "block-Jacobi stage": dict(precon_order="metis", precon_dtype="float32", precon="block",
                               block_memory=20),
    "block stage, memory 40": dict(precon_order="metis", precon_dtype="float32",
                                   precon="block", block_memory=40),
    "float32 precon": dict(precon="exact", precon_order="mmd", precon_dtype="float32"),
    "float32, warm-up 3e-5": dict(precon="exact", precon_order="mmd", precon_dtype="float32", warmup_fmax=3e-5),
    "float32, age 100": dict(precon="exact", precon_order="mmd", precon_dtype="float32", precon_max_age=100),
}


def start_state(args):
    """The relaxed state at eps0 (relaxed in steps of d_eps from 0), strained to eps0 ± d_eps."""
    name = (f"L{args.L}_phi{args.phi0:g}_s{args.seed}_eps{args.eps0:g}_d{args.d_eps:g}"
            f"{'_eq' if args.placement == 'equilibrated' else ''}.pkl")
    path_name = os.path.join(args.cache, name)
    if os.path.exists(path_name):
        with open(path_name, "rb") as f:
            return pickle.load(f)
    atoms = fiber_network(z=4.0, phi0=args.phi0, L=args.L, dim=3, seed=args.seed,
                          placement=args.placement)
    path = QuasistaticPath(atoms)
    sign = -1.0 if args.eps0 < 0 else 1.0
    n = round(abs(args.eps0) / args.d_eps)
    for k in range(1, n + 1):
        path.strain(sign * k * args.d_eps)
        res = path.relax(1e-10, 10**6)
        print(f"  start: eps = {path.eps:+.3f} relaxed ({res.nit} iterations, "
              f"{res.seconds:.1f} s, converged={res.converged})", flush=True)
    path.strain(sign * (n + 1) * args.d_eps)
    out = (atoms, path.save())
    os.makedirs(args.cache, exist_ok=True)
    with open(path_name, "wb") as f:
        pickle.dump(out, f)
    return out


def relax_once(atoms, state, options):
    a = atoms.copy()
    a.calc = atoms.calc.copy()
    path = QuasistaticPath(a, **options)
    path.restore(state)
    start = time.perf_counter()
    res = path.relax(1e-10, 10**6)
    return res, time.perf_counter() - start


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--L", type=int, default=15)
    p.add_argument("--phi0", type=float, default=0.4)
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--eps0", type=float, default=-0.02, help="relaxed strain of the start")
    p.add_argument("--d-eps", type=float, default=0.01)
    p.add_argument("--placement", default="auto")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--settings", nargs="*", default=["asestiff 0.7", "asestiff 0.8",
                                                     "0.8, warm-up 3e-5"],
                   help=f"of {list(SETTINGS)}")
    p.add_argument("--cache", default=os.path.join("results", "composite_step"))
    args = p.parse_args(argv)
    atoms, state = start_state(args)
    print(f"3D L = {args.L}, phi0 = {args.phi0:g}, seed {args.seed}, {len(atoms)} atoms: "
          f"eps {args.eps0:+.3f} -> {state[2]:+.3f}, fmax 1e-10")
    times = {name: [] for name in args.settings}
    records = {}
    for _ in range(args.repeat):
        for name in args.settings:
            res, sec = relax_once(atoms, state, SETTINGS[name])
            times[name].append(sec)
            records[name] = res
    base = statistics.median(times[args.settings[0]])
    print(f"\n| setting | iterations | block-Jacobi (evaluations/it) | exact-Hessian "
          f"(evaluations/it) | factorisations | energy | converged | "
          f"s (median of {args.repeat}) | speed-up |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in args.settings:
        res, sec = records[name], statistics.median(times[name])
        print(f"| {name} | {res.nit} | {res.block_nit} ({res.block_nfev / max(res.block_nit, 1):.2f}) | "
              f"{res.precon_nit} ({res.precon_nfev / max(res.precon_nit, 1):.2f}) | "
              f"{res.n_factorizations} | "
              f"{res.energy:.12g} | {res.converged} | {sec:.2f} | {base / sec:.2f}× |")


if __name__ == "__main__":
    main()
