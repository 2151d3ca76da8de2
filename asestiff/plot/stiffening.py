"""Figures of shear stiffening (:class:`asestiff.ShearStiffening`): K/G0 against σ/G0, and
K against γ with γ_c marked.

Every function takes ``ax=None`` (a new figure is made when it is None) and returns
the Axes it drew on; nothing here calls ``plt.show()``. Input is a
:class:`~asestiff.ShearStiffening` after ``run()`` or a mapping with per-step
sequences ``gamma``, ``sigma``, ``K`` (γ = 0 first) and optionally ``gamma_c``;
``G0`` is K at γ = 0 unless given (``to_dict()`` and the CLI's JSON hold them as
``steps`` and top-level keys, both accepted). Conventions: :mod:`asestiff.protocols.stiffening`.
"""

import numpy as np
from matplotlib import pyplot as plt

__all__ = ["stiffening_curves", "modulus_stress_plot", "modulus_strain_plot",
           "stiffening_figure", "save_stiffening_figure"]


def stiffening_curves(result):
    """(gamma, sigma, K, G0, gamma_c) as arrays and floats from ``result`` (see the module
    docstring); ``ValueError`` naming ``result`` if it lacks them."""
    if hasattr(result, "arrays"):
        steps, top = result.arrays(), dict(G0=result.G0, gamma_c=result.gamma_c)
    elif hasattr(result, "get"):
        steps, top = result.get("steps", result), result
    else:
        raise ValueError(f"result must be a ShearStiffening or a mapping, got {result!r}")
    try:
        gamma, sigma, k = (np.asarray(steps[n], dtype=float) for n in ("gamma", "sigma", "K"))
    except KeyError as exc:
        raise ValueError(f"result has no per-step {exc.args[0]!r}") from None
    if not (gamma.ndim == 1 and len(gamma) and gamma.shape == sigma.shape == k.shape):
        raise ValueError("result: gamma, sigma and K must be 1D sequences of one length")
    g0 = top.get("G0")
    g0 = float(k[np.argmin(np.abs(gamma))]) if g0 is None else float(g0)
    gamma_c = top.get("gamma_c")
    return gamma, sigma, k, g0, float("nan") if gamma_c is None else float(gamma_c)


def _new_ax(ax):
    if ax is None:
        _, ax = plt.subplots(figsize=(4.5, 3.8), layout="constrained")
    return ax


def modulus_stress_plot(result, ax=None, label=None, **style):
    """K/G0 against σ/G0 on log-log axes (states with γ, σ, K > 0; G0 = K at γ = 0).

    The plateau K ≈ G0 at small stress and the rise past the stiffening onset collapse
    networks of different κ in the field's plots (Licup et al. 2015)."""
    gamma, sigma, k, g0, _ = stiffening_curves(result)
    ax = _new_ax(ax)
    # γ > 0: the σ of the γ = 0 state is round-off (~1e-22), no point of the curve.
    keep = (gamma > 0) & (sigma > 0) & (k > 0)
    ax.loglog(sigma[keep] / g0, k[keep] / g0, "o-", ms=3, label=label, **style)
    ax.set_xlabel(r"$\sigma / G_0$")
    ax.set_ylabel(r"$K / G_0$")
    if label is not None:
        ax.legend(frameon=False)
    return ax


def modulus_strain_plot(result, ax=None, label=None, **style):
    """K against γ on log-log axes (γ > 0), γ_c drawn as a dotted vertical line."""
    gamma, _, k, _, gamma_c = stiffening_curves(result)
    ax = _new_ax(ax)
    keep = (gamma > 0) & (k > 0)
    (line,) = ax.loglog(gamma[keep], k[keep], "o-", ms=3, label=label, **style)
    if np.isfinite(gamma_c):
        ax.axvline(gamma_c, ls=":", color=line.get_color(),
                   label=rf"$\gamma_c = {gamma_c:.3g}$")
    ax.set_xlabel(r"shear strain $\gamma$")
    ax.set_ylabel(r"differential modulus $K = d\sigma/d\gamma$")
    ax.legend(frameon=False)
    return ax


def stiffening_figure(result, axes=None, title=None):
    """Both panels side by side; returns the two Axes (K/G0 vs σ/G0, K vs γ)."""
    if axes is None:
        fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.8), layout="constrained")
        if title:
            fig.suptitle(title)
    axes = np.ravel(axes)
    if len(axes) != 2:
        raise ValueError(f"axes must be two Axes, got {len(axes)}")
    modulus_stress_plot(result, ax=axes[0])
    modulus_strain_plot(result, ax=axes[1])
    return axes


def save_stiffening_figure(result, path, dpi=200, title=None):
    """Draw :func:`stiffening_figure` of ``result`` into ``path`` (format from its suffix),
    close it, and return ``path``."""
    axes = stiffening_figure(result, title=title)
    fig = axes[0].figure
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
