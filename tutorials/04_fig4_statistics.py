"""Tutorial 4: Fig. 4a–c and S8 at the paper's statistics, into a store committed in ``data/``.

The paper's Fig. 4 has 15 samples per φ0. This script runs them, one seed of every
φ0 and branch before the next seed, so that a run stopped at any moment leaves
every φ0 with about as many samples, into the compact SQLite store
``data/fig4/fiber3d_L15_fig4.db`` (rows without final positions,
``keep_atoms=False``: a few kB each). The store is committed chunk by chunk
(``data/commit_store.sh``), and rerunning the same command in a fresh clone
resumes from the committed rows.

Settings (issue 26): 3D, L = 15, z = 4, κ = 1e-4; φ0 = 0, 0.1, …, 0.5;
compression to −0.35 (φ0 = 0.5: to −0.25 or jamming) and extension to +0.5 in
steps of dε = 0.025; the linear-response G for every sample, and the paper's
±dγ = 0.01 finite differences as well for seeds 0, 1, 2 (``--fd-seeds``).
Inclusions are placed as in tutorial 3: random sequential addition up to
φ0 = 0.3, growth then hard-sphere Monte Carlo (``placement='equilibrated'``)
for 0.4 and 0.5, compression stopped at H_R/H > 0.95 there.

    python tutorials/04_fig4_statistics.py --workers 2            # all 15 seeds (CPU-days)
    python tutorials/04_fig4_statistics.py --seeds 0 3 --workers 2  # seeds 0, 1, 2
    python tutorials/04_fig4_statistics.py --quick                # seconds (tests)
    # the finite-size study (issue 26, item 5): Fig. 4's samples at another size
    python tutorials/04_fig4_statistics.py --L 20 --phi0 0 0.3 0.4 --seeds 0 5 \
        --fd-seeds 0 --db data/finite_size/fiber3d_L20.db --workers 2
    asestiff plot --db data/fig4/fiber3d_L15_fig4.db --modulus G_hessian --outdir docs/figures/fig4_stats

Each task's key holds its whole protocol, so the ``asestiff rheology`` command
with the same flags resumes the same rows (``--eps-max 0.5 --d-eps 0.025
--method hessian``, ...).
"""

import argparse
import os

import asestiff
from asestiff import RheologySweep
from asestiff.protocols.sweep import SweepRunner

#: The strains and moduli of Fig. 4 (issue 26): both branches, the linear G.
PROTOCOL = dict(d_eps=0.025, eps_min=-0.35, eps_max=0.5, method=["hessian"])
#: The seeds measured by both methods (the ±dγ G costs about as much as the relaxations).
FD_METHOD = ["finite-difference", "hessian"]
#: Compression above the RSA limit (tutorial 3's EQ_PROTOCOLS): equilibrated placement,
#: jamming at H_R/H > 0.95; φ0 = 0.5 stops at −0.25 (ε_j = φ0/0.64 − 1 = −0.22).
EQUILIBRATED = {0.4: dict(placement="equilibrated", jam_fraction=0.95),
                0.5: dict(placement="equilibrated", jam_fraction=0.95, eps_min=-0.25)}
PHI0 = (0.4, 0.5, 0.3, 0.0, 0.2, 0.1)
DB = os.path.join("data", "fig4", "fiber3d_L15_fig4.db")


def protocol(phi0, branch, seed, fd_seeds, base=PROTOCOL):
    """The protocol dict (part of the task key) of one curve."""
    out = dict(base)
    if seed < fd_seeds:
        out["method"] = list(FD_METHOD)
    extra = EQUILIBRATED.get(phi0, {})
    if branch == "extension":      # the compression's stop rules do not apply
        extra = {k: v for k, v in extra.items() if k == "placement"}
    out.update(extra)
    return out


def tasks(phi0s, seeds, fd_seeds, L, base=PROTOCOL):
    """Seed-major task list: every (φ0, branch) of a seed before the next seed."""
    out = []
    for seed in seeds:
        for phi0 in phi0s:
            for branch in ("compression", "extension"):
                sweep = RheologySweep([phi0], L=L, branches=(branch,), seed0=seed,
                                      db=":memory:",
                                      protocol=protocol(phi0, branch, seed, fd_seeds, base))
                out.extend(params for _, params in sweep.tasks())
    return out


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--seeds", type=int, nargs=2, default=[0, 15], metavar=("FIRST", "STOP"),
                   help="seeds FIRST .. STOP-1")
    p.add_argument("--fd-seeds", type=int, default=3,
                   help="seeds 0 .. K-1 get the +-dgamma G as well as the linear G")
    p.add_argument("--workers", type=int, default=None, help="processes (default: all CPUs)")
    p.add_argument("--db", default=DB, help="results store")
    p.add_argument("--L", type=int, default=15,
                   help="box side (Fig. 4: 15; other sizes for the finite-size study, with "
                        "their own --db)")
    p.add_argument("--phi0", type=float, nargs="+", default=list(PHI0), metavar="X",
                   help="inclusion volume fractions, each one of Fig. 4's "
                        f"{sorted(PHI0)} (their placement and stop rules are Fig. 4's)")
    p.add_argument("--quick", action="store_true",
                   help="L = 6, two phi0, coarse strains, into results/quick_fig4.db")
    return p.parse_args(argv)


def main(argv=None):
    args = parse(argv)
    bad = [x for x in args.phi0 if x not in PHI0]
    if bad:
        raise SystemExit(f"--phi0: {bad} not among Fig. 4's {sorted(PHI0)}")
    if args.L != 15 and args.db == DB:
        raise SystemExit(f"--db: give a store of its own for --L {args.L} (the default is "
                         f"Fig. 4's L = 15 store)")
    L, phi0s, base = args.L, tuple(args.phi0), PROTOCOL
    if args.quick:
        L, phi0s = 6, (0.0, 0.3)
        base = dict(d_eps=0.1, eps_min=-0.2, eps_max=0.2, method=["hessian"])
        if args.db == DB:
            args.db = os.path.join("results", "quick_fig4.db")
    return run(tasks(phi0s, range(*args.seeds), args.fd_seeds, L, base), args.db,
               args.workers, "Fig. 4 statistics")


def run(todo, db, workers, name):
    """Run the rheology tasks ``todo`` into the compact store ``db`` (resuming it); 0 when
    every task is stored, 1 otherwise."""
    os.makedirs(os.path.dirname(os.path.abspath(db)), exist_ok=True)
    print(f"asestiff {asestiff.__version__}: {len(todo)} curves into {db}", flush=True)
    runner = SweepRunner(asestiff.protocols.rheology.run_rheology, todo, db,
                         asestiff.store.FIBER_SCHEMA, workers=workers, progress=True,
                         name=name, keep_atoms=False)
    runner.run()
    print(f"{runner.n_done} computed, {runner.n_skipped} resumed, {runner.n_failed} failed, "
          f"{runner.seconds:.0f} s", flush=True)
    return 1 if runner.n_failed or runner.n_unsaved else 0


if __name__ == "__main__":
    raise SystemExit(main())
