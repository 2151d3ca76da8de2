"""Issue 26 4(c): the rope model with a slack set by the gap between the particles.

The paper maps a composite onto the rope model with one slack for every rope,
λ_c = 1 + ε_c,ext: a rope between two particles at centre distance ℓ0 turns taut at
ℓ > (1 + ε_c,ext) ℓ0. But a rope stands for the *network between the two surfaces*, of
length g0 = ℓ0 − r_i − r_j, and that network turns stretching-dominated when *it* is
extended by ε_c,ext: at ℓ − ℓ0 = ε_c,ext g0. The slack of each rope is then

    λ_ij = 1 + ε_c,ext (ℓ0 − r_i − r_j) / ℓ0,

below 1 + ε_c,ext, and the lowest for the closest pairs, which rearrangement stretches first.
This script measures ε_c (the paper's: the first strain with H/V > 1e-11) of the 3D rope
model (N = 1000, the paper's samples, ``rope_packing``) with these per-rope slacks (given
to :class:`asestiff.RopeCalculator` as rest lengths λ_ij ℓ0 at λ_c = 1; the energy is then
the paper's with λ_c → λ_ij), compression at dε = −0.01 to ``--eps-max`` (default ε_j =
φ0/0.64 − 1, at most −0.9), ε_c refined to 0.002 (``--refine``). It prints, per φ0, ⟨g0/ℓ0⟩, ⟨λ_ij⟩, ε_c (mean ±
sd) beside the uniform-slack ε_c(λ_c = 1.19 or 1.3) of asestiff 0.6 (15 seeds); with
``--composites`` also the composites' transitions under compression (the interior minimum
of G and the first H_S/H ≥ ½, means over the curves of those stores) over each prediction.

    python benchmarks/rope_gap_slack.py --seeds 0 5 \
        --composites data/fig4/fiber3d_L15_fig4.db data/fig4/fiber3d_L15_first_step.db \
        --write data/collapse/rope_gap_eps_c.json
    asestiff plot --db data/fig4/fiber3d_L15_fig4.db --modulus G_hessian \
        --eps-c data/collapse/rope_gap_eps_c.json --outdir docs/figures/fig4_stats
    python benchmarks/rope_gap_slack.py --seeds 0 5 --eps-c-ext 0.309 --z 3.5 \
        --composites data/collapse/collapse_z_L10.db          # z = 3.5 at L = 10

The second line draws Fig. 4c normalised by these ε_c; ``--from FILE --composites ...``
compares other composite stores with a written prediction without running the rope again. The uniform-slack column is that of
``--uniform FILE`` (written by ``--slack uniform --write FILE``: the paper's λ_c = 1 + ε_c,ext
on the same samples and protocol), or else the λ_c in ``UNIFORM`` nearest 1 + ``--eps-c-ext``.

    python benchmarks/rope_gap_slack.py --seeds 0 5 --slack uniform \
        --write data/collapse/rope_uniform_eps_c.json
"""

import argparse
import json
import math
import sys
import time

import numpy as np

from asestiff import __version__, analysis, rope_packing, store
from asestiff.protocols.compression import UniaxialCompression

#: ε_c(φ0) of the 3D rope model (N = 1000, 15 seeds, asestiff 0.6, uniform slack) at
#: λ_c = 1.19 (interpolated between 1.15 and 1.2) and 1.3 (benchmarks/collapse_z.py's EPS_C).
UNIFORM = {1.19: dict(zip((0.1, 0.2, 0.3, 0.4, 0.5), (-0.791, -0.587, -0.404, -0.261, -0.138))),
           1.3: dict(zip((0.1, 0.2, 0.3, 0.4, 0.5), (-0.818, -0.645, -0.477, -0.319, -0.174)))}

#: The slacks ``--slack`` measures: one per rope from the gap, or the paper's uniform λ_c.
SLACKS = ("gap", "uniform")


def gap_slack_sample(phi0, seed, eps_c_ext, n=1000, slack="gap"):
    """A 3D rope sample whose rope i–j turns taut at ℓ0 + ε_c,ext (ℓ0 − r_i − r_j);
    returns (atoms, g0/ℓ0 per rope, λ_ij per rope). With ``slack="uniform"`` every rope
    turns taut at (1 + ε_c,ext) ℓ0 instead (the paper's λ_c), on the same sample and
    through the same per-rope rest lengths, so that the two readings differ in the slack only."""
    if slack not in SLACKS:
        raise ValueError(f"slack must be one of {SLACKS}, got {slack!r}")
    atoms = rope_packing(3, n, phi0, seed, lambda_c=1.0)
    calc = atoms.calc
    l0 = np.asarray(calc.rest_lengths, float)
    i, j = calc.ropes[:, 0], calc.ropes[:, 1]
    gap = np.clip((l0 - calc.radii[i] - calc.radii[j]) / l0, 0.0, None)
    lam = 1.0 + eps_c_ext * (gap if slack == "gap" else np.ones_like(gap))
    calc.set_topology(calc.radii, calc.ropes, lam * l0, calc.shifts)
    return atoms, gap, lam


