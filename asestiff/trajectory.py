"""Trajectories of both models that keep what they carry, for ``ase gui`` and for reading back.

One writer, :class:`TrajectoryWriter`, for the rope model and the fiber
composite, in either format ASE offers, or as GSD for OVITO:

``*.xyz`` / ``*.extxyz`` (extended XYZ)
    Per frame: positions, cell, pbc; the calculator's results through a
    :class:`~ase.calculators.singlepoint.SinglePointCalculator` (``energy``,
    ``free_energy``, ``forces``, ``stress``); the energy parts
    (``energy_rope``, ``energy_repulsion``; ``energy_stretch``,
    ``energy_bend``, ``energy_repulsion``) and the caller's ``info`` as info
    keys; and the per-atom arrays of :func:`per_atom_arrays`. Written at full
    float64 precision (17 significant digits; ``ase.io.write`` rounds every
    per-atom column to 8 decimals, which loses rope tensions ~1e-7 and small
    forces), in ASE's layout, so ``ase.io.read`` and ``ase gui`` read it.
``*.traj`` (ASE trajectory)
    The same results and info keys. ASE's trajectory format keeps only its own
    per-atom arrays (numbers, positions, masses, tags, momenta, initial magnetic
    moments and charges; checked with ase 3.30) and drops every other array, so
    the per-atom arrays are stored in ``atoms.info['arrays']`` (a dict of
    arrays, which the format keeps) and :func:`read_trajectory` puts them back
    into ``atoms.arrays``. The per-atom ``tension`` is also written as the
    initial charges, so that ``ase gui`` can colour by it (View → Colors →
    By initial charge); ``info['charges']`` says so.
``*.gsd`` (GSD, for OVITO)
    Particles *and bonds* (ropes or fiber bonds) with the per-bond tension
    and ℓ/ℓ0, the radius and body index per particle, the energies and info
    keys per frame (:mod:`asestiff.export`; ASE does not read it).

Per-atom arrays (:func:`per_atom_arrays`)
-----------------------------------------
Rope model: ``radii`` (N,) and ``tension`` (N,), the summed tension of the
ropes at each particle (:func:`asestiff.calculators.rope.rope_tensions`; ≥ 0, 0 for
slack ropes). Fiber composite: ``radius`` (N,) (the inclusion radius at the
centres, 0 elsewhere), ``body`` (N,) and ``kind`` (N,) as built by
:func:`asestiff.fiber_network`, ``tension`` (N,), the *signed* sum of the
tensions μ(ℓ − ℓ0)/ℓ0 of the bonds at each atom (> 0 stretched; compressed
and stretched bonds at one node partly cancel), and ``tension_abs`` (N,), the
sum of their magnitudes |f|. Atoms without bonds (inclusion centres) have 0.

True sizes in ``ase gui``
-------------------------
``ase gui`` draws an atom as a disk of radius ``covalent_radii[Z] ×
radii_scale`` (``ase.gui.images.Images.get_radii``; ``radii_scale`` = 0.89
by default) and reads no per-atom radius array, so every particle of element
X is a dot of radius 0.178. The builders already give their atoms display
symbols (:mod:`asestiff.structures.display`), so any writer shows true sizes;
with ``gui_sizes=True`` (default) the frames get them from the arrays again,
whatever symbols the atoms carry (:func:`gui_symbols`): for each particle
the element whose drawn radius is nearest its true radius (radius 1 → Si, drawn at 0.988;
1.4 → Ti, 1.424; 2 → Ra, 1.967: within 2 %), and, for the point-like atoms of
a fiber network, small ones (free nodes H, drawn at 0.28; anchors and merged
nodes X, 0.18). The symbols are for display only: the models and
:func:`read_trajectory` ignore them, and the true radii stay in the arrays.
A personal ``ase gui`` configuration that changes ``radii_scale`` or
``covalent_radii`` changes the drawn sizes.
"""

import os
from pathlib import Path

import numpy as np
from ase import Atoms
from ase.calculators.singlepoint import SinglePointCalculator

# The display symbols live with the builders, which put them on the atoms; here
# they are re-exported (asestiff <= 0.7 defined them in this module).
from .structures.display import FIBER_POINT_SYMBOLS, GUI_RADII_SCALE, GUI_SIZE_RTOL, gui_symbols
from .export import GSDWriter, model_of, per_atom_arrays

__all__ = ["FIBER_POINT_SYMBOLS", "GUI_RADII_SCALE", "GUI_SIZE_RTOL", "TrajectoryWriter",
           "gui_symbols", "per_atom_arrays", "read_trajectory", "trajectory_frame"]

#: Results copied into the frames' SinglePointCalculator, when the calculator has them.
RESULTS = ("energy", "free_energy", "forces", "stress")
FORMATS = {".traj": "traj", ".xyz": "extxyz", ".extxyz": "extxyz", ".gsd": "gsd"}


