"""The ``asestiff`` command line: thin wrappers around the protocol classes.

Every output carries the version and the parameters, so that a result can be
regenerated.
"""

import argparse
import os
import sys

from . import __version__

__all__ = ["main", "build_parser"]


def _positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def _float(check, what):
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not check(value):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text}")
        return value
    return parse


_fraction = _float(lambda v: 0 < v < 1, "in (0, 1)")
_positive = _float(lambda v: v > 0, "> 0")
_step = _float(lambda v: -1 < v < 0, "in (-1, 0) (compression)")


def _protocol(args):
    """UniaxialCompression keyword arguments from the common flags.

    Every protocol parameter is passed explicitly, so a database row (and the
    task key a sweep resumes on) records it even if a default changes later.
    """
    return dict(d_eps=args.d_eps, fmax=args.fmax, refine=args.refine, decide=not args.no_decide,
                coarsen=args.coarsen, decide_safety=args.decide_safety,
                floppy_fraction=args.floppy_fraction, refine_search=args.refine_search)


def _add_protocol_flags(parser, d_eps=-0.01, refine=0, coarsen=4):
    parser.add_argument("--d-eps", type=_step, default=d_eps,
                        help=f"strain step, < 0 (default {d_eps})")
    parser.add_argument("--fmax", type=_positive, default=1e-9,
                        help="force tolerance of each relaxation (default 1e-9)")
    parser.add_argument("--refine", type=int, default=refine, choices=range(0, 65), metavar="K",
                        help=f"refine eps_c and eps_j with K sub-steps per step (default {refine}"
                             f"{': off' if not refine else ''})")
    parser.add_argument("--coarsen", type=_positive_int, default=coarsen, metavar="K",
                        help=f"steps of K * d-eps between eps_c and eps_j, the jamming step "
                             f"refined back to d-eps (default {coarsen})")
    parser.add_argument("--decide-safety", type=_float(lambda v: v >= 1, ">= 1"), default=1.0,
                        metavar="C", help="safety factor of the decided-state stop (default 1)")
    parser.add_argument("--floppy-fraction", type=_float(lambda v: 0 < v <= 1, "in (0, 1]"),
                        default=0.5, metavar="F",
                        help="end a relaxation once H/V <= F * threshold: the state is then "
                             "floppy (default 0.5)")
    parser.add_argument("--refine-search", choices=("bisect", "scan"), default="bisect",
                        help="find the first refined sub-step past a transition by bisection "
                             "(default) or by a scan from the step before")
    parser.add_argument("--no-decide", action="store_true",
                        help="relax every stressed state fully instead of stopping once its "
                             "classification is decided (slower; the reference)")


def _summary_table(rows_summary):
    lines = [f"{'dim':>3} {'phi0':>6} {'lambda_c':>8} {'n':>3} "
             f"{'eps_c mean':>10} {'sd':>7} {'eps_j mean':>10} {'sd':>7}"]
    for g in rows_summary:
        lines.append(f"{g['dim']:>3} {g['phi0']:6.3f} {g['lambda_c']:8.3f} {g['count']:>3} "
                     f"{g['eps_c_mean']:10.4f} {g['eps_c_sd']:7.4f} "
                     f"{g['eps_j_mean']:10.4f} {g['eps_j_sd']:7.4f}")
    return "\n".join(lines)


def _run_sweep(args, phi0, lambda_c, samples, db, protocol, workers, scheduler=None):
    from .protocols import PhaseDiagram

    sweep = PhaseDiagram(args.dim, args.n, phi0, lambda_c=lambda_c, samples=samples,
                         seed0=args.seed0, db=db, protocol=protocol, workers=workers,
                         scheduler=scheduler)
    print(f"asestiff {__version__}: {sweep!r}")
    sweep.run()
    print(f"{sweep.n_done} samples computed, {sweep.n_skipped} already in {db}, "
          f"{sweep.n_failed} failed, {sweep.seconds:.1f} s")
    print(_summary_table(sweep.summary()))
    return sweep


