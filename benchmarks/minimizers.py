"""Minimizer benchmark: asestiff.LBFGS against a numba FIRE 2.0, ASE, SciPy and JAX-MD.

Same random start, same energy, relaxed to fmax = 1e-10 (per-particle force
norm). Prints one table per case with wall and CPU time (median of --repeat
runs; slow peers run once, stopped after --budget wall seconds), the CPU-time
ratio to asestiff.LBFGS (CPU time: the machine may be shared), evaluations,
final energy per particle, final fmax and convergence; then, per asestiff
row, the CPU time per iteration and per Verlet-list build in units of one
evaluation; then the cost of one energy+forces evaluation.

Run:  python benchmarks/minimizers.py [--repeat 3] [--budget 120] [--cases ...]
JAX-MD, vesin and matscipy are not dependencies: the peers live in
benchmarks/peers.py (see its header for the install line); missing ones are
reported, not faked.
"""

import argparse
import os
import statistics
import sys
import time

import numpy as np

from asestiff import LBFGS, RopeCalculator, apply_strain
from asestiff.structures import delaunay_ropes, random_packing

sys.path.insert(0, os.path.dirname(__file__))

FMAX = 1e-10


def packing_case(dim, n, phi, seed=0):
    atoms = random_packing(dim, n, phi, seed=seed)
    atoms.calc = RopeCalculator(atoms.arrays["radii"], np.zeros((0, 2), np.int64), np.zeros(0))
    return atoms


def stretched_rope_case(seed=0, n=1000, phi0=0.15, eps=-0.5):
    """Delaunay ropes on a relaxed no-overlap packing, compressed affinely to eps."""
    atoms = packing_case(3, n, phi0, seed)
    LBFGS(atoms).run(fmax=1e-12)
    assert atoms.get_potential_energy() < 1e-20 * n, "packing not overlap-free"
    ropes, shifts, rest = delaunay_ropes(atoms.positions, atoms.cell.array, 3)
    atoms.calc = RopeCalculator(atoms.arrays["radii"], ropes, rest, shifts)
    apply_strain(atoms, eps)
    return atoms


def critical_rope_case(seed=0, n=1000, phi0=0.1, eps_c=-0.58, d_eps=-0.01):
    """The rope protocol's dearest scene: the first stressed state, next to the threshold.

    A Fig. 2b sample (3D, λ_c = 1; :func:`asestiff.structures.rope_packing` with the
    CLI's parameters) stepped by ``d_eps`` up to the step before ``eps_c``, each
    floppy state relaxed until H/V ≤ ½ threshold (the protocol's floppy stop),
    then strained to ``eps_c``: φ0 = 0.1, seed 0 is stressed there with relaxed
    H/V = 1.2 × 10⁻¹¹ (1.2 × the threshold), and the protocol must converge it
    to call ε_c certain (``benchmarks/RESULTS.md``). An equivalent path, not
    the protocol's own iterates: L-BFGS (m = 5) takes 232 155 iterations on
    this state and 222 750 on the protocol's.
    """
    from asestiff.structures import rope_packing
    from asestiff.protocols.quasistatic import QuasistaticPath

    atoms = rope_packing(3, n, phi0, seed, lambda_c=1.0, mu=1e-5, mu_p=1.0, growth_steps=20)
    path = QuasistaticPath(atoms, memory=5)
    k_c = int(round(eps_c / d_eps))
    for k in range(1, k_c):
        path.strain(k * d_eps)
        # the protocol's certain=True budget (settle_iter) for the states before ε_c
        res = path.relax(1e-9, 5_000_000, energy_target=0.5e-11 * path.volume)
        assert res.converged, res.message
    path.strain(eps_c)
    return atoms


CASES = {
    "3d-phi0.6": lambda: packing_case(3, 1000, 0.6),
    "3d-phi0.7": lambda: packing_case(3, 1000, 0.7),
    "2d-phi0.8": lambda: packing_case(2, 900, 0.8),
    "2d-phi0.9": lambda: packing_case(2, 900, 0.9),
    "rope-3d-phi0.15-eps-0.5": stretched_rope_case,
    "rope-3d-phi0.1-eps_c": critical_rope_case,
}


def fresh(atoms):
    copy = atoms.copy()
    copy.calc = atoms.calc.copy()
    return copy


