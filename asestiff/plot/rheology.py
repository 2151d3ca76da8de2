"""The composite's rheology curves: a per-step quantity (G, H_S/H, Γ, ...) against ε
or ε/ε_c, the mean over seeds ± its standard error (:func:`rheology_curve_plot`, the panels of Fig. 4 and
Figs. S6, S7, S12), and the helpers the figure files of :mod:`asestiff.plot.fig4` share
with it. Curves: :func:`asestiff.analysis.rheology_curves`."""

import warnings
from collections import defaultdict

import numpy as np
from matplotlib import pyplot as plt
from matplotlib.colors import ListedColormap, Normalize
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

from .common import _EPS_LABEL, _fmt, _key, _new_ax

__all__ = ["rheology_curve_plot"]


# -- composite rheology (Fig. 4; Figs. S6-S8, S12) ------------------------------------

#: Axis labels of the per-step quantities of :func:`asestiff.analysis.rheology_curves`.
_RHEOLOGY_LABELS = {
    "G": r"shear modulus $G$",
    "G_fd": r"$G_\mathrm{fd}$ (finite differences)",
    "G_hessian": r"$G_\mathrm{hessian}$ (linear response)",
    "stretch_fraction": r"stretching energy fraction $\mathcal{H}_S/\mathcal{H}$",
    "bend_fraction": r"bending energy fraction $\mathcal{H}_B/\mathcal{H}$",
    "repulsion_fraction": r"repulsion energy fraction $\mathcal{H}_R/\mathcal{H}$",
    "nonaffinity": r"nonaffinity $\Gamma$",
    "max_stretch": r"$\max\,\ell/\ell_0$",
    "energy_density": r"$\mathcal{H}/V$",
    "G_methods": r"$G_\mathrm{fd}/G_\mathrm{hessian} - 1$",
}
#: Their normalised forms (``normalize='G0'``: divided by the value at ε = 0).
_RHEOLOGY_NORMALIZED = {
    "G": r"$G/G_0$",
    "G_fd": r"$G_\mathrm{fd}/G_\mathrm{fd}(0)$",
    "G_hessian": r"$G_\mathrm{hessian}/G_\mathrm{hessian}(0)$",
}
#: Moduli: log y by default, and the only quantities ``normalize='G0'`` accepts.
_MODULI = ("G", "G_fd", "G_hessian")
#: Energy shares, undefined (0/0) where H = 0: left out there.
_SHARES = ("stretch_fraction", "bend_fraction", "repulsion_fraction")
#: H/V at or below this fraction of a curve's largest H/V is zero to rounding (the
#: stress-free state at ε = 0 relaxes to H/V = 0 or ~1e-38): its shares are noise.
_SHARE_FLOOR = 1e-15
#: The parameters of a composite sample apart from its seed (a curve's identity
#: is these, the seed, the protocol and the version).
_SAMPLE_KEYS = ("dim", "L", "z", "phi0", "kappa", "attached")
_SYMBOLS = {"dim": "d", "L": "L", "z": "z", "phi0": r"\phi_0", "kappa": r"\kappa",
            "seed": r"\mathrm{seed}"}
_X_MODES = ("eps", "eps/eps_c")
#: More distinct values than this get a colour bar instead of a legend.
_MAX_LEGEND_ENTRIES = 10
#: Strain grids are matched at this many decimals (ε from i·dε in floats).
_EPS_DECIMALS = 10


def _token(value):
    """A hashable, sortable parameter value: floats rounded, bools and None kept."""
    if value is None or isinstance(value, (bool, np.bool_)):
        return value if value is None else bool(value)
    try:
        return _key(value)
    except (TypeError, ValueError):
        return str(value)


def _param_text(name, value):
    """``'$\\phi_0 = 0.3$'``, ``'$\\kappa = 10^{-4}$'``, ``'attached'`` for a legend."""
    if name == "attached":
        return "attached" if value else "detached"
    if name == "dim":
        return f"{int(value)}D"
    number = _latex_power(value) if name == "kappa" else _fmt(value)
    return f"${_SYMBOLS.get(name, name)} = {number}$"


def _latex_power(value):
    """``1e-4`` as ``10^{-4}``, ``3e-4`` as ``3 \\times 10^{-4}``, 0.5 as ``0.5`` (math text)."""
    value = float(value)
    if value == 0 or not np.isfinite(value) or -2 <= np.floor(np.log10(abs(value))) < 4:
        return _fmt(value)
    exponent = int(np.floor(np.log10(abs(value))))
    mantissa = float(f"{value / 10.0**exponent:.3g}")
    if mantissa in (10.0, -10.0):
        mantissa, exponent = mantissa / 10, exponent + 1
    power = f"10^{{{exponent}}}"
    return power if mantissa == 1 else rf"{mantissa:g} \times {power}"


