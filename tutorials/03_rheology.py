"""Tutorial 3: rheology of the composite, G(ε), and the rope-model collapse (Fig. 4, S6-S12).

Every result goes into a resumable ``ase.db`` database (one row per sample and
strain branch, :class:`asestiff.RheologySweep`), so a rerun continues where the
last one stopped; the figures are made from the databases at the end.

1. Fig. 4 (paper size): 3D packing-derived networks, L = 15, z = 4, κ = 1e-4,
   φ0 ∈ {0, 0.1, ..., 0.5}; compression (stopped at jamming, H_R/H > ½) and
   extension; G at every step by the paper's ±dγ = 0.01 finite differences
   (the ``G`` column) and by exact linear response (``G_hessian``).
2. ε_c,ext: the φ0 = 0 networks under extension, over several seeds; both
   definitions (inflection of log G; H_S/H = ½).
3. The rope model at λ_c = 1 + ε_c,ext over the same φ0 (3D, N = 1000), for the
   predicted ε_c(φ0, z) and the collapse of Fig. 4c.
4. Beyond the paper's main figures, at L = 10 (stated on each figure), with
   dε = 0.05 and the linear-response G only: κ dependence (S6), z dependence
   (S7), detached inclusions (S12); 2D z = 3 networks at L = 40 (S10).

    python tutorials/03_rheology.py --quick          # small sizes, a minute or two
    python tutorials/03_rheology.py --parts fig4 fig4-eq fig4-linear ext rope --workers 2
    python tutorials/03_rheology.py                  # everything (many CPU-hours)

The figures go to ``--figures`` (default ``results/figures``, untracked;
``--figures docs/figures`` redraws the committed ones).

Strain step: dε = 0.025 (the paper's is 0.01; 2.5× fewer relaxations, measured cost
below). The ``asestiff rheology`` command with the same flags resumes the same
tasks.
"""

import argparse
import json
import math
import os

import numpy as np

import asestiff
from asestiff import PhaseDiagram, RheologySweep, analysis, store
from asestiff.protocols.sweep import SweepRunner

#: The Fig. 4 protocol (passed whole, so the task keys record it).
PROTOCOL = dict(d_eps=0.025, eps_min=-0.35, eps_max=0.4, method=["finite-difference", "hessian"])
#: The same strains with the linear-response G only (a third of the cost): the φ0 = 0
#: extension of the further seeds for ε_c,ext (seed 0 is Fig. 4's; ε_c,ext is measured on
#: G_hessian for every seed), and the φ0 of :data:`LINEAR_PHI0` when the machine's
#: budget leaves no time for their finite differences.
LINEAR_PROTOCOL = dict(PROTOCOL, method=["hessian"])
LINEAR_PHI0 = (0.2, 0.1)
#: Above the RSA limit (φ0 > 0.3) the builder's default grows the inclusions, which
#: leaves them nearly touching (φ0 = 0.5: 40 of 50 within a gap of 1e-3 σ); the
#: paper places them at random without intersection, which 'equilibrated' (growth,
#: then hard-sphere Monte Carlo) reproduces. Compressed to jamming: the default stop,
#: H_R/H > ½, came at ε = −0.075 for φ0 = 0.5 (grown), where with μ = 1 (not the rope
#: model's 1e-5) the contacts hold half of a still small energy long before jamming
#: (ε_j = φ0/0.64 − 1 = −0.22).
EQ_PROTOCOLS = {0.4: dict(PROTOCOL, placement="equilibrated", jam_fraction=0.95),
                0.5: dict(PROTOCOL, placement="equilibrated", jam_fraction=0.95, eps_min=-0.25)}
#: Protocol keys that do not separate the curves of one sample.
MERGE = ("eps_min", "jam_fraction")
#: The series beyond Fig. 4 (κ, z, detached, 2D) at L = 10: linear-response G only and
#: dε = 0.05, for the trends (the finite differences cost as much as the relaxations).
SERIES_PROTOCOL = dict(d_eps=0.05, eps_min=-0.35, eps_max=0.4, method=["hessian"])
#: The rope model's protocol: tutorial 1's (the CLI default).
ROPE_PROTOCOL = dict(d_eps=-0.01, fmax=1e-9, refine=0, decide=True, coarsen=4,
                     decide_safety=1.0, floppy_fraction=0.5, refine_search="bisect",
                     certain=True, settle_iter=5_000_000, bracket=True)
