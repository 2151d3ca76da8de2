"""Run time against error of the compression protocol (ε_c, ε_j), at paper size.

Each configuration of :class:`asestiff.UniaxialCompression` runs on the same
samples (same seeds → same packings) and is compared with a tight reference
(small strain step, every stressed state relaxed to fmax = 1e-9, floppy states
to H/V ≤ 1e-13). Printed per configuration: mean seconds per sample, and the
mean and largest |Δε_c|, |Δε_j| against the reference (best estimates:
refined values where refinement is on).

Results go to an ase.db database through :class:`asestiff.PhaseDiagram`
(one task per configuration and sample), so an interrupted benchmark resumes;
the table is computed from the database.

    python benchmarks/rope_sweep.py [--db results/rope_sweep.db] [--workers 1]
                                    [--cases 3d 2d] [--seeds 0] [--only-table]
    python benchmarks/rope_sweep.py --fig2b-estimate     # time of the whole Fig. 2b
    python benchmarks/rope_sweep.py --compare A.db B.db  # two sweeps, same samples
    python benchmarks/rope_sweep.py --profile A.db       # a sweep's time by step
"""

import argparse
import json

import numpy as np

from asestiff.protocols import PhaseDiagram
from asestiff.store import ROPE_SCHEMA, read_rows

REFERENCE = dict(d_eps=-0.005, fmax=1e-9, decide=False, floppy_fraction=1e-2, refine=0,
                 coarsen=1, refine_search="scan")


def _v03(**changes):
    """A 0.3 protocol: the CLI defaults (every parameter named) with ``changes``."""
    protocol = dict(d_eps=-0.01, fmax=1e-9, refine=0, decide=True, coarsen=4,
                    decide_safety=1.0, floppy_fraction=0.5, refine_search="bisect")
    protocol.update(changes)
    return protocol


# name -> (code version, protocol). Results depend on the code's minor version
# (asestiff.store.task_key); rows of 0.2 (written by 0.1.0, whose algorithms
# 0.2.0 kept) are shown from the database but can no longer be run. What changed in 0.3: decided-state stops only after ε_c (in 0.2
# also before, tested every 100 iterations), refinement by bisection (0.2: a
# scan). Rows of 0.2 name the parameters whose defaults changed (floppy_fraction
# 0.5, refine_search "scan", coarsen 1 before coarsening existed), so their
# task keys keep meaning what was run. The reference relaxes every state fully
# and refines nothing. Errors are against the reference of the same version on
# the same sample (the ``sample`` digest: 0.2's packing code grew other samples
# from the same seeds than 0.1.0, which wrote the 0.2 rows here).
_SCAN = dict(refine_search="scan")
_FF05 = dict(floppy_fraction=0.5, **_SCAN)
CONFIGS = {
    "ref": ("0.3", REFERENCE),
    "0.2 ref": ("0.2", REFERENCE),
    "0.2 paper (d 0.01, full relax)": ("0.2", dict(d_eps=-0.01, fmax=1e-9, decide=False,
                                                   floppy_fraction=1e-2, refine=0, coarsen=1,
                                                   **_SCAN)),
    "0.2 d 0.01 decide C=10": ("0.2", dict(d_eps=-0.01, refine=0, decide_safety=10.0,
                                           coarsen=1, **_FF05)),
    "0.2 d 0.01 decide C=1": ("0.2", dict(d_eps=-0.01, refine=0, decide_safety=1.0, coarsen=1,
                                          **_FF05)),
    "0.2 d 0.01 C=1 coarsen 4": ("0.2", dict(d_eps=-0.01, refine=0, decide_safety=1.0,
                                             coarsen=4, **_FF05)),
    "0.2 d 0.01 C=1 coarsen 4 refine 4": ("0.2", dict(d_eps=-0.01, refine=4,
                                                      decide_safety=1.0, coarsen=4, **_FF05)),
    "0.2 d 0.02 C=1 coarsen 2 refine 4": ("0.2", dict(d_eps=-0.02, refine=4,
                                                      decide_safety=1.0, coarsen=2, **_FF05)),
    "0.2 d 0.005 C=1 coarsen 4": ("0.2", dict(d_eps=-0.005, refine=0, decide_safety=1.0,
                                              coarsen=4, **_FF05)),
    "0.2 d 0.01 C=1 fmax 1e-8": ("0.2", dict(d_eps=-0.01, refine=0, decide_safety=1.0,
                                             fmax=1e-8, coarsen=1, **_FF05)),
    "d 0.01 coarsen 4 (default)": ("0.3", _v03()),
    "d 0.01 coarsen 8": ("0.3", _v03(coarsen=8)),
    "d 0.01 coarsen 4 ff 1": ("0.3", _v03(floppy_fraction=1.0)),
    "d 0.01 coarsen 8 ff 1": ("0.3", _v03(floppy_fraction=1.0, coarsen=8)),
    "d 0.01 coarsen 4 C=10": ("0.3", _v03(decide_safety=10.0)),
    "d 0.02 coarsen 2 refine 4": ("0.3", _v03(d_eps=-0.02, coarsen=2, refine=4)),
    "d 0.01 coarsen 4 refine 4": ("0.3", _v03(refine=4)),
}
CASES = {"3d": (3, 1000, (0.2, 0.4)), "2d": (2, 900, (0.4, 0.7))}


