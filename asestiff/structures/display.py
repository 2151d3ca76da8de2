"""Display symbols: the chemical symbols that make ``ase gui`` draw true sizes.

``ase gui`` draws an atom as a disk of radius ``covalent_radii[Z] ×
radii_scale`` (``ase.gui.images.Images.get_radii``; ``radii_scale`` = 0.89
by default) and reads no per-atom radius array, so every particle of element
X is a dot of radius 0.178. The builders (:func:`asestiff.rope_packing`,
:func:`asestiff.packing_network`, :func:`asestiff.fiber_network`) therefore
give each atom the element whose drawn radius is nearest its true radius
(:func:`gui_symbols`: radius 1 → Si, drawn at 0.988; 1.4 → Ti, 1.424;
2 → Ra, 1.967: within 2 %), and the point-like atoms of a fiber network
small ones by kind (:data:`FIBER_POINT_SYMBOLS`: free nodes H, drawn at 0.28;
merged nodes and anchors X, 0.18). Any writer (``ase.io.write``, ``ase.db``,
:class:`asestiff.trajectory.TrajectoryWriter`) then carries them.

The symbols are for display only: the models read the radii and the kinds
from the calculator and ``atoms.arrays``, never from the symbols or masses
(no asestiff code, digest or task key reads them). A personal ``ase gui``
configuration that changes ``radii_scale`` or ``covalent_radii`` changes the
drawn sizes.
"""

import warnings

import numpy as np
from ase import Atoms
from ase.data import chemical_symbols, covalent_radii
from ase.gui.defaults import gui_default_settings

__all__ = ["GUI_RADII_SCALE", "GUI_SIZE_RTOL", "FIBER_POINT_SYMBOLS", "gui_symbols",
           "rope_symbols", "fiber_symbols"]

#: ``ase gui``'s default factor between covalent radius and drawn radius.
GUI_RADII_SCALE = float(gui_default_settings["radii_scale"])
#: Drawn radius of the nearest element above which :func:`gui_symbols` warns.
GUI_SIZE_RTOL = 0.05
#: Display symbols of the point-like atoms of a fiber network, by ``kind``
#: (0 free node, 1 merged node, 2 anchor, 3 centre; centres have a radius and
#: get :func:`gui_symbols`' element). Nodes and anchors differ, so that
#: ``ase gui`` colours them apart (H white, X red).
FIBER_POINT_SYMBOLS = {0: "H", 1: "X", 2: "X", 3: "X"}


def gui_symbols(radii, points="X", radii_scale=GUI_RADII_SCALE, warn=True):
    """Display symbols whose ``ase gui`` disks have the given radii.

    Parameters
    ----------
    radii : (N,) float
        True radii (≥ 0); 0 marks a point-like atom.
    points : str or (N,) str
        Symbol(s) of the atoms of radius 0.
    radii_scale : float
        ``ase gui``'s factor between covalent and drawn radius.
    warn : bool
        Warn when no element fits (see below).

    Returns
    -------
    symbols : list of str
        For each atom of radius r > 0 the element (H … Lr) whose drawn radius
        ``covalent_radii[Z] × radii_scale`` is nearest r; ``points`` elsewhere.
    drawn : (N,) float
        The radii ``ase gui`` draws with these symbols.

    Warns
    -----
    UserWarning
        When a drawn radius is more than 5 % off (no element fits, e.g. r > 2.3).
    """
    r = np.asarray(radii, dtype=float)
    if r.ndim != 1 or not np.all(np.isfinite(r)) or np.any(r < 0):
        raise ValueError("radii must be a 1D array of finite values >= 0")
    if not radii_scale > 0:
        raise ValueError(f"radii_scale must be > 0, got {radii_scale!r}")
    symbols = np.array(np.broadcast_to(np.asarray(points, dtype=object), r.shape))
    candidates = np.arange(1, 104)  # real elements; X (Z = 0) is the point symbol
    drawn_z = covalent_radii[candidates] * radii_scale
    sized = r > 0
    best = candidates[np.argmin(np.abs(drawn_z[None, :] - r[sized, None]), axis=1)]
    symbols[sized] = [chemical_symbols[z] for z in best]
    numbers = Atoms(list(symbols)).numbers
    drawn = covalent_radii[numbers] * radii_scale
    off = sized & (np.abs(drawn - r) > GUI_SIZE_RTOL * np.where(sized, r, 1.0))
    if warn and np.any(off):
        k = int(np.flatnonzero(off)[0])
        warnings.warn(f"ase gui cannot draw radius {r[k]:g} within {GUI_SIZE_RTOL:.0%}: the "
                      f"nearest element {symbols[k]} is drawn at {drawn[k]:.3g} "
                      f"({int(off.sum())} atoms); scale with 'ase gui -s'", stacklevel=2)
    return [str(s) for s in symbols], drawn


def rope_symbols(radii):
    """Display symbols of rope-model particles of these radii (:func:`gui_symbols`).

    A radius no element fits (below 0.28 or above 2.3) gets the nearest
    element without a warning: the symbols only change how ``ase gui`` draws.
    """
    return gui_symbols(radii, warn=False)[0]


def fiber_symbols(radius, kind):
    """Display symbols of a fiber network's atoms.

    Parameters
    ----------
    radius : (N,) float
        The inclusion radius at the centres, 0 elsewhere (``atoms.arrays['radius']``).
    kind : (N,) int
        0 free node, 1 merged node, 2 anchor, 3 centre (``atoms.arrays['kind']``).

    Returns
    -------
    list of str
        :data:`FIBER_POINT_SYMBOLS` by kind, and for the centres the element
        drawn at the inclusion radius (Ra for r = 2).
    """
    kind = np.asarray(kind).reshape(-1)
    points = [FIBER_POINT_SYMBOLS.get(int(k), "X") for k in kind]
    return gui_symbols(radius, points=points, warn=False)[0]
