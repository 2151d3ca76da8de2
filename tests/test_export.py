"""GSD export for OVITO: what a frame carries, read back by a parser of its own (no ovito).

The file layer is parsed here from its specification (GSD 2.0: a 256-byte
header, an index of 32-byte entries sorted by (frame, name id) and ended by a
zero location, a list of NUL-terminated names), independently of
:func:`asestiff.export.read_gsd`. The optional tests read the same files with
the ``gsd`` package and with OVITO, and render one with OVITO's software
renderer; they are skipped where those packages are absent.
"""

import struct

import numpy as np
import pytest
from ase import Atoms

from asestiff import (FiberCalculator, RigidBodyFilter, UniaxialCompression, apply_strain,
                      fiber_network, rope_packing)
from asestiff.export import GSDWriter, POINT_DIAMETER, read_gsd, write_gsd
from asestiff.protocols import rope_tensions
from asestiff.trajectory import TrajectoryWriter, per_atom_arrays
from test_trajectory import deformed_fiber, deformed_rope
from test_trajectory import sample as trajectory_sample

#: Positions and the box are single precision in the file (HOOMD's schema):
#: 2^-24 of a box of side ≤ 16.
FLOAT32_ATOL = 2e-6
GSD_TYPES = {1: "<u1", 2: "<u2", 3: "<u4", 4: "<u8", 5: "<i1", 6: "<i2", 7: "<i4", 8: "<i8",
             9: "<f4", 10: "<f8"}


def parse_gsd(path):
    """(header dict, frames: list of {name: array}) of a GSD 2.x file, checking its layout."""
    raw = open(path, "rb").read()
    magic, index_at, n_index, names_at, n_name_blocks, schema_v, gsd_v, app, schema, _ = \
        struct.unpack_from("<QQQQQII64s64s80s", raw, 0)
    assert magic == 0x65DF65DF65DF65DF and gsd_v >> 16 == 2
    header = dict(schema=schema.rstrip(b"\0").decode(), schema_version=(schema_v >> 16,
                  schema_v & 0xFFFF), application=app.rstrip(b"\0").decode())
    block = raw[names_at:names_at + 64 * n_name_blocks]
    assert len(block) == 64 * n_name_blocks and block[-1] == 0
    names = block.split(b"\0")
    names = [n.decode() for n in names[:names.index(b"")]]
    frames, last = [], None
    for k in range(n_index):
        frame, n, location, m, name_id, type_code, flags = struct.unpack_from(
            "<QQqIHBB", raw, index_at + 32 * k)
        if location == 0:
            assert all(raw[index_at + 32 * j:index_at + 32 * (j + 1)] == bytes(32)
                       for j in range(k, n_index))
            break
        assert flags == 0 and m >= 1 and frame < n_index and name_id < len(names)
        assert last is None or (frame, name_id) > last  # GSD 2 sorts the index
        last = (frame, name_id)
        dtype = np.dtype(GSD_TYPES[type_code])
        data = np.frombuffer(raw, dtype, n * m, location)
        while len(frames) <= frame:
            frames.append({})
        frames[frame][names[name_id]] = data.reshape(n, m) if m > 1 else data
    return header, frames


def types(chunk):
    return [bytes(row.view(np.uint8)).rstrip(b"\0").decode() for row in chunk]


def deformed(model, dim):
    """The deformed samples of test_trajectory.py (ropes stretched, contacts, sheared)."""
    return (deformed_rope if model == "rope" else deformed_fiber)(dim)


sample = trajectory_sample  # the same four states as test_trajectory.py


def bond_vectors(atoms):
    """The calculator's bond (rope) vectors x_j − x_i + shift·cell, (M, dim)."""
    calc = atoms.calc
    dim = 3 if atoms.pbc[2] else 2
    if hasattr(calc, "ropes"):
        pairs, shifts = calc.ropes, calc.rope_shifts(atoms)
    else:
        pairs, shifts = calc.bonds, calc.bond_shifts(atoms)
    h = atoms.cell.array[:dim, :dim]
    return ((atoms.positions[pairs[:, 1]] - atoms.positions[pairs[:, 0]])[:, :dim]
            + shifts[:, :dim] @ h)


def box_cell(box, dim):
    lx, ly, lz, xy, xz, yz = np.asarray(box, dtype=float)
    cell = np.array([[lx, 0, 0], [xy * ly, ly, 0], [xz * lz, yz * lz, lz]])
    return cell