def run(db, cases, seeds, workers, configs):
    current = ROPE_SCHEMA.code_version()
    for case in cases:
        dim, n, phi0s = CASES[case]
        for name in configs:
            code, protocol = CONFIGS[name]
            if code != current:
                continue  # shown from the database only
            sweep = PhaseDiagram(dim, n, phi0s, samples=len(seeds), seed0=min(seeds), db=db,
                                 protocol=protocol, workers=workers, progress=False)
            sweep.run()
            print(f"  {case} {name}: {sweep.n_done} run, {sweep.n_skipped} resumed "
                  f"({sweep.seconds:.0f} s)", flush=True)


def table(db, cases):
    rows = read_rows(db)
    by = {}
    for r in rows:
        code = ".".join(str(r["version"]).split(".")[:2])
        if code in ("0.1", "0.2"):
            code = "0.2"  # the benchmark's 0.1.0 rows: the same algorithms as 0.2.0
        by.setdefault((code, r["protocol"], r["dim"], r["phi0"], r["seed"]), r)
    print(f"\n{'case':4} {'configuration':38} {'s/sample':>9} {'mean|dεc|':>10} "
          f"{'max|dεc|':>9} {'mean|dεj|':>10} {'max|dεj|':>9} {'samples':>7}")
    for case in cases:
        dim, n, _ = CASES[case]
        for name, (code, protocol) in CONFIGS.items():
            key = (code, _protocol_json(protocol))
            secs, dc, dj = [], [], []
            for (c, p, d, phi0, seed), r in by.items():
                if (c, p) != key or d != dim:
                    continue
                # the reference of the same code version, on the same sample
                ref = by.get((code, _protocol_json(REFERENCE), d, phi0, seed))
                secs.append(r["seconds"])
                if ref is None or r.get("sample") != ref.get("sample"):
                    continue
                dc.append(_diff(r.get("eps_c"), ref.get("eps_c")))
                dj.append(_diff(r.get("eps_j"), ref.get("eps_j")))
            if not secs:
                continue
            print(f"{case:4} {name:38} {np.mean(secs):9.1f} {_mean(dc):10.4f} {_max(dc):9.4f} "
                  f"{_mean(dj):10.4f} {_max(dj):9.4f} {len(secs):7d}")