PHI0 = (0.0, 0.4, 0.5, 0.3, 0.2, 0.1)
PARTS = ("fig4", "fig4-eq", "fig4-linear", "samples", "ext", "rope", "kappa", "z", "detached",
         "2d")
#: The order in which the ``samples`` part adds the seeds of each φ0 (the curves with a
#: minimum and the stiffening first).
SAMPLE_PHI0 = (0.4, 0.5, 0.3, 0.0, 0.2, 0.1)


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="small sizes (tests); results and figures go to "
                        "OUTDIR/quick_rheology (--figures is not used)")
    p.add_argument("--parts", nargs="+", choices=PARTS + ("figures",), default=list(PARTS),
                   help="sweeps to run ('figures': none, only the figures from the databases)")
    p.add_argument("--samples", type=int, default=1, help="seeds per phi0 for Fig. 4")
    p.add_argument("--ext-samples", type=int, default=4, help="seeds of the phi0 = 0 extension")
    p.add_argument("--rope-samples", type=int, default=4, help="rope-model seeds per point")
    p.add_argument("--lambda-c", type=float, nargs="+", default=[1.15, 1.2, 1.3],
                   help="rope-model lambda_c values (1 + eps_c,ext is interpolated)")
    p.add_argument("--eps-c-ext", type=float, default=None,
                   help="eps_c,ext for the predicted eps_c (default: the measured inflection)")
    p.add_argument("--workers", type=int, default=None, help="processes (default: all CPUs)")
    p.add_argument("--outdir", default="results", help="databases")
    p.add_argument("--figures", default=os.path.join("results", "figures"),
                   help="PNGs (untracked; --figures docs/figures replaces the committed "
                        "ones)")
    args = p.parse_args(argv)
    args.L, args.L_series, args.n_rope, args.L_2d = 15, 10, 1000, 40
    args.phi0, args.protocol, args.series_protocol = PHI0, dict(PROTOCOL), dict(SERIES_PROTOCOL)
    args.ext_protocol = dict(LINEAR_PROTOCOL)
    args.eq_protocols = {k: dict(v) for k, v in EQ_PROTOCOLS.items()}
    args.prefix = ""
    if args.quick:
        # L_series apart from L: the series' figures are named by their L, so equal
        # sizes would overwrite Fig. 4's own.
        args.L, args.L_series, args.n_rope, args.L_2d = 6, 7, 60, 12
        args.phi0 = (0.0, 0.3)
        args.protocol = dict(d_eps=0.1, eps_min=-0.2, eps_max=0.3,
                             method=["finite-difference", "hessian"])
        args.series_protocol = args.ext_protocol = dict(args.protocol, method=["hessian"])
        args.eq_protocols = {0.45: dict(args.protocol, placement="equilibrated",
                                        jam_fraction=0.95)}
        args.ext_samples, args.rope_samples, args.lambda_c = 2, 1, [1.1, 1.3]
        args.outdir = args.figures = os.path.join(args.outdir, "quick_rheology")
        args.prefix = "quick_"
    return args


def run(sweep, label):
    sweep.run()
    print(f"{label}: {sweep.n_done} computed, {sweep.n_skipped} resumed, "
          f"{sweep.n_failed} failed, {sweep.seconds:.0f} s", flush=True)
    return sweep


def run_together(sweeps, label):
    """Run the tasks of ``sweeps`` (one database, one task function) in one pool.

    Sweeps of one curve each (one φ0, one branch, one seed, each with its own
    protocol) run one after the other would keep one worker busy and leave the
    others idle; their tasks pooled keep every worker busy, in the same order.
    """
    first = sweeps[0].runner()
    tasks = [params for sweep in sweeps for _, params in sweep.tasks()]
    return run(SweepRunner(first.task, tasks, first.db, first.schema, workers=first.workers,
                           scheduler=first.scheduler, progress=False, name="RheologySweep"),
               label)


