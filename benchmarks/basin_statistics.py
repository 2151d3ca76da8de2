"""Do two relaxation settings give the same G(ε) statistics? Paired curves, judged by spread.

Issue 27's basin policy. A quasistatic step of the composite can end in one of several
nearby minima, and round-off alone chooses (``benchmarks/RESULTS.md``), so a faster
setting cannot be asked to reproduce each curve; it must reproduce the *ensemble*. This
script runs the same samples (3D, z = 4, κ = 1e-4; φ0, L and seeds as given; both
branches; the linear-response G) under each setting of :data:`SETTINGS` (each a
``Rheology(relax=...)`` dict, so each its own task key) into one resumable database, then
compares, at every (φ0, branch, ε) that all samples reached, the distributions over
samples of log10(G/G0), H_S/H and Γ:

* **same minimum**: the fraction of paired (same seed) steps whose energies agree to 1e-9
  relative;
* **spread test**: z = (mean_B − mean_A) / sqrt((sd_A² + sd_B²)/n) per step and quantity;
  a setting passes when |z| < 2 at ≥ 95 % of the steps of every quantity (about what two
  draws from one ensemble give), and the table prints the largest |mean_B − mean_A| / sd.

    python benchmarks/basin_statistics.py --L 10 --seeds 0 6 --phi0 0 0.3 0.4 --workers 1
    python benchmarks/basin_statistics.py --report-only --db results/basin_L10.db
    python benchmarks/basin_statistics.py --L 10 --seeds 0 5 --phi0 0.2 0.4 --detached \
        --settings "0.9 + warm-up 3e-4" "0.9 + contact reach 3e-4"      # Fig. S12's relaxation

The run-time ratio of the settings (per-curve seconds, summed over the same samples) is
printed too, over the seeds whose two curves ran side by side (their run times overlap
or lie within :data:`SAME_RUN_GAP_HOURS`: one run, one load; how many seeds, in brackets).
"""

import argparse
import collections
import math
import os

import numpy as np

from asestiff import store
from asestiff.protocols.rheology import RheologySweep, run_rheology
from asestiff.protocols.sweep import SweepRunner

#: Relaxation settings compared (Rheology's ``relax``); the first is the reference.
SETTINGS = {
    "0.7 (mmd, float64)": dict(precon="exact", precon_order="mmd", precon_dtype="float64",
                               warmup_fmax=1e-4),
    "0.8 (metis, float32)": dict(precon="exact", precon_order="metis", precon_dtype="float32",
                                 warmup_fmax=1e-4),
    "0.8 + warm-up 3e-5": dict(precon="exact", precon_order="metis", precon_dtype="float32",
                               warmup_fmax=3e-5),
    "0.9 block-Jacobi stage": dict(precon_order="metis", precon_dtype="float32",
                                   precon="block", block_memory=20, warmup_fmax=1e-4),
    "0.9 block, memory 40": dict(precon_order="metis", precon_dtype="float32",
                                 precon="block", block_memory=40, warmup_fmax=1e-4),
    "0.9 + warm-up 3e-4": dict(precon_order="metis", precon_dtype="float32",
                               precon="block", block_memory=40, warmup_fmax=3e-4),
    "0.9 + contact reach 3e-4": dict(precon_order="metis", precon_dtype="float32",
                                     precon="block", block_memory=40, warmup_fmax=3e-4,
                                     contact_reach=3e-4),
}
#: What a stored ``relax`` that does not name ``precon`` ran with: the rows committed
#: before asestiff 0.9 made ``precon='block'`` the default (``data/basin/``) ran
#: ``precon='exact'``, and SETTINGS now name it, so such rows are read as its settings.
LEGACY_RELAX = dict(precon="exact")
#: Likewise the block stage's memory of rows that do not name it (before
#: ``block_memory`` was an option, it was 20).
LEGACY_BLOCK_MEMORY = 20
#: And the warm-up's end of rows that do not name it: 1e-4 until asestiff 0.9 made 3e-4
#: the default (every such row in ``data/basin/`` was written before; SETTINGS name it
#: now, so that a setting means the same relaxation whatever the default).
LEGACY_WARMUP_FMAX = 1e-4


