"""ε_c,ext of the empty network (φ0 = 0) by three readings, per sample and over samples.

Issue 26, 4(a): the paper reads ε_c,ext ≈ 0.3 as "the inflection point of the G vs. ε
curve for φ0 = 0 in Fig. 4a" (z = 4). Which reading of our curves gives what:

* ``log``: the inflection of log G(ε), the steepest rise of log G (``inflection``);
* ``linear``: the inflection of G(ε) on a linear axis, the steepest rise of G itself
  (``inflection_linear``; a lower bound when the rise reaches the end of the range);
* ``half``: the first strain where H_S/H = ½ (``half_stretch``).

    python benchmarks/eps_c_ext.py data/fig4/fiber3d_L15_fig4.db results/basin_L10.db
"""

import argparse
import json
import math

import numpy as np

from asestiff import analysis, store


def readings(db, modulus="G_hessian"):
    out = {}
    for row in store.read_rows(db, model="fiber", branch="extension"):
        if row["phi0"] != 0.0 or row.get("dim", 3) != 3:
            continue
        relax = json.loads(row["protocol"]).get("relax")
        steps = row["data"]["steps"]
        eps = np.asarray(steps["eps"], float)
        G = np.where(np.asarray(steps[f"{modulus}_converged"], bool),
                     np.asarray(steps[modulus], float), np.nan)
        r = analysis.critical_extension_strain(eps, G, steps["stretch_fraction"])
        key = (row["L"], row["z"], store.canonical_json(relax) if relax else "default")
        out.setdefault(key, {})[row["seed"]] = (r, float(eps.max()))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("db", nargs="+")
    p.add_argument("--modulus", default="G_hessian", choices=("G_hessian", "G_fd"))
    args = p.parse_args(argv)
    print("| store | L | z | relaxation | samples | ε range | log G inflection | "
          "G inflection (linear axis) | H_S/H = ½ |")
    print("|---|---|---|---|---|---|---|---|---|")
    for db in args.db:
        for (L, z, relax), per_seed in sorted(readings(db, args.modulus).items()):
            cols = []
            for name in ("inflection", "inflection_linear", "half_stretch"):
                v = np.array([r[name] for r, _ in per_seed.values()], float)
                v = v[np.isfinite(v)]
                text = (f"{v.mean():.3f} ± {v.std(ddof=1):.3f}" if len(v) > 1
                        else f"{v[0]:.3f}" if len(v) else "—")
                if name == "inflection_linear":
                    edge = sum(not r["inflection_linear_interior"] for r, _ in per_seed.values())
                    if edge:
                        text += f" ({edge} at the range's end)"
                cols.append(text)
            top = max(e for _, e in per_seed.values())
            print(f"| {db} | {L} | {z:g} | {relax} | {len(per_seed)} | to {top:.2f} | "
                  + " | ".join(cols) + " |")


if __name__ == "__main__":
    main()