def trajectory_format(path):
    """The format (``'traj'``, ``'extxyz'`` or ``'gsd'``) a trajectory path names by its
    suffix (:data:`FORMATS`), or ``ValueError`` naming ``trajectory``."""
    if not isinstance(path, (str, os.PathLike)):
        raise ValueError(f"trajectory must be a path (str or os.PathLike), "
                         f"got {type(path).__name__}")
    fmt = FORMATS.get(Path(path).suffix.lower())
    if fmt is None:
        raise ValueError(f"trajectory path must end in .traj, .xyz, .extxyz or .gsd, "
                         f"got {str(path)!r}")
    return fmt


def _display_symbols(atoms, arrays):
    model = model_of(atoms)
    if model == "rope" or (model is None and "radii" in arrays):
        return gui_symbols(arrays["radii"])[0]
    if model == "fiber" and "radius" in arrays:
        kind = arrays.get("kind", np.zeros(len(atoms), np.int64))
        points = [FIBER_POINT_SYMBOLS.get(int(k), "X") for k in kind]
        return gui_symbols(arrays["radius"], points=points)[0]
    return atoms.get_chemical_symbols()


def _scalar_info(info):
    """The entries of ``info`` that every format keeps: numbers, strings, booleans."""
    out = {}
    for key, value in info.items():
        if isinstance(value, (bool, np.bool_)):
            out[key] = bool(value)
        elif isinstance(value, (int, np.integer)):
            out[key] = int(value)
        elif isinstance(value, (float, np.floating)):
            out[key] = float(value)
        elif isinstance(value, str):
            out[key] = value
    return out


def trajectory_frame(atoms, info=None, *, fmt="extxyz", gui_sizes=True):
    """One frame: a copy of ``atoms`` with the results, info and arrays it should carry.

    Parameters
    ----------
    atoms : ase.Atoms
        The current state; its calculator (if any) is evaluated here.
    info : dict, optional
        Extra per-frame info keys (numbers or strings, e.g. ``eps``).
    fmt : {'extxyz', 'traj'}
        Where the per-atom arrays go (module docstring).
    gui_sizes : bool
        Display symbols that give ``ase gui`` the true sizes (:func:`gui_symbols`).

    Returns
    -------
    ase.Atoms
        With a ``SinglePointCalculator`` (``energy``, ``free_energy``,
        ``forces``, ``stress`` where the calculator has them). Of
        ``atoms.info`` only the numbers, strings and booleans are kept
        (``packing`` and ``reference_cell`` are not).
    """
    if fmt not in ("extxyz", "traj"):
        raise ValueError(f"fmt must be 'extxyz' or 'traj', got {fmt!r}")
    arrays = per_atom_arrays(atoms)
    frame = Atoms(positions=atoms.positions, cell=atoms.cell.array, pbc=atoms.pbc)
    if gui_sizes:
        frame.set_chemical_symbols(_display_symbols(atoms, arrays))
    else:
        frame.numbers = atoms.numbers
    frame.info.update(_scalar_info(atoms.info))
    calc = atoms.calc
    results = {}
    if calc is not None:
        implemented = getattr(calc, "implemented_properties", RESULTS)
        for name in RESULTS:
            if name in implemented:
                results[name] = np.array(calc.get_property(name, atoms), copy=True)
        for name in implemented:  # the energy parts
            if name.startswith("energy_"):
                frame.info[name] = float(calc.get_property(name, atoms))
    if info:
        extra = _scalar_info(info)
        if len(extra) != len(info):
            bad = sorted(set(info) - set(extra))
            raise ValueError(f"info: values must be numbers, strings or booleans ({bad})")
        frame.info.update(extra)
    if fmt == "extxyz":
        for name, value in arrays.items():
            frame.arrays[name] = value
    else:
        frame.info["arrays"] = arrays
        if "tension" in arrays:
            frame.set_initial_charges(arrays["tension"])
            frame.info["charges"] = "tension"
    if results:
        frame.calc = SinglePointCalculator(frame, **results)
    return frame


def _write_extxyz_frame(fd, frame):
    """Write one extended-XYZ frame at full float64 precision.

    ``ase.io.write`` formats every per-atom float column as ``%16.8f``, which
    turns a rope tension of 3e-7 into two digits and forces at fmax = 1e-9 into
    zeros. This writes the same layout (ASE's own header from
    ``ase.io.extxyz.output_column_format``) with 17 significant digits; the
    results go where ASE's reader finds them (``energy``, ``free_energy`` and
    the 3 × 3 ``stress`` on the comment line, ``forces`` as a column) and
    become its SinglePointCalculator again.
    """
    from ase.io.extxyz import output_column_format
    from ase.stress import voigt_6_to_full_3x3_stress

    atoms = Atoms(numbers=frame.numbers, positions=frame.positions, cell=frame.cell,
                  pbc=frame.pbc, info=dict(frame.info))
    for name, value in frame.arrays.items():
        if name not in ("numbers", "positions"):
            atoms.arrays[name] = value
    results = frame.calc.results if frame.calc is not None else {}
    for name in ("energy", "free_energy"):
        if name in results:
            atoms.info[name] = float(results[name])
    if "stress" in results:
        atoms.info["stress"] = voigt_6_to_full_3x3_stress(results["stress"])
    if "forces" in results:
        atoms.arrays["forces"] = np.asarray(results["forces"], dtype=float)
    columns = ["symbols", "positions"] + [k for k in atoms.arrays
                                          if k not in ("numbers", "positions")]
    arrays = dict(atoms.arrays, symbols=np.array(atoms.get_chemical_symbols()))
    comment, ncols, dtype, fmt = output_column_format(atoms, columns, arrays)
    fmt = fmt.replace("%16.8f", "%24.16e")
    data = np.zeros(len(atoms), dtype)
    for column, ncol in zip(columns, ncols):
        value = arrays[column]
        if ncol == 1:
            data[column] = np.squeeze(value)
        else:
            for c in range(ncol):
                data[column + str(c)] = value[:, c]
    fd.write(f"{len(atoms)}\n{comment}\n")
    fd.writelines(fmt % tuple(row) for row in data)


