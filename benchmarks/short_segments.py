"""The short-segment trap: merged near-surface nodes against the literal construction.

Cutting bonds at inclusion surfaces leaves outer parts of any length down to
~0 (stiffness μ/ℓ_0 up to ~1000 × a typical bond's). asestiff's builder merges
a node into the inclusion (as an anchor) when its cut part would be shorter
than ``min_segment`` (default 0.1 × the mean bond length); ``min_segment=0`` is
the literal construction. This script builds both from the same seed, follows
both through the same quasistatic compression (every state relaxed to
``--fmax`` through RigidBodyFilter, ``QuasistaticPath``'s default relaxation),
and prints per strain whether each converged, its iterations and time, H_S/H,
and the shear modulus G (linear response and the paper's ±0.01 secant).

    python benchmarks/short_segments.py --L 8 --phi0 0.4 --eps -0.01 -0.02 -0.05 -0.1
"""

import argparse
import time

from asestiff import QuasistaticPath, fiber_network
from asestiff.protocols.shear import ShearModulus


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--L", type=int, default=8)
    p.add_argument("--z", type=float, default=4.0)
    p.add_argument("--phi0", type=float, default=0.4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fmax", type=float, default=1e-10)
    p.add_argument("--max-iter", type=int, default=100_000)
    p.add_argument("--eps", type=float, nargs="+", default=[-0.01, -0.02, -0.05, -0.1])
    args = p.parse_args(argv)
    print(f"3D L = {args.L}, z = {args.z}, phi0 = {args.phi0}, seed {args.seed}, "
          f"fmax {args.fmax:g}\n")
    print(f"{'construction':14s} {'eps':>6s} {'conv':>5s} {'fmax':>9s} {'iter':>7s} {'s':>7s} "
          f"{'H_S/H':>6s} {'G (hessian)':>12s} {'G (fd 0.01)':>12s}")
    for name, extra in (("merged", {}), ("literal", {"min_segment": 0.0})):
        atoms = fiber_network(z=args.z, phi0=args.phi0, L=args.L, dim=3, seed=args.seed, **extra)
        info = atoms.info
        print(f"{name}: {info['n_cut_bonds']} cut bonds, {info.get('n_merged', 0)} merged nodes, "
              f"shortest segment {info['shortest_segment']:.2e}")
        path = QuasistaticPath(atoms)
        for eps in args.eps:
            path.strain(eps)
            start = time.perf_counter()
            res = path.relax(args.fmax, args.max_iter)
            seconds = time.perf_counter() - start
            out = path.evaluate()
            share = out["energy_stretch"] / out["energy"] if out["energy"] > 0 else 0.0
            g_h = g_fd = float("nan")
            if res.converged:
                g_h = ShearModulus(atoms, method="hessian").run().G
                g_fd = ShearModulus(atoms, method="finite-difference", dgamma=0.01,
                                    fmax=args.fmax).run().G
            print(f"{name:14s} {eps:6.2f} {str(res.converged):>5s} {res.fmax:9.2e} {res.nit:7d} "
                  f"{seconds:7.1f} {share:6.3f} {g_h:12.4e} {g_fd:12.4e}", flush=True)


if __name__ == "__main__":
    main()
