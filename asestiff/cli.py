"""The ``asestiff`` command line: thin wrappers around the protocol classes.

Every output carries the version and the parameters, so that a result can be
regenerated.

Exit codes: 0 done; 1 the work ran but something failed (a sample, a database
write: the result is then kept in a fallback file, named in the message);
2 bad arguments or inputs, found before any work; 130 Ctrl-C; 143 SIGTERM
(both stop a sweep cleanly: a rerun resumes it); 141 the output pipe closed
(``asestiff summary ... | head``: stops quietly, as a sweep stopped by Ctrl-C).
"""

import argparse
import math
import os
import sqlite3
import sys
import time

from . import __version__, store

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

#: The largest phi0 of each dimension that radius growth reaches
#: (:data:`asestiff.structures.rope_packing.PHI_MAX`; a test checks that they agree), and
#: of the composite's inclusions (:data:`asestiff.structures.inclusions.PHI_MAX`; 2D: the
#: CLI takes them below it). Written here so that the help and the messages quote them
#: without importing the builders (and numba) to parse arguments.
_ROPE_PHI_MAX = {3: 0.62, 2: 0.82}
_INCLUSION_PHI_MAX = {3: 0.5, 2: 0.7}
#: The ranges that --phi0 help texts and messages quote.
_ROPE_PHI_RANGE = (f"in (0, {_ROPE_PHI_MAX[3]:g}] in 3D and (0, {_ROPE_PHI_MAX[2]:g}] in "
                   "2D (what radius growth reaches)")
_INCLUSION_PHI_RANGE = (f"in [0, {_INCLUSION_PHI_MAX[3]:g}] in 3D and "
                        f"[0, {_INCLUSION_PHI_MAX[2]:g}) in 2D")
# Parsed up to (0, 1) (then checked per dimension by _check_phi0, which knows --dim),
# but the message quotes the ranges of the help.
_packing_fraction = _float(lambda v: 0 < v < 1, _ROPE_PHI_RANGE)
_packing_fraction_2d = _float(lambda v: 0 < v < 1, f"in (0, {_ROPE_PHI_MAX[2]:g}] (2D: "
                                                   "what radius growth reaches)")
_positive = _float(lambda v: v > 0, "> 0")
_step = _float(lambda v: -1 < v < 0, "in (-1, 0) (compression)")
_fmax = _float(lambda v: 0 < v <= FMAX_LIMIT, f"in (0, {FMAX_LIMIT:g}]")
_inclusion_fraction = _float(lambda v: 0 <= v < _INCLUSION_PHI_MAX[2], _INCLUSION_PHI_RANGE)
_magnitude = _float(lambda v: 0 < v < 1, "in (0, 1) (a magnitude)")
_compression = _float(lambda v: -1 < v < 0, "in (-1, 0)")
_unit_fraction = _float(lambda v: 0 < v <= 1, "in (0, 1]")
_connectivity = _float(lambda v: v > 2, "> 2")

#: Smallest composite box side: an inclusion of radius 2 must not meet its own image.
_L_MIN = 5

#: Defaults of the rheology protocol flags that a task's protocol dict (its key)
#: records only when changed: those of :class:`asestiff.Rheology` (a test checks that
#: they agree), so that a sweep written with them from Python resumes from the CLI.
RHEOLOGY_DEFAULTS = dict(dgamma=0.01, fmax=1e-10, steps=100_000, jam_fraction=0.5)

#: The network connectivity ``rheology`` takes without --z, per dimension: the paper's
#: networks (3D z = 4, Fig. 4; 2D z = 3, Fig. S10). A 3D task's key is that of --z 4.
RHEOLOGY_Z = {3: 4.0, 2: 3.0}


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows a flag's default, unless it has none worth showing (None, False, required)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("%(default)" in text or action.default is None or action.default is False
                or action.default is argparse.SUPPRESS or action.required
                or not action.option_strings):
            return text
        if isinstance(action.default, (list, tuple)):      # as typed: X Y, not [X, Y]
            shown = " ".join(str(v) for v in action.default).replace("%", "%%")
            return text + f" (default: {shown})"
        return text + " (default: %(default)s)"


# -- checks before any work ----------------------------------------------------------------

class _UsageError(ValueError):
    """Bad arguments found after parsing (exit 2 with the usage line)."""


def _check_phi0(args):
    """--phi0 within what radius growth reaches in this dimension (once, up front)."""
    from .structures.rope_packing import PHI_MAX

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


def _check_db(path, write=True, flag="--db"):
    from .store import StoreError, check_store

    try:
        return check_store(path, write=write)
    except StoreError as exc:
        raise _UsageError(f"argument {flag}: {exc}") from None


def _check_composite(args):
    """--phi0 and --z within what the composite builder makes in this dimension."""
    from .structures.inclusions import PHI_MAX
    from .structures.network import Z0_TARGET

    high = [v for v in args.phi0 if v > PHI_MAX[args.dim]]
    if high:
        raise _UsageError(f"argument --phi0: {', '.join(f'{v:g}' for v in high)} above "
                          f"{PHI_MAX[args.dim]:g}, the largest inclusion fraction of the "
                          f"{args.dim}D composite")
    z0 = Z0_TARGET[args.dim]
    high = [v for v in args.z if v >= z0]
    if high:
        raise _UsageError(f"argument --z: {', '.join(f'{v:g}' for v in high)} not below "
                          f"z0 = {z0:g}, the connectivity of the undiluted {args.dim}D "
                          "packing-derived network")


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


#: Seconds between two lines of compilation progress (:func:`log_compilation`).
COMPILE_LOG_INTERVAL = 5.0

_compile_log = None


def log_compilation(interval=COMPILE_LOG_INTERVAL, file=None):
    """Report numba's compilations on stderr (or ``file``) while they run.

    A listener of numba's ``numba:compile`` events (real compilations only, not cache
    loads): a line at the first compilation and then at most one per ``interval``
    seconds, ``compiling kernels: K compiled in T s, now NAME``. Registered in this
    process, so forked pool workers inherit it (their lines name their process).
    Returns the listener (``numba.core.event.unregister('numba:compile', it)`` ends it).
    """
    from numba.core import event

    main_pid = os.getpid()

    class CompileLog(event.Listener):
        def __init__(self):
            self.count, self.start, self.last = 0, None, -math.inf

        def _line(self, text):
            now = time.perf_counter()
            if now - self.last < interval:
                return
            self.last = now
            where = "" if os.getpid() == main_pid else f"[process {os.getpid()}] "
            print(f"{where}compiling kernels: {self.count} compiled in "
                  f"{now - self.start:.0f} s, {text}",
                  file=sys.stderr if file is None else file, flush=True)

        def on_start(self, ev):
            if self.start is None:
                self.start = time.perf_counter()
            func = getattr(ev.data.get("dispatcher"), "py_func", None)
            name = getattr(func, "__qualname__", "?")
            module = getattr(func, "__module__", "?")
            self._line(f"now {name} ({module})")

        def on_end(self, ev):
            self.count += 1

    listener = CompileLog()
    event.register("numba:compile", listener)
    return listener


