"""Is dε = 0.025 fine enough for Fig. 4? Paired curves at dε = 0.01, judged by the sample spread.

Issue 26 allows Fig. 4's step of 0.025 instead of the paper's 0.01 if a paired comparison
on ≥ 3 samples shows that G/G0 and the transition strains agree within the sample spread.
This script runs the same samples as the Fig. 4 store (tutorial 4's construction and
protocol: 3D, L = 15, z = 4, κ = 1e-4, both branches, the linear-response G) with
dε = 0.01 into its own store, then compares them, seed by seed, with the dε = 0.025 curves
of ``data/fig4/fiber3d_L15_fig4.db``:

* **G/G0**: at every strain both grids hold (multiples of 0.05) and all samples reached,
  the paired difference Δ = log10(G/G0) at 0.01 − at 0.025; the table gives the
  largest |mean Δ| and the largest |Δ| of one seed, each over the sample standard
  deviation of log10(G/G0) at that strain (over the seeds of the Fig. 4 store: the
  spread the figure's bands show), the fraction of strains with |mean Δ| < sd, and the
  largest paired t = mean Δ / (sd of Δ / √pairs) (a shift beyond the pairs' own noise:
  with 3 pairs |t| > 4.3 is 5 % significant).
* **transition strains**: under compression the minimum of G (``softening_minimum``)
  and H_S/H = ½; under extension ε_c,ext (the inflection of log G) and H_S/H = ½
  (``critical_extension_strain``): per seed, the two grids' values, their difference,
  and the sample sd of the dε = 0.025 values.

A step size passes where |mean Δ| < sd at ≥ 95 % of the strains and every transition
strain's mean paired difference is below its sample sd (below half the coarse step where
the samples' spread is smaller than that: a spread the coarse grid cannot resolve;
flagged "grid-limited"), with the same samples showing it on both grids. A transition
that fewer than three samples show is not tested.

    python benchmarks/step_size.py --phi0 0.4 0.2 --seeds 0 3 --workers 2
    python benchmarks/step_size.py --report-only
"""

import argparse
import importlib.util
import math
import os
from pathlib import Path

import numpy as np

from asestiff import analysis, store
from asestiff.protocols.rheology import run_rheology
from asestiff.protocols.sweep import SweepRunner

ROOT = Path(__file__).resolve().parents[1]


