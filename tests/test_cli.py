"""The ``asestiff`` command line (small sizes).

Most tests replace ``run_sample`` by :func:`recording_task` (fixture
``fake_sample``): it records what the CLI passed and returns a result at once,
so flags, checks and outputs are tested without computing samples; a few tests
compute real ones (2D, N = 30-40).
"""

import io
import json
import os
import subprocess
import sys
import textwrap
import time

import ase.db
import pytest

import sweep_tasks
from asestiff import __version__, cli, plot, store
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
    monkeypatch.setattr(asestiff._version, "__version__", "0.2.0")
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
    for command in ("demo", "rope", "phase-diagram", "rheology", "plot"):
        assert command in out


def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert __version__ in capsys.readouterr().out


def test_demo_small(tmp_path, capsys):
    """Both models: the rope phase diagram, then the composite with and without inclusions."""
    db = tmp_path / "demo.db"
    argv = ["demo", "--n", "30", "--phi0", "0.7", "0.8", "--samples", "1", "--workers", "1",
            "--composite-L", "6", "--db", str(db), "--outdir", str(tmp_path / "figs")]
    assert main(argv) == 0
    out, err = capsys.readouterr()
    assert __version__ in out and "2 samples computed" in out
    # Progress (issue 29, item 6): a line per rope sample, a line per composite step.
    assert err.count("PhaseDiagram: ") >= 2
    assert "rheology seed 0, phi0 0.4, z 4, kappa 0.0001, compression: eps = -0.0500" in err
    assert "RheologySweep(phi0=(0.0, 0.4), dim=3, L=6" in out
    assert "4 tasks (sample branches) computed" in out and "eps_c,ext" in out
    assert (tmp_path / "figs" / "phase_diagram_2d_n30.png").stat().st_size > 0
    fiber = store.read_rows(str(db), model="fiber")
    assert sorted((r["phi0"], r["branch"], r["L"]) for r in fiber) == [
        (0.0, "compression", 6), (0.0, "extension", 6), (0.4, "compression", 6),
        (0.4, "extension", 6)]
    assert {r["protocol"] for r in fiber} == {store.canonical_json(cli.DEMO_COMPOSITE["protocol"])}
    assert (tmp_path / "figs" / "fig4a_G.png").stat().st_size > 0
    assert "rows are not asestiff rope-model results" not in out
    assert main(argv + ["--no-composite"]) == 0                   # resumes; no composite
    out = capsys.readouterr().out
    assert "0 samples computed, 2 already" in out and "RheologySweep" not in out


# -- shared helpers of the tests below ----------------------------------------------------------

#: What a task function was called with, per call (recording_task).
CALLS = []


def recording_task(dim, n, phi0, lambda_c=1.0, seed=0, trajectory=None, logfile=None,
                   **protocol):
    """Stands in for run_sample: records its arguments, returns a result at once."""
    CALLS.append(dict(dim=dim, n=n, phi0=phi0, lambda_c=lambda_c, seed=seed,
                      trajectory=trajectory, **protocol))
    result = sweep_tasks.rope_result(dim, n, phi0, lambda_c, seed)
    kvp = result["key_value_pairs"]
    kvp.update(eps_c_coarse=kvp["eps_c"], eps_j_coarse=kvp["eps_j"], seconds=0.0,
               **{k: v for k, v in protocol.items() if k != "fmax"})
    return result


@pytest.fixture
def fake_sample(monkeypatch):
    """run_sample replaced by recording_task (for the CLI and the sweeps' default task)."""
    from asestiff.protocols import compression

    CALLS.clear()
    monkeypatch.setattr(compression, "run_sample", recording_task)
    return CALLS


PD = ["phase-diagram", "--dim", "2", "--n", "30", "--phi0", "0.65", "0.75", "--samples", "1",
      "--workers", "1"]


# -- help and first run (issue 11, item 12) ---------------------------------------------------

def test_every_flag_has_help_and_shows_its_default(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "300")            # no line breaks inside the defaults
    parser = cli.build_parser()
    commands = parser._subparsers._group_actions[0].choices
    for name, sub in commands.items():
        for action in sub._actions:
            assert action.help, f"{name} {action.option_strings} has no help text"
    for argv, defaults in [(["demo"], ["asestiff-demo.db", "asestiff-demo-figures", "-0.02",
                                       "(default: 0.5 0.6 0.7 0.8)", "(default: 8)"]),
                           (["plot"], ["(default: figures)"]),
                           (["rheology"], ["(default: 0.01)", "(default: -0.4)",
                                           "(default: 0.5)", "(default: 1e-10)",
                                           "(default: 15)", "(default: 4 in 3D, 3 in 2D",
                                           "(default: finite-difference hessian)",
                                           "(default: compression extension)"]),
                           (["rope"], ["(default: 1e-09)", "(default: 0)", "0.82", "0.62"])]:
        with pytest.raises(SystemExit):
            main(argv + ["--help"])
        out = " ".join(capsys.readouterr().out.split())
        for text in defaults:
            assert text in out, (argv, text)
        assert "(default: None)" not in out and "(default: False)" not in out


@pytest.mark.parametrize("argv", [
    ["rope", "--dim", "3", "--n", "20", "--phi0", "0.63"],
    ["rope", "--dim", "2", "--n", "20", "--phi0", "0.83"],
    PD[:6] + ["0.7", "0.83", "0.9"] + PD[8:],
    ["demo", "--phi0", "0.5", "0.85"],
])
def test_phi0_above_the_growth_limit_fails_once_before_any_work(argv, tmp_path, capsys,
                                                               fake_sample):
    if argv[0] == "phase-diagram":
        argv = argv + ["--db", str(tmp_path / "x.db")]
    if argv[0] == "demo":
        argv = argv + ["--db", str(tmp_path / "x.db"), "--outdir", str(tmp_path / "f")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("--phi0") == 1 and "Traceback" not in err
    assert "radius growth" in err and not fake_sample
    assert not (tmp_path / "x.db").exists()


def test_first_run_says_the_kernels_compile(tmp_path, capsys, fake_sample, monkeypatch):
    argv = ["rope", "--dim", "2", "--n", "30", "--phi0", "0.7"]
    # patched where _note_compiling looks it up (asestiff/cli/common.py)
    monkeypatch.setattr(cli.common, "_kernels_cold", lambda: True)
    assert main(argv) == 0
    assert capsys.readouterr().err.count("compiling kernels (first run only, ~30 s)") == 1
    assert main(PD + ["--db", str(tmp_path / "x.db")]) == 0
    assert "compiling kernels" in capsys.readouterr().err
    monkeypatch.setattr(cli.common, "_kernels_cold", lambda: False)
    assert main(argv) == 0
    assert "compiling" not in capsys.readouterr().err


def test_compilation_progress_names_the_kernels():
    """Issue 29, item 6: numba's compilations are reported while they run (cache loads
    are not compilations: a function compiled once is not reported again)."""
    import numba
    from numba.core import event

    out = io.StringIO()
    listener = cli.log_compilation(interval=0.0, file=out)
    try:
        @numba.njit
        def add_one(x):
            return x + 1

        add_one(1)
        add_one(2)
        add_one(1.5)
    finally:
        event.unregister("numba:compile", listener)
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and listener.count == 2
    assert lines[0] == ("compiling kernels: 0 compiled in 0 s, now "
                        "test_compilation_progress_names_the_kernels.<locals>.add_one "
                        f"({__name__})")
    assert lines[1].startswith("compiling kernels: 1 compiled in ")


def test_kernel_cache_detection(monkeypatch):
    assert isinstance(cli._kernels_cold(), bool)
    monkeypatch.setattr(os.path, "exists", lambda path: False)      # no index file at all
    assert cli._kernels_cold() is True


# -- every numeric flag checked (issue 11, item 3) ---------------------------------------------

ROPE = ["rope", "--dim", "2", "--n", "30", "--phi0", "0.7"]


@pytest.mark.parametrize("argv, flag", [
    (ROPE + ["--fmax", "inf"], "--fmax"), (ROPE + ["--fmax", "nan"], "--fmax"),
    (ROPE + ["--fmax", "1e-3"], "--fmax"), (ROPE + ["--fmax", "0"], "--fmax"),
    (ROPE + ["--d-eps", "-inf"], "--d-eps"), (ROPE + ["--d-eps", "nan"], "--d-eps"),
    (ROPE + ["--lambda-c", "inf"], "--lambda-c"), (ROPE + ["--lambda-c", "nan"], "--lambda-c"),
    (ROPE + ["--decide-safety", "inf"], "--decide-safety"),
    (ROPE + ["--decide-safety", "0.5"], "--decide-safety"),
    (ROPE + ["--floppy-fraction", "nan"], "--floppy-fraction"),
    (ROPE + ["--floppy-fraction", "1.5"], "--floppy-fraction"),
    (ROPE + ["--coarsen", "0"], "--coarsen"), (ROPE + ["--coarsen", "1000"], "--coarsen"),
    (ROPE + ["--refine", "-1"], "--refine"), (ROPE + ["--refine", "65"], "--refine"),
    (ROPE + ["--refine", "2.5"], "--refine"),
    (ROPE + ["--seed", "-1"], "--seed"), (ROPE[:3] + ["--n", "3", "--phi0", "0.7"], "--n"),
    (ROPE[:5] + ["--phi0", "nan"], "--phi0"), (ROPE[:5] + ["--phi0", "inf"], "--phi0"),
    (PD + ["--db", "x.db", "--seed0", "-1"], "--seed0"),
    (PD + ["--db", "x.db", "--lambda-c", "1", "inf"], "--lambda-c"),
    (PD[:-1] + ["0", "--db", "x.db"], "--workers"),
    (["demo", "--samples", "inf"], "--samples"), (["demo", "--n", "1e9"], "--n"),
])
def test_numeric_flags_must_be_finite_and_in_range(argv, flag, capsys, fake_sample):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}" in err and "Traceback" not in err
    assert not fake_sample


