"""Pictures of committed states: the frames of a GSD file (:mod:`asestiff.export`), each
model drawn by its own picture (the rope model by :func:`~asestiff.plot.snapshot_atoms`,
Fig. 2a; a fiber network by :func:`~asestiff.plot.network_snapshots`, Fig. 3).

A picture of one state needs the state's topology (ropes or bonds, their images,
rest lengths, inclusions), which a results database's compact rows do not hold
and which a rebuild would make again only on a machine that packs alike. A GSD
file carries it with the state, so that a picture in the repository is drawn
again from its committed file in one command (``asestiff plot --db FILE.gsd``).
"""

from pathlib import Path

import numpy as np
from matplotlib import pyplot as plt

from ..export import frame_state, read_gsd
from .common import save_figure
from .network import network_snapshots
from .rope import snapshot_atoms

__all__ = ["state_pictures", "SLAB"]

#: The middle section a 3D network is also drawn in (fractions of the depth), where
#: single bonds can be followed.
SLAB = (0.35, 0.65)


def _rope_title(state):
    """'3D, φ0 = 0.3, ε = −0.3, H/V = 8.9e-09' from a frame's scalars (those it has)."""
    info, dim = state["info"], state["dim"]
    parts = [f"{dim}D"]
    if "phi0" in info:
        parts.append(rf"$\phi_0$ = {info['phi0']:g}")
    if "eps" in info:
        parts.append(rf"$\varepsilon$ = {info['eps']:g}")
    if "energy" in info:
        volume = abs(np.linalg.det(state["cell"][:dim, :dim]))
        parts.append(f"H/V = {info['energy'] / volume:.1e}")
    return ", ".join(parts)


def state_pictures(path, outdir, dpi=200, *, panel_size=5.0, source=None, keep=None):
    """Draw the frames of a GSD file that :mod:`asestiff.export` wrote, as PNG files.

    - Rope model: one panel per frame in a row, ``{stem}.png`` (:func:`snapshot_atoms`;
      taut ropes blue, on one stretch scale for all panels), titled by the frame's
      dimension, φ0, ε and H/V where the file has them.
    - Fiber network: :func:`network_snapshots` of all frames, ``{stem}.png``, titled
      by each frame's ε; in 3D also the middle section :data:`SLAB` of the depth,
      ``{stem}_slab.png``.

    Parameters
    ----------
    path : str or path-like
        The GSD file; ``stem`` is its name without ``.gsd``.
    outdir : str or path-like
        Folder to write into (created if needed).
    dpi : int
        Resolution of the PNG files.
    panel_size : float
        Width of one rope-model panel in inches.
    source, keep : optional
        As :func:`~asestiff.plot.save_figure`.

    Returns
    -------
    list of pathlib.Path
        The files written (kept ones left out).
    """
    path, outdir = Path(path), Path(outdir)
    frames = read_gsd(path)
    if not frames:
        raise ValueError(f"path: {str(path)!r} holds no frames")
    states = [frame_state(frame) for frame in frames]
    models = {state["model"] for state in states}
    if len(models) > 1:
        raise ValueError(f"path: {str(path)!r} mixes {' and '.join(sorted(models))} frames")
    stem = path.stem
    written = []
    if models == {"rope"}:
        taut = [st["stretch"] / st["info"]["lambda_c"] - 1.0 for st in states]
        stretch_max = max((s[s > 0].max() for s in taut if (s > 0).any()), default=None)
        fig, axes = plt.subplots(1, len(frames), figsize=(panel_size * len(frames), panel_size),
                                 squeeze=False)
        try:
            for frame, state, ax in zip(frames, states, axes[0]):
                snapshot_atoms(frame, ax=ax, stretch_max=stretch_max)
                ax.set_title(_rope_title(state))
        except Exception:
            plt.close(fig)
            raise
        fig.tight_layout()
        written.append(save_figure(fig, outdir / f"{stem}.png", dpi=dpi, close=True,
                                   source=source, keep=keep))
    else:
        labels = [state["info"]["eps"] if "eps" in state["info"] else f"frame {k}"
                  for k, state in enumerate(states)]
        written.append(network_snapshots(frames, labels, outdir / f"{stem}.png", dpi=dpi,
                                         source=source, keep=keep))
        if states[0]["dim"] == 3:
            written.append(network_snapshots(frames, labels, outdir / f"{stem}_slab.png",
                                             dpi=dpi, slab=SLAB, source=source, keep=keep))
    return [p for p in written if p is not None]
