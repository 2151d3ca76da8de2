"""The ``asestiff`` command line."""

import argparse
import sys

import numpy as np

from . import __version__

__all__ = ["main"]


def _positive_int(text):
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def _fraction(text):
    value = float(text)
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"must lie in (0, 1), got {text}")
    return value


def _demo(args):
    """Relax a random packing, tie it with Delaunay ropes, compress it step by step."""
    from .build import delaunay_ropes, random_packing
    from .calculators import RopeCalculator
    from .cell import apply_strain, cell_volume
    from .optimize import LBFGS

    dim, n = args.dim, args.n
    atoms = random_packing(dim, n, args.phi0, seed=args.seed)
    radii = atoms.arrays["radii"]
    no_ropes = np.zeros((0, 2), np.int64)
    atoms.calc = RopeCalculator(radii, no_ropes, np.zeros(0))
    opt = LBFGS(atoms)
    opt.run(fmax=1e-10, steps=100_000)
    print(f"asestiff {__version__} demo: {dim}D, N = {n}, phi0 = {args.phi0}, seed = {args.seed}")
    print(f"packing relaxed: E/N = {opt.result.energy / n:.3e} "
          f"({opt.result.nit} iterations, {opt.result.message})")
    ropes, shifts, rest = delaunay_ropes(atoms.positions, atoms.cell.array, dim)
    atoms.calc = RopeCalculator(radii, ropes, rest, shifts, mu=1e-5, mu_p=1.0,
                                lambda_c=args.lambda_c)
    print(f"{len(ropes)} Delaunay ropes (mean degree {2 * len(ropes) / n:.2f}), "
          f"lambda_c = {args.lambda_c}")
    print(f"{'eps':>7} {'H/V':>11} {'H_rope/H':>9} {'H_rep/H':>9} {'iter':>6} {'conv':>5}")
    for step in range(1, args.steps + 1):
        eps = step * args.d_eps
        apply_strain(atoms, eps)
        opt = LBFGS(atoms)
        opt.run(fmax=1e-10, steps=args.max_iter)
        energy = atoms.get_potential_energy()
        e_rope = atoms.calc.get_property("energy_rope", atoms)
        e_rep = atoms.calc.get_property("energy_repulsion", atoms)
        volume = cell_volume(atoms.cell.array, dim)
        share = (lambda part: part / energy if energy > 0 else 0.0)
        print(f"{eps:7.3f} {energy / volume:11.3e} {share(e_rope):9.3f} {share(e_rep):9.3f} "
              f"{opt.result.nit:6d} {str(opt.result.converged):>5}")
    return 0


def build_parser():
    parser = argparse.ArgumentParser(
        prog="asestiff",
        description="Mechanics of stiff particles in fibrous networks (Shivers et al.).")
    parser.add_argument("--version", action="version", version=f"asestiff {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    demo = sub.add_parser("demo", help="small end-to-end rope-model run",
                          description=_demo.__doc__)
    demo.add_argument("--dim", type=int, choices=(2, 3), default=2)
    demo.add_argument("--n", type=_positive_int, default=100, help="particles (default 100)")
    demo.add_argument("--phi0", type=_fraction, default=0.6,
                      help="initial volume/area fraction (default 0.6)")
    demo.add_argument("--lambda-c", type=float, default=1.0, help="rope slack extension")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--d-eps", type=float, default=-0.03, help="strain step (default -0.03)")
    demo.add_argument("--steps", type=_positive_int, default=10, help="strain steps (default 10)")
    demo.add_argument("--max-iter", type=_positive_int, default=100_000,
                      help="L-BFGS iterations per strain step before giving up (default 100000); "
                           "a step that did not reach fmax = 1e-10 shows conv = False")
    demo.set_defaults(func=_demo)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    if getattr(args, "d_eps", -1.0) >= 0 or getattr(args, "d_eps", -1.0) * getattr(args, "steps", 1) <= -1:
        parser.error("--d-eps must be negative and --d-eps * --steps > -1")
    if getattr(args, "lambda_c", 1.0) <= 0:
        parser.error("--lambda-c must be > 0")
    try:
        return args.func(args)
    except ValueError as err:
        print(f"asestiff: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