def normalized(relax):
    """``relax`` with what its rows ran and it does not name (LEGACY_RELAX,
    LEGACY_WARMUP_FMAX, and LEGACY_BLOCK_MEMORY for the block stage)."""
    relax = dict(LEGACY_RELAX, **relax)
    relax.setdefault("warmup_fmax", LEGACY_WARMUP_FMAX)
    if relax["precon"] == "block":
        relax.setdefault("block_memory", LEGACY_BLOCK_MEMORY)
    return relax
BASE = dict(d_eps=0.025, eps_min=-0.35, eps_max=0.5, method=["hessian"])
EQUILIBRATED = {0.4: dict(placement="equilibrated", jam_fraction=0.95),
                0.5: dict(placement="equilibrated", jam_fraction=0.95, eps_min=-0.25)}


def protocol(phi0, branch, relax):
    out = dict(BASE, relax=dict(relax))
    extra = EQUILIBRATED.get(phi0, {})
    if branch == "extension":
        extra = {k: v for k, v in extra.items() if k == "placement"}
    out.update(extra)
    return out


def tasks(args):
    out = []
    for seed in range(*args.seeds):
        for phi0 in args.phi0:
            for branch in ("compression", "extension"):
                for name in args.settings:
                    sweep = RheologySweep([phi0], L=args.L, branches=(branch,), seed0=seed,
                                          db=":memory:", attached=not args.detached,
                                          protocol=protocol(phi0, branch, SETTINGS[name]))
                    out.extend(params for _, params in sweep.tasks())
    return out


def setting_of(row):
    import json

    relax = normalized(json.loads(row["protocol"]).get("relax", {}))
    for name, value in SETTINGS.items():
        if store.canonical_json(normalized(value)) == store.canonical_json(relax):
            return name
    return None


#: Two curves count as run side by side when their run times (the row's ctime back by its
#: ``seconds``) overlap or lie at most this many hours apart: only such pairs give a time
#: ratio, since the machine's load differs from run to run.
SAME_RUN_GAP_HOURS = 0.25


def _side_by_side(a, b):
    """True if the (start, end) hours ``a`` and ``b`` overlap or nearly touch."""
    return max(a[0], b[0]) - min(a[1], b[1]) < SAME_RUN_GAP_HOURS


def _written_at(db):
    """{row id: ctime in hours} of an ase.db store."""
    import ase.db

    with ase.db.connect(db) as con:
        return {row.id: row.ctime * 365.25 * 24 for row in con.select(include_data=False)}


def curves(db):
    """{(setting, phi0, branch, seed): {eps: (logG/G0, HS/H, Gamma, energy)}}, seconds and
    the hour each row was written."""
    out, seconds, written = {}, {}, {}
    ctime = _written_at(db)
    for row in store.read_rows(db, model="fiber"):
        name = setting_of(row)
        if name is None:
            continue
        steps = row["data"]["steps"] if "steps" in row["data"] else row["data"]
        eps = np.asarray(steps["eps"], float)
        G = np.asarray(steps["G_hessian"], float)
        ok = np.asarray(steps.get("G_hessian_converged", np.ones_like(G, bool)), bool)
        i0 = int(np.argmin(np.abs(eps)))
        G0 = G[i0]
        key = (name, row["phi0"], row["branch"], row["seed"])
        values = {}
        for i, e in enumerate(eps):
            if i == i0 or not ok[i] or not (G[i] > 0 and G0 > 0):
                continue
            values[round(float(e), 6)] = (math.log10(G[i] / G0),
                                          float(steps["stretch_fraction"][i]),
                                          float(steps["nonaffinity"][i]),
                                          float(steps["energy_density"][i]))
        out[key] = values
        seconds[key] = float(row.get("seconds", np.nan))
        end = ctime.get(row.get("id"), np.nan)
        written[key] = (end - seconds[key] / 3600.0, end)
    return out, seconds, written


