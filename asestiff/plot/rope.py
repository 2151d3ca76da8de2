"""Rope-model figures: the mechanical phase diagrams in (φ0, ε) and (λ_c, ε)
(Fig. 2b, c; Fig. S1 in 2D), ε_c(λ_c) per φ0 (Fig. S3), per-step compression curves,
snapshots of particles and ropes (Fig. 2a), and :func:`paper_figures`, which writes the
diagrams a set of rows supports. Input rows: the docstring of :mod:`asestiff.plot`."""

from collections import defaultdict
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib import pyplot as plt
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.colors import ListedColormap, Normalize
from matplotlib.patches import Patch

from ..calculators.rope import ENERGY_THRESHOLD
from ..export import frame_state
from .common import (PHI_J, PHI_P, _EPS_LABEL, _as_array, _check_rows, _dim, _fmt, _get, _key,
                     _latex_number, _new_ax, _present, _select, _values, save_figure)

__all__ = ["compression_curves", "compression_plot", "eps_c_family", "group_stats",
           "lambda_diagram", "paper_figures", "phase_diagram", "snapshot", "snapshot_atoms"]


#: Styling shared by the diagrams (Fig. 2b, c of the paper).
_EPS_C_STYLE = dict(color="tab:blue", marker="o", linestyle="none", capsize=3, markersize=5)
_EPS_J_STYLE = dict(color="tab:red", marker="^", linestyle="none", capsize=3, markersize=6)
_FLOPPY_COLOR = "white"
_STRETCH_COLOR = "#cfe3f6"
_JAMMED_COLOR = "0.82"


# -- statistics over seeds --------------------------------------------------------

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


def compression_curves(rows, ax=None, quantity="energy_density", *, threshold=ENERGY_THRESHOLD,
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


def compression_plot(compression, ax=None, quantity="energy_density"):
    """:func:`compression_curves` of one :class:`~asestiff.UniaxialCompression` after
    ``run()`` (its :meth:`~asestiff.UniaxialCompression.row`): the per-step ``quantity``
    against ε with ε_c and ε_j marked, H/V with the protocol's ``energy_threshold``.

    Returns
    -------
    matplotlib.axes.Axes
    """
    return compression_curves([compression.row()], ax=ax, quantity=quantity,
                              threshold=compression.energy_threshold)


# -- snapshots ----------------------------------------------------------------------

#: Blues without its near-white end, so that the least stretched taut rope shows.
_TAUT_CMAP = ListedColormap(plt.get_cmap("Blues")(np.linspace(0.4, 1.0, 256)), name="taut")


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
    atoms : ase.Atoms or dict
        Positions and cell; topology (``radii``, ``ropes``, ``shifts``,
        ``rest_lengths``, ``lambda_c``) read from ``atoms.calc``. The dimension
        is 3 for ``pbc = (T, T, T)``, 2 for ``(T, T, F)``. Or a frame of a GSD
        file that :mod:`asestiff.export` wrote (one dict of
        :func:`asestiff.export.read_gsd`): positions wrapped into the cell, in
        single precision, and each rope's ℓ/ℓ0 and λ_c as the file has them.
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
    if isinstance(atoms, Mapping):
        state = frame_state(atoms)
        if state["model"] != "rope":
            raise ValueError(f"atoms: a {state['model']}-model GSD frame, not a rope-model "
                             "sample (draw it with network_picture)")
        x, h, ropes, shifts = (state[k] for k in ("positions", "cell", "bonds", "shifts"))
        # ℓ0 such that the drawn stretch is the file's ℓ/ℓ0 (double precision), not one
        # recomputed from its single-precision positions: a rope at the slack length
        # stays on the side of λ_c it was on.
        length = np.linalg.norm(x[ropes[:, 1]] - x[ropes[:, 0]] + shifts @ h, axis=1)
        return snapshot(x, h, state["radius"], ropes, shifts, length / state["stretch"],
                        state["info"]["lambda_c"], state["dim"], ax=ax, axis=axis, **kwargs)
    calc = atoms.calc
    missing = [a for a in ("radii", "ropes", "shifts", "rest_lengths", "lambda_c")
               if not hasattr(calc, a)]
    if missing:
        raise ValueError(f"atoms: its calculator has no rope topology ({', '.join(missing)})")
    dim = 3 if atoms.pbc[2] else 2
    shifts = calc.rope_shifts(atoms) if hasattr(calc, "rope_shifts") else calc.shifts
    return snapshot(atoms.positions, atoms.cell.array, calc.radii, calc.ropes, shifts,
                    calc.rest_lengths, calc.lambda_c, dim, ax=ax, axis=axis, **kwargs)


# -- files ------------------------------------------------------------------------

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