def compare(db_a, db_b):
    """Paired comparison of two sweeps on the same samples (dim, phi0, lambda_c, seed).

    Prints, per (dim, φ0), the number of common samples, the mean CPU seconds of
    each and their ratio, and the mean and largest |Δε_c|, |Δε_j| of b against a;
    then, over all samples, the signed mean Δε_j (a bias), whether ε_c agrees
    where a's transition was certain, and how many transitions each run calls
    certain (rows of asestiff ≥ 0.4 say so). Rows whose ``sample`` digests
    differ are other packings (another code version grew them) and are left out.
    """
    def index(db):
        return {(r["dim"], r["phi0"], r["lambda_c"], r["seed"]): r for r in read_rows(db)}
    a, b = index(db_a), index(db_b)
    common = sorted(set(a) & set(b))
    other = [k for k in common if a[k].get("sample") != b[k].get("sample")]
    common = [k for k in common if k not in other]
    if other:
        print(f"left out {len(other)} pairs grown as other samples (sample digests differ)")
    if not common:
        raise SystemExit(f"no common samples in {db_a} and {db_b}")
    groups = {}
    for key in common:
        groups.setdefault(key[:3], []).append(key)
    print(f"\n{db_b} against {db_a} (same samples)")
    print(f"{'dim':>3} {'phi0':>5} {'lambda':>6} {'n':>3} {'s/sample a':>10} {'s/sample b':>10} "
          f"{'a/b':>5} {'mean|dεc|':>10} {'max|dεc|':>9} {'mean|dεj|':>10} {'max|dεj|':>9}")
    tot_a = tot_b = 0.0
    all_c, all_j = [], []
    for group, keys in sorted(groups.items()):
        sa = [a[k]["seconds"] for k in keys]
        sb = [b[k]["seconds"] for k in keys]
        dc = [_diff(b[k].get("eps_c"), a[k].get("eps_c")) for k in keys]
        dj = [_diff(b[k].get("eps_j"), a[k].get("eps_j")) for k in keys]
        tot_a, tot_b = tot_a + sum(sa), tot_b + sum(sb)
        all_c += dc
        all_j += dj
        print(f"{group[0]:3d} {group[1]:5.2f} {group[2]:6.2f} {len(keys):3d} {np.mean(sa):10.1f} "
              f"{np.mean(sb):10.1f} {np.mean(sa) / np.mean(sb):5.1f} {_mean(dc):10.4f} "
              f"{_max(dc):9.4f} {_mean(dj):10.4f} {_max(dj):9.4f}")
    print(f"all {len(common)} samples: {tot_a / 60:.1f} vs {tot_b / 60:.1f} CPU-minutes "
          f"(ratio {tot_a / tot_b:.2f}); mean|dεc| {_mean(all_c):.4f} (max {_max(all_c):.4f}), "
          f"mean|dεj| {_mean(all_j):.4f} (max {_max(all_j):.4f}); "
          f"ε_c identical in {sum(d < 1e-9 for d in all_c)}, ε_j in {sum(d < 1e-9 for d in all_j)}")
    signed = [b[k]["eps_j"] - a[k]["eps_j"] for k in common
              if a[k].get("eps_j") is not None and b[k].get("eps_j") is not None]
    if signed:
        print(f"ε_j of b − a: mean {np.mean(signed):+.4f} over {len(signed)} samples "
              f"({sum(v > 1e-9 for v in signed)} later/less compressed, "
              f"{sum(v < -1e-9 for v in signed)} more compressed)")
    for name, rows in (("a", a), ("b", b)):
        for which in ("eps_c", "eps_j"):
            flags = [rows[k].get(which + "_certain") for k in common
                     if rows[k].get(which) is not None]
            known = [f for f in flags if f is not None]
            if known:
                print(f"{name}: {which} certain in {sum(bool(f) for f in known)} of "
                      f"{len(flags)} samples")
    certain_c = [k for k in common if a[k].get("eps_c_certain")]
    if certain_c:
        same = sum(_diff(b[k].get("eps_c"), a[k].get("eps_c")) < 1e-9 for k in certain_c)
        print(f"ε_c identical where a's was certain: {same} of {len(certain_c)}")
        for k in certain_c:
            if _diff(b[k].get("eps_c"), a[k].get("eps_c")) >= 1e-9:
                print(f"  differs: {k}: a {a[k].get('eps_c')} b {b[k].get('eps_c')}")
    for k in common:
        for which in ("eps_c", "eps_j"):
            why = b[k].get(which + "_reason")
            if why:
                print(f"b not certain: {k} {why}")


