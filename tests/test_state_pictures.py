"""Pictures drawn from a committed state (a GSD file of :mod:`asestiff.export`) are those
drawn from the live state: :func:`asestiff.export.frame_state` inverts the frame's chunks
(cell, positions, bonds, images, tensions, λ_c), :func:`asestiff.plot.snapshot_atoms` and
:func:`asestiff.plot.network_picture` take a frame as they take atoms, and
:func:`asestiff.plot.state_pictures` / ``asestiff plot --db FILE.gsd`` write the files."""

import numpy as np
import pytest
from matplotlib import pyplot as plt

from asestiff import plot
from asestiff.cli import main as cli_main
from asestiff.export import frame_state, read_gsd, write_gsd
from asestiff.plot import figure_source

from test_trajectory import sample as trajectory_sample  # noqa: F401  (fixture)

#: float32 positions: a relative 6e-8 of a box of ~10-16.
ATOL = 5e-6


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def one_frame(tmp_path, atoms, **info):
    return read_gsd(write_gsd(tmp_path / "state.gsd", atoms, info=info or None))[0]


def bond_vectors(positions, cell, bonds, shifts, dim):
    """x_j − x_i + shift @ cell in the system's dim (shifts (M, 2) or (M, 3))."""
    shifts = np.asarray(shifts)[:, :dim]
    return (positions[bonds[:, 1]] - positions[bonds[:, 0]])[:, :dim] + shifts @ cell[:dim, :dim]


def by_gid(ax, gid):
    return [a for a in ax.get_children() if a.get_gid() == gid]


def test_frame_state_inverts_the_chunks(tmp_path, trajectory_sample):
    """Cell, wrapped positions, bond vectors, tensions and scalars come back (sheared,
    compressed cells of both models in 2D and 3D)."""
    model, dim, atoms = trajectory_sample
    state = frame_state(one_frame(tmp_path, atoms, eps=-0.05))
    calc = atoms.calc
    assert state["model"] == model and state["dim"] == dim
    assert state["pbc"].tolist() == [True, True, dim == 3]
    cell = atoms.cell.array
    np.testing.assert_allclose(state["cell"][:dim], cell[:dim], atol=ATOL)
    # Each position is the atom's, wrapped into the cell.
    frac = np.linalg.solve(cell[:dim, :dim].T, (state["positions"] - atoms.positions)[:, :dim].T).T
    np.testing.assert_allclose(frac, np.round(frac), atol=1e-5)
    assert np.all(state["positions"][:, dim:] == 0) if dim == 2 else True
    inside = np.linalg.solve(cell[:dim, :dim].T, state["positions"][:, :dim].T).T
    assert np.all((inside > -1e-6) & (inside < 1 + 1e-6))
    if model == "rope":
        bonds, shifts = calc.ropes, calc.rope_shifts(atoms)
        assert state["info"]["lambda_c"] == calc.lambda_c and state["kind"] is None
        np.testing.assert_allclose(state["radius"], calc.radii, rtol=1e-15)
    else:
        bonds, shifts = calc.bonds, calc.bond_shifts(atoms)
        np.testing.assert_array_equal(state["kind"], atoms.arrays["kind"])
        _, tension = calc.bond_tensions(atoms)
        np.testing.assert_array_equal(state["tension"], tension)
    np.testing.assert_array_equal(state["bonds"], bonds)
    shifts = np.asarray(shifts)
    np.testing.assert_allclose(
        bond_vectors(state["positions"], state["cell"], state["bonds"], state["shifts"], dim),
        bond_vectors(atoms.positions, cell, np.asarray(bonds), shifts, dim), atol=ATOL)
    assert state["info"]["eps"] == -0.05
    assert state["info"]["energy"] == pytest.approx(atoms.get_potential_energy(), rel=1e-15)


def test_frame_state_rejects_a_foreign_frame():
    with pytest.raises(ValueError, match="frame: not a frame asestiff wrote"):
        frame_state({"configuration/box": np.ones(6)})


def test_rope_snapshot_from_a_frame_is_the_live_one(tmp_path):
    """The same ropes taut, with the same stretches, the same particles, at λ_c ≠ 1."""
    from asestiff import rope_packing
    from asestiff.cell import apply_strain

    atoms = rope_packing(3, 30, 0.6, seed=1, lambda_c=1.02)
    apply_strain(atoms, -0.05, gamma=0.2)
    frame = one_frame(tmp_path, atoms, eps=-0.05)
    live, saved = plot.snapshot_atoms(atoms), plot.snapshot_atoms(frame)
    (taut_a,), (taut_b,) = by_gid(live, "taut_ropes"), by_gid(saved, "taut_ropes")
    assert 0 < len(taut_a.get_segments()) < len(atoms.calc.ropes)
    np.testing.assert_allclose(taut_b.get_array(), taut_a.get_array(), rtol=1e-12)
    for gid in ("slack_ropes", "taut_ropes"):
        (a,), (b,) = by_gid(live, gid), by_gid(saved, gid)
        va = np.diff(np.asarray(a.get_segments()), axis=1)
        vb = np.diff(np.asarray(b.get_segments()), axis=1)
        np.testing.assert_allclose(vb, va, atol=ATOL)  # the same rope vectors
    (pa,), (pb,) = by_gid(live, "particles"), by_gid(saved, "particles")
    np.testing.assert_allclose(pb.get_widths(), pa.get_widths())
    with pytest.raises(ValueError, match="not a rope-model sample"):
        from test_trajectory import deformed_fiber
        plot.snapshot_atoms(one_frame(tmp_path, deformed_fiber(2)))


