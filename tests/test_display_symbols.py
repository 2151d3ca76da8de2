"""Display symbols on the built atoms: any writer shows true sizes in ase gui; the models
ignore them.

asestiff 0.7 gave the builders' atoms X (rope model) and C/O/Au (fiber network)
symbols, so that only :class:`asestiff.trajectory.TrajectoryWriter` frames had
true sizes: ``ase.io.write`` or an ``ase.db`` row showed tiny X dots, and
inclusion centres as small Au dots hidden behind O anchors.
"""

import ase.db
import ase.io
import numpy as np
import pytest
from ase.gui.images import Images

from asestiff import RigidBodyFilter, apply_strain, fiber_network, packing_network, rope_packing
from asestiff.structures import random_packing
from asestiff.protocols.compression import sample_digest

#: ase gui draws covalent_radii[Z] × 0.89: the nearest elements to radii 1, 1.4 and 2
#: (Si, Ti, Ra) are within 2 %.
GUI_RTOL = 0.02


def drawn_radii(path, index=-1):
    """The radii ase gui draws for a file written by anything."""
    images = Images()
    frames = ase.io.read(str(path), index)
    images.initialize(frames if isinstance(frames, list) else [frames])
    return images.get_radii(images[0])


@pytest.fixture(scope="module")
def rope2d():
    atoms = rope_packing(2, 30, 0.6, seed=1)
    apply_strain(atoms, -0.05, gamma=0.2)  # stretches ropes, pushes particles together
    return atoms


@pytest.fixture(scope="module")
def composite3d():
    atoms = fiber_network(z=4, phi0=0.3, L=8, dim=3, seed=0)
    RigidBodyFilter(atoms).apply_strain(-0.05, gamma=0.1)
    return atoms


@pytest.mark.parametrize("dim", [2, 3])
def test_rope_samples_carry_their_sizes(dim, tmp_path):
    atoms = rope_packing(dim, 24, 0.5, seed=0)
    symbols = np.array(atoms.get_chemical_symbols())
    radii = atoms.calc.radii
    assert set(symbols[radii == 1.0]) == {"Si"}
    if dim == 2:
        assert set(symbols[radii == 1.4]) == {"Ti"}
    path = tmp_path / "plain.xyz"
    ase.io.write(str(path), atoms)  # not the TrajectoryWriter
    np.testing.assert_allclose(drawn_radii(path), radii, rtol=GUI_RTOL)
    # random_packing, the builder below rope_packing, already carries them
    packing = random_packing(dim, 10, 0.3, seed=0)
    np.testing.assert_array_equal(packing.get_chemical_symbols(),
                                  ["Si"] * 5 + ["Ti" if dim == 2 else "Si"] * 5)


def test_a_stored_rope_row_shows_true_sizes(rope2d, tmp_path):
    """ase gui 'asestiff-demo.db@id=1' showed tiny X dots."""
    final = rope2d.copy()  # what run_sample stores: a copy without calculator
    final.calc = None
    with ase.db.connect(str(tmp_path / "rows.db")) as db:
        db.write(final)
    drawn = drawn_radii(f"{tmp_path / 'rows.db'}@id=1")
    np.testing.assert_allclose(drawn, rope2d.calc.radii, rtol=GUI_RTOL)
    assert drawn[rope2d.calc.radii == 1.0].max() < drawn[rope2d.calc.radii == 1.4].min()


def test_composite_written_by_ase_shows_inclusions_at_their_size(composite3d, tmp_path):
    """fiber_network saved with ase.io.write showed the centres as small Au dots."""
    atoms = composite3d
    path = tmp_path / "composite.extxyz"
    ase.io.write(str(path), atoms)
    drawn = drawn_radii(path)
    kind = atoms.arrays["kind"]
    centres = atoms.calc.inclusions["centres"]
    np.testing.assert_allclose(drawn[centres], atoms.info["radius"], rtol=GUI_RTOL)
    assert drawn[kind != 3].max() < 0.3  # nodes and anchors: small dots
    symbols = np.array(atoms.get_chemical_symbols())
    # nodes and anchors in two colours, neither that of the centres
    assert set(symbols[kind == 0]) == {"H"} and set(symbols[kind == 2]) == {"X"}
    assert set(symbols[kind == 3]) == {"Ra"}
    assert set(packing_network(dim=2, L=6, z=3.5, seed=0).get_chemical_symbols()) == {"H"}


@pytest.mark.parametrize("radius, symbol", [(1.0, "Si"), (1.5, "Cm")])
def test_centres_follow_the_inclusion_radius(radius, symbol):
    atoms = fiber_network(z=3, phi0=0.3, L=10, dim=2, seed=0, radius=radius)
    centres = atoms.calc.inclusions["centres"]
    assert len(centres) and set(np.array(atoms.get_chemical_symbols())[centres]) == {symbol}


def _results(atoms):
    calc = atoms.calc
    calc.reset()
    out = {name: np.array(calc.get_property(name, atoms), copy=True)
           for name in calc.implemented_properties if name != "hessian"}
    return out


@pytest.mark.parametrize("model", ["rope", "composite"])
def test_the_models_ignore_the_symbols(model, rope2d, composite3d):
    """Energies, forces, stress and every energy part are bitwise those of other symbols,
    and the sample digest (which keys stored rope-model rows) does not see them."""
    atoms = (rope2d if model == "rope" else composite3d).copy()
    atoms.calc = (rope2d if model == "rope" else composite3d).calc.copy()
    before = _results(atoms)
    digest = sample_digest(atoms) if model == "rope" else None
    symbols = atoms.get_chemical_symbols()
    atoms.set_chemical_symbols(["X"] * len(atoms))
    after = _results(atoms)
    assert before.keys() == after.keys() and {"energy", "forces", "stress"} <= before.keys()
    for name in before:
        np.testing.assert_array_equal(before[name], after[name], err_msg=name)
    if model == "rope":
        assert sample_digest(atoms) == digest
    atoms.set_chemical_symbols(symbols)
