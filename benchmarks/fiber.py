"""Fiber-composite speed: one evaluation by parts, and one relaxation against peers.

    python benchmarks/fiber.py                       # 3D L = 15, z = 4, phi0 = 0.4 (issue 8)
    python benchmarks/fiber.py --L 10 --budget 60    # smaller and quicker

Part 1 times one energy+forces evaluation of the composite and its parts
(bonds, bends, repulsion, the compiled objective with the rigid map, a Verlet
rebuild). Part 2 strains the relaxed state at ε = −0.01 to −0.02 and relaxes it
to fmax = 1e-10 through RigidBodyFilter with

* asestiff: :class:`asestiff.QuasistaticPath`'s default for networks
  (compiled L-BFGS warm-up, then L-BFGS preconditioned by the exact Hessian),
* asestiff.LBFGS plain (the compiled loop, no preconditioner),
* FIRE 2.0 in numba on the same kernels (benchmarks/fire.py; best of dt_0),
* ase.optimize.FIRE and ase.optimize.LBFGS on the same filter,
* SciPy L-BFGS-B on the filter's dof vector (gtol = fmax, ftol = 0),

each with a wall-time budget; a method that does not converge within it is
reported with the fmax it reached. Prints a table; ratios are seconds
against asestiff's.
"""

import argparse
import sys
import time

import numpy as np

sys.path.insert(0, __file__.rsplit("/", 1)[0])

from asestiff import LBFGS, QuasistaticPath, RigidBodyFilter, fiber_network  # noqa: E402
from asestiff.kernels.bend import bend_terms_3d  # noqa: E402
from asestiff.kernels.central import pair_terms_3d  # noqa: E402
from asestiff.kernels.relax import objective  # noqa: E402


def timed(fn, repeat):
    fn()
    start = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - start) / repeat


def evaluation_table(atoms, repeat=200):
    calc = atoms.calc
    x = np.ascontiguousarray(atoms.positions)
    cell = atoms.cell.array
    lists = calc.verlet.ensure(x, cell)
    pairs, bonds, bends = (lists.by_name[name] for name in calc.part_names)
    f = np.zeros_like(x)
    vir = np.zeros((3, 3))
    rows = [
        ("bonds", len(bonds[0]), timed(lambda: pair_terms_3d(x, *bonds[:5], bonds[5], True, f, vir, True), repeat)),
        ("bends", len(bends[0]), timed(lambda: bend_terms_3d(x, *bends, True, f, vir, True), repeat)),
        ("repulsion", len(pairs[0]), timed(lambda: pair_terms_3d(x, *pairs[:5], pairs[5], True, f, vir, True), repeat)),
    ]
    filt = RigidBodyFilter(atoms)
    obj = LBFGS(filt)._obj
    q, xa, rigid, _, _ = obj.compiled_start()
    g = np.empty_like(q)
    rows.append(("objective (rigid map + all terms)", len(q),
                 timed(lambda: objective(q, 3, rigid, *lists, xa, g), repeat)))
    rows.append(("Verlet rebuild", len(pairs[0]), timed(lambda: calc.verlet.rebuild(x, cell), 10)))
    print("\n## One evaluation (3D composite)\n")
    print(f"{'part':36s} {'terms':>7s} {'us':>9s}")
    for name, n, sec in rows:
        print(f"{name:36s} {n:7d} {sec * 1e6:9.1f}")
    return rows


def start_state(args):
    atoms = fiber_network(z=args.z, phi0=args.phi0, L=args.L, dim=3, seed=args.seed)
    path = QuasistaticPath(atoms)
    path.strain(-0.01)
    res = path.relax(args.fmax, 100_000)
    print(f"start: eps = -0.01 relaxed ({res.nit} iterations, {res.seconds:.1f} s, "
          f"converged={res.converged}); now strained to -0.02")
    path.strain(-0.02)
    return atoms, path.save()


def fresh(atoms, state):
    a = atoms.copy()
    a.calc = atoms.calc.copy()
    path = QuasistaticPath(a)
    path.restore(state)
    return a, path


def run_asestiff(atoms, state, args):
    _, path = fresh(atoms, state)
    res = path.relax(args.fmax, 10**6)
    return res.converged, res.fmax, res.energy, res.seconds, res.nit


def run_plain(atoms, state, args):
    a, path = fresh(atoms, state)
    opt = LBFGS(path.rigid, memory=5)
    start = time.perf_counter()
    converged = False
    while time.perf_counter() - start < args.budget and not converged:
        converged = opt.run(fmax=args.fmax, steps=20_000)
    return (converged, opt.result.fmax, a.get_potential_energy(), time.perf_counter() - start,
            opt.nsteps)


