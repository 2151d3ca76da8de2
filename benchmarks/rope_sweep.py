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
"""

import argparse
import json

import numpy as np

from asestiff.protocols import PhaseDiagram
from asestiff.store import read_rows

REFERENCE = dict(d_eps=-0.005, fmax=1e-9, decide=False, floppy_fraction=1e-2, refine=0)
CONFIGS = {
    "ref": REFERENCE,
    "paper (d 0.01, full relax)": dict(d_eps=-0.01, fmax=1e-9, decide=False,
                                       floppy_fraction=1e-2, refine=0),
    "d 0.01 decide C=10": dict(d_eps=-0.01, refine=0, decide_safety=10.0),
    "d 0.01 decide C=1": dict(d_eps=-0.01, refine=0, decide_safety=1.0),
    "d 0.01 C=1 coarsen 4": dict(d_eps=-0.01, refine=0, decide_safety=1.0, coarsen=4),
    "d 0.01 C=1 coarsen 4 refine 4": dict(d_eps=-0.01, refine=4, decide_safety=1.0, coarsen=4),
    "d 0.02 C=1 coarsen 2 refine 4": dict(d_eps=-0.02, refine=4, decide_safety=1.0, coarsen=2),
    "d 0.005 C=1 coarsen 4": dict(d_eps=-0.005, refine=0, decide_safety=1.0, coarsen=4),
    "d 0.01 C=1 fmax 1e-8": dict(d_eps=-0.01, refine=0, decide_safety=1.0, fmax=1e-8),
}
CASES = {"3d": (3, 1000, (0.2, 0.4)), "2d": (2, 900, (0.4, 0.7))}


def run(db, cases, seeds, workers, configs):
    for case in cases:
        dim, n, phi0s = CASES[case]
        for name in configs:
            sweep = PhaseDiagram(dim, n, phi0s, samples=len(seeds), seed0=min(seeds), db=db,
                                 protocol=CONFIGS[name], workers=workers, progress=False)
            sweep.run()
            print(f"  {case} {name}: {sweep.n_done} run, {sweep.n_skipped} resumed "
                  f"({sweep.seconds:.0f} s)", flush=True)


def table(db, cases):
    rows = read_rows(db)
    by = {}
    for r in rows:
        by.setdefault((r["protocol"], r["dim"], r["phi0"], r["seed"]), r)
    print(f"\n{'case':4} {'configuration':32} {'s/sample':>9} {'mean|dεc|':>10} "
          f"{'max|dεc|':>9} {'mean|dεj|':>10} {'max|dεj|':>9} {'samples':>7}")
    for case in cases:
        dim, n, _ = CASES[case]
        ref_key = _protocol_json(REFERENCE)
        for name, protocol in CONFIGS.items():
            key = _protocol_json(protocol)
            secs, dc, dj = [], [], []
            for (p, d, phi0, seed), r in by.items():
                if p != key or d != dim:
                    continue
                ref = by.get((ref_key, d, phi0, seed))
                secs.append(r["seconds"])
                if ref is None:
                    continue
                dc.append(_diff(r.get("eps_c"), ref.get("eps_c")))
                dj.append(_diff(r.get("eps_j"), ref.get("eps_j")))
            if not secs:
                continue
            print(f"{case:4} {name:32} {np.mean(secs):9.1f} {_mean(dc):10.4f} {_max(dc):9.4f} "
                  f"{_mean(dj):10.4f} {_max(dj):9.4f} {len(secs):7d}")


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
    parser.add_argument("--fig2b-estimate", default=None, metavar="PROTOCOL_JSON",
                        help='e.g. \'{"d_eps": -0.01, "refine": 4, "coarsen": 4}\'')
    args = parser.parse_args(argv)
    if args.fig2b_estimate:
        fig2b_estimate(args.db, json.loads(args.fig2b_estimate), args.workers)
        return 0
    if not args.only_table:
        run(args.db, args.cases, args.seeds, args.workers, args.configs)
    table(args.db, args.cases)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