def fmax_of(forces):
    return float(np.sqrt((forces**2).sum(axis=1).max()))


class Budget(Exception):
    pass


def evaluation_cpu(atoms, reps=2000):
    """CPU seconds of one energy+gradient evaluation of the compiled loop at ``atoms``."""
    from asestiff.kernels.relax import identity_map, objective

    calc = atoms.calc
    dim = calc.check_atoms(atoms)
    x = np.ascontiguousarray(atoms.positions[:, :dim]).ravel().copy()
    terms = calc.verlet.ensure(x.reshape(-1, dim), atoms.cell.array)
    rigid, xa, g = identity_map(dim), x.copy(), np.empty_like(x)
    objective(x, dim, rigid, *terms, xa, g)
    t = time.process_time()
    for _ in range(reps):
        objective(x, dim, rigid, *terms, xa, g)
    return (time.process_time() - t) / reps


def run_asestiff(atoms, budget, python_loop=False, **kwargs):
    """asestiff.LBFGS (compiled loop unless ``python_loop``), stopped at the budget.

    Also the cost profile in CPU time: list builds (timed around the Verlet
    list's build) and one evaluation at the final state (its lists).
    """
    opt = LBFGS(atoms, **kwargs)
    if python_loop:
        opt.attach(lambda: None)  # an observer forces the Python loop
    verlet = atoms.calc.verlet
    build = verlet._build
    builds = [0, 0.0]

    def timed_build(*args, **kw):
        t = time.process_time()
        try:
            return build(*args, **kw)
        finally:
            builds[0] += 1
            builds[1] += time.process_time() - t

    verlet._build = timed_build
    start = time.perf_counter()

    def stop(energy, gradient, x):
        return "budget" if time.perf_counter() - start > budget else None

    cpu = time.process_time()
    opt.run(fmax=FMAX, steps=10**8, stop=stop)
    cpu = time.process_time() - cpu
    verlet._build = build
    r = opt.result
    return dict(seconds=r.seconds, cpu=cpu, n_evals=r.nfev, energy=r.energy, fmax=r.fmax,
                converged=r.converged and r.message != "budget", nit=r.nit,
                n_builds=builds[0], build_cpu=builds[1], eval_cpu=evaluation_cpu(atoms))


def cost_line(label, r):
    """CPU time per iteration and per list build of an asestiff row, in evaluations."""
    ev, nit = r["eval_cpu"], max(r["nit"], 1)
    nb = max(r["n_builds"], 1)
    return (f"  {label:32s} {r['cpu'] / nit / ev:5.2f} evaluations per iteration "
            f"({(r['cpu'] - r['build_cpu']) / nit / ev:4.2f} without list builds, "
            f"{r['n_evals'] / nit:4.2f} evaluated in the line search); "
            f"{r['n_builds']} list builds, one per {r['nit'] / nb:5.1f} iterations, "
            f"{r['build_cpu'] / nb / ev:5.1f} evaluations ({r['build_cpu'] / nb * 1e3:.2f} ms) each; "
            f"one evaluation {ev * 1e6:.1f} µs")


def run_fire2(atoms, budget, dt0s=(0.1, 0.3, 1.0)):
    """FIRE 2.0 in numba on the same kernels (benchmarks/fire.py), best of a few dt_0.

    Each dt_0 runs until converged or ``budget`` wall seconds are spent.
    """
    from fire import fire_relax

    fire_relax(fresh(atoms), fmax=FMAX, steps=50, dt0=dt0s[0])  # compile outside the timings
    best = None
    for dt0 in dt0s:
        cpu = time.process_time()
        out = fire_relax(fresh(atoms), fmax=FMAX, steps=10**9, dt0=dt0, budget=budget)
        cpu = time.process_time() - cpu
        row = dict(seconds=out["seconds"], cpu=cpu, n_evals=out["nfev"], energy=out["energy"],
                   fmax=out["fmax"], converged=out["converged"], dt0=dt0)
        # The fastest converged run, else the one that got furthest (lowest fmax).
        rank = (lambda r: (r["converged"], -r["cpu"] if r["converged"] else -r["fmax"]))
        if best is None or rank(row) > rank(best):
            best = row
    return best


