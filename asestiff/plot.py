"""Figures: rope-model phase diagrams, compression curves, snapshots; fiber networks (Fig. 3);
the composite's rheology (Fig. 4).

Every plotting function takes ``ax=None`` (a new figure is made when it is
None) and returns the :class:`matplotlib.axes.Axes` it drew on; nothing here
calls ``plt.show()``. Conventions (strain sign, cells, rope vectors) are those
of :mod:`asestiff.cell`: ε < 0 is compression, and every strain axis below is
drawn with ε = 0 at the top and compression increasing downwards. The
composite's G(ε) curves (Fig. 4) are the exception the paper makes: ε runs
along the horizontal axis, compression to the left of ε = 0, extension to its
right.

Input rows
----------
The summary figures read *rows* of a results database, one per sample: a
mapping (or an ``ase.db`` row, anything with ``.get``) with the parameters
``dim``, ``n``, ``phi0``, ``lambda_c``, ``seed``, the measured critical
strains ``eps_c`` and ``eps_j`` (absent, None or NaN when the sweep stopped
before reaching them), their coarse-step estimates ``eps_c_coarse`` and
``eps_j_coarse``, a ``converged`` flag, and ``data``, a dict of per-step
arrays (``eps``, ``energy_density`` = H/V, ``rope_fraction`` = H_rope/H,
``repulsion_fraction`` = H_rep/H, ``n_taut``, ``n_contacts``,
``max_stretch``, ``converged``).

The composite's figures (:func:`rheology_curve_plot`, :func:`rheology_figures`)
read rows of :data:`asestiff.store.FIBER_SCHEMA` instead, one per strain
branch, joined into curves by :func:`asestiff.analysis.rheology_curves`.

Means and error bars are over the samples that reached a strain; the count
that did not is reported by :func:`group_stats` (a mean over the samples that
got there is biased towards small |ε| when some did not).
"""

import inspect
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np
from matplotlib import pyplot as plt
from matplotlib.axes import Axes
from matplotlib.collections import EllipseCollection, LineCollection, PolyCollection
from matplotlib.colors import ListedColormap, Normalize, to_rgba
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

from .cell import system_dimension

__all__ = [
    "PHI_J",
    "PHI_P",
    "compression_curves",
    "eps_c_family",
    "group_stats",
    "lambda_diagram",
    "network_picture",
    "network_segments",
    "network_snapshots",
    "paper_figures",
    "phase_diagram",
    "rheology_curve_plot",
    "rheology_figures",
    "save_figure",
    "figure_source",
    "snapshot",
    "snapshot_atoms",
]

#: Jamming volume (area) fraction under bulk compression: spheres in 3D,
#: 50:50 bidisperse disks (radius ratio 1.4) in 2D (paper, rope-model section).
PHI_J = {2: 0.84, 3: 0.64}
#: Contact-percolation fraction of particles with short-range attraction
#: (Shen et al. 2012, quoted in the paper): ε_p = φ0/φ_p − 1.
PHI_P = {2: 0.558, 3: 0.214}

#: Styling shared by the diagrams (Fig. 2b, c of the paper).
_EPS_C_STYLE = dict(color="tab:blue", marker="o", linestyle="none", capsize=3, markersize=5)
_EPS_J_STYLE = dict(color="tab:red", marker="^", linestyle="none", capsize=3, markersize=6)
_FLOPPY_COLOR = "white"
_STRETCH_COLOR = "#cfe3f6"
_JAMMED_COLOR = "0.82"
_EPS_LABEL = r"uniaxial strain $\varepsilon$ (compression $<0$)"
#: Keys are floats read back from a database; group them at this many decimals
#: so that 0.30000000000000004 and 0.3 are one group.
_KEY_DECIMALS = 10


# -- rows ---------------------------------------------------------------------------

def _get(row, key):
    """``row[key]`` or None; works for dicts and ``ase.db`` rows (both have ``get``)."""
    return row.get(key, None)


def _present(value):
    """True for a measured value: not None and, if numeric, finite."""
    if value is None:
        return False
    try:
        return bool(np.isfinite(float(value)))
    except (TypeError, ValueError):
        return False


def _check_rows(rows):
    rows = list(rows)
    if not rows:
        raise ValueError("rows: no rows to plot")
    return rows


def _key(value):
    return round(float(value), _KEY_DECIMALS)


def _select(rows, name, value=None, prefer=None):
    """Rows whose parameter ``name`` equals ``value``, and the value used.

    With ``value=None`` the rows must hold one value of ``name``, or ``prefer``
    among several; otherwise a ``ValueError`` asks for the argument.
    """
    values = sorted({_key(_get(r, name)) for r in rows if _present(_get(r, name))})
    if not values:
        raise ValueError(f"rows: no row has the parameter {name!r}")
    if value is None:
        if len(values) == 1:
            value = values[0]
        elif prefer is not None and _key(prefer) in values:
            value = _key(prefer)
        else:
            raise ValueError(f"{name}: rows hold several values {values}; pass {name}=...")
    selected = [r for r in rows if _present(_get(r, name)) and _key(_get(r, name)) == _key(value)]
    if not selected:
        raise ValueError(f"{name}={value!r}: no row has it (rows hold {values})")
    return selected, value


def _dim(rows, dim):
    if dim is not None and dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    rows, dim = _select(rows, "dim", dim)
    return rows, int(dim)


def _fmt(value):
    return f"{value:g}"


def group_stats(rows, key="phi0", value="eps_c"):
    """Mean and sample standard deviation of ``value`` grouped by ``key``.

    Parameters
    ----------
    rows : iterable of mapping
        Result rows (see the module docstring). Rows without ``key`` are
        ignored; rows without ``value`` (absent, None or NaN: not reached)
        count in ``n_total`` only.
    key : str
        Parameter to group by (``'phi0'``, ``'lambda_c'``, ...).
    value : str
        Measured quantity (``'eps_c'``, ``'eps_j'``, ``'eps_c_coarse'``, ...).

    Returns
    -------
    x : (G,) float
        The distinct values of ``key``, ascending.
    mean : (G,) float
        Mean of ``value`` over the rows of each group that have it; NaN where none do.
    sd : (G,) float
        Sample standard deviation (ddof = 1) over the same rows; NaN for fewer than two.
    n_reached : (G,) int
        Rows of each group that have ``value``.
    n_total : (G,) int
        Rows of each group.
    """
    groups = defaultdict(list)
    for row in rows:
        k = _get(row, key)
        if not _present(k):
            continue
        v = _get(row, value)
        groups[_key(k)].append(float(v) if _present(v) else None)
    x = np.array(sorted(groups), dtype=float)
    mean = np.full(len(x), np.nan)
    sd = np.full(len(x), np.nan)
    n_reached = np.zeros(len(x), dtype=int)
    n_total = np.zeros(len(x), dtype=int)
    for g, k in enumerate(x):
        values = groups[k]
        reached = np.array([v for v in values if v is not None], dtype=float)
        n_total[g] = len(values)
        n_reached[g] = len(reached)
        if len(reached):
            mean[g] = reached.mean()
        if len(reached) > 1:
            sd[g] = reached.std(ddof=1)
    return x, mean, sd, n_reached, n_total


# -- diagrams -----------------------------------------------------------------------

def _new_ax(ax, figsize=(5.0, 4.0)):
    if ax is None:
        _, ax = plt.subplots(figsize=figsize)
    return ax


def _errorbar(ax, x, mean, sd, label, style):
    """Error-bar points where ``mean`` is finite; a NaN sd draws no bar."""
    ok = np.isfinite(mean)
    yerr = np.where(np.isfinite(sd), sd, 0.0)[ok]
    return ax.errorbar(x[ok], mean[ok], yerr=yerr, label=label, **style)


def _shade_regimes(ax, x, eps_c, eps_j, bottom=-1.0):
    """Floppy (0 … ε_c), stretching (ε_c … ε_j) and jammed (ε_j … bottom) regions.

    Each is shaded only where the curves bounding it were measured. Returns the
    legend proxies of the three regions.
    """
    c_ok = np.isfinite(eps_c)
    j_ok = np.isfinite(eps_j)
    both = c_ok & j_ok
    fill = dict(linewidth=0, zorder=0)
    if c_ok.any():
        ax.fill_between(x, 0.0, np.where(c_ok, eps_c, 0.0), where=c_ok, color=_FLOPPY_COLOR,
                        gid="floppy", **fill)
    if both.any():
        ax.fill_between(x, np.where(both, eps_c, 0.0), np.where(both, eps_j, 0.0), where=both,
                        color=_STRETCH_COLOR, gid="stretching", **fill)
    if j_ok.any():
        ax.fill_between(x, np.where(j_ok, eps_j, bottom), bottom, where=j_ok,
                        color=_JAMMED_COLOR, gid="jammed", **fill)
    edge = dict(edgecolor="0.6", linewidth=0.5)
    return [Patch(facecolor=_FLOPPY_COLOR, label="floppy", **edge),
            Patch(facecolor=_STRETCH_COLOR, label="stretching-dominated", **edge),
            Patch(facecolor=_JAMMED_COLOR, label="jammed", **edge)]


