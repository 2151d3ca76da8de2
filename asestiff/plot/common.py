"""What the figure families of :mod:`asestiff.plot` share: the jamming and
percolation fractions, reading result rows (module docstring of :mod:`asestiff.plot`),
new Axes, number formatting, argument checks, and writing figure files."""

from pathlib import Path

import numpy as np
from matplotlib import pyplot as plt
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from PIL import Image, UnidentifiedImageError

__all__ = ["PHI_J", "PHI_P", "figure_source", "save_figure"]


#: Jamming volume (area) fraction under bulk compression: spheres in 3D,
#: 50:50 bidisperse disks (radius ratio 1.4) in 2D (paper, rope-model section).
PHI_J = {2: 0.84, 3: 0.64}
#: Contact-percolation fraction of particles with short-range attraction
#: (Shen et al. 2012, quoted in the paper): ε_p = φ0/φ_p − 1.
PHI_P = {2: 0.558, 3: 0.214}


#: The strain axis of the rope diagrams and the composite's curves.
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


def _values(rows, name):
    return sorted({_key(_get(r, name)) for r in rows if _present(_get(r, name))})


# -- axes and arguments ----------------------------------------------------------

def _new_ax(ax, figsize=(5.0, 4.0)):
    if ax is None:
        _, ax = plt.subplots(figsize=figsize)
    return ax


def _latex_number(value):
    """``1e-11`` as ``10^{-11}``, other numbers as ``%g``, for math text."""
    mantissa, _, exponent = f"{value:.3g}".partition("e")
    if not exponent:
        return mantissa
    power = f"10^{{{int(exponent)}}}"
    return power if mantissa == "1" else rf"{mantissa} \times {power}"


def _as_array(value, name, dtype, shapes):
    arr = np.asarray(value, dtype=dtype)
    if not any(arr.ndim == len(s) and all(a == b for a, b in zip(arr.shape, s) if b is not None)
               for s in shapes):
        raise ValueError(f"{name}: expected shape {' or '.join(map(str, shapes))}, "
                         f"got {arr.shape}")
    if dtype is float and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return arr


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
    try:
        with Image.open(path) as image:
            return image.text.get("Source") if hasattr(image, "text") else None
    except (OSError, UnidentifiedImageError):
        return None
