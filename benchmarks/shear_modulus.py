"""Shear modulus: run time against error, linear response (Hessian) against finite differences.

    python benchmarks/shear_modulus.py                 # 3D L = 15, z = 4, phi0 = 0.4 and 0
    python benchmarks/shear_modulus.py --quick         # L = 8, two strains (smoke run)

A z = 4 composite (``fiber_network(z, phi0, L, seed)``) follows a
:class:`asestiff.QuasistaticPath` in compression from ε = 0 in steps of
``--d-eps`` (every state relaxed to ``--fmax``); at each of ``--strains`` G is
measured by

* ``hessian``: :class:`ShearModulus` linear response (exact zero-mode removal),
* finite differences at every ``--dgammas`` (the paper's secant is dγ = 0.01)
  and at the ``--fine`` steps; the first fine step is the reference of the
  "rel. err" column, the others show its noise.

The ±dγ branches are run here with the steps of ``ShearModulus._run_fd``
(``path.copy()``, ``strain(ε, γ0 ± dγ)``, ``relax(fmax, steps)``,
:func:`shear_stress`), so that their contact sets can be inspected; the
official ``ShearModulus(method='finite-difference', dgamma=0.01)`` is run as
well (row ``fd (ShearModulus)``) and must agree with the mirror to round-off.

A first table lists each state's contacts (inclusion pairs among them), the open
pairs close to touching (gap ℓ/σ − 1 below 1e-6, 1e-3, 1e-2), the smallest gap
and overlap, and the Hessian's zero modes and negative pivots.

For every dγ the contact sets (active repulsive pairs: inclusion–inclusion
*and* node–inclusion, keyed by the pair and its lattice shift) of the two
relaxed branches are compared with the state's own: ``closed`` counts contacts
active in a branch but not in the state, ``opened`` the reverse. The last
table gives, per dγ, these counts, the one-sided differences
G₋ = (σ0 − σ(−dγ))/dγ and G₊ = (σ(+dγ) − σ0)/dγ, and the Hessian G of the
two relaxed branch states (the tangent moduli at ±dγ; ``!`` marks a branch
whose Hessian has negative pivots). Where a contact closes on one side only,
the Hessian G of the state (whose contact set is that of the other side)
should match the one-sided difference of that other side (last column of the
G table: the two finest one-sided differences extrapolated linearly to
dγ = 0, as they carry an O(dγ) curvature error), while the central secant
converges to the mean of the two one-sided moduli.
"""

import argparse
import platform
import sys
import time
import warnings

import numpy as np

from asestiff import QuasistaticPath, fiber_network
from asestiff.protocols.shear import ShearModulus, shear_stress


def contact_state(path):
    """Active repulsive pairs of the path's state: a set of keys, the gaps, and the kind of pair.

    Keys are (i, j, lattice shift) with i < j; gap = ℓ/σ − 1 (< 0: in contact).
    """
    path.evaluate()
    i, j, off, thr = path.atoms.calc.term_list("energy_repulsion")[:4]
    x = path.positions()
    dim = path.dim
    cell = path.atoms.cell.array[:dim, :dim]
    gap = np.linalg.norm(x[j] - x[i] + off, axis=1) / thr - 1.0 if len(i) else np.zeros(0)
    shifts = np.rint(np.asarray(off) @ np.linalg.inv(cell)).astype(int) if len(i) else []
    kind = path.atoms.arrays.get("kind")
    keys = set()
    for a, b, s, g in zip(i, j, shifts, gap):
        if g < 0:
            keys.add((int(a), int(b), tuple(s)) if a < b else (int(b), int(a), tuple(-s)))
    both_centres = (kind[i] == 3) & (kind[j] == 3) if kind is not None and len(i) else \
        np.zeros(len(gap), bool)
    return keys, gap, both_centres


def hessian_G(path):
    """Hessian G of the path's state: (G, seconds, negative pivots), warnings recorded, not shown."""
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        sm = ShearModulus(path, method="hessian").run()
    return sm.G, sm.details["seconds"], sm.details["n_negative_pivots"], sm


