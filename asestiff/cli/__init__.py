"""The ``asestiff`` command line: thin wrappers around the protocol classes.

Every output carries the version and the parameters, so that a result can be
regenerated.

Exit codes: 0 done; 1 the work ran but something failed (a sample, a database
write: the result is then kept in a fallback file, named in the message);
2 bad arguments or inputs, found before any work; 130 Ctrl-C; 143 SIGTERM
(both stop a sweep cleanly: a rerun resumes it); 141 the output pipe closed
(``asestiff summary ... | head``: stops quietly, as a sweep stopped by Ctrl-C).

The command is a package, a module per subcommand family: :mod:`.common` (argument
types, checks before any work, compilation notes, sweep reports), :mod:`.rope`
(``rope``, ``phase-diagram``), :mod:`.composite` (``rheology``, ``shear-stiffening``),
:mod:`.report` (``plot``, ``summary``: the tables and figures of a database) and
:mod:`.demo`; this module assembles the parser and runs a subcommand (:func:`main`).
A name that a test patches is patched in the module that looks it up.
"""

import argparse
import os
import sqlite3
import sys

from .. import __version__
from ..defaults import DETACHED_CONTACT_REACH
from ..protocols.sweep import SweepTerminated, sigterm_as_interrupt
from ..structures.inclusions import PLACEMENTS
from .common import (_INCLUSION_PHI_RANGE, _L_MIN, _N_MIN, _ROPE_PHI_MAX, _ROPE_PHI_RANGE,
                     _HelpFormatter, _UsageError, _compression, _connectivity, _float,
                     _fraction, _inclusion_fraction, _int_type, _magnitude, _nonnegative,
                     _packing_fraction,
                     _packing_fraction_2d, _particles, _positive, _positive_int, _seed,
                     _unit_fraction)
from .composite import RHEOLOGY_DEFAULTS, RHEOLOGY_Z, _rheology, _shear_stiffening
from .demo import _demo
from .report import _plot, _summary
from .rope import _add_protocol_flags, _phase_diagram, _rope

# Re-exported, as before the split (to patch one, patch it where it is looked up: the
# submodule that defines it).
from .common import (COMPILE_LOG_INTERVAL, FMAX_LIMIT, _INCLUSION_PHI_MAX,  # noqa: F401
                     _check_composite, _check_db, _check_outdir, _check_output_file,
                     _check_phi0, _kernels_cold, _note_compiling, log_compilation)
from .composite import _rheology_protocol, _rheology_sweep  # noqa: F401
from .demo import DEMO_COMPOSITE  # noqa: F401
from .report import _fiber_rows, _rope_rows  # noqa: F401
from .rope import _protocol  # noqa: F401

__all__ = ["main", "build_parser"]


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
    rh.add_argument("--placement", choices=PLACEMENTS, default="auto",
                    help="how the inclusions are placed (asestiff.fiber_network): Fig. 4 "
                         "uses 'equilibrated' at phi0 >= 0.4 in 3D, above random sequential "
                         "addition's limit, where 'auto' grows them into near contact")
    rh.add_argument("--contact-reach", type=_nonnegative, default=None, metavar="R",
                    help="contacts the relaxations' preconditioners anticipate: pairs closer "
                         "than this relative gap count as touching (QuasistaticPath "
                         f"contact_reach; default {DETACHED_CONTACT_REACH:g} with --detached, "
                         "whose spheres are held by contacts only, else 0)")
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
    pl.add_argument("--db", required=True, metavar="FILE", nargs="+",
                    help="results database(s) to read; the rows of several are drawn "
                         "together (e.g. the SI series with Fig. 4's reference curves). "
                         "A FILE ending in .gsd is a state file of asestiff.export: its "
                         "frames are drawn as pictures (Fig. 2a, Fig. 3), FILE's stem "
                         "naming the PNG")
    pl.add_argument("--outdir", default="figures", metavar="DIR",
                    help="folder for the PNGs (created)")
    pl.add_argument("--modulus", default="G", choices=("G", "G_fd", "G_hessian"),
                    help="the composite's modulus drawn as G: each protocol's first method, "
                         "or one column for every curve that has it (G_hessian: the linear "
                         "G of every sample when some also ran the finite differences)")
    pl.add_argument("--rope-db", default=None, metavar="FILE",
                    help="a rope-model database: the composite's predicted eps_c(phi0, "
                         "lambda_c = 1 + eps_c,ext) for the collapse figure (default: none)")
    pl.add_argument("--eps-c", default=None, metavar="FILE",
                    help="a JSON file of predicted eps_c per phi0 for the collapse figure, "
                         "instead of --rope-db (e.g. benchmarks/rope_gap_slack.py --write: "
                         "{\"what\": ..., \"eps_c\": {\"0.4\": {\"mean\": ..., \"sd\": ...}}})")
    pl.add_argument("--eps-c-ext", type=_positive, default=None, metavar="X",
                    help="critical extensional strain of the empty network, > 0 (default: "
                         "measured from the phi0 = 0 extension curves; the paper's is 0.3)")
    pl.add_argument("--phi0", type=_fraction, nargs="+", default=None, metavar="X",
                    help="draw only the rope-model rows at these phi0 (default: all)")
    pl.add_argument("--where", nargs="+", default=None, metavar="KEY=VALUE",
                    help="draw only the rows whose every KEY has VALUE (row keys: dim, L, "
                         "z, kappa, attached, phi0, lambda_c, seed, ...; e.g. --where dim=3 "
                         "L=10 to draw one size of a store that holds several); VALUE may "
                         "list alternatives, KEY=V1,V2 (e.g. lambda_c=1.15,1.2,1.3)")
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