def report(db, names):
    data, seconds, written = curves(db)
    ref = names[0]
    groups = sorted({(phi0, branch) for (_, phi0, branch, _) in data})
    print(f"\n{db}: {len(data)} curves")
    for name in names[1:]:
        print(f"\n## {name} against {ref}\n")
        print("| φ0 | branch | seeds | steps | same minimum | \\|z\\| < 2: log G/G0 | H_S/H | Γ "
              "| max \\|Δmean\\|/sd (log G, H_S/H, Γ) | time ratio (seeds run side by side) |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        verdicts = []
        for phi0, branch in groups:
            seeds = sorted(s for (n, p, b, s) in data if n == ref and p == phi0 and b == branch
                           and (name, p, b, s) in data)
            if len(seeds) < 3:
                continue
            a = [data[(ref, phi0, branch, s)] for s in seeds]
            b = [data[(name, phi0, branch, s)] for s in seeds]
            common = sorted(set.intersection(*(set(c) for c in a + b)))
            same, total = 0, 0
            passes, counted, worst = np.zeros(3), np.zeros(3), np.zeros(3)
            for e in common:
                va = np.array([c[e] for c in a])
                vb = np.array([c[e] for c in b])
                same += int(np.sum(np.abs(va[:, 3] - vb[:, 3]) <= 1e-9 * np.abs(va[:, 3])))
                total += len(seeds)
                n = len(seeds)
                for q in range(3):
                    if not (np.all(np.isfinite(va[:, q])) and np.all(np.isfinite(vb[:, q]))):
                        continue  # e.g. Γ without inclusions
                    counted[q] += 1
                    sa, sb = va[:, q].std(ddof=1), vb[:, q].std(ddof=1)
                    diff = vb[:, q].mean() - va[:, q].mean()
                    se = math.sqrt((sa**2 + sb**2) / n)
                    z = 0.0 if se == 0 and diff == 0 else (abs(diff) / se if se else math.inf)
                    passes[q] += z < 2
                    spread = max(math.sqrt(0.5 * (sa**2 + sb**2)), 1e-300)
                    worst[q] = max(worst[q], abs(diff) / spread if diff else 0.0)
            frac = np.where(counted > 0, passes / np.maximum(counted, 1), np.nan)
            verdicts.append(bool(np.all((frac >= 0.95) | np.isnan(frac))))
            paired = [s for s in seeds if _side_by_side(written[(ref, phi0, branch, s)],
                                                         written[(name, phi0, branch, s)])]
            ta = sum(seconds[(ref, phi0, branch, s)] for s in paired)
            tb = sum(seconds[(name, phi0, branch, s)] for s in paired)
            ratio = f"{ta / tb:.2f}× ({len(paired)} of {len(seeds)})" if paired else "— (0)"
            print(f"| {phi0:g} | {branch} | {len(seeds)} | {len(common)} | "
                  f"{same}/{total} | " + " | ".join("—" if np.isnan(f) else f"{f:.0%}"
                                                    for f in frac) + " | "
                  f"{worst[0]:.2f}, {worst[1]:.2f}, {worst[2]:.2f} | {ratio} |")
        if verdicts:
            print(f"\nverdict: {'PASS' if all(verdicts) else 'FAIL'} "
                  f"({sum(verdicts)} of {len(verdicts)} groups)")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--L", type=int, default=10)
    p.add_argument("--phi0", type=float, nargs="+", default=[0.0, 0.3, 0.4])
    p.add_argument("--seeds", type=int, nargs=2, default=[0, 6], metavar=("FIRST", "STOP"))
    p.add_argument("--settings", nargs="+", default=list(SETTINGS))
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--db", default=None)
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--detached", action="store_true",
                   help="detached inclusions (Fig. S12's composites) instead of attached")
    args = p.parse_args(argv)
    db = args.db or os.path.join(
        "results", f"basin_L{args.L}{'_detached' if args.detached else ''}.db")
    os.makedirs(os.path.dirname(os.path.abspath(db)), exist_ok=True)
    if not args.report_only:
        runner = SweepRunner(run_rheology, tasks(args), db, store.FIBER_SCHEMA,
                             workers=args.workers, progress=True, name="basin statistics",
                             keep_atoms=False)
        runner.run()
    report(db, args.settings)


if __name__ == "__main__":
    main()