def _limits(ax, x, curves, lines):
    """x range of the data with a margin; y from a little below the lowest point to 0."""
    x = np.asarray(x, float)
    span = x.max() - x.min()
    pad = 0.05 * span if span > 0 else max(0.05 * abs(x.max()), 0.02)
    xlim = (x.min() - pad, x.max() + pad)
    low = [np.nanmin(lo) for lo in curves if np.isfinite(lo).any()]
    for f in lines:
        low.append(np.min(f(np.linspace(*xlim, 50))))
    bottom = max(-1.0, min(low, default=-0.5) - 0.05)
    ax.set_xlim(*xlim)
    ax.set_ylim(bottom, 0.0)
    return xlim


def _legend(ax, regions, where):
    """Legend of the diagram: ``'outside'`` (right of the axes), ``'inside'`` or None."""
    if where is None or where is False:
        return
    if where not in ("outside", "inside"):
        raise ValueError(f"legend must be 'outside', 'inside' or None, got {where!r}")
    handles, labels = ax.get_legend_handles_labels()
    handles, labels = handles + regions, labels + [p.get_label() for p in regions]
    if where == "outside":
        ax.legend(handles, labels, fontsize="small", loc="upper left",
                  bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    else:
        ax.legend(handles, labels, fontsize="small", loc="best", framealpha=0.9)


def _latex_number(value):
    """``1e-11`` as ``10^{-11}``, other numbers as ``%g``, for math text."""
    mantissa, _, exponent = f"{value:.3g}".partition("e")
    if not exponent:
        return mantissa
    power = f"10^{{{int(exponent)}}}"
    return power if mantissa == "1" else rf"{mantissa} \times {power}"


def phase_diagram(rows, dim=None, ax=None, phi_j=None, phi_p=None, *, n=None, lambda_c=None,
                  coarse=False, legend="outside"):
    """Mechanical phase diagram in (φ0, ε) at one λ_c (Fig. 2b; Fig. S1 for 2D).

    Blue circles: ε_c, the onset of stretching-dominated stress propagation;
    red triangles: ε_j, jamming; both mean ± 1 sample sd over seeds. Dashed:
    the jamming prediction ε_j = φ0/φ_j − 1; dotted: the contact-percolation
    strain ε_p = φ0/φ_p − 1, which the paper compares with ε_c at λ_c = 1 (drawn
    there, or where ``phi_p`` is given: ε_p does not depend on λ_c while ε_c
    does). Regions between the measured mean curves are
    shaded: floppy (white, 0 … ε_c), stretching-dominated (light blue,
    ε_c … ε_j) and jammed (gray, beyond ε_j).

    Parameters
    ----------
    rows : iterable of mapping
        Result rows (module docstring).
    dim : {2, 3}, optional
        Dimension to plot; needed when the rows hold both.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new figure if None.
    phi_j, phi_p : float, optional
        Jamming and contact-percolation fractions of the prediction lines;
        default :data:`PHI_J` [dim], and :data:`PHI_P` [dim] at λ_c = 1 (no ε_p
        line at other λ_c unless ``phi_p`` is given).
    n : int, optional
        Number of particles; needed when the rows hold several.
    lambda_c : float, optional
        Slack extension; default the single one in the rows, or 1 among several.
    coarse : bool
        Plot ``eps_c_coarse`` / ``eps_j_coarse`` instead of the refined values.
    legend : {'outside', 'inside'} or None
        Legend right of the axes, inside them, or none.

    Returns
    -------
    matplotlib.axes.Axes
    """
    rows = _check_rows(rows)
    rows, dim = _dim(rows, dim)
    rows, n = _select(rows, "n", n)
    rows, lambda_c = _select(rows, "lambda_c", lambda_c, prefer=1.0)
    phi_j = PHI_J[dim] if phi_j is None else float(phi_j)
    if phi_p is not None:
        phi_p = float(phi_p)
    elif lambda_c == 1.0:
        phi_p = PHI_P[dim]
    suffix = "_coarse" if coarse else ""
    ax = _new_ax(ax, figsize=(7.0, 4.2))

    x, c_mean, c_sd, _, _ = group_stats(rows, "phi0", "eps_c" + suffix)
    _, j_mean, j_sd, _, _ = group_stats(rows, "phi0", "eps_j" + suffix)

    def pred_j(phi):
        return phi / phi_j - 1.0

    def pred_p(phi):
        return phi / phi_p - 1.0

    xlim = _limits(ax, x, [c_mean - np.nan_to_num(c_sd), j_mean - np.nan_to_num(j_sd)],
                   [pred_j])
    regions = _shade_regimes(ax, x, c_mean, j_mean, bottom=-1.0)
    xs = np.linspace(*xlim, 200)
    ax.plot(xs, pred_j(xs), "k--", lw=1.2, zorder=2,
            label=rf"$\varepsilon_j = \phi_0/\phi_j - 1$, $\phi_j = {phi_j:g}$", gid="pred_j")
    # ε_p > 0 (φ0 above φ_p: percolated before any compression) lies above the axes:
    # drawn, and named in the legend, only where it is a compression.
    below = pred_p(xs) <= 0 if phi_p is not None else np.zeros(len(xs), bool)
    if below.any():
        ax.plot(xs[below], pred_p(xs[below]), "k:", lw=1.2, zorder=2,
                label=rf"$\varepsilon_p = \phi_0/\phi_p - 1$, $\phi_p = {phi_p:g}$",
                gid="pred_p")
    _errorbar(ax, x, c_mean, c_sd, r"$\varepsilon_c$", _EPS_C_STYLE)
    _errorbar(ax, x, j_mean, j_sd, r"$\varepsilon_j$", _EPS_J_STYLE)
    ax.set_xlim(*xlim)  # the prediction lines must not widen the view
    ax.set_xlabel(r"initial volume fraction $\phi_0$" if dim == 3
                  else r"initial area fraction $\phi_0$")
    ax.set_ylabel(_EPS_LABEL)
    ax.set_title(rf"{dim}D rope model, $N = {n:g}$, $\lambda_c = {lambda_c:g}$")
    _legend(ax, regions, legend)
    return ax


def lambda_diagram(rows, dim=None, phi0=None, ax=None, *, n=None, phi_j=None, coarse=False,
                   legend="outside"):
    """Mechanical phase diagram in (λ_c, ε) at one φ0 (Fig. 2c; Fig. S1 for 2D).

    ε_c and ε_j (mean ± 1 sd over seeds) against the slack extension λ_c, the
    jamming prediction ε_j = φ0/φ_j − 1 (dashed, independent of λ_c) and the
    same regime shading as :func:`phase_diagram`.

    Parameters
    ----------
    rows : iterable of mapping
        Result rows (module docstring).
    dim : {2, 3}, optional
        Dimension; needed when the rows hold both.
    phi0 : float, optional
        Initial volume fraction; default the single one in the rows, or 0.5
        (the paper's) among several.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new figure if None.
    n : int, optional
        Number of particles; needed when the rows hold several.
    phi_j : float, optional
        Jamming fraction of the prediction line; default :data:`PHI_J` [dim].
    coarse : bool
        Plot the coarse-step estimates instead of the refined values.
    legend : {'outside', 'inside'} or None
        Legend right of the axes, inside them, or none.

    Returns
    -------
    matplotlib.axes.Axes
    """
    rows = _check_rows(rows)
    rows, dim = _dim(rows, dim)
    rows, n = _select(rows, "n", n)
    rows, phi0 = _select(rows, "phi0", phi0, prefer=0.5)
    phi_j = PHI_J[dim] if phi_j is None else float(phi_j)
    suffix = "_coarse" if coarse else ""
    ax = _new_ax(ax, figsize=(7.0, 4.2))

    x, c_mean, c_sd, _, _ = group_stats(rows, "lambda_c", "eps_c" + suffix)
    _, j_mean, j_sd, _, _ = group_stats(rows, "lambda_c", "eps_j" + suffix)
    eps_j_pred = phi0 / phi_j - 1.0
    xlim = _limits(ax, x, [c_mean - np.nan_to_num(c_sd), j_mean - np.nan_to_num(j_sd)],
                   [lambda lam: np.full_like(lam, eps_j_pred)])
    regions = _shade_regimes(ax, x, c_mean, j_mean, bottom=-1.0)
    ax.axhline(eps_j_pred, color="k", ls="--", lw=1.2, zorder=2, gid="pred_j",
               label=rf"$\varepsilon_j = \phi_0/\phi_j - 1$, $\phi_j = {phi_j:g}$")
    _errorbar(ax, x, c_mean, c_sd, r"$\varepsilon_c$", _EPS_C_STYLE)
    _errorbar(ax, x, j_mean, j_sd, r"$\varepsilon_j$", _EPS_J_STYLE)
    ax.set_xlim(*xlim)
    ax.set_xlabel(r"slack extension $\lambda_c$")
    ax.set_ylabel(_EPS_LABEL)
    ax.set_title(rf"{dim}D rope model, $N = {n:g}$, $\phi_0 = {phi0:g}$")
    _legend(ax, regions, legend)
    return ax


def eps_c_family(rows, dim=None, ax=None, *, n=None, cmap="viridis", coarse=False):
    """ε_c against λ_c, one curve per φ0 (Fig. S3), mean ± 1 sd over seeds.

    Parameters
    ----------
    rows : iterable of mapping
        Result rows (module docstring).
    dim : {2, 3}, optional
        Dimension; needed when the rows hold both.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new figure if None.
    n : int, optional
        Number of particles; needed when the rows hold several.
    cmap : str or matplotlib.colors.Colormap
        Colours the curves by φ0.
    coarse : bool
        Plot ``eps_c_coarse`` instead of ``eps_c``.

    Returns
    -------
    matplotlib.axes.Axes
        One error-bar container per φ0 with a measured ε_c in ``ax.containers``,
        labelled by φ0.
    """
    rows = _check_rows(rows)
    rows, dim = _dim(rows, dim)
    rows, n = _select(rows, "n", n)
    value = "eps_c_coarse" if coarse else "eps_c"
    ax = _new_ax(ax)
    phis = sorted({_key(_get(r, "phi0")) for r in rows if _present(_get(r, "phi0"))})
    cmap = plt.get_cmap(cmap)
    norm = Normalize(min(phis), max(phis)) if len(phis) > 1 else None
    for phi in phis:
        sub = [r for r in rows if _present(_get(r, "phi0")) and _key(_get(r, "phi0")) == phi]
        x, mean, sd, _, _ = group_stats(sub, "lambda_c", value)
        if not np.isfinite(mean).any():
            continue  # no sample at this φ0 reached ε_c: nothing to draw
        color = cmap(0.1 + 0.8 * norm(phi)) if norm is not None else cmap(0.5)
        _errorbar(ax, x, mean, sd, rf"$\phi_0 = {phi:g}$",
                  dict(color=color, marker="o", linestyle="-", capsize=3, markersize=4))
    ax.set_xlabel(r"slack extension $\lambda_c$")
    ax.set_ylabel(r"critical strain $\varepsilon_c$ (compression $<0$)")
    ax.set_title(rf"{dim}D rope model, $N = {n:g}$: $\varepsilon_c(\lambda_c)$")
    ax.legend(fontsize="small", loc="best")
    return ax


# -- per-step curves ----------------------------------------------------------------

_QUANTITY_LABELS = {
    "energy_density": r"$\mathcal{H}/V$",
    "rope_fraction": r"$\mathcal{H}_\mathrm{rope}/\mathcal{H}$",
    "repulsion_fraction": r"$\mathcal{H}_\mathrm{rep}/\mathcal{H}$",
    "n_taut": "taut ropes",
    "n_contacts": "contacts",
    "max_stretch": r"$\max\,\ell/\ell_0$",
}


def compression_curves(rows, ax=None, quantity="energy_density", *, threshold=1e-11,
                       cmap="viridis", legend=None):
    """A per-step quantity against ε for each row, with ε_c and ε_j marked.

    A diagnostic of the critical-strain detection: ``energy_density`` (H/V) is
    drawn on a log axis with the detection threshold as a horizontal line
    (steps with H/V ≤ 0 are left out of a log plot); ε_c is marked by a circle
    and ε_j by a triangle on each curve.

    Parameters
    ----------
    rows : iterable of mapping
        Result rows with ``data['eps']`` and ``data[quantity]``.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new figure if None.
    quantity : str
        Key of ``data``: ``'energy_density'``, ``'rope_fraction'``,
        ``'repulsion_fraction'``, ``'n_taut'``, ``'n_contacts'``, ``'max_stretch'``.
    threshold : float or None
        H/V threshold line for ``energy_density`` (the paper's 1e-11); None for none.
    cmap : str or matplotlib.colors.Colormap
        Colours the rows by φ0 (by λ_c when φ0 is one value).
    legend : bool, optional
        Draw a legend; default when there are at most 10 rows.

    Returns
    -------
    matplotlib.axes.Axes
        One line per row (gid ``'curve'``) plus the markers and threshold.
    """
    rows = _check_rows(rows)
    curves = []
    for i, row in enumerate(rows):
        data = _get(row, "data")
        if data is None or "eps" not in data or quantity not in data:
            raise ValueError(f"quantity={quantity!r}: row {i} has no data['eps'] and "
                             f"data[{quantity!r}]")
        eps = np.asarray(data["eps"], float)
        y = np.asarray(data[quantity], float)
        if eps.shape != y.shape or eps.ndim != 1:
            raise ValueError(f"rows: row {i} has data['eps'] {eps.shape} and "
                             f"data[{quantity!r}] {y.shape}, not two equal 1D arrays")
        curves.append((eps, y))
    ax = _new_ax(ax)
    by = "phi0"
    if len({_key(_get(r, "phi0")) for r in rows if _present(_get(r, "phi0"))}) <= 1:
        by = "lambda_c"
    values = [float(_get(r, by)) if _present(_get(r, by)) else np.nan for r in rows]
    finite = [v for v in values if np.isfinite(v)]
    cmap = plt.get_cmap(cmap)
    norm = Normalize(min(finite), max(finite)) if len(set(finite)) > 1 else None
    log = quantity == "energy_density"
    for i, (row, (eps, y)) in enumerate(zip(rows, curves)):
        if log:
            y = np.where(y > 0, y, np.nan)
        if norm is not None and np.isfinite(values[i]):
            color = cmap(0.1 + 0.8 * norm(values[i]))
        else:
            color = f"C{i % 10}"
        parts = [f"${symbol} = {_fmt(float(_get(row, k)))}$"
                 for k, symbol in (("phi0", r"\phi_0"), ("lambda_c", r"\lambda_c"))
                 if _present(_get(row, k))]
        if _present(_get(row, "seed")):
            parts.append(f"seed {int(_get(row, 'seed'))}")
        ax.plot(eps, y, "-", color=color, lw=1.0, label=", ".join(parts), gid="curve")
        for name, marker in (("eps_c", "o"), ("eps_j", "^")):
            e = _get(row, name)
            if _present(e) and len(eps):
                k = int(np.argmin(np.abs(eps - float(e))))
                ax.plot([eps[k]], [y[k]], marker, color=color, mec="k", mew=0.6, ms=6,
                        gid=name)
    if log:
        ax.set_yscale("log")
        if threshold is not None:
            ax.axhline(threshold, color="0.4", ls=":", lw=1.0, gid="threshold",
                       label=rf"threshold $\mathcal{{H}}/V = {_latex_number(threshold)}$")
    ax.set_xlabel(_EPS_LABEL)
    ax.set_ylabel(_QUANTITY_LABELS.get(quantity, quantity))
    ax.invert_xaxis()  # compression increases to the right: the run's order of steps
    if legend is None:
        legend = len(rows) <= 10
    if legend:
        ax.legend(fontsize="x-small", loc="best")
    return ax


# -- snapshots ----------------------------------------------------------------------

#: Blues without its near-white end, so that the least stretched taut rope shows.
_TAUT_CMAP = ListedColormap(plt.get_cmap("Blues")(np.linspace(0.4, 1.0, 256)), name="taut")


def _as_array(value, name, dtype, shapes):
    arr = np.asarray(value, dtype=dtype)
    if not any(arr.ndim == len(s) and all(a == b for a, b in zip(arr.shape, s) if b is not None)
               for s in shapes):
        raise ValueError(f"{name}: expected shape {' or '.join(map(str, shapes))}, "
                         f"got {arr.shape}")
    if dtype is float and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return arr


def snapshot(positions, cell, radii, ropes, shifts, rest_lengths, lambda_c, dim, ax=None,
             axis=0, *, show_slack=True, taut_tol=0.0, stretch_max=None, particle_alpha=0.45,
             max_linewidth=2.5, outline=True):
    """Particles and ropes of one configuration (Fig. 2a).

    Particles are discs of their radii; in 3D they are projected orthographically
    onto the plane spanned by ``axis`` (horizontal) and the compression axis z
    (vertical), drawn semi-transparent and depth-sorted (far first, shaded
    lighter). Each rope (i, j, shift) is the segment from x_i to x_i + d,
    d = x_j − x_i + shift @ cell, unwrapped: a rope across the boundary is drawn
    where its image lies. Taut ropes (ℓ > λ_c ℓ0) are blue, their colour and
    width growing with the stretch s = ℓ/(λ_c ℓ0) − 1; slack ropes are thin and
    light gray. The cell outline (its projection in 3D) is drawn in black.

    Parameters
    ----------
    positions : (N, dim) or (N, 3) float
        Particle centres, unwrapped.
    cell : (dim, dim) or (3, 3) float
        Lattice vectors as rows.
    radii : (N,) float
        Particle radii.
    ropes : (M, 2) int
        Rope end indices (i, j).
    shifts : (M, dim) or (M, 3) int, or None
        Lattice shift of each rope (zeros if None).
    rest_lengths : (M,) float
        Rest lengths ℓ0.
    lambda_c : float
        Slack extension: a rope is taut when ℓ > λ_c ℓ0.
    dim : {2, 3}
        Dimension of the system.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new figure if None.
    axis : {0, 1}
        3D only: Cartesian axis drawn horizontally (0 = x, 1 = y); the vertical
        axis is z, the remaining one is the depth. Ignored in 2D (x–y plane).
    show_slack : bool
        Draw the slack ropes (thin, light gray); hide them if False.
    taut_tol : float
        A rope is drawn taut when s > ``taut_tol``.
    stretch_max : float, optional
        Stretch of the darkest, widest rope (larger ones saturate); default the
        largest s. Pass one value to compare snapshots.
    particle_alpha : float
        Opacity of the particle discs.
    max_linewidth : float
        Line width of the most stretched rope (points); the least taut one gets 0.6.
    outline : bool
        Draw the cell outline.

    Returns
    -------
    matplotlib.axes.Axes
        The taut ropes are the :class:`~matplotlib.collections.LineCollection`
        with gid ``'taut_ropes'`` (``get_array()`` holds their stretches s), the
        slack ones gid ``'slack_ropes'``, the discs gid ``'particles'``.
    """
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    if dim == 3 and axis not in (0, 1):
        raise ValueError(f"axis must be 0 (x) or 1 (y) for a 3D projection, got {axis!r}")
    x = _as_array(positions, "positions", float, [(None, dim), (None, 3)])[:, :dim]
    h = _as_array(cell, "cell", float, [(dim, dim), (3, 3)])[:dim, :dim]
    n = len(x)
    r = _as_array(radii, "radii", float, [(n,)])
    ropes = _as_array(ropes, "ropes", np.int64, [(None, 2)]).reshape(-1, 2)
    m = len(ropes)
    if m and (ropes.min() < 0 or ropes.max() >= n):
        raise ValueError(f"ropes: indices must lie in [0, {n}), got [{ropes.min()}, {ropes.max()}]")
    if shifts is None:
        shifts = np.zeros((m, dim), dtype=np.int64)
    shifts = _as_array(shifts, "shifts", np.int64, [(m, dim), (m, 3)])[:, :dim]
    l0 = _as_array(rest_lengths, "rest_lengths", float, [(m,)])
    if not np.isfinite(lambda_c) or lambda_c <= 0:
        raise ValueError(f"lambda_c must be positive and finite, got {lambda_c!r}")
    if not taut_tol >= 0:
        raise ValueError(f"taut_tol must be >= 0, got {taut_tol!r}")

    ax = _new_ax(ax, figsize=(5.0, 5.0))
    # Rope vectors and stretches in the full dimension, before projecting.
    d = x[ropes[:, 1]] - x[ropes[:, 0]] + shifts @ h
    stretch = np.linalg.norm(d, axis=1) / (lambda_c * l0) - 1.0
    taut = stretch > taut_tol

    if dim == 2:
        ph, pv, depth = 0, 1, None
        labels = ("$x$", "$y$")
    else:
        ph, pv = axis, 2
        # Right-handed view: the viewer sits along e_h × e_v; larger depth is nearer.
        normal = np.cross(np.eye(3)[ph], np.eye(3)[pv])
        depth = x @ normal
        labels = (("$x$", "$y$")[axis], "$z$")
    order = np.argsort(depth, kind="stable") if depth is not None else np.arange(n)
    centres = x[order][:, [ph, pv]]
    if depth is None:
        faces = np.where(r[order] > np.median(r), 0.55, 0.35)
    else:
        span = np.ptp(depth) or 1.0
        faces = 0.2 + 0.5 * (depth[order] - depth.min()) / span  # nearer is darker
    facecolors = plt.get_cmap("Greys")(faces)
    facecolors[:, 3] = particle_alpha
    discs = EllipseCollection(2 * r[order], 2 * r[order], np.zeros(n), units="xy",
                              offsets=centres, offset_transform=ax.transData,
                              facecolors=facecolors, edgecolors=(0.2, 0.2, 0.2, 0.6),
                              linewidths=0.3, zorder=1, gid="particles")
    ax.add_collection(discs)

    start = x[ropes[:, 0]][:, [ph, pv]]
    end = start + d[:, [ph, pv]]
    segments = np.stack([start, end], axis=1)  # (M, 2, 2)
    if show_slack and (~taut).any():
        ax.add_collection(LineCollection(segments[~taut], colors="0.75", linewidths=0.4,
                                         zorder=2, gid="slack_ropes"))
    if taut.any():
        s = stretch[taut]
        smax = s.max() if stretch_max is None else float(stretch_max)
        if not smax > 0:
            raise ValueError(f"stretch_max must be positive, got {stretch_max!r}")
        widths = 0.6 + (max_linewidth - 0.6) * np.minimum(s / smax, 1.0)
        taut_lines = LineCollection(segments[taut], cmap=_TAUT_CMAP,
                                    norm=Normalize(0.0, smax),
                                    linewidths=widths, zorder=3, gid="taut_ropes")
        taut_lines.set_array(s)
        ax.add_collection(taut_lines)

    points = [centres - r[order, None], centres + r[order, None], end]
    if outline:
        corners = np.array(np.meshgrid(*[[0, 1]] * dim, indexing="ij")).reshape(dim, -1).T
        edges = [(a, b) for a in range(len(corners)) for b in range(a + 1, len(corners))
                 if np.abs(corners[a] - corners[b]).sum() == 1]
        pos = corners @ h
        box = np.array([[pos[a][[ph, pv]], pos[b][[ph, pv]]] for a, b in edges])
        ax.add_collection(LineCollection(box, colors="k", linewidths=0.8, zorder=4,
                                         gid="cell"))
        points.append(box.reshape(-1, 2))
    allpts = np.concatenate([p.reshape(-1, 2) for p in points])
    lo, hi = allpts.min(axis=0), allpts.max(axis=0)
    pad = 0.02 * (hi - lo).max()
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    return ax


def snapshot_atoms(atoms, ax=None, axis=0, **kwargs):
    """:func:`snapshot` of an ``ase.Atoms`` whose calculator is a ``RopeCalculator``.

    Parameters
    ----------
    atoms : ase.Atoms
        Positions and cell; topology (``radii``, ``ropes``, ``shifts``,
        ``rest_lengths``, ``lambda_c``) read from ``atoms.calc``. The dimension
        is 3 for ``pbc = (T, T, T)``, 2 for ``(T, T, F)``.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new figure if None.
    axis : {0, 1}
        Horizontal axis of the 3D projection (see :func:`snapshot`).
    **kwargs
        Passed to :func:`snapshot`.

    Returns
    -------
    matplotlib.axes.Axes
    """
    calc = atoms.calc
    missing = [a for a in ("radii", "ropes", "shifts", "rest_lengths", "lambda_c")
               if not hasattr(calc, a)]
    if missing:
        raise ValueError(f"atoms: its calculator has no rope topology ({', '.join(missing)})")
    dim = 3 if atoms.pbc[2] else 2
    shifts = calc.rope_shifts(atoms) if hasattr(calc, "rope_shifts") else calc.shifts
    return snapshot(atoms.positions, atoms.cell.array, calc.radii, calc.ropes, shifts,
                    calc.rest_lengths, calc.lambda_c, dim, ax=ax, axis=axis, **kwargs)


# -- files --------------------------------------------------------------------------

def save_figure(fig_or_ax, path, dpi=200, *, close=False, source=None, keep=None):
    """Write a figure (given itself or one of its Axes) to ``path``.

    Parameters
    ----------
    fig_or_ax : matplotlib.figure.Figure or matplotlib.axes.Axes
        What to save; an Axes saves its whole figure.
    path : str or path-like
        Output file; its format follows the suffix. Parent folders are created.
    dpi : int
        Resolution of raster formats.
    close : bool
        Close the figure after writing it.
    source : str, optional
        What the figure is drawn from (``asestiff plot``: the database's file
        name), written into a PNG's ``Source`` text field (:func:`figure_source`).
    keep : list, optional
        With ``source``: an existing PNG at ``path`` drawn from another source
        is not replaced; ``(path, its source)`` is appended to ``keep`` and
        None returned. (Figures of two databases written into one folder share
        names: a λ_c sweep's λ_c = 1 rows make a phase diagram of Fig. 2b's
        name.) A file without a recorded source is replaced.

    Returns
    -------
    pathlib.Path or None
        The path written; None if it was kept.
    """
    fig = fig_or_ax.figure if isinstance(fig_or_ax, Axes) else fig_or_ax
    while hasattr(fig, "figure") and not isinstance(fig, Figure):  # a SubFigure's root
        fig = fig.figure
    if not isinstance(fig, Figure):
        raise TypeError(f"fig_or_ax: expected a Figure or Axes, got {type(fig_or_ax).__name__}")
    path = Path(path)
    png = path.suffix.lower() == ".png"
    if keep is not None and source is not None and png:
        old = figure_source(path)
        if old is not None and old != source:
            keep.append((path, old))
            if close:
                plt.close(fig)
            return None
    path.parent.mkdir(parents=True, exist_ok=True)
    metadata = {"Source": str(source)} if source is not None and png else None
    fig.savefig(path, dpi=dpi, bbox_inches="tight", metadata=metadata)
    if close:
        plt.close(fig)
    return path


def figure_source(path):
    """The ``Source`` recorded in a PNG by :func:`save_figure`; None if there is none
    (no file, not a PNG, or written without one)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as image:
            return image.text.get("Source") if hasattr(image, "text") else None
    except (OSError, UnidentifiedImageError):
        return None


def _values(rows, name):
    return sorted({_key(_get(r, name)) for r in rows if _present(_get(r, name))})


def paper_figures(rows, outdir, dpi=200, *, source=None, keep=None):
    """Write the rope-model figures the rows support, as PNG files.

    For each dimension and particle number N in the rows: the (φ0, ε) phase
    diagram of each λ_c that has several φ0, ``phase_diagram_{dim}d_n{N}.png``
    at λ_c = 1 (Fig. 2b, S1) and ``phase_diagram_{dim}d_n{N}_lambda{λ_c}.png``
    at any other (so that a sweep at λ_c ≠ 1 written into the same folder never
    replaces the λ_c = 1 figure); for each φ0 with several λ_c, the
    (λ_c, ε) diagram ``lambda_diagram_{dim}d_n{N}_phi{φ0}.png``; and, when
    several λ_c and several φ0 exist, the ε_c(λ_c) family
    ``eps_c_family_{dim}d_n{N}.png``.

    Parameters
    ----------
    rows : iterable of mapping
        Result rows (module docstring).
    outdir : str or path-like
        Folder to write into (created if needed).
    dpi : int
        Resolution of the PNG files.
    source, keep : optional
        As :func:`save_figure`: record what the figures are drawn from, and
        keep (do not replace) files drawn from another source.

    Returns
    -------
    list of pathlib.Path
        The files written, in the order above (kept ones left out).
    """
    rows = _check_rows(rows)
    outdir = Path(outdir)
    written = []

    def write(ax, name):
        path = save_figure(ax, outdir / name, dpi=dpi, close=True, source=source, keep=keep)
        if path is not None:
            written.append(path)

    for dim in _values(rows, "dim"):
        dim_rows, dim = _dim(rows, int(dim))
        for n in _values(dim_rows, "n"):
            sub, _ = _select(dim_rows, "n", n)
            tag = f"{dim}d_n{int(n)}"
            lambdas = _values(sub, "lambda_c")
            for lam in lambdas:
                # A phase diagram needs several φ0 (a λ_c sweep at one φ0 must not
                # overwrite the φ0 sweep's figure in the same folder).
                if len(_values(_select(sub, "lambda_c", lam)[0], "phi0")) > 1:
                    name = f"phase_diagram_{tag}" + ("" if lam == 1.0 else f"_lambda{lam:g}")
                    write(phase_diagram(sub, dim=dim, n=n, lambda_c=lam), name + ".png")
            phis = _values(sub, "phi0")
            for phi in phis:
                at_phi, _ = _select(sub, "phi0", phi)
                if len(_values(at_phi, "lambda_c")) > 1:
                    write(lambda_diagram(at_phi, dim=dim, phi0=phi, n=n),
                          f"lambda_diagram_{tag}_phi{phi:g}.png")
            if len(lambdas) > 1 and len(phis) > 1:
                write(eps_c_family(sub, dim=dim, n=n), f"eps_c_family_{tag}.png")
    return written


# -- fiber networks (Fig. 3) ----------------------------------------------------------

#: Bond colours of Fig. 3: compressed orange, stretched blue; a bond at exactly
#: zero tension (a network at rest) is gray.
_COMPRESSED_COLOR = "#f07f13"
_STRETCHED_COLOR = "#1b5fb4"
_RESTING_COLOR = "0.55"
_INCLUSION_FACE = "0.86"
_INCLUSION_EDGE = "0.25"
#: Views: (horizontal, vertical) Cartesian axes. The compression axis (z in 3D,
#: y in 2D) is vertical in every view, as in the paper's figures.
_NETWORK_VIEWS = {2: {"xy": (0, 1)}, 3: {"xz": (0, 2), "yz": (1, 2)}}


def _network_view(dim, view):
    if view is None:
        view = "xy" if dim == 2 else "xz"
    if view not in _NETWORK_VIEWS[dim]:
        raise ValueError(f"view must be one of {sorted(_NETWORK_VIEWS[dim])} in {dim}D, "
                         f"got {view!r}")
    ph, pv = _NETWORK_VIEWS[dim][view]
    depth_axis = None if dim == 2 else 3 - ph - pv
    return view, ph, pv, depth_axis


def _projected_box(h, ph, pv, depth_axis):
    """In-plane lattice vectors (2, 2) of the projected cell and their lattice indices.

    In a projection the lattice vector along the depth axis must project to zero
    (true for the Lees-Edwards cells of :mod:`asestiff.cell`, sheared only in
    the plane of x and the compression axis), otherwise images along it would
    not coincide in the picture.
    """
    dim = len(h)
    plane = [k for k in range(dim) if k != depth_axis]
    if depth_axis is not None:
        off = np.abs(h[depth_axis][[ph, pv]]).max()
        if off > 1e-9 * np.abs(h).max():
            raise ValueError("cell: its lattice vector along the depth axis of this view has "
                             "an in-plane component; the projection is not periodic")
    return h[plane][:, [ph, pv]], plane


def network_segments(positions, cell, bonds, shifts, dim, view=None):
    """Projected bond segments that fill the periodic box (Fig. 3).

    Each bond (i, j, shift) is drawn from x_i, wrapped into the cell, to
    x_i + d with d = x_j − x_i + shift @ cell (the bond vector of
    :mod:`asestiff.cell`, so a bond across the boundary keeps its length and
    direction). Where the segment leaves the cell through one or two in-plane
    faces, it is also drawn translated back by the lattice vector(s) of those
    faces (every combination of them), so that, clipped to the cell, the picture
    shows each bond once everywhere in the box. There are no copies along the
    depth axis of a 3D view: they would project onto the original.

    Parameters
    ----------
    positions : (N, 3) float
        Atom positions, unwrapped.
    cell : (3, 3) float
        Lattice vectors as rows (an asestiff cell: 2D systems in the xy plane).
    bonds : (M, 2) int
        Bond end indices (i, j).
    shifts : (M, 3) int, or None
        Lattice shift of each bond (zeros if None).
    dim : {2, 3}
        Dimension of the system.
    view : {'xy'} in 2D, {'xz', 'yz'} in 3D, optional
        Plane of the picture, horizontal axis first; default 'xy' (2D), 'xz' (3D).

    Returns
    -------
    segments : (S, 2, 2) float
        End points of the S ≥ M drawn segments, in the view's plane.
    bond_s : (S,) int
        The bond each segment draws (the first M are the bonds, in order).
    depth_s : (S,) float
        3D: nearness of the segment's midpoint to the viewer in [0, 1) (its
        fractional coordinate along the depth lattice vector, 1 nearest;
        the viewer sits on the side of e_h × e_v). 2D: zeros.
    """
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    view, ph, pv, depth_axis = _network_view(dim, view)
    x = _as_array(positions, "positions", float, [(None, 3), (None, dim)])[:, :dim]
    h = _as_array(cell, "cell", float, [(3, 3), (dim, dim)])[:dim, :dim]
    n = len(x)
    bonds = _as_array(bonds, "bonds", np.int64, [(None, 2)]).reshape(-1, 2)
    m = len(bonds)
    if m and (bonds.min() < 0 or bonds.max() >= n):
        raise ValueError(f"bonds: indices must lie in [0, {n}), "
                         f"got [{bonds.min()}, {bonds.max()}]")
    if shifts is None:
        shifts = np.zeros((m, dim), dtype=np.int64)
    shifts = _as_array(shifts, "shifts", np.int64, [(m, 3), (m, dim)])[:, :dim]
    _, plane = _projected_box(h, ph, pv, depth_axis)
    h_inv = np.linalg.inv(h)
    x_wrapped = x - np.floor(x @ h_inv) @ h
    start = x_wrapped[bonds[:, 0]]
    end = start + x[bonds[:, 1]] - x[bonds[:, 0]] + shifts @ h
    # Lattice offset of the end point in the in-plane directions (the start is in the cell).
    out = np.zeros((m, dim), dtype=np.int64)
    out[:, plane] = np.floor(end @ h_inv)[:, plane]
    starts, ends, index = [start], [end], [np.arange(m)]
    for mask in ((1, 0), (0, 1), (1, 1)):
        sel = np.zeros(dim, dtype=np.int64)
        sel[plane] = mask
        keep = np.all((out != 0) | (sel == 0), axis=1)  # every selected direction crossed
        back = (out[keep] * sel) @ h
        starts.append(start[keep] - back)
        ends.append(end[keep] - back)
        index.append(np.nonzero(keep)[0])
    start, end, bond_s = np.concatenate(starts), np.concatenate(ends), np.concatenate(index)
    segments = np.stack([start[:, [ph, pv]], end[:, [ph, pv]]], axis=1)
    depth_s = _nearness((0.5 * (start + end)) @ h_inv, ph, pv, depth_axis)
    return segments, bond_s, depth_s


def _nearness(frac, ph, pv, depth_axis):
    """Nearness to the viewer in [0, 1) from fractional coordinates (K, dim); zeros in 2D.

    The viewer sits on the side of e_h × e_v (right-handed view), so nearness
    is the wrapped fractional coordinate along the depth lattice vector, or
    one minus it when e_h × e_v points against that axis.
    """
    if depth_axis is None:
        return np.zeros(len(frac))
    f = frac[:, depth_axis] % 1.0
    toward_viewer = np.cross(np.eye(3)[ph], np.eye(3)[pv])[depth_axis]  # ±1
    return f if toward_viewer > 0 else (1.0 - f) % 1.0


def _bond_widths(tension, thresholds, mean_force, linewidth):
    """|f|/⟨|f|⟩ per bond, the line widths (clipped ratio × base) and the faint mask."""
    lo, hi = (float(t) for t in thresholds)
    if not 0 < lo < hi or not np.isfinite(hi):
        raise ValueError(f"thresholds must be two finite numbers 0 < lo < hi, got {thresholds!r}")
    if not linewidth > 0:
        raise ValueError(f"linewidth must be > 0, got {linewidth!r}")
    magnitude = np.abs(tension)
    scale = magnitude.mean() if mean_force is None and len(magnitude) else mean_force
    if scale is None or not np.isfinite(scale) or scale < 0:
        raise ValueError(f"mean_force must be a finite number >= 0, got {mean_force!r}")
    ratio = magnitude / scale if scale > 0 else np.zeros_like(magnitude)
    return ratio, linewidth * np.clip(ratio, lo, hi), ratio < lo


def network_picture(atoms, ax=None, view=None, thresholds=(1, 8), *, tensions=None,
                    mean_force=None, linewidth=0.45, faint_alpha=0.35, depth_alpha=0.2,
                    depth_layers=16, slab=None, inclusion_alpha=1.0, clip=True, legend=True,
                    title=None, eps=None, path=None, dpi=200):
    """Fiber network with its inclusions, bonds coloured by their tension (Fig. 3).

    Compressed bonds (tension f < 0) are orange, stretched ones (f > 0) blue,
    bonds at exactly zero tension gray. A bond's line width is
    ``linewidth`` × clip(|f|/⟨|f|⟩, *thresholds*) (paper: thresholds [1, 8];
    ⟨|f|⟩ the mean over all bonds): bonds below the lower threshold are drawn
    at the base width and faint (alpha × ``faint_alpha``), those above the
    upper one are capped. Strong bonds are drawn on top. Inclusions are light
    gray disks of their radius with a dark edge. The outer box is the periodic
    (Lees-Edwards) cell: in a sheared or compressed cell the parallelogram of
    its lattice vectors. Bonds and inclusions are wrapped into it, with the
    copies that fill the box (:func:`network_segments`), and clipped to it.

    2D systems are drawn in the xy plane; 3D ones projected orthographically
    onto the x–z (or y–z) plane with the compression axis z vertical. In 3D
    bonds and inclusions are drawn in ``depth_layers`` slabs from back to
    front, so that an (opaque) inclusion hides what lies behind it; the depth
    is cued by opacity (the farthest bonds have alpha ``depth_alpha``, the
    nearest 1) and by the shade of the inclusions (farther is darker). A whole
    L = 15 cell at φ0 = 0.3 is dense; ``slab`` draws a section instead.

    Parameters
    ----------
    atoms : ase.Atoms
        A fiber network (e.g. :func:`asestiff.fiber_network`) with its
        :class:`~asestiff.FiberCalculator` attached: the topology (``bonds``,
        ``bond_shifts(atoms)`` or ``shifts``, ``inclusions``) and
        ``bond_tensions`` are read from it.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new figure if None.
    view : {'xy'} in 2D, {'xz', 'yz'} in 3D, optional
        Plane of the picture (horizontal axis first); default 'xy' in 2D,
        'xz' in 3D.
    thresholds : (2,) float
        Lower and upper clip of |f|/⟨|f|⟩ for the line widths.
    tensions : (M,) float, optional
        Bond tensions to colour by (> 0 stretched); default
        ``atoms.calc.bond_tensions(atoms)[1]``, μ (ℓ − ℓ0)/ℓ0.
    mean_force : float, optional
        The ⟨|f|⟩ to normalise by; default the mean over all bonds of this
        picture (also with ``slab``). Pass one value to compare pictures on one scale.
    linewidth : float
        Base line width in points (the width at |f|/⟨|f|⟩ ≤ lower threshold).
    faint_alpha : float
        Opacity factor of the bonds below the lower threshold.
    depth_alpha : float
        3D: opacity of the farthest bonds (the nearest have 1).
    depth_layers : int
        3D: number of depth slabs drawn back to front.
    slab : (2,) float, optional
        3D: draw only the section between these depths, given as fractions
        0 ≤ lo < hi ≤ 1 of the cell along the depth lattice vector (0 the far
        face, 1 the near one): the bonds whose midpoints lie in it and the
        parts of the inclusions that do (a sphere cut by a face of the section
        is drawn with the radius of its cut). Default: the whole cell.
    inclusion_alpha : float
        Opacity of the inclusion disks (1: a near inclusion hides the bonds
        behind it; lower lets them show through).
    clip : bool
        Clip bonds and inclusions to the box.
    legend : bool
        Draw the colour key (compressed / stretched).
    title : str, optional
        Axes title; default "ε = ``eps``" when ``eps`` is given.
    eps : float, optional
        Applied strain, for the default title.
    path : str or path-like, optional
        Also write the figure to this file (PNG, or any format matplotlib
        writes, by suffix; parent folders created) with :func:`save_figure`.
        A figure made here (``ax=None``) is then closed in pyplot, so that a
        script drawing many pictures does not accumulate open figures; the
        returned Axes and its figure stay usable (``ax.figure.savefig``).
    dpi : int
        Resolution of a raster ``path``.

    Returns
    -------
    matplotlib.axes.Axes
        The bonds are :class:`~matplotlib.collections.LineCollection` objects
        with gid ``'bonds'`` (one per depth slab; together one line per drawn
        segment), each with an attribute ``bond_index`` (S_k,) naming the bond
        of each of its lines; the inclusions are the
        :class:`~matplotlib.collections.EllipseCollection` objects with gid
        ``'inclusions'`` (one circle per inclusion drawn, in all slabs together) and
        gid ``'inclusion_images'`` (the periodic copies at the box edges); the
        box is the :class:`~matplotlib.patches.Polygon` with gid ``'cell'``.
    """
    calc = getattr(atoms, "calc", None)
    missing = [a for a in ("bonds", "shifts", "bond_tensions") if not hasattr(calc, a)]
    if missing:
        raise ValueError(f"atoms: its calculator has no fiber-network topology "
                         f"({', '.join(missing)}); attach a FiberCalculator")
    dim = system_dimension(atoms.cell.array, atoms.pbc)
    view, ph, pv, depth_axis = _network_view(dim, view)
    if int(depth_layers) < 1:
        raise ValueError(f"depth_layers must be >= 1, got {depth_layers!r}")
    layers = 1 if dim == 2 else int(depth_layers)
    for name, value in (("faint_alpha", faint_alpha), ("depth_alpha", depth_alpha),
                        ("inclusion_alpha", inclusion_alpha)):
        if not 0 <= value <= 1:
            raise ValueError(f"{name} must lie in [0, 1], got {value!r}")
    if slab is not None:
        if dim == 2:
            raise ValueError("slab: a 2D picture has no depth")
        lo_d, hi_d = (float(v) for v in slab)
        if not 0 <= lo_d < hi_d <= 1:
            raise ValueError(f"slab must be (lo, hi) with 0 <= lo < hi <= 1, got {slab!r}")
    else:
        lo_d, hi_d = 0.0, 1.0
    bonds = calc.bonds
    # The shifts for the images the positions hold now (a FiberCalculator follows
    # wrapped atoms by continuity); the stored ones otherwise.
    shifts = calc.bond_shifts(atoms) if hasattr(calc, "bond_shifts") else calc.shifts
    if tensions is None:
        tensions = calc.bond_tensions(atoms)[1]
    tensions = _as_array(tensions, "tensions", float, [(len(bonds),)])
    h = atoms.cell.array[:dim, :dim]
    x = atoms.positions[:, :dim]
    segments, bond_s, near_s = network_segments(atoms.positions, atoms.cell.array, bonds,
                                                shifts, dim, view)
    ratio, widths, faint = _bond_widths(tensions, thresholds, mean_force, linewidth)
    keep = (near_s >= lo_d) & (near_s < hi_d) if slab is not None else slice(None)
    segments, bond_s, near_s = segments[keep], bond_s[keep], near_s[keep]
    depth_s = (near_s - lo_d) / (hi_d - lo_d)  # 0 far … 1 near, within the section

    made_here = ax is None
    ax = _new_ax(ax, figsize=(5.0, 5.0))
    box_vectors, plane = _projected_box(h, ph, pv, depth_axis)
    corners = np.array([[0.0, 0.0], box_vectors[0], box_vectors[0] + box_vectors[1],
                        box_vectors[1]])
    box = Polygon(corners, closed=True, fill=False, edgecolor="k", linewidth=0.9,
                  zorder=4 * layers + 4, gid="cell")
    ax.add_patch(box)
    clip_patch = Polygon(corners, closed=True, transform=ax.transData) if clip else None

    rgba = np.empty((len(tensions), 4))
    rgba[:] = to_rgba(_RESTING_COLOR)
    rgba[tensions < 0] = to_rgba(_COMPRESSED_COLOR)
    rgba[tensions > 0] = to_rgba(_STRETCHED_COLOR)
    rgba[faint, 3] *= faint_alpha
    colors_s = rgba[bond_s]
    if dim == 3:
        colors_s[:, 3] *= depth_alpha + (1.0 - depth_alpha) * depth_s
    layer_s = np.minimum((depth_s * layers).astype(int), layers - 1)

    # Inclusions: centres wrapped into the cell, copies where a disk crosses a face.
    inc = getattr(calc, "inclusions", None) or {}
    centres = np.asarray(inc.get("centres", ()), dtype=np.int64).reshape(-1)
    radii = np.asarray(inc.get("radii", ()), dtype=float).reshape(-1)
    h_inv = np.linalg.inv(h)
    c_frac = x[centres] @ h_inv
    c_frac -= np.floor(c_frac)
    c_near = _nearness(c_frac, ph, pv, depth_axis)
    if slab is not None:
        # The drawn radius of each sphere's part inside the section (over its
        # periodic images along the depth), 0 where it misses the section.
        thickness = np.linalg.norm(h[depth_axis])
        drawn = np.zeros(len(centres))
        for k in (-1.0, 0.0, 1.0):
            c = c_near + k
            gap = np.maximum(np.maximum(lo_d - c, c - hi_d), 0.0) * thickness
            drawn = np.maximum(drawn, np.sqrt(np.maximum(radii ** 2 - gap ** 2, 0.0)))
        c_near = np.clip(c_near, lo_d, hi_d)
        shown = np.nonzero(drawn > 0)[0]
        centres, radii, c_frac, c_near = (centres[shown], drawn[shown], c_frac[shown],
                                          c_near[shown])
    c_depth = (c_near - lo_d) / (hi_d - lo_d)
    c_pos = (c_frac @ h)[:, [ph, pv]]
    area = abs(np.linalg.det(box_vectors))
    # Height of the projected box across each pair of faces, in units of its fraction.
    heights = area / np.linalg.norm(box_vectors[::-1], axis=1)
    c_plane = c_frac[:, plane]
    images, image_index = [np.zeros((0, 2))], [np.zeros(0, int)]
    for a in (-1, 0, 1):
        for b in (-1, 0, 1):
            if a == b == 0:
                continue
            f = c_plane + (a, b)
            reach = radii[:, None] / heights[None, :]
            hit = np.all((f > -reach) & (f < 1 + reach), axis=1)
            images.append(c_pos[hit] + a * box_vectors[0] + b * box_vectors[1])
            image_index.append(np.nonzero(hit)[0])
    images, image_index = np.concatenate(images), np.concatenate(image_index)
    c_layer = np.minimum((c_depth * layers).astype(int), layers - 1)
    # Farther inclusions are darker (3D); all light gray in 2D.
    shade = 0.86 - (0.18 * (1.0 - c_depth) if dim == 3 else 0.0)
    c_face = np.array([to_rgba(str(g), inclusion_alpha)
                       for g in np.broadcast_to(shade, len(centres))]).reshape(-1, 4)

    def disks(which, offsets, gid, zorder):
        if not len(which):
            return
        coll = EllipseCollection(2 * radii[which], 2 * radii[which], np.zeros(len(which)),
                                 units="xy", offsets=offsets, offset_transform=ax.transData,
                                 facecolors=c_face[which], edgecolors=_INCLUSION_EDGE,
                                 linewidths=0.7, zorder=zorder, gid=gid)
        if clip_patch is not None:
            coll.set_clip_path(clip_patch)
        ax.add_collection(coll)

    order = np.lexsort((ratio[bond_s], depth_s))  # back to front; at one depth strong last
    for k in range(layers):
        sel = order[layer_s[order] == k]
        if len(sel):
            lines = LineCollection(segments[sel], colors=colors_s[sel],
                                   linewidths=widths[bond_s[sel]], capstyle="round",
                                   zorder=4 * k + 2, gid="bonds")
            lines.bond_index = bond_s[sel]
            if clip_patch is not None:
                lines.set_clip_path(clip_patch)
            ax.add_collection(lines)
        mine = np.nonzero(c_layer == k)[0]
        mine = mine[np.argsort(c_depth[mine], kind="stable")]
        disks(mine, c_pos[mine], "inclusions", 4 * k + 3)
        copies = c_layer[image_index] == k
        disks(image_index[copies], images[copies], "inclusion_images", 4 * k + 3)

    lo = corners.min(axis=0)
    hi = corners.max(axis=0)
    if not clip and len(segments):
        lo = np.minimum(lo, segments.reshape(-1, 2).min(axis=0))
        hi = np.maximum(hi, segments.reshape(-1, 2).max(axis=0))
    pad = 0.02 * (hi - lo).max()
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_axis_off()
    if legend:
        handles, texts = _network_key(thresholds, linewidth, inclusions=len(centres) > 0)
        # two columns: the key fits the panel's width (a figure saved without
        # bbox_inches='tight', as a plain savefig does, cut a one-row key off)
        ax.legend(handles, texts, loc="upper center", bbox_to_anchor=(0.5, 0.0),
                  ncol=min(len(handles), 2), frameon=False, fontsize="small")
    if title is None and eps is not None:
        title = rf"$\varepsilon = {eps:g}$"
    if title is not None:
        ax.set_title(title)
    if path is not None:
        save_figure(ax, path, dpi=dpi, close=made_here)
    return ax


def network_snapshots(frames, labels, path, *, dpi=200, panel_size=4.0, **kwargs):
    """A row of :func:`network_picture` panels (e.g. ε = −0.01 and −0.35), saved to a file.

    Parameters
    ----------
    frames : sequence of ase.Atoms
        Configurations, each with its ``FiberCalculator`` attached (a copy
        ``frame = atoms.copy(); frame.calc = atoms.calc`` shares the topology).
    labels : sequence of (str or float)
        Panel titles, one per frame; a number is taken as the strain ε.
    path : str or path-like
        Output file (PNG or any format matplotlib writes); parent folders created.
    dpi : int
        Resolution of raster formats.
    panel_size : float
        Width of one panel in inches.
    **kwargs
        Passed to :func:`network_picture` (``view``, ``thresholds``, ...).
        The colour key is drawn once, under the row.

    Returns
    -------
    pathlib.Path
        The file written.
    """
    frames, labels = list(frames), list(labels)
    if not frames:
        raise ValueError("frames: no frames to draw")
    if len(labels) != len(frames):
        raise ValueError(f"labels: need one per frame ({len(frames)}), got {len(labels)}")
    if "ax" in kwargs:
        raise ValueError("ax: network_snapshots makes its own figure")
    legend = kwargs.pop("legend", True)
    fig, axes = plt.subplots(1, len(frames), figsize=(panel_size * len(frames), panel_size * 1.15),
                             squeeze=False)
    try:
        for frame, label, ax in zip(frames, labels, axes[0]):
            if isinstance(label, str):
                network_picture(frame, ax=ax, title=label, legend=False, **kwargs)
            else:
                network_picture(frame, ax=ax, eps=float(label), legend=False, **kwargs)
    except Exception:
        plt.close(fig)
        raise
    if legend:
        handles, texts = _network_key(kwargs.get("thresholds", (1, 8)),
                                      kwargs.get("linewidth", 0.45))
        fig.legend(handles, texts, loc="lower center", ncol=len(handles), frameon=False,
                   fontsize="small")
    fig.tight_layout(rect=(0, 0.06 if legend else 0, 1, 1))
    return save_figure(fig, path, dpi=dpi, close=True)


def _network_key(thresholds, linewidth, inclusions=True):
    """Legend handles and texts of :func:`network_picture`: the colours and the width rule."""
    lo, hi = thresholds
    handles = [Line2D([], [], color=_COMPRESSED_COLOR, linewidth=3 * linewidth),
               Line2D([], [], color=_STRETCHED_COLOR, linewidth=3 * linewidth)]
    texts = ["compressed", "stretched"]
    if inclusions:
        handles.append(Patch(facecolor=_INCLUSION_FACE, edgecolor=_INCLUSION_EDGE))
        texts.append("inclusion")
    handles.append(Line2D([], [], color="none"))
    texts.append(rf"width $\propto |f|/\langle|f|\rangle$ in [{lo:g}, {hi:g}]")
    return handles, texts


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
#: On a log axis the lower edge of a ±1 sd band is clipped at mean / this.
_BAND_CLIP = 100.0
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


def _seed_mean(pieces):
    """Mean, sample sd and count over curves on a shared strain grid.

    ``pieces`` is a list of (eps, y) pairs; each ε is matched at
    :data:`_EPS_DECIMALS` decimals, NaN values count as missing. Returns
    ``(eps, mean, sd, n)`` on the union of the grids; sd is NaN where n < 2.
    """
    grid = sorted({round(float(e), _EPS_DECIMALS) for eps, _ in pieces for e in eps})
    where = {e: k for k, e in enumerate(grid)}
    table = np.full((len(pieces), len(grid)), np.nan)
    for i, (eps, y) in enumerate(pieces):
        for e, v in zip(eps, y):
            table[i, where[round(float(e), _EPS_DECIMALS)]] = v
    n = np.isfinite(table).sum(axis=0)
    mean = np.full(len(grid), np.nan)
    sd = np.full(len(grid), np.nan)
    some = n > 0
    mean[some] = np.nanmean(table[:, some], axis=0)
    two = n > 1
    sd[two] = np.nanstd(table[:, two], axis=0, ddof=1)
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
                legend=True, band=True):
    """:func:`rheology_curve_plot` with the figure-building options.

    ``colors`` maps label tokens to colours (so that an inset or a second panel
    matches the first), ``side`` keeps ``'compression'`` (ε ≤ 0) or
    ``'extension'`` (ε ≥ 0) only, ``style`` overrides the line style,
    ``legend=False`` draws none and ``band=False`` no ±1 sd bands.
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
    hidden, drawn = 0, 0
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
        eps, mean, sd, n = _seed_mean(pieces)
        ok = np.isfinite(mean)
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
            lo, hi = mean - sd, mean + sd
            if log:
                lo = np.maximum(lo, mean / _BAND_CLIP)
            ax.fill_between(xv, lo, hi, where=shade, color=color, alpha=0.2, linewidth=0,
                            gid="band")
        drawn += 1
    if not drawn:
        raise ValueError(f"quantity={quantity!r}: no finite value to plot in these curves"
                         + (" (log axis: none > 0)" if log else ""))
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
    ``attached``) are drawn as their mean at each strain, with a shaded ±1
    sample sd band where at least two seeds were measured at that strain; a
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