def _note_compiling(args):
    global _compile_log
    if getattr(args, "scheduler", None) is None and _kernels_cold():
        print("compiling kernels (first run only, ~30 s)...", file=sys.stderr, flush=True)
        if _compile_log is None:
            _compile_log = log_compilation()


# -- the rope model --------------------------------------------------------------------------

def _protocol(args):
    """UniaxialCompression keyword arguments from the common flags.

    Every protocol parameter is passed explicitly, so a database row (and the
    task key a sweep resumes on) records it even if a default changes later.
    """
    protocol = dict(d_eps=args.d_eps, fmax=args.fmax, refine=args.refine,
                    decide=not args.no_decide, coarsen=args.coarsen,
                    decide_safety=args.decide_safety, floppy_fraction=args.floppy_fraction,
                    refine_search=args.refine_search, certain=not args.uncertain,
                    settle_iter=args.settle_iter, bracket=not args.no_bracket)
    return protocol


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
    parser.add_argument("--uncertain", action="store_true",
                        help="do not relax the states that decide eps_c and eps_j on past "
                             "max_iter or the decided-state estimate (asestiff 0.3; each row "
                             "still says whether its transitions are certain)")
    parser.add_argument("--no-bracket", action="store_true",
                        help="make the state before the jamming step certain before the "
                             "refinement, not only when it is the lower end of its bracket "
                             "(asestiff 0.4-0.5; 1.5x slower in 3D)")
    parser.add_argument("--settle-iter", type=_int_type(200_000, 10**9), default=5_000_000,
                        metavar="K",
                        help="iterations, in all, a state deciding a transition may take")
    parser.add_argument("--no-decide", action="store_true",
                        help="relax every stressed state fully instead of stopping once its "
                             "classification is decided (slower; the reference)")


def _unsaved_message(n, db, fallback):
    return (f"{n} results could not be written to {db}; they are in {fallback} (merge them "
            f"with: ase db {fallback} --insert-into {db})")


def _report_counts(sweep, db, what="samples"):
    print(f"{sweep.n_done} {what} computed, {sweep.n_skipped} already in {db}, "
          f"{sweep.n_failed} failed, {sweep.seconds:.1f} s")
    if sweep.n_duplicates:
        print(f"{sweep.n_duplicates} {what} were written meanwhile by another run on {db} "
              "(this run's copies discarded)")


def _report_unsaved(args, sweep, db):
    if sweep.n_unsaved:
        print(f"asestiff {args.command}: error: "
              f"{_unsaved_message(sweep.n_unsaved, db, sweep.fallback)}", file=sys.stderr)


def _run_sweep(args, phi0, lambda_c, samples, db, protocol, workers, scheduler=None):
    from .protocols import PhaseDiagram
    from .store import unique_rows

    sweep = PhaseDiagram(args.dim, args.n, phi0, lambda_c=lambda_c, samples=samples,
                         seed0=args.seed0, db=db, protocol=protocol, workers=workers,
                         scheduler=scheduler, keep_atoms=not getattr(args, "no_atoms", False))
    _check_db(db)
    print(f"asestiff {__version__}: {sweep!r}", flush=True)
    _note_compiling(args)
    sweep.run()
    _report_counts(sweep, db)
    # The table of `asestiff summary`, for this sweep's rows.
    rows, duplicates = unique_rows(sweep.rows())
    if duplicates:
        print(f"note: summary: {duplicates} duplicate rows (a task stored more than once) "
              "left out; each task counts once")
    lines = _rope_summary_lines(rows)
    print("\n".join(lines[1:] + (["", TIME_NOTE] if lines else [])))
    _report_unsaved(args, sweep, db)
    return sweep


def _sweep_exit_code(sweep):
    return 1 if sweep.n_failed or sweep.n_unsaved else 0


# -- the composite ---------------------------------------------------------------------------

def _rheology_protocol(args):
    """The protocol dict of the rheology tasks (part of each task's key).

    Strain range and methods always; the other protocol flags only where they
    differ from :data:`RHEOLOGY_DEFAULTS`, so that the task keys equal those of a
    sweep started from Python with the same settings (and so resume it).
    """
    protocol = dict(d_eps=args.d_eps, eps_min=args.eps_min, eps_max=args.eps_max,
                    method=list(args.method))
    for name, default in RHEOLOGY_DEFAULTS.items():
        value = getattr(args, name)
        if value != default:
            protocol[name] = value
    return protocol


def _rheology_z(args):
    """--z, or :data:`RHEOLOGY_Z` of --dim when it was not given."""
    if args.z is None:
        args.z = [RHEOLOGY_Z[args.dim]]
    return args.z


def _rheology_sweep(args):
    """The :class:`~asestiff.RheologySweep` of the ``rheology`` command's arguments."""
    from .protocols import RheologySweep

    _rheology_z(args)
    return RheologySweep(args.phi0, dim=args.dim, L=args.L, z=args.z, kappa=args.kappa,
                         attached=not args.detached, branches=args.branches,
                         samples=args.samples, seed0=args.seed0, db=args.db,
                         protocol=_rheology_protocol(args), workers=args.workers,
                         scheduler=args.scheduler, keep_atoms=not args.no_atoms)


def _mean(values):
    """Mean of the finite values, NaN if none (no warning)."""
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return sum(finite) / len(finite) if finite else float("nan")


def _has(curve, branch):
    return branch in curve["branches"].split(",") or "both" in curve["branches"].split(",")


#: What each shear-modulus method measures, for the lines that print G0.
_G_METHODS = {"finite-difference": "the paper's secant over +-dgamma of shear",
              "hessian": "the tangent at the relaxed state, exact linear response"}

#: The per-step column of each method (asestiff.protocols.rheology).
_G_COLUMNS = {"finite-difference": "G_fd", "hessian": "G_hessian"}


def _g0_lines(methods):
    """Lines saying which modulus a printed G0 is, and when the two methods differ."""
    methods = list(dict.fromkeys(methods))
    which = " or ".join(f"by {m} ({_G_METHODS.get(m, m)})" for m in methods)
    return [f"G0: G at eps = 0 {which}" + (", the protocol's first method" if len(methods) > 1
                                             else ""),
            "The methods differ where G changes within +-dgamma of the state: at phi0 ~ 0.4 "
            "the composite",
            "at rest sits at the onset of stiffening (README: G0 0.0185 by finite-difference, "
            "0.0089 by hessian)"]


def _other_g0(members, method):
    """(the other method, its mean G0 over ``members``) where the curves hold its G
    column too (both methods measured), else None."""
    import numpy as np

    other = next(m for m in _G_COLUMNS if m != method)
    values = []
    for c in members:
        column = c.get(_G_COLUMNS[other])
        zero = np.flatnonzero(np.asarray(c["eps"]) == 0.0) if column is not None else []
        if len(zero):
            values.append(float(np.asarray(column, dtype=float)[zero[0]]))
    g0 = _mean(values)
    return None if not math.isfinite(g0) else (other, g0)


