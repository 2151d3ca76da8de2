"""The ``asestiff`` command line."""

import pytest

from asestiff import __version__
from asestiff.cli import main


def test_demo_runs_and_prints_a_table(capsys):
    assert main(["demo", "--n", "40", "--steps", "2"]) == 0
    out = capsys.readouterr().out
    assert __version__ in out and "N = 40" in out
    lines = out.splitlines()
    header = next(i for i, line in enumerate(lines) if line.split()[:2] == ["eps", "H/V"])
    rows = [line.split() for line in lines[header + 1:] if line.strip()]
    assert len(rows) == 2
    # Strain steps k · d_eps (whatever the default step, it compresses).
    d_eps = float(rows[0][0])
    assert d_eps < 0
    for k, row in enumerate(rows, start=1):
        assert float(row[0]) == pytest.approx(k * d_eps, rel=1e-2)  # printed to 3 decimals
        assert float(row[1]) >= 0
        assert row[-1] in ("True", "False")


def test_demo_3d(capsys):
    assert main(["demo", "--dim", "3", "--n", "30", "--steps", "1", "--lambda-c", "1.1"]) == 0
    assert "3D" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [
    ["demo", "--phi0", "2"],
    ["demo", "--phi0", "0"],
    ["demo", "--n", "0"],
    ["demo", "--n", "many"],
    ["demo", "--dim", "4"],
    ["demo", "--d-eps", "0.01"],
    ["demo", "--d-eps", "-0.5", "--steps", "2"],
    ["demo", "--lambda-c", "0"],
    ["demo", "--nonsense"],
    ["no-such-command"],
])
def test_bad_arguments_exit_nonzero_without_traceback(argv, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code not in (0, None)
    err = capsys.readouterr().err
    assert "Traceback" not in err and "error" in err


def test_no_command_prints_help(capsys):
    assert main([]) != 0
    assert "usage" in capsys.readouterr().out.lower()


def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert __version__ in capsys.readouterr().out
