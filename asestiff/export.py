"""Both models as GSD files, for OVITO: particles, bonds, per-bond tension, one frame per step.

``ase gui`` draws particles but no bonds. OVITO draws bonds from two kinds of
file: a LAMMPS data file (its ``Bonds`` section) and a GSD file (HOOMD-blue's
format). A LAMMPS data file holds one frame and no per-bond numbers: the
frames would need a second file (a dump) and the tensions a third (a dump
local), each loaded into OVITO with its own *Load trajectory* modifier. A GSD
file carries all of it in one file that OVITO opens as it is: per frame the
cell, the particles, the bonds and, under ``log/``, any per-particle and
per-bond arrays, which OVITO loads as user-defined particle and bond
properties (``log/particles/*``, ``log/bonds/*``) and global attributes
(``log/*``). So asestiff writes GSD. The file layer (GSD 2.0) is written here
with NumPy alone; the ``gsd`` package and OVITO (3.17) read it.

Chunks of each frame (HOOMD schema 1.4)
---------------------------------------
``configuration/step`` (uint64)
    The frame number.
``configuration/dimensions`` (uint8), ``configuration/box`` (float32)
    2 or 3; Lx, Ly, Lz, xy, xz, yz (HOOMD's tilt factors).
``particles/N``, ``particles/types``, ``particles/typeid``
    Rope model: one type per radius (``r1``, ``r1.4``); fiber: ``node``,
    ``merged``, ``anchor``, ``centre`` (``kind`` 0 … 3).
``particles/position`` (float32)
    Wrapped into the box, which HOOMD centres at 0.
``particles/diameter`` (float32)
    The display size (OVITO's ``Radius`` is half of it): 2 × radius for the
    particles of the rope model and the inclusion centres,
    :data:`POINT_DIAMETER` for nodes and anchors.
``bonds/N``, ``bonds/types``, ``bonds/typeid``, ``bonds/group``
    The ropes (type ``rope``) or fiber bonds (``fiber``), as the calculator
    lists them.
``log/particles/radius`` (float64), ``log/particles/body``, ``log/particles/kind`` (int32)
    True radius (0 for point-like atoms); fiber: −1 free, k inclusion k
    (``atoms.arrays['body']``); 0 node, 1 merged node, 2 anchor, 3 centre.
``log/particles/tension`` (float64)
    Summed tension of the bonds at each atom
    (:func:`per_atom_arrays`; fiber also ``tension_abs``).
``log/bonds/tension``, ``log/bonds/stretch`` (float64)
    Per bond: fiber μ(ℓ − ℓ0)/ℓ0 (> 0 stretched), rope μ(ℓ − λ_c ℓ0)/(λ_c ℓ0)
    (0 when slack); ℓ/ℓ0 (a rope is taut above λ_c).
``log/bonds/Periodic Image`` (int32, (M, 3))
    Per bond: its lattice translation (below).
``log/<key>`` (float64, one value)
    The numbers of ``atoms.info`` (phi0, seed, ...), the energy, the energy
    parts and the caller's ``info`` (e.g. ``eps``).

The cell is rotated into HOOMD's frame (first vector along x, second in the
xy plane); asestiff's Lees-Edwards cells already lie in it (:mod:`asestiff.cell`),
so positions are only wrapped and centred. Without more, OVITO (like HOOMD)
would draw each bond between the minimum images of its ends, which is wrong
for a bond longer than half the cell along a lattice vector (a rope in a
strongly compressed small sample); so each frame also has the chunk
``log/bonds/Periodic Image`` (int32 (M, 3): the lattice translation from the
wrapped end i to the wrapped end j, the bond's shift corrected for the
wrapping), which OVITO takes as its standard bond property of that name and
draws every bond as the calculator sees it (checked with OVITO 3.17; other
readers ignore it). Positions are single precision (a relative 6e-8 of the
box; the extended XYZ trajectories of :mod:`asestiff.trajectory` keep full
precision).
"""