def test_frames_carry_particles_bonds_and_tensions(sample, tmp_path):
    model, dim, atoms = sample
    path = tmp_path / "run.gsd"
    with GSDWriter(path, atoms) as gsd:
        gsd.write(info={"eps": -0.05})
        gsd.write(info={"eps": -0.05, "converged": True})
    header, frames = parse_gsd(path)
    assert header["schema"] == "hoomd" and header["schema_version"] == (1, 4)
    assert header["application"].startswith("asestiff")
    assert len(frames) == 2
    f = frames[1]
    calc = atoms.calc
    n = len(atoms)
    assert f["configuration/step"][0] == 1 and f["configuration/dimensions"][0] == dim
    assert f["particles/N"][0] == n
    # The box is the cell (asestiff's cells are already in HOOMD's frame).
    cell = box_cell(f["configuration/box"], dim)
    np.testing.assert_allclose(cell, atoms.cell.array, atol=FLOAT32_ATOL)
    # Positions: the atoms' own, wrapped into the box centred at 0.
    h = atoms.cell.array[:dim, :dim]
    x = f["particles/position"].astype(float)
    assert np.all(x[:, 2] == 0) if dim == 2 else True
    frac = x[:, :dim] @ np.linalg.inv(h)
    assert np.all((frac >= -0.5 - 1e-6) & (frac <= 0.5 + 1e-6))
    lattice = (atoms.positions[:, :dim] - x[:, :dim]) @ np.linalg.inv(h)
    np.testing.assert_allclose(lattice - 0.5, np.round(lattice - 0.5), atol=1e-5)
    # Bonds: the calculator's list, with its tension and stretch at full precision.
    pairs = calc.ropes if model == "rope" else calc.bonds
    np.testing.assert_array_equal(f["bonds/group"], pairs)
    assert f["bonds/N"][0] == len(pairs) and np.all(f["bonds/typeid"] == 0)
    if model == "rope":
        stretch, tension, _ = rope_tensions(atoms)
        assert types(f["bonds/types"]) == ["rope"]
        assert types(f["particles/types"]) == (["r1", "r1.4"] if dim == 2 else ["r1"])
        np.testing.assert_array_equal(f["particles/diameter"], (2 * calc.radii).astype(np.float32))
        np.testing.assert_array_equal(f["log/particles/radius"], calc.radii)
        assert tension.max() > 0 and "log/particles/body" not in f
    else:
        length, tension = calc.bond_tensions(atoms)
        stretch = length / calc.rest_lengths
        assert types(f["bonds/types"]) == ["fiber"]
        assert types(f["particles/types"]) == ["node", "merged", "anchor", "centre"]
        np.testing.assert_array_equal(f["particles/typeid"], atoms.arrays["kind"])
        np.testing.assert_array_equal(f["log/particles/body"], atoms.arrays["body"])
        np.testing.assert_array_equal(f["log/particles/kind"], atoms.arrays["kind"])
        centres = calc.inclusions["centres"]
        np.testing.assert_array_equal(f["log/particles/radius"][centres], 2.0)
        diameter = np.full(n, POINT_DIAMETER, np.float32)
        diameter[centres] = 4.0
        np.testing.assert_array_equal(f["particles/diameter"], diameter)
        assert tension.min() < 0 < tension.max()
    np.testing.assert_array_equal(f["log/bonds/tension"], tension)
    np.testing.assert_array_equal(f["log/bonds/stretch"], stretch)
    np.testing.assert_array_equal(f["log/particles/tension"], per_atom_arrays(atoms)["tension"])
    # Per-frame scalars: the info, the energies, the sample's numbers.
    assert f["log/eps"][0] == -0.05 and f["log/converged"][0] == 1.0
    assert "log/converged" not in frames[0]
    assert f["log/energy"][0] == atoms.get_potential_energy()
    assert f["log/phi0"][0] == atoms.info["phi0"]
    # What OVITO draws: the wrapped ends joined across the bond's periodic image.
    image = f["log/bonds/Periodic Image"]
    assert image.dtype == np.int32 and image.shape == (len(pairs), 3)
    assert np.all(image[:, 2] == 0) if dim == 2 else True
    drawn = (x[pairs[:, 1]] - x[pairs[:, 0]])[:, :dim] + image[:, :dim] @ h
    np.testing.assert_allclose(drawn, bond_vectors(atoms), atol=4 * FLOAT32_ATOL)
    # asestiff's own reader gives the same chunks
    mine = read_gsd(path)
    assert mine[1].keys() == f.keys()
    for name, value in f.items():
        if name.endswith("/types"):
            assert mine[1][name] == types(value)
        else:
            np.testing.assert_array_equal(mine[1][name], value, err_msg=name)