def main(argv=None):
    args = parse(argv)
    os.makedirs(args.outdir, exist_ok=True)
    os.makedirs(args.figures, exist_ok=True)
    fig4_db = os.path.join(args.outdir, "fiber3d_fig4.db")
    series_db = os.path.join(args.outdir, "fiber3d_series.db")
    fiber2d_db = os.path.join(args.outdir, "fiber2d_z3.db")
    rope_db = os.path.join(args.outdir, "rope3d_lambda.db")
    common = dict(protocol=args.protocol, workers=args.workers, progress=False)
    series = dict(common, protocol=args.series_protocol)
    print(f"asestiff {asestiff.__version__}: {json.dumps(args.protocol)}")
    parts = set(args.parts)
    if "fig4" in parts:
        run(RheologySweep(args.phi0, L=args.L, samples=args.samples, db=fig4_db, **common),
            "Fig. 4")
    if "fig4-eq" in parts:
        for phi0, protocol in args.eq_protocols.items():
            run(RheologySweep([phi0], L=args.L, branches=("compression",),
                              samples=args.samples, db=fig4_db,
                              **dict(common, protocol=protocol)),
                f"Fig. 4 (phi0 = {phi0:g}, equilibrated inclusions)")
        # Their extension: the same samples (placement and seed), the plain Fig. 4 strains;
        # joined with the compression rows into one curve (MERGE).
        run(RheologySweep(sorted(args.eq_protocols), L=args.L, branches=("extension",),
                          samples=args.samples, db=fig4_db,
                          **dict(common, protocol=dict(args.protocol, placement="equilibrated"))),
            "Fig. 4 (equilibrated inclusions, extension)")
    if "fig4-linear" in parts:
        # (quick: a φ0 of its own, so that no seed of Fig. 4's φ0 is measured twice)
        run(RheologySweep(LINEAR_PHI0 if not args.quick else (0.2,), L=args.L,
                          samples=args.samples, db=fig4_db,
                          **dict(common, protocol=args.ext_protocol)), "Fig. 4 (linear G)")
    if "samples" in parts:
        # Seeds 1, 2, ... of every φ0 with the linear-response G only (seed 0 has both
        # moduli), one seed of all φ0 before the next, so that a stopped run leaves every
        # φ0 with about as many samples.
        phi0s = SAMPLE_PHI0 if not args.quick else args.phi0 + tuple(args.eq_protocols)
        for seed in range(1, args.samples):
            # One curve per (φ0, branch), each with its protocol: pooled, so that
            # --workers runs that many curves at once.
            sweeps = [RheologySweep([phi0], L=args.L, branches=(branch,), seed0=seed,
                                    db=fig4_db, **dict(common, protocol=protocol))
                      for phi0 in phi0s for branch, protocol in linear_protocols(args, phi0)]
            run_together(sweeps, f"Fig. 4 sample {seed} (phi0 = "
                                 f"{', '.join(f'{v:g}' for v in phi0s)}; both branches, linear G)")
    if "ext" in parts:
        run(RheologySweep([0.0], L=args.L, branches=("extension",),
                          samples=args.ext_samples - 1, seed0=1, db=fig4_db,
                          **dict(common, protocol=args.ext_protocol)), "eps_c,ext")
    ext = critical_extension(fig4_db, args.L)
    if "rope" in parts:
        phi_rope = sorted(v for v in args.phi0 if v > 0)
        run(PhaseDiagram(3, args.n_rope, phi_rope, lambda_c=args.lambda_c,
                         samples=args.rope_samples, db=rope_db, protocol=ROPE_PROTOCOL,
                         workers=args.workers, progress=False), "rope model")
    if "kappa" in parts:
        run(RheologySweep([0.4], L=args.L_series, kappa=(1e-3, 1e-4, 1e-5), db=series_db,
                          **series), "kappa series")
    if "z" in parts:
        run(RheologySweep([0.4], L=args.L_series, z=(3.5, 4.0, 4.5), db=series_db, **series),
            "z series")
    if "detached" in parts:
        run(RheologySweep([0.0, 0.2, 0.4], L=args.L_series, attached=False, db=series_db,
                          **series), "detached inclusions")
    if "2d" in parts:
        run(RheologySweep([0.0, 0.4, 0.6], dim=2, L=args.L_2d, z=3.0, db=fiber2d_db,
                          **series), "2D z = 3")
    return figures(args, fig4_db, series_db, fiber2d_db, rope_db, ext)