def _rheology_table(curves, method):
    """Per (z, kappa, phi0): samples, G0, the minimum of G under compression, eps_c,ext."""
    from . import analysis

    groups = {}
    for curve in curves:
        groups.setdefault((curve["z"], curve["kappa"], curve["phi0"]), []).append(curve)

    def show(value, fmt):
        return "-" if not math.isfinite(value) else format(value, fmt)

    lines = [f"{'z':>5} {'kappa':>7} {'phi0':>6} {'n':>3} {'G0':>9} {'G_min':>9} "
             f"{'eps(G_min)':>10} {'eps_c,ext':>9} {'H_S/H=1/2':>9} {'unconverged':>11}"]
    for (z, kappa, phi0), members in sorted(groups.items()):
        g_min, e_min, edge, inflection, half = [], [], False, [], []
        bad = 0
        for c in members:
            if _has(c, "compression"):
                e, g, interior = analysis.softening_minimum(c["eps"], c["G"])
                e_min.append(e)
                g_min.append(g)
                edge = edge or not interior
            if _has(c, "extension"):
                ext = analysis.critical_extension_strain(c["eps"], c["G"],
                                                         c.get("stretch_fraction"))
                inflection.append(ext["inflection"])
                half.append(ext["half_stretch"])
            bad += sum(not (ok and g_ok) for ok, g_ok in zip(c.get("converged", ()),
                                                            c.get("G_converged", ())))
        e_text = show(_mean(e_min), ".3f") + ("*" if edge and e_min else " ")
        lines.append(f"{z:5.2f} {kappa:7.0e} {phi0:6.3f} {len(members):>3} "
                     f"{show(_mean([c['G0'] for c in members]), '9.3e')} "
                     f"{show(_mean(g_min), '9.3e'):>9} {e_text:>10} "
                     f"{show(_mean(inflection), '9.3f'):>9} {show(_mean(half), '9.3f'):>9} "
                     f"{bad:>11}")
    others = []
    for (z, kappa, phi0), members in sorted(groups.items()):
        found = _other_g0(members, method)
        if found is not None:
            others.append(f"phi0 {phi0:g}: {found[1]:.3e}")
            other = found[0]
    lines += [f"means over the n seeds; G by {method}; G_min: the smallest G under "
              "compression and its strain",
              "(* at the end of the range: no minimum resolved); eps_c,ext: the inflection "
              "of log G under extension;",
              "H_S/H=1/2: the strain where the stretching share reaches 1/2; unconverged: "
              "steps whose relaxation or G did not converge"]
    lines += _g0_lines([method])
    if others:
        lines.append(f"G0 by {other}: " + ", ".join(others))
    return "\n".join(lines)


def _run_rheology(args, sweep):
    """Run a :class:`~asestiff.RheologySweep` with the CLI's reports; returns the sweep."""
    from . import analysis

    _check_db(sweep.db)
    print(f"asestiff {__version__}: {sweep!r}", flush=True)
    _note_compiling(args)
    sweep.run()
    _report_counts(sweep, sweep.db, what="tasks (sample branches)")
    curves = analysis.rheology_curves(sweep.rows())
    if curves:
        method = analysis.protocol_of(curves[0]).get("method", ["finite-difference"])
        method = method if isinstance(method, str) else method[0]
        print(_rheology_table(curves, method))
    _report_unsaved(args, sweep, sweep.db)
    return sweep


def _rheology(args):
    """Fiber composite G(eps) under compression and extension, over phi0, z, kappa and
    seeds, into a results database (resumes)."""
    _rheology_z(args)
    _check_composite(args)
    if len(set(args.method)) != len(args.method):
        raise _UsageError(f"argument --method: {' '.join(args.method)} names a method twice")
    sweep = _rheology_sweep(args)
    return _sweep_exit_code(_run_rheology(args, sweep))



def _shear_stiffening(args):
    """One fiber network (or composite) under quasistatic simple shear at fixed eps:
    sigma(gamma), the differential modulus K = dsigma/dgamma and the critical strain
    gamma_c (the inflection of log K vs log gamma)."""
    import json

    import numpy as np

    from .structures import fiber_network
    from .protocols.stiffening import ShearStiffening

    if args.z is None:
        args.z = RHEOLOGY_Z[args.dim]
    _check_composite(argparse.Namespace(dim=args.dim, phi0=[args.phi0], z=[args.z]))
    if not args.gamma_min < args.gamma_max:
        raise _UsageError(f"argument --gamma-max: {args.gamma_max:g} not above --gamma-min "
                          f"{args.gamma_min:g}")
    if args.out:
        _check_output_file("--out", args.out, (".json",))
    if args.outdir:
        _check_outdir(args.outdir)
    params = dict(dim=args.dim, L=args.L, z=args.z, kappa=args.kappa, phi0=args.phi0,
                  seed=args.seed, eps=args.eps, gamma_min=args.gamma_min,
                  gamma_max=args.gamma_max, n_gamma=args.n_gamma, fmax=args.fmax,
                  steps=args.steps)
    print(f"asestiff {__version__} shear-stiffening: "
          + " ".join(f"{k}={v}" for k, v in params.items()), flush=True)
    _note_compiling(args)
    atoms = fiber_network(z=args.z, phi0=args.phi0, L=args.L, dim=args.dim, seed=args.seed,
                          kappa=args.kappa)

    def progress(rec, path):
        print(f"shear-stiffening: gamma = {rec['gamma']:.4g}, K = {rec['K']:.4g}, "
              f"{rec['seconds']:.1f} s", file=sys.stderr, flush=True)

    run = ShearStiffening(atoms, eps=args.eps, gamma_min=args.gamma_min,
                          gamma_max=args.gamma_max, n_gamma=args.n_gamma, fmax=args.fmax,
                          steps=args.steps, callback=progress).run()
    a = run.arrays()
    print(f"{'gamma':>10} {'sigma':>11} {'K':>11} {'K_fd':>11} {'H_S/H':>6} {'ok':>3}")
    for g, sig, k, kfd, hs, ok in zip(a["gamma"], a["sigma"], a["K"], a["K_fd"],
                                      a["stretch_fraction"], a["converged"] & a["K_converged"]):
        ok = "yes" if ok else "NO"
        print(f"{g:10.4g} {sig:11.4e} {k:11.4e} {kfd:11.4e} {hs:6.3f} {ok:>3}")
    crit = "not resolved" if not np.isfinite(run.gamma_c) else f"{run.gamma_c:.4g}"
    print(f"G0 = {run.G0:.4e}, K(gamma = {a['gamma'][-1]:g}) / G0 = {a['K'][-1] / run.G0:.4g}, "
          f"gamma_c = {crit} (inflection of log K vs log gamma)")
    print("sigma = (1/V) dH/dgamma (sigma_xz in 3D, sigma_xy in 2D; > 0 resists gamma > 0); "
          "K by linear response, K_fd = dsigma/dgamma by finite differences")
    done = "all relaxations and K converged" if run.converged else "SOME STATES DID NOT CONVERGE"
    print(f"{done}, {run.seconds:.1f} s")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(dict(version=__version__, parameters=params, **run.to_dict()), f)
        print(f"wrote {args.out}")
    if args.outdir:
        from .plot import save_stiffening_figure

        name = (f"shear_stiffening_{args.dim}d_L{args.L}_z{args.z:g}_kappa{args.kappa:g}"
                f"_phi{args.phi0:g}_eps{args.eps:g}_seed{args.seed}.png")
        path = save_stiffening_figure(run, os.path.join(args.outdir, name),
                                      title=f"{args.dim}D L = {args.L}, z = {args.z:g}, "
                                            f"kappa = {args.kappa:g}, phi0 = {args.phi0:g}")
        print(f"wrote {path}")
    return 0 if run.converged else 1