def _transitions():
    """collapse_min_segment.transitions: (ε of G's interior minimum, first ε with H_S/H ≥ ½)."""
    import importlib.util
    from pathlib import Path
    spec = importlib.util.spec_from_file_location(
        "collapse_min_segment", Path(__file__).with_name("collapse_min_segment.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.transitions


def composite_transitions(dbs, z=4.0):
    """{φ0: (ε of G's interior minimum per seed, first ε with H_S/H ≥ ½ per seed)} of the
    compression curves in ``dbs`` (3D, ``z``, κ = 1e-4, attached). For a seed in several
    stores each value comes from the last store that resolves it (pass a finer-step store
    after a coarse one: ``fiber3d_L15_first_step.db`` after Fig. 4's)."""
    per_seed = {}
    for db in dbs:
        rows = store.read_rows(db, model="fiber", dim=3, z=z, kappa=1e-4, attached=True)
        for c in analysis.rheology_curves(rows):
            eps, G, hs = (np.asarray(c[k], float) for k in ("eps", "G", "stretch_fraction"))
            keep = eps <= 0
            if keep.sum() < 3:
                continue
            new = _transitions()(eps[keep], G[keep], hs[keep])
            old = per_seed.get((c["phi0"], c["seed"]), (math.nan, math.nan))
            per_seed[(c["phi0"], c["seed"])] = tuple(n if math.isfinite(n) else o
                                                     for n, o in zip(new, old))
    out = {}
    for (phi0, _), values in sorted(per_seed.items()):
        for column, value in zip(out.setdefault(phi0, ([], [])), values):
            column.append(value)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--phi0", type=float, nargs="+", default=[0.1, 0.2, 0.3, 0.4, 0.5])
    p.add_argument("--seeds", type=int, nargs=2, default=[0, 3], metavar=("FIRST", "STOP"))
    p.add_argument("--eps-c-ext", type=float, default=0.189,
                   help="the empty network's eps_c,ext (default 0.189, ours at L = 15)")
    p.add_argument("--eps-max", type=float, default=None,
                   help="most compressed strain (default eps_j = phi0/0.64 - 1, >= -0.9)")
    p.add_argument("--n", type=int, default=1000)
    p.add_argument("--refine", type=int, default=5,
                   help="sub-steps of the refinement of eps_c (default 5: to 0.002; 0: off)")
    p.add_argument("--composites", nargs="*", default=[], metavar="DB",
                   help="composite stores whose transitions are compared to the predictions")
    p.add_argument("--write", default=None, metavar="FILE",
                   help="write the measured eps_c per phi0 as JSON, for "
                        "'asestiff plot --eps-c FILE' (the collapse figure)")
    p.add_argument("--from", dest="source", default=None, metavar="FILE",
                   help="read the predicted eps_c from a --write file instead of running "
                        "the rope samples (with --composites)")
    p.add_argument("--slack", choices=SLACKS, default="gap",
                   help="what the rope samples measure: the gap-set slack per rope (default) "
                        "or the paper's uniform lambda_c = 1 + eps_c,ext, on the same samples")
    p.add_argument("--uniform", default=None, metavar="FILE",
                   help="the uniform-slack column from a '--slack uniform --write' file "
                        "instead of asestiff 0.6's 15-seed values")
    p.add_argument("--z", type=float, default=4.0,
                   help="the composites' z (default 4; 3.5 with --eps-c-ext 0.309)")
    args = p.parse_args(argv)
    doc = None
    if args.source:
        with open(args.source, encoding="utf-8") as f:
            doc = json.load(f)
        args.eps_c_ext = float(doc["eps_c_ext"])      # the file's, for the uniform column
        args.slack = doc.get("slack", "gap")          # files before --slack were gap-set
    lam_u, uniform = uniform_column(args.uniform, args.eps_c_ext)
    if doc is not None:
        predicted = {float(k): v["mean"] for k, v in doc["eps_c"].items()}
        print(f"predicted eps_c from {args.source} ({doc['what']}; {doc['command']}): "
              + ", ".join(f"{p:g}: {m:+.3f}" for p, m in sorted(predicted.items())))
    else:
        predicted = measure(args, lam_u, uniform)
    if not args.composites:
        return
    compare(args, predicted, lam_u, uniform)


def uniform_column(source, eps_c_ext):
    """(λ_c, {φ0: ε_c}) of the uniform slack: from a ``--slack uniform --write`` file, or
    else asestiff 0.6's 15-seed values at the λ_c in ``UNIFORM`` nearest 1 + ε_c,ext."""
    if source is None:
        lam = min(UNIFORM, key=lambda lam: abs(lam - 1.0 - eps_c_ext))
        return lam, UNIFORM[lam]
    with open(source, encoding="utf-8") as f:
        doc = json.load(f)
    if doc.get("slack") != "uniform":
        raise ValueError(f"--uniform {source}: not a '--slack uniform' file "
                         f"(slack {doc.get('slack', 'gap')!r})")
    return 1.0 + float(doc["eps_c_ext"]), {float(k): v["mean"] for k, v in doc["eps_c"].items()}


def measure(args, lam_u, uniform):
    """Run the gap-slack rope samples; print their table; {φ0: mean ε_c}."""
    what = (f"slack 1 + {args.eps_c_ext:g} g0/l0 per rope" if args.slack == "gap"
            else f"uniform slack lambda_c = 1 + {args.eps_c_ext:g}")
    print(f"3D rope model, N = {args.n}, {what}; "
          f"compression d_eps = -0.01 to {args.eps_max or 'eps_j'}, eps_c refined "
          f"{args.refine}x")
    predicted, spreads = {}, {}
    print(f"| φ0 | seeds | ⟨g0/ℓ0⟩ | ⟨λ_ij⟩ | ε_c, {args.slack} slack (mean ± sd) | per seed | "
          f"ε_c, uniform λ_c = {lam_u:g} | s a sample |")
    print("|---|---|---|---|---|---|---|---|")
    for phi0 in args.phi0:
        found, gaps, lams, t0 = [], [], [], time.perf_counter()
        eps_max = args.eps_max or max(-0.9, phi0 / 0.64 - 1.0)
        for seed in range(*args.seeds):
            atoms, gap, lam = gap_slack_sample(phi0, seed, args.eps_c_ext, args.n, args.slack)
            gaps.append(gap.mean())
            lams.append(lam.mean())
            comp = UniaxialCompression(atoms, d_eps=-0.01, eps_max=eps_max, refine=args.refine,
                                       steps_after_jamming=0, certain=False).run()
            found.append(math.nan if comp.eps_c is None else comp.eps_c)
        v = np.asarray(found)
        ok = v[np.isfinite(v)]
        each = ", ".join("—" if not math.isfinite(x) else f"{x:+.3f}" for x in v)
        mean = f"{ok.mean():+.3f} ± {ok.std(ddof=1) if len(ok) > 1 else math.nan:.3f}" \
            if len(ok) else f"< {eps_max:g}"
        seconds = (time.perf_counter() - t0) / len(v)
        print(f"| {phi0:g} | {len(v)} | {np.mean(gaps):.3f} | {np.mean(lams):.4f} | {mean} "
              f"({len(ok)} reached) | {each} | {uniform.get(phi0, math.nan):+.3f} | "
              f"{seconds:.0f} |", flush=True)
        if len(ok):
            predicted[phi0] = ok.mean()
            spreads[phi0] = (float(ok.std(ddof=1)) if len(ok) > 1 else math.nan, len(ok))
    if args.write:
        doc = dict(what=f"3D rope model, {what}, "
                        f"N = {args.n}, {len(range(*args.seeds))} seeds",
                   slack=args.slack, d_eps=-0.01, refine=args.refine,
                   eps_c_ext=args.eps_c_ext, version=__version__,
                   command=" ".join(["python", "benchmarks/rope_gap_slack.py"] + sys.argv[1:]),
                   eps_c={f"{phi0:g}": dict(mean=float(m), sd=spreads[phi0][0],
                                            samples=spreads[phi0][1])
                          for phi0, m in predicted.items()})
        with open(args.write, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1, allow_nan=True)
            f.write("\n")
        print(f"wrote {args.write}")
    return predicted


def compare(args, predicted, lam_u, uniform):
    """Print the composites' transitions over both predictions."""
    found = composite_transitions(args.composites, args.z)
    print(f"\ncomposites (z = {args.z:g}; {', '.join(args.composites)}), compression: transition strains over "
          f"the predicted eps_c ({args.slack} slack; uniform lambda_c = {lam_u:g})")
    print(f"| φ0 | min G: ε (curves) | /ε_c {args.slack} | /ε_c uniform | H_S/H = ½: ε (curves) | "
          f"/ε_c {args.slack} | /ε_c uniform |")
    print("|---|---|---|---|---|---|---|")
    for phi0 in args.phi0:
        if phi0 not in found:
            continue
        cells = []
        for values in found[phi0]:
            v = np.asarray([x for x in values if math.isfinite(x)])
            if not len(v):
                cells += ["— (0)", "—", "—"]
                continue
            m = v.mean()
            cells += [f"{m:+.3f} ± {v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else math.nan:.3f}"
                      f" ({len(v)})", f"{m / predicted.get(phi0, math.nan):.2f}",
                      f"{m / uniform.get(phi0, math.nan):.2f}"]
        print(f"| {phi0:g} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
