"""Fig. S11's question: which bonds carry the large ℓ/ℓ0 of a composite near jamming, and why?

Builds 3D composites (z = 4, κ = 1e-4; default L = 10, φ0 = 0.4 with equilibrated
placement) with several constructions (``min_segment``: the shortest cut segment kept
as a bond, shorter ones merged into their inclusion), compresses each quasistatically
(dε = 0.025, every state relaxed to fmax = 1e-10) to ``--eps``, and at every step classifies
the bonds by their ends:

* **bridging**: both ends on two different inclusions (a segment across a gap);
* **anchored**: one end on an inclusion (a fibre cut at the surface);
* **free**: neither (the network between inclusions).

Per class it prints max ℓ/ℓ0, the rest length ℓ0 of that bond, and the 99th percentile,
and how max ℓ/ℓ0 over anchored bonds splits by ℓ0 (shorter than a quarter of the mean
bond or not): short rest lengths turn a small absolute stretch into a large ratio.

    python benchmarks/s11_stretch.py --L 10 --phi0 0.4 --eps -0.25

With ``--store DB`` it runs nothing and prints Fig. S11's numbers from a committed store
instead (default strains: those of ``docs/figures/README.md``): per (φ0, ε) max ℓ/ℓ0 over
all bonds and over the fibres alone (bridging segments left out), mean and range over
the samples that reached ε.

    python benchmarks/s11_stretch.py --store data/fig4/fiber3d_L15_fig4.db
"""

import argparse

import numpy as np

from asestiff import QuasistaticPath, analysis, fiber_network, store

#: (φ0, ε) of the S11 table in docs/figures/README.md.
STORE_POINTS = ((0.3, -0.35), (0.4, -0.25), (0.4, -0.35), (0.5, -0.2), (0.5, -0.25),
                (0.0, 0.5), (0.4, 0.5))


def store_table(db, points=STORE_POINTS):
    """Print max ℓ/ℓ0 (all bonds; fibres only) per (φ0, ε) from the curves of ``db``."""
    curves = {}
    for c in analysis.rheology_curves(store.read_rows(db, model="fiber")):
        curves.setdefault(c["phi0"], {}).setdefault(c["seed"], c)
    print("| φ0 | ε | samples | all bonds: mean (range) | fibres only: mean (range) |")
    print("|---|---|---|---|---|")
    for phi0, e in points:
        cells, n = [], 0
        for name in ("max_stretch", "max_stretch_fibers"):
            vals = []
            for c in curves.get(phi0, {}).values():
                k = np.flatnonzero(np.abs(np.asarray(c["eps"], float) - e) < 1e-6)
                if len(k) and np.isfinite(c[name][k[0]]):
                    vals.append(float(c[name][k[0]]))
            n = max(n, len(vals))
            cells.append(f"{np.mean(vals):.2f} ({min(vals):.2f}–{max(vals):.2f})"
                         if vals else "—")
        print(f"| {phi0:g} | {e:+g} | {n} | {cells[0]} | {cells[1]} |")


def classes(atoms):
    bonds = np.asarray(atoms.calc.bonds)
    body = np.asarray(atoms.arrays["body"])
    b0, b1 = body[bonds[:, 0]], body[bonds[:, 1]]
    bridging = (b0 >= 0) & (b1 >= 0) & (b0 != b1)
    anchored = ((b0 >= 0) ^ (b1 >= 0))
    free = (b0 < 0) & (b1 < 0)
    return dict(bridging=bridging, anchored=anchored, free=free)


def table(atoms, label):
    calc = atoms.calc
    length, tension = calc.bond_tensions(atoms)
    rest = np.asarray(calc.rest_lengths)
    stretch = length / rest
    mean_rest = float(np.mean(rest[classes(atoms)["free"]]))
    out = []
    for name, mask in classes(atoms).items():
        if not mask.any():
            out.append(f"{name}: none")
            continue
        s, r = stretch[mask], rest[mask]
        k = int(np.argmax(s))
        short = r < 0.25 * mean_rest
        tail = (f"; max over ℓ0 < ℓ̄/4: {s[short].max():.2f} ({short.sum()} bonds), "
                f"ℓ0 ≥ ℓ̄/4: {s[~short].max():.2f}") if name != "free" and short.any() else ""
        out.append(f"{name} ({mask.sum()}): max ℓ/ℓ0 {s[k]:.2f} at ℓ0 = {r[k]:.3f} "
                   f"(ℓ̄ = {mean_rest:.3f}), 99th pct {np.percentile(s, 99):.2f}{tail}")
    print(f"  {label}: " + "\n      ".join(out), flush=True)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--L", type=int, default=10)
    p.add_argument("--phi0", type=float, default=0.4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eps", type=float, default=-0.25)
    p.add_argument("--d-eps", type=float, default=0.025)
    p.add_argument("--min-segment", type=lambda v: None if v == "None" else float(v), nargs="+",
                   default=[None, 0.3],
                   help="constructions: None = the builder's default (0.1 × mean bond)")
    p.add_argument("--placement", default="equilibrated")
    p.add_argument("--store", default=None,
                   help="print the S11 table from this store instead of running")
    args = p.parse_args(argv)
    if args.store:
        return store_table(args.store)
    for min_segment in args.min_segment:
        extra = {} if min_segment is None else dict(min_segment=min_segment)
        atoms = fiber_network(z=4.0, phi0=args.phi0, L=args.L, dim=3, seed=args.seed,
                              placement=args.placement, **extra)
        info = atoms.info
        print(f"\nmin_segment = {min_segment if min_segment is not None else 'default'}: "
              f"{len(atoms)} atoms, {info.get('n_cut_bonds')} cut bonds, "
              f"{info.get('n_merged', 0)} merged nodes", flush=True)
        path = QuasistaticPath(atoms)
        n = int(round(abs(args.eps) / args.d_eps))
        for k in range(1, n + 1):
            path.strain(-k * args.d_eps)
            res = path.relax(1e-10, 200_000)
            if k % 2 == 0 or k == n:
                out = path.evaluate()
                share = out["energy_repulsion"] / out["energy"]
                table(path.atoms, f"eps = {path.eps:+.3f} (converged {res.converged}, "
                                  f"H_R/H = {share:.2f})")


if __name__ == "__main__":
    main()