# -- figures ---------------------------------------------------------------------------------

def _minor(row):
    """(major, minor) of the version that wrote a row; (0, 0) for one asestiff did not write."""
    from .store import minor_version

    return minor_version(row.get("version", "0.0"))


def _one_version(rows, what=""):
    """The rows of the newest minor version (older ones, other algorithms, left out, said);
    mixed protocols are named."""
    from .store import unique_rows

    rows, duplicates = unique_rows(rows)
    if duplicates:
        print(f"note: {duplicates} duplicate {what}rows (a sample stored twice) counted once")
    if not rows:
        return rows
    newest = max(_minor(r) for r in rows)
    old = [r for r in rows if _minor(r) != newest]
    if old:
        print(f"note: {len(old)} {what}rows of asestiff < {newest[0]}.{newest[1]} left out "
              f"(plotting the {len(rows) - len(old)} rows of {newest[0]}.{newest[1]})")
        rows = [r for r in rows if _minor(r) == newest]
    protocols = sorted({r.get("protocol", "{}") for r in rows})
    if len(protocols) > 1:
        print(f"note: the {what}rows come from {len(protocols)} protocols, plotted "
              "together: " + "; ".join(protocols))
    return rows


def _rope_rows(rows):
    # Rope-model rows of the compression task (its spec's parameters, read from
    # run_sample): rows of another model, protocol or program fail the spec's match or
    # lack numeric parameters (rows of asestiff <= 0.3 have no 'model' key: rope rows).
    from .protocols.compression import ROPE_COMPRESSION as spec

    return [r for r in rows if spec.matches(r)
            and all(isinstance(r.get(k), (int, float)) for k in spec.names)]


def _fiber_rows(rows):
    # The composite's rheology rows (not those of another fiber protocol).
    from .protocols.rheology import FIBER_RHEOLOGY as spec

    return [r for r in rows if spec.matches(r) and "steps" in r.get("data", {})]


def _measured_eps_c_ext(curves):
    """eps_c,ext of the phi0 = 0 extension curves, means over seeds
    (:func:`asestiff.analysis.empty_network_extension`), as ``plot.rheology_figures``
    takes it (``used``: the inflection of log G, the paper's definition); None with a
    note if there is none or several networks."""
    from . import analysis

    found = analysis.empty_network_extension(curves)
    if found is None:
        return None
    if len(found["networks"]) > 1:
        print(f"note: phi0 = 0 extension curves of {len(found['networks'])} networks (dim, L, "
              "z, kappa, attached) in the database: eps_c,ext not measured (pass --eps-c-ext)")
        return None
    out = dict(inflection=found["inflection"], half_stretch=found["half_stretch"],
               used="inflection")
    if not math.isfinite(out["inflection"]):
        print("note: eps_c,ext not resolved by the phi0 = 0 extension curves (fewer than "
              "three strains)")
        return None
    print(f"eps_c,ext = {out['inflection']:.4f} (inflection of log G at phi0 = 0, mean of "
          f"{found['n']} seeds; H_S/H = 1/2 at {out['half_stretch']:.4f})")
    return out


def _predicted_eps_c(curves, rope_db, eps_c_ext):
    """{phi0: {'mean', 'sd'}} of the rope model's eps_c(phi0, lambda_c = 1 + eps_c,ext)
    from ``rope_db`` (:func:`asestiff.analysis.predicted_critical_strains`; eps_c,ext as
    the inflection of log G), or None with a note."""
    from . import analysis
    from .store import read_rows

    if eps_c_ext is None:
        print("note: no eps_c,ext (no phi0 = 0 extension curve; pass --eps-c-ext): no "
              "predicted eps_c, no collapse figure")
        return None
    rows = _one_version(_rope_rows(read_rows(rope_db)), what="rope-model ")
    dims = {c["dim"] for c in curves}
    if len(dims) > 1:
        print("note: composite curves of 2D and 3D: no predicted eps_c, no collapse figure")
        return None
    (dim,) = dims
    sizes = sorted({r["n"] for r in rows if r.get("dim") == dim})
    n = sizes[-1] if sizes else None
    if len(sizes) > 1:
        print(f"note: the rope-model database holds N = {sizes} in {dim}D; using N = {n}")
    lambda_c = 1.0 + eps_c_ext["inflection"]
    found, notes = analysis.predicted_critical_strains(rows, (c["phi0"] for c in curves),
                                                       eps_c_ext["inflection"], dim=dim, n=n)
    for note in notes:
        print(f"note: {note}")
    eps_c = {phi0: dict(mean=v["mean"], sd=v["sd"]) for phi0, v in found.items()}
    if not eps_c:
        print("note: no predicted eps_c: no collapse figure")
        return None
    print(f"predicted eps_c(phi0, lambda_c = {lambda_c:.4f}) of the {dim}D rope model "
          f"(N = {n}): " + ", ".join(f"{p:g}: {e['mean']:.4f}" for p, e in eps_c.items()))
    return eps_c


def _composite_figures(rows, outdir, *, rope_db=None, eps_c_ext=None, source=None, keep=None):
    """The composite's figures (``plot.rheology_figures``) of fiber rows; list of paths.

    ``eps_c_ext``: a given eps_c,ext (float) instead of the one measured from the
    phi0 = 0 extension curves.
    """
    from . import analysis, plot

    rows = _one_version(rows, what="composite ")
    if not rows:
        return []
    figures = plot.rheology_figures
    curves = analysis.rheology_curves(rows)
    if eps_c_ext is None:
        eps_c_ext = _measured_eps_c_ext(curves)
    else:
        print(f"eps_c,ext = {eps_c_ext:g} (given)")
        eps_c_ext = dict(inflection=eps_c_ext, half_stretch=float("nan"), used="inflection")
    eps_c = None if rope_db is None else _predicted_eps_c(curves, rope_db, eps_c_ext)
    paths = figures(rows, outdir, eps_c=eps_c, eps_c_ext=eps_c_ext, source=source, keep=keep)
    for path in paths:
        print(f"wrote {path}")
    return paths


