"""The ``asestiff`` command line: thin wrappers around the protocol classes.

Every output carries the version and the parameters, so that a result can be
regenerated.

Exit codes: 0 done; 1 the work ran but something failed (a sample, a database
write: the result is then kept in a fallback file, named in the message);
2 bad arguments or inputs, found before any work; 130 Ctrl-C; 143 SIGTERM
(both stop a sweep cleanly: a rerun resumes it).
"""

import argparse
import math
import os
import re
import sqlite3
import sys
import warnings

from . import __version__

__all__ = ["main", "build_parser"]

#: Largest relaxation force tolerance the CLI accepts. A force f left on a taut
#: rope leaves ~f²ℓ0/(2μ) of energy (μ = 1e-5): fmax = 1e-6 already leaves
#: H/V ~ 1e-8, far above the 1e-11 threshold that defines ε_c, so larger values
#: classify every state as stressed.
FMAX_LIMIT = 1e-6

#: Largest refinement and coarsening factors (sub-steps, multiples of d-eps).
_FACTOR_LIMIT = 64

#: Smallest sample: radius growth and Delaunay ropes need four particles.
_N_MIN = 4


# -- argument types -------------------------------------------------------------------

def _int_type(minimum, maximum=None, what=None):
    what = what or (f"an integer >= {minimum}" if maximum is None
                    else f"an integer in [{minimum}, {maximum}]")

    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
        if value < minimum or (maximum is not None and value > maximum):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text}")
        return value
    return parse


def _float(check, what):
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number {what}, got {text}")
        if not check(value):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text}")
        return value
    return parse


_positive_int = _int_type(1, what="a positive integer")
_particles = _int_type(_N_MIN)
_seed = _int_type(0, what="an integer >= 0")
_factor = _int_type(1, _FACTOR_LIMIT)
_fraction = _float(lambda v: 0 < v < 1, "in (0, 1)")
_positive = _float(lambda v: v > 0, "> 0")
_step = _float(lambda v: -1 < v < 0, "in (-1, 0) (compression)")
_fmax = _float(lambda v: 0 < v <= FMAX_LIMIT, f"in (0, {FMAX_LIMIT:g}]")


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows a flag's default, unless it has none worth showing (None, False, required)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("%(default)" in text or action.default is None or action.default is False
                or action.default is argparse.SUPPRESS or action.required
                or not action.option_strings):
            return text
        return text + " (default: %(default)s)"


# -- checks before any work ----------------------------------------------------------------

class _UsageError(ValueError):
    """Bad arguments found after parsing (exit 2 with the usage line)."""


def _check_phi0(args):
    """--phi0 within what radius growth reaches in this dimension (once, up front)."""
    from .build.rope_packing import PHI_MAX

    values = args.phi0 if isinstance(args.phi0, list) else [args.phi0]
    limit = PHI_MAX[args.dim]
    high = [v for v in values if v > limit]
    if high:
        raise _UsageError(f"argument --phi0: {', '.join(f'{v:g}' for v in high)} above "
                          f"{limit:g}, the largest phi0 that radius growth reaches in "
                          f"{args.dim}D")


