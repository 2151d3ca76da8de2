"""The composite's figure files (Fig. 4; Figs. S6-S8, S11, S12): :func:`rheology_figures`
draws them from result rows with the curves of :mod:`asestiff.plot.rheology`; titles,
legends, insets, the (φ0, ε) map of G."""

import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np
from matplotlib import pyplot as plt
from matplotlib.collections import PolyCollection
from matplotlib.lines import Line2D

from ..analysis import BRANCH_KEYS, protocol_of, rheology_curves
from ..defaults import RHEOLOGY_DGAMMA, RHEOLOGY_METHOD
from .common import PHI_J, _EPS_LABEL, _fmt, _key, save_figure
from .rheology import (_RHEOLOGY_LABELS, _SAMPLE_KEYS, _SYMBOLS, _curve_plot, _eps_c_table,
                       _label_colors, _latex_power, _one_curve_per_seed, _param_text,
                       _seed_mean, _token)

__all__ = ["rheology_figures"]


def _method_text(curves):
    """How G was measured, from the protocol of the curves (its first method)."""
    seen = set()
    for c in curves:
        protocol = protocol_of(c)
        method = protocol.get("method", RHEOLOGY_METHOD)
        method = method if isinstance(method, str) else method[0]
        # A column chosen by rheology_figures(modulus=...) overrides the first method.
        method = {"G_fd": "finite-difference", "G_hessian": "hessian"}.get(
            c.get("modulus"), method)
        dgamma = float(protocol.get("dgamma", RHEOLOGY_DGAMMA))
        seen.add((method, dgamma))
    if len(seen) > 1:
        return "G: mixed methods " + ", ".join(sorted(f"{m} (dγ = {d:g})" for m, d in seen))
    method, dgamma = seen.pop()
    if method == "finite-difference":
        return rf"$G$: finite differences, $d\gamma = {dgamma:g}$"
    return r"$G$: linear response (Hessian)"


def _rheology_title(curves, extra=None):
    """Two lines: the model parameters and samples per φ0; how G was measured."""
    first = curves[0]
    parts = [f"{int(first['dim'])}D composite", f"$L = {_fmt(first['L'])}$",
             f"$z = {_fmt(first['z'])}$", rf"$\kappa = {_latex_power(first['kappa'])}$",
             "attached" if first["attached"] else "detached inclusions"]
    counts = defaultdict(int)
    for c in curves:
        counts[_key(c["phi0"])] += 1
    lo, hi = min(counts.values()), max(counts.values())
    samples = f"{lo}" if lo == hi else f"{lo}–{hi}"
    second = f"{samples} sample{'s' if hi > 1 else ''} per $\\phi_0$; {_method_text(curves)}"
    lines = [", ".join(parts), second] + ([extra] if extra else [])
    return "\n".join(lines)


def _legend_outside(ax, extra=()):
    """Move the axes' legend to the right of the axes, with extra (handle, text) pairs."""
    handles, texts = ax.get_legend_handles_labels()
    for handle, text in extra:
        handles.append(handle)
        texts.append(text)
    if ax.get_legend() is not None:
        ax.get_legend().remove()
    if handles:
        ax.legend(handles, texts, fontsize="small", loc="upper left",
                  bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)


#: Candidate boxes of an inset, in axes fractions (left, bottom, width, height): a
#: grid of positions at two sizes, larger and upper ones first (they win ties),
#: leaving room for the inset's own tick labels inside the parent axes.
_INSET_BOXES = tuple((x0, y0, size, size) for size in (0.36, 0.3)
                     for y0 in np.round(np.arange(0.96 - size, 0.14, -0.02), 3)
                     for x0 in np.round(np.arange(0.13, 0.98 - size, 0.02), 3))