def _figures(db, outdir, prefix=""):
    from . import plot
    from .store import read_rows

    rows = read_rows(db)
    # One figure, one code version and one protocol: rows of older minor
    # versions (other algorithms) are left out, mixed protocols are named.
    def minor(row):
        return tuple(int(p) for p in str(row.get("version", "0.0")).split(".")[:2])
    if rows:
        newest = max(minor(r) for r in rows)
        old = [r for r in rows if minor(r) != newest]
        if old:
            print(f"note: {len(old)} rows of asestiff < {newest[0]}.{newest[1]} left out "
                  f"(plotting the {len(rows) - len(old)} rows of {newest[0]}.{newest[1]})")
            rows = [r for r in rows if minor(r) == newest]
        protocols = sorted({r.get("protocol", "{}") for r in rows})
        if len(protocols) > 1:
            print(f"note: the rows come from {len(protocols)} protocols, plotted together: "
                  + "; ".join(protocols))
    paths = plot.paper_figures(rows, outdir)
    for path in paths:
        print(f"wrote {path}")
    return paths


def _demo(args):
    """A 2D rope-model phase diagram at reduced size: database and figure (a few minutes)."""
    args.dim = 2
    args.seed0 = 0
    sweep = _run_sweep(args, args.phi0, [args.lambda_c], args.samples, args.db,
                       _protocol(args), args.workers)
    _figures(args.db, args.outdir)
    return 1 if sweep.n_failed else 0


def _rope(args):
    """Compress one rope-model sample; print eps_c and eps_j, write a db row / trajectory."""
    from .protocols.compression import run_sample

    protocol = _protocol(args)
    print(f"asestiff {__version__} rope: dim={args.dim} n={args.n} phi0={args.phi0} "
          f"lambda_c={args.lambda_c} seed={args.seed} {protocol}")
    result = run_sample(args.dim, args.n, args.phi0, args.lambda_c, args.seed,
                        trajectory=args.trajectory, logfile=sys.stdout, **protocol)
    kvp = result["key_value_pairs"]
    phi_j = {2: 0.84, 3: 0.64}[args.dim]

    def show(value):
        return "not reached" if value is None else f"{value:.4f}"
    print(f"eps_c = {show(kvp['eps_c'])}  (coarse {show(kvp['eps_c_coarse'])})")
    print(f"eps_j = {show(kvp['eps_j'])}  (coarse {show(kvp['eps_j_coarse'])}; "
          f"phi0/phi_j - 1 = {args.phi0 / phi_j - 1:.4f} with phi_j = {phi_j})")
    print(f"{'all relaxations converged' if kvp['converged'] else 'SOME RELAXATIONS DID NOT CONVERGE'}"
          f", {kvp['seconds']:.1f} s")
    if args.trajectory:
        print(f"trajectory: {args.trajectory} (view with: ase gui {args.trajectory})")
    if args.db:
        from . import store

        params = dict(dim=args.dim, n=args.n, phi0=args.phi0, lambda_c=args.lambda_c,
                      seed=args.seed, protocol=protocol)
        row = store.write_result(store.open_store(args.db), result, params)
        print(f"row {row} written to {args.db}")
    return 0 if kvp["converged"] else 1


def _phase_diagram(args):
    """Sweep phi0 (and lambda_c) over seeds into a results database (resumes)."""
    sweep = _run_sweep(args, args.phi0, args.lambda_c, args.samples, args.db, _protocol(args),
                       args.workers, args.scheduler)
    return 1 if sweep.n_failed else 0


def _plot(args):
    """Figures (phase diagrams, lambda_c diagrams, eps_c families) from a results database."""
    if not os.path.exists(args.db) and "://" not in args.db:
        raise ValueError(f"--db: no such database {args.db!r}")
    paths = _figures(args.db, args.outdir)
    if not paths:
        raise ValueError(f"--db: {args.db!r} holds no rows to plot")
    return 0


