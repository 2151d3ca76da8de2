"""Issue 26 (5): G(ε), its transition strains and Γ against the box size, from committed stores.

Reads composite curves of several sizes (3D, z = 4, κ = 1e-4, dε = 0.025, the linear G;
default: the basin stores ``data/basin/basin_L10.db`` and ``basin_L15.db``, whose samples
are Fig. 4's construction and protocol at L = 10 and 15, seeds 0–5, φ0 = 0, 0.3, 0.4)
and prints per (L, φ0): the number of samples and inclusions, G0 (the mean of log G0),
log10 G/G0 at a few strains, the minimum of G under compression and H_S/H = ½ (both read
on the strain axis), ε_c,ext (inflection of log G; H_S/H = ½; at φ0 > 0 that of the
composite), and Γ
of the inclusions; mean ± standard error over samples (one curve per seed: those of one
relaxation setting, ``--setting``, default the 0.9 default's).

    python benchmarks/finite_size.py
    python benchmarks/finite_size.py --db data/basin/basin_L10.db data/basin/basin_L15.db \\
        data/finite_size/fiber3d_L20.db --setting any

``--every-series --by dim L z kappa attached phi0`` reads the SI series (S6, S7, S10,
S12) the same way::

    python benchmarks/finite_size.py --db data/si/fiber_si.db --setting any --every-series \
        --by dim L z kappa attached phi0

``--setting any`` takes every curve (one per seed: the first setting in sorted order where
a seed has several). An L = 20 store made by ``asestiff rheology ... --L 20`` (see
``docs/figures/README.md``, "(5) The finite-size study") joins the table as it is.
"""

import argparse
import importlib.util
import json
import math
import os
from collections import defaultdict
from pathlib import Path

import numpy as np

from asestiff import analysis, store

ROOT = Path(__file__).resolve().parents[1]
STORES = [os.path.join("data", "basin", "basin_L10.db"), os.path.join("data", "basin", "basin_L15.db")]
STRAINS = (-0.3, -0.2, -0.1, 0.1, 0.2, 0.3)
GAMMA_STRAINS = (-0.05, -0.1, -0.2, -0.3)


