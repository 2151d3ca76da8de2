"""Tutorial 1 — the rope model, from a fresh install to the phase diagrams.

Reproduces the rope-model results of Shivers et al. (Fig. 2a–c, the 2D
Fig. S1 and the ε_c(φ0, λ_c) family of Fig. S3): repulsive particles tied to
their Delaunay neighbours by rope-like springs, compressed quasistatically;
ε_c (tension propagates) and ε_j (jamming) against the initial volume
fraction φ0 and the slack extension λ_c.

    python tutorials/01_rope_model.py --quick     # ~1 min: small systems, 2 seeds
    python tutorials/01_rope_model.py             # paper sizes, 15 seeds (hours)

Part 1 writes each pictured state (Fig. 2a) as a GSD file with its ropes
(``snapshot_*.gsd``; OVITO opens it) and draws the PNG from that file, so
``asestiff plot --db FILE.gsd`` draws it again anywhere. The full mode writes
its databases to ``results/`` and resumes when rerun:
finished samples are skipped, so it can be stopped and restarted at will,
or spread over a dask cluster (``--scheduler tcp://host:8786``).
"""

import argparse
import os
import sys

import numpy as np

import asestiff
from asestiff import UniaxialCompression, rope_packing
from asestiff.export import write_gsd
from asestiff.protocols import PhaseDiagram

