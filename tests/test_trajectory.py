"""Trajectories: what survives a write and read in both formats, and the sizes ase gui draws.

Small seeded samples of both models, deformed affinely (no relaxation) so that
energies, forces, stresses and tensions are all non-zero.
"""

import warnings

import ase.io
import numpy as np
import pytest
from ase.gui.images import Images

from asestiff import RigidBodyFilter, apply_strain, fiber_network, rope_packing
from asestiff.protocols import rope_tensions
from asestiff.trajectory import (TrajectoryWriter, gui_symbols, per_atom_arrays, read_trajectory,
                                 trajectory_frame)

#: Results pass through text (extxyz writes 16 significant digits) or binary (.traj).
RESULTS_RTOL = 1e-12
#: ase gui draws covalent_radii[Z] × 0.89: the nearest elements to radii 1, 1.4 and 2
#: (Si, Ti, Ra) are within 2 %.
GUI_RTOL = 0.02
FORMATS = ["extxyz", "traj"]


def deformed_rope(dim):
    atoms = rope_packing(dim, 30, 0.6, seed=1)
    apply_strain(atoms, -0.05, gamma=0.2)  # stretches some ropes, pushes some particles together
    return atoms


def deformed_fiber(dim):
    atoms = (fiber_network(z=4, phi0=0.3, L=8, dim=3, seed=0) if dim == 3
             else fiber_network(z=3, phi0=0.3, L=10, dim=2, seed=0))
    RigidBodyFilter(atoms).apply_strain(-0.05, gamma=0.1)
    return atoms


@pytest.fixture(scope="module", params=[("rope", 2), ("rope", 3), ("fiber", 2), ("fiber", 3)],
                ids=lambda p: f"{p[0]}-{p[1]}D")
def sample(request):
    model, dim = request.param
    return model, dim, (deformed_rope if model == "rope" else deformed_fiber)(dim)


def write_two_frames(path, atoms, **kwargs):
    """Frame 0 at the given state, frame 1 after a further affine step; returns the states."""
    states = []
    with TrajectoryWriter(path, atoms, **kwargs) as traj:
        for k, eps in enumerate((-0.05, -0.08)):
            if k:
                if "body" in atoms.arrays:
                    RigidBodyFilter(atoms).apply_strain(eps, gamma=0.1)
                else:
                    apply_strain(atoms, eps, gamma=0.2)
            traj.write(info=dict(eps=eps, step=k, label="coarse"))
            states.append(dict(positions=atoms.positions.copy(), cell=atoms.cell.array.copy(),
                               energy=atoms.get_potential_energy(), forces=atoms.get_forces(),
                               stress=atoms.get_stress(), arrays=per_atom_arrays(atoms),
                               parts={k: v for k, v in atoms.calc.results.items()
                                      if k.startswith("energy_")}))
        assert traj.frames == 2
    assert traj.closed
    return states


