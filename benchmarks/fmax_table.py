"""Run time against error: what a composite step's results need of the relaxation's fmax.

Issue 27, item 4. From one strained state (the cached starts of
``benchmarks/composite_step.py``), relax with asestiff's default settings to each fmax,
then measure the linear-response G (``ShearModulus(method='hessian')``, its convergence
flag: no negative curvature and the solve's residual), H_S/H and the energy, and compare
with the fmax = 1e-10 state. L-BFGS is deterministic, so the run to a larger fmax is a
prefix of the run to 1e-10 (the same iterates up to its stop): the table is the error of
stopping early, at the time it saves.

    python benchmarks/fmax_table.py --phi0 0.4 --seed 3 --eps0 -0.02
"""

import argparse
import os
import time

import numpy as np

import composite_step
from asestiff import QuasistaticPath
from asestiff.protocols.shear import ShearModulus

FMAX = (1e-4, 3e-5, 1e-5, 1e-6, 1e-7, 1e-8, 1e-10)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--L", type=int, default=15)
    p.add_argument("--phi0", type=float, default=0.4)
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--eps0", type=float, default=-0.02)
    p.add_argument("--d-eps", type=float, default=0.01)
    p.add_argument("--placement", default="auto")
    p.add_argument("--cache", default=os.path.join("results", "composite_step"))
    args = p.parse_args(argv)
    atoms, state = composite_step.start_state(args)
    rows = []
    for fmax in FMAX:
        a = atoms.copy()
        a.calc = atoms.calc.copy()
        path = QuasistaticPath(a)
        path.restore(state)
        start = time.perf_counter()
        res = path.relax(fmax, 10**6)
        seconds = time.perf_counter() - start
        shear = ShearModulus(path, method="hessian").run()
        out = path.evaluate()
        rows.append((fmax, res.fmax, seconds, res.nit, shear.G, shear.converged,
                     out["energy_stretch"] / out["energy"], out["energy"]))
    ref = rows[-1]
    print(f"3D L = {args.L}, phi0 = {args.phi0:g}, seed {args.seed}: eps {args.eps0:+.3f} -> "
          f"{state[2]:+.3f}\n")
    print("| fmax | reached | s | share of the 1e-10 time | iterations | G | G converged | "
          "|ΔG|/G | |ΔH_S/H| | ΔH/H |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for fmax, fm, sec, nit, G, ok, hs, e in rows:
        print(f"| {fmax:.0e} | {fm:.1e} | {sec:.2f} | {sec / ref[2]:.2f} | {nit} | {G:.6g} | "
              f"{ok} | {abs(G - ref[4]) / abs(ref[4]):.1e} | {abs(hs - ref[6]):.1e} | "
              f"{(e - ref[7]) / ref[7]:.1e} |", flush=True)


if __name__ == "__main__":
    main()
