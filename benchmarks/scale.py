"""Time and memory of one composite strain step against system size (issue 27, item 6).

For each L (3D, z = 4, κ = 1e-4, φ0 = 0.4, equilibrated placement, seed 0), in a fresh
process: build the sample, relax ε = −0.01, then time the step −0.01 → −0.02 (fmax 1e-10)
from that same state with asestiff 0.7's preconditioner (minimum degree, double), 0.8's
(METIS, single) and 0.9's compiled block-Jacobi stage before 0.8's (``precon='block'``), and the preconditioner's parts on the Hessian of the relaxed −0.02
state: assembly, factorisation, one solve, the fill. Prints a Markdown table and the
fitted exponent t ∝ dofs^a of the 0.8 step.

    python benchmarks/scale.py --L 8 10 15 20
"""

import argparse
import json
import resource
import subprocess
import sys
import time

import numpy as np

SETTINGS = {"0.7": dict(precon="exact", precon_order="mmd", precon_dtype="float64"),
            "0.8": dict(precon="exact", precon_order="metis", precon_dtype="float32"),
            "block": dict(precon_order="metis", precon_dtype="float32", precon="block",
                          block_memory=20),
            "block40": dict(precon_order="metis", precon_dtype="float32", precon="block",
                            block_memory=40)}


def one(L, phi0, seed, settings=tuple(SETTINGS), prepare="0.8"):
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from asestiff import QuasistaticPath, fiber_network
    from asestiff.optimize import _RigidArrayObjective, _nested_dissection

    start = time.perf_counter()
    atoms = fiber_network(z=4.0, phi0=phi0, L=L, dim=3, seed=seed,
                          placement="equilibrated" if phi0 > 0.3 else "auto")
    build = time.perf_counter() - start
    path = QuasistaticPath(atoms, **SETTINGS[prepare])
    path.strain(-0.01)
    path.relax(1e-10, 10**6)
    state = path.save()
    out = dict(L=L, atoms=len(atoms), build=build)
    for name in settings:
        options = SETTINGS[name]
        a = atoms.copy()
        a.calc = atoms.calc.copy()
        p = QuasistaticPath(a, **options)
        p.restore(state)
        p.strain(-0.02)
        res = p.relax(1e-10, 10**6)
        out[name] = dict(seconds=res.seconds, nit=res.nit, precon_nit=res.precon_nit,
                         block_nit=res.block_nit, nfact=res.n_factorizations,
                         converged=res.converged, energy=res.energy)
        last = p
    obj = _RigidArrayObjective(last.rigid)
    t = time.perf_counter()
    h = obj.hessian(obj.x0(), psd=False).tocsr()
    out["hessian"] = time.perf_counter() - t
    out["dofs"] = h.shape[0]
    shift = 1e-3 * np.median(h.diagonal())
    eye = sp.identity(h.shape[0], format="csr")
    for name, (order, dtype) in (("0.7", (None, np.float64)), ("0.8", ("metis", np.float32))):
        if name not in out:
            continue
        t = time.perf_counter()
        m = h
        if order:
            o = _nested_dissection(h, obj.dof_groups(h.shape[0]))
            m = h[o][:, o]
        lu = spla.splu((m + shift * eye).tocsc().astype(dtype),
                       permc_spec="NATURAL" if order else "MMD_AT_PLUS_A",
                       diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
        fact = time.perf_counter() - t
        b = np.ones(h.shape[0], dtype)
        t = time.perf_counter()
        for _ in range(5):
            lu.solve(b)
        out[name].update(factorisation=fact, solve=(time.perf_counter() - t) / 5,
                         fill=int(lu.L.nnz + lu.U.nnz))
    out["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--L", type=int, nargs="+", default=[8, 10, 15, 20])
    p.add_argument("--phi0", type=float, default=0.4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--settings", nargs="+", default=["0.7", "0.8", "block"],
                   help=f"of {list(SETTINGS)} (L = 25: 0.7 alone takes ~10 min a step here)")
    p.add_argument("--prepare", default="0.8",
                   help="the setting that relaxes the start state (ε = −0.01); default 0.8, "
                        "as in the committed table")
    p.add_argument("--one", type=int, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.one is not None:
        print(json.dumps(one(args.one, args.phi0, args.seed, args.settings, args.prepare)))
        return
    rows = []
    print("| L | atoms | dofs | build s | step s 0.7 | step s 0.8 | step s block | speed-up 0.8, "
          "block | precon it 0.7/0.8 | factorisation s 0.7/0.8 | solve ms 0.7/0.8 | fill 0.7/0.8 "
          "| Hessian s | max RSS MB |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for L in args.L:
        text = subprocess.run([sys.executable, __file__, "--one", str(L), "--phi0", str(args.phi0),
                               "--seed", str(args.seed), "--prepare", args.prepare,
                               "--settings", *args.settings], capture_output=True, text=True,
                              check=True).stdout.strip().splitlines()[-1]
        r = json.loads(text)
        rows.append(r)
        missing = dict(seconds=np.nan, precon_nit=0, factorisation=np.nan, solve=np.nan,
                       fill=np.nan)
        a, b, c = (r.get(name, missing) for name in ("0.7", "0.8", "block"))
        print(f"| {L} | {r['atoms']} | {r['dofs']} | {r['build']:.1f} | {a['seconds']:.2f} | "
              f"{b['seconds']:.2f} | {c['seconds']:.2f} | {a['seconds'] / b['seconds']:.2f}×, "
              f"{a['seconds'] / c['seconds']:.2f}× | "
              f"{a['precon_nit']}/{b['precon_nit']} | {a['factorisation']:.3f}/"
              f"{b['factorisation']:.3f} | {a['solve'] * 1e3:.2f}/{b['solve'] * 1e3:.2f} | "
              f"{a['fill'] / 1e6:.2f}M/{b['fill'] / 1e6:.2f}M | {r['hessian']:.3f} | "
              f"{r['max_rss_mb']:.0f} |", flush=True)
    if len(rows) >= 3:
        dofs = np.array([r["dofs"] for r in rows], float)
        for name in args.settings:
            t = np.array([r[name]["seconds"] for r in rows])
            line = f"{name}: step time ∝ dofs^{np.polyfit(np.log(dofs), np.log(t), 1)[0]:.2f}"
            if "factorisation" in rows[0][name]:
                f = np.array([r[name]["factorisation"] for r in rows])
                line += f", factorisation ∝ dofs^{np.polyfit(np.log(dofs), np.log(f), 1)[0]:.2f}"
            print(line)


if __name__ == "__main__":
    main()
