"""``asestiff demo``: a small rope-model phase diagram, then a small composite's G(eps)."""

import os

from ..protocols import RheologySweep
from ..store import unique_rows

from .common import _check_outdir, _check_phi0, _sweep_exit_code
from .composite import _run_rheology
from .report import _composite_figures, _figures, _rope_rows
from .rope import _protocol, _run_sweep

#: The composite of ``asestiff demo``: with and without inclusions, both branches.
DEMO_COMPOSITE = dict(phi0=[0.0, 0.4], dim=3, z=4.0, kappa=1e-4,
                      branches=("compression", "extension"),
                      protocol=dict(d_eps=0.05, eps_min=-0.3, eps_max=0.3, method=["hessian"]))


def _demo(args):
    """A 2D rope-model phase diagram at reduced size, then a small 3D fiber composite's
    G(eps) with and without inclusions: database and figures (a few minutes)."""
    args.dim = 2
    args.seed0 = 0
    _check_phi0(args)
    _check_outdir(args.outdir)
    sweep = _run_sweep(args, args.phi0, [args.lambda_c], args.samples, args.db,
                       _protocol(args), args.workers)
    paths, _ = _figures(args.db, args.outdir, composite=False)
    _demo_one_phi0(args, sweep, paths)
    code = _sweep_exit_code(sweep)
    if args.no_composite:
        return code
    composite = RheologySweep(L=args.composite_L, samples=1, db=args.db, workers=args.workers,
                              **DEMO_COMPOSITE)
    _run_rheology(args, composite)
    # Recorded as drawn from the demo's database, so that `asestiff plot` of another
    # database into the same folder keeps them (plot.save_figure).
    _composite_figures(composite.rows(), args.outdir, source=os.path.basename(args.db))
    return max(code, _sweep_exit_code(composite))


def _demo_one_phi0(args, sweep, paths):
    """The demo's phase diagram when its samples have one phi0 (``demo --phi0 0.8``).

    ``plot.paper_figures`` draws a phase diagram only from several phi0 (so that a
    lambda_c sweep at one phi0 cannot replace Fig. 2b's figure of the same name); the
    demo asked for this one, so it is drawn here: one column of eps_c and eps_j.
    """
    from .. import plot  # matplotlib: loaded when a figure is drawn

    name = (f"phase_diagram_2d_n{args.n}"
            + ("" if args.lambda_c == 1.0 else f"_lambda{args.lambda_c:g}") + ".png")
    path = os.path.join(args.outdir, name)
    if any(os.path.abspath(p) == os.path.abspath(path) for p in paths):
        return
    rows, _ = unique_rows(_rope_rows(sweep.rows()))
    phis = sorted({float(r["phi0"]) for r in rows})
    if not rows:
        print("note: no phase diagram: no rope-model sample of the demo finished")
        return
    if len(phis) > 1:
        return
    ax = plot.phase_diagram(rows, dim=2, n=args.n, lambda_c=args.lambda_c)
    written = plot.save_figure(ax, path, close=True, source=os.path.basename(args.db))
    print(f"wrote {written} (one phi0, {phis[0]:g}: a single column; give --phi0 several "
          "values for the diagram)")