def run_ase(atoms, budget, optimizer):
    """ASE optimizer with its defaults on the asestiff calculator, stopped at the budget."""
    opt = optimizer(atoms, logfile=None)
    start = time.perf_counter()
    nev = [0]

    def count():
        nev[0] += 1
        if time.perf_counter() - start > budget:
            raise Budget

    opt.attach(count, interval=1)
    converged = False
    cpu = time.process_time()
    try:
        converged = opt.run(fmax=FMAX, steps=10**8)
    except Budget:
        pass
    cpu = time.process_time() - cpu
    seconds = time.perf_counter() - start
    forces = atoms.get_forces()
    return dict(seconds=seconds, cpu=cpu, n_evals=nev[0], energy=atoms.get_potential_energy(),
                fmax=fmax_of(forces), converged=bool(converged))


def run_scipy(atoms, budget):
    """scipy L-BFGS-B (ftol = 0, gtol = 0: only fmax decides) on the array path."""
    from scipy.optimize import minimize

    calc = atoms.calc
    dim = calc.check_atoms(atoms)
    n = len(atoms)
    cell = atoms.cell.array
    start = time.perf_counter()
    state = dict(nev=0, best=None)

    class Done(Exception):
        pass

    def fun(x):
        state["nev"] += 1
        out = calc.evaluate(x.reshape(n, dim), cell)
        forces = out["forces"]
        state["best"] = (out["energy"], fmax_of(forces), x.copy())
        if fmax_of(forces) <= FMAX:
            raise Done
        if time.perf_counter() - start > budget:
            raise Budget
        return out["energy"], -forces.ravel()

    x0 = atoms.positions[:, :dim].ravel().copy()
    converged = False
    message = ""
    cpu = time.process_time()
    try:
        res = minimize(fun, x0, jac=True, method="L-BFGS-B",
                       options=dict(ftol=0.0, gtol=0.0, maxiter=10**7, maxfun=10**8, maxcor=20))
        message = res.message
    except Done:
        converged = True
    except Budget:
        message = "budget"
    energy, fm, _ = state["best"]
    return dict(seconds=time.perf_counter() - start, cpu=time.process_time() - cpu,
                n_evals=state["nev"], energy=energy,
                fmax=fm, converged=converged, message=str(message))


def run_jaxmd(atoms, budget):
    import peers

    dim = atoms.calc.check_atoms(atoms)
    length = atoms.cell.array[0, 0]
    # The peer compiles and warms up on a first full run, then times a second.
    return peers.jaxmd_fire(atoms.positions[:, :dim], atoms.calc.radii, length,
                            fmax=FMAX, max_steps=200_000)


def median_run(fn, atoms, repeat, budget, **kwargs):
    runs = [fn(fresh(atoms), budget, **kwargs) for _ in range(repeat)]
    best = runs[-1]  # its counts and cost profile (the last run: no first-call costs)
    best["seconds"] = statistics.median(r["seconds"] for r in runs)
    best["cpu_median"] = statistics.median(r["cpu"] for r in runs)
    return best


