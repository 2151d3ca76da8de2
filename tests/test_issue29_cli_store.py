"""Issue 29 (a new-user audit of 0.7): the store, the CLI's messages and defaults, the
compression protocol's defaults and stored state, the tutorials' outputs.

Each test failed on asestiff 0.7.0 and names the item it checks. Most run the CLI
with stand-in task functions (no sample is computed); the few real runs are 2D
samples of 40-60 disks (about a second each).
"""

import inspect
import os
import sqlite3

import numpy as np
import pytest

import sweep_tasks
from asestiff import UniaxialCompression, cli, rope_packing, store
from asestiff.cell import strain_of_cell
from asestiff.cli import main

REPO = os.path.join(os.path.dirname(__file__), os.pardir)


# -- item 1: a database file of another program is refused, untouched --------------------------

def _foreign_sqlite(path):
    con = sqlite3.connect(str(path))
    con.execute("create table t(a)")
    con.execute("insert into t values (1)")
    con.commit()
    con.close()
    return path.read_bytes(), os.stat(path).st_mtime_ns


def _no_work(*args, **kwargs):
    raise AssertionError("a sample was run although --db is refused")


def test_a_foreign_sqlite_file_is_refused_and_left_unchanged(tmp_path, capsys, monkeypatch):
    from asestiff.protocols import compression

    monkeypatch.setattr(compression, "run_sample", _no_work)
    db = tmp_path / "o.db"
    before = _foreign_sqlite(db)
    assert main(["rope", "--dim", "2", "--n", "50", "--phi0", "0.7", "--db", str(db)]) == 2
    err = capsys.readouterr().err
    assert "argument --db" in err and "not an ase.db database" in err and "its tables: t" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    # the same from the library; the file keeps its bytes and its modification time
    for function in (store.check_store, store.open_store, store.read_rows):
        with pytest.raises(store.StoreError, match="not an ase.db database"):
            function(str(db))
    with pytest.raises(store.StoreError, match="not an ase.db database"):
        store.write_result(str(db), sweep_tasks.rope_result(2, 4, 0.5, 1.0, 0),
                           dict(dim=2, n=4, phi0=0.5, lambda_c=1.0, seed=0))
    assert (db.read_bytes(), os.stat(db).st_mtime_ns) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.db"]      # no journal left
    con = sqlite3.connect(str(db))
    assert [n for (n,) in con.execute("select name from sqlite_master")] == ["t"]
    con.close()


def test_an_ase_db_file_and_a_new_file_are_still_accepted(tmp_path):
    new = tmp_path / "new.db"
    store.check_store(str(new))
    params = dict(dim=2, n=4, phi0=0.5, lambda_c=1.0, seed=0)
    store.write_result(str(new), sweep_tasks.rope_result(2, 4, 0.5, 1.0, 0), params)
    assert store.check_store(str(new), write=False).count() == 1
    assert len(store.read_rows(str(new))) == 1
    empty = tmp_path / "empty.db"
    empty.touch()                                    # a 0-byte file is a new database
    store.check_store(str(empty))


def test_a_half_ase_or_foreign_json_file_is_refused(tmp_path, capsys):
    half = tmp_path / "half.db"
    con = sqlite3.connect(str(half))
    con.execute("create table systems(id integer)")
    con.commit()
    con.close()
    with pytest.raises(store.StoreError, match="tables .* are missing"):
        store.check_store(str(half))
    # another program's JSON: a StoreError naming it (0.7: ase's UnknownFileTypeError
    # escaped check_store, and the CLI printed a traceback)
    other = tmp_path / "o.json"
    other.write_text('{"a": 1}')
    with pytest.raises(store.StoreError, match="cannot be read as an ase.db"):
        store.check_store(str(other))
    assert main(["rope", "--dim", "2", "--n", "50", "--phi0", "0.7", "--db", str(other)]) == 2
    err = capsys.readouterr().err
    assert "argument --db" in err and "Traceback" not in err
    assert other.read_text() == '{"a": 1}'


