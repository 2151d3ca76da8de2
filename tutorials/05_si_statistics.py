"""Tutorial 5: Figs. S6, S7, S10 and S12 with the paper's construction, ≥ 5 samples each.

Issue 26 asks for the SI series at L = 15 with at least five samples, built as Fig. 4's
(tutorial 4: random sequential addition up to φ0 = 0.3, growth then hard-sphere Monte
Carlo at 0.4, jamming at H_R/H > 0.95 there; both branches; dε = 0.025; the linear G):

* **S6** κ = 1e-5 and 1e-3 at φ0 = 0.4 (κ = 1e-4 is Fig. 4's φ0 = 0.4, in its store);
* **S7** z = 3.5 and 4.5 at φ0 = 0.4, κ = 1e-4 (z = 4: Fig. 4's);
* **S12** detached inclusions at φ0 = 0.2 and 0.4 (φ0 = 0, no inclusion, is Fig. 4's);
* **S10** 2D, z = 3, L = 40 (the largest 2D size of 0.7's figures), φ0 = 0, 0.2, 0.4, with Γ.

S11 (max ℓ/ℓ0 of fibres and of all bonds) needs no run: Fig. 4's rows carry both per step.
The tasks go seed-major (every series of a seed before the next seed), so that a run
stopped at any moment leaves every series with about as many samples, into the compact
store ``data/si/fiber_si.db``, committed chunk by chunk (``data/commit_store.sh``); a
rerun resumes from the committed rows.

    python tutorials/05_si_statistics.py --workers 2                  # seeds 0-4
    python tutorials/05_si_statistics.py --series S6 S7 --seeds 0 5
    python tutorials/05_si_statistics.py --series S12 --L 10 --contact-reach 0  # the L = 10 rows
    python tutorials/05_si_statistics.py --quick                      # seconds (tests)
    asestiff plot --db data/si/fiber_si.db --outdir docs/figures/si

Cost at dε = 0.025, on the 2-vCPU EPYC of ``README.md``: a 3D L = 15 curve takes about
7 min on one core (Fig. 4's; S12's detached curves 2–5 min with ``contact_reach``), and
the 3D series have 12 curves a seed (S6, S7, S12: four each), so five seeds are ~6
CPU-hours; S10 adds 6 curves a seed of 2D L = 40.
"""

import argparse
import importlib.util
import os
from pathlib import Path

from asestiff import RheologySweep
from asestiff.defaults import DETACHED_CONTACT_REACH


def _tutorial4():
    path = Path(__file__).resolve().parent / "04_fig4_statistics.py"
    spec = importlib.util.spec_from_file_location("fig4_statistics", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


FIG4 = _tutorial4()

#: The series: RheologySweep's parameters beyond φ0's protocol (Fig. 4's, tutorial 4).
SERIES = {
    "S6": dict(dim=3, L=15, phi0=(0.4,), z=(4.0,), kappa=(1e-5, 1e-3), attached=True),
    "S7": dict(dim=3, L=15, phi0=(0.4,), z=(3.5, 4.5), kappa=(1e-4,), attached=True),
    "S12": dict(dim=3, L=15, phi0=(0.2, 0.4), z=(4.0,), kappa=(1e-4,), attached=False),
    "S10": dict(dim=2, L=40, phi0=(0.0, 0.2, 0.4), z=(3.0,), kappa=(1e-4,), attached=True),
}
DB = os.path.join("data", "si", "fiber_si.db")
#: ``QuasistaticPath(contact_reach=...)`` by series: detached inclusions are held by stiff
#: contacts only, and at L = 15 their relaxations exceed 10⁵ iterations a step without
#: anticipated contacts (``benchmarks/detached_relax.py``). 0 (the others): the keys of
#: the rows written before the option existed.
CONTACT_REACH = {"S6": 0.0, "S7": 0.0, "S12": DETACHED_CONTACT_REACH, "S10": 0.0}


def protocol(series, phi0, branch, base=FIG4.PROTOCOL, reach=None):
    """The protocol of one curve: Fig. 4's (tutorial 4's ``protocol``, the linear G); in 2D
    without the 3D placement above the RSA limit (2D RSA reaches φ0 ≈ 0.55); with
    ``relax=dict(contact_reach=reach)`` if ``reach`` (default the series'
    :data:`CONTACT_REACH`) is not 0."""
    out = (dict(base) if SERIES[series]["dim"] == 2
           else FIG4.protocol(phi0, branch, seed=0, fd_seeds=0, base=base))
    reach = CONTACT_REACH[series] if reach is None else reach
    if reach:
        out["relax"] = dict(contact_reach=float(reach))
    return out


def tasks(names, seeds, base=FIG4.PROTOCOL, sizes=None, reach=None):
    """Seed-major task list of the series ``names``; ``sizes`` overrides L by series,
    ``reach`` the contact reach of every series."""
    out = []
    for seed in seeds:
        for name in names:
            spec = dict(SERIES[name])
            if sizes:
                spec["L"] = sizes[name]
            for phi0 in spec.pop("phi0"):
                for branch in ("compression", "extension"):
                    sweep = RheologySweep([phi0], branches=(branch,), seed0=seed, db=":memory:",
                                          protocol=protocol(name, phi0, branch, base, reach),
                                          **spec)
                    out.extend(params for _, params in sweep.tasks())
    return out


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--series", nargs="+", default=list(SERIES), choices=list(SERIES))
    p.add_argument("--seeds", type=int, nargs=2, default=[0, 5], metavar=("FIRST", "STOP"),
                   help="seeds FIRST .. STOP-1")
    p.add_argument("--workers", type=int, default=None, help="processes (default: all CPUs)")
    p.add_argument("--db", default=DB, help="results store")
    p.add_argument("--L", type=int, default=None,
                   help="box side of every selected series (default: each series' own; "
                        "e.g. --series S10 --L 80 for a larger 2D size)")
    p.add_argument("--contact-reach", type=float, default=None, metavar="R",
                   help="QuasistaticPath contact_reach of every curve (default: 3e-4 for "
                        "S12's detached inclusions, 0 for the others; 0 gives the keys of "
                        "the rows written before the option)")
    p.add_argument("--quick", action="store_true",
                   help="L = 6 (2D: 10), coarse strains, into results/quick_si.db")
    return p.parse_args(argv)


def main(argv=None):
    args = parse(argv)
    base, sizes = FIG4.PROTOCOL, None
    if args.quick:
        base = dict(d_eps=0.1, eps_min=-0.2, eps_max=0.2, method=["hessian"])
        sizes = {name: 10 if spec["dim"] == 2 else 6 for name, spec in SERIES.items()}
        if args.db == DB:
            args.db = os.path.join("results", "quick_si.db")
    if args.L is not None:
        sizes = {name: args.L for name in SERIES}
    if args.contact_reach is not None and not args.contact_reach >= 0:
        raise SystemExit(f"--contact-reach must be >= 0, got {args.contact_reach}")
    return FIG4.run(tasks(args.series, range(*args.seeds), base, sizes, args.contact_reach),
                    args.db, args.workers, "SI statistics")

if __name__ == "__main__":
    raise SystemExit(main())