def _inset(ax):
    """An inset axes where it covers the fewest of the parent's curves (then the
    fewest points along them); the curves must be drawn already."""
    ax.autoscale_view()
    to_axes = ax.transData + ax.transAxes.inverted()
    t = np.linspace(0.0, 1.0, 25)[:, None, None]
    lines = []
    for line in ax.lines:
        if line.get_gid() != "curve" or len(line.get_xdata()) == 0:
            continue
        xy = to_axes.transform(np.column_stack(line.get_data()).astype(float))
        # points along each segment too: a line crossing the box crowds it
        if len(xy) > 1:
            xy = np.vstack([xy[:1], (xy[:-1] + t * (xy[1:] - xy[:-1])).reshape(-1, 2)])
        lines.append(xy[np.isfinite(xy).all(axis=1)])

    def crowd(box):
        x0, y0, w, h = box
        hit_lines = hit_points = 0
        for xy in lines:
            # the inset's tick labels and axis labels sit left of and below the box
            inside = ((xy[:, 0] > x0 - 0.12) & (xy[:, 0] < x0 + w + 0.02)
                      & (xy[:, 1] > y0 - 0.12) & (xy[:, 1] < y0 + h + 0.02))
            hit_lines += bool(inside.any())
            hit_points += int(inside.sum())
        return hit_lines, hit_points

    def rank(k):
        n_lines, n_points = crowd(_INSET_BOXES[k])
        return n_lines, -_INSET_BOXES[k][2], n_points, k

    best = min(range(len(_INSET_BOXES)), key=rank)
    box = _INSET_BOXES[best]
    if rank(best)[0] > 0:
        box = _below_legend(ax) or box  # no free corner: beside the axes if there is room
    inset = ax.inset_axes(box)
    inset.tick_params(labelsize=7)
    return inset


def _below_legend(ax):
    """A box right of the axes under a legend placed there (:func:`_legend_outside`),
    in axes fractions, or None when the legend leaves too little room."""
    legend = ax.get_legend()
    if legend is None:
        return None
    ax.figure.canvas.draw()
    box = legend.get_window_extent().transformed(ax.transAxes.inverted())
    height = box.y0 - 0.12 - 0.1  # the panel's x label below it, a gap above
    if box.x0 < 1.0 or height < 0.3:
        return None
    return (box.x0 + 0.1, 0.12, max(box.width - 0.1, 0.28), min(height, 0.4))


def _main_group(curves):
    """The curves of the (dim, L, z, κ, attached) group with the most curves."""
    groups = defaultdict(list)
    for c in curves:
        groups[tuple(_token(c[k]) for k in ("dim", "L", "z", "kappa", "attached"))].append(c)
    best = max(sorted(groups), key=lambda g: len(groups[g]))
    return groups[best]


def _phi0_colors(curves, cmap):
    return _label_colors([_token(c["phi0"]) for c in curves], cmap)[0]


def _jamming_ticks(ax, curves, colors, phi_j):
    """A short tick on the ε axis at ε_j = φ0/φ_j − 1 of each φ0 > 0 within the data."""
    eps = np.concatenate([np.asarray(c["eps"], float) for c in curves])
    lo, hi = np.nanmin(eps), np.nanmax(eps)
    drawn = False
    for phi in sorted({_token(c["phi0"]) for c in curves}):
        eps_j = phi / phi_j - 1.0
        if phi > 0 and lo <= eps_j <= hi:
            ax.plot([eps_j, eps_j], [0.0, 0.07], transform=ax.get_xaxis_transform(),
                    color=colors[phi], linewidth=2.5, solid_capstyle="butt", gid="eps_j",
                    clip_on=False)
            drawn = True
    if drawn:
        return [(Line2D([], [], color="k", marker="|", linestyle="none", markersize=9,
                        markeredgewidth=2),
                 rf"$\varepsilon_j = \phi_0/{phi_j:g} - 1$")]
    return []


def _eps_c_ext_text(eps_c_ext):
    if not eps_c_ext:
        return r"$\varepsilon_{c,\mathrm{ext}}$: not given"
    used = eps_c_ext.get("used")
    values = []
    for name, text in (("inflection", "inflection of log G"),
                       ("half_stretch", r"$\mathcal{H}_S/\mathcal{H} = 1/2$")):
        v = eps_c_ext.get(name)
        if v is not None and np.isfinite(float(v)) and (used is None or used == name):
            values.append(f"{float(v):.3g} ({text})")
    if not values:
        return r"$\varepsilon_{c,\mathrm{ext}}$: not measured"
    return r"$\varepsilon_{c,\mathrm{ext}}$ = " + ", ".join(values)