# -- item 2: which modulus G0 is ------------------------------------------------------------------

def _fake_rheology(dim, L, z, phi0, kappa, attached, seed, branch="both", **protocol):
    """A curve at once, with both methods' columns: the secant 2x the tangent at ε = 0."""
    from ase import Atoms

    eps = np.array({"compression": [-0.2, -0.1, 0.0], "extension": [0.0, 0.1, 0.2],
                    "both": [-0.2, -0.1, 0.0, 0.1, 0.2]}[branch])
    G_hessian = 1e-3 * (1 + 10 * eps ** 2)
    G_fd = np.where(eps == 0, 2e-3, G_hessian)
    methods = protocol.get("method", ["finite-difference"])
    G = G_fd if methods[0] == "finite-difference" else G_hessian
    ones = np.ones(len(eps), bool)
    steps = dict(eps=eps, G=G, G_fd=G_fd, G_hessian=G_hessian, G_converged=ones,
                 converged=ones, stretch_fraction=np.clip(eps / 0.2, 0, 1),
                 nonaffinity=np.zeros(len(eps)))
    atoms = Atoms("C", positions=[[0, 0, 0]], cell=[L] * 3, pbc=True)
    kvp = dict(G0=float(G[eps == 0][0]), converged=True, seconds=0.0, method=",".join(methods))
    return dict(atoms=atoms, key_value_pairs=kvp, data=dict(steps=steps))


CALLS = []


def _recording_rheology(*args, **kwargs):
    CALLS.append(kwargs | dict(zip(("dim", "L", "z", "phi0", "kappa", "attached", "seed"),
                                   args)))
    return _fake_rheology(*args, **kwargs)


@pytest.fixture
def fake_rheo(monkeypatch):
    from asestiff.protocols import rheology

    CALLS.clear()
    monkeypatch.setattr(rheology, "run_rheology", _recording_rheology)
    return CALLS


RH = ["rheology", "--L", "6", "--phi0", "0", "0.4", "--samples", "1", "--workers", "1"]


def test_the_rheology_table_and_summary_say_which_modulus_g0_is(tmp_path, capsys, fake_rheo):
    db = str(tmp_path / "x.db")
    assert main(RH + ["--db", db]) == 0
    out = capsys.readouterr().out
    assert "G0: G at eps = 0 by finite-difference (the paper's secant over +-dgamma" in out
    assert "onset of stiffening" in out and "0.0089 by hessian" in out
    # the other method's G0, where the rows hold it: the tangent, half the secant here
    assert "G0 by hessian: phi0 0: 1.000e-03, phi0 0.4: 1.000e-03" in out
    assert main(["summary", "--db", db]) == 0
    out = capsys.readouterr().out
    assert "G0: G at eps = 0 by finite-difference (the paper's secant" in out
    # the demo's composite measures the tangent only: its table says so
    assert main(RH + ["--db", str(tmp_path / "h.db"), "--method", "hessian"]) == 0
    out = capsys.readouterr().out
    assert "G0: G at eps = 0 by hessian (the tangent at the relaxed state" in out
    assert "G0 by finite-difference: phi0 0: 2.000e-03" in out


# -- item 3: rheology --dim 2 takes the paper's 2D network -----------------------------------