def test_trajectory_writer_appends_gsd_frames(tmp_path):
    """TrajectoryWriter writes .gsd through GSDWriter; a resumed run appends; many frames
    and new names move the index and the name list (they outgrow their first blocks)."""
    atoms = rope_packing(2, 20, 0.5, seed=0)
    path = tmp_path / "run.gsd"
    for k in range(3):
        with TrajectoryWriter(path, atoms, append=k > 0) as traj:
            for j in range(25):  # 25 × 3 frames × ~20 chunks > the first 128 index entries
                traj.write(info={"step_k": k, "j": j, f"extra_{k}_{j % 9}_name_long": 1.0})
            assert traj.frames == 25
    _, frames = parse_gsd(path)
    assert len(frames) == 75
    assert [int(f["configuration/step"][0]) for f in frames] == list(range(75))
    assert [f["log/step_k"][0] for f in frames] == [k for k in range(3) for _ in range(25)]
    with pytest.raises(ValueError, match="ASE reads no GSD"):
        from asestiff.trajectory import read_trajectory

        read_trajectory(path)


def test_compression_trajectory_as_gsd_starts_at_eps_0(tmp_path):
    atoms = rope_packing(2, 40, 0.7, seed=0)
    positions0, cell0 = atoms.positions.copy(), atoms.cell.array.copy()
    path = tmp_path / "c.gsd"
    comp = UniaxialCompression(atoms, d_eps=-0.05, eps_max=-0.15, coarsen=1,
                               trajectory=str(path)).run()
    _, frames = parse_gsd(path)
    eps = [f["log/eps"][0] for f in frames]
    assert eps == [0.0] + list(comp.steps["eps"])
    assert frames[0]["log/energy"][0] == 0.0 and frames[0]["log/energy_density"][0] == 0.0
    np.testing.assert_allclose(box_cell(frames[0]["configuration/box"], 2)[:2, :2],
                               cell0[:2, :2], atol=FLOAT32_ATOL)
    # the box shrinks along y with the strain, and frame 0's positions are the sample's
    lengths = [box_cell(f["configuration/box"], 2)[1, 1] for f in frames]
    assert np.all(np.diff(lengths) < 0)
    h = cell0[:2, :2]
    lattice = (positions0[:, :2] - frames[0]["particles/position"][:, :2]) @ np.linalg.inv(h)
    np.testing.assert_allclose(lattice - 0.5, np.round(lattice - 0.5), atol=1e-5)


def two_atom_network(length):
    """Two nodes in a 3D box of side 4 with one bond of the given length along x."""
    atoms = Atoms("H2", positions=[[0.5, 2, 2], [0.5 + length, 2, 2]], cell=np.eye(3) * 4.0,
                  pbc=True)
    atoms.calc = FiberCalculator(np.array([[0, 1]]), np.array([length]), np.zeros((1, 3), int))
    return atoms


@pytest.mark.parametrize("length", [1.9, 2.1, 5.0])
def test_bonds_longer_than_half_the_cell_keep_their_image(length, tmp_path):
    """The minimum image of a bond of 2.1 in a box of 4 is −1.9; its image chunk says +2.1."""
    atoms = two_atom_network(length)
    _, (frame,) = parse_gsd(write_gsd(tmp_path / "two.gsd", atoms))
    x = frame["particles/position"].astype(float)
    drawn = x[1] - x[0] + frame["log/bonds/Periodic Image"][0] @ atoms.cell.array
    np.testing.assert_allclose(drawn, [length, 0, 0], atol=FLOAT32_ATOL)


def test_bad_input(tmp_path):
    atoms = rope_packing(2, 20, 0.5, seed=0)
    with pytest.raises(ValueError, match=".gsd"):
        GSDWriter(tmp_path / "run.xyz", atoms)
    with pytest.raises(ValueError, match="atoms"):
        GSDWriter(tmp_path / "run.gsd", "atoms")
    bare = atoms.copy()
    with pytest.raises(ValueError, match="calculator"):
        GSDWriter(tmp_path / "run.gsd", bare)
    with GSDWriter(tmp_path / "run.gsd", atoms) as gsd:
        with pytest.raises(ValueError, match="info"):
            gsd.write(info={"label": "coarse"})
    with pytest.raises(ValueError, match="closed"):
        gsd.write()
    with pytest.raises(ValueError, match="images"):
        write_gsd(tmp_path / "none.gsd", [])
    (tmp_path / "text.gsd").write_text("not a gsd file" * 40)
    with pytest.raises(ValueError, match="not a GSD file"):
        read_gsd(tmp_path / "text.gsd")


def test_the_gsd_package_reads_it(sample, tmp_path):
    hoomd = pytest.importorskip("gsd.hoomd")
    model, dim, atoms = sample
    path = write_gsd(tmp_path / "run.gsd", [atoms, atoms], info=[{"eps": 0.0}, {"eps": -0.05}])
    with hoomd.open(str(path), "r") as traj:
        assert len(traj) == 2
        frame = traj[1]
        assert frame.particles.N == len(atoms) and frame.configuration.dimensions == dim
        np.testing.assert_array_equal(frame.bonds.group,
                                      atoms.calc.ropes if model == "rope" else atoms.calc.bonds)
        assert frame.log["eps"][0] == -0.05
        assert "bonds/tension" in frame.log and "particles/radius" in frame.log