def _rope_figures(rows, outdir, *, source=None, keep=None):
    from . import plot

    rows = _one_version(rows)
    if not rows:
        return []
    paths = plot.paper_figures(rows, outdir, source=source, keep=keep)
    for path in paths:
        print(f"wrote {path}")
    return paths


def _figures(db, outdir, *, rope=True, composite=True, rope_db=None, eps_c_ext=None,
             keep=None, phi0=None):
    """The figures of a results database: rope-model and composite rows, each by its own
    functions. Returns ``(paths, composite rows found)``.

    Each PNG records the database's file name as its source; with ``keep`` (a
    list) a figure drawn from another database is kept, not replaced
    (:func:`asestiff.plot.save_figure`). ``phi0`` (a list) keeps only the
    rope-model rows at those φ0 (a figure of some of a database's φ0, such as
    Fig. S3's two beside a sweep of others in the same file)."""
    from .store import read_rows

    rows = read_rows(db)
    ropes, fibers = _rope_rows(rows), _fiber_rows(rows)
    foreign = len(rows) - len(ropes) - len(fibers)
    if foreign:
        print(f"note: {foreign} rows are not asestiff rope-model results and are left out")
    if phi0 is not None:
        kept = [r for r in ropes if any(abs(float(r["phi0"]) - p) <= 1e-9 for p in phi0)]
        print(f"note: --phi0: {len(kept)} of {len(ropes)} rope-model rows are at "
              f"phi0 = {' '.join(f'{p:g}' for p in phi0)}")
        ropes = kept
    source = os.path.basename(os.fspath(db))
    paths = _rope_figures(ropes, outdir, source=source, keep=keep) if rope else []
    if composite:
        paths += _composite_figures(fibers, outdir, rope_db=rope_db, eps_c_ext=eps_c_ext,
                                    source=source, keep=keep)
    return paths, bool(fibers)


# -- the summary of a database ---------------------------------------------------------------

def _seed_ranges(seeds):
    """'0-4,8,10-12' for a sorted list of seeds ('-' if none)."""
    spans = []
    for s in seeds:
        if spans and s == spans[-1][1] + 1:
            spans[-1][1] = s
        else:
            spans.append([s, s])
    return ",".join(f"{a}" if a == b else f"{a}-{b}" for a, b in spans) or "-"


def _certain(group, q):
    """'certain/reached' of one transition ('-' where no row says)."""
    known = group[f"{q}_certain"] + group[f"{q}_uncertain"]
    return f"{group[f'{q}_certain']}/{group[f'{q}_reached']}" if known else "-"


def _duration(seconds):
    """Seconds as s, min or h, whichever reads best."""
    if seconds < 120:
        return f"{seconds:.1f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.2f} h"


#: What the s/sample column is: the rows' own times, which include numba's compilation.
TIME_NOTE = ("s/sample: wall time per sample as its row recorded it (build and protocol); "
             "the first sample\nof each process includes loading or compiling the numba "
             "kernels (~30 s with a cold cache)")


def _per_sample(group):
    return group["seconds"] / group["count"] if group["count"] else math.nan


def _version_blocks(rows):
    """{(major, minor): rows}, newest first; each row gets ``_p``, a letter for its protocol
    within its block ('' when the block has one), and the block's list of protocols."""
    blocks = {}
    for row in rows:
        blocks.setdefault(_minor(row), []).append(row)
    out = {}
    for version, block in sorted(blocks.items(), reverse=True):
        protocols = sorted({r.get("protocol", "{}") for r in block})
        letters = ({p: "" for p in protocols} if len(protocols) == 1 else
                   {p: chr(ord("a") + i) if i < 26 else str(i) for i, p in enumerate(protocols)})
        out[version] = ([dict(r, _p=letters[r.get("protocol", "{}")]) for r in block],
                        [] if len(protocols) == 1 else [(letters[p], p) for p in protocols])
    return out


def _protocol_lines(protocols):
    return [f"  protocol {letter}: {text}" for letter, text in protocols]


def _summary_blocks(rows, by, quantities, title, what):
    """Per minor version, newest first: its header line, its :func:`asestiff.store.summary`
    groups (by ``by`` and the protocol letter ``_p``), its rows and its protocols."""
    from .store import summary

    for (major, minor), (block, protocols) in _version_blocks(rows).items():
        groups = summary(block, by=(*by, "_p"), quantities=quantities)
        seconds = sum(g["seconds"] for g in groups if not math.isnan(g["seconds"]))
        header = (f"{title}, asestiff {major}.{minor}: {len(block)} {what}, "
                  f"{_duration(seconds)} of per-sample time")
        yield header, groups, block, protocols


def _rope_summary_lines(rows):
    lines = []
    blocks = _summary_blocks(rows, ("dim", "n", "phi0", "lambda_c"), ("eps_c", "eps_j"),
                             "rope model", "samples")
    for header, groups, block, protocols in blocks:
        lines += ["", header,
                  f"{'dim':>3} {'n':>5} {'phi0':>6} {'lambda_c':>8} {'p':>1} {'samples':>7} "
                  f"{'seeds':<12} {'eps_c':>8} {'sd':>6} {'certain':>7} {'eps_j':>8} {'sd':>6} "
                  f"{'certain':>7} {'s/sample':>8}"]
        for g in groups:
            lines.append(f"{g['dim']:>3} {g['n']:>5} {g['phi0']:6.3f} {g['lambda_c']:8.3f} "
                         f"{g['_p'] or '-':>1} {g['count']:>7} {_seed_ranges(g['seeds']):<12} "
                         f"{g['eps_c_mean']:8.4f} {g['eps_c_sd']:6.4f} "
                         f"{_certain(g, 'eps_c'):>7} {g['eps_j_mean']:8.4f} "
                         f"{g['eps_j_sd']:6.4f} {_certain(g, 'eps_j'):>7} "
                         f"{_per_sample(g):8.1f}")
        for r in block:
            for q in ("eps_c", "eps_j"):
                if r.get(f"{q}_certain") is not None and not r[f"{q}_certain"]:
                    lines.append(f"  not certain: {q} of phi0 = {r['phi0']:g}, lambda_c = "
                                 f"{r['lambda_c']:g}, seed {r['seed']}: "
                                 f"{r.get(f'{q}_reason') or '?'}")
        lines += _protocol_lines(protocols)
    return lines


def _fiber_summary_lines(rows):
    lines = []
    blocks = _summary_blocks(rows, ("dim", "L", "z", "kappa", "attached", "branch", "phi0"),
                             ("G0",), "fiber composite", "sample branches")
    for header, groups, block, protocols in blocks:
        lines += ["", header,
                  f"{'dim':>3} {'L':>3} {'z':>5} {'kappa':>7} {'attached':>8} {'branch':>11} "
                  f"{'phi0':>6} {'p':>1} {'samples':>7} {'seeds':<12} {'converged':>9} "
                  f"{'G0':>10} {'s/sample':>8}"]
        for g in groups:
            converged = f"{g['converged']}/{g['count']}"
            lines.append(f"{g['dim']:>3} {g['L']:>3} {g['z']:5.2f} {g['kappa']:7.0e} "
                         f"{str(g['attached']):>8} {g['branch']:>11} {g['phi0']:6.3f} "
                         f"{g['_p'] or '-':>1} {g['count']:>7} {_seed_ranges(g['seeds']):<12} "
                         f"{converged:>9} {g['G0_mean']:10.3e} {_per_sample(g):8.1f}")
        # G0 is the row's G at eps = 0 by its protocol's first method (Rheology.G0).
        lines += _g0_lines(sorted({str(r.get("method") or "finite-difference").split(",")[0]
                                   for r in block}))
        lines += _protocol_lines(protocols)
    return lines