def run_fire2(atoms, state, args):
    from fire import fire_relax

    best = None
    for dt0 in (0.01, 0.03):
        a, path = fresh(atoms, state)
        # Iterations that fit half the budget (each costs about one evaluation).
        probe = fire_relax(path.rigid, fmax=args.fmax, steps=200, dt0=dt0)
        a, path = fresh(atoms, state)
        steps = max(200, int(0.5 * args.budget / (probe["seconds"] / max(probe["nit"], 1))))
        out = fire_relax(path.rigid, fmax=args.fmax, steps=steps, dt0=dt0)
        row = (out["converged"], out["fmax"], out["energy"], out["seconds"], out["nit"], dt0)
        if best is None or (row[0] and (not best[0] or row[3] < best[3])) or \
                (not best[0] and not row[0] and row[1] < best[1]):
            best = row
    return best


def run_ase(cls_name, atoms, state, args):
    import ase.optimize

    a, path = fresh(atoms, state)
    opt = getattr(ase.optimize, cls_name)(path.rigid, logfile=None)
    start = time.perf_counter()
    converged = False
    for converged in opt.irun(fmax=args.fmax, steps=10**7):
        if time.perf_counter() - start > args.budget:
            break
    fmax = float(np.sqrt(np.max(np.sum(path.rigid.get_forces() ** 2, axis=1))))
    return converged, fmax, a.get_potential_energy(), time.perf_counter() - start, opt.nsteps


def run_scipy(atoms, state, args):
    from scipy.optimize import minimize

    a, path = fresh(atoms, state)
    filt = path.rigid
    start = time.perf_counter()

    def fun(q):
        filt.set_dofs(q)
        return filt.get_potential_energy(), -filt.get_generalized_forces()

    class Budget(Exception):
        pass

    def callback(q):
        if time.perf_counter() - start > args.budget:
            raise Budget

    try:
        res = minimize(fun, filt.get_dofs(), jac=True, method="L-BFGS-B", callback=callback,
                       options=dict(maxiter=10**7, maxfun=10**7, gtol=args.fmax, ftol=0.0,
                                    maxcor=10))
        nit = res.nit
    except Budget:
        nit = -1
    fmax = float(np.sqrt(np.max(np.sum(filt.get_forces() ** 2, axis=1))))
    return fmax <= args.fmax, fmax, a.get_potential_energy(), time.perf_counter() - start, nit


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--L", type=int, default=15)
    p.add_argument("--z", type=float, default=4.0)
    p.add_argument("--phi0", type=float, default=0.4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fmax", type=float, default=1e-10)
    p.add_argument("--budget", type=float, default=300.0, help="seconds per peer")
    p.add_argument("--skip", nargs="*", default=[], help="methods to leave out")
    args = p.parse_args(argv)
    atoms = fiber_network(z=args.z, phi0=args.phi0, L=args.L, dim=3, seed=args.seed)
    print(f"3D composite L = {args.L}, z = {args.z}, phi0 = {args.phi0}: {len(atoms)} atoms, "
          f"{len(atoms.calc.bonds)} bonds, {len(atoms.calc.bend_pairs)} bends, "
          f"{atoms.info['n_inclusions']} inclusions")
    evaluation_table(atoms)
    atoms, state = start_state(args)
    methods = [("asestiff (warm-up + exact-Hessian precon L-BFGS)", run_asestiff),
               ("asestiff.LBFGS plain compiled", run_plain),
               ("FIRE 2.0 numba (best dt0)", run_fire2),
               ("ase.optimize.FIRE", lambda *a: run_ase("FIRE", *a)),
               ("ase.optimize.LBFGS", lambda *a: run_ase("LBFGS", *a)),
               ("scipy L-BFGS-B", run_scipy)]
    print(f"\n## Relaxation eps -0.01 -> -0.02 to fmax {args.fmax:g} (budget {args.budget:g} s)\n")
    print(f"{'method':50s} {'conv':>5s} {'fmax':>9s} {'E - E_ref':>10s} {'s':>8s} {'ratio':>7s} {'iter':>8s}")
    ref = None
    for name, fn in methods:
        if any(word in name for word in args.skip):
            continue
        row = fn(atoms, state, args)
        converged, fmax, energy, seconds, nit = row[:5]
        if ref is None:
            ref = (energy, seconds)
        extra = f"  dt0={row[5]}" if len(row) > 5 else ""
        print(f"{name:50s} {str(bool(converged)):>5s} {fmax:9.2e} {energy - ref[0]:10.2e} "
              f"{seconds:8.1f} {seconds / ref[1]:7.1f} {nit:8d}{extra}", flush=True)


if __name__ == "__main__":
    main()
