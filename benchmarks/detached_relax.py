"""Why composites with detached inclusions (Fig. S12) relax 5–30× slower than attached ones,
and what anticipated contacts (``contact_reach``) do about it.

Builds the same 3D sample (z = 4, κ = 1e-4, equilibrated placement) with attached and with
detached inclusions, compresses each quasistatically (dε = 0.025, every state to
fmax = 1e-10 by ``QuasistaticPath.relax``, the default strategy), and prints per step the
iterations and evaluations of each stage (warm-up, block-Jacobi, exact Hessian), the
seconds, H_R/H, and the contacts at the relaxed state: node–sphere and sphere–sphere pairs
that overlap, and how many of them overlap by less than 1e-6 of the radius ("grazing").
The detached sample is relaxed twice, side by side: as the attached one (reach 0) and with
``QuasistaticPath(contact_reach=REACH)``.

    python benchmarks/detached_relax.py                 # L = 10, φ0 = 0.4, to −0.1
    python benchmarks/detached_relax.py --L 15 --eps -0.1 --cases attached reach

A detached sphere has no stiffness of its own: it is held only by one-sided contacts with
network nodes (and other spheres) that the compression presses onto it. Its relaxed state
has tens of grazing contacts whose forces balance the soft (bending, κ = 1e-4) network.
Its block-Jacobi block is the contacts' stiffness (μ_R/r² = 25 each), not the network's
that holds it, so it moves too slowly, and every step that closes a contact is cut short
by the line search. With a reach the preconditioner counts the pairs within that relative
gap as touching and takes one block per sphere and the nodes at it.
"""

import argparse
import time

import numpy as np

from asestiff import QuasistaticPath, fiber_network


def contacts(atoms):
    """(node–sphere overlaps, sphere–sphere overlaps): overlap 1 − u/r of every pair closer
    than 1e-3 of contact, minimum-image (r the sphere's radius, or the sum of two)."""
    inc = atoms.calc.inclusions
    x, cell = atoms.positions, atoms.cell.array
    inv = np.linalg.inv(cell)
    centres, radii = np.asarray(inc["centres"]), np.asarray(inc["radii"], float)
    nodes = np.flatnonzero(np.asarray(inc["body"]) < 0)
    node_ov, pair_ov = [], []

    def wrapped(d):
        return d - np.round(d @ inv) @ cell

    for m, c in enumerate(centres):
        ov = 1.0 - np.linalg.norm(wrapped(x[nodes] - x[c]), axis=1) / radii[m]
        node_ov.extend(ov[ov > -1e-3])
        for n in range(m + 1, len(centres)):
            d = np.linalg.norm(wrapped(x[centres[n]] - x[c]))
            ov2 = 1.0 - d / (radii[m] + radii[n])
            if ov2 > -1e-3:
                pair_ov.append(ov2)
    return np.asarray(node_ov), np.asarray(pair_ov)


def run(L, phi0, attached, eps_end, d_eps, seed, reach=0.0, steps=200_000):
    """Relax the compression steps; returns (seconds, iterations, evaluations, converged)."""
    atoms = fiber_network(z=4.0, phi0=phi0, L=L, dim=3, seed=seed, placement="equilibrated",
                          attached=attached)
    path = QuasistaticPath(atoms, contact_reach=reach)
    print(f"\n{'attached' if attached else 'detached'}, contact_reach {reach:g}: {len(atoms)} "
          f"atoms, {atoms.info.get('n_inclusions')} inclusions")
    print("| ε | converged | iterations (block, exact) | evaluations (block, exact) | "
          "s | H_R/H | node–sphere overlaps (< 1e-6) | sphere pairs overlapping |")
    print("|---|---|---|---|---|---|---|---|")
    total, nit, nfev, ok = 0.0, 0, 0, True
    for k in range(1, int(round(abs(eps_end) / d_eps)) + 1):
        path.strain(-k * d_eps)
        t = time.perf_counter()
        res = path.relax(1e-10, steps)
        dt = time.perf_counter() - t
        total += dt
        nit += res.nit
        nfev += res.nfev
        ok = ok and res.converged
        out = path.evaluate()
        node_ov, pair_ov = contacts(atoms)
        share = out["energy_repulsion"] / out["energy"] if out["energy"] > 0 else 0.0
        grazing = int(((node_ov > 0) & (node_ov < 1e-6)).sum())
        print(f"| {path.eps:+.3f} | {res.converged} | {res.nit} ({res.block_nit}, "
              f"{res.precon_nit}) | {res.nfev} ({res.block_nfev}, {res.precon_nfev}) | "
              f"{dt:.1f} | {share:.3f} | {(node_ov > 0).sum()} ({grazing}) | "
              f"{(pair_ov > 0).sum()} |", flush=True)
    return total, nit, nfev, ok


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--L", type=int, default=10)
    p.add_argument("--phi0", type=float, default=0.4)
    p.add_argument("--eps", type=float, default=-0.1, help="last compression strain")
    p.add_argument("--d-eps", type=float, default=0.025)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--reach", type=float, default=3e-4, help="contact_reach of case 'reach'")
    p.add_argument("--steps", type=int, default=200_000, help="iteration limit a step")
    p.add_argument("--cases", nargs="+", default=["attached", "detached", "reach"],
                   choices=["attached", "detached", "reach"],
                   help="attached; detached (reach 0); detached with --reach")
    args = p.parse_args(argv)
    # Compile every kernel first (a small sample, one step, both settings), so that no
    # case below pays for it.
    for attached, reach in ((True, 0.0), (False, args.reach)):
        run(6, args.phi0, attached, -args.d_eps, args.d_eps, args.seed, reach)
    print("\n(the L = 6 runs above compiled the kernels)")
    setting = {"attached": (True, 0.0), "detached": (False, 0.0), "reach": (False, args.reach)}
    out = {c: run(args.L, args.phi0, *setting[c][:1], args.eps, args.d_eps, args.seed,
                  setting[c][1], args.steps) for c in args.cases}
    print(f"\nto ε = {args.eps:+g}, L = {args.L}, φ0 = {args.phi0}, seed {args.seed} "
          f"(one process):")
    print("| case | converged | s | iterations | evaluations | s / s(attached) |")
    print("|---|---|---|---|---|---|")
    ref = out.get("attached", (np.nan,))[0]
    for c, (t, nit, nfev, ok) in out.items():
        print(f"| {c} | {ok} | {t:.1f} | {nit} | {nfev} | {t / ref:.2f} |")
    if "detached" in out and "reach" in out:
        d, r = out["detached"], out["reach"]
        print(f"\ncontact_reach {args.reach:g} against 0, detached: {d[0] / r[0]:.1f}× less "
              f"time, {d[1] / r[1]:.1f}× fewer iterations, {d[2] / r[2]:.1f}× fewer evaluations")


if __name__ == "__main__":
    main()
