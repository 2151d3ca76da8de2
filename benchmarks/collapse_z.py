"""Issue 26, 4(c): does the collapse of Fig. 4c improve with the paper's z = 4 read as ours 3.5?

Composites at L = 10 (3D, κ = 1e-4; φ0 = 0.1 … 0.5; compression to −0.35 or jamming,
dε = 0.025, linear G; equilibrated placement and H_R/H > 0.95 from φ0 = 0.4 on) for
z = 3.5 and 4, ``--seeds`` each, into a resumable store. Per curve it finds the minimum of G
(``analysis.softening_minimum``) and the first H_S/H = ½, divides both by the rope model's
ε_c(φ0, λ_c = 1 + ε_c,ext(z)), and prints the spread of the positions, in ε and in ε/ε_c.

ε_c,ext(z) is the measured inflection of log G of the empty networks at L = 10
(``benchmarks/eps_c_ext.py``: 0.180 for z = 4, 0.309 for z = 3.5). ε_c(φ0, λ_c) is the 3D
rope model's (N = 1000, 15 seeds, asestiff 0.6, every transition certain;
``docs/figures/README.md``): λ_c = 1.19 interpolated between 1.15 and 1.2, and λ_c = 1.3.

    python benchmarks/collapse_z.py --seeds 0 3 --workers 1
"""

import argparse
import math
import os

import numpy as np

from asestiff import analysis, store
from asestiff.protocols.rheology import RheologySweep, run_rheology
from asestiff.protocols.sweep import SweepRunner

PHI0 = (0.1, 0.2, 0.3, 0.4, 0.5)
#: ε_c(φ0 = 0.1 … 0.5) of the 3D rope model at the λ_c that each z's ε_c,ext gives.
EPS_C = {4.0: (1.189, (-0.791, -0.587, -0.404, -0.261, -0.138)),
         3.5: (1.3, (-0.818, -0.645, -0.477, -0.319, -0.174))}
BASE = dict(d_eps=0.025, eps_min=-0.35, eps_max=0.5, method=["hessian"])
EQUILIBRATED = {0.4: dict(placement="equilibrated", jam_fraction=0.95),
                0.5: dict(placement="equilibrated", jam_fraction=0.95, eps_min=-0.25)}


def tasks(seeds, L):
    out = []
    for seed in range(*seeds):
        for z in EPS_C:
            for phi0 in PHI0:
                sweep = RheologySweep([phi0], L=L, z=z, branches=("compression",), seed0=seed,
                                      db=":memory:",
                                      protocol=dict(BASE, **EQUILIBRATED.get(phi0, {})))
                out.extend(params for _, params in sweep.tasks())
    return out


def spread(values):
    v = np.asarray([x for x in values if math.isfinite(x)])
    return (float(v.std(ddof=1) / abs(v.mean())) if len(v) > 1 else float("nan")), len(v)


def report(db, L):
    curves = analysis.rheology_curves(store.read_rows(db, model="fiber", L=L))
    print(f"\n{db}: {len(curves)} curves (L = {L})\n")
    print("| z | λ_c | φ0 | seeds | ε of min G | ε_min/ε_c | ε at H_S/H = ½ | ε_½/ε_c |")
    print("|---|---|---|---|---|---|---|---|")
    for z, (lam, eps_c) in EPS_C.items():
        mins, halves, mins_n, halves_n = [], [], [], []
        for phi0, ec in zip(PHI0, eps_c):
            group = [c for c in curves if c["z"] == z and c["phi0"] == phi0]
            em, eh = [], []
            for c in group:
                e, _, interior = analysis.softening_minimum(c["eps"], c["G"])
                em.append(e if interior else float("nan"))
                eps, hs = np.asarray(c["eps"]), np.asarray(c["stretch_fraction"])
                order = np.argsort(-eps)      # from 0 into compression
                eps, hs = eps[order], hs[order]
                k = np.flatnonzero((eps < 0) & (hs >= 0.5))
                eh.append(float(eps[k[0]]) if len(k) else float("nan"))
            fmt = lambda v: ", ".join("—" if not math.isfinite(x) else f"{x:.3f}" for x in v)
            print(f"| {z:g} | {lam:g} | {phi0:g} | {len(group)} | {fmt(em)} | "
                  f"{fmt([x / ec for x in em])} | {fmt(eh)} | {fmt([x / ec for x in eh])} |")
            mins += em
            halves += eh
            mins_n += [x / ec for x in em]
            halves_n += [x / ec for x in eh]
        for name, raw, norm in (("minimum of G", mins, mins_n), ("H_S/H = ½", halves, halves_n)):
            (s_raw, n), (s_norm, _) = spread(raw), spread(norm)
            mean = np.nanmean(norm) if n else float("nan")
            print(f"\nz = {z:g}, {name}: relative spread {s_raw:.2f} in ε, {s_norm:.2f} in ε/ε_c "
                  f"({n} curves; mean ε/ε_c = {mean:.2f})")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--L", type=int, default=10)
    p.add_argument("--seeds", type=int, nargs=2, default=[0, 3])
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--db", default=None)
    p.add_argument("--report-only", action="store_true")
    args = p.parse_args(argv)
    db = args.db or os.path.join("results", f"collapse_z_L{args.L}.db")
    if not args.report_only:
        SweepRunner(run_rheology, tasks(args.seeds, args.L), db, store.FIBER_SCHEMA,
                    workers=args.workers, progress=True, name="collapse z",
                    keep_atoms=False).run()
    report(db, args.L)


if __name__ == "__main__":
    main()
