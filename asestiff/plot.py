"""Figures: rope-model phase diagrams, compression curves, snapshots; fiber networks (Fig. 3).

Every plotting function takes ``ax=None`` (a new figure is made when it is
None) and returns the :class:`matplotlib.axes.Axes` it drew on; nothing here
calls ``plt.show()``. Conventions (strain sign, cells, rope vectors) are those
of :mod:`asestiff.cell`: ε < 0 is compression, and every strain axis below is
drawn with ε = 0 at the top and compression increasing downwards.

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

Means and error bars are over the samples that reached a strain; the count
that did not is reported by :func:`group_stats` (a mean over the samples that
got there is biased towards small |ε| when some did not).
"""

from collections import defaultdict
from pathlib import Path

import numpy as np
from matplotlib import pyplot as plt
from matplotlib.axes import Axes
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.colors import ListedColormap, Normalize, to_rgba
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon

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
    "save_figure",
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
    prediction ε_p = φ0/φ_p − 1. Regions between the measured mean curves are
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
        default :data:`PHI_J` [dim], :data:`PHI_P` [dim].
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
    phi_p = PHI_P[dim] if phi_p is None else float(phi_p)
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
    ax.plot(xs, pred_p(xs), "k:", lw=1.2, zorder=2,
            label=rf"$\varepsilon_p = \phi_0/\phi_p - 1$, $\phi_p = {phi_p:g}$", gid="pred_p")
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

def save_figure(fig_or_ax, path, dpi=200, *, close=False):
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

    Returns
    -------
    pathlib.Path
        The path written.
    """
    fig = fig_or_ax.figure if isinstance(fig_or_ax, Axes) else fig_or_ax
    while hasattr(fig, "figure") and not isinstance(fig, Figure):  # a SubFigure's root
        fig = fig.figure
    if not isinstance(fig, Figure):
        raise TypeError(f"fig_or_ax: expected a Figure or Axes, got {type(fig_or_ax).__name__}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    if close:
        plt.close(fig)
    return path


def _values(rows, name):
    return sorted({_key(_get(r, name)) for r in rows if _present(_get(r, name))})


def paper_figures(rows, outdir, dpi=200):
    """Write the rope-model figures the rows support, as PNG files.

    For each dimension and particle number N in the rows: the (φ0, ε) phase
    diagram at λ_c = 1 (or the single λ_c there is, else the smallest), when
    that λ_c has several φ0, ``phase_diagram_{dim}d_n{N}.png``; for each φ0 with several λ_c, the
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

    Returns
    -------
    list of pathlib.Path
        The files written, in the order above.
    """
    rows = _check_rows(rows)
    outdir = Path(outdir)
    written = []

    def write(ax, name):
        written.append(save_figure(ax, outdir / name, dpi=dpi, close=True))

    for dim in _values(rows, "dim"):
        dim_rows, dim = _dim(rows, int(dim))
        for n in _values(dim_rows, "n"):
            sub, _ = _select(dim_rows, "n", n)
            tag = f"{dim}d_n{int(n)}"
            lambdas = _values(sub, "lambda_c")
            lam = 1.0 if 1.0 in lambdas else lambdas[0]
            # A phase diagram needs several φ0 (a λ_c sweep at one φ0 must not
            # overwrite the φ0 sweep's figure in the same folder).
            if len(_values(_select(sub, "lambda_c", lam)[0], "phi0")) > 1:
                write(phase_diagram(sub, dim=dim, n=n, lambda_c=lam), f"phase_diagram_{tag}.png")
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
                    title=None, eps=None):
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
        ax.legend(handles, texts, loc="upper center", bbox_to_anchor=(0.5, 0.0),
                  ncol=len(handles), frameon=False, fontsize="small")
    if title is None and eps is not None:
        title = rf"$\varepsilon = {eps:g}$"
    if title is not None:
        ax.set_title(title)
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