def linear_protocols(args, phi0):
    """[(branch, protocol)] of a further Fig. 4 sample at φ0: the linear-response G, and
    for the φ0 with equilibrated inclusions their compression and extension protocols."""
    if phi0 not in args.eq_protocols:
        return [(branch, dict(args.ext_protocol)) for branch in ("compression", "extension")]
    method = dict(method=list(args.ext_protocol["method"]))
    return [("compression", dict(args.eq_protocols[phi0], **method)),
            ("extension", dict(args.protocol, placement="equilibrated", **method))]


def critical_extension(db, L):
    """ε_c,ext of the φ0 = 0 extension curves in ``db``: per seed and mean ± sd
    (:func:`asestiff.analysis.empty_network_extension`)."""
    if not os.path.exists(db):
        return None
    curves = analysis.rheology_curves(store.read_rows(db, model="fiber", L=L), merge=MERGE)
    # G_hessian: every protocol records it (the further seeds have no G_fd).
    # One entry per sample: a seed that two versions built as different networks is two.
    out = analysis.empty_network_extension(curves, modulus="G_hessian")
    if out is None:
        return None
    for c in curves:
        if c["phi0"] == 0.0 and "extension" in c["branches"] and "G_fd" in c:
            fd = analysis.critical_extension_strain(c["eps"], c["G_fd"])
            linear = out["per_sample"][(c["seed"], c["version"])]["inflection"]
            print(f"eps_c,ext of seed {c['seed']} from the finite-difference G: inflection "
                  f"{fd['inflection']:.3f} (linear response: {linear:.3f})")
    print(f"eps_c,ext (phi0 = 0, {out['n']} samples): inflection of log G "
          f"{out['inflection']:.3f} ± {out['inflection_sd']:.3f}; H_S/H = 1/2 at "
          f"{out['half_stretch']:.3f} ± {out['half_stretch_sd']:.3f} (paper: ~0.3)")
    return out


def predicted_critical_strains(rope_db, phi0_values, eps_c_ext):
    """{φ0: ε_c(φ0, λ_c = 1 + ε_c,ext)} from the rope rows (φ0 without rows left out;
    :func:`asestiff.analysis.predicted_critical_strains`)."""
    if eps_c_ext is None or not math.isfinite(eps_c_ext) or not os.path.exists(rope_db):
        return {}
    found, notes = analysis.predicted_critical_strains(store.read_rows(rope_db), phi0_values,
                                                       eps_c_ext)
    for note in notes:
        print(f"note: {note}")
    return {phi0: value["mean"] for phi0, value in found.items()}