def _tutorial():
    path = ROOT / "tutorials" / "04_fig4_statistics.py"
    spec = importlib.util.spec_from_file_location("fig4_statistics", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


FIG4 = _tutorial()
#: Fig. 4's protocol at the paper's step (the linear G only: the ±dγ G costs as much again).
FINE = dict(FIG4.PROTOCOL, d_eps=0.01)
DB = os.path.join("data", "fig4", "fiber3d_L15_deps001.db")
COARSE = FIG4.PROTOCOL["d_eps"]


#: The first ±0.05 of strain with a finer first segment (Rheology's fine_d_eps/fine_until):
#: steps of 0.0025 to |ε| = 0.025, then 0.025 and 0.05; where φ0 ≥ 0.4 puts its transitions.
FIRST = dict(FIG4.PROTOCOL, eps_min=-0.05, eps_max=0.05, fine_d_eps=0.0025, fine_until=0.025)
FIRST_DB = os.path.join("data", "fig4", "fiber3d_L15_first_step.db")


def tasks(phi0s, seeds, L=15, base=FINE):
    return FIG4.tasks(phi0s, seeds, 0, L, base=base)


def first_step_report(first_db, fine_db, coarse_db):
    """The transition strains of the fine first segment beside those of dε = 0.01 and
    0.025, seed by seed."""
    first = {k: v for k, v in curves(first_db, 0.025, fine_start=True).items()}
    fine, coarse = curves(fine_db, 0.01), curves(coarse_db, 0.025)
    print(f"\n{first_db}: {len(first)} branches with steps of 0.0025 to |ε| = 0.025\n")
    print("| φ0 | branch | transition | steps of 0.0025 (seeds) | dε = 0.01 | dε = 0.025 |")
    print("|---|---|---|---|---|---|")
    for phi0, branch in sorted({(p, b) for (p, b, _) in first}):
        seeds = sorted(s for (p, b, s) in first if (p, b) == (phi0, branch))
        rows = {}
        for label, store_ in (("first", first), ("fine", fine), ("coarse", coarse)):
            rows[label] = [transitions(branch, *store_[(phi0, branch, s)])
                           if (phi0, branch, s) in store_ else None for s in seeds]
        for name in rows["first"][0]:
            cells = [", ".join("—" if t is None else f"{t[name]:+.4f}" for t in rows[label])
                     for label in ("first", "fine", "coarse")]
            print(f"| {phi0:g} | {branch} | {name} | " + " | ".join(cells) + " |")


def curves(db, d_eps, fine_start=False):
    """{(phi0, branch, seed): (eps, log10 G/G0, H_S/H)} of the L = 15 curves of step
    ``d_eps`` (:func:`asestiff.analysis.rheology_curves`: unconverged G masked, a sample
    counted once), split at ε = 0 into its branches; with ``fine_start`` those with a
    finer first segment, else those without."""
    out = {}
    if not os.path.exists(db):
        return out
    for c in analysis.rheology_curves(store.read_rows(db, model="fiber")):
        protocol = analysis.protocol_of(c)
        if not math.isclose(protocol.get("d_eps", 0.0), d_eps) or c["L"] != 15 \
                or "G_hessian" not in c or ("fine_d_eps" in protocol) != fine_start:
            continue
        eps, G = np.asarray(c["eps"], float), np.asarray(c["G_hessian"], float)
        i0 = int(np.argmin(np.abs(eps)))
        with np.errstate(divide="ignore", invalid="ignore"):
            log_g = np.where(G > 0, np.log10(G / G[i0]), np.nan)
        hs = np.asarray(c["stretch_fraction"], float)
        for branch, keep in (("compression", eps <= 0), ("extension", eps >= 0)):
            if np.count_nonzero(keep) > 1:
                out[(c["phi0"], branch, c["seed"])] = (eps[keep], log_g[keep], hs[keep])
    return out


def transitions(branch, eps, log_g, hs):
    """The transition strains of one branch (compression: ε of the minimum of G and of
    H_S/H = ½, read on |ε|; extension: ε_c,ext and H_S/H = ½)."""
    G = 10.0 ** log_g
    if branch == "compression":
        e_min, _, interior = analysis.softening_minimum(eps, G)
        half = analysis.critical_extension_strain(-eps, G, hs)["half_stretch"]
        return {"ε(G min)": e_min if interior else np.nan, "ε(H_S/H = ½)": -half}
    ext = analysis.critical_extension_strain(eps, G, hs)
    return {"ε_c,ext": ext["inflection"], "ε(H_S/H = ½)": ext["half_stretch"]}


def report(fine_db, coarse_db):
    fine, coarse = curves(fine_db, 0.01), curves(coarse_db, 0.025)
    groups = sorted({(p, b) for (p, b, _) in fine})
    print(f"\n{fine_db}: {len(fine)} curves at dε = 0.01; {coarse_db}: {len(coarse)} at 0.025")
    print("\n| φ0 | branch | pairs | strains | \\|mean Δ\\| < sd | max \\|mean Δ\\|/sd | "
          "max \\|Δ\\|/sd (one seed) | max paired \\|t\\| | seeds in sd |")
    print("|---|---|---|---|---|---|---|---|---|")
    verdicts, rows_t = [], []
    for phi0, branch in groups:
        seeds = sorted(s for (p, b, s) in fine if (p, b) == (phi0, branch)
                       and (p, b, s) in coarse)
        spread_seeds = sorted(s for (p, b, s) in coarse if (p, b) == (phi0, branch))
        if not seeds:
            continue

        def at(curve, e):
            eps, log_g, _ = curve
            k = np.flatnonzero(np.abs(eps - e) < 1e-6)
            return log_g[k[0]] if len(k) else np.nan

        grid = [round(0.05 * k, 4) * (1 if branch == "extension" else -1) for k in range(1, 11)]
        counted = passed = 0
        worst_mean = worst_one = worst_t = 0.0
        for e in grid:
            d = np.array([at(fine[(phi0, branch, s)], e) - at(coarse[(phi0, branch, s)], e)
                          for s in seeds])
            pool = np.array([at(coarse[(phi0, branch, s)], e) for s in spread_seeds])
            pool = pool[np.isfinite(pool)]
            if not np.all(np.isfinite(d)) or len(pool) < 3:
                continue
            sd = pool.std(ddof=1)
            counted += 1
            passed += abs(d.mean()) < sd
            worst_mean = max(worst_mean, abs(d.mean()) / sd)
            worst_one = max(worst_one, np.abs(d).max() / sd)
            if len(d) > 1 and d.std(ddof=1) > 0:  # paired t: is the shift beyond its noise?
                worst_t = max(worst_t, abs(d.mean()) / (d.std(ddof=1) / math.sqrt(len(d))))
        ok = counted > 0 and passed >= 0.95 * counted
        print(f"| {phi0:g} | {branch} | {len(seeds)} | {counted} | {passed}/{counted} | "
              f"{worst_mean:.2f} | {worst_one:.2f} | {worst_t:.2f} | {len(spread_seeds)} |")
        # transition strains
        tf = [transitions(branch, *fine[(phi0, branch, s)]) for s in seeds]
        tc = [transitions(branch, *coarse[(phi0, branch, s)]) for s in seeds]
        pool = [transitions(branch, *coarse[(phi0, branch, s)]) for s in spread_seeds]
        for name in tf[0]:
            a = np.array([t[name] for t in tf])
            b = np.array([t[name] for t in tc])
            pool_t = np.array([t[name] for t in pool])
            pool_t = pool_t[np.isfinite(pool_t)]
            both = np.isfinite(a) & np.isfinite(b)
            if len(pool_t) < 3 or not np.any(both):
                verdict = "not resolved"  # fewer than three samples show it: no test
                sd = np.nan
            else:
                sd = pool_t.std(ddof=1)
                shift = abs((a[both] - b[both]).mean())
                # A spread below the coarse grid's resolution (all samples in one step)
                # is no spread: there the tolerance is half the coarse step.
                tol = max(sd, COARSE / 2) if sd < COARSE / 2 else sd
                agree = shift < tol and np.array_equal(np.isfinite(a), np.isfinite(b))
                verdict = ("agree" if agree else "differ") + (" (grid-limited)" if sd < COARSE / 2
                                                              else "")
                ok = ok and agree
            rows_t.append(f"| {phi0:g} | {branch} | {name} | "
                          + ", ".join(f"{x:+.3f}" for x in a) + " | "
                          + ", ".join(f"{x:+.3f}" for x in b) + " | "
                          + (f"{np.mean(a[both] - b[both]):+.3f}" if np.any(both) else "—")
                          + f" | {sd:.3f} ({len(pool_t)}) | {verdict} |")
        verdicts.append(ok)
    print("\n| φ0 | branch | transition | dε = 0.01 (seeds) | dε = 0.025 | mean Δ | "
          "sd at 0.025 (seeds) | |")
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(rows_t))
    if verdicts:
        print(f"\nverdict: {'PASS' if all(verdicts) else 'FAIL'} "
              f"({sum(verdicts)} of {len(verdicts)} groups)")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--phi0", type=float, nargs="+", default=[0.4, 0.2])
    p.add_argument("--seeds", type=int, nargs=2, default=[0, 3], metavar=("FIRST", "STOP"))
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--db", default=DB, help="the dε = 0.01 store")
    p.add_argument("--reference", default=FIG4.DB, help="the dε = 0.025 store (Fig. 4's)")
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--first-step", action="store_true",
                   help=f"run the first ±0.05 with steps of 0.0025 to |eps| = 0.025 into "
                        f"{FIRST_DB} and compare its transitions with both grids'")
    args = p.parse_args(argv)
    if args.first_step:
        if not args.report_only:
            os.makedirs(os.path.dirname(os.path.abspath(FIRST_DB)), exist_ok=True)
            SweepRunner(run_rheology, tasks(args.phi0, range(*args.seeds), base=FIRST),
                        FIRST_DB, store.FIBER_SCHEMA, workers=args.workers, progress=True,
                        name="first step", keep_atoms=False).run()
        first_step_report(FIRST_DB, args.db, args.reference)
        return
    if not args.report_only:
        os.makedirs(os.path.dirname(os.path.abspath(args.db)), exist_ok=True)
        runner = SweepRunner(run_rheology, tasks(args.phi0, range(*args.seeds)), args.db,
                             store.FIBER_SCHEMA, workers=args.workers, progress=True,
                             name="step size", keep_atoms=False)
        runner.run()
    report(args.db, args.reference)


if __name__ == "__main__":
    main()