def fd_branches(path, dgamma, fmax, steps):
    """The ±dγ relaxed branches, as ``ShearModulus._run_fd`` runs them; timed without diagnostics."""
    sigma, branches, ok, seconds = {}, {}, True, 0.0
    for sign in (1, -1):
        t0 = time.perf_counter()
        branch = path.copy()
        branch.strain(path.eps, path.gamma + sign * dgamma)
        res = branch.relax(fmax, steps)
        sigma[sign] = shear_stress(branch.atoms, branch.rigid)
        seconds += time.perf_counter() - t0
        ok = ok and bool(res.converged)
        branches[sign] = branch
    return (sigma[1] - sigma[-1]) / (2 * dgamma), sigma, branches, ok, seconds


def measure(case, path, args, main_rows, diag_rows, state_rows):
    keys0, gap0, centres0 = contact_state(path)
    n0 = len(keys0)
    sigma0 = shear_stress(path.atoms, path.rigid)
    open_gaps = gap0[gap0 >= 0]
    min_gap = float(open_gaps.min()) if len(open_gaps) else float("nan")
    min_overlap = float(-gap0[gap0 < 0].max()) if (gap0 < 0).any() else float("nan")
    near = {t: int(((gap0 >= 0) & (gap0 < t)).sum()) for t in (1e-6, 1e-3, 1e-2)}
    g_h, t_h, neg_h, sm_h = hessian_G(path)
    eps = path.eps
    state_rows.append((case, eps, n0, int((centres0 & (gap0 < 0)).sum()), near, min_gap,
                       min_overlap, sm_h.details["n_zero_modes"], neg_h))
    print(f"\n[{case} eps={eps:+.3f}] contacts {n0} (inclusion pairs "
          f"{int((centres0 & (gap0 < 0)).sum())}); open pairs with gap/σ < 1e-6, 1e-3, 1e-2: "
          f"{near[1e-6]}, {near[1e-3]}, {near[1e-2]}; smallest gap {min_gap:.2e}, smallest "
          f"overlap {min_overlap:.2e}; Hessian G {g_h:.6g} ({t_h:.2f} s, "
          f"{sm_h.details['n_zero_modes']} zero modes, {neg_h} negative pivots)", flush=True)
    results = []
    for dg in list(args.dgammas) + list(args.fine):
        g, sigma, br, ok, sec = fd_branches(path, dg, args.fmax, args.steps)
        kp, _, cp = contact_state(br[1])
        km, _, cm = contact_state(br[-1])
        gh_p, _, neg_p, _ = hessian_G(br[1])
        gh_m, _, neg_m, _ = hessian_G(br[-1])
        results.append(dict(dg=dg, G=g, seconds=sec, converged=ok,
                            closed_p=len(kp - keys0), opened_p=len(keys0 - kp),
                            closed_m=len(km - keys0), opened_m=len(keys0 - km),
                            n_p=len(kp), n_m=len(km), same=kp == km,
                            g_fwd=(sigma[1] - sigma0) / dg, g_bwd=(sigma0 - sigma[-1]) / dg,
                            gh_p=gh_p, gh_m=gh_m, neg_p=neg_p, neg_m=neg_m))
        print(f"  fd dγ={dg:<7g} G={g:.6g} {sec:7.1f} s conv={ok} contacts −/0/+ "
              f"{len(km)}/{n0}/{len(kp)}", flush=True)
    ref = results[len(args.dgammas)]
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        sm = ShearModulus(path, method="finite-difference", dgamma=0.01, fmax=args.fmax,
                          steps=args.steps).run()
    t_sm = time.perf_counter() - t0
    mirror = next((r["G"] for r in results if r["dg"] == 0.01), None)
    check = "—" if mirror is None else \
        f"{mirror:.6g}, |Δ|/G = {abs(mirror - sm.G) / abs(sm.G):.1e}"
    print(f"  ShearModulus fd 0.01: G={sm.G:.6g} ({t_sm:.1f} s); mirror {check}", flush=True)

    def rel(g):
        return (g - ref["G"]) / abs(ref["G"])

    # The side of the fine reference on which no contact changes state (Hessian's check).
    clean_m = ref["closed_m"] == 0 and ref["opened_m"] == 0
    clean_p = ref["closed_p"] == 0 and ref["opened_p"] == 0
    # One-sided differences carry an O(dγ) curvature error: extrapolate the two finest
    # steps linearly to dγ = 0 (Richardson) when there are two.
    fine = results[len(args.dgammas):]

    def side(key):
        if len(fine) < 2:
            return fine[0][key]
        (d1, g1), (d2, g2) = ((r["dg"], r[key]) for r in fine[:2])
        return (d1 * g2 - d2 * g1) / (d1 - d2)

    one_sided = (ref["G"], "central") if clean_m and clean_p else \
        (side("g_bwd"), "G- extrap.") if clean_m else \
        (side("g_fwd"), "G+ extrap.") if clean_p else (np.nan, "none")
    main_rows.append((case, eps, n0, "hessian", "—", g_h, rel(g_h), t_h, "", one_sided))
    for r in results:
        name = "fd (fine)" if r["dg"] in args.fine else "fd"
        main_rows.append((case, eps, n0, name, f"{r['dg']:g}", r["G"], rel(r["G"]), r["seconds"],
                          r["seconds"] / t_h, None))
        diag_rows.append((case, eps, n0, r))
    main_rows.append((case, eps, n0, "fd (ShearModulus)", "0.01", sm.G, rel(sm.G), t_sm,
                      t_sm / t_h, None))
    return dict(g_h=g_h, ref=ref, one_sided=one_sided, min_gap=min_gap, near=near)