# -- every flag reaches the protocol and the row (issue 11, item 14) ---------------------------

DEFAULTS = dict(d_eps=-0.01, fmax=1e-9, refine=0, decide=True, coarsen=4, decide_safety=1.0,
                floppy_fraction=0.5, refine_search="bisect", certain=True, settle_iter=5_000_000,
                bracket=True)


@pytest.mark.parametrize("flags, changed", [
    (["--d-eps", "-0.03"], dict(d_eps=-0.03)),
    (["--fmax", "5e-10"], dict(fmax=5e-10)),
    (["--refine", "3"], dict(refine=3)),
    (["--coarsen", "2"], dict(coarsen=2)),
    (["--decide-safety", "2.5"], dict(decide_safety=2.5)),
    (["--floppy-fraction", "0.25"], dict(floppy_fraction=0.25)),
    (["--refine-search", "scan"], dict(refine_search="scan")),
    (["--no-decide"], dict(decide=False)),
    (["--uncertain"], dict(certain=False)),
    (["--settle-iter", "500000"], dict(settle_iter=500_000)),
    (["--no-bracket"], dict(bracket=False)),
])
@pytest.mark.parametrize("command", ["rope", "phase-diagram"])
def test_each_protocol_flag_reaches_the_task_and_the_row(command, flags, changed, tmp_path,
                                                         capsys, fake_sample):
    db = str(tmp_path / "x.db")
    argv = (ROPE if command == "rope" else PD) + ["--db", db] + flags
    assert main(argv) == 0, capsys.readouterr().err
    expected = dict(DEFAULTS, **changed)
    assert fake_sample and all({k: call[k] for k in DEFAULTS} == expected
                               for call in fake_sample)
    for row in store.read_rows(db):
        assert json.loads(row["protocol"]) == expected
        assert row["task"] == store.task_key(dict(
            dim=2, n=30, phi0=row["phi0"], lambda_c=1.0, seed=row["seed"], protocol=expected))


def test_sample_flags_reach_the_task(tmp_path, capsys, fake_sample):
    assert main(["rope", "--dim", "3", "--n", "12", "--phi0", "0.4", "--lambda-c", "1.5",
                 "--seed", "7", "--trajectory", str(tmp_path / "t.traj")]) == 0
    (call,) = fake_sample
    assert (call["dim"], call["n"], call["phi0"], call["lambda_c"], call["seed"],
            call["trajectory"]) == (3, 12, 0.4, 1.5, 7, str(tmp_path / "t.traj"))
    fake_sample.clear()
    db = str(tmp_path / "x.db")
    assert main(["phase-diagram", "--dim", "2", "--n", "16", "--phi0", "0.6", "--lambda-c",
                 "1.0", "1.4", "--samples", "2", "--seed0", "5", "--workers", "1",
                 "--db", db]) == 0
    assert sorted((c["lambda_c"], c["seed"]) for c in fake_sample) == [
        (1.0, 5), (1.0, 6), (1.4, 5), (1.4, 6)]
    assert {(r["n"], r["phi0"]) for r in store.read_rows(db)} == {(16, 0.6)}


def test_non_default_flags_in_a_real_row(tmp_path, capsys):
    db = tmp_path / "real.db"
    assert main(ROPE + ["--d-eps", "-0.04", "--refine", "2", "--coarsen", "2", "--fmax",
                        "5e-10", "--floppy-fraction", "0.4", "--refine-search", "scan",
                        "--decide-safety", "1.5", "--seed", "1", "--db", str(db)]) == 0
    (row,) = store.read_rows(db)
    assert json.loads(row["protocol"]) == dict(
        d_eps=-0.04, fmax=5e-10, refine=2, decide=True, coarsen=2, decide_safety=1.5,
        floppy_fraction=0.4, refine_search="scan", certain=True, settle_iter=5_000_000,
        bracket=True)
    assert (row["seed"], row["d_eps"], row["refine"], row["force_tol"]) == (1, -0.04, 2, 5e-10)
    assert row["certain"] and row["eps_c_certain"] in (True, None)
    assert main(ROPE + ["--d-eps", "-0.04", "--refine", "2", "--coarsen", "2", "--fmax",
                        "5e-10", "--floppy-fraction", "0.4", "--refine-search", "scan",
                        "--decide-safety", "1.5", "--seed", "1", "--db", str(db)]) == 0
    assert "already stored" in capsys.readouterr().out and len(store.read_rows(db)) == 1


# -- input and output problems (issue 11, item 8) ----------------------------------------------

@pytest.mark.parametrize("content", [b"SQLite format 3\x00" + b"\x00" * 84,
                                     bytes(range(256)) * 8], ids=["truncated", "not-sqlite"])
