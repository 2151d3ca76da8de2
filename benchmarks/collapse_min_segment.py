"""Issue 26 4(c): do the short bridging segments make the composites stiffen early?

Section (b) of ``docs/figures/README.md`` found S11's largest stretches on short bridging
segments, and (c) the composites stiffening at a third to a half of the rope model's ε_c.
This script builds the samples of ``benchmarks/collapse_z.py`` (3D L = 10, z = 4,
κ = 1e-4; compression to −0.35 or jamming, dε = 0.025, linear G; equilibrated placement and
H_R/H > 0.95 from φ0 = 0.4 on) again with ``min_segment`` = 0.3 (in lengths; the mean bond
is ≈ 1.1, the default 0.1 of it): a node whose cut segment to an inclusion would be shorter
joins it, which removes the shortest bridges, as in section (b). It pairs each curve with the same seed's default construction in
``data/collapse/collapse_z_L10.db``. Per curve: the number of bridging bonds, the minimum of
G and the first H_S/H = ½ (strains), and their ratio to the rope model's ε_c(φ0, λ_c = 1.19).

    python benchmarks/collapse_min_segment.py                 # seeds 0-2, phi0 0.2 0.3 0.4

One process, one core; ~40 s a curve on the 2-vCPU EPYC.
"""

import argparse
import math
import time

import numpy as np

from asestiff import analysis, fiber_network, store
from asestiff.protocols.rheology import Rheology, bridging_bonds

DB = "data/collapse/collapse_z_L10.db"
#: ε_c(φ0) of the 3D rope model at λ_c = 1.19 (collapse_z.py's EPS_C for z = 4).
EPS_C = dict(zip((0.1, 0.2, 0.3, 0.4, 0.5), (-0.791, -0.587, -0.404, -0.261, -0.138)))
BASE = dict(d_eps=0.025, eps_min=-0.35, method=["hessian"])
EQUILIBRATED = {0.4: dict(placement="equilibrated", jam_fraction=0.95),
                0.5: dict(placement="equilibrated", jam_fraction=0.95, eps_min=-0.25)}


def transitions(eps, G, hs):
    """(ε of G's interior minimum or NaN, first ε with H_S/H ≥ ½ or NaN)."""
    e_min, _, interior = analysis.softening_minimum(eps, G)
    eps, hs = np.asarray(eps, float), np.asarray(hs, float)
    order = np.argsort(-eps)
    eps, hs = eps[order], hs[order]
    k = np.flatnonzero((eps < 0) & (hs >= 0.5))
    return (e_min if interior else math.nan), (float(eps[k[0]]) if len(k) else math.nan)


def curve(phi0, seed, min_segment, L=10):
    extra = dict(EQUILIBRATED.get(phi0, {}))
    placement = extra.pop("placement", "auto")
    atoms = fiber_network(z=4.0, phi0=phi0, L=L, dim=3, seed=seed, kappa=1e-4,
                          placement=placement, min_segment=min_segment)
    n_bridges = int(bridging_bonds(atoms).sum())
    rheo = Rheology(atoms, branch="compression", **dict(BASE, **extra)).run()
    rec = rheo.arrays()
    eps = np.r_[0.0, rec["eps"]] if 0.0 not in rec["eps"] else rec["eps"]
    G = np.r_[rheo.G0, rec["G_hessian"]] if 0.0 not in rec["eps"] else rec["G_hessian"]
    hs = np.r_[np.nan, rec["stretch_fraction"]] if 0.0 not in rec["eps"] else rec["stretch_fraction"]
    return n_bridges, transitions(eps, G, hs)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--phi0", type=float, nargs="+", default=[0.2, 0.3, 0.4])
    p.add_argument("--seeds", type=int, nargs=2, default=[0, 3], metavar=("FIRST", "STOP"))
    p.add_argument("--min-segment", type=float, default=0.3)
    args = p.parse_args(argv)
    ref = {(c["phi0"], c["seed"]): c for c in analysis.rheology_curves(
        store.read_rows(DB, model="fiber", L=10, z=4.0))}
    print(f"3D L = 10, z = 4, compression; min_segment {args.min_segment:g} against the "
          f"default (0.1 x mean bond) of {DB}")
    print("| φ0 | seed | bridges (default → new) | min G: ε (default → new) | ε_min/ε_c | "
          "H_S/H = ½: ε (default → new) | ε_½/ε_c |")
    print("|---|---|---|---|---|---|---|")
    shifts = {"min": [], "half": []}
    for phi0 in args.phi0:
        ec = EPS_C[phi0]
        for seed in range(*args.seeds):
            t0 = time.perf_counter()
            default = fiber_network(z=4.0, phi0=phi0, L=10, dim=3, seed=seed, kappa=1e-4,
                                    placement=EQUILIBRATED.get(phi0, {}).get("placement", "auto"))
            nb0 = int(bridging_bonds(default).sum())
            c = ref[(phi0, seed)]
            m0, h0 = transitions(c["eps"], c["G"], c["stretch_fraction"])
            nb1, (m1, h1) = curve(phi0, seed, args.min_segment)
            shifts["min"].append(m1 - m0)
            shifts["half"].append(h1 - h0)
            f = lambda x: "—" if not math.isfinite(x) else f"{x:+.3f}"
            g = lambda x: "—" if not math.isfinite(x) else f"{x / ec:.2f}"
            print(f"| {phi0:g} | {seed} | {nb0} → {nb1} | {f(m0)} → {f(m1)} | {g(m0)} → {g(m1)} "
                  f"| {f(h0)} → {f(h1)} | {g(h0)} → {g(h1)} |  ({time.perf_counter() - t0:.0f} s)")
    for name, v in shifts.items():
        v = np.asarray([x for x in v if math.isfinite(x)])
        if len(v) > 1:
            print(f"{name}: mean shift {v.mean():+.3f} ± {v.std(ddof=1) / np.sqrt(len(v)):.3f} "
                  f"(new − default, {len(v)} pairs; negative = later in compression)")


if __name__ == "__main__":
    main()