def _summary(args):
    """What a results database holds, per asestiff minor version and parameter point:
    samples and seeds, eps_c and eps_j (mean, sd, how many certain) or the composite's
    G0, and the time per sample (what a resumed sweep has done so far)."""
    from .store import read_rows, unique_rows

    _check_db(args.db, write=False)
    rows = read_rows(args.db)
    ropes, fibers = _rope_rows(rows), _fiber_rows(rows)
    foreign = len(rows) - len(ropes) - len(fibers)
    if not ropes and not fibers:
        raise _UsageError(f"argument --db: {store.display_url(args.db)!r} holds no asestiff "
                          "rope-model or composite rows")
    ropes, dup_r = unique_rows(ropes)
    fibers, dup_f = unique_rows(fibers)
    print(f"{store.display_url(args.db)}: {len(ropes)} rope-model samples, {len(fibers)} composite sample "
          "branches")
    if foreign:
        print(f"note: {foreign} rows are not asestiff results and are left out")
    if dup_r + dup_f:
        print(f"note: {dup_r + dup_f} duplicate rows (a sample stored twice) counted once")
    lines = _rope_summary_lines(ropes) + _fiber_summary_lines(fibers)
    print("\n".join(lines[1:] + ["", TIME_NOTE]))
    return 0


# -- commands --------------------------------------------------------------------------------

#: The composite of ``asestiff demo``: with and without inclusions, both branches.
DEMO_COMPOSITE = dict(phi0=[0.0, 0.4], dim=3, z=4.0, kappa=1e-4,
                      branches=("compression", "extension"),
                      protocol=dict(d_eps=0.05, eps_min=-0.3, eps_max=0.3, method=["hessian"]))


def _demo(args):
    """A 2D rope-model phase diagram at reduced size, then a small 3D fiber composite's
    G(eps) with and without inclusions: database and figures (a few minutes)."""
    from .protocols import RheologySweep

    args.dim = 2
    args.seed0 = 0
    _check_phi0(args)
    _check_outdir(args.outdir)
    sweep = _run_sweep(args, args.phi0, [args.lambda_c], args.samples, args.db,
                       _protocol(args), args.workers)
    paths, _ = _figures(args.db, args.outdir, composite=False)
    _demo_one_phi0(args, sweep, paths)
    code = _sweep_exit_code(sweep)
    if args.no_composite:
        return code
    composite = RheologySweep(L=args.composite_L, samples=1, db=args.db, workers=args.workers,
                              **DEMO_COMPOSITE)
    _run_rheology(args, composite)
    # Recorded as drawn from the demo's database, so that `asestiff plot` of another
    # database into the same folder keeps them (plot.save_figure).
    _composite_figures(composite.rows(), args.outdir, source=os.path.basename(args.db))
    return max(code, _sweep_exit_code(composite))


def _demo_one_phi0(args, sweep, paths):
    """The demo's phase diagram when its samples have one phi0 (``demo --phi0 0.8``).

    ``plot.paper_figures`` draws a phase diagram only from several phi0 (so that a
    lambda_c sweep at one phi0 cannot replace Fig. 2b's figure of the same name); the
    demo asked for this one, so it is drawn here: one column of eps_c and eps_j.
    """
    from . import plot
    from .store import unique_rows

    name = (f"phase_diagram_2d_n{args.n}"
            + ("" if args.lambda_c == 1.0 else f"_lambda{args.lambda_c:g}") + ".png")
    path = os.path.join(args.outdir, name)
    if any(os.path.abspath(p) == os.path.abspath(path) for p in paths):
        return
    rows, _ = unique_rows(_rope_rows(sweep.rows()))
    phis = sorted({float(r["phi0"]) for r in rows})
    if not rows:
        print("note: no phase diagram: no rope-model sample of the demo finished")
        return
    if len(phis) > 1:
        return
    ax = plot.phase_diagram(rows, dim=2, n=args.n, lambda_c=args.lambda_c)
    written = plot.save_figure(ax, path, close=True, source=os.path.basename(args.db))
    print(f"wrote {written} (one phi0, {phis[0]:g}: a single column; give --phi0 several "
          "values for the diagram)")


def _rope(args):
    """Compress one rope-model sample; print eps_c and eps_j, write a db row / trajectory."""
    from .protocols.compression import run_sample

    _check_phi0(args)
    if args.trajectory:
        _check_output_file("--trajectory", args.trajectory, (".traj", ".xyz", ".extxyz", ".gsd"))
    db = _check_db(args.db) if args.db else None
    protocol = _protocol(args)
    print(f"asestiff {__version__} rope: dim={args.dim} n={args.n} phi0={args.phi0} "
          f"lambda_c={args.lambda_c} seed={args.seed} {protocol}", flush=True)
    _note_compiling(args)
    try:
        result = run_sample(args.dim, args.n, args.phi0, args.lambda_c, args.seed,
                            trajectory=args.trajectory, logfile=sys.stdout, **protocol)
    except RuntimeError as exc:
        if not str(exc).startswith("radius growth"):
            raise
        # The packing failed (asestiff.structures.rope_packing.grow_packing): say what to change.
        raise RuntimeError(f"{exc}; no packing of n = {args.n} at phi0 = {args.phi0:g} for "
                           f"seed {args.seed}: try another --seed, more particles (--n) or a "
                           f"lower --phi0 (radius growth reaches at most "
                           f"{_ROPE_PHI_MAX[args.dim]:g} in {args.dim}D)") from None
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
        viewer = ("OVITO (bonds drawn; README, 'Bonds in 3D')"
                  if args.trajectory.lower().endswith(".gsd")
                  else f"ase gui {args.trajectory}")
        print(f"trajectory: {args.trajectory} (view with: {viewer})")
    code = 0 if kvp["converged"] else 1
    if db is not None:
        from .protocols.compression import ROPE_COMPRESSION as spec

        params = spec.params(dim=args.dim, n=args.n, phi0=args.phi0, lambda_c=args.lambda_c,
                             seed=args.seed, protocol=protocol)
        try:
            row = store.write_result(db, result, params, schema=spec.schema)
        except store.StoreIOError as exc:    # one line, naming no password
            fallback = store.fallback_path(args.db)
            store.write_fallback(fallback, result, params, schema=spec.schema)
            print(f"asestiff rope: error: {exc}; the result is in {fallback} (the next "
                  f"phase-diagram sweep on {store.display_url(args.db)} puts it in; or: ase db "
                  f"{fallback} --insert-into {store.display_url(args.db)})", file=sys.stderr)
            return 1
        if row is None:
            print(f"this task is already stored in {store.display_url(args.db)} (same parameters, protocol and "
                  f"asestiff {spec.schema.code_version()}); not written again")
        else:
            print(f"row {row} written to {store.display_url(args.db)}")
    return code