import struct
from pathlib import Path

import numpy as np
from ase import Atoms

from . import _version as _package
from .cell import system_dimension
from .calculators.rope import rope_tensions

__all__ = ["GSDWriter", "POINT_DIAMETER", "frame_chunks", "frame_state", "hoomd_box",
           "per_atom_arrays", "read_gsd", "write_gsd"]

#: Display diameter of the point-like atoms of a fiber network (nodes, anchors),
#: in length units: small against the mean bond length (≈ 1.09).
POINT_DIAMETER = 0.15
#: Particle type names of a fiber network, by ``kind``.
FIBER_TYPES = ("node", "merged", "anchor", "centre")
#: HOOMD schema version written (log chunks need 1.4) and GSD file-layer version.
SCHEMA_VERSION = (1, 4)
GSD_VERSION = (2, 0)

_MAGIC = 0x65DF65DF65DF65DF
_HEADER = struct.Struct("<QQQQQII64s64s80s")  # 256 bytes
_ENTRY = struct.Struct("<QQqIHBB")  # 32 bytes: frame, N, location, M, id, type, flags
_NAME_BLOCK = 64  # the namelist is allocated in blocks of 64 bytes
_INITIAL_ENTRIES = 128
_INITIAL_NAME_BLOCKS = 16
_TYPES = {np.dtype(np.uint8): 1, np.dtype(np.uint16): 2, np.dtype(np.uint32): 3,
          np.dtype(np.uint64): 4, np.dtype(np.int8): 5, np.dtype(np.int16): 6,
          np.dtype(np.int32): 7, np.dtype(np.int64): 8, np.dtype(np.float32): 9,
          np.dtype(np.float64): 10}
_DTYPES = {code: dtype for dtype, code in _TYPES.items()}


def _version(major_minor):
    major, minor = major_minor
    return major << 16 | minor


# -- the HOOMD chunks of one state -------------------------------------------------------


def model_of(atoms):
    """``'rope'`` or ``'fiber'`` by the calculator's public lists, or None for another one."""
    calc = getattr(atoms, "calc", None)
    if hasattr(calc, "ropes") and hasattr(calc, "rope_shifts") and hasattr(calc, "radii"):
        return "rope"
    if hasattr(calc, "bonds") and hasattr(calc, "bond_tensions"):
        return "fiber"
    return None


def per_atom_arrays(atoms):
    """The per-atom arrays a frame carries (module docstring), each (N,).

    Parameters
    ----------
    atoms : ase.Atoms
        A rope-model sample (``RopeCalculator``) or a fiber composite
        (``FiberCalculator``). Other atoms give their ``radii`` array, if any.

    Returns
    -------
    dict of str to ndarray
    """
    model = model_of(atoms)
    calc = atoms.calc
    if model == "rope":
        _, _, tension_n = rope_tensions(atoms)
        return {"radii": np.array(calc.radii, dtype=float), "tension": tension_n}
    if model == "fiber":
        n = len(atoms)
        _, tension_b = calc.bond_tensions(atoms)
        i, j = calc.bonds[:, 0], calc.bonds[:, 1]
        out = {}
        for name in ("radius", "body", "kind"):
            if name in atoms.arrays:
                value = atoms.arrays[name]
                out[name] = np.array(value, dtype=float if name == "radius" else np.int64)
        out["tension"] = np.bincount(i, tension_b, n) + np.bincount(j, tension_b, n)
        magnitude = np.abs(tension_b)
        out["tension_abs"] = np.bincount(i, magnitude, n) + np.bincount(j, magnitude, n)
        return out
    if "radii" in atoms.arrays:
        return {"radii": np.array(atoms.arrays["radii"], dtype=float)}
    return {}


def _model(atoms):
    model = model_of(atoms)
    if model is None:
        raise ValueError("atoms: its calculator has neither ropes nor bonds; attach a "
                         "RopeCalculator or FiberCalculator")
    return model


