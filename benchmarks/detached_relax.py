"""Why composites with detached inclusions (Fig. S12) relax 5–30× slower than attached ones.

Builds the same 3D sample (z = 4, κ = 1e-4, equilibrated placement) with attached and with
detached inclusions, compresses each quasistatically (dε = 0.025, every state to
fmax = 1e-10 by ``QuasistaticPath.relax``, the default strategy), and prints per step the
iterations and evaluations of each stage (warm-up, block-Jacobi, exact Hessian), the
seconds, H_R/H, and the contacts at the relaxed state: node–sphere and sphere–sphere pairs
that overlap, and how many of them overlap by less than 1e-6 of the radius ("grazing").

    python benchmarks/detached_relax.py                 # L = 10, φ0 = 0.4, to −0.1
    python benchmarks/detached_relax.py --L 15 --eps -0.075

A detached sphere has no stiffness of its own: it is held only by one-sided contacts with
network nodes (and other spheres) that the compression presses onto it. Its relaxed state
has tens of grazing contacts whose forces balance the soft (bending, κ = 1e-4) network,
so every line search crosses contact boundaries where the Hessian jumps by μ_R/r².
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


def run(L, phi0, attached, eps_end, d_eps, seed):
    atoms = fiber_network(z=4.0, phi0=phi0, L=L, dim=3, seed=seed, placement="equilibrated",
                          attached=attached)
    path = QuasistaticPath(atoms)
    print(f"\n{'attached' if attached else 'detached'}: {len(atoms)} atoms, "
          f"{atoms.info.get('n_inclusions')} inclusions")
    print("| ε | converged | iterations (block, exact) | evaluations (block, exact) | "
          "s | H_R/H | node–sphere overlaps (< 1e-6) | sphere pairs overlapping |")
    print("|---|---|---|---|---|---|---|---|")
    total = 0.0
    for k in range(1, int(round(abs(eps_end) / d_eps)) + 1):
        path.strain(-k * d_eps)
        t = time.perf_counter()
        res = path.relax(1e-10, 200_000)
        dt = time.perf_counter() - t
        total += dt
        out = path.evaluate()
        node_ov, pair_ov = contacts(atoms)
        share = out["energy_repulsion"] / out["energy"] if out["energy"] > 0 else 0.0
        grazing = int(((node_ov > 0) & (node_ov < 1e-6)).sum())
        print(f"| {path.eps:+.3f} | {res.converged} | {res.nit} ({res.block_nit}, "
              f"{res.precon_nit}) | {res.nfev} ({res.block_nfev}, {res.precon_nfev}) | "
              f"{dt:.1f} | {share:.3f} | {(node_ov > 0).sum()} ({grazing}) | "
              f"{(pair_ov > 0).sum()} |", flush=True)
    return total


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--L", type=int, default=10)
    p.add_argument("--phi0", type=float, default=0.4)
    p.add_argument("--eps", type=float, default=-0.1, help="last compression strain")
    p.add_argument("--d-eps", type=float, default=0.025)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    times = {a: run(args.L, args.phi0, a, args.eps, args.d_eps, args.seed) for a in (True, False)}
    print(f"\nrelaxation seconds to ε = {args.eps:+g}: attached {times[True]:.1f}, "
          f"detached {times[False]:.1f} (ratio {times[False] / times[True]:.1f})")


if __name__ == "__main__":
    main()