def _phase_diagram(args):
    """Sweep phi0 (and lambda_c) over seeds into a results database (resumes)."""
    _check_phi0(args)
    sweep = _run_sweep(args, args.phi0, args.lambda_c, args.samples, args.db, _protocol(args),
                       args.workers, args.scheduler)
    return _sweep_exit_code(sweep)


def _plot(args):
    """Figures from a results database: rope-model phase diagrams, lambda_c diagrams and
    eps_c families; the composite's G(eps) figures."""
    _check_db(args.db, write=False)
    if args.rope_db is not None:
        _check_db(args.rope_db, write=False, flag="--rope-db")
    _check_outdir(args.outdir)
    keep = None if args.overwrite else []
    paths, composite = _figures(args.db, args.outdir, rope_db=args.rope_db,
                                eps_c_ext=args.eps_c_ext, keep=keep, phi0=args.phi0)
    for path, source in keep or ():
        print(f"kept {path}: drawn from {source}, not {os.path.basename(args.db)} "
              "(--overwrite replaces it)")
    if not paths and not composite and not keep:
        if args.phi0 is not None:
            raise _UsageError(f"argument --phi0: {store.display_url(args.db)!r} holds no rope-model rows at "
                              f"phi0 = {' '.join(f'{p:g}' for p in args.phi0)} that make "
                              "a figure")
        raise _UsageError(f"argument --db: {store.display_url(args.db)!r} holds no asestiff rope-model or "
                          "composite rows that make a figure")
    return 0 if paths and not keep else 1