def _type_names(names):
    """``types`` chunk: (NT, width) int8, each name NUL-padded (as ``gsd.hoomd`` writes)."""
    width = max(len(n) for n in names) + 1
    return np.array([n.encode() for n in names], dtype=(bytes, width)).view(np.int8).reshape(
        len(names), width)


def hoomd_box(cell, dim):
    """HOOMD box (Lx, Ly, Lz, xy, xz, yz) of an ASE cell, and the cell rotated into its frame.

    Parameters
    ----------
    cell : (3, 3) float
        Rows are the lattice vectors.
    dim : {2, 3}

    Returns
    -------
    box : (6,) float
    rotated : (3, 3) float
        The same lattice in HOOMD's frame, ``[[Lx, 0, 0], [xy Ly, Ly, 0],
        [xz Lz, yz Lz, Lz]]`` (rows).
    """
    a, b, c = np.asarray(cell, dtype=float)
    lx = np.linalg.norm(a)
    ex = a / lx
    bx = b @ ex
    b_perp = b - bx * ex
    ly = np.linalg.norm(b_perp)
    ey = b_perp / ly
    if dim == 2:
        cx, cy, lz = 0.0, 0.0, float(np.linalg.norm(c))
    else:
        ez = np.cross(ex, ey)
        cx, cy, lz = c @ ex, c @ ey, c @ ez
        if lz <= 0:
            raise ValueError("cell: a left-handed cell has no HOOMD box")
    rotated = np.array([[lx, 0.0, 0.0], [bx, ly, 0.0], [cx, cy, lz]])
    return np.array([lx, ly, lz, bx / ly, cx / lz, cy / lz]), rotated