def eval_costs(atoms):
    """Microseconds per energy+forces evaluation along different paths."""
    dim = atoms.calc.check_atoms(atoms)
    calc = atoms.calc
    x = np.ascontiguousarray(atoms.positions[:, :dim])
    cell = atoms.cell.array
    calc.evaluate(x, cell)
    reps = 400
    t = time.perf_counter()
    for _ in range(reps):
        calc.evaluate(x, cell)
    out = {"asestiff kernel (evaluate)": (time.perf_counter() - t) / reps * 1e6}
    from asestiff.kernels.relax import energy_gradient

    terms = calc.verlet.ensure(x, cell)
    flat, grad = np.ascontiguousarray(x).ravel(), np.empty(x.size)
    energy_gradient(flat, dim, *terms, grad)
    t = time.perf_counter()
    for _ in range(reps):
        energy_gradient(flat, dim, *terms, grad)
    out["asestiff compiled loop's evaluation"] = (time.perf_counter() - t) / reps * 1e6
    a = fresh(atoms)
    a.get_forces()
    t = time.perf_counter()
    for k in range(reps // 4):
        a.positions[0, 0] += 1e-12 * (-1) ** k  # defeat the results cache, keep the lists
        a.get_forces()
    out["asestiff via ASE Calculator"] = (time.perf_counter() - t) / (reps // 4) * 1e6
    try:
        import peers

        length = cell[0, 0]
        out["JAX-MD soft_sphere (jit)"] = peers.jaxmd_eval_cost(x, calc.radii, length)
        out["ASE + vesin + numpy"] = peers.vesin_eval_cost(x, calc.radii, length)
        if hasattr(peers, "matscipy_eval_cost"):
            try:
                out["ASE + matscipy"] = peers.matscipy_eval_cost(x, calc.radii, length)
            except (ImportError, NotImplementedError) as err:
                out["ASE + matscipy"] = f"n/a ({err})"
    except ImportError as err:
        out["peers"] = f"n/a ({err})"
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--budget", type=float, default=120.0,
                        help="seconds after which a slow peer is stopped")
    parser.add_argument("--cases", nargs="*", default=list(CASES))
    parser.add_argument("--no-precon", action="store_true",
                        help="skip the precon='hessian' rows (slow; see RESULTS.md)")
    parser.add_argument("--peers", nargs="*",
                        default=["fire2", "ase-lbfgs", "ase-fire", "scipy", "jaxmd"])
    args = parser.parse_args(argv)
    import platform

    print(f"# machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"fmax = {FMAX:g}; median of {args.repeat} for asestiff")
    from ase.optimize import FIRE as AseFIRE
    from ase.optimize import LBFGS as AseLBFGS

    for name in args.cases:
        atoms = CASES[name]()
        n = len(atoms)
        # Load the compiled kernels (list rebuilds included) outside the timings.
        LBFGS(fresh(atoms)).run(fmax=1e-2, steps=60)
        repeat = 1 if name.startswith("rope") else args.repeat  # minutes per run there
        rows = [("asestiff.LBFGS", median_run(run_asestiff, atoms, repeat, args.budget))]
        rows.append(("asestiff.LBFGS memory=5",
                     median_run(run_asestiff, atoms, repeat, args.budget, memory=5)))
        rows.append(("asestiff.LBFGS Python loop",
                     median_run(run_asestiff, atoms, 1, args.budget, python_loop=True)))
        if not args.no_precon:
            rows.append(("asestiff.LBFGS precon=hessian",
                         median_run(run_asestiff, atoms, 1, args.budget, precon="hessian")))
        peer_fns = {
            "fire2": ("FIRE 2.0 numba (same kernels)", run_fire2),
            "ase-lbfgs": ("ase.optimize.LBFGS", lambda a, b: run_ase(a, b, AseLBFGS)),
            "ase-fire": ("ase.optimize.FIRE", lambda a, b: run_ase(a, b, AseFIRE)),
            "scipy": ("scipy L-BFGS-B", run_scipy),
            "jaxmd": ("JAX-MD fire_descent", run_jaxmd),
        }
        for key in args.peers:
            label, fn = peer_fns[key]
            if key == "jaxmd" and name.startswith("rope"):
                continue  # JAX-MD has no rope energy; soft spheres only
            try:
                rows.append((label, fn(fresh(atoms), args.budget)))
            except ImportError as err:
                rows.append((label, dict(error=str(err))))
        ref = rows[0][1].get("cpu_median", rows[0][1]["cpu"])
        print(f"\n## {name} (N = {n})")
        print("| method | wall s | CPU s | CPU ratio to asestiff | evals | E/N | fmax | converged |")
        print("|---|---:|---:|---:|---:|---:|---:|---|")
        for label, r in rows:
            if "error" in r:
                print(f"| {label} | n/a | | | | | | {r['error']} |")
                continue
            cpu = r.get("cpu_median", r["cpu"])
            flag = "yes" if r["converged"] else ("no (budget)" if r["seconds"] >= args.budget
                                                 else "no")
            bound = ">" if not r["converged"] and r["seconds"] >= args.budget else ""
            print(f"| {label} | {r['seconds']:.3f} | {cpu:.3f} | {bound}{cpu / ref:.2f} | "
                  f"{r['n_evals']} | {r['energy'] / n:.3e} | {r['fmax']:.1e} | {flag} |")
        print("\ncost in CPU time (last run; in evaluations of the compiled loop at the final state):")
        for label, r in rows:
            if label.startswith("asestiff.LBFGS") and "eval_cpu" in r:
                print(cost_line(label, r))
        print("\nevaluation cost (µs, energy + forces):")
        for label, cost in eval_costs(atoms).items():
            print(f"  {label:32s} {cost if isinstance(cost, str) else f'{cost:9.1f}'}")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