def build_parser():
    parser = argparse.ArgumentParser(
        prog="asestiff",
        description="Mechanics of stiff particles in fibrous networks (Shivers et al.): "
                    "rope-model samples, compression protocols, phase diagrams.")
    parser.add_argument("--version", action="version", version=f"asestiff {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    demo = sub.add_parser("demo", help="2D phase diagram at reduced size (db + PNG)",
                          description=_demo.__doc__)
    demo.add_argument("--n", type=_positive_int, default=200, help="disks per sample (default 200)")
    demo.add_argument("--phi0", type=_fraction, nargs="+", default=[0.5, 0.6, 0.7, 0.8],
                      help="initial area fractions (default 0.5 0.6 0.7 0.8)")
    demo.add_argument("--lambda-c", type=_positive, default=1.0, help="rope slack (default 1)")
    demo.add_argument("--samples", type=_positive_int, default=4, help="seeds per phi0 (default 4)")
    demo.add_argument("--workers", type=_positive_int, default=None,
                      help="processes (default: all CPUs)")
    demo.add_argument("--db", default="asestiff-demo.db", help="results database")
    demo.add_argument("--outdir", default="asestiff-demo-figures", help="folder for the PNGs")
    _add_protocol_flags(demo, d_eps=-0.02, refine=4, coarsen=2)
    demo.set_defaults(func=_demo)

    rope = sub.add_parser("rope", help="one sample: eps_c, eps_j, trajectory, db row",
                          description=_rope.__doc__)
    rope.add_argument("--dim", type=int, choices=(2, 3), required=True)
    rope.add_argument("--n", type=_positive_int, default=None,
                      help="particles (default 1000 in 3D, 900 in 2D)")
    rope.add_argument("--phi0", type=_fraction, required=True, help="initial volume fraction")
    rope.add_argument("--lambda-c", type=_positive, default=1.0, help="rope slack (default 1)")
    rope.add_argument("--seed", type=int, default=0)
    rope.add_argument("--db", default=None, help="also write the result to this database")
    rope.add_argument("--trajectory", default=None,
                      help="one frame per step: .traj (energy, stress) or .xyz/.extxyz "
                           "(also radii and per-particle rope tension)")
    _add_protocol_flags(rope)
    rope.set_defaults(func=_rope)

    pd = sub.add_parser("phase-diagram", help="sweep phi0 / lambda_c over seeds into a db",
                        description=_phase_diagram.__doc__)
    pd.add_argument("--dim", type=int, choices=(2, 3), required=True)
    pd.add_argument("--n", type=_positive_int, default=None,
                    help="particles (default 1000 in 3D, 900 in 2D)")
    pd.add_argument("--phi0", type=_fraction, nargs="+", required=True)
    pd.add_argument("--lambda-c", type=_positive, nargs="+", default=[1.0])
    pd.add_argument("--samples", type=_positive_int, required=True, help="seeds per point")
    pd.add_argument("--seed0", type=int, default=0, help="first seed (default 0)")
    pd.add_argument("--db", required=True, help="results database (file or ase.db URL)")
    pd.add_argument("--workers", type=_positive_int, default=None,
                    help="local processes (default: all CPUs)")
    pd.add_argument("--scheduler", default=None,
                    help="dask.distributed scheduler address (needs asestiff[dask])")
    _add_protocol_flags(pd)
    pd.set_defaults(func=_phase_diagram)

    pl = sub.add_parser("plot", help="figures from a results database",
                        description=_plot.__doc__)
    pl.add_argument("--db", required=True)
    pl.add_argument("--outdir", default="figures", help="folder for the PNGs (default figures)")
    pl.set_defaults(func=_plot)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    if getattr(args, "n", 0) is None:
        args.n = 1000 if args.dim == 3 else 900
    if getattr(args, "workers", None) and getattr(args, "scheduler", None):
        parser.error("--workers and --scheduler are exclusive")
    try:
        return args.func(args)
    except (ValueError, ImportError, RuntimeError) as err:
        print(f"asestiff: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("asestiff: interrupted (a rerun resumes where this stopped)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