def frame_chunks(atoms, info=None, step=0):
    """The GSD chunks of one state of either model (module docstring).

    Parameters
    ----------
    atoms : ase.Atoms
        A rope-model sample (``RopeCalculator``) or fiber network
        (``FiberCalculator``); the calculator is evaluated for the energies.
    info : dict, optional
        Scalars (numbers or booleans) written as ``log/<key>``.
    step : int
        ``configuration/step``.

    Returns
    -------
    dict of str to ndarray
        Chunk name → array, in the dtypes the file stores.
    """
    model = _model(atoms)
    calc = atoms.calc
    dim = system_dimension(atoms.cell.array, atoms.pbc)
    n = len(atoms)
    box, rotated = hoomd_box(atoms.cell.array, dim)
    h = atoms.cell.array[:dim, :dim]
    x = atoms.positions[:, :dim]
    frac_n = np.zeros((n, 3))
    frac_n[:, :dim] = x @ np.linalg.inv(h)
    wrap_n = np.floor(frac_n[:, :dim]).astype(np.int64)
    frac_n[:, :dim] -= wrap_n + 0.5  # wrapped, centred on 0
    if dim == 2:
        frac_n[:, 2] = 0.0  # the plane z = 0
    position = frac_n @ rotated
    arrays = per_atom_arrays(atoms)
    if model == "rope":
        pairs = calc.ropes
        shifts = calc.rope_shifts(atoms)
        stretch, tension, _ = rope_tensions(atoms)
        radius = np.asarray(calc.radii, dtype=float)
        sizes = sorted(set(np.round(radius, 6)))
        type_names = [f"r{r:g}" for r in sizes]
        typeid = np.searchsorted(sizes, np.round(radius, 6))
        diameter = 2.0 * radius
        bond_type = "rope"
    else:
        pairs = calc.bonds
        shifts = calc.bond_shifts(atoms)
        length, tension = calc.bond_tensions(atoms)
        stretch = length / calc.rest_lengths
        radius = np.asarray(arrays.get("radius", np.zeros(n)), dtype=float)
        kind = np.asarray(arrays.get("kind", np.zeros(n)), dtype=np.int64)
        type_names = list(FIBER_TYPES)
        typeid = kind
        diameter = np.where(radius > 0, 2.0 * radius, POINT_DIAMETER)
        bond_type = "fiber"
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    # The bond i → j is x_j − x_i + shift·cell; wrapping moved atom k by −wrap_k·cell.
    image = np.zeros((len(pairs), 3), np.int32)
    image[:, :dim] = (np.asarray(shifts)[:, :dim] + wrap_n[pairs[:, 1]] - wrap_n[pairs[:, 0]])
    out = {
        "configuration/step": np.array([step], np.uint64),
        "configuration/dimensions": np.array([dim], np.uint8),
        "configuration/box": box.astype(np.float32),
        "particles/N": np.array([n], np.uint32),
        "particles/types": _type_names(type_names),
        "particles/typeid": np.asarray(typeid, dtype=np.uint32),
        "particles/position": position.astype(np.float32),
        "particles/diameter": diameter.astype(np.float32),
        "bonds/N": np.array([len(pairs)], np.uint32),
        "bonds/types": _type_names([bond_type]),
        "bonds/typeid": np.zeros(len(pairs), np.uint32),
        "bonds/group": pairs.astype(np.uint32),
        "log/bonds/Periodic Image": image,
        "log/particles/radius": radius.astype(np.float64),
    }
    for name, value in arrays.items():
        if name in ("radii", "radius"):
            continue
        value = np.asarray(value)
        dtype = np.int32 if np.issubdtype(value.dtype, np.integer) else np.float64
        out[f"log/particles/{name}"] = value.astype(dtype)
    out["log/bonds/tension"] = np.asarray(tension, dtype=np.float64)
    out["log/bonds/stretch"] = np.asarray(stretch, dtype=np.float64)
    number = (bool, np.bool_, int, float, np.integer, np.floating)
    # The sample's own scalars (phi0, seed, ...), then the energies, then the caller's.
    scalars = {k: v for k, v in atoms.info.items() if isinstance(v, number) and "/" not in k}
    if model == "rope":
        scalars["lambda_c"] = float(calc.lambda_c)  # the one in force (what a picture needs)
    scalars["energy"] = calc.get_potential_energy(atoms)
    for name in getattr(calc, "implemented_properties", ()):
        if name.startswith("energy_"):
            scalars[name] = calc.get_property(name, atoms)
    for key, value in (info or {}).items():
        if not isinstance(value, number):
            raise ValueError(f"info: {key!r} must be a number or boolean in a GSD file, "
                             f"got {type(value).__name__}")
        scalars[key] = value
    for key, value in scalars.items():
        if "/" in key:
            raise ValueError(f"info: key {key!r} must not contain '/'")
        out[f"log/{key}"] = np.array([float(value)], np.float64)
    for name in out:
        if len(name.encode()) >= 64:
            raise ValueError(f"info: chunk name {name!r} is too long (GSD: < 64 bytes)")
    return out


