"""Issue 26 4(d): the paper's Γ beside the nonaffinity of each strain step.

The paper's Γ(ε) = ⟨|u_i(ε) − Λ(ε) x_i(0)|²⟩ / (r² ε²) measures the inclusions' nonaffine
displacement since ε = 0, normalised by the *total* strain. A floppy network's first step
moves the inclusions far off the affine path (the linear response of soft modes), and
that displacement stays in every later Γ; Γ can then fall while each new step is more
nonaffine than the last. This script separates the two readings on the same relaxed
states. Per compression step k (strain ε_k, centres x_k, unwrapped):

* ``Gamma``: the paper's, from ε = 0 (:func:`asestiff.protocols.rheology.nonaffinity`; it
  equals the stored per-step value);
* ``Gamma_step``: the same formula for the step alone: reference x_{k−1}, affine map
  Λ(ε_k) Λ(ε_{k−1})⁻¹, strain (1 + ε_k)/(1 + ε_{k−1}) − 1;
* ``d/r``: the mean nonaffine distance since ε = 0 over the radius, |ε| √Γ.

Samples are the SI's and Fig. 4's construction and protocol (``fiber_network``; in 3D
equilibrated placement and H_R/H > 0.95 from φ0 = 0.4 on, as tutorial 4; in 2D RSA, as
tutorial 5's S10), compression to −0.35 at dε = 0.025 with the linear G, one core:

    python benchmarks/gamma_increment.py                     # 2D, z = 3, L = 40 (Fig. S10)
    python benchmarks/gamma_increment.py --dim 3 --L 10 --z 4

Prints, per φ0, the mean over seeds at each strain (± standard error); per seed the strain
of G's minimum and the late/early ratios of Γ_step and Γ (their means over ε ≤ −0.25 over
those over ε ≥ −0.1: above 1, the nonaffinity rises under compression).
"""

import argparse
import time

import numpy as np

from asestiff import analysis, fiber_network
from asestiff.cell import deformation_gradient
from asestiff.protocols.rheology import Rheology, nonaffinity


#: Fig. 4's compression above the 3D RSA limit (tutorial 4's EQUILIBRATED); 2D (S10) uses
#: RSA placement and the default jamming stop, as tutorial 5 does.
EQUILIBRATED = {0.4: dict(placement="equilibrated", jam_fraction=0.95),
                0.5: dict(placement="equilibrated", jam_fraction=0.95, eps_min=-0.25)}