def _label_colors(values, cmap):
    """Colour of each distinct value: evenly spaced along the map up to
    :data:`_MAX_LEGEND_ENTRIES` values, proportional to the value beyond (then a
    colour bar explains them). Returns ``(colors, norm)``; ``norm`` is None for
    the evenly spaced case. The map's last 15 % (near-white for viridis) is unused.
    """
    values = sorted(set(values), key=lambda v: (v is None, v))
    cmap = plt.get_cmap(cmap)
    if len(values) <= _MAX_LEGEND_ENTRIES or not all(isinstance(v, float) for v in values):
        where = np.linspace(0.0, 0.85, len(values)) if len(values) > 1 else [0.45]
        return {v: cmap(w) for v, w in zip(values, where)}, None
    norm = Normalize(min(values), max(values))
    return {v: cmap(0.85 * norm(v)) for v in values}, norm


def _eps_c_table(eps_c):
    """``{φ0 token: (ε_c, sd)}`` of the finite entries of ``eps_c``.

    Values may be floats or mappings with ``'mean'`` (and ``'sd'``), such as
    :func:`asestiff.analysis.rope_critical_strain` returns. NaN entries are left
    out; a finite ε_c ≥ 0 is an error (the prediction is a compression).
    """
    if not isinstance(eps_c, dict):
        raise ValueError(f"eps_c must be a dict {{phi0: predicted eps_c < 0}}, got {eps_c!r}")
    table = {}
    for phi, value in eps_c.items():
        sd = float("nan")
        if isinstance(value, dict):
            if "mean" not in value:
                raise ValueError(f"eps_c[{phi!r}]: a mapping needs 'mean', got {value!r}")
            sd = value.get("sd")
            sd, value = float("nan") if sd is None else float(sd), value["mean"]
        try:
            phi_key, mean = _key(phi), float(value)
        except (TypeError, ValueError):
            raise ValueError(f"eps_c: entry {phi!r}: {value!r} is not phi0 -> float") from None
        if not np.isfinite(mean):
            continue
        if mean >= 0:
            raise ValueError(f"eps_c[{phi!r}] = {mean:g}: a predicted compression strain "
                             "must be < 0")
        table[phi_key] = (mean, sd)
    return table


def _one_curve_per_seed(members):
    """The curves of a group, one per seed: a seed measured under several protocols
    (curves of :func:`asestiff.analysis.rheology_curves` are per protocol) is one
    sample, so only its first curve (by protocol) enters the mean, with a warning."""
    by_seed = defaultdict(list)
    for c in members:
        by_seed[c.get("seed")].append(c)
    repeated = {seed: len(cs) for seed, cs in by_seed.items() if seed is not None and len(cs) > 1}
    if not repeated:
        return members
    warnings.warn(f"seed(s) {sorted(repeated)} at phi0 = {members[0].get('phi0')} have curves "
                  f"of {max(repeated.values())} protocols; one per seed enters the mean (the "
                  f"first by protocol): select rows of one protocol to choose",
                  RuntimeWarning, stacklevel=3)
    kept = []
    for seed, cs in by_seed.items():
        if seed is None:
            kept.extend(cs)
        else:
            kept.append(min(cs, key=lambda c: str(c.get("protocol"))))
    return kept


def _seed_mean(pieces, log=False):
    """Mean, sample sd and count over curves on a shared strain grid.

    ``pieces`` is a list of (eps, y) pairs; each ε is matched at
    :data:`_EPS_DECIMALS` decimals, NaN values count as missing. Returns
    ``(eps, mean, sd, n)`` on the union of the grids; sd is NaN where n < 2.
    With ``log`` the statistics are those of log10 y (values ≤ 0 count as
    missing): ``mean`` is 10 to the mean of log10 y (the geometric mean) and
    ``sd`` the sample sd of log10 y, in decades.
    """
    grid = sorted({round(float(e), _EPS_DECIMALS) for eps, _ in pieces for e in eps})
    where = {e: k for k, e in enumerate(grid)}
    table = np.full((len(pieces), len(grid)), np.nan)
    for i, (eps, y) in enumerate(pieces):
        for e, v in zip(eps, y):
            table[i, where[round(float(e), _EPS_DECIMALS)]] = v
    if log:
        with np.errstate(divide="ignore", invalid="ignore"):
            table = np.where(table > 0, np.log10(table), np.nan)
    n = np.isfinite(table).sum(axis=0)
    mean = np.full(len(grid), np.nan)
    sd = np.full(len(grid), np.nan)
    some = n > 0
    mean[some] = np.nanmean(table[:, some], axis=0)
    two = n > 1
    sd[two] = np.nanstd(table[:, two], axis=0, ddof=1)
    if log:
        mean = 10.0 ** mean
    return np.array(grid, dtype=float), mean, sd, n