@pytest.mark.parametrize("fmt", FORMATS)
def test_frames_keep_results_info_and_arrays(sample, fmt, tmp_path):
    model, dim, atoms = sample
    atoms = atoms.copy()
    atoms.calc = sample[2].calc
    path = tmp_path / f"run.{fmt}"
    states = write_two_frames(path, atoms)
    frames = ase.io.read(str(path), ":")
    assert len(frames) == 2
    names = {"rope": ["radii", "tension"],
             "fiber": ["radius", "body", "kind", "tension", "tension_abs"]}[model]
    for frame, state, eps in zip(frames, states, (-0.05, -0.08)):
        # Full float64 precision, also in extxyz (ase.io.write would round to 1e-8).
        np.testing.assert_allclose(frame.positions, state["positions"], rtol=1e-15, atol=1e-14)
        np.testing.assert_allclose(frame.cell.array, state["cell"], rtol=1e-15)
        assert frame.get_potential_energy() == pytest.approx(state["energy"], rel=RESULTS_RTOL)
        np.testing.assert_allclose(frame.get_forces(), state["forces"], rtol=RESULTS_RTOL,
                                   atol=RESULTS_RTOL * np.abs(state["forces"]).max())
        np.testing.assert_allclose(frame.get_stress(), state["stress"], rtol=RESULTS_RTOL,
                                   atol=RESULTS_RTOL * np.abs(state["stress"]).max())
        assert frame.info["eps"] == eps and frame.info["label"] == "coarse"
        parts = {k: frame.info[k] for k in state["parts"]}
        assert len(parts) == (2 if model == "rope" else 3)
        assert sum(parts.values()) == pytest.approx(state["energy"], rel=1e-9)
        # ase.io.read: extxyz keeps the arrays, .traj carries them in info['arrays'].
        stored = frame.arrays if fmt == "extxyz" else frame.info["arrays"]
        for name in names:
            np.testing.assert_allclose(stored[name], state["arrays"][name], rtol=RESULTS_RTOL,
                                       atol=1e-300)
        if fmt == "traj":  # ase gui colours by tension through the charges
            np.testing.assert_allclose(frame.get_initial_charges(), state["arrays"]["tension"],
                                       rtol=RESULTS_RTOL, atol=1e-300)
    # read_trajectory: the same arrays in atoms.arrays for both formats, and the
    # frames' results kept (dropping the charges must not discard them).
    for frame, state in zip(read_trajectory(path), states):
        assert "arrays" not in frame.info and "initial_charges" not in frame.arrays
        for name in names:
            np.testing.assert_allclose(frame.arrays[name], state["arrays"][name],
                                       rtol=RESULTS_RTOL, atol=1e-300)
        assert frame.get_potential_energy() == pytest.approx(state["energy"], rel=RESULTS_RTOL)
        np.testing.assert_allclose(frame.get_forces(), state["forces"], rtol=RESULTS_RTOL,
                                   atol=RESULTS_RTOL * np.abs(state["forces"]).max())
        np.testing.assert_allclose(frame.get_stress(), state["stress"], rtol=RESULTS_RTOL,
                                   atol=RESULTS_RTOL * np.abs(state["stress"]).max())
    assert read_trajectory(path, -1).info["step"] == 1


