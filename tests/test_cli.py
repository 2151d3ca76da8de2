"""The ``asestiff`` command line (small sizes)."""

import ase.db
import pytest

from asestiff import __version__
from asestiff.cli import main


def test_rope_prints_critical_strains_and_writes_db_and_trajectory(tmp_path, capsys):
    db = tmp_path / "one.db"
    traj = tmp_path / "run.xyz"
    code = main(["rope", "--dim", "2", "--n", "40", "--phi0", "0.7", "--d-eps", "-0.04",
                 "--db", str(db), "--trajectory", str(traj)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert __version__ in out and "eps_c =" in out and "eps_j =" in out
    rows = list(ase.db.connect(str(db)).select())
    assert len(rows) == 1 and rows[0].phi0 == 0.7 and rows[0].n == 40
    assert traj.stat().st_size > 0


def test_phase_diagram_then_plot(tmp_path, capsys):
    db = tmp_path / "pd.db"
    argv = ["phase-diagram", "--dim", "2", "--n", "30", "--phi0", "0.65", "0.75",
            "--samples", "2", "--db", str(db), "--workers", "1", "--d-eps", "-0.04"]
    assert main(argv) == 0
    assert "4 samples computed" in capsys.readouterr().out
    assert main(argv) == 0  # resumes: nothing left to do
    assert "0 samples computed, 4 already" in capsys.readouterr().out
    assert len(list(ase.db.connect(str(db)).select())) == 4
    assert main(["plot", "--db", str(db), "--outdir", str(tmp_path / "figs")]) == 0
    assert list((tmp_path / "figs").glob("*.png"))


def test_plot_leaves_out_rows_of_older_versions(tmp_path, capsys, monkeypatch):
    import asestiff
    db = tmp_path / "mixed.db"
    argv = ["phase-diagram", "--dim", "2", "--n", "30", "--phi0", "0.7", "0.75",
            "--samples", "1", "--db", str(db), "--workers", "1", "--d-eps", "-0.04"]
    monkeypatch.setattr(asestiff, "__version__", "0.2.0")
    assert main(argv) == 0
    monkeypatch.undo()
    assert main(argv + ["--refine", "2"]) == 0
    capsys.readouterr()
    assert main(["plot", "--db", str(db), "--outdir", str(tmp_path / "figs")]) == 0
    out = capsys.readouterr().out
    assert "2 rows of asestiff < " in out and "protocols" not in out


def test_plot_missing_db_is_a_clear_error(tmp_path, capsys):
    assert main(["plot", "--db", str(tmp_path / "none.db")]) == 2
    err = capsys.readouterr().err
    assert "--db" in err and "Traceback" not in err


@pytest.mark.parametrize("argv", [
    ["rope", "--dim", "2", "--phi0", "2"],
    ["rope", "--dim", "2", "--phi0", "0"],
    ["rope", "--dim", "4", "--phi0", "0.5"],
    ["rope", "--dim", "2", "--phi0", "0.5", "--n", "0"],
    ["rope", "--dim", "2", "--phi0", "0.5", "--n", "many"],
    ["rope", "--dim", "2", "--phi0", "0.5", "--d-eps", "0.01"],
    ["rope", "--dim", "2", "--phi0", "0.5", "--lambda-c", "0"],
    ["rope", "--dim", "2", "--phi0", "0.5", "--fmax", "-1"],
    ["rope", "--phi0", "0.5"],
    ["phase-diagram", "--dim", "2", "--phi0", "0.5", "--samples", "1"],
    ["phase-diagram", "--dim", "2", "--phi0", "0.5", "--db", "x.db", "--samples", "0"],
    ["demo", "--phi0", "1.5"],
    ["demo", "--nonsense"],
    ["no-such-command"],
])
def test_bad_arguments_exit_nonzero_without_traceback(argv, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code not in (0, None)
    err = capsys.readouterr().err
    assert "Traceback" not in err and "error" in err


def test_phi0_beyond_growth_limit_is_a_clear_error(capsys):
    assert main(["rope", "--dim", "2", "--n", "20", "--phi0", "0.9"]) == 2
    err = capsys.readouterr().err
    assert "phi0" in err and "Traceback" not in err


def test_no_command_prints_help(capsys):
    assert main([]) != 0
    assert "usage" in capsys.readouterr().out.lower()


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for command in ("demo", "rope", "phase-diagram", "plot"):
        assert command in out


def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert __version__ in capsys.readouterr().out


def test_demo_small(tmp_path, capsys):
    argv = ["demo", "--n", "30", "--phi0", "0.7", "0.8", "--samples", "1", "--workers", "1",
            "--db", str(tmp_path / "demo.db"), "--outdir", str(tmp_path / "figs")]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert __version__ in out and "2 samples computed" in out
    assert (tmp_path / "figs" / "phase_diagram_2d_n30.png").stat().st_size > 0
