"""Fiber networks with their inclusions, bonds coloured by tension (Fig. 3):
:func:`network_picture`, a row of them (:func:`network_snapshots`), and the projected,
periodically completed bond segments they draw (:func:`network_segments`)."""

from collections.abc import Mapping

import numpy as np
from matplotlib import pyplot as plt
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.colors import to_rgba
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon

from ..cell import system_dimension
from ..export import FIBER_TYPES, frame_state
from .common import _as_array, _new_ax, save_figure

__all__ = ["network_picture", "network_segments", "network_snapshots"]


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


def _network_state(atoms):
    """What :func:`network_picture` draws, from an ``ase.Atoms`` with its calculator or
    from a GSD frame: dim, positions, cell, bonds, shifts, the default tensions (a
    callable, evaluated only when the caller gives none), inclusion centres and radii."""
    if isinstance(atoms, Mapping):
        state = frame_state(atoms)
        if state["model"] != "fiber":
            raise ValueError(f"atoms: a {state['model']}-model GSD frame, not a fiber "
                             "network (draw it with snapshot_atoms)")
        centres = np.nonzero(state["kind"] == FIBER_TYPES.index("centre"))[0] \
            if state["kind"] is not None else np.zeros(0, np.int64)
        tension = state["tension"]
        return dict(dim=state["dim"], positions=state["positions"], cell=state["cell"],
                    bonds=state["bonds"], shifts=state["shifts"], tension=lambda: tension,
                    centres=centres, radii=state["radius"][centres])
    calc = getattr(atoms, "calc", None)
    missing = [a for a in ("bonds", "shifts", "bond_tensions") if not hasattr(calc, a)]
    if missing:
        raise ValueError(f"atoms: its calculator has no fiber-network topology "
                         f"({', '.join(missing)}); attach a FiberCalculator")
    inc = getattr(calc, "inclusions", None) or {}
    return dict(
        dim=system_dimension(atoms.cell.array, atoms.pbc), positions=atoms.positions,
        cell=atoms.cell.array, bonds=calc.bonds,
        # The shifts for the images the positions hold now (a FiberCalculator follows
        # wrapped atoms by continuity); the stored ones otherwise.
        shifts=calc.bond_shifts(atoms) if hasattr(calc, "bond_shifts") else calc.shifts,
        tension=lambda: calc.bond_tensions(atoms)[1],
        centres=np.asarray(inc.get("centres", ()), dtype=np.int64).reshape(-1),
        radii=np.asarray(inc.get("radii", ()), dtype=float).reshape(-1))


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
    atoms : ase.Atoms or dict
        A fiber network (e.g. :func:`asestiff.fiber_network`) with its
        :class:`~asestiff.FiberCalculator` attached: the topology (``bonds``,
        ``bond_shifts(atoms)`` or ``shifts``, ``inclusions``) and
        ``bond_tensions`` are read from it. Or a frame of a GSD file that
        :mod:`asestiff.export` wrote (one dict of :func:`asestiff.export.read_gsd`):
        the same state, with the topology and tensions it carries
        (:func:`asestiff.export.frame_state`; positions in single precision).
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
    state = _network_state(atoms)
    dim, positions, cell, bonds, shifts = (state[k] for k in ("dim", "positions", "cell",
                                                              "bonds", "shifts"))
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
    if tensions is None:
        tensions = state["tension"]()
    tensions = _as_array(tensions, "tensions", float, [(len(bonds),)])
    h = cell[:dim, :dim]
    x = positions[:, :dim]
    segments, bond_s, near_s = network_segments(positions, cell, bonds, shifts, dim, view)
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
    centres, radii = state["centres"], state["radii"]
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


def network_snapshots(frames, labels, path, *, dpi=200, panel_size=4.0, source=None, keep=None,
                      **kwargs):
    """A row of :func:`network_picture` panels (e.g. ε = −0.01 and −0.35), saved to a file.

    Parameters
    ----------
    frames : sequence of ase.Atoms or dict
        Configurations, each with its ``FiberCalculator`` attached (a copy
        ``frame = atoms.copy(); frame.calc = atoms.calc`` shares the topology),
        or frames of a GSD file (:func:`network_picture`).
    labels : sequence of (str or float)
        Panel titles, one per frame; a number is taken as the strain ε.
    path : str or path-like
        Output file (PNG or any format matplotlib writes); parent folders created.
    dpi : int
        Resolution of raster formats.
    panel_size : float
        Width of one panel in inches.
    source, keep : optional
        As :func:`~asestiff.plot.save_figure`: record what the figure is drawn from,
        and keep (do not replace) a file drawn from another source.
    **kwargs
        Passed to :func:`network_picture` (``view``, ``thresholds``, ...).
        The colour key is drawn once, under the row.

    Returns
    -------
    pathlib.Path or None
        The file written (None when ``keep`` kept it).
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
    return save_figure(fig, path, dpi=dpi, close=True, source=source, keep=keep)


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