def frame_state(frame):
    """One frame of :func:`read_gsd` back in asestiff's conventions (the inverse of
    :func:`frame_chunks`, for drawing a committed state without its calculator).

    The cell is the box's lattice in HOOMD's frame, which is asestiff's for its
    Lees-Edwards cells (module docstring); positions are those of the file
    (wrapped into the cell, single precision) moved back from HOOMD's centred box
    to the cell spanned from the origin, and each bond's ``shifts`` is its
    ``Periodic Image``, so that bond i → j is ``x_j − x_i + shifts @ cell`` as for
    the calculators.

    Parameters
    ----------
    frame : dict
        One frame of :func:`read_gsd` (a file :class:`GSDWriter` wrote).

    Returns
    -------
    dict
        ``model`` ('rope' or 'fiber'), ``dim``, ``cell`` (3, 3), ``pbc`` (3,),
        ``positions`` (N, 3), ``radius`` (N,) (0 for point-like atoms), ``kind``
        (N,) int (fiber; None for the rope model), ``bonds`` (M, 2) int,
        ``shifts`` (M, 3) int, ``tension`` (M,) (> 0 stretched), ``stretch`` (M,)
        ℓ/ℓ0, and ``info``: the frame's scalars (``log/<key>``: phi0, seed,
        energy, eps, ...; for the rope model ``lambda_c``) as floats.
    """
    missing = [name for name in ("configuration/box", "particles/position", "bonds/group",
                                 "bonds/types", "log/bonds/Periodic Image", "log/bonds/tension",
                                 "log/bonds/stretch", "log/particles/radius") if name not in frame]
    if missing:
        raise ValueError(f"frame: not a frame asestiff wrote (no {', '.join(missing)})")
    kind = {"rope": "rope", "fiber": "fiber"}.get(frame["bonds/types"][0])
    if kind is None:
        raise ValueError(f"frame: bond type {frame['bonds/types'][0]!r} is neither 'rope' "
                         "nor 'fiber'")
    dim = int(frame.get("configuration/dimensions", [3])[0])
    lx, ly, lz, xy, xz, yz = (float(v) for v in frame["configuration/box"])
    cell = np.array([[lx, 0.0, 0.0], [xy * ly, ly, 0.0], [xz * lz, yz * lz, lz]])
    centre = 0.5 * cell[:dim].sum(axis=0)
    positions = np.asarray(frame["particles/position"], dtype=float) + centre
    n = len(positions)
    info = {key[len("log/"):]: float(np.asarray(value).reshape(-1)[0])
            for key, value in frame.items()
            if key.startswith("log/") and key.count("/") == 1 and np.size(value) == 1}
    if kind == "rope" and "lambda_c" not in info:
        raise ValueError("frame: a rope-model frame without log/lambda_c")
    kinds = frame.get("log/particles/kind")
    return {
        "model": kind,
        "dim": dim,
        "cell": cell,
        "pbc": np.array([True, True, dim == 3]),
        "positions": positions,
        "radius": np.asarray(frame["log/particles/radius"], dtype=float).reshape(n),
        "kind": None if kinds is None else np.asarray(kinds, dtype=np.int64).reshape(n),
        "bonds": np.asarray(frame["bonds/group"], dtype=np.int64).reshape(-1, 2),
        "shifts": np.asarray(frame["log/bonds/Periodic Image"], dtype=np.int64).reshape(-1, 3),
        "tension": np.asarray(frame["log/bonds/tension"], dtype=float).reshape(-1),
        "stretch": np.asarray(frame["log/bonds/stretch"], dtype=float).reshape(-1),
        "info": info,
    }


# -- the GSD file layer ------------------------------------------------------------------


def _read_layout(fd):
    """Header, index entries (tuples) and names of an open GSD file."""
    fd.seek(0)
    raw = fd.read(_HEADER.size)
    if len(raw) != _HEADER.size:
        raise ValueError("not a GSD file (shorter than its header)")
    header = list(_HEADER.unpack(raw))
    if header[0] != _MAGIC:
        raise ValueError("not a GSD file (no GSD magic number)")
    if header[6] >> 16 != 2:
        raise ValueError(f"GSD file version {header[6] >> 16}.{header[6] & 0xFFFF}: "
                         "only 2.x is read here")
    fd.seek(header[3])
    names = [s.decode() for s in fd.read(header[4] * _NAME_BLOCK).split(b"\0")]
    names = names[:names.index("")] if "" in names else names
    fd.seek(header[1])
    entries = []
    for _ in range(header[2]):
        entry = _ENTRY.unpack(fd.read(_ENTRY.size))
        if entry[2] == 0:
            break
        entries.append(entry)
    return header, entries, names