def build_parser():
    parser = argparse.ArgumentParser(
        prog="asestiff",
        description="Mechanics of stiff particles in fibrous networks (Shivers et al.): "
                    "rope-model samples, compression protocols, phase diagrams; the "
                    "fiber composite's shear modulus under uniaxial strain.")
    parser.add_argument("--version", action="version", version=f"asestiff {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def command(name, func, help):
        return sub.add_parser(name, help=help, description=func.__doc__,
                              formatter_class=_HelpFormatter)

    dim_help = "dimension: 2 (bidisperse disks) or 3 (spheres)"
    phi0_help = f"initial volume (3D) or area (2D) fraction, {_ROPE_PHI_RANGE}"
    n_help = f"particles per sample, >= {_N_MIN} (default: 1000 in 3D, 900 in 2D)"
    lambda_help = "rope slack extension lambda_c, > 0"

    demo = command("demo", _demo, "2D phase diagram and a small composite G(eps) "
                                  "(db + PNGs)")
    demo.add_argument("--n", type=_particles, default=200, help=f"disks per sample, >= {_N_MIN}")
    demo.add_argument("--phi0", type=_packing_fraction_2d, nargs="+",
                      default=[0.5, 0.6, 0.7, 0.8], metavar="X",
                      help=f"initial area fractions, each in (0, {_ROPE_PHI_MAX[2]:g}] (one "
                           "gives a phase diagram of one column)")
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
    demo.add_argument("--no-composite", action="store_true",
                      help="skip the fiber composite (3D, z = 4, phi0 = 0 and 0.4, "
                           "G(eps) from -0.3 to 0.3 in steps of 0.05)")
    demo.add_argument("--composite-L", type=_int_type(_L_MIN), default=8, metavar="L",
                      help=f"box side of the demo composite in node spacings, >= {_L_MIN}")
    demo.set_defaults(func=_demo)

    rope = command("rope", _rope, "one sample: eps_c, eps_j, trajectory, db row")
    rope.add_argument("--dim", type=int, choices=(2, 3), required=True, help=dim_help)
    rope.add_argument("--n", type=_particles, default=None, metavar="N", help=n_help)
    rope.add_argument("--phi0", type=_packing_fraction, required=True, metavar="X",
                      help=phi0_help)
    rope.add_argument("--lambda-c", type=_positive, default=1.0, metavar="X", help=lambda_help)
    rope.add_argument("--seed", type=_seed, default=0, metavar="S",
                      help="random seed of the packing, >= 0")
    rope.add_argument("--db", default=None, metavar="FILE",
                      help="also write the result to this database (default: none)")
    rope.add_argument("--trajectory", default=None, metavar="FILE",
                      help="one frame per step: .traj (energy, stress), .xyz/.extxyz "
                           "(also radii and per-particle rope tension) or .gsd (for OVITO: "
                           "the ropes as bonds with their tension) (default: none)")
    _add_protocol_flags(rope)
    rope.set_defaults(func=_rope)

    pd = command("phase-diagram", _phase_diagram, "sweep phi0 / lambda_c over seeds into a db")
    pd.add_argument("--dim", type=int, choices=(2, 3), required=True, help=dim_help)
    pd.add_argument("--n", type=_particles, default=None, metavar="N", help=n_help)
    pd.add_argument("--phi0", type=_packing_fraction, nargs="+", required=True, metavar="X",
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
    pd.add_argument("--no-atoms", action="store_true",
                    help="compact rows: store no final state (positions), only the "
                         "parameters and per-step arrays, e.g. for a database committed "
                         "to a repository (figures, summary and resume work alike)")
    pd.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="dask.distributed scheduler address, e.g. tcp://host:8786 "
                         "(needs asestiff[dask]; default: local processes)")
    _add_protocol_flags(pd)
    pd.set_defaults(func=_phase_diagram)

    rh = command("rheology", _rheology, "fiber composite G(eps) over phi0 and seeds into a db")
    rh.add_argument("--dim", type=int, choices=(2, 3), default=3,
                    help="dimension: 2 (disk inclusions) or 3 (spheres)")
    rh.add_argument("--L", type=_int_type(_L_MIN), default=15, metavar="L",
                    help=f"box side in node spacings (L^dim nodes), >= {_L_MIN}")
    rh.add_argument("--z", type=_connectivity, nargs="+", default=None, metavar="X",
                    help="network connectivities, each in (2, z0): z0 = 8 in 3D, 5.5 in 2D "
                         f"(default: {RHEOLOGY_Z[3]:g} in 3D, {RHEOLOGY_Z[2]:g} in 2D, the "
                         "paper's values; z = 2M/N over every node: the paper's eps_c,ext "
                         "= 0.3 at z = 4 is ours at 3.5, whose crosslinks have z = 4.08, "
                         "docs/figures/README.md)")
    rh.add_argument("--phi0", type=_inclusion_fraction, nargs="+", required=True, metavar="X",
                    help=f"inclusion volume (area) fractions, each {_INCLUSION_PHI_RANGE}; "
                         "0 is the network alone")
    rh.add_argument("--kappa", type=_positive, nargs="+", default=[1e-4], metavar="X",
                    help="bending moduli kappa, each > 0 (stretching modulus mu = 1)")
    rh.add_argument("--detached", action="store_true",
                    help="inclusions not attached to the network (Fig. S12; default: "
                         "attached by free joints)")
    rh.add_argument("--branches", nargs="+", choices=("compression", "extension", "both"),
                    default=["compression", "extension"],
                    help="one task per branch: compression (to --eps-min or jamming), "
                         "extension (to --eps-max), or both in one task")
    rh.add_argument("--samples", type=_positive_int, required=True, metavar="K",
                    help="seeds per (phi0, z, kappa) point")
    rh.add_argument("--seed0", type=_seed, default=0, metavar="S", help="first seed, >= 0")
    rh.add_argument("--db", required=True, metavar="FILE",
                    help="results database (file or ase.db URL; resumed if it exists)")
    rh.add_argument("--workers", type=_positive_int, default=None, metavar="W",
                    help="local processes (default: all CPUs)")
    rh.add_argument("--no-atoms", action="store_true",
                    help="compact rows: store no final state (positions), only the "
                         "parameters and per-step arrays, e.g. for a database committed "
                         "to a repository (figures, summary and resume work alike)")
    rh.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="dask.distributed scheduler address, e.g. tcp://host:8786 "
                         "(needs asestiff[dask]; default: local processes)")
    rh.add_argument("--d-eps", type=_magnitude, default=0.01, metavar="X",
                    help="strain step magnitude, in (0, 1), both branches (the paper's 0.01)")
    rh.add_argument("--eps-min", type=_compression, default=-0.4, metavar="X",
                    help="last compression strain, in (-1, 0); compression also stops "
                         "after the first jammed step")
    rh.add_argument("--eps-max", type=_positive, default=0.5, metavar="X",
                    help="last extension strain, > 0")
    rh.add_argument("--method", nargs="+", choices=("finite-difference", "hessian"),
                    default=["finite-difference", "hessian"],
                    help="shear modulus method(s) at every step: the paper's +-dgamma "
                         "finite differences, the exact linear response; the first gives "
                         "the G column")
    rh.add_argument("--dgamma", type=_positive, default=RHEOLOGY_DEFAULTS["dgamma"],
                    metavar="X", help="shear step of the finite differences, > 0")
    rh.add_argument("--fmax", type=_positive, default=RHEOLOGY_DEFAULTS["fmax"], metavar="F",
                    help="force tolerance of every relaxation, > 0")
    rh.add_argument("--steps", type=_positive_int, default=RHEOLOGY_DEFAULTS["steps"],
                    metavar="K", help="iteration limit of every relaxation")
    rh.add_argument("--jam-fraction", type=_unit_fraction,
                    default=RHEOLOGY_DEFAULTS["jam_fraction"], metavar="F",
                    help="compression stops after the first step with H_R/H > F, in (0, 1]")
    rh.set_defaults(func=_rheology)

    ss = command("shear-stiffening", _shear_stiffening,
                 "one network's sigma(gamma), K(gamma) and gamma_c under simple shear")
    ss.add_argument("--dim", type=int, choices=(2, 3), default=3,
                    help="dimension: 2 (disk inclusions) or 3 (spheres)")
    ss.add_argument("--L", type=_int_type(_L_MIN), default=15, metavar="L",
                    help=f"box side in node spacings (L^dim nodes), >= {_L_MIN}")
    ss.add_argument("--z", type=_connectivity, default=None, metavar="X",
                    help=f"network connectivity, in (2, z0) (default: {RHEOLOGY_Z[3]:g} in 3D, "
                         f"{RHEOLOGY_Z[2]:g} in 2D)")
    ss.add_argument("--kappa", type=_positive, default=1e-4, metavar="X",
                    help="bending modulus kappa, > 0 (stretching modulus mu = 1)")
    ss.add_argument("--phi0", type=_inclusion_fraction, default=0.0, metavar="X",
                    help=f"inclusion volume (area) fraction, {_INCLUSION_PHI_RANGE}; 0 is the "
                         "network alone")
    ss.add_argument("--seed", type=_seed, default=0, metavar="S",
                    help="random seed of the network, >= 0")
    ss.add_argument("--eps", type=_float(lambda v: v > -1, "> -1"), default=0.0, metavar="X",
                    help="fixed uniaxial strain during the shear, > -1")
    ss.add_argument("--gamma-min", type=_positive, default=1e-3, metavar="X",
                    help="first shear strain, > 0")
    ss.add_argument("--gamma-max", type=_positive, default=1.0, metavar="X",
                    help="last shear strain, > --gamma-min")
    ss.add_argument("--n-gamma", type=_int_type(2), default=31, metavar="K",
                    help="logarithmically spaced shear strains, >= 2 (after gamma = 0)")
    ss.add_argument("--fmax", type=_positive, default=1e-10, metavar="F",
                    help="force tolerance of every relaxation, > 0")
    ss.add_argument("--steps", type=_positive_int, default=100_000, metavar="K",
                    help="iteration limit of every relaxation")
    ss.add_argument("--out", default=None, metavar="FILE",
                    help="write parameters and per-step results to this .json file")
    ss.add_argument("--outdir", default=None, metavar="DIR",
                    help="write the figure (K/G0 vs sigma/G0, K vs gamma) into this folder")
    ss.set_defaults(func=_shear_stiffening)

    pl = command("plot", _plot, "figures from a results database")
    pl.add_argument("--db", required=True, metavar="FILE", help="results database to read")
    pl.add_argument("--outdir", default="figures", metavar="DIR",
                    help="folder for the PNGs (created)")
    pl.add_argument("--rope-db", default=None, metavar="FILE",
                    help="a rope-model database: the composite's predicted eps_c(phi0, "
                         "lambda_c = 1 + eps_c,ext) for the collapse figure (default: none)")
    pl.add_argument("--eps-c-ext", type=_positive, default=None, metavar="X",
                    help="critical extensional strain of the empty network, > 0 (default: "
                         "measured from the phi0 = 0 extension curves; the paper's is 0.3)")
    pl.add_argument("--phi0", type=_fraction, nargs="+", default=None, metavar="X",
                    help="draw only the rope-model rows at these phi0 (default: all)")
    pl.add_argument("--overwrite", action="store_true",
                    help="replace PNGs that another database drew (by default they are kept "
                         "and listed: each PNG records the file name of its database)")
    pl.set_defaults(func=_plot)

    sm = command("summary", _summary, "samples, transitions and times in a results "
                                      "database")
    sm.add_argument("--db", required=True, metavar="FILE", help="results database to read")
    sm.set_defaults(func=_summary)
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
            code = args.func(args)
            sys.stdout.flush()  # a closed pipe shows here, not at exit
            return code
    except _UsageError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except (ValueError, ImportError, RuntimeError) as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader went away (`asestiff summary ... | head`): stop quietly, as Unix
        # tools do, without a second error on flushing the closed stdout.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, a shell's code for it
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