def figures(args, fig4_db, series_db, fiber2d_db, rope_db, ext):
    from asestiff import plot

    written = []
    if not os.path.exists(fig4_db):
        return written
    every = store.read_rows(fig4_db, model="fiber", L=args.L)
    rows = [r for r in every if placement_of(r) != "growth"]
    grown = [r for r in every if placement_of(r) == "growth"]
    curves = analysis.rheology_curves(rows, merge=MERGE)
    table(curves)
    eps_c_ext = ext["inflection"] if ext else None
    if args.eps_c_ext is not None:
        print(f"eps_c,ext for the prediction: {args.eps_c_ext} (--eps-c-ext; measured: "
              f"{eps_c_ext if eps_c_ext is None else round(eps_c_ext, 3)})")
        eps_c_ext = args.eps_c_ext
    eps_c = predicted_critical_strains(rope_db, args.phi0, eps_c_ext)
    collapse_report(curves, eps_c, eps_c_ext)
    # The collapse's sensitivity to the definition of ε_c,ext: H_S/H = ½, and the paper's.
    if ext and args.eps_c_ext is None and math.isfinite(ext["half_stretch"]):
        collapse_report(curves, predicted_critical_strains(rope_db, args.phi0,
                                                           ext["half_stretch"]),
                        ext["half_stretch"])
    paper_eps_c = predicted_critical_strains(rope_db, args.phi0, 0.3)
    collapse_report(curves, paper_eps_c, 0.3)
    rheology_figures = plot.rheology_figures
    ext_lines = None if not ext else dict(inflection=ext["inflection"],
                                          half_stretch=ext["half_stretch"])
    # The paper's G (finite differences) where it was measured; the linear-response G
    # of every curve (all protocols record it) in a second set.
    paper = [r for r in rows if str(r.get("method", "")).startswith("finite-difference")]
    if paper:
        written += rheology_figures(paper, args.figures, eps_c=eps_c or None,
                                    eps_c_ext=ext_lines, merge=MERGE,
                                    prefix=args.prefix + f"fiber3d_L{args.L}_")
    written += rheology_figures(rows, args.figures, eps_c=eps_c or None, eps_c_ext=ext_lines,
                                modulus="G_hessian", merge=MERGE,
                                prefix=args.prefix + f"fiber3d_L{args.L}_linear_")
    if grown:  # the builder's default above φ0 = 0.3, for comparison
        written += rheology_figures(grown, args.figures, merge=MERGE,
                                    prefix=args.prefix + f"fiber3d_L{args.L}_grown_")
    for db, prefix in ((series_db, f"fiber3d_L{args.L_series}_"),
                       (fiber2d_db, f"fiber2d_L{args.L_2d}_")):
        if os.path.exists(db):
            written += rheology_figures(store.read_rows(db, model="fiber"), args.figures,
                                        prefix=args.prefix + prefix)
    written += snapshots(fig4_db, args)
    for path in written:
        print(f"wrote {path}")
    return written


def snapshots(db, args):
    """Fig. 3-style pictures from the stored states of the two largest φ0: the network as
    built and at the last compression step (whole cell and a middle slab), rebuilt from
    the row's seed. Per φ0 the lowest seed whose row the composite's current code wrote
    (:meth:`asestiff.store.TaskSchema.current`; an older minor version grew another
    network from the seed), the equilibrated placement first."""
    from asestiff import fiber_network, plot

    written = []
    # The same rows in the same order from both reads.
    rows = store.read_rows(db, model="fiber", L=args.L, branch="compression")
    finals = store.read_atoms(db, model="fiber", L=args.L, branch="compression")
    schema = store.FIBER_SCHEMA
    for phi0 in sorted({r["phi0"] for r in rows if r["phi0"] > 0})[-2:]:
        chosen = [(r, a) for r, a in zip(rows, finals) if r["phi0"] == phi0
                  and schema.current(r)]
        if not chosen:
            print(f"note: no Fig. 3 pictures for phi0 = {phi0:g}: no compression row of the "
                  f"composite's code {schema.code_version()} (older versions grew other "
                  "networks from the seeds)")
            continue
        chosen.sort(key=lambda pair: (placement_of(pair[0]) != "equilibrated", pair[0]["seed"]))
        row, final = chosen[0]
        built = fiber_network(z=row["z"], phi0=phi0, L=args.L, dim=row["dim"], seed=row["seed"],
                              kappa=row["kappa"], attached=row["attached"],
                              placement=placement_of(row))
        if len(built) != len(final):
            print(f"note: no Fig. 3 pictures for phi0 = {phi0:g}: seed {row['seed']} rebuilds "
                  f"{len(built)} atoms, its row has {len(final)}")
            continue
        built.calc.set_reference(built)  # the shifts belong to the built positions
        frame = built.copy()
        frame.calc = built.calc
        frame.set_cell(final.cell, scale_atoms=False)
        frame.positions[:] = final.positions
        eps_last = float(np.min(row["data"]["steps"]["eps"]))
        stem = os.path.join(args.figures, f"{args.prefix}fiber3d_L{args.L}_phi{phi0:g}_fig3")
        print(f"Fig. 3 pictures for phi0 = {phi0:g}: seed {row['seed']}, asestiff "
              f"{row.get('version')}, eps = 0 and {eps_last:g}")
        written.append(plot.network_snapshots([built, frame], [0.0, eps_last], stem + ".png"))
        written.append(plot.network_snapshots([built, frame], [0.0, eps_last],
                                              stem + "_slab.png", slab=(0.35, 0.65)))
    return written