# The sweeps of the paper: φ0 grids for 3D (Fig. 2b) and 2D (Fig. S1).
PHI0_3D = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6)
PHI0_2D = (0.1, 0.2, 0.3, 0.4, 0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8)
# The lambda_c sweeps: Fig. 2c is the 3D phi0 = 0.5 slice; Fig. S3 the families.
LAMBDA_C = (1.0, 1.05, 1.1, 1.15, 1.2, 1.25, 1.3, 1.4, 1.5)
PHI0_LAMBDA_3D = (0.5, 0.4, 0.3)
PHI0_LAMBDA_2D = (0.8, 0.7, 0.6)
# The protocol of the production runs: every parameter named, the same dict as the
# CLI's defaults (same dict → same task keys → `asestiff phase-diagram` resumes it).
# Chosen with benchmarks/rope_sweep.py: paper resolution dε = 0.01 for both ε_c and
# ε_j, steps of 4 dε between them (ε_j refined back to dε by bisection), decided-state
# stops (C = 1) once ε_c is known, floppy relaxations ended at H/V ≤ 0.5 × 1e-11; the
# states that decide ε_c and ε_j relaxed until their classification is certain.
PROTOCOL = dict(d_eps=-0.01, fmax=1e-9, refine=0, decide=True, coarsen=4, decide_safety=1.0,
                floppy_fraction=0.5, refine_search="bisect",
                certain=True, settle_iter=5_000_000, bracket=True)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small systems, a minute")
    parser.add_argument("--outdir", default=None, help="figures and databases")
    parser.add_argument("--workers", type=int, default=None, help="local processes")
    parser.add_argument("--scheduler", default=None, help="dask scheduler address")
    parser.add_argument("--samples", type=int, default=None, help="seeds per phi0")
    parser.add_argument("--snapshots-only", action="store_true",
                        help="only part 1 (Fig. 2a-style snapshots), no sweeps")
    args = parser.parse_args(argv)
    quick = args.quick
    outdir = args.outdir or ("tutorial-quick" if quick else "results")
    os.makedirs(outdir, exist_ok=True)
    print(f"asestiff {asestiff.__version__}, tutorial 1 ({'quick' if quick else 'full'}) → {outdir}/")

    # 1. Fig. 2a: samples compressed to ε = −0.3 — floppy at φ0 = 0.15, rope-stretched
    #    (tension propagates, not yet jammed) at φ0 = 0.3. Taut ropes are drawn blue.
    from asestiff import plot

    cases = [(2, 60, 0.7, -0.1)] if quick else [(3, 1000, 0.15, -0.3), (3, 1000, 0.3, -0.3),
                                                (2, 900, 0.6, -0.15)]
    for dim, n, phi0, eps_max in cases:
        atoms = rope_packing(dim, n, phi0, seed=0)
        print(f"sample: {dim}D, N = {n}, phi0 = {phi0}, {len(atoms.calc.ropes)} ropes, "
              f"grown in {atoms.info['packing']['iterations']} L-BFGS iterations")
        traj = os.path.join(outdir, f"compression_{dim}d_phi{phi0}.extxyz")
        comp = UniaxialCompression(atoms, d_eps=-0.01, eps_max=eps_max, refine=4,
                                   trajectory=traj).run()
        h = comp.steps["energy_density"][-1]
        print(f"  at eps = {eps_max}: H/V = {h:.2e} ({'stressed' if h > 1e-11 else 'floppy'}), "
              f"eps_c = {'none' if comp.eps_c is None else f'{comp.eps_c:.4g}'}, "
              f"{comp.seconds:.1f} s; view: ase gui {traj}")
        # The state with its ropes as a GSD file (OVITO opens it too); the picture is
        # drawn from that file, so the committed one (data/pictures/) draws it again.
        state = os.path.join(outdir, f"snapshot_{dim}d_phi{phi0}.gsd")
        write_gsd(state, atoms, info={"eps": eps_max})
        for path in plot.state_pictures(state, outdir, source=os.path.basename(state)):
            print(f"  wrote {path} (from {state})")

    if args.snapshots_only:
        return 0

    # 2. Phase diagrams: sweeps over phi0 and seeds into ase.db databases.
    sweeps = []
    # 3. lambda_c sweeps (Fig. 2c, Fig. S3): the same, over the slack extension.
    if quick:
        samples = args.samples or 2
        protocol = dict(PROTOCOL, d_eps=-0.02, refine=4, coarsen=1)
        sweeps.append((2, 60, (0.6, 0.7, 0.8), (1.0,), os.path.join(outdir, "rope2d.db"),
                       protocol))
        sweeps.append((3, 60, (0.3, 0.5), (1.0,), os.path.join(outdir, "rope3d.db"), protocol))
        sweeps.append((2, 60, (0.7,), (1.0, 1.2), os.path.join(outdir, "rope2d_lambda.db"),
                       protocol))
    else:
        samples = args.samples or 15
        sweeps.append((3, 1000, PHI0_3D, (1.0,), os.path.join(outdir, "rope3d_fig2b.db"),
                       PROTOCOL))
        sweeps.append((2, 900, PHI0_2D, (1.0,), os.path.join(outdir, "rope2d_figS1.db"),
                       PROTOCOL))
        sweeps.append((3, 1000, PHI0_LAMBDA_3D, LAMBDA_C,
                       os.path.join(outdir, "rope3d_lambda.db"), PROTOCOL))
        sweeps.append((2, 900, PHI0_LAMBDA_2D, LAMBDA_C,
                       os.path.join(outdir, "rope2d_lambda.db"), PROTOCOL))
    for dim, n, phi0s, lambdas, db, protocol in sweeps:
        sweep = PhaseDiagram(dim, n, phi0s, lambda_c=lambdas, samples=samples, db=db,
                             protocol=protocol, workers=args.workers,
                             scheduler=args.scheduler, progress=not quick)
        sweep.run()
        print(f"{dim}D sweep: {sweep.n_done} computed, {sweep.n_skipped} resumed, "
              f"{sweep.n_failed} failed, {sweep.seconds:.0f} s")
        for group in sweep.summary(by=("phi0", "lambda_c")):
            print(f"  phi0 = {group['phi0']:.2f}, lambda_c = {group['lambda_c']:.2f}: eps_c = {group['eps_c_mean']:+.3f} "
                  f"± {group['eps_c_sd']:.3f} ({group['eps_c_reached']}/{group['count']}), "
                  f"eps_j = {group['eps_j_mean']:+.3f} ± {group['eps_j_sd']:.3f} "
                  f"(law {group['phi0'] / {2: 0.84, 3: 0.64}[dim] - 1:+.3f})")
        if sweep.n_failed:
            print(f"{sweep.n_failed} tasks failed; rerun to retry them", file=sys.stderr)
        for path in plot.paper_figures(sweep.rows(), outdir):
            print(f"  wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