def walk(path, targets, d_eps, args, visit):
    """Relax the current state, then compress through ``targets`` in steps of at most ``d_eps``."""
    res = path.relax(args.fmax, args.steps)
    print(f"  path eps={path.eps:+.4f}: {res.nit} iterations, fmax {res.fmax:.1e}, "
          f"converged={res.converged}", flush=True)
    for target in targets:
        while abs(path.eps - target) > 1e-12:
            step = np.sign(target - path.eps) * min(d_eps, abs(target - path.eps))
            eps = round(path.eps + step, 12)
            path.strain(eps, path.gamma)
            t0 = time.perf_counter()
            res = path.relax(args.fmax, args.steps)
            print(f"  path eps={eps:+.4f}: {res.nit} iterations, {time.perf_counter() - t0:.1f} s, "
                  f"fmax {res.fmax:.1e}, converged={res.converged}", flush=True)
        visit(path)


def format_tables(main_rows, diag_rows, state_rows):
    lines = ["## States: contacts (inclusion pairs among them), open pairs with gap/σ below "
             "1e-6, 1e-3, 1e-2, smallest gap and overlap, Hessian zero modes and negative pivots",
             "", f"{'case':14s} {'eps':>6s} {'cont':>5s} {'incl':>5s} {'<1e-6':>6s} {'<1e-3':>6s} "
             f"{'<1e-2':>6s} {'min gap':>9s} {'min ovl':>9s} {'zero':>5s} {'neg':>4s}"]
    for case, eps, n0, n_incl, near, gap, ovl, zero, neg in state_rows:
        lines.append(f"{case:14s} {eps:+6.3f} {n0:5d} {n_incl:5d} {near[1e-6]:6d} {near[1e-3]:6d} "
                     f"{near[1e-2]:6d} {gap:9.2e} {ovl:9.2e} {zero:5d} {neg:4d}")
    lines += ["", "## G by method (rel. err against the first fine finite difference; "
             "speed-up = seconds / Hessian seconds)", "",
             f"{'case':14s} {'eps':>6s} {'cont':>5s} {'method':18s} {'dγ':>7s} {'G':>11s} "
             f"{'rel. err':>10s} {'s':>8s} {'FD/H':>7s}  Hessian vs fine one-sided FD"]
    for case, eps, n0, method, dg, g, err, sec, ratio, one_sided in main_rows:
        extra = ""
        if one_sided is not None:
            g1, side = one_sided
            extra = (f"  {side}: {(g - g1) / abs(g1):+.1e}" if np.isfinite(g1)
                     else "  (contacts change on both sides)")
        ratio = f"{ratio:7.1f}" if ratio != "" else f"{'':7s}"
        lines.append(f"{case:14s} {eps:+6.3f} {n0:5d} {method:18s} {dg:>7s} {g:11.5e} "
                     f"{err:+10.2e} {sec:8.2f} {ratio}{extra}")
    lines += ["", "## Contacts of the ±dγ branches (closed/opened against the state), one-sided "
              "differences, Hessian G of the branches (! = negative pivots)", "",
              f"{'case':14s} {'eps':>6s} {'dγ':>7s} {'n−/n0/n+':>13s} {'−: cl/op':>9s} "
              f"{'+: cl/op':>9s} {'same±':>5s} {'G− (bwd)':>11s} {'G+ (fwd)':>11s} "
              f"{'G_H(−dγ)':>11s} {'G_H(+dγ)':>11s} {'conv':>5s}"]
    for case, eps, n0, r in diag_rows:
        counts = f"{r['n_m']}/{n0}/{r['n_p']}"
        minus = f"{r['closed_m']}/{r['opened_m']}"
        plus = f"{r['closed_p']}/{r['opened_p']}"
        mark_m = "!" if r["neg_m"] else " "
        mark_p = "!" if r["neg_p"] else " "
        lines.append(
            f"{case:14s} {eps:+6.3f} {r['dg']:7g} {counts:>13s} {minus:>9s} {plus:>9s} "
            f"{'yes' if r['same'] else 'no':>5s} {r['g_bwd']:11.5e} {r['g_fwd']:11.5e} "
            f"{r['gh_m']:11.5e}{mark_m}{r['gh_p']:11.5e}{mark_p}{str(r['converged']):>5s}")
    return "\n".join(lines)