def _method_text(curves):
    """How G was measured, from the protocol of the curves (its first method)."""
    from .analysis import protocol_of
    from .protocols.rheology import Rheology

    defaults = inspect.signature(Rheology).parameters
    seen = set()
    for c in curves:
        protocol = protocol_of(c)
        method = protocol.get("method", defaults["method"].default)
        method = method if isinstance(method, str) else method[0]
        # A column chosen by rheology_figures(modulus=...) overrides the first method.
        method = {"G_fd": "finite-difference", "G_hessian": "hessian"}.get(
            c.get("modulus"), method)
        dgamma = float(protocol.get("dgamma", defaults["dgamma"].default))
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
                                      for c in members])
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
                     modulus="G", merge=None, source=None, keep=None):
    r"""Write the composite's rheology figures (Fig. 4; Figs. S6-S8, S12) as PNG files.

    The rows are joined into curves by :func:`asestiff.analysis.rheology_curves`
    (rows of other models are ignored). The curves are grouped by (dim, L, z,
    κ, attached); the standard figures show the group with the most curves:

    - ``{prefix}fig4a_G.png``: G against ε (log), compression and extension,
      one line per φ0 (mean ± 1 sd over samples), with a tick on the ε axis at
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
    - ``{prefix}series_{name}.png`` for each name of z, kappa, attached that takes
      several values among curves otherwise equal (Figs. S6, S7, S12): G
      against ε coloured by it, one panel per set of fixed parameters.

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
    from .analysis import BRANCH_KEYS, rheology_curves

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
        # Fig. 4a
        fig, ax = figure()
        figs.append(fig)
        _curve_plot(main, ax, "G", colors=colors)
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
            ax.set_title(_rheology_title(main, _eps_c_ext_text(eps_c_ext)
                                         + rf"; $\varepsilon_c(\phi_0)$ = {listed}"),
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

        # κ, z and attached series (Figs. S6, S7, S12)
        for name in ("z", "kappa", "attached"):
            sets = _series(curves, name)
            if not sets:
                continue
            n = len(sets)
            ncols = min(n, 3)
            nrows = -(-n // ncols)
            fig, axes = plt.subplots(nrows, ncols, figsize=(5.6 * ncols, 4.4 * nrows),
                                     squeeze=False)
            figs.append(fig)
            for ax, (fixed, members) in zip(axes.flat, sets.items()):
                _curve_plot(members, ax, "G", label=name)
                ax.set_title(", ".join(_param_text(k, v) for k, v in fixed), fontsize="medium")
            for ax in list(axes.flat)[n:]:
                ax.set_visible(False)
            symbol = ("attached or detached inclusions" if name == "attached"
                      else f"${_SYMBOLS[name]}$")
            first = next(iter(sets.values()))
            fig.suptitle(f"$G(\\varepsilon)$ against {symbol}; {_method_text(first)}")
            fig.tight_layout()
            write(fig, f"series_{name}.png")
    finally:
        for fig in figs:
            plt.close(fig)
    return written