def _curve_values(curve, quantity, normalize, log):
    """(eps, y, hidden) of one curve: y normalised, undefined shares and, on a log
    axis, values ≤ 0 set to NaN; ``hidden`` marks the latter (a bool array)."""
    eps = np.asarray(curve["eps"], dtype=float)
    y = np.array(curve[quantity], dtype=float)
    if y.shape != eps.shape:
        raise ValueError(f"curves: a curve has eps {eps.shape} and {quantity} {y.shape}, "
                         "not two equal 1D arrays")
    if quantity in _SHARES and "energy_density" in curve:
        density = np.abs(np.asarray(curve["energy_density"], dtype=float))
        top = np.nanmax(density) if np.isfinite(density).any() else 0.0
        y[~(density > _SHARE_FLOOR * top)] = np.nan  # 0/0: H = 0 to rounding
    if normalize:
        at_zero = y[eps == 0.0]
        y = y / at_zero[0] if len(at_zero) and np.isfinite(at_zero[0]) and at_zero[0] != 0 \
            else np.full_like(y, np.nan)
    hidden = np.zeros(len(y), dtype=bool)
    if log:
        hidden = np.isfinite(y) & (y <= 0)
        y[hidden] = np.nan
    return eps, y, hidden


def _curve_plot(curves, ax=None, quantity="G", *, x="eps", eps_c=None, normalize=None,
                log=None, cmap="viridis", label="phi0", colors=None, side=None, style=None,
                legend=True, band=True, counts=None):
    """:func:`rheology_curve_plot` with the figure-building options.

    ``colors`` maps label tokens to colours (so that an inset or a second panel
    matches the first), ``side`` keeps ``'compression'`` (ε ≤ 0) or
    ``'extension'`` (ε ≥ 0) only, ``style`` overrides the line style,
    ``legend=False`` draws none and ``band=False`` no standard-error bands;
    ``counts``, an Axes, receives the number of samples at each strain of each line.
    """
    curves = list(curves)
    if not curves:
        raise ValueError("curves: no curves to plot")
    if x not in _X_MODES:
        raise ValueError(f"x must be one of {_X_MODES}, got {x!r}")
    have = sum(quantity in c for c in curves)
    if have < len(curves):
        raise ValueError(f"quantity={quantity!r}: {len(curves) - have} of {len(curves)} curves "
                         f"lack it (curve quantities: "
                         f"{sorted(k for k, v in curves[0].items() if isinstance(v, np.ndarray))})")
    if normalize not in (None, "G0"):
        raise ValueError(f"normalize must be None or 'G0', got {normalize!r}")
    if normalize and quantity not in _MODULI:
        raise ValueError(f"normalize='G0' divides a modulus ({', '.join(_MODULI)}) by its "
                         f"value at eps = 0; quantity={quantity!r} is not one")
    if log not in (None, True, False):
        raise ValueError(f"log must be None, True or False, got {log!r}")
    keys = _SAMPLE_KEYS + ("seed",) if label == "seed" else _SAMPLE_KEYS
    if label is not None and label not in keys + ("seed",):
        raise ValueError(f"label must be None or one of {_SAMPLE_KEYS + ('seed',)}, "
                         f"got {label!r}")
    if side not in (None, "compression", "extension"):
        raise ValueError(f"side must be None, 'compression' or 'extension', got {side!r}")
    table = None
    if x == "eps/eps_c":
        if eps_c is None:
            raise ValueError("eps_c: x='eps/eps_c' needs the predicted eps_c, a dict "
                             "{phi0: eps_c < 0}")
        table = _eps_c_table(eps_c)
        curves = [c for c in curves if _key(c["phi0"]) in table]
        if not curves:
            raise ValueError(f"eps_c: no entry for any phi0 of the curves (eps_c has "
                             f"{sorted(table)})")
        side = "compression"  # the prediction is for compression (Fig. 4c)
    if log is None:
        log = quantity in _MODULI
    ax = _new_ax(ax, figsize=(6.0, 4.2))

    groups = defaultdict(list)
    for c in curves:
        groups[tuple(_token(c.get(k)) for k in keys)].append(c)
    order = sorted(groups, key=lambda g: tuple((v is None, v) for v in g))
    varying = [k for i, k in enumerate(keys) if k != label
               and k != "seed" and len({g[i] for g in order}) > 1]
    label_values = [g[keys.index(label)] for g in order] if label is not None else []
    norm = None
    if colors is None and label is not None:
        colors, norm = _label_colors(label_values, cmap)
    line = dict(linestyle="-", marker="o", markersize=3.5, linewidth=1.3)
    line.update(style or {})
    hidden, drawn, banded = 0, 0, False
    for i, g in enumerate(order):
        members = _one_curve_per_seed(groups[g])
        pieces = []
        for c in members:
            eps, y, h = _curve_values(c, quantity, normalize, log)
            keep = np.ones(len(eps), dtype=bool)
            if side == "compression":
                keep &= eps <= 0
            elif side == "extension":
                keep &= eps >= 0
            hidden += int((h & keep).sum())
            pieces.append((eps[keep], y[keep]))
        eps, mean, sd, n = _seed_mean(pieces, log=log)
        ok = np.isfinite(mean)
        if counts is not None:
            counts.step(eps[n > 0], n[n > 0], where="mid", color=colors[label_values[i]]
                        if label is not None else None, linewidth=1.2, gid="count")
        if not ok.any():
            continue
        if table is not None:
            xv = eps / table[_key(members[0]["phi0"])][0]
        else:
            xv = eps
        if label is not None:
            color = colors[label_values[i]]
            parts = [_param_text(label, label_values[i])]
            parts += [_param_text(k, g[keys.index(k)]) for k in varying]
            text = ", ".join(parts)
            if len(members) > 1:
                text += f" ({len(members)} samples)"
        else:
            color, text = (colors or {}).get(None, f"C{i % 10}"), None
        ax.plot(xv[ok], mean[ok], color=color, label=text, gid="curve", **line)
        shade = ok & (n >= 2) & np.isfinite(sd)
        if band and shade.sum() >= 2:
            sem = sd / np.sqrt(np.maximum(n, 1))
            if log:  # the standard error of the mean of log10 y, in decades
                lo, hi = mean * 10.0 ** -sem, mean * 10.0 ** sem
            else:
                lo, hi = mean - sem, mean + sem
            ax.fill_between(xv, lo, hi, where=shade, color=color, alpha=0.2, linewidth=0,
                            gid="band")
            banded = True
        drawn += 1
    if not drawn:
        raise ValueError(f"quantity={quantity!r}: no finite value to plot in these curves"
                         + (" (log axis: none > 0)" if log else ""))
    if banded:  # what the bands are, in the legend
        what = "mean of log over samples" if log else "mean over samples"
        ax.plot([], [], color="0.6", linewidth=6, alpha=0.35, gid="band_note",
                label=f"line: {what}; band: ± 1 standard error")
    if counts is not None:
        counts.set_ylabel("samples", fontsize="small")
        counts.set_ylim(bottom=0)
        counts.yaxis.get_major_locator().set_params(integer=True)
    if log:
        ax.set_yscale("log")
        _narrow_log_ticks(ax)
    note = None
    if hidden:
        if normalize:
            what = _RHEOLOGY_NORMALIZED[quantity]
        else:
            what = {"G": "$G$", "G_fd": r"$G_\mathrm{fd}$",
                    "G_hessian": r"$G_\mathrm{hessian}$"}.get(quantity, quantity)
        (note,) = ax.plot([], [], color="none", gid="nonpositive_note",
                          label=f"{hidden} point{'s' if hidden > 1 else ''} with {what} "
                                r"$\leq 0$ not shown")
    if x == "eps":
        ax.axvline(0.0, color="0.75", linewidth=0.8, zorder=0, gid="zero")
        ax.set_xlabel(_EPS_LABEL)
    else:
        ax.axvline(1.0, color="0.5", linestyle="--", linewidth=0.9, zorder=0, gid="eps_c")
        ax.set_xlabel(r"$\varepsilon/\varepsilon_c(\phi_0, z)$ (compression $> 0$)")
    ax.set_ylabel(_RHEOLOGY_NORMALIZED[quantity] if normalize
                  else _RHEOLOGY_LABELS.get(quantity, quantity))
    if legend and label is not None:
        if norm is not None:
            sm = plt.cm.ScalarMappable(norm=norm, cmap=ListedColormap(
                plt.get_cmap(cmap)(np.linspace(0.0, 0.85, 256))))
            ax.figure.colorbar(sm, ax=ax, label=f"${_SYMBOLS.get(label, label)}$")
            if note is not None:
                ax.legend(handles=[note], fontsize="x-small", loc="best")
        else:
            ax.legend(fontsize="small", loc="best")
    return ax