@pytest.mark.parametrize("dim", [2, 3])
def test_network_picture_from_a_frame_is_the_live_one(tmp_path, dim):
    """Every drawn segment with its colour and width, and the inclusions, as from the atoms."""
    from test_trajectory import deformed_fiber

    atoms = deformed_fiber(dim)
    frame = one_frame(tmp_path, atoms, eps=-0.05)

    def drawn(state):
        ax = plot.network_picture(state)
        found = by_gid(ax, "bonds")
        segs = np.concatenate([np.asarray(c.get_segments()) for c in found])
        index = np.concatenate([c.bond_index for c in found])
        colors = np.concatenate([c.get_colors() for c in found])
        widths = np.concatenate([np.broadcast_to(c.get_linewidths(), len(c.get_segments()))
                                 for c in found])
        order = np.lexsort((np.round(segs[:, 0, 1], 3), np.round(segs[:, 0, 0], 3), index))
        disks = by_gid(ax, "inclusions")
        centres = np.concatenate([c.get_offsets() for c in disks])
        radii = np.concatenate([c.get_widths() for c in disks]) / 2
        c_order = np.lexsort((np.round(centres[:, 1], 3), np.round(centres[:, 0], 3)))
        return (segs[order], index[order], colors[order], widths[order],
                centres[c_order], radii[c_order])

    live, saved = drawn(atoms), drawn(frame)
    assert len(live[1]) == len(saved[1]) >= len(atoms.calc.bonds)
    np.testing.assert_array_equal(saved[1], live[1])
    np.testing.assert_allclose(saved[0], live[0], atol=ATOL)
    np.testing.assert_allclose(saved[2], live[2], atol=1e-6)  # colours (depth alpha in 3D)
    np.testing.assert_allclose(saved[3], live[3], rtol=1e-12)
    assert len(live[4]) >= atoms.info["n_inclusions"] > 0
    np.testing.assert_allclose(saved[4], live[4], atol=ATOL)
    np.testing.assert_allclose(saved[5], live[5], rtol=1e-12)
    with pytest.raises(ValueError, match="not a fiber network"):
        from test_trajectory import deformed_rope
        plot.network_picture(one_frame(tmp_path, deformed_rope(2)))


def test_state_pictures_files(tmp_path):
    """A rope file: one PNG of its frames in a row, titled from the frame; a 3D network:
    the whole cell and the slab; both record their source and are kept against another."""
    from test_trajectory import deformed_fiber, deformed_rope

    rope = deformed_rope(2)
    write_gsd(tmp_path / "snap.gsd", [rope, rope], info=[{"eps": -0.05}, {"eps": -0.1}])
    paths = plot.state_pictures(tmp_path / "snap.gsd", tmp_path / "out", dpi=30,
                                source="snap.gsd")
    assert [p.name for p in paths] == ["snap.png"]
    assert figure_source(paths[0]) == "snap.gsd"
    fiber = deformed_fiber(3)
    write_gsd(tmp_path / "net.gsd", [fiber, fiber], info=[{"eps": -0.01}, {"eps": -0.05}])
    paths = plot.state_pictures(tmp_path / "net.gsd", tmp_path / "out", dpi=30, source="net.gsd")
    assert [p.name for p in paths] == ["net.png", "net_slab.png"]
    keep = []
    assert plot.state_pictures(tmp_path / "net.gsd", tmp_path / "out", dpi=30, source="x",
                               keep=keep) == []
    assert [(p.name, s) for p, s in keep] == [("net.png", "net.gsd"), ("net_slab.png", "net.gsd")]
    assert plt.get_fignums() == []


def test_rope_title_from_the_frame(tmp_path):
    from asestiff.plot.states import _rope_title
    from test_trajectory import deformed_rope

    atoms = deformed_rope(2)
    state = frame_state(one_frame(tmp_path, atoms, eps=-0.05))
    h = atoms.get_potential_energy() / abs(np.linalg.det(atoms.cell.array[:2, :2]))
    assert _rope_title(state) == (rf"2D, $\phi_0$ = 0.6, $\varepsilon$ = -0.05, "
                                  f"H/V = {h:.1e}")


def test_cli_plot_draws_a_gsd_file(tmp_path, capsys):
    from test_trajectory import deformed_fiber

    write_gsd(tmp_path / "net2d.gsd", deformed_fiber(2), info={"eps": -0.05})
    assert cli_main(["plot", "--db", str(tmp_path / "net2d.gsd"),
                     "--outdir", str(tmp_path / "figs")]) == 0
    assert (tmp_path / "figs" / "net2d.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote" in capsys.readouterr().out
    assert cli_main(["plot", "--db", str(tmp_path / "none.gsd"), "--outdir", str(tmp_path)]) == 2
    assert "argument --db: no GSD file" in capsys.readouterr().err
    for extra in (["--where", "L=10"], ["--phi0", "0.3"], ["--modulus", "G_fd"]):
        assert cli_main(["plot", "--db", str(tmp_path / "net2d.gsd"), "--outdir",
                         str(tmp_path / "figs")] + extra) == 2
        err = capsys.readouterr().err
        assert f"argument {extra[0]}: applies to the rows" in err and "Traceback" not in err
