"""How far ε_c and ε_j of a stored sweep move under a perturbation at the level of round-off.

Quasistatic paths are chaotic: a change that alters the iterates anywhere (another
CPU's rounding, a kernel summed in another order, an optimizer constant) can move
a transition by a strain step. This script measures that baseline on the samples
of a results database, so that a paired comparison of two protocols
(``rope_sweep.py --compare``) can be read against it. Each sample of the
reference database (3D/2D rope rows: dim, n, φ0, λ_c, seed and the row's
protocol) is rebuilt, checked against the row's ``sample`` digest, its initial
positions moved by ``amplitude`` × a unit normal per coordinate (random seed
1000 + the sample's seed; the ropes, rest lengths and digest stay the
packing's), and compressed again with the row's protocol, optionally changed by
``--protocol``. ``--amplitude 0 --protocol '{"floppy_fraction": 1}'`` is then a
plain paired run of another protocol.

Records go to a JSON-lines file, one per sample, so an interrupted run resumes.
Printed: per sample whether ε_c and ε_j moved, and in all how many moved, the
signed mean of the moves, and the CPU time against the reference rows'.

    python benchmarks/path_sensitivity.py REF.db OUT.jsonl [--amplitude 1e-11]
        [--protocol JSON] [--phi0 X ...] [--seeds S ...] [--workers 2]
"""

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from asestiff import UniaxialCompression, rope_packing
from asestiff.protocols.compression import sample_digest
from asestiff.store import read_rows


def _key(row):
    return (row["dim"], row["n"], round(row["phi0"], 6), round(row["lambda_c"], 6), row["seed"])


def rerun(task):
    """One sample: rebuilt, perturbed, compressed; returns the record (a dict)."""
    ref, amplitude, changes = task
    start = time.process_time()
    atoms = rope_packing(ref["dim"], ref["n"], ref["phi0"], ref["seed"],
                         lambda_c=ref["lambda_c"], mu=ref["mu"], mu_p=ref["mu_p"])
    digest = sample_digest(atoms)
    if digest != ref["sample"]:
        return dict(key=list(_key(ref)), error=f"sample digest {digest} != the row's "
                                                f"{ref['sample']} (another packing)")
    rng = np.random.default_rng(1000 + ref["seed"])
    atoms.positions += amplitude * rng.normal(size=atoms.positions.shape)
    protocol = dict(json.loads(ref["protocol"]), **changes)
    comp = UniaxialCompression(atoms, **protocol).run()
    return dict(key=list(_key(ref)), amplitude=amplitude, changes=changes,
                eps_c=comp.eps_c, eps_j=comp.eps_j, eps_c_certain=comp.eps_c_certain,
                eps_j_certain=comp.eps_j_certain, cpu=time.process_time() - start,
                ref_eps_c=ref["eps_c"], ref_eps_j=ref["eps_j"], ref_seconds=ref["seconds"])


def _moved(a, b):
    if a is None or b is None:
        return a is not b
    return abs(a - b) > 1e-9


def summary(records):
    """Print the per-sample moves and the totals of ``records``."""
    n = len(records)
    moved_c = [r for r in records if _moved(r["eps_c"], r["ref_eps_c"])]
    moved_j = [r for r in records if _moved(r["eps_j"], r["ref_eps_j"])]
    for r in sorted(records, key=lambda r: r["key"]):
        dim, size, phi0, lam, seed = r["key"]
        notes = [f"{q} {r['ref_' + q]:+.3f} -> {r[q]:+.3f}" for q in ("eps_c", "eps_j")
                 if _moved(r[q], r["ref_" + q]) and None not in (r[q], r["ref_" + q])]
        reached = [r[q + "_certain"] for q in ("eps_c", "eps_j") if r[q] is not None]
        certain = "certain" if all(reached) else "NOT certain"
        print(f"  dim {dim} N {size} phi0 {phi0:.3f} lambda_c {lam:.2f} seed {seed}: "
              f"{'; '.join(notes) or 'same'} ({certain})")
    signed = [r["eps_j"] - r["ref_eps_j"] for r in moved_j if None not in (r["eps_j"], r["ref_eps_j"])]
    cpu, ref = sum(r["cpu"] for r in records), sum(r["ref_seconds"] for r in records)
    print(f"{n} samples: eps_c moved in {len(moved_c)}, eps_j in {len(moved_j)} "
          f"(mean move {np.mean(signed) if signed else 0.0:+.4f}: "
          f"{sum(v > 0 for v in signed)} less compressed, {sum(v < 0 for v in signed)} more); "
          f"CPU {cpu:.0f} s against the rows' {ref:.0f} s (ratio {ref / max(cpu, 1e-9):.2f})")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("reference", help="results database of the reference sweep")
    parser.add_argument("out", help="JSON-lines file of the reruns (appended; resumes)")
    parser.add_argument("--amplitude", type=float, default=1e-11,
                        help="standard deviation of the displacement of each coordinate")
    parser.add_argument("--protocol", default="{}", help="protocol changes, JSON")
    parser.add_argument("--phi0", type=float, nargs="+", default=None)
    parser.add_argument("--seeds", type=int, nargs="+", default=None)
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args(argv)
    if not (np.isfinite(args.amplitude) and args.amplitude >= 0):
        raise SystemExit(f"--amplitude must be finite and >= 0, got {args.amplitude}")
    changes = json.loads(args.protocol)
    rows = [r for r in read_rows(args.reference) if r.get("eps_c") is not None
            and (args.phi0 is None or any(abs(r["phi0"] - p) < 1e-9 for p in args.phi0))
            and (args.seeds is None or r["seed"] in args.seeds)]
    done = {}
    if os.path.exists(args.out):
        with open(args.out) as f:
            for line in f:
                rec = json.loads(line)
                if rec.get("amplitude") == args.amplitude and rec.get("changes") == changes:
                    done[tuple(rec["key"])] = rec
    todo = [r for r in rows if _key(r) not in done]
    print(f"{len(rows)} samples, {len(done)} done, {len(todo)} to run "
          f"(amplitude {args.amplitude:g}, protocol changes {changes})", flush=True)
    with open(args.out, "a") as out, ProcessPoolExecutor(max(args.workers, 1)) as pool:
        for rec in pool.map(rerun, [(r, args.amplitude, changes) for r in todo]):
            if "error" in rec:
                print(f"  skipped {rec['key']}: {rec['error']}", flush=True)
                continue
            out.write(json.dumps(rec) + "\n")
            out.flush()
            done[tuple(rec["key"])] = rec
    summary([done[_key(r)] for r in rows if _key(r) in done])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