class _GSDFile:
    """Append-only GSD 2.0 file layer: chunks are buffered per frame, then written.

    A frame is written as its data, then the names and index entries that point to
    it, then the header: a run that dies leaves the frames it finished readable.
    """

    def __init__(self, path, append=False):
        self.path = Path(path)
        if append and self.path.exists() and self.path.stat().st_size > 0:
            self._fd = open(self.path, "r+b")
            self._header, self._entries, self.names = _read_layout(self._fd)
            if self._header[8].rstrip(b"\0") != b"hoomd":
                raise ValueError(f"{str(self.path)!r}: not a HOOMD-schema GSD file")
            self.frames = self._entries[-1][0] + 1 if self._entries else 0
        else:
            self._fd = open(self.path, "w+b")
            index_at = _HEADER.size
            names_at = index_at + _ENTRY.size * _INITIAL_ENTRIES

            self._header = [_MAGIC, index_at, _INITIAL_ENTRIES, names_at,
                            _INITIAL_NAME_BLOCKS, _version(SCHEMA_VERSION),
                            _version(GSD_VERSION), f"asestiff {_package.__version__}".encode(),
                            b"hoomd", b""]
            self._fd.write(_HEADER.pack(*self._header))
            self._fd.write(b"\0" * (_ENTRY.size * _INITIAL_ENTRIES
                                    + _NAME_BLOCK * _INITIAL_NAME_BLOCKS))
            self._entries, self.names, self.frames = [], [], 0
            self._fd.flush()
        self._pending = {}

    def write_chunk(self, name, data):
        data = np.ascontiguousarray(data)
        if data.dtype not in _TYPES:
            raise ValueError(f"{name}: GSD stores no {data.dtype} arrays")
        if data.ndim not in (1, 2):
            raise ValueError(f"{name}: a chunk is a 1D or 2D array, got shape {data.shape}")
        self._pending[name] = data

    def end_frame(self):
        fd = self._fd
        fd.seek(0, 2)
        new = []
        for name, data in self._pending.items():
            if data.size == 0:
                continue  # e.g. bonds/group of a network without bonds: bonds/N = 0 says it
            if name not in self.names:
                self.names.append(name)
            rows = data.shape[0]
            cols = 1 if data.ndim == 1 else data.shape[1]
            location = fd.tell()
            fd.write(data.astype(data.dtype.newbyteorder("<"), copy=False).tobytes())
            new.append((self.frames, rows, location, cols, self.names.index(name),
                        _TYPES[data.dtype], 0))
        new.sort(key=lambda e: e[4])  # GSD 2 sorts the index by (frame, id)
        self._write_names()
        self._write_entries(new)
        fd.seek(0)
        fd.write(_HEADER.pack(*self._header))
        fd.flush()
        self._pending = {}
        self.frames += 1

    def _write_names(self):
        blob = b"".join(n.encode() + b"\0" for n in self.names)
        blocks = self._header[4]
        fd = self._fd
        if len(blob) + 1 > blocks * _NAME_BLOCK:  # one NUL must remain: the end of the list
            while len(blob) + 1 > blocks * _NAME_BLOCK:
                blocks *= 2
            fd.seek(0, 2)
            self._header[3], self._header[4] = fd.tell(), blocks
        fd.seek(self._header[3])
        fd.write(blob.ljust(blocks * _NAME_BLOCK, b"\0"))

    def _write_entries(self, new):
        fd = self._fd
        used = len(self._entries)
        allocated = self._header[2]
        self._entries.extend(new)
        if len(self._entries) >= allocated:  # a zero entry must end the index
            while len(self._entries) >= allocated:
                allocated *= 2
            fd.seek(0, 2)
            self._header[1], self._header[2] = fd.tell(), allocated
            fd.write(b"".join(_ENTRY.pack(*e) for e in self._entries))
            fd.write(b"\0" * (_ENTRY.size * (allocated - len(self._entries))))
        else:
            fd.seek(self._header[1] + _ENTRY.size * used)
            fd.write(b"".join(_ENTRY.pack(*e) for e in new))

    def close(self):
        if self._fd is not None:
            self._fd.close()
            self._fd = None