def profile(db):
    """Where a sweep's time went, by step of the protocol, from its rows.

    Per (dim, φ0, λ_c), the mean seconds per sample: the packing
    (``seconds_packing``), the coarse steps before ε_c, the ε_c step, the coarse
    steps between ε_c and ε_j, the jamming step, the steps after it (per-step
    ``seconds``), and the rest of the row's time (the refinements' trials, the
    bracket's lower end made certain, the bookkeeping); then the totals and shares.
    """
    parts = ("packing", "before eps_c", "eps_c step", "eps_c->eps_j", "eps_j step", "after",
             "rest")
    groups = {}
    for r in read_rows(db):
        if r.get("model", "rope") != "rope" or r.get("eps_c_coarse") is None:
            continue
        eps, sec = r["data"]["eps"], r["data"]["seconds"]
        e_c, e_j = r["eps_c_coarse"], r.get("eps_j_coarse", -np.inf)
        near = (lambda a, b: np.isclose(a, b, rtol=0, atol=1e-9))
        steps = [sec[(eps > e_c) & ~near(eps, e_c)].sum(), sec[near(eps, e_c)].sum(),
                 sec[(eps < e_c) & (eps > e_j) & ~near(eps, e_c) & ~near(eps, e_j)].sum(),
                 sec[near(eps, e_j)].sum(), sec[(eps < e_j) & ~near(eps, e_j)].sum()]
        packing = r.get("seconds_packing", 0.0)
        row = [packing, *steps, r["seconds"] - packing - sum(steps)]
        groups.setdefault((r["dim"], r["phi0"], r["lambda_c"]), []).append(row)
    if not groups:
        raise SystemExit(f"no rope-model rows with an eps_c in {db}")
    print(f"{'dim':>3} {'phi0':>5} {'lambda':>6} {'n':>3} {'s/sample':>9} "
          + " ".join(f"{p:>12}" for p in parts))
    total = np.zeros(len(parts))
    for key, rows in sorted(groups.items()):
        rows = np.array(rows)
        total += rows.sum(axis=0)
        print(f"{key[0]:3d} {key[1]:5.2f} {key[2]:6.2f} {len(rows):3d} "
              f"{rows.sum(axis=1).mean():9.1f} " + " ".join(f"{v:12.1f}" for v in rows.mean(axis=0)))
    print(f"all {sum(len(v) for v in groups.values())} samples: {total.sum():.0f} s; "
          + ", ".join(f"{p} {v:.0f} s ({v / total.sum():.0%})" for p, v in zip(parts, total)))


def _protocol_json(protocol):
    from asestiff.store import canonical_json
    return canonical_json(protocol)


def _diff(a, b):
    if a is None and b is None:
        return 0.0
    if a is None or b is None:
        return np.inf  # one reached the transition, the other did not
    return abs(a - b)


def _mean(values):
    return float(np.mean(values)) if values else float("nan")


def _max(values):
    return float(np.max(values)) if values else float("nan")


def fig2b_estimate(db, protocol, workers):
    """Time one seed of every Fig. 2b point; the whole figure is 15× that / workers."""
    phi0s = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6)
    sweep = PhaseDiagram(3, 1000, phi0s, samples=1, db=db, protocol=protocol,
                         workers=workers, progress=True).run()
    rows = [r for r in read_rows(db, dim=3) if r["protocol"] == _protocol_json(protocol)]
    total = sum(r["seconds"] for r in rows)
    print(f"one seed of Fig. 2b: {total:.0f} s of CPU over {len(rows)} samples; "
          f"15 seeds on {workers or 'all'} workers ≈ {15 * total / (workers or 2) / 60:.0f} min")
    return sweep


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", default="results/rope_sweep.db")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--cases", nargs="+", default=["3d", "2d"], choices=sorted(CASES))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--only-table", action="store_true")
    parser.add_argument("--compare", nargs=2, metavar=("DB_A", "DB_B"),
                        help="paired comparison of two sweeps on the same samples "
                             "(e.g. a Fig. 2b database made by two versions)")
    parser.add_argument("--profile", default=None, metavar="DB",
                        help="where a sweep's time went, by step of the protocol")
    parser.add_argument("--fig2b-estimate", default=None, metavar="PROTOCOL_JSON",
                        help='e.g. \'{"d_eps": -0.01, "refine": 4, "coarsen": 4}\'')
    args = parser.parse_args(argv)
    if args.compare:
        compare(*args.compare)
        return 0
    if args.profile:
        profile(args.profile)
        return 0
    if args.fig2b_estimate:
        fig2b_estimate(args.db, json.loads(args.fig2b_estimate), args.workers)
        return 0
    if not args.only_table:
        run(args.db, args.cases, args.seeds, args.workers, args.configs)
    table(args.db, args.cases)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