class TrajectoryWriter:
    """Frames of a rope-model or fiber-network run, as ``.traj`` or extended XYZ.

    Parameters
    ----------
    path : str or path-like
        Output file; the suffix picks the format: ``.traj``, ``.xyz`` or
        ``.extxyz`` (module docstring), or ``.gsd`` (particles *and bonds*
        for OVITO, :class:`asestiff.export.GSDWriter`). An existing file is
        overwritten.
    atoms : ase.Atoms
        The atoms whose state :meth:`write` records (with its calculator).
    gui_sizes : bool
        Display symbols that make ``ase gui`` draw the true sizes.
    append : bool
        Add frames to an existing file instead of starting a new one (a
        resumed run continues its trajectory).

    Examples
    --------
    >>> with TrajectoryWriter("run.extxyz", atoms) as traj:    # doctest: +SKIP
    ...     traj.write(info={"eps": -0.01})
    """

    def __init__(self, path, atoms, *, gui_sizes=True, append=False):
        fmt = trajectory_format(path)
        self.path = Path(path)
        if not isinstance(atoms, Atoms):
            raise ValueError(f"atoms must be an ase.Atoms, got {type(atoms).__name__}")
        self.format = fmt
        self.atoms = atoms
        self.gui_sizes = bool(gui_sizes)
        self.frames = 0
        if fmt == "gsd":
            self._file = GSDWriter(self.path, atoms, append=append)
        elif fmt == "traj":
            from ase.io import Trajectory

            self._file = Trajectory(str(self.path), "a" if append else "w")
        else:
            self._file = open(self.path, "a" if append else "w")

    def write(self, atoms=None, info=None):
        """Append one frame of ``atoms`` (default: the writer's atoms); returns it
        (for ``.gsd``: its chunks, :func:`asestiff.export.frame_chunks`).

        Parameters
        ----------
        atoms : ase.Atoms, optional
            State to record (same model as the writer's atoms).
        info : dict, optional
            Per-frame info keys (numbers, strings or booleans).
        """
        if self._file is None:
            raise ValueError(f"trajectory {str(self.path)!r} is closed")
        if self.format == "gsd":
            self.frames += 1
            return self._file.write(atoms, info)
        frame = trajectory_frame(self.atoms if atoms is None else atoms, info,
                                 fmt=self.format, gui_sizes=self.gui_sizes)
        if self.format == "traj":
            self._file.write(frame)
        else:
            _write_extxyz_frame(self._file, frame)
            self._file.flush()  # a run that dies keeps its frames
        self.frames += 1
        return frame

    @property
    def closed(self):
        return self._file is None

    def close(self):
        """Close the file (again: nothing)."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self):
        return (f"TrajectoryWriter({str(self.path)!r}, format={self.format!r}, "
                f"frames={self.frames}, gui_sizes={self.gui_sizes})")


def read_trajectory(path, index=":"):
    """Frames written by :class:`TrajectoryWriter`, with their per-atom arrays in ``atoms.arrays``.

    ``ase.io.read`` gives the same frames; for ``.traj`` files this also moves
    ``info['arrays']`` back into ``atoms.arrays`` and drops the initial
    charges that only repeat the tension for ``ase gui``.

    Parameters
    ----------
    path : str or path-like
    index : str or int
        ASE index (``':'`` all frames, ``-1`` the last).

    Returns
    -------
    list of ase.Atoms or ase.Atoms
        A list for a slice index, one frame otherwise.
    """
    from ase.io import read

    if trajectory_format(path) == "gsd":
        raise ValueError(f"trajectory {str(path)!r}: ASE reads no GSD files; read it with "
                         "asestiff.export.read_gsd or open it in OVITO")
    frames = read(str(path), index)
    for frame in frames if isinstance(frames, list) else [frames]:
        arrays = frame.info.pop("arrays", None)
        if arrays is not None:
            if frame.info.pop("charges", None) == "tension":
                del frame.arrays["initial_charges"]
            for name, value in arrays.items():
                frame.arrays[name] = np.asarray(value)
            calc = frame.calc
            if calc is not None and getattr(calc, "atoms", None) is not None:
                # The frame's SinglePointCalculator compares the atoms with its copy
                # (initial charges included): without this, dropping the charges
                # would discard the stored energy, forces and stress.
                calc.atoms = frame.copy()
    return frames