def test_rheology_takes_z_per_dimension(tmp_path, capsys, fake_rheo, monkeypatch):
    db = str(tmp_path / "x.db")
    assert main(["rheology", "--dim", "2", "--L", "7", "--phi0", "0.2", "--samples", "1",
                 "--workers", "1", "--db", db]) == 0
    assert {c["z"] for c in fake_rheo} == {3.0} and {c["dim"] for c in fake_rheo} == {2}
    fake_rheo.clear()
    assert main(RH + ["--db", str(tmp_path / "y.db")]) == 0
    assert {c["z"] for c in fake_rheo} == {4.0}
    # a 3D task's key is that of --z 4, as before
    parser = cli.build_parser()
    base = ["rheology", "--phi0", "0", "0.4", "--samples", "2", "--db", "x.db"]
    keys = [[k for k, _ in cli._rheology_sweep(parser.parse_args(argv)).tasks()]
            for argv in (base, base + ["--z", "4"])]
    assert keys[0] == keys[1] and len(keys[0]) == 8
    monkeypatch.setenv("COLUMNS", "300")
    with pytest.raises(SystemExit):
        main(["rheology", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "(default: 4 in 3D, 3 in 2D, the paper's values;" in help_text


# -- item 4: certain=True is the class default, as in the CLI --------------------------------------

def test_uniaxial_compression_is_certain_by_default_as_the_cli():
    from asestiff.protocols.compression import run_sample

    assert inspect.signature(UniaxialCompression).parameters["certain"].default is True
    args = cli.build_parser().parse_args(["rope", "--dim", "2", "--phi0", "0.7"])
    assert cli._protocol(args)["certain"] is True
    assert UniaxialCompression(rope_packing(2, 40, 0.7, seed=0)).certain is True
    # The sweep task keeps False: its rows are keyed by the protocol dict, and a
    # protocol without 'certain' (PhaseDiagram(protocol={})) meant False.
    assert inspect.signature(run_sample).parameters["certain"].default is False


def test_a_protocol_without_certain_keeps_its_meaning(tmp_path):
    """PhaseDiagram(protocol={}): the rows under the same task key as 0.7.0's, computed
    the same way (certain=False), so a resumed database holds one protocol."""
    from asestiff.protocols import PhaseDiagram

    db = str(tmp_path / "p.db")
    sweep = PhaseDiagram(2, 40, [0.7], samples=1, db=db, protocol={"d_eps": -0.04},
                         workers=1, progress=False).run()
    (row,) = sweep.rows()
    assert row["certain"] is False and row["protocol"] == '{"d_eps":-0.04}'
    assert row["task"] == store.task_key(dict(dim=2, n=40, phi0=0.7, lambda_c=1.0, seed=0,
                                              protocol={"d_eps": -0.04}), code="0.6")


# -- item 5: the decided stop uses repulsion_share ---------------------------------------------------

def test_the_decided_stop_settles_h_rep_over_h_against_repulsion_share():
    """Until ε_j is found, a stressed state is ended by the estimate only once H_rep/H
    is settled on its side of the jamming criterion ``repulsion_share`` (0.7.0 compared
    with 1/2 whatever the criterion)."""
    comp = UniaxialCompression(rope_packing(2, 60, 0.7, seed=0), repulsion_share=0.3)
    comp.path.strain(-0.2)                       # overlapping disks: H_rep > 0
    stop = comp._decision(comp.path.volume)
    atoms = comp.path.atoms
    x = np.ascontiguousarray(atoms.positions[:, :2]).ravel()
    e_rep = atoms.calc.evaluate(x.reshape(-1, 2), atoms.cell.array,
                                forces=False)["energy_repulsion"]
    assert e_rep > 0

    def call(share):
        """stop() at a total energy making H_rep/H = share, with R/H = 0.1 left."""
        energy = e_rep / share
        rest = 0.1 * energy
        gradient = np.zeros_like(x)
        gradient[0] = np.sqrt(rest * 2 * comp._k_min / comp.decide_safety)
        assert energy - rest > comp.energy_threshold * comp.path.volume
        return stop(energy, gradient, x)

    # H_rep/H = 0.32 is within R/H of 0.3: it may still cross; 0.7.0 stopped it (0.18 from 1/2)
    assert call(0.32) is None
    # 0.45 is settled above 0.3 (jammed whatever is left); 0.7.0 relaxed it on
    assert call(0.45) == "decided: stressed, H_rep/H settled"
    assert call(0.1) == "decided: stressed, H_rep/H settled"


# -- item 6: a rope row's atoms are the state at ε_j ------------------------------------------------

@pytest.mark.parametrize("refine", [0, 2])
def test_a_rope_row_stores_the_state_at_eps_j(tmp_path, refine):
    from asestiff.protocols.compression import run_sample

    result = run_sample(2, 60, 0.7, seed=0, d_eps=-0.04, coarsen=2, refine=refine,
                        certain=True)
    kvp, steps = result["key_value_pairs"], result["data"]
    assert kvp["eps_j"] is not None and steps["eps"][-1] < kvp["eps_j"] - 0.03  # ran past it
    built = rope_packing(2, 60, 0.7, seed=0)
    db = str(tmp_path / "r.db")
    store.write_result(db, result, dict(dim=2, n=60, phi0=0.7, lambda_c=1.0, seed=0))
    (atoms,) = store.read_atoms(db)
    eps, gamma = strain_of_cell(atoms.cell.array, built.cell.array, 2)
    assert eps == pytest.approx(kvp["eps_j"], abs=1e-12) and gamma == 0.0
    np.testing.assert_array_equal(atoms.arrays["radii"], built.calc.radii)
    # and it is jammed: stressed, H_rep/H above 1/2 (the row's topology on its positions)
    calc = built.calc
    built.set_cell(atoms.cell, scale_atoms=False)
    built.positions[:] = atoms.positions
    parts = calc.evaluate(np.ascontiguousarray(built.positions[:, :2]), built.cell.array,
                          forces=False)
    volume = abs(np.linalg.det(built.cell.array[:2, :2]))
    assert parts["energy"] / volume > 1e-11
    assert parts["energy_repulsion"] / parts["energy"] > 0.5


# -- item 7: demo --phi0 0.8 draws its phase diagram ------------------------------------------------

def _sample(dim, n, phi0, lambda_c=1.0, seed=0, trajectory=None, logfile=None, **protocol):
    result = sweep_tasks.rope_result(dim, n, phi0, lambda_c, seed)
    kvp = result["key_value_pairs"]
    kvp.update(eps_c_coarse=kvp["eps_c"], eps_j_coarse=kvp["eps_j"], seconds=0.0)
    return result


def test_demo_with_one_phi0_draws_its_phase_diagram(tmp_path, capsys, monkeypatch):
    from asestiff.protocols import compression

    monkeypatch.setattr(compression, "run_sample", _sample)
    figs = tmp_path / "figs"
    argv = ["demo", "--phi0", "0.8", "--samples", "2", "--workers", "1", "--no-composite",
            "--db", str(tmp_path / "d.db"), "--outdir", str(figs)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    png = figs / "phase_diagram_2d_n200.png"
    assert png.stat().st_size > 0 and f"wrote {png} (one phi0, 0.8: a single column" in out


# -- item 8: the range messages agree with the help ------------------------------------------------

def test_the_rope_model_builders_limits_are_the_clis():
    import importlib

    packing = importlib.import_module("asestiff.structures.rope_packing")
    inclusions = importlib.import_module("asestiff.structures.inclusions")

    assert cli._ROPE_PHI_MAX == packing.PHI_MAX
    assert cli._INCLUSION_PHI_MAX == inclusions.PHI_MAX


@pytest.mark.parametrize("argv, text", [
    (["rope", "--dim", "2", "--phi0", "1.5"], "(0, 0.62] in 3D and (0, 0.82] in 2D"),
    (["phase-diagram", "--dim", "3", "--phi0", "1.5", "--samples", "1", "--db", "x.db"],
     "(0, 0.62] in 3D and (0, 0.82] in 2D"),
    (["demo", "--phi0", "1.5"], "(0, 0.82]"),
    (["rheology", "--phi0", "1.2", "--samples", "1", "--db", "x.db"],
     "[0, 0.5] in 3D and [0, 0.7) in 2D"),
])
def test_range_messages_quote_the_help(argv, text, capsys, monkeypatch):
    with pytest.raises(SystemExit):
        main(argv)
    err = capsys.readouterr().err
    assert "argument --phi0" in err and text in err and "(0, 1)" not in err
    monkeypatch.setenv("COLUMNS", "300")
    with pytest.raises(SystemExit):
        main([argv[0], "--help"])
    assert text in " ".join(capsys.readouterr().out.split())


def test_a_failed_packing_says_what_to_change(capsys):
    # 30 disks at phi0 = 0.8 (near the 2D growth limit 0.82), seed 1: no overlap-free
    # packing on the machines tried (Xeon, AMD EPYC)
    code = main(["rope", "--dim", "2", "--n", "30", "--phi0", "0.8", "--seed", "1"])
    err = capsys.readouterr().err
    if code == 0:
        pytest.skip("this CPU grows an overlap-free packing of this seed")
    assert code == 2 and "radius growth" in err and len(err.strip().splitlines()) == 1
    assert "another --seed" in err and "(--n)" in err and "lower --phi0" in err


def test_a_failed_packing_hint_only_for_the_packing(monkeypatch, capsys):
    from asestiff.protocols import compression

    def fail(*args, **kwargs):
        raise RuntimeError("something else went wrong")

    monkeypatch.setattr(compression, "run_sample", fail)
    assert main(["rope", "--dim", "2", "--n", "30", "--phi0", "0.5"]) == 2
    err = capsys.readouterr().err
    assert "something else went wrong" in err and "--seed" not in err


# -- item 9: small things ------------------------------------------------------------------------

def test_tutorial_quick_output_is_ignored_by_git():
    with open(os.path.join(REPO, ".gitignore")) as fh:
        lines = [line.strip() for line in fh]
    assert "tutorial-quick/" in lines or "/tutorial-quick/" in lines


def _tutorial(name):
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        name, os.path.join(REPO, "tutorials", f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", ["02_fiber_composite", "03_rheology"])
def test_full_tutorials_write_figures_outside_the_tracked_docs(name):
    tutorial = _tutorial(name)
    assert os.path.normpath(tutorial.parse([]).figures) == os.path.join("results", "figures")
    assert tutorial.parse(["--figures", "docs/figures"]).figures == "docs/figures"


def test_summary_says_that_times_include_compilation(tmp_path, capsys):
    db = str(tmp_path / "s.db")
    store.write_result(db, sweep_tasks.rope_result(2, 20, 0.6, 1.0, 0),
                       dict(dim=2, n=20, phi0=0.6, lambda_c=1.0, seed=0))
    assert main(["summary", "--db", db]) == 0
    out = capsys.readouterr().out
    assert "s/sample" in out and "compiling the numba kernels" in out


def test_tutorial_3_collapse_report_without_minima(capsys):
    """No curve with an interior minimum: 0.7.0 printed '= ; relative spread nan'."""
    tutorial = _tutorial("03_rheology")
    eps = np.array([-0.2, -0.1, 0.0])
    curve = dict(phi0=0.3, seed=0, eps=eps, G=np.array([3.0, 2.0, 1.0]),
                 stretch_fraction=np.array([0.9, 0.6, 0.0]))
    tutorial.collapse_report([curve], {0.3: -0.15}, 0.3)
    out = capsys.readouterr().out
    assert "= ;" not in out and "nan" not in out
    assert "minimum of G: no curve has one" in out
    assert "H_S/H = 1/2: phi0/seed eps (eps/eps_c) = 0.3/s0" in out and "one curve" in out
    tutorial.collapse_report([curve, dict(curve, seed=1)], {0.3: -0.15}, 0.3)
    assert "relative spread 0.00 in eps" in capsys.readouterr().out