def collapse_report(curves, eps_c, eps_c_ext):
    """How well ε/ε_c(φ0) collapses two features of the compression curves: the minimum
    of G (where there is one) and the first strain with H_S/H ≥ ½ (linear interpolation)."""
    if not eps_c:
        return
    print("predicted eps_c(phi0, z = 4) at lambda_c = 1 + %.3f: %s" % (
        eps_c_ext, ", ".join(f"{k:g}: {v:.3f}" for k, v in sorted(eps_c.items()))))
    minima, halves = [], []
    for c in curves:
        if c["phi0"] not in eps_c:
            continue
        e_min, _, interior = analysis.softening_minimum(c["eps"], c["G"])
        name = f"{c['phi0']:g}/s{c['seed']}"
        if interior:
            minima.append((e_min, eps_c[c["phi0"]], name))
        # H_S/H = ½ under compression: the extension routine on the mirrored branch.
        back = c["eps"] <= 0
        half = analysis.critical_extension_strain(-c["eps"][back], np.ones(back.sum()),
                                                  c["stretch_fraction"][back])["half_stretch"]
        if math.isfinite(half):
            halves.append((-half, eps_c[c["phi0"]], name))
    for name, pairs in (("minimum of G", minima), ("H_S/H = 1/2", halves)):
        if not pairs:
            print(f"  {name}: no curve has one within its strains (nothing to collapse)")
            continue
        values = ", ".join(f"{who} {e:.3f} ({e / c:.2f})" for e, c, who in pairs)
        if len(pairs) < 2:
            print(f"  {name}: phi0/seed eps (eps/eps_c) = {values}; one curve: no spread")
            continue
        spread = analysis.collapse_spread([p[0] for p in pairs], [p[1] for p in pairs])
        print(f"  {name}: phi0/seed eps (eps/eps_c) = {values}; relative spread "
              f"{spread['spread_eps']:.2f} in eps, {spread['spread_scaled']:.2f} in eps/eps_c")


def placement_of(row):
    """How a row's inclusions were placed (rows before the key existed: the 'auto' rule)."""
    from asestiff.structures.inclusions import PHI_RSA

    if "placement" in row:
        return row["placement"]
    return "rsa" if row["phi0"] <= PHI_RSA[row["dim"]] else "growth"


def table(curves):
    """Per curve: G0, the softening minimum, ε_c,ext (extension), convergence."""
    print(f"{'phi0':>5} {'seed':>4} {'G0':>10} {'eps_min':>8} {'G_min':>10} {'eps_jam':>8} "
          f"{'inflect':>8} {'HS=1/2':>7} {'max l/l0':>8} {'conv':>5}")
    for c in curves:
        e_min, g_min, interior = analysis.softening_minimum(c["eps"], c["G"])
        ext = analysis.critical_extension_strain(c["eps"], c["G"], c["stretch_fraction"])
        jam = "-" if c["eps_jam"] is None else f"{c['eps_jam']:.3f}"
        conv = bool(np.all(c["converged"]) and np.all(c["G_converged"]))
        print(f"{c['phi0']:5.2f} {c['seed']:4d} {c['G0']:10.3e} "
              f"{(f'{e_min:.3f}' if interior else 'none'):>8} {g_min:10.3e} {jam:>8} "
              f"{ext['inflection']:8.3f} {ext['half_stretch']:7.3f} "
              f"{np.nanmax(c['max_stretch']):8.3f} {str(conv):>5}")


if __name__ == "__main__":
    main()