def _narrow_log_ticks(ax):
    """Plain labels (0.5, 1, 2) on a log y axis whose data span less than a decade,
    where the default labels minor ticks as 2×10^0 or leaves no label at all."""
    values = np.concatenate([np.asarray(line.get_ydata(), float) for line in ax.lines
                             if line.get_gid() == "curve"] or [np.zeros(0)])
    values = values[np.isfinite(values) & (values > 0)]
    if len(values) and values.max() / values.min() < 10:
        subs = (1.0, 1.5, 2.0, 3.0, 5.0, 7.0) if values.max() / values.min() < 3 else \
            (1.0, 2.0, 5.0)
        ax.yaxis.set_major_locator(LogLocator(base=10, subs=subs))
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.yaxis.set_minor_formatter(NullFormatter())


def rheology_curve_plot(curves, ax=None, quantity="G", *, x="eps", eps_c=None, normalize=None,
                        log=None, cmap="viridis", label="phi0"):
    r"""A per-step quantity of the composite's rheology against ε, one line per sample.

    Curves of one sample at several seeds (equal dim, L, z, φ0, κ and
    ``attached``) are drawn as their mean at each strain (on a log axis the
    geometric mean, the mean of log10 y), with a shaded band of ± 1 standard
    error of that mean (sd/√n, of log10 y on a log axis) where at least two
    seeds were measured at that strain, and a legend entry that says so; a
    seed that stopped early (jammed) leaves the mean over the others. Curves
    that differ only in protocol or code version are averaged too: select
    the curves of one protocol first.

    Parameters
    ----------
    curves : list of dict
        Curves of :func:`asestiff.analysis.rheology_curves` (1D arrays ``eps``,
        ``G``, ``stretch_fraction``, ... per curve, dimensionless).
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new figure if None.
    quantity : str
        The per-step array to plot: ``'G'`` (the first method of the protocol),
        ``'G_fd'``, ``'G_hessian'``, ``'stretch_fraction'`` (H_S/H),
        ``'bend_fraction'``, ``'repulsion_fraction'``, ``'nonaffinity'`` (Γ),
        ``'max_stretch'``, ... Every curve must have it. Energy shares are left
        out where H = 0 to rounding (H/V ≤ 1e-15 of the curve's largest: they
        are 0/0 there, stored as 0 or as the share of rounding errors).
    x : {'eps', 'eps/eps_c'}
        Abscissa: the strain ε (compression < 0), or ε/ε_c(φ0) on the
        compression side only (ε ≤ 0; Fig. 4c), which needs ``eps_c``.
    eps_c : dict, optional
        ``{phi0: predicted ε_c < 0}`` (a float, or a mapping with ``'mean'``);
        curves without a finite entry are skipped.
    normalize : {None, 'G0'}
        ``'G0'`` divides each curve of a modulus by its value at ε = 0 (G/G0)
        before the mean over seeds.
    log : bool, optional
        Log y axis (values ≤ 0 are left out and counted in the legend; the
        lower edge of a band is clipped at mean/100). Default True for moduli.
    cmap : str or matplotlib.colors.Colormap
        Colours the lines by ``label``.
    label : str or None
        The parameter that colours and labels the lines (``'phi0'``,
        ``'kappa'``, ``'z'``, ``'attached'``, ...; ``'seed'`` draws every
        seed on its own). A legend lists it, and any other parameter that
        differs between the lines; beyond 10 values a colour bar replaces the
        legend. None: default colours, no legend.

    Returns
    -------
    matplotlib.axes.Axes
        One line per sample (gid ``'curve'``), bands (gid ``'band'``), and a
        reference line at ε = 0 (``x='eps'``, gid ``'zero'``) or at
        ε/ε_c = 1 (gid ``'eps_c'``).
    """
    return _curve_plot(curves, ax, quantity, x=x, eps_c=eps_c, normalize=normalize, log=log,
                       cmap=cmap, label=label)
