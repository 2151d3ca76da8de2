"""Issue 26: why H_S/H peaks at ≈ 0.8 under compression and then falls (φ0 = 0.4, 0.5).

The paper's H is the whole energy, H = H_S + H_B + H_R (its Methods), so H_S/H can fall
either because the network turns back to bending or because the inclusions' repulsion
grows as they approach jamming. This script reads the committed Fig. 4 store (3D L = 15,
z = 4, κ = 1e-4, dε = 0.025; compression) and prints per φ0, as the mean ± standard error
over samples at each strain: H_S/H, H_B/H, H_R/H and the network's own stretching fraction
H_S/(H_S + H_B); then each sample's peak of H_S/H, its strain, and the three fractions
there and at the curve's last strain.

    python benchmarks/energy_fractions.py
    python benchmarks/energy_fractions.py --phi0 0.3 0.4 0.5 --db data/fig4/fiber3d_L15_fig4.db
    python benchmarks/energy_fractions.py --db data/si/fiber_si.db --L 10 --detached --phi0 0.2 0.4
"""

import argparse
import importlib.util
from pathlib import Path

import numpy as np

from asestiff import analysis, store

ROOT = Path(__file__).resolve().parents[1]
DB = ROOT / "data" / "fig4" / "fiber3d_L15_fig4.db"
STRAINS = (-0.05, -0.1, -0.15, -0.2, -0.25, -0.3, -0.35)


def fractions(curve):
    """(eps, H_S/H, H_B/H, H_R/H, H_S/(H_S + H_B)) of one compression curve in the order
    it was compressed (ε = −dε first); ε = 0 left out (no energy there)."""
    eps = np.asarray(curve["eps"], float)
    s, b, r = (np.asarray(curve[k], float) for k in
               ("stretch_fraction", "bend_fraction", "repulsion_fraction"))
    keep = np.flatnonzero(eps < 0)[::-1]
    with np.errstate(invalid="ignore", divide="ignore"):
        network = s / (s + b)
    return eps[keep], s[keep], b[keep], r[keep], network[keep]


def _finite_size():
    spec = importlib.util.spec_from_file_location("finite_size", ROOT / "benchmarks" / "finite_size.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


#: finite_size.py's statistics: mean ± standard error of the finite values (a count in
#: brackets where some are not), and the value at one strain.
_FS = _finite_size()


def _mean_se(values):
    return _FS._stat(values, "{:.2f}")


def _at(eps, values, e):
    return _FS._at({"eps": eps, "v": values}, "v", e)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--db", default=str(DB))
    p.add_argument("--phi0", type=float, nargs="+", default=[0.3, 0.4, 0.5])
    p.add_argument("--L", type=int, default=15)
    p.add_argument("--detached", action="store_true",
                   help="the detached inclusions of Fig. S12 (e.g. in data/si/fiber_si.db)")
    p.add_argument("--z", type=float, default=4.0)
    p.add_argument("--kappa", type=float, default=1e-4)
    args = p.parse_args(argv)
    rows = store.read_rows(args.db, model="fiber")
    groups = {}
    for c in analysis.rheology_curves(rows):  # both branches joined; ε < 0 kept below
        if (c["phi0"] in args.phi0 and c["dim"] == 3 and c["L"] == args.L
                and c["attached"] != args.detached and c["z"] == args.z
                and c["kappa"] == args.kappa):
            groups.setdefault(c["phi0"], {}).setdefault(c["seed"], c)
    names = ("H_S/H", "H_B/H", "H_R/H", "H_S/(H_S+H_B)")
    for phi0, by_seed in sorted(groups.items()):
        cs = [fractions(c) for c in by_seed.values()]
        eps_j = phi0 / 0.64 - 1
        print(f"\nφ0 = {phi0:g}: {len(cs)} samples, ε_j = φ0/0.64 − 1 = {eps_j:.3f}")
        print("| ε | " + " | ".join(names) + " |")
        print("|---" * (1 + len(names)) + "|")
        for e in STRAINS:
            cells = [_mean_se([_at(f[0], f[k], e) for f in cs]) for k in range(1, 5)]
            if all(x == "—" for x in cells):
                continue
            print(f"| {e:+.2f} | " + " | ".join(cells) + " |")
        peak = [int(np.nanargmax(f[1])) for f in cs]
        at_peak = [[f[k][i] for f, i in zip(cs, peak)] for k in range(5)]
        last = [[f[k][-1] for f in cs] for k in range(5)]
        falls = sum(f[1][-1] < f[1][i] - 0.05 for f, i in zip(cs, peak))
        rises = sum(f[4][-1] >= f[4][i] - 0.01 for f, i in zip(cs, peak))
        print(f"peak of H_S/H: {_mean_se(at_peak[1])} at ε = {_mean_se(at_peak[0])}; "
              f"there H_B/H = {_mean_se(at_peak[2])}, H_R/H = {_mean_se(at_peak[3])}, H_S/(H_S+H_B) = {_mean_se(at_peak[4])}")
        print(f"last strain ε = {_mean_se(last[0])}: H_S/H = {_mean_se(last[1])}, "
              f"H_R/H = {_mean_se(last[3])}, H_S/(H_S+H_B) = {_mean_se(last[4])}")
        print(f"H_S/H falls by > 0.05 after its peak in {falls} of {len(cs)} samples; "
              f"H_S/(H_S+H_B) at the last strain is at least its value at the peak "
              f"(within 0.01) in {rises} of {len(cs)}")


if __name__ == "__main__":
    main()