def test_ovito_reads_and_renders_it(tmp_path):
    """OVITO loads particles, bonds and their properties, and renders the composite headlessly
    with its software (Tachyon) renderer."""
    ovito_io = pytest.importorskip("ovito.io")
    from ovito.modifiers import ColorCodingModifier
    from ovito.vis import TachyonRenderer, Viewport

    atoms = deformed("fiber", 3)
    path = write_gsd(tmp_path / "composite.gsd", [atoms, atoms],
                     info=[{"eps": 0.0}, {"eps": -0.05}])
    pipeline = ovito_io.import_file(str(path))
    assert pipeline.source.num_frames == 2
    data = pipeline.compute(1)
    bonds = data.particles.bonds
    np.testing.assert_array_equal(bonds["Topology"], atoms.calc.bonds)
    np.testing.assert_array_equal(bonds["tension"], atoms.calc.bond_tensions(atoms)[1])
    # every bond drawn as the calculator sees it (OVITO takes the image chunk)
    x = np.asarray(data.particles.positions)
    drawn = (x[atoms.calc.bonds[:, 1]] - x[atoms.calc.bonds[:, 0]]
             + np.asarray(bonds["Periodic Image"]) @ np.asarray(data.cell[:, :3]).T)
    np.testing.assert_allclose(drawn, bond_vectors(atoms), atol=4 * FLOAT32_ATOL)
    assert "stretch" in bonds
    assert {"body", "radius", "kind", "tension"} <= set(data.particles.keys())
    centres = atoms.calc.inclusions["centres"]
    np.testing.assert_allclose(np.asarray(data.particles["Radius"])[centres], 2.0)
    assert data.attributes["eps"] == -0.05
    # ... also a bond longer than half the cell, which OVITO alone would draw as −1.9
    two = ovito_io.import_file(str(write_gsd(tmp_path / "two.gsd", two_atom_network(2.1))))
    two = two.compute()
    drawn = (two.particles.positions[1] - two.particles.positions[0]
             + np.asarray(two.cell[:, :3]) @ np.asarray(two.particles.bonds["Periodic Image"])[0])
    np.testing.assert_allclose(drawn, [2.1, 0, 0], atol=FLOAT32_ATOL)
    pipeline.modifiers.append(ColorCodingModifier(property="tension", operate_on="bonds"))
    pipeline.add_to_scene()
    try:
        data.particles.bonds.vis.width = 0.08
        vp = Viewport(type=Viewport.Type.Front)
        vp.zoom_all()
        image = tmp_path / "composite.png"
        try:
            vp.render_image(size=(320, 320), filename=str(image), renderer=TachyonRenderer())
        except RuntimeError as exc:
            if "Vulkan" in str(exc):  # OVITO >= 3.12 needs a Vulkan loader even for Tachyon
                pytest.skip(f"OVITO cannot render here: {str(exc).splitlines()[0]}")
            raise
    finally:
        pipeline.remove_from_scene()
    from PIL import Image

    pixels = np.asarray(Image.open(image).convert("RGB"), dtype=float)
    assert pixels.shape == (320, 320, 3)
    # not blank: many pixels differ from the white background, in several colours
    drawn = np.any(pixels < 240, axis=2)
    assert drawn.mean() > 0.2
    assert len(np.unique((pixels[drawn] // 32).astype(int), axis=0)) > 5


def test_a_rheology_callback_writes_its_steps(tmp_path):
    """README: Rheology works on a copy; its callback writes each step of a branch."""
    from asestiff import Rheology

    atoms = fiber_network(z=4, phi0=0.3, L=6, dim=3, seed=0)
    path = tmp_path / "compression.gsd"
    with GSDWriter(path, atoms) as traj:
        rheo = Rheology(atoms, branch="compression", d_eps=0.05, eps_min=-0.1,
                        method="hessian",
                        callback=lambda branch, rec, p: traj.write(p.atoms,
                                                                   info={"eps": rec["eps"]}))
        rheo.run()
    _, frames = parse_gsd(path)
    # one frame per step the callback saw (ε = 0 included), in the order run
    assert sorted(f["log/eps"][0] for f in frames) == sorted(r["eps"] for r in rheo.steps)
    assert frames[-1]["log/eps"][0] == -0.1
    assert frames[-1]["bonds/N"][0] == len(atoms.calc.bonds)