@pytest.mark.parametrize("command", ["rope", "phase-diagram", "plot"])
def test_a_broken_database_is_reported_before_any_work(command, content, tmp_path, capsys,
                                                       fake_sample):
    db = tmp_path / "bad.db"
    db.write_bytes(content)
    argv = {"rope": ROPE, "phase-diagram": PD, "plot": ["plot"]}[command] + ["--db", str(db)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--db" in err and "cannot be read as an ase.db database" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not fake_sample


@pytest.mark.parametrize("argv, flag", [
    (ROPE + ["--trajectory", "{tmp}/missing/run.traj"], "--trajectory"),
    (ROPE + ["--trajectory", "{tmp}/run.pdb"], "--trajectory"),
    (ROPE + ["--db", "{tmp}/missing/x.db"], "--db"),
    (PD + ["--db", "{tmp}/missing/x.db"], "--db"),
    (["demo", "--db", "{tmp}/x.db", "--outdir", "{tmp}/file/figs"], "--outdir"),
    (["plot", "--db", "{tmp}/none.db"], "--db"),
])
def test_output_paths_are_checked_before_any_work(argv, flag, tmp_path, capsys, fake_sample):
    (tmp_path / "file").write_text("not a folder")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert flag in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not fake_sample


def test_a_read_only_folder_is_reported_before_any_work(tmp_path, capsys, fake_sample,
                                                       monkeypatch):
    real_access = os.access       # simulated: root may write anywhere
    monkeypatch.setattr(store.backends.os, "access",
                        lambda p, mode: False if mode & os.W_OK else real_access(p, mode))
    assert main(PD + ["--db", str(tmp_path / "x.db")]) == 2
    err = capsys.readouterr().err
    assert "--db" in err and "not writable" in err and not fake_sample


def test_outdir_is_created_before_the_sweep(tmp_path, capsys, fake_sample):
    outdir = tmp_path / "new" / "figs"
    assert main(["demo", "--n", "30", "--phi0", "0.7", "0.8", "--samples", "1", "--workers",
                 "1", "--no-composite", "--db", str(tmp_path / "d.db"),
                 "--outdir", str(outdir)]) == 0
    assert list(outdir.glob("*.png"))


@pytest.mark.parametrize("command", ["rope", "phase-diagram"])
def test_a_failed_write_after_the_work_keeps_the_result(command, tmp_path, capsys, fake_sample,
                                                        monkeypatch):
    from ase.db.sqlite import SQLite3Database

    def full_disk(self, *args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(SQLite3Database, "write", full_disk)
    db = str(tmp_path / "x.db")
    argv = (ROPE if command == "rope" else PD) + ["--db", db]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and "No space left on device" in err
    fallback = db + ".unsaved.json"
    assert fallback in err and "--insert-into" in err
    monkeypatch.undo()
    rows = store.read_rows(fallback)
    assert len(rows) == len(fake_sample) == (1 if command == "rope" else 2)
    assert store.read_rows(db) == []


def test_plot_a_database_of_another_program(tmp_path, capsys):
    from ase import Atoms

    db = tmp_path / "foreign.db"
    with ase.db.connect(str(db)) as con:
        con.write(Atoms("H2", positions=[[0, 0, 0], [0, 0, 0.7]]), relaxed=True)
        con.write(Atoms("H2", positions=[[0, 0, 0], [0, 0, 0.7]]), dim=2, phi0="high")
        con.write(Atoms("H2", positions=[[0, 0, 0], [0, 0, 0.7]]), version=7)
    assert main(["plot", "--db", str(db), "--outdir", str(tmp_path / "figs")]) == 2
    captured = capsys.readouterr()
    assert "no asestiff rope-model or composite rows" in captured.err
    assert "Traceback" not in captured.err
    assert "3 rows are not asestiff rope-model results" in captured.out
    # Mixed with real rows (and one foreign row shaped like them, of version 7):
    # the figure is drawn from the asestiff rows.
    for seed, phi0 in enumerate((0.65, 0.75)):
        store.write_result(str(db), sweep_tasks.rope_result(2, 30, phi0, 1.0, seed),
                           dict(dim=2, n=30, phi0=phi0, lambda_c=1.0, seed=seed))
    with ase.db.connect(str(db)) as con:
        con.write(Atoms("H"), dim=2, n=30, phi0=0.7, lambda_c=1.0, seed=0, task="x1",
                  version=7)
    assert main(["plot", "--db", str(db), "--outdir", str(tmp_path / "figs")]) == 0
    out = capsys.readouterr().out
    assert "3 rows are not asestiff rope-model results" in out
    assert "1 rows of asestiff < 0." in out                   # version 7 is not asestiff's
    assert (tmp_path / "figs" / "phase_diagram_2d_n30.png").exists()


def test_plot_counts_duplicated_samples_once(tmp_path, capsys, fake_sample):
    db = str(tmp_path / "dup.db")
    assert main(PD + ["--db", db]) == 0
    (first, *_) = store.read_rows(db)
    params = dict(dim=2, n=30, phi0=first["phi0"], lambda_c=1.0, seed=first["seed"],
                  protocol=json.loads(first["protocol"]))
    store.write_result(db, recording_task(2, 30, first["phi0"], 1.0, first["seed"]), params,
                       unique=False)                           # as two old sweeps did
    capsys.readouterr()
    assert main(["plot", "--db", db, "--outdir", str(tmp_path / "figs")]) == 0
    assert "1 duplicate rows (a sample stored twice) counted once" in capsys.readouterr().out
    assert main(PD + ["--db", db]) == 0                       # the summary table too
    out = capsys.readouterr().out
    assert "note: summary: 1 duplicate rows" in out and "0 samples computed, 2 already" in out


# -- SIGTERM (issue 11, item 9) ---------------------------------------------------------------

@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_stops_the_command_cleanly(tmp_path):
    tests = os.path.dirname(os.path.abspath(__file__))
    piddir = tmp_path / "pids"
    piddir.mkdir()
    db = str(tmp_path / "x.db")
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {tests!r})
        import sweep_tasks
        from asestiff import cli
        from asestiff.protocols import compression

        def sample(dim, n, phi0, lambda_c, seed, **protocol):
            return sweep_tasks.sleepy_task(dim, n, phi0, lambda_c, seed, piddir={str(piddir)!r},
                                           quick_seeds=())

        compression.run_sample = sample
        sys.exit(cli.main({PD[:-2] + ["--workers", "2", "--db", db]!r}))
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while len(os.listdir(piddir)) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(os.listdir(piddir)) == 2, proc.stderr.read() if proc.poll() else ""
    finally:
        err = sweep_tasks.sigterm(proc)
    assert proc.returncode == 143, err
    assert "terminated by SIGTERM (a rerun resumes where this stopped)" in err
    assert "Traceback" not in err
    workers = [int(name.split(".")[1]) for name in os.listdir(piddir)]
    deadline = time.monotonic() + 10
    while any(os.path.exists(f"/proc/{pid}") for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(os.path.exists(f"/proc/{pid}") for pid in workers), "workers left running"


# -- the fiber composite: asestiff rheology, plot, demo ----------------------------------------

#: A whole real run at small size (a few seconds): L = 6, two strains per branch.
RH = ["rheology", "--L", "6", "--phi0", "0", "0.3", "--samples", "1", "--workers", "1",
      "--d-eps", "0.1", "--eps-min", "-0.2", "--eps-max", "0.2"]

#: The production sweep being written now (results/fiber3d_fig4.db, never opened here).
PRODUCTION = ["rheology", "--phi0", "0", "0.4", "0.5", "0.3", "0.2", "0.1", "--samples", "1",
              "--d-eps", "0.025", "--eps-min", "-0.35", "--eps-max", "0.4",
              "--db", "results/fiber3d_fig4.db", "--workers", "2"]

#: What the stand-in rheology task was called with, per call.
RHEOLOGY_CALLS = []


def fake_rheology(dim, L, z, phi0, kappa, attached, seed, branch="both", **protocol):
    """Stands in for run_rheology: records its arguments, returns a curve at once.

    G = 1e-3 (1 + 20 (ε + 0.1)²) under compression (G0 = 1.2e-3, a minimum 1e-3 at
    ε = −0.1) and log G = log G0 + 3 (tanh((ε − 0.15)/0.1) + tanh 1.5) under extension
    (the steepest rise at ε = 0.15); H_S/H = ε/0.2 there (½ at ε = 0.1).
    """
    RHEOLOGY_CALLS.append(dict(dim=dim, L=L, z=z, phi0=phi0, kappa=kappa, attached=attached,
                               seed=seed, branch=branch, **protocol))
    import numpy as np
    from ase import Atoms

    eps = {"compression": [-0.3, -0.2, -0.1, 0.0], "extension": [0.0, 0.1, 0.2, 0.3],
           "both": [-0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3]}[branch]
    eps = np.array(eps)
    G = np.where(eps <= 0, 1e-3 * (1 + 20 * (eps + 0.1) ** 2),
                 1.2e-3 * np.exp(3 * (np.tanh((eps - 0.15) / 0.1) + np.tanh(1.5))))
    steps = dict(eps=eps, G=G, G_converged=np.ones(len(eps), bool),
                 converged=np.ones(len(eps), bool),
                 stretch_fraction=np.clip(eps / 0.2, 0, 1), nonaffinity=np.zeros(len(eps)))
    atoms = Atoms("C", positions=[[0, 0, 0]], cell=[L] * 3, pbc=True)
    return dict(atoms=atoms, key_value_pairs=dict(G0=1e-3, converged=True, seconds=0.0),
                data=dict(steps=steps))


@pytest.fixture
def fake_rheo(monkeypatch):
    """run_rheology replaced by fake_rheology (the default task of RheologySweep)."""
    from asestiff.protocols import rheology

    RHEOLOGY_CALLS.clear()
    monkeypatch.setattr(rheology, "run_rheology", fake_rheology)
    return RHEOLOGY_CALLS


def _keys(sweep):
    return [key for key, _ in sweep.tasks()]


def test_rheology_flags_give_the_task_keys_of_the_production_sweep():
    """Resuming results/fiber3d_fig4.db: the command's tasks are those of the sweep that
    Python started with this protocol (the keys hash every protocol entry)."""
    from asestiff import RheologySweep

    args = cli.build_parser().parse_args(PRODUCTION)
    sweep = cli._rheology_sweep(args)
    protocol = dict(d_eps=0.025, eps_min=-0.35, eps_max=0.4,
                    method=["finite-difference", "hessian"])
    direct = RheologySweep([0.0, 0.4, 0.5, 0.3, 0.2, 0.1], L=15, z=4.0, kappa=1e-4,
                           samples=1, db="results/fiber3d_fig4.db", protocol=protocol,
                           workers=2)
    assert sweep.protocol == protocol
    assert len(_keys(sweep)) == 12 and _keys(sweep) == _keys(direct)
    assert [p for _, p in sweep.tasks()] == [p for _, p in direct.tasks()]
    assert (sweep.dim, sweep.attached, sweep.branches, sweep.workers) == (
        3, True, ("compression", "extension"), 2)


def test_rheology_defaults_are_those_of_the_protocol():
    """A flag left at its default is left out of the key only if Rheology means the same."""
    import inspect

    from asestiff import Rheology

    signature = inspect.signature(Rheology).parameters
    for name, value in cli.RHEOLOGY_DEFAULTS.items():
        assert signature[name].default == value, name
    args = cli.build_parser().parse_args(["rheology", "--phi0", "0", "--samples", "1",
                                          "--db", "x.db"])
    assert (args.d_eps, args.eps_min, args.eps_max) == tuple(
        signature[k].default for k in ("d_eps", "eps_min", "eps_max"))
    assert cli._rheology_protocol(args) == dict(d_eps=0.01, eps_min=-0.4, eps_max=0.5,
                                                method=["finite-difference", "hessian"])


@pytest.mark.parametrize("flags, changed", [
    ([], {}),
    (["--dgamma", "0.02"], dict(dgamma=0.02)),
    (["--fmax", "1e-9"], dict(fmax=1e-9)),
    (["--steps", "500"], dict(steps=500)),
    (["--jam-fraction", "0.4"], dict(jam_fraction=0.4)),
    (["--fmax", "1e-10", "--dgamma", "0.01"], {}),              # defaults given explicitly
    (["--method", "hessian"], dict(method=["hessian"])),
    (["--method", "hessian", "finite-difference"], dict(method=["hessian",
                                                                "finite-difference"])),
])
def test_each_rheology_protocol_flag_reaches_the_task_and_the_row(flags, changed, tmp_path,
                                                                  capsys, fake_rheo):
    db = str(tmp_path / "x.db")
    assert main(RH + ["--db", db] + flags) == 0, capsys.readouterr().err
    expected = {**dict(d_eps=0.1, eps_min=-0.2, eps_max=0.2,
                       method=["finite-difference", "hessian"]), **changed}
    assert len(fake_rheo) == 4
    for call in fake_rheo:
        assert {k: v for k, v in call.items()
                if k not in store.FIBER_SCHEMA.names} == expected
    for row in store.read_rows(db):
        assert json.loads(row["protocol"]) == expected


def test_rheology_sample_flags_reach_the_tasks(tmp_path, capsys, fake_rheo):
    db = str(tmp_path / "x.db")
    assert main(["rheology", "--dim", "2", "--L", "7", "--z", "3.5", "4", "--phi0", "0.2",
                 "--kappa", "1e-3", "--detached", "--branches", "both", "--samples", "2",
                 "--seed0", "3", "--workers", "1", "--db", db]) == 0
    assert sorted((c["z"], c["seed"]) for c in fake_rheo) == [(3.5, 3), (3.5, 4), (4.0, 3),
                                                              (4.0, 4)]
    assert {(c["dim"], c["L"], c["phi0"], c["kappa"], c["attached"], c["branch"])
            for c in fake_rheo} == {(2, 7, 0.2, 1e-3, False, "both")}
    assert len(store.read_rows(db, model="fiber")) == 4


def test_rheology_summary_table(tmp_path, capsys, fake_rheo):
    db = str(tmp_path / "x.db")
    assert main(RH + ["--db", db, "--samples", "2"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"asestiff {__version__}: RheologySweep(phi0=(0.0, 0.3)")
    assert "8 tasks (sample branches) computed, 0 already" in out
    lines = out.splitlines()
    head = next(i for i, line in enumerate(lines) if "eps(G_min)" in line)
    for line, phi0 in zip(lines[head + 1:head + 3], ("0.000", "0.300")):
        # phi0, n, G0, G_min and its (interior) strain, eps_c,ext by both definitions
        assert line.split() == ["4.00", "1e-04", phi0, "2", "1.200e-03", "1.000e-03",
                                "-0.100", "0.150", "0.100", "0"], line
    assert "G by finite-difference" in out
    assert main(RH + ["--db", db, "--samples", "2"]) == 0         # resumes
    assert "0 tasks (sample branches) computed, 8 already" in capsys.readouterr().out
    assert len(fake_rheo) == 8


def test_rheology_real_run_resume_and_plot(tmp_path, capsys):
    db = str(tmp_path / "fiber.db")
    assert main(RH + ["--db", db]) == 0
    out, err = capsys.readouterr()
    # One line per step (issue 29, item 7): ε = 0 and two steps per branch and phi0.
    assert err.count(": eps = ") == 12
    assert "rheology seed 0, phi0 0.3, z 4, kappa 0.0001, extension: eps = +0.2000" in err
    assert not os.path.exists(db + ".checkpoints")     # deleted with their rows
    assert __version__ in out and "4 tasks (sample branches) computed" in out
    assert "RheologySweep(phi0=(0.0, 0.3), dim=3, L=6" in out
    rows = store.read_rows(db)
    assert len(rows) == 4 and all(r["model"] == "fiber" for r in rows)
    assert main(RH + ["--db", db]) == 0
    assert "0 tasks (sample branches) computed, 4 already" in capsys.readouterr().out
    figs = tmp_path / "figs"
    assert main(["plot", "--db", db, "--outdir", str(figs)]) == 0
    out = capsys.readouterr().out
    assert "eps_c,ext = " in out and (figs / "fig4a_G.png").stat().st_size > 0
    assert "not asestiff rope-model" not in out


def _rope_db(path, phi0s=(0.3,), lambdas=(1.0, 1.4), dim=3, n=20):
    for seed in range(2):
        for phi0 in phi0s:
            for lambda_c in lambdas:
                store.write_result(str(path), sweep_tasks.rope_result(dim, n, phi0, lambda_c,
                                                                      seed),
                                   dict(dim=dim, n=n, phi0=phi0, lambda_c=lambda_c, seed=seed))
    return str(path)


@pytest.fixture
def fake_figures(monkeypatch):
    """plot.rheology_figures replaced by a recorder (writes one empty PNG)."""
    calls = []

    def figures(rows, outdir, *, eps_c=None, eps_c_ext=None, dpi=200, prefix="", source=None,
                keep=None, modulus="G", eps_c_note=None):
        calls.append(dict(rows=list(rows), eps_c=eps_c, eps_c_ext=eps_c_ext, modulus=modulus,
                          eps_c_note=eps_c_note))
        path = os.path.join(outdir, f"{prefix}fig4a_G.png")
        open(path, "wb").close()
        return [path]

    monkeypatch.setattr(plot, "rheology_figures", figures, raising=False)
    return calls


def test_plot_passes_the_measured_eps_c_ext_and_the_rope_prediction(tmp_path, capsys,
                                                                    fake_rheo, fake_figures):
    db = str(tmp_path / "x.db")
    assert main(RH + ["--db", db, "--samples", "2"]) == 0
    figs = str(tmp_path / "figs")
    assert main(["plot", "--db", db, "--outdir", figs]) == 0
    (call,) = fake_figures
    assert len(call["rows"]) == 8 and call["eps_c"] is None
    # the fake's steepest log G between its strains is interpolated at its centre, 0.15
    assert call["eps_c_ext"] == dict(inflection=pytest.approx(0.15),
                                     half_stretch=pytest.approx(0.1), used="inflection")
    assert "eps_c,ext = 0.1500 (inflection of log G at phi0 = 0, mean of 2 seeds" in (
        capsys.readouterr().out)

    # lambda_c = 1 + 0.15 lies between the stored 1.0 and 1.4; phi0 = 0 needs none
    rope = _rope_db(tmp_path / "rope.db")
    fake_figures.clear()
    assert main(["plot", "--db", db, "--outdir", figs, "--rope-db", rope]) == 0
    (call,) = fake_figures
    expected = -0.1 * 1.15 - 0.005 + 0.05 * 0.3       # sweep_tasks.rope_result's eps_c
    assert list(call["eps_c"]) == [0.3]
    assert call["eps_c"][0.3]["mean"] == pytest.approx(expected)
    out = capsys.readouterr().out
    assert "predicted eps_c(phi0, lambda_c = 1.1500) of the 3D rope model (N = 20)" in out

    # the paper's value instead of the measured one: lambda_c = 1.3
    fake_figures.clear()
    assert main(["plot", "--db", db, "--outdir", figs, "--rope-db", rope,
                 "--eps-c-ext", "0.3"]) == 0
    (call,) = fake_figures
    assert call["eps_c_ext"]["inflection"] == 0.3 and call["eps_c_ext"]["used"] == "inflection"
    assert call["eps_c"][0.3]["mean"] == pytest.approx(-0.1 * 1.3 - 0.005 + 0.015)
    assert "eps_c,ext = 0.3 (given)" in capsys.readouterr().out


def test_plot_without_a_rope_prediction_says_why(tmp_path, capsys, fake_rheo, fake_figures):
    db = str(tmp_path / "x.db")
    assert main(RH + ["--db", db]) == 0
    rope = _rope_db(tmp_path / "rope.db", lambdas=(1.2, 1.4))     # 1.15 is outside
    capsys.readouterr()
    assert main(["plot", "--db", db, "--outdir", str(tmp_path / "f"), "--rope-db", rope]) == 0
    out = capsys.readouterr().out
    assert "note: no predicted eps_c at phi0 = 0.3: lambda_c = 1.15" in out
    assert "no collapse figure" in out and fake_figures[-1]["eps_c"] is None
    assert main(["plot", "--db", db, "--outdir", str(tmp_path / "f"),
                 "--rope-db", str(tmp_path / "none.db")]) == 2
    err = capsys.readouterr().err
    assert "argument --rope-db" in err and "Traceback" not in err


def test_plot_takes_a_prediction_file_instead_of_a_rope_database(tmp_path, capsys, fake_rheo,
                                                                  fake_figures):
    db = str(tmp_path / "x.db")
    assert main(RH + ["--db", db]) == 0
    pred = tmp_path / "eps_c.json"
    pred.write_text(json.dumps(dict(what="gap-slack rope model", eps_c={
        "0.3": dict(mean=-0.22, sd=0.007), "0.5": dict(mean=-0.04)})))
    capsys.readouterr()
    assert main(["plot", "--db", db, "--outdir", str(tmp_path / "f"), "--eps-c", str(pred)]) == 0
    call = fake_figures[-1]
    assert call["eps_c"] == {0.3: dict(mean=-0.22, sd=0.007),
                             0.5: dict(mean=-0.04, sd=pytest.approx(float("nan"), nan_ok=True))}
    assert call["eps_c_note"] == "gap-slack rope model"
    assert "predicted eps_c (gap-slack rope model): 0.3: -0.2200, 0.5: -0.0400" in (
        capsys.readouterr().out)
    # the rope database's prediction names no source: the paper's reading
    fake_figures.clear()
    assert main(["plot", "--db", db, "--outdir", str(tmp_path / "f")]) == 0
    assert fake_figures[-1]["eps_c_note"] is None


@pytest.mark.parametrize("content, why", [
    ("{", "not JSON"),
    (json.dumps(dict(eps_c={"0.3": -0.2})), '"what"'),
    (json.dumps(dict(what="x", eps_c={})), '"eps_c"'),
    (json.dumps(dict(what="x", eps_c={"0.3": dict(mean=0.2)})), "eps_c < 0"),
    (json.dumps(dict(what="x", eps_c={"a": dict(mean=-0.2)})), "entry 'a'"),
    (json.dumps(dict(what="x", eps_c={"0.3": dict(sd=0.1)})), "entry '0.3'"),
])
def test_plot_rejects_a_bad_prediction_file_naming_the_flag(tmp_path, capsys, content, why):
    pred = tmp_path / "eps_c.json"
    pred.write_text(content)
    db = tmp_path / "x.db"
    store.write_result(str(db), sweep_tasks.rope_result(3, 20, 0.3, 1.0, 0),
                       dict(dim=3, n=20, phi0=0.3, lambda_c=1.0, seed=0))
    assert main(["plot", "--db", str(db), "--outdir", str(tmp_path / "f"),
                 "--eps-c", str(pred)]) == 2
    err = capsys.readouterr().err
    assert "argument --eps-c" in err and why in err and "Traceback" not in err


def test_plot_refuses_two_predictions(tmp_path, capsys):
    rope = _rope_db(tmp_path / "rope.db")
    pred = tmp_path / "eps_c.json"
    pred.write_text(json.dumps(dict(what="x", eps_c={"0.3": -0.2})))
    assert main(["plot", "--db", rope, "--outdir", str(tmp_path / "f"), "--rope-db", rope,
                 "--eps-c", str(pred)]) == 2
    assert "not allowed with --rope-db" in capsys.readouterr().err


def test_plot_a_mixed_database_draws_both_models(tmp_path, capsys, fake_rheo, fake_figures):
    db = str(tmp_path / "mixed.db")
    assert main(RH + ["--db", db, "--phi0", "0.3"]) == 0           # no phi0 = 0: no eps_c,ext
    for seed, phi0 in enumerate((0.65, 0.75)):
        store.write_result(db, sweep_tasks.rope_result(2, 30, phi0, 1.0, seed),
                           dict(dim=2, n=30, phi0=phi0, lambda_c=1.0, seed=seed))
    capsys.readouterr()
    figs = tmp_path / "figs"
    assert main(["plot", "--db", db, "--outdir", str(figs)]) == 0
    out = capsys.readouterr().out
    assert (figs / "phase_diagram_2d_n30.png").exists() and (figs / "fig4a_G.png").exists()
    assert "not asestiff rope-model" not in out
    (call,) = fake_figures
    assert len(call["rows"]) == 2 and call["eps_c_ext"] is None


@pytest.mark.parametrize("flags, flag", [
    (["--phi0", "0.7"], "--phi0"), (["--phi0", "-0.1"], "--phi0"),
    (["--phi0", "nan"], "--phi0"), (["--d-eps", "0"], "--d-eps"),
    (["--d-eps", "-0.01"], "--d-eps"), (["--d-eps", "1"], "--d-eps"),
    (["--d-eps", "inf"], "--d-eps"), (["--eps-min", "0.1"], "--eps-min"),
    (["--eps-min", "-1"], "--eps-min"), (["--eps-max", "0"], "--eps-max"),
    (["--eps-max", "nan"], "--eps-max"), (["--L", "4"], "--L"), (["--L", "6.5"], "--L"),
    (["--z", "2"], "--z"), (["--z", "4", "inf"], "--z"), (["--kappa", "0"], "--kappa"),
    (["--samples", "0"], "--samples"), (["--seed0", "-1"], "--seed0"),
    (["--method", "secant"], "--method"), (["--branches", "sideways"], "--branches"),
    (["--jam-fraction", "1.5"], "--jam-fraction"), (["--jam-fraction", "0"], "--jam-fraction"),
    (["--fmax", "0"], "--fmax"), (["--steps", "0"], "--steps"), (["--dgamma", "-1"], "--dgamma"),
    (["--dim", "4"], "--dim"), (["--workers", "0"], "--workers"),
])
def test_rheology_flags_must_be_in_range(flags, flag, tmp_path, capsys, fake_rheo):
    with pytest.raises(SystemExit) as info:
        main(RH + ["--db", str(tmp_path / "x.db")] + flags)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}" in err and "Traceback" not in err
    assert not fake_rheo and not (tmp_path / "x.db").exists()


@pytest.mark.parametrize("argv", [
    ["rheology", "--phi0", "0", "--samples", "1"],
    ["rheology", "--phi0", "0", "--db", "x.db"],
    ["rheology", "--samples", "1", "--db", "x.db"],
    ["rheology", "--phi0", "0", "--samples", "1", "--db", "x.db", "--workers", "2",
     "--scheduler", "tcp://localhost:1"],
])
def test_rheology_required_and_exclusive_flags(argv, capsys, fake_rheo):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    assert "error" in capsys.readouterr().err and not fake_rheo


@pytest.mark.parametrize("flags, flag, text", [
    (["--phi0", "0.6"], "--phi0", "largest inclusion fraction of the 3D composite"),
    (["--z", "8"], "--z", "z0 = 8"),
    (["--dim", "2", "--z", "5.5"], "--z", "z0 = 5.5"),
    (["--method", "hessian", "hessian"], "--method", "names a method twice"),
    (["--db", "{tmp}/missing/x.db"], "--db", "does not exist"),
])
def test_rheology_inputs_are_checked_before_any_work(flags, flag, text, tmp_path, capsys,
                                                     fake_rheo):
    argv = RH + ["--db", str(tmp_path / "x.db")] + [f.replace("{tmp}", str(tmp_path))
                                                    for f in flags]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"argument {flag}" in err and text in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not fake_rheo and not (tmp_path / "x.db").exists()


def test_rheology_on_a_broken_database_fails_before_any_work(tmp_path, capsys, fake_rheo):
    db = tmp_path / "bad.db"
    db.write_bytes(bytes(range(256)) * 8)
    assert main(RH + ["--db", str(db)]) == 2
    err = capsys.readouterr().err
    assert "--db" in err and "cannot be read as an ase.db database" in err
    assert not fake_rheo


def _failing_rheology(dim, L, z, phi0, kappa, attached, seed, branch="both", **protocol):
    if phi0 > 0:
        raise RuntimeError("no room for the inclusions")
    return fake_rheology(dim, L, z, phi0, kappa, attached, seed, branch, **protocol)


def test_rheology_failed_tasks_exit_1(tmp_path, capsys, monkeypatch):
    from asestiff.protocols import rheology

    monkeypatch.setattr(rheology, "run_rheology", _failing_rheology)
    db = str(tmp_path / "x.db")
    assert main(RH + ["--db", db]) == 1
    out = capsys.readouterr().out
    assert "2 tasks (sample branches) computed, 0 already in" in out and "2 failed" in out
    assert len(store.read_rows(db)) == 2


def test_rheology_failed_write_keeps_the_results(tmp_path, capsys, fake_rheo, monkeypatch):
    from ase.db.sqlite import SQLite3Database

    def full_disk(self, *args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(SQLite3Database, "write", full_disk)
    db = str(tmp_path / "x.db")
    assert main(RH + ["--db", db]) == 1
    err = capsys.readouterr().err
    fallback = db + ".unsaved.json"
    assert fallback in err and "--insert-into" in err and "Traceback" not in err
    monkeypatch.undo()
    assert len(store.read_rows(fallback)) == 4 and store.read_rows(db) == []


def test_plot_keeps_a_figure_another_database_drew(tmp_path, capsys):
    """Figures of two databases share names in one folder (a λ_c sweep's λ_c = 1 rows
    make a phase diagram under Fig. 2b's name): `asestiff plot` keeps a PNG another
    database drew, says so and exits 1; --overwrite replaces it."""
    import shutil

    from asestiff.plot import figure_source

    a = tmp_path / "a.db"
    argv = ["phase-diagram", "--dim", "2", "--n", "30", "--phi0", "0.65", "0.75",
            "--samples", "1", "--db", str(a), "--workers", "1", "--d-eps", "-0.04"]
    assert main(argv) == 0
    b = tmp_path / "b.db"
    shutil.copy(a, b)
    figs = tmp_path / "figs"
    assert main(["plot", "--db", str(a), "--outdir", str(figs)]) == 0
    (png,) = figs.glob("phase_diagram_*.png")
    assert figure_source(png) == "a.db"
    before = png.read_bytes()
    assert main(["plot", "--db", str(a), "--outdir", str(figs)]) == 0  # same database: replaced
    capsys.readouterr()
    assert main(["plot", "--db", str(b), "--outdir", str(figs)]) == 1
    out = capsys.readouterr().out
    assert f"kept {png}: drawn from a.db, not b.db" in out and "--overwrite" in out
    assert png.read_bytes() == before
    assert main(["plot", "--db", str(b), "--outdir", str(figs), "--overwrite"]) == 0
    assert figure_source(png) == "b.db"


# -- asestiff summary -------------------------------------------------------------------------

def _summary_rows(out, header):
    """The table lines under the block header that starts with ``header``, split."""
    lines = out.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header))
    rows = []
    for line in lines[start + 2:]:
        if not line or not line[0] == " " or line.startswith("  not certain"):
            break
        rows.append(line.split())
    return rows


def test_summary_counts_samples_certainty_and_times(tmp_path, capsys, monkeypatch):
    """Per minor version and point: samples, seed ranges, eps_c/eps_j mean and sd, how
    many are certain (and why not), time per sample; computed from the rows written."""
    import asestiff
    import numpy as np

    db = str(tmp_path / "s.db")
    made = []
    for seed, certain, seconds in ((0, True, 10.0), (1, False, 30.0), (2, True, 20.0),
                                   (5, True, 40.0)):
        result = sweep_tasks.rope_result(3, 20, 0.3, 1.3, seed)
        kvp = result["key_value_pairs"]
        kvp.update(eps_c_certain=certain, eps_j_certain=True, seconds=seconds,
                   seconds_packing=1.0,
                   eps_c_reason="" if certain else "eps_c: capped (a test's reason)")
        store.write_result(db, result, dict(dim=3, n=20, phi0=0.3, lambda_c=1.3, seed=seed))
        made.append(kvp)
    monkeypatch.setattr(asestiff._version, "__version__", "0.2.0")         # an older minor version
    store.write_result(db, sweep_tasks.rope_result(3, 20, 0.3, 1.3, 0),
                       dict(dim=3, n=20, phi0=0.3, lambda_c=1.3, seed=0, protocol={"x": 1}))
    monkeypatch.undo()
    assert main(["summary", "--db", db]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"{db}: 5 rope-model samples, 0 composite")
    minor = ".".join(__version__.split(".")[:2])
    total = sum(k["seconds"] for k in made)     # the build is part of `seconds`
    assert f"rope model, asestiff {minor}: 4 samples, {total:.1f} s of per-sample" in out
    (line,) = _summary_rows(out, f"rope model, asestiff {minor}")
    eps_c = [k["eps_c"] for k in made]
    eps_j = [k["eps_j"] for k in made]
    assert line == ["3", "20", "0.300", "1.300", "-", "4", "0-2,5",
                    f"{np.mean(eps_c):.4f}", f"{np.std(eps_c, ddof=1):.4f}", "3/4",
                    f"{np.mean(eps_j):.4f}", f"{np.std(eps_j, ddof=1):.4f}", "4/4",
                    f"{total / 4:.1f}"]
    assert ("not certain: eps_c of phi0 = 0.3, lambda_c = 1.3, seed 1: eps_c: capped "
            "(a test's reason)") in out
    (old,) = _summary_rows(out, "rope model, asestiff 0.2")           # no certainty recorded
    assert old[5:7] == ["1", "0"] and old[9] == "-" and old[12] == "-"
    assert out.index("asestiff 0.2") > out.index(f"asestiff {minor}:")  # newest first
    assert "protocol a" not in out                             # one protocol per block
    # A second protocol at the same point: its own line, lettered, the protocols listed.
    store.write_result(db, sweep_tasks.rope_result(3, 20, 0.3, 1.3, 7),
                       dict(dim=3, n=20, phi0=0.3, lambda_c=1.3, seed=7,
                            protocol={"refine": 2}))
    assert main(["summary", "--db", db]) == 0
    out = capsys.readouterr().out
    protocols = sorted({r["protocol"] for r in store.read_rows(db)
                        if r["version"] == __version__})         # lettered in this order
    assert f"  protocol a: {protocols[0]}" in out and f"  protocol b: {protocols[1]}" in out
    refined = "ab"[[json.loads(p).get("refine") for p in protocols].index(2)]
    lines = {line[4]: line[5:7] for line in _summary_rows(out, f"rope model, asestiff {minor}")}
    assert lines == {refined: ["1", "7"], "ab".replace(refined, ""): ["4", "0-2,5"]}


def test_summary_of_a_composite_database(tmp_path, capsys, fake_rheo):
    db = str(tmp_path / "x.db")
    assert main(RH + ["--db", db, "--samples", "2"]) == 0
    capsys.readouterr()
    assert main(["summary", "--db", db]) == 0
    out = capsys.readouterr().out
    rows = store.read_rows(db)
    assert out.startswith(f"{db}: 0 rope-model samples, {len(rows)} composite")
    lines = _summary_rows(out, "fiber composite, asestiff")
    assert len(lines) == len({(r["phi0"], r["branch"]) for r in rows})
    for line in lines:
        assert line[7:11] == ["-", "2", "0-1", "2/2"] and float(line[11]) == pytest.approx(1e-3)


def test_summary_of_an_empty_or_missing_database_is_a_clear_error(tmp_path, capsys):
    assert main(["summary", "--db", str(tmp_path / "none.db")]) == 2
    assert "--db" in capsys.readouterr().err
    empty = tmp_path / "empty.db"
    ase.db.connect(str(empty)).write(__import__("ase").Atoms("H"))
    assert main(["summary", "--db", str(empty)]) == 2
    assert "holds no asestiff" in capsys.readouterr().err


def test_a_closed_output_pipe_stops_quietly(tmp_path):
    """`asestiff summary --db X | head -1`: exit 141 (128 + SIGPIPE) without a traceback
    or an error line, as Unix tools stop."""
    db = _rope_db(tmp_path / "r.db")
    proc = subprocess.Popen([sys.executable, "-m", "asestiff.cli", "summary", "--db", db],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()                      # before the command writes its first line
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert err == ""


def test_plot_only_some_phi0(tmp_path, capsys, fake_sample):
    # Fig. S3's two phi0 beside other sweeps in one database: --phi0 draws only those.
    db = str(tmp_path / "lam.db")
    assert main(["phase-diagram", "--dim", "2", "--n", "30", "--phi0", "0.6", "0.7", "0.8",
                 "--lambda-c", "1", "1.2", "--samples", "1", "--workers", "1", "--db", db]) == 0
    capsys.readouterr()
    figs = tmp_path / "figs"
    assert main(["plot", "--db", db, "--outdir", str(figs), "--phi0", "0.6", "0.7"]) == 0
    out = capsys.readouterr().out
    assert "--phi0: 4 of 6 rope-model rows are at phi0 = 0.6 0.7" in out
    names = sorted(p.name for p in figs.glob("*.png"))
    assert "lambda_diagram_2d_n30_phi0.6.png" in names and "eps_c_family_2d_n30.png" in names
    assert "lambda_diagram_2d_n30_phi0.8.png" not in names
    assert main(["plot", "--db", db, "--outdir", str(tmp_path / "none"), "--phi0", "0.5"]) == 2
    assert "argument --phi0:" in capsys.readouterr().err


def test_plot_draws_the_rows_of_several_databases_together(tmp_path, capsys, fake_rheo,
                                                           fake_figures):
    """--db A B: the SI series beside Fig. 4's reference curves (one call, both stores'
    rows; the PNGs name both as their source)."""
    first, second = str(tmp_path / "fig4.db"), str(tmp_path / "si.db")
    assert main(RH + ["--db", first, "--phi0", "0.3"]) == 0
    assert main(RH + ["--db", second, "--phi0", "0.3", "--kappa", "1e-3"]) == 0
    capsys.readouterr()
    assert main(["plot", "--db", first, second, "--outdir", str(tmp_path / "f")]) == 0
    (call,) = fake_figures
    assert sorted(r["kappa"] for r in call["rows"]) == [1e-4, 1e-4, 1e-3, 1e-3]
    assert call["modulus"] == "G"
    assert main(["plot", "--db", first, "--outdir", str(tmp_path / "f"), "--overwrite",
                 "--modulus", "G_hessian"]) == 0
    assert fake_figures[-1]["modulus"] == "G_hessian"
    assert main(["plot", "--db", first, str(tmp_path / "none.db"),
                 "--outdir", str(tmp_path / "f")]) == 2
    err = capsys.readouterr().err
    assert "argument --db" in err and "none.db" in err and "Traceback" not in err


def test_rheology_flags_resume_the_fig4_tasks():
    """--placement and --jam-fraction: the command's task keys are those of tutorial 4's
    Fig. 4 run at phi0 = 0.4 (equilibrated placement, jamming stop under compression), so
    the command resumes and extends it (e.g. more seeds, or other sizes on a cluster)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "tutorials" / "04_fig4_statistics.py"
    spec = importlib.util.spec_from_file_location("fig4", path)
    fig4 = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fig4)
    common = ["rheology", "--phi0", "0.4", "--L", "15", "--samples", "1", "--d-eps", "0.025",
              "--eps-min", "-0.35", "--eps-max", "0.5", "--method", "hessian",
              "--placement", "equilibrated", "--db", "unused.db"]
    keys = {}
    for branch, extra in (("compression", ["--jam-fraction", "0.95"]), ("extension", [])):
        args = cli.build_parser().parse_args(common + ["--branches", branch] + extra)
        keys[branch] = _keys(cli._rheology_sweep(args))
    wanted = fig4.tasks([0.4], range(1), 0, 15)
    from asestiff.protocols.rheology import FIBER_RHEOLOGY

    assert keys["compression"] + keys["extension"] == [FIBER_RHEOLOGY.key(t) for t in wanted]
    args = cli.build_parser().parse_args(common[:-4] + ["--db", "unused.db"])
    assert "placement" not in cli._rheology_protocol(args)  # 'auto' is not named
    # The finite-size study's commands (docs/figures/README.md, "(5)") at L = 20 are the
    # tutorial's --L 20 tasks, φ0 = 0 and 0.3 (default placement) and 0.4, seed-major.
    args = cli.build_parser().parse_args(common[:2] + ["0", "0.3"] + common[3:4] + ["20"]
                                         + common[5:-4] + ["--seed0", "2", "--db", "u.db"])
    small = _keys(cli._rheology_sweep(args))
    wanted = fig4.tasks([0.0, 0.3], range(2, 3), 0, 20)
    assert sorted(small) == sorted(FIBER_RHEOLOGY.key(t) for t in wanted)
    assert all(t["L"] == 20 and t["seed"] == 2 for t in wanted)
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(common[:-3] + ["nowhere", "--db", "x.db"])


def test_plot_where_draws_one_part_of_a_store(tmp_path, capsys, fake_rheo, fake_figures):
    """--where KEY=VALUE: only the rows that hold every pair are drawn (one size of a store
    that holds several); numbers compare as numbers, booleans as true/false; a key no row
    has, a selection that leaves nothing, or a malformed pair is an error naming --where."""
    db = str(tmp_path / "x.db")
    assert main(RH + ["--db", db]) == 0                        # L = 6: 2 phi0 x 2 branches
    assert main(RH[:1] + ["--L", "7"] + RH[3:] + ["--db", db, "--detached"]) == 0
    figs = str(tmp_path / "f")
    assert main(["plot", "--db", db, "--outdir", figs]) == 0
    assert len(fake_figures[-1]["rows"]) == 8
    assert main(["plot", "--db", db, "--outdir", figs, "--overwrite", "--where", "L=7"]) == 0
    rows = fake_figures[-1]["rows"]
    assert len(rows) == 4 and {r["L"] for r in rows} == {7}
    assert not any(r["attached"] for r in rows)
    assert main(["plot", "--db", db, "--outdir", figs, "--overwrite",
                 "--where", "attached=true", "phi0=0.30"]) == 0
    rows = fake_figures[-1]["rows"]
    assert len(rows) == 2 and {(r["L"], r["phi0"]) for r in rows} == {(6, 0.3)}
    # KEY=V1,V2: any of the values (each compared as above)
    assert main(["plot", "--db", db, "--outdir", figs, "--overwrite",
                 "--where", "L=6.0,7", "attached=true"]) == 0
    assert len(fake_figures[-1]["rows"]) == 4
    assert main(["plot", "--db", db, "--outdir", figs, "--overwrite",
                 "--where", "L=6,8"]) == 0
    assert {r["L"] for r in fake_figures[-1]["rows"]} == {6}
    capsys.readouterr()
    for where, why in ((["L=8"], "no row has L = 8"), (["colour=red"], "no row has the key"),
                       (["L"], "is not KEY=VALUE"), (["attached=maybe"], "no row has")):
        assert main(["plot", "--db", db, "--outdir", figs, "--where"] + where) == 2
        err = capsys.readouterr().err
        assert "argument --where" in err and why in err and "Traceback" not in err


def test_detached_rheology_anticipates_contacts_and_resumes_tutorial_5(capsys):
    """--detached relaxes with contact_reach 3e-4 (DETACHED_CONTACT_REACH) unless
    --contact-reach says otherwise: its task keys are tutorial 5's S12 tasks (3e-4) or, with
    --contact-reach 0, those written before the option (no relax key). A negative reach is
    refused, naming the flag."""
    import importlib.util
    from pathlib import Path

    from asestiff.defaults import DETACHED_CONTACT_REACH
    from asestiff.protocols.rheology import FIBER_RHEOLOGY

    path = Path(__file__).resolve().parents[1] / "tutorials" / "05_si_statistics.py"
    spec = importlib.util.spec_from_file_location("si", path)
    si = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(si)
    common = ["rheology", "--phi0", "0.2", "--L", "15", "--samples", "1", "--d-eps", "0.025",
              "--eps-min", "-0.35", "--eps-max", "0.5", "--method", "hessian", "--detached",
              "--db", "unused.db"]
    for reach, extra in ((DETACHED_CONTACT_REACH, []), (0.0, ["--contact-reach", "0"])):
        args = cli.build_parser().parse_args(common + extra)
        protocol = cli._rheology_protocol(args)
        assert protocol.get("relax") == (dict(contact_reach=reach) if reach else None)
        wanted = [t for t in si.tasks(["S12"], range(1), sizes={"S12": 15}, reach=reach)
                  if t["phi0"] == 0.2]
        assert _keys(cli._rheology_sweep(args)) == [FIBER_RHEOLOGY.key(t) for t in wanted]
    attached = [a for a in common if a != "--detached"]
    assert "relax" not in cli._rheology_protocol(cli.build_parser().parse_args(attached))
    args = cli.build_parser().parse_args(attached + ["--contact-reach", "1e-3"])
    assert cli._rheology_protocol(args)["relax"] == dict(contact_reach=1e-3)
    capsys.readouterr()
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(common + ["--contact-reach", "-1"])
    assert "--contact-reach" in capsys.readouterr().err