def _check_eps_c_ext(eps_c_ext):
    if eps_c_ext is None:
        return None
    if not isinstance(eps_c_ext, dict) or not {"inflection", "half_stretch"} <= set(eps_c_ext):
        raise ValueError("eps_c_ext must be a dict with 'inflection' and 'half_stretch' "
                         f"(floats, NaN allowed), got {eps_c_ext!r}")
    for name in ("inflection", "half_stretch"):
        try:
            float(eps_c_ext[name])
        except (TypeError, ValueError):
            raise ValueError(f"eps_c_ext[{name!r}] must be a float, got "
                             f"{eps_c_ext[name]!r}") from None
    if eps_c_ext.get("used") not in (None, "inflection", "half_stretch"):
        raise ValueError(f"eps_c_ext['used'] must be 'inflection' or 'half_stretch', got "
                         f"{eps_c_ext['used']!r}")
    return eps_c_ext


def _cell_edges(values):
    """Edges of cells centred on sorted ``values``: halfway to each neighbour, the
    ends as far out as the nearest neighbour (±0.005 for a single value)."""
    values = np.asarray(values, dtype=float)
    if len(values) == 1:
        return values - 0.005, values + 0.005
    mid = 0.5 * (values[1:] + values[:-1])
    lo = np.concatenate([[values[0] - (mid[0] - values[0])], mid])
    hi = np.concatenate([mid, [values[-1] + (values[-1] - mid[-1])]])
    return lo, hi


def _modulus_map(ax, curves, table, phi_j, cmap):
    """Fig. S8: every measured (φ0, ε) of the curves as a cell coloured by log10 G.

    Each cell spans its strain step (halfway to the neighbouring strains) and
    70 % of the φ0 spacing (of 0.1 at most); points with G ≤ 0 are crosses.
    """
    by_phi = defaultdict(list)
    for c in curves:
        by_phi[_token(c["phi0"])].append(c)
    phi_values = np.array(sorted(by_phi), dtype=float)
    # the paper's φ0 step 0.1 at most, so that sparse φ0 give narrow columns
    spacing = 0.1 if len(phi_values) < 2 else min(0.1, float(np.min(np.diff(phi_values))))
    half_width = 0.35 * spacing
    cells, logg, bad, eps_seen = [], [], [], []
    for phi, members in sorted(by_phi.items()):
        members = _one_curve_per_seed(members)
        eps, mean, _, _ = _seed_mean([(np.asarray(c["eps"], float), np.asarray(c["G"], float))
                                      for c in members], log=True)  # the mean of log10 G
        finite = np.isfinite(mean)
        eps, mean = eps[finite], mean[finite]
        if not len(eps):
            continue
        eps_seen.extend(eps)
        lo, hi = _cell_edges(eps)
        for e0, e1, g, e in zip(lo, hi, mean, eps):
            if g > 0:
                cells.append([(phi - half_width, e0), (phi + half_width, e0),
                              (phi + half_width, e1), (phi - half_width, e1)])
                logg.append(np.log10(g))
            else:
                bad.append((phi, e))
    if not eps_seen:
        raise ValueError("rows: no finite G to map")
    if cells:
        coll = PolyCollection(cells, array=np.asarray(logg), cmap=cmap, edgecolors="face",
                              linewidths=0.2, zorder=3, gid="G_points")
        ax.add_collection(coll)
        ax.figure.colorbar(coll, ax=ax, label=r"$\log_{10} G$ (mean over samples)")
    if bad:
        b = np.array(bad, dtype=float)
        ax.plot(b[:, 0], b[:, 1], "x", color="0.35", ms=6, zorder=4, gid="G_nonpositive",
                label=r"$G \leq 0$")
    pad = 0.5 * spacing
    xlim = (phi_values.min() - pad, phi_values.max() + pad)
    ylo, yhi = min(eps_seen), max(eps_seen)
    lines_lo = []
    xs = np.linspace(max(xlim[0], 0.0), xlim[1], 100)
    ax.plot(xs, xs / phi_j - 1.0, "k--", lw=1.2, zorder=2, gid="pred_j",
            label=rf"$\varepsilon_j = \phi_0/\phi_j - 1$, $\phi_j = {phi_j:g}$")
    if table:
        pts = sorted(table.items())
        px = np.array([p for p, _ in pts])
        py = np.array([m for _, (m, _) in pts])
        sd = np.array([s for _, (_, s) in pts])
        ax.errorbar(px, py, yerr=np.where(np.isfinite(sd), sd, 0.0), color="tab:red",
                    marker="o", ms=5, lw=1.3, capsize=3, zorder=5, gid="pred_c",
                    label=r"predicted $\varepsilon_c(\phi_0, z)$")
        inside = (px >= xlim[0]) & (px <= xlim[1])
        lines_lo.extend(py[inside])
    # the jamming line must show: down to its value at the largest φ0
    lines_lo.append(max(-1.0, phi_values.max() / phi_j - 1.0))
    bottom = min([ylo] + lines_lo)
    span = yhi - bottom
    ax.set_xlim(*xlim)
    ax.set_ylim(max(-1.0, bottom - 0.06 * span - 0.01), yhi + 0.06 * span + 0.01)
    ax.axhline(0.0, color="0.75", lw=0.8, zorder=0)
    ax.set_xlabel(r"initial volume fraction $\phi_0$")
    ax.set_ylabel(_EPS_LABEL)
    return ax


