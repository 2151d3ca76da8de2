"""The rope protocol's ε_c states: asestiff.LBFGS against FIRE 2.0 and L-BFGS restarts.

The first stressed state of a Fig. 2b sample (3D N = 1000, λ_c = 1) sits next to the
energy threshold and must be converged (fmax = 1e-9, the protocol's) for ε_c to be
certain; at φ0 ≤ 0.1 it is half of a sample (benchmarks/RESULTS_rope_sweep.md). This
relaxes it from the strained state (:func:`minimizers.critical_rope_case`) for several
seeds with

* asestiff.LBFGS at the protocol's memory (m = 5), in one run;
* the same, its memory cleared every ``--restart`` iterations;
* FIRE 2.0 in numba on the same kernels (benchmarks/fire.py), for each ``--dt0``;

and prints CPU seconds, iterations and the H/V reached (several minima meet fmax here, so
methods may end in different ones; all must be above the threshold 1e-11 for ε_c to
agree). Run:  python benchmarks/critical_states.py [--phi0 0.1] [--seeds 0 1 2 3] [--budget 120]
"""

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))

from minimizers import critical_rope_case, fresh  # noqa: E402

from asestiff import LBFGS  # noqa: E402

#: ε_c of (φ0, seed) in Fig. 2b's asestiff 0.6 rows (results/rope3d_fig2b_v06.db, seeds 0-4).
EPS_C = {(0.05, 0): -0.79, (0.05, 1): -0.79, (0.05, 2): -0.79, (0.05, 3): -0.79, (0.05, 4): -0.79,
         (0.1, 0): -0.58, (0.1, 1): -0.55, (0.1, 2): -0.54, (0.1, 3): -0.56, (0.1, 4): -0.55,
         (0.15, 0): -0.4, (0.15, 1): -0.36, (0.15, 2): -0.35, (0.15, 3): -0.37, (0.15, 4): -0.35,
         (0.2, 0): -0.22, (0.2, 1): -0.2, (0.2, 2): -0.19, (0.2, 3): -0.23, (0.2, 4): -0.2}
FMAX = 1e-9


def lbfgs(atoms, budget, restart=None):
    """asestiff.LBFGS (m = 5) to FMAX, in chunks of ``restart`` iterations (fresh memory)."""
    start = time.perf_counter()
    cpu, nit = time.process_time(), 0
    while True:
        opt = LBFGS(atoms, memory=5)
        opt.run(fmax=FMAX, steps=restart or 10**8,
                stop=lambda *_: "budget" if time.perf_counter() - start > budget else None)
        nit += opt.result.nit
        done = opt.result.converged and opt.result.message != "budget"
        if done or restart is None or time.perf_counter() - start > budget:
            break
    return dict(cpu=time.process_time() - cpu, nit=nit, energy=opt.result.energy, converged=done)


def fire(atoms, budget, dt0):
    from fire import fire_relax

    cpu = time.process_time()
    out = fire_relax(atoms, fmax=FMAX, steps=10**9, dt0=dt0, budget=budget)
    return dict(cpu=time.process_time() - cpu, nit=out["nit"], energy=out["energy"],
                converged=out["converged"])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--phi0", type=float, nargs="+", default=[0.1],
                        choices=sorted({phi0 for phi0, _ in EPS_C}))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3],
                        choices=sorted({seed for _, seed in EPS_C}))
    parser.add_argument("--restart", type=int, nargs="*", default=[10_000, 50_000])
    parser.add_argument("--dt0", type=float, nargs="*", default=[0.05, 0.1, 0.2])
    parser.add_argument("--budget", type=float, default=120.0,
                        help="wall seconds after which a run is stopped")
    args = parser.parse_args(argv)
    import platform

    from fire import fire_relax

    print(f"# machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"fmax = {FMAX:g}; CPU seconds, one run each")
    print("| φ0 | seed | ε_c | method | CPU s | ratio to L-BFGS | iterations | H/V | converged |")
    print("|---|---|---|---|---:|---:|---:|---:|---|")
    ratios = {}
    for phi0, seed in [(phi0, seed) for phi0 in args.phi0 for seed in args.seeds]:
        eps_c = EPS_C[phi0, seed]
        atoms = critical_rope_case(seed=seed, phi0=phi0, eps_c=eps_c)
        volume = abs(atoms.cell.volume)
        fire_relax(fresh(atoms), fmax=FMAX, steps=50)  # compile outside the timings
        LBFGS(fresh(atoms), memory=5).run(fmax=FMAX, steps=50)
        runs = [("asestiff.LBFGS m = 5", lbfgs(fresh(atoms), args.budget))]
        runs += [(f"L-BFGS restarted every {k}", lbfgs(fresh(atoms), args.budget, k))
                 for k in args.restart]
        runs += [(f"FIRE 2.0 dt0 = {dt0:g}", fire(fresh(atoms), args.budget, dt0))
                 for dt0 in args.dt0]
        ref = runs[0][1]["cpu"]
        for label, r in runs:
            ratios.setdefault(label, []).append(r["cpu"] / ref)
            print(f"| {phi0} | {seed} | {eps_c} | {label} | {r['cpu']:.1f} | {r['cpu'] / ref:.2f} | "
                  f"{r['nit']} | {r['energy'] / volume:.4e} | {'yes' if r['converged'] else 'no'} |",
                  flush=True)
    print("\nCPU time against asestiff.LBFGS m = 5, geometric mean over the states (range):")
    for label, values in ratios.items():
        print(f"  {label:32s} {np.exp(np.mean(np.log(values))):.2f} "
              f"({min(values):.2f}-{max(values):.2f}, {len(values)} states)")


if __name__ == "__main__":
    main()