def test_per_atom_tensions(sample):
    model, dim, atoms = sample
    arrays = per_atom_arrays(atoms)
    if model == "rope":
        np.testing.assert_array_equal(arrays["tension"], rope_tensions(atoms)[2])
        assert np.all(arrays["tension"] >= 0) and arrays["tension"].max() > 0
        np.testing.assert_array_equal(arrays["radii"], atoms.calc.radii)
        return
    _, f = atoms.calc.bond_tensions(atoms)
    assert np.any(f > 0) and np.any(f < 0)
    signed = np.zeros(len(atoms))
    magnitude = np.zeros(len(atoms))
    for (i, j), fb in zip(atoms.calc.bonds, f):  # the slow way
        signed[[i, j]] += fb
        magnitude[[i, j]] += abs(fb)
    np.testing.assert_allclose(arrays["tension"], signed, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(arrays["tension_abs"], magnitude, rtol=1e-12, atol=1e-15)
    centres = atoms.calc.inclusions["centres"]
    assert np.all(arrays["tension_abs"][centres] == 0)
    np.testing.assert_array_equal(arrays["body"], atoms.arrays["body"])


@pytest.mark.parametrize("fmt", FORMATS)
def test_ase_gui_draws_true_sizes(sample, fmt, tmp_path):
    model, dim, atoms = sample
    path = tmp_path / f"run.{fmt}"
    with TrajectoryWriter(path, atoms) as traj:
        traj.write()
    images = Images()
    images.initialize(ase.io.read(str(path), ":"))
    drawn = images.get_radii(images[0])
    if model == "rope":
        true = atoms.calc.radii
        assert set(np.unique(true)) == ({1.0, 1.4} if dim == 2 else {1.0})
        np.testing.assert_allclose(drawn, true, rtol=GUI_RTOL)
        if dim == 2:  # the two sizes stay apart: each small disk is drawn smaller than each large
            assert drawn[true == 1.0].max() < drawn[true == 1.4].min()
    else:
        centres = atoms.calc.inclusions["centres"]
        np.testing.assert_allclose(drawn[centres], 2.0, rtol=GUI_RTOL)
        points = np.ones(len(atoms), bool)
        points[centres] = False
        assert drawn[points].max() < 0.3  # nodes and anchors: small dots
        kind = atoms.arrays["kind"]
        # free nodes and anchors get different colours (elements)
        assert len({images[0].numbers[k] for k in np.flatnonzero(kind == 0)}) == 1
        assert (set(images[0].numbers[kind == 0]) & set(images[0].numbers[kind == 2])) == set()


def test_gui_sizes_off_keeps_the_symbols(tmp_path):
    atoms = deformed_fiber(2)
    display = atoms.get_chemical_symbols()  # the builder's display symbols
    # with gui_sizes the frames get them whatever symbols the atoms carry now
    atoms.set_chemical_symbols(["C"] * len(atoms))
    frame = trajectory_frame(atoms, gui_sizes=False)
    assert frame.get_chemical_symbols() == atoms.get_chemical_symbols()
    assert trajectory_frame(atoms).get_chemical_symbols() == display


def test_gui_symbols():
    symbols, drawn = gui_symbols([1.0, 1.4, 2.0, 0.0, 0.0], points=["H", "X"] * 2 + ["He"])
    assert symbols == ["Si", "Ti", "Ra", "X", "He"]
    np.testing.assert_allclose(drawn[:3], [1.0, 1.4, 2.0], rtol=GUI_RTOL)
    with pytest.warns(UserWarning, match="ase gui cannot draw radius 5"):
        gui_symbols([5.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gui_symbols([0.5, 1.0, 1.4, 2.0])
    with pytest.raises(ValueError, match="radii"):
        gui_symbols([-1.0])
    with pytest.raises(ValueError, match="radii"):
        gui_symbols([np.nan])


def test_writer_rejects_bad_input(tmp_path):
    atoms = deformed_rope(2)
    with pytest.raises(ValueError, match="trajectory"):
        TrajectoryWriter(tmp_path / "run.pdb", atoms)
    with pytest.raises(ValueError, match="atoms"):
        TrajectoryWriter(tmp_path / "run.traj", "not atoms")
    traj = TrajectoryWriter(tmp_path / "run.extxyz", atoms)
    with pytest.raises(ValueError, match="info"):
        traj.write(info=dict(cell=np.eye(3)))
    traj.close()
    traj.close()  # twice: nothing
    with pytest.raises(ValueError, match="closed"):
        traj.write()
    assert "run.extxyz" in repr(traj)


def test_atoms_info_that_no_format_keeps_is_left_out(tmp_path):
    """rope_packing's info holds a dict and a (3, 3) reference cell: only scalars are written."""
    atoms = deformed_rope(3)
    assert isinstance(atoms.info["reference_cell"], np.ndarray)
    for fmt in FORMATS:
        path = tmp_path / f"run.{fmt}"
        with TrajectoryWriter(path, atoms) as traj:
            traj.write()
        frame = ase.io.read(str(path))
        assert "reference_cell" not in frame.info and "packing" not in frame.info
        assert frame.info["phi0"] == atoms.info["phi0"]


def test_append_continues_a_trajectory(tmp_path):
    """A resumed run adds frames to its trajectory instead of starting it anew."""
    from ase.io import read

    from asestiff import rope_packing
    from asestiff.trajectory import TrajectoryWriter

    atoms = rope_packing(2, 20, 0.5, 0)
    for suffix in (".extxyz", ".traj"):
        path = tmp_path / f"run{suffix}"
        for k in range(3):
            with TrajectoryWriter(path, atoms, append=k > 0) as writer:
                writer.write(info={"step": k})
        frames = read(path, ":")
        assert [f.info["step"] for f in frames] == [0, 1, 2]
