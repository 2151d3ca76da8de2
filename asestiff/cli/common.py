"""What every subcommand of the ``asestiff`` command shares: the argument types and their
limits, the checks made before any work, the note and progress lines of numba's first
compilation, and the lines and exit code that report a sweep."""

import argparse
import math
import os
import sys
import time

from .. import kernels
from ..store import StoreError, check_store
from ..structures.inclusions import PHI_MAX as INCLUSION_PHI_MAX
from ..structures.network import Z0_TARGET
from ..structures.rope_packing import PHI_MAX as ROPE_PHI_MAX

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
#: (:data:`asestiff.structures.rope_packing.PHI_MAX`), and of the composite's inclusions
#: (:data:`asestiff.structures.inclusions.PHI_MAX`; 2D: the CLI takes them below it).
#: The builders' own values (``import asestiff`` has loaded them before any CLI module).
_ROPE_PHI_MAX = ROPE_PHI_MAX
_INCLUSION_PHI_MAX = INCLUSION_PHI_MAX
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
_nonnegative = _float(lambda v: v >= 0, ">= 0")

#: Smallest composite box side: an inclusion of radius 2 must not meet its own image.
_L_MIN = 5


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
    values = args.phi0 if isinstance(args.phi0, list) else [args.phi0]
    limit = ROPE_PHI_MAX[args.dim]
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
    try:
        return check_store(path, write=write)
    except StoreError as exc:
        raise _UsageError(f"argument {flag}: {exc}") from None


def _check_composite(args):
    """--phi0 and --z within what the composite builder makes in this dimension."""
    high = [v for v in args.phi0 if v > INCLUSION_PHI_MAX[args.dim]]
    if high:
        raise _UsageError(f"argument --phi0: {', '.join(f'{v:g}' for v in high)} above "
                          f"{INCLUSION_PHI_MAX[args.dim]:g}, the largest inclusion fraction of the "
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


def _sweep_exit_code(sweep):
    return 1 if sweep.n_failed or sweep.n_unsaved else 0