def curve(dim, L, z, phi0, seed, kappa=1e-4, d_eps=0.025, eps_min=-0.35):
    """One compression curve: arrays eps, G, Gamma (stored), Gamma_paper, Gamma_step, and
    the inclusion count."""
    extra = dict(EQUILIBRATED.get(phi0, {})) if dim == 3 else {}
    placement = extra.pop("placement", "auto")
    eps_min = extra.pop("eps_min", eps_min)
    atoms = fiber_network(z=z, phi0=phi0, L=L, dim=dim, seed=seed, kappa=kappa,
                          placement=placement)
    inc = atoms.calc.inclusions
    centres, radius = np.asarray(inc["centres"]), float(np.mean(inc["radii"]))
    states = []

    def keep(branch, record, path):
        states.append((record["eps"], path.atoms.positions[centres, :dim].copy()))

    rheo = Rheology(atoms, branch="compression", d_eps=d_eps, eps_min=eps_min,
                    method=["hessian"], callback=keep, **extra)
    rheo.run()
    zero = [x for e, x in states if e == 0.0]
    steps = sorted(((e, x) for e, x in states if e != 0.0), key=lambda s: -s[0])
    x0 = zero[0]
    out = dict(eps=[], Gamma_paper=[], Gamma_step=[])
    prev_eps, prev_x = 0.0, x0
    for eps, x in steps:
        lam = deformation_gradient(0.0, eps, dim)
        out["eps"].append(eps)
        out["Gamma_paper"].append(nonaffinity(x, x0 @ lam.T, radius, eps))
        step = lam @ np.linalg.inv(deformation_gradient(0.0, prev_eps, dim))
        d = (1.0 + eps) / (1.0 + prev_eps) - 1.0
        out["Gamma_step"].append(nonaffinity(x, prev_x @ step.T, radius, d))
        prev_eps, prev_x = eps, x
    rec = rheo.arrays()
    order = np.argsort(-rec["eps"])
    mask = rec["eps"][order] != 0
    out["G"] = rec["G_hessian"][order][mask]
    out["G0"] = float(rheo.G0)
    out["Gamma"] = rec["nonaffinity"][order][mask]
    return {k: np.asarray(v) if k != "G0" else v for k, v in out.items()}, len(centres)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dim", type=int, choices=(2, 3), default=2)
    p.add_argument("--L", type=int, default=40)
    p.add_argument("--z", type=float, default=3.0)
    p.add_argument("--phi0", type=float, nargs="+", default=[0.2, 0.4])
    p.add_argument("--seeds", type=int, nargs=2, default=[0, 5], metavar=("FIRST", "STOP"))
    args = p.parse_args(argv)
    show = (-0.025, -0.05, -0.1, -0.15, -0.2, -0.25, -0.3, -0.35)
    print(f"{args.dim}D, z = {args.z:g}, L = {args.L}, kappa = 1e-4, compression, "
          f"d_eps = 0.025, seeds {args.seeds[0]}..{args.seeds[1] - 1}")
    for phi0 in args.phi0:
        curves, ratios, t0 = [], [], time.perf_counter()
        for seed in range(*args.seeds):
            c, n_inc = curve(args.dim, args.L, args.z, phi0, seed)
            if not np.allclose(c["Gamma"], c["Gamma_paper"], rtol=1e-10, atol=0):
                raise RuntimeError("the recomputed Γ differs from the stored one")
            curves.append(c)
            g_min = analysis.softening_minimum(np.r_[0.0, c["eps"]], np.r_[c["G0"], c["G"]])
            early, late = c["eps"] >= -0.1 - 1e-9, c["eps"] <= -0.25 + 1e-9
            ratio = lambda v: (np.mean(v[late]) / np.mean(v[early]) if late.any()
                               else float("nan"))
            ratios.append(ratio(c["Gamma_step"]))
            print(f"  phi0 {phi0:g} seed {seed}: {n_inc} inclusions, to {c['eps'][-1]:+.3f}, "
                  f"G minimum at {g_min[0]:+.3f} ({'interior' if g_min[2] else 'none'}); "
                  f"late/early Gamma_step {ratio(c['Gamma_step']):.2f}, "
                  f"Gamma {ratio(c['Gamma']):.2f}")
        print(f"phi0 = {phi0:g}: {len(curves)} seeds in {time.perf_counter() - t0:.0f} s; "
              f"Gamma_step late/early (mean of eps <= -0.25 over eps >= -0.1) "
              f"{np.nanmean(ratios):.2f}")
        print("   eps    G/G0 (median)      Gamma (paper)     Gamma_step        d/r")
        for e in show:
            vals = {k: [] for k in ("G", "Gamma", "Gamma_step", "d")}
            for c in curves:
                i = np.flatnonzero(np.isclose(c["eps"], e))
                if not len(i):
                    continue
                i = i[0]
                vals["G"].append(c["G"][i] / c["G0"])
                vals["Gamma"].append(c["Gamma"][i])
                vals["Gamma_step"].append(c["Gamma_step"][i])
                vals["d"].append(abs(e) * np.sqrt(c["Gamma"][i]))
            if not vals["G"]:
                continue
            se = lambda v: np.std(v, ddof=1) / np.sqrt(len(v)) if len(v) > 1 else np.nan
            m = {k: np.mean(v) for k, v in vals.items()}
            print(f"  {e:+.3f}  {np.median(vals['G']):9.3g} ({len(vals['G'])})   "
                  f"{m['Gamma']:6.2f} ± {se(vals['Gamma']):4.2f}   "
                  f"{m['Gamma_step']:6.2f} ± {se(vals['Gamma_step']):4.2f}   "
                  f"{m['d']:.3f} ± {se(vals['d']):.3f}")


if __name__ == "__main__":
    main()
