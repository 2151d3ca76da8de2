"""The fiber composite's subcommands: ``rheology`` (G(eps) over phi0, z, kappa and seeds)
and ``shear-stiffening`` (one network under simple shear)."""

import argparse
import math
import os
import sys

from .. import __version__, analysis
from ..defaults import DETACHED_CONTACT_REACH
from ..protocols import RheologySweep
from ..protocols.stiffening import ShearStiffening
from ..structures import fiber_network
from .common import (_UsageError, _check_composite, _check_db, _check_outdir,
                     _check_output_file, _note_compiling, _report_counts, _report_unsaved,
                     _sweep_exit_code)
from .report import _g0_lines

#: Defaults of the rheology protocol flags that a task's protocol dict (its key)
#: records only when changed: those of :class:`asestiff.Rheology` (a test checks that
#: they agree), so that a sweep written with them from Python resumes from the CLI.
RHEOLOGY_DEFAULTS = dict(dgamma=0.01, fmax=1e-10, steps=100_000, jam_fraction=0.5)

#: The network connectivity ``rheology`` takes without --z, per dimension: the paper's
#: networks (3D z = 4, Fig. 4; 2D z = 3, Fig. S10). A 3D task's key is that of --z 4.
RHEOLOGY_Z = {3: 4.0, 2: 3.0}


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
    if args.placement != "auto":  # as the Python sweeps name it
        protocol["placement"] = args.placement
    reach = getattr(args, "contact_reach", None)
    if reach is None:
        reach = DETACHED_CONTACT_REACH if args.detached else 0.0
    if reach:  # 0: no relax key, the keys of the rows written before the option
        protocol["relax"] = dict(contact_reach=float(reach))
    return protocol


def _rheology_z(args):
    """--z, or :data:`RHEOLOGY_Z` of --dim when it was not given."""
    if args.z is None:
        args.z = [RHEOLOGY_Z[args.dim]]
    return args.z


def _rheology_sweep(args):
    """The :class:`~asestiff.RheologySweep` of the ``rheology`` command's arguments."""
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


#: The per-step column of each method (asestiff.protocols.rheology).
_G_COLUMNS = {"finite-difference": "G_fd", "hessian": "G_hessian"}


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
        from ..plot import save_stiffening_figure

        name = (f"shear_stiffening_{args.dim}d_L{args.L}_z{args.z:g}_kappa{args.kappa:g}"
                f"_phi{args.phi0:g}_eps{args.eps:g}_seed{args.seed}.png")
        path = save_stiffening_figure(run, os.path.join(args.outdir, name),
                                      title=f"{args.dim}D L = {args.L}, z = {args.z:g}, "
                                            f"kappa = {args.kappa:g}, phi0 = {args.phi0:g}")
        print(f"wrote {path}")
    return 0 if run.converged else 1
