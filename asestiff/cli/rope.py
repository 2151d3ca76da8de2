"""The rope model's subcommands: ``rope`` (one sample) and ``phase-diagram`` (a sweep)."""

import sys

from .. import __version__, store
from ..protocols import PhaseDiagram
from ..protocols import compression
from ..protocols.compression import ROPE_COMPRESSION
from ..store import unique_rows
from .common import (FMAX_LIMIT, _FACTOR_LIMIT, _ROPE_PHI_MAX, _check_db, _check_output_file,
                     _check_phi0, _factor, _float, _fmax, _int_type, _note_compiling,
                     _report_counts, _report_unsaved, _step, _sweep_exit_code)
from .report import TIME_NOTE, _rope_summary_lines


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


def _run_sweep(args, phi0, lambda_c, samples, db, protocol, workers, scheduler=None):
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


def _rope(args):
    """Compress one rope-model sample; print eps_c and eps_j, write a db row / trajectory."""
    _check_phi0(args)
    if args.trajectory:
        _check_output_file("--trajectory", args.trajectory, (".traj", ".xyz", ".extxyz", ".gsd"))
    db = _check_db(args.db) if args.db else None
    protocol = _protocol(args)
    print(f"asestiff {__version__} rope: dim={args.dim} n={args.n} phi0={args.phi0} "
          f"lambda_c={args.lambda_c} seed={args.seed} {protocol}", flush=True)
    _note_compiling(args)
    try:
        result = compression.run_sample(args.dim, args.n, args.phi0, args.lambda_c,
                                        args.seed, trajectory=args.trajectory,
                                        logfile=sys.stdout, **protocol)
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
        spec = ROPE_COMPRESSION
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