def _series(curves, name):
    """Sets of curves that differ in ``name`` only (besides the seed); each set with
    more than one value of it, keyed by the fixed parameters."""
    others = [k for k in _SAMPLE_KEYS if k != name]
    sets = defaultdict(list)
    for c in curves:
        sets[tuple((k, _token(c[k])) for k in others)].append(c)
    return {fixed: members for fixed, members in sorted(sets.items(), key=lambda s: str(s[0]))
            if len({_token(c[name]) for c in members}) > 1}


def _with_modulus(curve, modulus):
    """A copy of ``curve`` whose ``G`` (and ``G0``) is its ``modulus`` column."""
    out = dict(curve)
    out["G"] = np.asarray(curve[modulus], dtype=float)
    zero = np.flatnonzero(np.asarray(curve["eps"], dtype=float) == 0.0)
    out["G0"] = float(out["G"][zero[0]]) if len(zero) else float("nan")
    out["modulus"] = modulus
    return out


def rheology_figures(rows, outdir, *, eps_c=None, eps_c_ext=None, dpi=200, prefix="",
                     modulus="G", merge=None, source=None, keep=None, eps_c_note=None):
    r"""Write the composite's rheology figures (Fig. 4; Figs. S6-S8, S12) as PNG files.

    The rows are joined into curves by :func:`asestiff.analysis.rheology_curves`
    (rows of other models are ignored). The curves are grouped by (dim, L, z,
    κ, attached); the standard figures show the group with the most curves:

    - ``{prefix}fig4a_G.png``: G against ε (log), compression and extension,
      one line per φ0 (the mean of log G ± its standard error over samples, and
      below it the number of samples at each strain), with a tick on the ε axis at
      the jamming strain ε_j = φ0/φ_j − 1 (φ_j = :data:`PHI_J`) where it lies
      within the data; the title gives the parameters, samples per φ0 and how
      G was measured (the protocol's first method).
    - ``{prefix}fig4b_HS.png``: H_S/H against ε; inset the nonaffinity Γ of
      the inclusions against ε < 0 (log where positive), when measured.
    - ``{prefix}fig4c_collapse.png`` (with ``eps_c``): G/G0 against ε/ε_c(φ0)
      under compression; inset H_S/H against ε/ε_c; the title states ε_c,ext
      and the ε_c used. Not written (a warning says so) when no curve at the
      φ0 of ``eps_c`` reached ε < 0.
    - ``{prefix}fig4d_map.png``: the (φ0, ε) plane, each measured point
      coloured by log10 G (Fig. S8), with the jamming line ε_j = φ0/φ_j − 1
      and, with ``eps_c``, the predicted ε_c(φ0).
    - ``{prefix}G_methods.png`` (when curves have both ``G_fd`` and
      ``G_hessian``): G_fd/G_hessian − 1 against ε (symlog), where the paper's
      secant and the linear-response modulus differ.
    - ``{prefix}extension_G.png`` (with ``eps_c_ext``): G (log) of the φ0 = 0
      curves against ε ≥ 0 with both ε_c,ext definitions as vertical lines,
      and H_S/H on a twin axis.
    - ``{prefix}s11_stretch.png`` (when the curves carry ``max_stretch_fibers``):
      max ℓ/ℓ0 against ε, of all bonds and of the fibres alone (the bridging segments
      between inclusions left out), per φ0 (mean of log ± standard error), with the paper's bound 1.5
      (Fig. S11).
    - ``{prefix}series_{name}.png`` for each name of z, kappa, attached that takes
      several values among curves otherwise equal (Figs. S6, S7, S12): G
      against ε coloured by it, with H_S/H below it, one column per set of fixed
      parameters.

    Parameters
    ----------
    rows : iterable of mapping
        Rows of :func:`asestiff.store.read_rows` (any models).
    outdir : str or path-like
        Folder to write into (created if needed).
    eps_c : dict, optional
        ``{phi0: predicted ε_c(φ0, z) < 0}`` (floats, or mappings with
        ``'mean'`` and ``'sd'`` as :func:`asestiff.analysis.rope_critical_strain`
        returns); NaN entries are skipped.
    eps_c_ext : dict, optional
        ``{'inflection': float, 'half_stretch': float}`` (NaN allowed), ε_c,ext of
        the φ0 = 0 curves (:func:`asestiff.analysis.critical_extension_strain`);
        an optional ``'used'`` names the definition behind ``eps_c``.
    eps_c_note : str, optional
        Where ``eps_c`` comes from, said in the collapse figure's title (default: the
        paper's reading, the rope model at λ_c = 1 + ε_c,ext).
    dpi : int
        Resolution of the PNG files.
    prefix : str
        Prepended to every file name.
    modulus : {'G', 'G_fd', 'G_hessian'}
        The modulus drawn as G: ``'G'`` each protocol's first method (titles say
        "mixed methods" when the curves differ in it), or one column for every
        curve that has it (curves without it are left out), e.g. ``'G_hessian'``
        for sweeps of which some ran the finite differences and some not.
    merge : sequence of str, optional
        Protocol keys that do not separate curves
        (:func:`asestiff.analysis.rheology_curves`; default its
        :data:`~asestiff.analysis.BRANCH_KEYS`).
    source, keep : optional
        As :func:`save_figure`: record what the figures are drawn from, and
        keep (do not replace) files drawn from another source.

    Returns
    -------
    list of pathlib.Path
        The files written, in the order above (kept ones left out); empty when
        no row is a composite (fiber) row.
    """
    merge = BRANCH_KEYS if merge is None else merge

    if modulus not in ("G", "G_fd", "G_hessian"):
        raise ValueError(f"modulus must be 'G', 'G_fd' or 'G_hessian', got {modulus!r}")
    table = _eps_c_table(eps_c) if eps_c is not None else None
    eps_c_ext = _check_eps_c_ext(eps_c_ext)
    curves = rheology_curves(list(rows), merge=merge)
    if modulus != "G":
        curves = [_with_modulus(c, modulus) for c in curves if modulus in c]
    if not curves:
        return []
    outdir = Path(outdir)
    written = []

    def write(fig, name):
        path = save_figure(fig, outdir / f"{prefix}{name}", dpi=dpi, close=True, source=source,
                           keep=keep)
        if path is not None:
            written.append(path)

    def figure(figsize=(8.2, 4.6)):
        return plt.subplots(figsize=figsize)

    main = _main_group(curves)
    dim = int(main[0]["dim"])
    phi_j = PHI_J[dim]
    colors = _phi0_colors(main, "viridis")
    title = _rheology_title(main)
    # inputs checked before anything is written
    if table is not None and not any(_key(c["phi0"]) in table for c in main):
        raise ValueError(f"eps_c: no entry for any phi0 of the curves (eps_c has "
                         f"{sorted(table)}, the curves {sorted({_key(c['phi0']) for c in main})})")
    empty = [c for c in main if _key(c["phi0"]) == 0.0]
    if eps_c_ext is not None and not any((np.asarray(c["eps"], float) > 0).any() for c in empty):
        raise ValueError("eps_c_ext: the curves have no phi0 = 0 sample under extension "
                         "(eps > 0) to mark it on")
    figs = []
    try:
        # Fig. 4a, with the number of samples at each strain below it
        fig, (ax, counts) = plt.subplots(2, 1, figsize=(8.2, 5.6), sharex=True,
                                         gridspec_kw=dict(height_ratios=(4.2, 1.0),
                                                          hspace=0.08))
        figs.append(fig)
        _curve_plot(main, ax, "G", colors=colors, counts=counts)
        ax.set_xlabel("")
        counts.set_xlabel(_EPS_LABEL)
        counts.axvline(0.0, color="0.75", linewidth=0.8, zorder=0)
        _legend_outside(ax, _jamming_ticks(ax, main, colors, phi_j))
        ax.set_title(title, fontsize="medium")
        write(fig, "fig4a_G.png")

        # Fig. 4b
        fig, ax = figure()
        figs.append(fig)
        _curve_plot(main, ax, "stretch_fraction", log=False, colors=colors)
        ax.set_ylim(-0.02, 1.02)
        _legend_outside(ax)
        with_gamma = [c for c in main if "nonaffinity" in c and np.isfinite(
            np.asarray(c["nonaffinity"], float)[np.asarray(c["eps"], float) < 0]).any()]
        if with_gamma:
            gamma = np.concatenate([np.asarray(c["nonaffinity"], float)[
                np.asarray(c["eps"], float) < 0] for c in with_gamma])
            inset = _inset(ax)
            gamma = gamma[np.isfinite(gamma)]
            # log only where it helps: Γ > 0 over more than a decade
            log_gamma = bool(gamma.min() > 0 and gamma.max() / gamma.min() > 10)
            _curve_plot(with_gamma, inset, "nonaffinity", log=log_gamma,
                        colors=colors, side="compression", legend=False,
                        style=dict(markersize=2.5, linewidth=1.0))
            inset.set_xlabel(r"$\varepsilon$", fontsize=8, labelpad=1)
            inset.set_ylabel(r"$\Gamma$", fontsize=8, labelpad=1)
            for line in inset.lines:
                if line.get_gid() == "zero":
                    line.remove()
        ax.set_title(title, fontsize="medium")
        write(fig, "fig4b_HS.png")

        # Fig. 4c
        collapse = table is not None
        if collapse:
            matched = [c for c in main if _key(c["phi0"]) in table]
            compressed = [c for c in matched if np.isfinite(np.asarray(c["G"], float)[
                np.asarray(c["eps"], float) < 0]).any()]
            if not compressed:
                warnings.warn("rheology_figures: fig4c_collapse.png not written: no curve "
                              "at the phi0 of eps_c has a compressed state (eps < 0)",
                              RuntimeWarning, stacklevel=2)
                collapse = False
        if collapse:
            fig, ax = figure()
            figs.append(fig)
            _curve_plot(main, ax, "G", x="eps/eps_c", eps_c=eps_c, normalize="G0",
                        colors=colors)
            _legend_outside(ax, [(Line2D([], [], color="0.5", ls="--", lw=0.9),
                                  r"$\varepsilon = \varepsilon_c(\phi_0, z)$")])
            inset = _inset(ax)
            _curve_plot(main, inset, "stretch_fraction", x="eps/eps_c", eps_c=eps_c,
                        log=False, colors=colors, legend=False,
                        style=dict(markersize=2.5, linewidth=1.0))
            inset.set_ylim(-0.02, 1.02)
            inset.set_xlabel(r"$\varepsilon/\varepsilon_c$", fontsize=8, labelpad=1)
            inset.set_ylabel(r"$\mathcal{H}_S/\mathcal{H}$", fontsize=8, labelpad=1)
            used = [(p, m) for p, (m, _) in sorted(table.items())
                    if any(_key(c["phi0"]) == p for c in main)]
            listed = ", ".join(f"{p:g}: {m:.3g}" for p, m in used)
            source_text = "" if eps_c_note is None else f" ({eps_c_note})"
            ax.set_title(_rheology_title(main, _eps_c_ext_text(eps_c_ext)
                                         + rf"; $\varepsilon_c(\phi_0)${source_text} = {listed}"),
                         fontsize="medium")
            write(fig, "fig4c_collapse.png")

        # Fig. 4d / S8
        fig, ax = figure((7.4, 4.8))
        figs.append(fig)
        _modulus_map(ax, main, table, phi_j, "viridis")
        ax.legend(fontsize="small", loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3,
                  frameon=False)
        ax.set_title(title, fontsize="medium")
        write(fig, "fig4d_map.png")

        # G_fd against G_hessian
        both = [c for c in main if "G_fd" in c and "G_hessian" in c]
        if both:
            derived = []
            for c in both:
                d = dict(c)
                fd, h = np.asarray(c["G_fd"], float), np.asarray(c["G_hessian"], float)
                with np.errstate(divide="ignore", invalid="ignore"):
                    d["G_methods"] = np.where(h != 0, fd / h - 1.0, np.nan)
                derived.append(d)
            fig, ax = figure()
            figs.append(fig)
            # no bands: the sign of the difference varies between samples
            _curve_plot(derived, ax, "G_methods", log=False, colors=colors, band=False)
            values = np.concatenate([np.abs(d["G_methods"]) for d in derived])
            values = values[np.isfinite(values) & (values > 0)]
            linthresh = float(10 ** np.floor(np.log10(np.percentile(values, 10)))) \
                if len(values) else 1e-3
            ax.set_yscale("symlog", linthresh=linthresh)
            ax.margins(y=0.08)
            ax.axhline(0.0, color="0.5", lw=0.8, zorder=0)
            _legend_outside(ax)
            ax.set_title(title.split("\n")[0] + "\n" + r"secant $G_\mathrm{fd}$ against "
                         r"linear response $G_\mathrm{hessian}$ "
                         f"(symlog, linear within ±{linthresh:.0e})", fontsize="medium")
            write(fig, "G_methods.png")

        # ε_c,ext of the empty networks
        if eps_c_ext is not None:
            fig, ax = figure()
            figs.append(fig)
            _curve_plot(empty, ax, "G", side="extension", label=None, legend=False,
                        colors={None: "tab:blue"})
            next(ln for ln in ax.lines if ln.get_gid() == "curve").set_label(r"$G$ (left)")
            twin = ax.twinx()
            _curve_plot(empty, twin, "stretch_fraction", side="extension", log=False,
                        label=None, legend=False, colors={None: "tab:orange"},
                        style=dict(linestyle="--", marker="s", markersize=3))
            next(ln for ln in twin.lines if ln.get_gid() == "curve").set_label(
                r"$\mathcal{H}_S/\mathcal{H}$ (right)")
            for line in twin.lines:
                if line.get_gid() == "zero":
                    line.remove()
            twin.set_ylim(-0.02, 1.02)
            twin.axhline(0.5, color="tab:orange", lw=0.7, ls=":", zorder=0, gid="half",
                         label=r"$\mathcal{H}_S/\mathcal{H} = 1/2$ (right)")
            twin.set_ylabel(_RHEOLOGY_LABELS["stretch_fraction"], color="tab:orange")
            ax.set_ylabel(_RHEOLOGY_LABELS["G"], color="tab:blue")
            for name, ls, text in (("inflection", "-.", "inflection of $\\log G$"),
                                   ("half_stretch", ":",
                                    r"$\mathcal{H}_S/\mathcal{H} = 1/2$")):
                v = float(eps_c_ext[name])
                if np.isfinite(v):
                    ax.axvline(v, color="k", ls=ls, lw=1.1, gid=f"eps_c_ext_{name}",
                               label=rf"$\varepsilon_{{c,\mathrm{{ext}}}} = {v:.3g}$ ({text})")
            handles, texts = [], []
            for a in (ax, twin):
                h, t = a.get_legend_handles_labels()
                handles += h
                texts += t
            ax.legend(handles, texts, fontsize="small", loc="upper left", framealpha=0.9)
            ax.set_title(_rheology_title(empty).replace("per $\\phi_0$", "at $\\phi_0 = 0$"),
                         fontsize="medium")
            write(fig, "extension_G.png")

        # Fig. S11: the largest stretch, all bonds and fibres apart
        stretched = [c for c in main if "max_stretch" in c and "max_stretch_fibers" in c
                     and np.isfinite(np.asarray(c["max_stretch_fibers"], float)).any()]
        if stretched:
            fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.4), sharey=True)
            figs.append(fig)
            for ax, quantity, what in (
                    (axes[0], "max_stretch", "all bonds (bridging segments included)"),
                    (axes[1], "max_stretch_fibers", "fibres (bridging segments left out)")):
                _curve_plot(stretched, ax, quantity, log=True, colors=colors,
                            legend=ax is axes[1])
                ax.axhline(1.5, color="0.3", ls=":", lw=1.0, gid="paper_bound",
                           label=r"paper: $\max\,\ell/\ell_0 < 1.5$ near jamming")
                ax.set_title(what, fontsize="medium")
                ax.set_ylabel(r"$\max\,\ell/\ell_0$")
            _legend_outside(axes[1])
            fig.suptitle(title.split("\n")[0], fontsize="medium")
            fig.tight_layout()
            write(fig, "s11_stretch.png")

        # κ, z and attached series (Figs. S6, S7, S12)
        for name in ("z", "kappa", "attached"):
            sets = _series(curves, name)
            if not sets:
                continue
            n = len(sets)
            ncols = min(n, 3)
            nrows = -(-n // ncols)
            # each set is a column pair of rows: G above, H_S/H below it (the paper's
            # S6 and S7 show both: the crossover is read from H_S/H)
            fig, axes = plt.subplots(2 * nrows, ncols, figsize=(5.6 * ncols, 7.6 * nrows),
                                     squeeze=False, sharex="col")
            figs.append(fig)
            for i, (fixed, members) in enumerate(sets.items()):
                top = axes[2 * (i // ncols), i % ncols]
                bottom = axes[2 * (i // ncols) + 1, i % ncols]
                _curve_plot(members, top, "G", label=name)
                top.set_title(", ".join(_param_text(k, v) for k, v in fixed),
                              fontsize="medium")
                top.set_xlabel("")
                _curve_plot(members, bottom, "stretch_fraction", log=False, label=name,
                            legend=False)
                bottom.set_ylim(-0.03, 1.03)
            for i in range(n, nrows * ncols):
                for row in (0, 1):
                    axes[2 * (i // ncols) + row, i % ncols].set_visible(False)
            symbol = ("attached or detached inclusions" if name == "attached"
                      else f"${_SYMBOLS[name]}$")
            first = next(iter(sets.values()))
            fig.suptitle(f"$G(\\varepsilon)$ and $\\mathcal{{H}}_S/\\mathcal{{H}}$ against "
                         f"{symbol}; {_method_text(first)}")
            fig.tight_layout()
            write(fig, f"series_{name}.png")
    finally:
        for fig in figs:
            plt.close(fig)
    return written
