"""The tutorials run end to end in their quick modes."""

import importlib.util
import os

import pytest

TUTORIALS = os.path.join(os.path.dirname(__file__), os.pardir, "tutorials")


def _load(name):
    spec = importlib.util.spec_from_file_location(name, os.path.join(TUTORIALS, f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_rope_model_tutorial_quick(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    tutorial = _load("01_rope_model")
    assert tutorial.main(["--quick", "--outdir", str(tmp_path), "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "2D sweep: 6 computed" in out and "3D sweep: 4 computed" in out
    assert "2D sweep: 4 computed" in out                       # the lambda_c sweep
    for name in ("snapshot_2d_phi0.7.png", "phase_diagram_2d_n60.png", "phase_diagram_3d_n60.png",
                 "lambda_diagram_2d_n60_phi0.7.png",
                 "rope2d.db", "rope3d.db", "compression_2d_phi0.7.extxyz"):
        assert (tmp_path / name).stat().st_size > 0
    # Rerun resumes: nothing is recomputed.
    assert tutorial.main(["--quick", "--outdir", str(tmp_path), "--workers", "1"]) == 0
    assert "2D sweep: 0 computed, 6 resumed" in capsys.readouterr().out


def test_tutorial_protocol_is_the_cli_default():
    """Same protocol dict → same task keys: the CLI resumes the tutorial's sweeps."""
    from asestiff.cli import _protocol, build_parser
    args = build_parser().parse_args(["phase-diagram", "--dim", "3", "--phi0", "0.3",
                                      "--samples", "1", "--db", "x.db"])
    assert _protocol(args) == _load("01_rope_model").PROTOCOL


def test_fiber_composite_tutorial_quick(tmp_path, capsys):
    """L = 6 composite to ε = −0.05: every step converged to 1e-10, pictures, resume."""
    tutorial = _load("02_fiber_composite")
    record = tutorial.main(["--quick", "--outdir", str(tmp_path)])
    steps = record["steps"]
    assert [round(s["eps"], 3) for s in steps] == [-0.01, -0.02, -0.03, -0.04, -0.05]
    assert all(s["converged"] and s["fmax"] <= 1e-10 for s in steps)
    # Compression of the bending-dominated network: H/V grows, bending dominates.
    energy = [s["energy_density"] for s in steps]
    assert all(b > a for a, b in zip(energy, energy[1:]))
    assert all(s["bend_fraction"] > 0.5 for s in steps)
    quick = tmp_path / "quick"
    pictures = sorted(p.name for p in quick.glob("*.png"))
    assert len(pictures) == 2 and all((quick / p).stat().st_size > 0 for p in pictures)
    # A rerun resumes after the last step: nothing is relaxed again.
    again = tutorial.main(["--quick", "--outdir", str(tmp_path)])
    assert again["steps"] == steps
    assert "resuming after eps = -0.050" in capsys.readouterr().out


def test_rheology_tutorial_quick(tmp_path, capsys):
    # (fig4-linear, z, detached and 2d are the same sweep with other parameters)
    """Fig. 4 pipeline at L = 6: sweeps, ε_c,ext, rope prediction, collapse, figures, resume."""
    pytest.importorskip("matplotlib")
    tutorial = _load("03_rheology")
    argv = ["--quick", "--outdir", str(tmp_path), "--workers", "1",
            "--parts", "fig4", "fig4-eq", "ext", "rope", "kappa"]
    written = tutorial.main(argv)
    out = capsys.readouterr().out
    assert "Fig. 4: 4 computed" in out and "eps_c,ext: 1 computed, 0 resumed" in out
    assert "rope model: 2 computed" in out and "kappa series: 6 computed" in out
    assert "Fig. 4 (phi0 = 0.45, equilibrated inclusions): 1 computed" in out
    assert "eps_c,ext (phi0 = 0, 2 samples): inflection of log G" in out
    assert "predicted eps_c(phi0, z = 4)" in out
    names = {p.name for p in written}
    for name in ("fig4a_G.png", "fig4b_HS.png", "fig4c_collapse.png", "fig4d_map.png",
                 "G_methods.png", "linear_fig4a_G.png", "linear_fig4c_collapse.png",
                 "phi0.3_fig3.png", "phi0.45_fig3.png"):
        assert "quick_fiber3d_L6_" + name in names
    assert "quick_fiber3d_L7_series_kappa.png" in names
    assert "eps_c,ext of seed 0 from the finite-difference G" in out
    assert all(p.stat().st_size > 0 for p in written)
    tutorial.main(argv)
    again = capsys.readouterr().out
    assert "Fig. 4: 0 computed, 4 resumed" in again and "kappa series: 0 computed, 6 resumed" in again


# At L = 6 one extension step's linear G is flagged unconverged (a tiny cell; the row
# records it in G_converged); this test is about the sweep, not that step's physics.
@pytest.mark.filterwarnings("ignore:Rheology. G .hessian. did not converge:RuntimeWarning")
def test_rheology_tutorial_samples(tmp_path, capsys):
    """The ``samples`` part adds seed 1 of every φ0 with the linear G only, the equilibrated
    φ0 with their own compression protocol, and resumes."""
    tutorial = _load("03_rheology")
    argv = ["--quick", "--outdir", str(tmp_path), "--workers", "1", "--parts", "samples",
            "--samples", "2"]
    tutorial.main(argv)
    out = capsys.readouterr().out
    # The six curves of seed 1 (3 φ0 × 2 branches, each with its protocol) run as one
    # pool of tasks, so that --workers runs as many at once.
    assert ("Fig. 4 sample 1 (phi0 = 0, 0.3, 0.45; both branches, linear G): 6 computed, "
            "0 resumed, 0 failed") in out
    from asestiff import store

    rows = store.read_rows(str(tmp_path / "quick_rheology" / "fiber3d_fig4.db"), model="fiber")
    assert len(rows) == 6 and {r["seed"] for r in rows} == {1}
    assert all(r["method"] == "hessian" for r in rows)
    eq = [r for r in rows if r["phi0"] == 0.45]
    assert {r["placement"] for r in eq} == {"equilibrated"}
    assert [r["jam_fraction"] for r in eq if r["branch"] == "compression"] == [0.95]
    tutorial.main(argv)
    assert "linear G): 0 computed, 6 resumed" in capsys.readouterr().out


def test_si_statistics_tasks_and_a_quick_run(tmp_path, capsys):
    """Tutorial 5: the SI series as issue 26 lists them, seed-major, in Fig. 4's protocol;
    a quick 2D run writes its rows and a rerun resumes them all."""
    tutorial = _load("05_si_statistics")
    todo = tutorial.tasks(["S6", "S7", "S12", "S10"], range(2))
    assert len(todo) == 2 * (4 + 4 + 4 + 6)
    assert [t["seed"] for t in todo] == [0] * 18 + [1] * 18  # every series of a seed first
    s6 = [t for t in todo if t["kappa"] != 1e-4]
    assert sorted({t["kappa"] for t in s6}) == [1e-5, 1e-3] and {t["phi0"] for t in s6} == {0.4}
    assert {t["z"] for t in todo if t["dim"] == 3 and t["kappa"] == 1e-4
            and t["attached"]} == {3.5, 4.5}
    assert {t["phi0"] for t in todo if not t["attached"]} == {0.2, 0.4}
    assert {(t["L"], t["z"]) for t in todo if t["dim"] == 2} == {(40, 3.0)}
    for t in todo:
        assert t["protocol"]["d_eps"] == 0.025 and t["protocol"]["method"] == ["hessian"]
    db = str(tmp_path / "si.db")
    args = ["--quick", "--series", "S10", "--seeds", "0", "1", "--workers", "1", "--db", db]
    assert tutorial.main(args) == 0
    assert "6 computed, 0 resumed, 0 failed" in capsys.readouterr().out
    assert tutorial.main(args) == 0
    assert "0 computed, 6 resumed, 0 failed" in capsys.readouterr().out


def test_fig4_statistics_other_sizes_and_phi0(tmp_path, capsys):
    """Tutorial 4's --L and --phi0 (the finite-size study, issue 26 item 5): Fig. 4's
    tasks at another size, seed-major; an unknown φ0 or a size other than 15 written into
    Fig. 4's own store is refused, naming the argument."""
    tutorial = _load("04_fig4_statistics")
    todo = tutorial.tasks((0.0, 0.3, 0.4), range(2), 0, 20)
    assert len(todo) == 2 * 3 * 2 and {t["L"] for t in todo} == {20}
    assert [t["seed"] for t in todo] == [0] * 6 + [1] * 6
    eq = [t for t in todo if t["phi0"] == 0.4]
    assert {t["protocol"]["placement"] for t in eq} == {"equilibrated"}
    assert all("placement" not in t["protocol"] for t in todo if t["phi0"] != 0.4)
    with pytest.raises(SystemExit, match="--phi0"):
        tutorial.main(["--phi0", "0.35", "--quick", "--db", str(tmp_path / "x.db")])
    with pytest.raises(SystemExit, match="--db"):
        tutorial.main(["--L", "20"])
    assert not (tmp_path / "x.db").exists()