def _basin():
    spec = importlib.util.spec_from_file_location("basin_statistics",
                                                  ROOT / "benchmarks" / "basin_statistics.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def curves(dbs, setting, by=("L", "phi0"), every_series=False):
    """{values of ``by``: [curve per seed]}: the linear-G curves of ``setting`` (a name of
    basin_statistics.SETTINGS, or 'any'); z = 4, κ = 1e-4, attached only, unless
    ``every_series`` (the SI series: group them by ``by`` = dim L z kappa attached phi0)."""
    basin = _basin()
    want = None if setting == "any" else store.canonical_json(
        basin.normalized(basin.SETTINGS[setting]))
    rows = []
    for db in dbs:
        for row in store.read_rows(db, model="fiber"):
            protocol = json.loads(row["protocol"])
            # A row that names no relaxation ran its version's default (Fig. 4's and the
            # L = 20 store's: one setting per store, the basin policy's): taken with any
            # setting. The basin stores name theirs.
            if "relax" not in protocol:
                rows.append(row)
                continue
            relax = store.canonical_json(basin.normalized(protocol["relax"]))
            if want is None or relax == want:
                rows.append(row)
    out = defaultdict(dict)
    for c in analysis.rheology_curves(rows, merge=analysis.BRANCH_KEYS + ("relax",)):
        if "G_hessian" not in c or not (every_series or (
                c["z"] == 4.0 and c["kappa"] == 1e-4 and c["attached"])):
            continue
        if not math.isclose(analysis.protocol_of(c).get("d_eps", 0.0), 0.025):
            continue
        out[tuple(c[k] for k in by)].setdefault(c["seed"], c)
    return {k: list(v.values()) for k, v in sorted(out.items())}


def _at(c, name, e):
    k = np.flatnonzero(np.abs(np.asarray(c["eps"], float) - e) < 1e-6)
    return float(np.asarray(c[name], float)[k[0]]) if len(k) else np.nan


def _stat(values, fmt="{:.3f}"):
    v = np.asarray([x for x in values if np.isfinite(x)], float)
    if not len(v):
        return "—"
    if len(v) == 1:
        return fmt.format(v[0]) + " (1)"
    return f"{fmt.format(v.mean())} ± {fmt.format(v.std(ddof=1) / math.sqrt(len(v)))}" + \
        ("" if len(v) == len(values) else f" ({len(v)})")


def _cells(key):
    return " | ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in key)


def report(groups, by=("L", "phi0")):
    names = " | ".join({"phi0": "φ0", "kappa": "κ"}.get(k, k) for k in by)
    print(f"| {names} | samples | inclusions | log10 G0 | " + " | ".join(
        f"log10 G/G0 ({e:+g})" for e in STRAINS) + " |")
    print("|---" * (3 + len(by) + len(STRAINS)) + "|")
    for key, cs in groups.items():
        g0 = [math.log10(c["G0"]) if c["G0"] > 0 else np.nan for c in cs]
        cells = []
        for e in STRAINS:
            vals = []
            for c in cs:
                g = _at(c, "G_hessian", e)
                vals.append(math.log10(g / c["G0"]) if g > 0 and c["G0"] > 0 else np.nan)
            cells.append(_stat(vals, "{:.2f}"))
        at = analysis.CONSTRUCTION_KEYS.index("n_inclusions")
        incl = sorted({int(c["construction"][at] or 0) for c in cs})
        print(f"| {_cells(key)} | {len(cs)} | {'–'.join(map(str, incl[::max(1, len(incl) - 1)]))} "
              f"| {_stat(g0, '{:.2f}')} | " + " | ".join(cells) + " |")
    print(f"\n| {names} | ε of G's minimum (compression) | ε at H_S/H = ½ (compression) | "
          "ε_c,ext: inflection of log G | ε_c,ext: H_S/H = ½ | " + " | ".join(
              f"Γ({e:+g})" for e in GAMMA_STRAINS) + " |")
    print("|---" * (4 + len(by) + len(GAMMA_STRAINS)) + "|")
    for key, cs in groups.items():
        phi0 = cs[0]["phi0"]
        minima, halves, infl, ext_half = [], [], [], []
        for c in cs:
            eps, G = np.asarray(c["eps"], float), np.asarray(c["G_hessian"], float)
            hs = np.asarray(c["stretch_fraction"], float)
            e_min, _, interior = analysis.softening_minimum(eps, G)
            minima.append(e_min if interior else np.nan)
            halves.append(-analysis.critical_extension_strain(-eps, G, hs)["half_stretch"])
            ext = analysis.critical_extension_strain(eps, G, hs)
            # with inclusions too: detached ones raise ε_c,ext with φ0 (Fig. S12), attached
            # ones bring it within the first interval (a bound then)
            infl.append(ext["inflection"])
            ext_half.append(ext["half_stretch"])
        gam = [_stat([_at(c, "nonaffinity", e) for c in cs], "{:.2f}") if phi0 > 0 else "—"
               for e in GAMMA_STRAINS]
        print(f"| {_cells(key)} | {_stat(minima)} | {_stat(halves)} | {_stat(infl)} | "
              f"{_stat(ext_half)} | " + " | ".join(gam) + " |")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--db", nargs="+", default=STORES)
    p.add_argument("--setting", default="0.9 + warm-up 3e-4",
                   help="a relaxation setting of benchmarks/basin_statistics.py, or 'any'")
    p.add_argument("--by", nargs="+", default=["L", "phi0"],
                   help="curve keys to group samples by (e.g. dim L z kappa attached phi0)")
    p.add_argument("--every-series", action="store_true",
                   help="every z, κ and detached series too (default: z = 4, κ = 1e-4, "
                        "attached), e.g. the SI store")
    args = p.parse_args(argv)
    report(curves(args.db, args.setting, tuple(args.by), args.every_series), tuple(args.by))


if __name__ == "__main__":
    main()