def run_case(case, phi0, L, strains, args, main_rows, diag_rows, state_rows):
    t0 = time.perf_counter()
    atoms = fiber_network(z=args.z, phi0=phi0, L=L, dim=3, seed=args.seed)
    print(f"\n# {case}: 3D L = {L}, z = {args.z}, phi0 = {phi0} (realised "
          f"{atoms.info.get('phi0', 0.0):.3f}), seed {args.seed}: {len(atoms)} atoms, "
          f"{atoms.info.get('n_inclusions', 0)} inclusions, built in "
          f"{time.perf_counter() - t0:.1f} s", flush=True)
    path = QuasistaticPath(atoms)
    walk(path, strains, args.d_eps, args, lambda p: measure(case, p, args, main_rows, diag_rows, state_rows))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--L", type=int, default=15)
    p.add_argument("--z", type=float, default=4.0)
    p.add_argument("--phi0", type=float, default=0.4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--strains", type=float, nargs="+", default=[0.0, -0.1, -0.2, -0.3],
                   help="compressive strains (≤ 0, visited in order) for the composite")
    p.add_argument("--bare-strains", type=float, nargs="*", default=[0.0, -0.2],
                   help="strains of the phi0 = 0 network (none: skip it)")
    p.add_argument("--d-eps", type=float, default=0.025, help="strain step of the path")
    p.add_argument("--dgammas", type=float, nargs="+", default=[0.01, 0.003, 0.001, 0.0003])
    p.add_argument("--fine", type=float, nargs="+", default=[1e-4, 3e-5],
                   help="fine steps; the first is the reference")
    p.add_argument("--fmax", type=float, default=1e-10)
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--out", help="write the tables to this text file")
    p.add_argument("--quick", action="store_true", help="L = 8, strains 0 and -0.1 (smoke run)")
    args = p.parse_args(argv)
    if args.quick:
        args.L, args.strains, args.bare_strains = 8, [0.0, -0.1], [0.0]
    start = time.perf_counter()
    print(f"{platform.node()} {platform.processor() or platform.machine()}, python "
          f"{sys.version.split()[0]}; fmax {args.fmax:g}, d_eps {args.d_eps:g}")
    main_rows, diag_rows, state_rows = [], [], []
    run_case(f"phi0={args.phi0:g}", args.phi0, args.L, args.strains, args, main_rows, diag_rows, state_rows)
    if args.bare_strains:
        run_case("phi0=0", 0.0, args.L, args.bare_strains, args, main_rows, diag_rows, state_rows)
    text = format_tables(main_rows, diag_rows, state_rows)
    total = time.perf_counter() - start
    print("\n" + text + f"\n\ntotal {total:.0f} s")
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(" ".join(["python", "benchmarks/shear_modulus.py"] + list(argv or sys.argv[1:]))
                     + "\n\n" + text + f"\n\ntotal {total:.0f} s\n")


if __name__ == "__main__":
    main()