def _check_output_file(flag, path, suffixes=None):
    """A file to be written after the work: its folder exists and is writable."""
    folder = os.path.dirname(os.path.abspath(path))
    if suffixes is not None and not path.endswith(suffixes):
        raise _UsageError(f"argument {flag}: {path!r} must end in {', '.join(suffixes)}")
    if os.path.isdir(path):
        raise _UsageError(f"argument {flag}: {path!r} is a directory")
    if not os.path.isdir(folder):
        raise _UsageError(f"argument {flag}: the directory {folder!r} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise _UsageError(f"argument {flag}: the directory {folder!r} is not writable")


def _check_outdir(path):
    """The figure folder: created now (with parents), so that the end of a sweep cannot fail."""
    if os.path.exists(path) and not os.path.isdir(path):
        raise _UsageError(f"argument --outdir: {path!r} exists and is not a directory")
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as exc:
        raise _UsageError(f"argument --outdir: cannot create {path!r}: {exc}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise _UsageError(f"argument --outdir: {path!r} is not writable")


def _check_db(path, write=True):
    from .store import StoreError, check_store

    try:
        return check_store(path, write=write)
    except StoreError as exc:
        raise _UsageError(f"argument --db: {exc}") from None


def _kernels_cold():
    """Whether the numba cache of the kernels looks empty (the first run compiles ~30 s).

    Cheap: looks for the cache index files of the kernels' compiled functions (none
    is compiled by looking); fewer than half present and newer than their source
    counts as cold. Any surprise in numba's layout counts as cold too (a needless
    note at worst).
    """
    import importlib
    import pkgutil

    from . import kernels

    present = total = 0
    try:
        for info in pkgutil.iter_modules(kernels.__path__):
            module = importlib.import_module(f"{kernels.__name__}.{info.name}")
            source = os.path.getmtime(module.__file__)
            for value in vars(module).values():
                cache = getattr(value, "_cache", None)
                if (getattr(value, "__module__", None) != module.__name__
                        or not hasattr(value, "py_func") or cache is None):
                    continue
                index = getattr(getattr(cache, "_cache_file", None), "_index_path", None)
                if index is None:
                    continue                      # caching off for this function
                total += 1
                if os.path.exists(index) and os.path.getmtime(index) >= source:
                    present += 1
    except (AttributeError, ImportError, OSError):
        return True
    return total > 0 and present < total / 2


def _note_compiling(args):
    if getattr(args, "scheduler", None) is None and _kernels_cold():
        print("compiling kernels (first run only, ~30 s)...", file=sys.stderr, flush=True)


# -- commands --------------------------------------------------------------------------------

def _protocol(args):
    """UniaxialCompression keyword arguments from the common flags.

    Every protocol parameter is passed explicitly, so a database row (and the
    task key a sweep resumes on) records it even if a default changes later.
    """
    return dict(d_eps=args.d_eps, fmax=args.fmax, refine=args.refine, decide=not args.no_decide,
                coarsen=args.coarsen, decide_safety=args.decide_safety,
                floppy_fraction=args.floppy_fraction, refine_search=args.refine_search)


def _add_protocol_flags(parser, d_eps=-0.01, refine=0, coarsen=4):
    parser.add_argument("--d-eps", type=_step, default=d_eps, metavar="X",
                        help="strain step, in (-1, 0)")
    parser.add_argument("--fmax", type=_fmax, default=1e-9, metavar="F",
                        help=f"force tolerance of each relaxation, in (0, {FMAX_LIMIT:g}]: "
                             "the energy threshold 1e-11 of eps_c needs <= 1e-9")
    parser.add_argument("--refine", type=_int_type(0, _FACTOR_LIMIT), default=refine,
                        metavar="K",
                        help=f"refine eps_c and eps_j with K sub-steps per step, 0 (off) to "
                             f"{_FACTOR_LIMIT}")
    parser.add_argument("--coarsen", type=_factor, default=coarsen, metavar="K",
                        help=f"steps of K * d-eps between eps_c and eps_j, the jamming step "
                             f"refined back to d-eps; 1 to {_FACTOR_LIMIT}")
    parser.add_argument("--decide-safety", type=_float(lambda v: v >= 1, ">= 1"), default=1.0,
                        metavar="C", help="safety factor of the decided-state stop, >= 1")
    parser.add_argument("--floppy-fraction", type=_float(lambda v: 0 < v <= 1, "in (0, 1]"),
                        default=0.5, metavar="F",
                        help="end a relaxation once H/V <= F * threshold: the state is then "
                             "floppy; in (0, 1]")
    parser.add_argument("--refine-search", choices=("bisect", "scan"), default="bisect",
                        help="find the first refined sub-step past a transition by bisection "
                             "or by a scan from the step before")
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


def _unsaved_message(n, db, fallback):
    return (f"{n} results could not be written to {db}; they are in {fallback} (merge them "
            f"with: ase db {fallback} --insert-into {db})")


def _run_sweep(args, phi0, lambda_c, samples, db, protocol, workers, scheduler=None):
    from .protocols import PhaseDiagram

    sweep = PhaseDiagram(args.dim, args.n, phi0, lambda_c=lambda_c, samples=samples,
                         seed0=args.seed0, db=db, protocol=protocol, workers=workers,
                         scheduler=scheduler)
    _check_db(db)
    print(f"asestiff {__version__}: {sweep!r}", flush=True)
    _note_compiling(args)
    sweep.run()
    print(f"{sweep.n_done} samples computed, {sweep.n_skipped} already in {db}, "
          f"{sweep.n_failed} failed, {sweep.seconds:.1f} s")
    if sweep.n_duplicates:
        print(f"{sweep.n_duplicates} samples were written meanwhile by another run on {db} "
              "(this run's copies discarded)")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        table = sweep.summary()
    for warning in caught:
        print(f"note: {warning.message}")
    print(_summary_table(table))
    if sweep.n_unsaved:
        print(f"asestiff {args.command}: error: "
              f"{_unsaved_message(sweep.n_unsaved, db, sweep.fallback)}", file=sys.stderr)
    return sweep


def _sweep_exit_code(sweep):
    return 1 if sweep.n_failed or sweep.n_unsaved else 0


def _figures(db, outdir, prefix=""):
    from . import plot
    from .store import PARAMETER_KEYS, read_rows, unique_rows

    rows = read_rows(db)
    # Rope-model rows only: rows of another model, or of another program, lack
    # the rope parameters (rows of asestiff <= 0.3 have no 'model' key).
    usable = [r for r in rows if r.get("model", "rope") == "rope" and "task" in r
              and all(isinstance(r.get(k), (int, float)) for k in PARAMETER_KEYS)]
    if len(usable) < len(rows):
        print(f"note: {len(rows) - len(usable)} rows are not asestiff rope-model results "
              "and are left out")
    rows, duplicates = unique_rows(usable)
    if duplicates:
        print(f"note: {duplicates} duplicate rows (a sample stored twice) counted once")

    # One figure, one code version and one protocol: rows of older minor
    # versions (other algorithms) are left out, mixed protocols are named.
    def minor(row):  # (major, minor); (0, 0) for a version asestiff did not write
        match = re.match(r"(\d+)\.(\d+)", str(row.get("version", "0.0")))
        return (int(match[1]), int(match[2])) if match else (0, 0)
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
    if not rows:
        return []
    paths = plot.paper_figures(rows, outdir)
    for path in paths:
        print(f"wrote {path}")
    return paths


def _demo(args):
    """A 2D rope-model phase diagram at reduced size: database and figure (a few minutes)."""
    args.dim = 2
    args.seed0 = 0
    _check_phi0(args)
    _check_outdir(args.outdir)
    sweep = _run_sweep(args, args.phi0, [args.lambda_c], args.samples, args.db,
                       _protocol(args), args.workers)
    _figures(args.db, args.outdir)
    return _sweep_exit_code(sweep)


def _rope(args):
    """Compress one rope-model sample; print eps_c and eps_j, write a db row / trajectory."""
    from .protocols.compression import run_sample

    _check_phi0(args)
    if args.trajectory:
        _check_output_file("--trajectory", args.trajectory, (".traj", ".xyz", ".extxyz"))
    db = _check_db(args.db) if args.db else None
    protocol = _protocol(args)
    print(f"asestiff {__version__} rope: dim={args.dim} n={args.n} phi0={args.phi0} "
          f"lambda_c={args.lambda_c} seed={args.seed} {protocol}", flush=True)
    _note_compiling(args)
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
    code = 0 if kvp["converged"] else 1
    if db is not None:
        from . import store

        params = dict(dim=args.dim, n=args.n, phi0=args.phi0, lambda_c=args.lambda_c,
                      seed=args.seed, protocol=protocol)
        try:
            row = store.write_result(db, result, params)
        except (OSError, sqlite3.Error) as exc:
            fallback = store.fallback_path(args.db)
            store.write_fallback(fallback, result, params)
            print(f"asestiff rope: error: cannot write to {args.db} ({type(exc).__name__}: "
                  f"{exc}); the result is in {fallback} (merge it with: ase db {fallback} "
                  f"--insert-into {args.db})", file=sys.stderr)
            return 1
        if row is None:
            print(f"this task is already stored in {args.db} (same parameters, protocol and "
                  f"asestiff {store.code_version()}); not written again")
        else:
            print(f"row {row} written to {args.db}")
    return code


def _phase_diagram(args):
    """Sweep phi0 (and lambda_c) over seeds into a results database (resumes)."""
    _check_phi0(args)
    sweep = _run_sweep(args, args.phi0, args.lambda_c, args.samples, args.db, _protocol(args),
                       args.workers, args.scheduler)
    return _sweep_exit_code(sweep)


def _plot(args):
    """Figures (phase diagrams, lambda_c diagrams, eps_c families) from a results database."""
    _check_db(args.db, write=False)
    _check_outdir(args.outdir)
    paths = _figures(args.db, args.outdir)
    if not paths:
        raise _UsageError(f"argument --db: {args.db!r} holds no asestiff rope-model rows "
                          "that make a figure")
    return 0


def build_parser():
    parser = argparse.ArgumentParser(
        prog="asestiff",
        description="Mechanics of stiff particles in fibrous networks (Shivers et al.): "
                    "rope-model samples, compression protocols, phase diagrams.")
    parser.add_argument("--version", action="version", version=f"asestiff {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def command(name, func, help):
        return sub.add_parser(name, help=help, description=func.__doc__,
                              formatter_class=_HelpFormatter)

    dim_help = "dimension: 2 (bidisperse disks) or 3 (spheres)"
    phi0_help = ("initial volume (3D) or area (2D) fraction, in (0, 0.62] in 3D and "
                 "(0, 0.82] in 2D (what radius growth reaches)")
    n_help = f"particles per sample, >= {_N_MIN} (default: 1000 in 3D, 900 in 2D)"
    lambda_help = "rope slack extension lambda_c, > 0"

    demo = command("demo", _demo, "2D phase diagram at reduced size (db + PNG)")
    demo.add_argument("--n", type=_particles, default=200, help=f"disks per sample, >= {_N_MIN}")
    demo.add_argument("--phi0", type=_fraction, nargs="+", default=[0.5, 0.6, 0.7, 0.8],
                      metavar="X", help="initial area fractions, in (0, 0.82]")
    demo.add_argument("--lambda-c", type=_positive, default=1.0, metavar="X", help=lambda_help)
    demo.add_argument("--samples", type=_positive_int, default=4, metavar="K",
                      help="seeds per phi0")
    demo.add_argument("--workers", type=_positive_int, default=None, metavar="W",
                      help="processes (default: all CPUs)")
    demo.add_argument("--db", default="asestiff-demo.db", metavar="FILE",
                      help="results database (resumed if it exists)")
    demo.add_argument("--outdir", default="asestiff-demo-figures", metavar="DIR",
                      help="folder for the PNGs (created)")
    _add_protocol_flags(demo, d_eps=-0.02, refine=4, coarsen=2)
    demo.set_defaults(func=_demo)

    rope = command("rope", _rope, "one sample: eps_c, eps_j, trajectory, db row")
    rope.add_argument("--dim", type=int, choices=(2, 3), required=True, help=dim_help)
    rope.add_argument("--n", type=_particles, default=None, metavar="N", help=n_help)
    rope.add_argument("--phi0", type=_fraction, required=True, metavar="X", help=phi0_help)
    rope.add_argument("--lambda-c", type=_positive, default=1.0, metavar="X", help=lambda_help)
    rope.add_argument("--seed", type=_seed, default=0, metavar="S",
                      help="random seed of the packing, >= 0")
    rope.add_argument("--db", default=None, metavar="FILE",
                      help="also write the result to this database (default: none)")
    rope.add_argument("--trajectory", default=None, metavar="FILE",
                      help="one frame per step: .traj (energy, stress) or .xyz/.extxyz "
                           "(also radii and per-particle rope tension) (default: none)")
    _add_protocol_flags(rope)
    rope.set_defaults(func=_rope)

    pd = command("phase-diagram", _phase_diagram, "sweep phi0 / lambda_c over seeds into a db")
    pd.add_argument("--dim", type=int, choices=(2, 3), required=True, help=dim_help)
    pd.add_argument("--n", type=_particles, default=None, metavar="N", help=n_help)
    pd.add_argument("--phi0", type=_fraction, nargs="+", required=True, metavar="X",
                    help=phi0_help.replace("fraction,", "fractions, each"))
    pd.add_argument("--lambda-c", type=_positive, nargs="+", default=[1.0], metavar="X",
                    help="rope slack extensions lambda_c, each > 0")
    pd.add_argument("--samples", type=_positive_int, required=True, metavar="K",
                    help="seeds per (phi0, lambda_c) point")
    pd.add_argument("--seed0", type=_seed, default=0, metavar="S", help="first seed, >= 0")
    pd.add_argument("--db", required=True, metavar="FILE",
                    help="results database (file or ase.db URL; resumed if it exists)")
    pd.add_argument("--workers", type=_positive_int, default=None, metavar="W",
                    help="local processes (default: all CPUs)")
    pd.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="dask.distributed scheduler address, e.g. tcp://host:8786 "
                         "(needs asestiff[dask]; default: local processes)")
    _add_protocol_flags(pd)
    pd.set_defaults(func=_phase_diagram)

    pl = command("plot", _plot, "figures from a results database")
    pl.add_argument("--db", required=True, metavar="FILE", help="results database to read")
    pl.add_argument("--outdir", default="figures", metavar="DIR",
                    help="folder for the PNGs (created)")
    pl.set_defaults(func=_plot)
    return parser


def main(argv=None):
    from .protocols.sweep import SweepTerminated, sigterm_as_interrupt

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    if getattr(args, "n", 0) is None:
        args.n = 1000 if args.dim == 3 else 900
    if getattr(args, "workers", None) and getattr(args, "scheduler", None):
        parser.error("--workers and --scheduler are exclusive")
    prog = f"asestiff {args.command}"
    try:
        with sigterm_as_interrupt():
            return args.func(args)
    except _UsageError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except (ValueError, ImportError, RuntimeError) as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except (OSError, sqlite3.Error) as err:
        # After the work started (inputs were checked before): say what failed, in
        # one line; sweeps keep finished results in their fallback file.
        print(f"{prog}: error: {type(err).__name__}: {err}", file=sys.stderr)
        return 1
    except SweepTerminated:
        print(f"{prog}: terminated by SIGTERM (a rerun resumes where this stopped)",
              file=sys.stderr)
        return SweepTerminated.exit_code
    except KeyboardInterrupt:
        print(f"{prog}: interrupted (a rerun resumes where this stopped)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
