"""Tutorial 2: a fiber network with rigid inclusions under quasistatic compression.

Builds the paper's composite (packing-derived network, z0 ≈ 8 diluted to z,
bending κ, rigid spherical inclusions of radius 2 attached by free joints,
repulsion μ_R; :func:`asestiff.fiber_network`), compresses it uniaxially in
steps of dε with zero lateral strain, relaxes every state to fmax through
:class:`asestiff.RigidBodyFilter` (:class:`asestiff.QuasistaticPath`), and
records per step H/V, H_S/H, H_B/H, H_R/H, the relaxation counts and times.
The frames go to an extxyz trajectory (``ase gui FILE``); the Fig. 3-style
pictures at the first and the last strain go to ``--figures`` (default
``results/figures``, untracked; ``--figures docs/figures`` replaces the committed ones).

    python tutorials/02_fiber_composite.py --quick     # L = 6, to ε = −0.05 (seconds)
    python tutorials/02_fiber_composite.py             # L = 15, z = 4, φ0 = 0.3, to ε = −0.35

The full run resumes: every finished step is appended to the JSON record and
its state saved, so a rerun continues after the last finished step.
"""

import argparse
import json
import os
import sys
import time

import numpy as np

import asestiff
from asestiff import QuasistaticPath, fiber_network
from asestiff.trajectory import TrajectoryWriter, read_trajectory


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="small, fast run (L = 6, to -0.05); results and figures go to "
                        "OUTDIR/quick (--figures is not used)")
    p.add_argument("--L", type=int, default=15, help="box side (nodes L^3)")
    p.add_argument("--z", type=float, default=4.0, help="target connectivity")
    p.add_argument("--phi0", type=float, default=0.3, help="inclusion volume fraction")
    p.add_argument("--kappa", type=float, default=1e-4, help="bending modulus")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--d-eps", type=float, default=-0.01, help="strain step")
    p.add_argument("--eps-max", type=float, default=-0.35, help="last strain")
    p.add_argument("--fmax", type=float, default=1e-10, help="force tolerance of each relaxation")
    p.add_argument("--max-iter", type=int, default=100_000, help="iterations per relaxation")
    p.add_argument("--outdir", default="results", help="record, state and trajectory")
    p.add_argument("--figures", default=os.path.join("results", "figures"),
                   help="where the pictures go (untracked; --figures docs/figures replaces "
                        "the committed ones)")
    args = p.parse_args(argv)
    if args.quick:
        args.L, args.eps_max, args.outdir = 6, -0.05, os.path.join(args.outdir, "quick")
        args.figures = args.outdir
    if not args.d_eps < 0 or not -1 < args.eps_max < 0:
        p.error("--d-eps must be < 0 and --eps-max in (-1, 0)")
    return args


def main(argv=None):
    args = parse(argv)
    os.makedirs(args.outdir, exist_ok=True)
    os.makedirs(args.figures, exist_ok=True)
    stem = f"composite_3d_L{args.L}_z{args.z:g}_phi{args.phi0:g}_kappa{args.kappa:g}_s{args.seed}"
    record_path = os.path.join(args.outdir, stem + ".json")
    state_path = os.path.join(args.outdir, stem + ".state.npz")
    traj_path = os.path.join(args.outdir, stem + ".extxyz")
    start = time.perf_counter()
    atoms = fiber_network(z=args.z, phi0=args.phi0, L=args.L, dim=3, seed=args.seed,
                          kappa=args.kappa)
    build_seconds = time.perf_counter() - start
    record = dict(version=asestiff.__version__, parameters=vars(args), info={
        k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in atoms.info.items()},
        build_seconds=build_seconds, steps=[])
    path = QuasistaticPath(atoms)
    if os.path.exists(record_path) and os.path.exists(state_path):
        with open(record_path) as fh:
            record["steps"] = json.load(fh)["steps"]
        saved = np.load(state_path)
        path.restore((saved["positions"], saved["cell"], float(saved["eps"]), 0.0))
        print(f"resuming after eps = {float(saved['eps']):.3f} ({len(record['steps'])} steps)")
    print(f"{stem}: {len(atoms)} atoms, {len(atoms.calc.bonds)} bonds, "
          f"{len(atoms.calc.bend_pairs)} bends, {atoms.info.get('n_inclusions', 0)} inclusions; "
          f"built in {build_seconds:.1f} s")
    n_steps = int(round(args.eps_max / args.d_eps))
    for k in range(len(record["steps"]) + 1, n_steps + 1):
        eps = k * args.d_eps
        path.strain(eps)
        res = path.relax(args.fmax, args.max_iter)
        out = path.evaluate()
        energy = out["energy"]
        share = (lambda part: part / energy if energy > 0 else 0.0)
        step = dict(eps=eps, energy_density=energy / path.volume,
                    stretch_fraction=share(out["energy_stretch"]),
                    bend_fraction=share(out["energy_bend"]),
                    repulsion_fraction=share(out["energy_repulsion"]),
                    converged=bool(res.converged), fmax=res.fmax, nit=res.nit, nfev=res.nfev,
                    n_factorizations=res.n_factorizations, seconds=res.seconds)
        record["steps"].append(step)
        write_frame(atoms, traj_path, step)
        np.savez(state_path, positions=atoms.positions, cell=atoms.cell.array, eps=eps)
        with open(record_path, "w") as fh:
            json.dump(record, fh, indent=1)
        print(f"eps {eps:6.3f}  H/V {step['energy_density']:.3e}  H_S/H {step['stretch_fraction']:.3f}"
              f"  H_B/H {step['bend_fraction']:.3f}  H_R/H {step['repulsion_fraction']:.3f}"
              f"  nit {res.nit:6d}  fmax {res.fmax:.1e}  {res.seconds:6.1f} s"
              f"  {'ok' if res.converged else 'NOT CONVERGED'}", flush=True)
    total = sum(s["seconds"] for s in record["steps"])
    print(f"relaxations: {total:.0f} s in all, "
          f"{sum(not s['converged'] for s in record['steps'])} not converged")
    pictures(atoms, traj_path, args, stem)
    return record


def write_frame(atoms, path, step):
    """Append the state to the extxyz trajectory: results, ``body``, ``radius``, per-atom
    bond tensions and the step's record (:class:`asestiff.trajectory.TrajectoryWriter`)."""
    with TrajectoryWriter(path, atoms, append=True) as writer:
        writer.write(info=step)


def pictures(atoms, traj_path, args, stem):
    """Fig. 3-style pictures of the first and the last frame: whole cell and a middle slab.

    The two states go to a GSD file with their bonds and tensions first
    (``{stem}_fig3.gsd`` beside the record; OVITO opens it too), and the pictures are
    drawn from that file, so that the committed copy (``data/pictures/``) draws them
    again: ``asestiff plot --db data/pictures/{stem}_fig3.gsd --outdir docs/figures``."""
    from asestiff import plot
    from asestiff.export import write_gsd

    frames = read_trajectory(traj_path)
    chosen = []
    for frame in (frames[0], frames[-1]):
        frame.calc = atoms.calc  # the topology, shared (the frames hold positions and cell)
        chosen.append(frame)
    state = os.path.join(args.outdir, stem + "_fig3.gsd")
    write_gsd(state, chosen, info=[{"eps": float(f.info["eps"])} for f in chosen])
    written = plot.state_pictures(state, args.figures, source=os.path.basename(state))
    for path in written:
        print(f"wrote {path} (from {state})")
    return written


if __name__ == "__main__":
    main()