def read_gsd(path):
    """The frames of a GSD file, each a dict of chunk name → array.

    A small reader for the files :class:`GSDWriter` writes (GSD 2.x, any
    schema); chunks absent from a frame are absent from its dict (HOOMD's
    rule that they default to frame 0 is not applied). ``types`` chunks are
    decoded to lists of str.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    list of dict
    """
    with open(path, "rb") as fd:
        _, entries, names = _read_layout(fd)
        frames = []
        for frame, rows, location, cols, name_id, type_code, _ in entries:
            while len(frames) <= frame:
                frames.append({})
            dtype = _DTYPES[type_code]
            fd.seek(location)
            raw = fd.read(rows * cols * dtype.itemsize)
            data = np.frombuffer(raw, dtype=dtype.newbyteorder("<")).astype(dtype)
            name = names[name_id]
            if name.endswith("/types"):
                data = [bytes(row).rstrip(b"\0").decode()
                        for row in data.reshape(rows, cols).view(np.uint8)]
            elif cols > 1:
                data = data.reshape(rows, cols)
            frames[frame][name] = data
    return frames


class GSDWriter:
    """Frames of a rope-model or fiber-network run as a GSD file for OVITO.

    Parameters
    ----------
    path : str or path-like
        Output file (``*.gsd``); an existing file is overwritten unless ``append``.
    atoms : ase.Atoms
        The atoms whose state :meth:`write` records, with a ``RopeCalculator``
        or ``FiberCalculator``.
    append : bool
        Add frames to an existing file written by this writer (a resumed run).

    Examples
    --------
    >>> with GSDWriter("run.gsd", atoms) as gsd:                  # doctest: +SKIP
    ...     for eps in (-0.01, -0.02):
    ...         path.strain(eps); path.relax(fmax=1e-10)
    ...         gsd.write(info={"eps": eps})
    """

    def __init__(self, path, atoms, *, append=False):
        path = Path(path)
        if path.suffix.lower() != ".gsd":
            raise ValueError(f"path must end in .gsd, got {str(path)!r}")
        if not isinstance(atoms, Atoms):
            raise ValueError(f"atoms must be an ase.Atoms, got {type(atoms).__name__}")
        _model(atoms)
        self.path = path
        self.atoms = atoms
        self._file = _GSDFile(path, append=bool(append))

    @property
    def frames(self):
        """Frames in the file (those of an appended file included)."""
        return self._file.frames

    def write(self, atoms=None, info=None):
        """Append one frame of ``atoms`` (default: the writer's atoms); returns its chunks.

        Parameters
        ----------
        atoms : ase.Atoms, optional
            State to record (same model as the writer's atoms).
        info : dict, optional
            Per-frame scalars (numbers or booleans), written as ``log/<key>``.
        """
        if self._file._fd is None:
            raise ValueError(f"GSD file {str(self.path)!r} is closed")
        chunks = frame_chunks(self.atoms if atoms is None else atoms, info,
                              step=self._file.frames)
        for name, data in chunks.items():
            self._file.write_chunk(name, data)
        self._file.end_frame()
        return chunks

    @property
    def closed(self):
        return self._file._fd is None

    def close(self):
        """Close the file (again: nothing)."""
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self):
        return f"GSDWriter({str(self.path)!r}, frames={self.frames})"


def write_gsd(path, images, info=None):
    """Write one state or a sequence of states to a GSD file (:class:`GSDWriter`).

    Parameters
    ----------
    path : str or path-like
    images : ase.Atoms or sequence of ase.Atoms
        Each with its calculator (a copy ``frame = atoms.copy(); frame.calc =
        atoms.calc`` shares the topology).
    info : dict or sequence of dict, optional
        Per-frame scalars, one dict for all frames or one per frame.

    Returns
    -------
    pathlib.Path
    """
    images = [images] if isinstance(images, Atoms) else list(images)
    if not images:
        raise ValueError("images: no states to write")
    infos = list(info) if isinstance(info, (list, tuple)) else [info] * len(images)
    if len(infos) != len(images):
        raise ValueError(f"info: need one dict per image ({len(images)}), got {len(infos)}")
    with GSDWriter(path, images[0]) as writer:
        for atoms, extra in zip(images, infos):
            writer.write(atoms, extra)
    return Path(path)
