"""data/redraw.py: every committed figure is drawn by a command from committed data only,
and the comparison tells equal, different and missing figures apart."""

import subprocess
from pathlib import Path

import numpy as np
import pytest
from matplotlib import pyplot as plt

from conftest import load_script

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def redraw():
    return load_script("data/redraw.py")


def tracked(prefix):
    out = subprocess.run(["git", "ls-files", prefix], cwd=ROOT, capture_output=True, text=True)
    if out.returncode:
        pytest.skip("not a git checkout")
    return set(out.stdout.split())


def test_commands_read_committed_files_only(redraw):
    """Every --db, --eps-c and --rope-db file of every command is tracked under data/."""
    files = tracked("data")
    for folder, argv in redraw.COMMANDS:
        named, flag = [], None
        for arg in argv:
            if arg.startswith("--"):
                flag = arg
            elif flag in ("--db", "--eps-c", "--rope-db"):
                named.append(arg)
        assert named, folder
        for path in named:
            assert path in files, f"{folder or '.'}: {path} is not committed"
    assert any(p.endswith(".gsd") for _, argv in redraw.COMMANDS for p in argv)


def test_compare_tells_same_differs_and_missing(redraw, tmp_path):
    def png(path, value):
        path.parent.mkdir(parents=True, exist_ok=True)
        plt.imsave(path, np.full((4, 5), value), vmin=0, vmax=1, cmap="gray")

    a, b = tmp_path / "committed", tmp_path / "redrawn"
    png(a / "same.png", 0.2), png(b / "same.png", 0.2)
    png(a / "sub" / "other.png", 0.2), png(b / "sub" / "other.png", 0.8)
    png(a / "lost.png", 0.5)
    png(b / "extra.png", 0.5)
    result, extra = redraw.compare(a, b)
    assert result == {Path("lost.png"): "not redrawn", Path("same.png"): "same",
                      Path("sub/other.png"): "differs in 20 of 20 pixels"}
    assert extra == 1


def test_the_pictures_redraw_under_their_committed_names(redraw, tmp_path):
    """The state files' command writes exactly the committed pictures' names."""
    (command,) = [c for c in redraw.COMMANDS if any(a.endswith(".gsd") for a in c[1])]
    redraw.redraw(tmp_path, [command])
    drawn = {p.name for p in tmp_path.glob("*.png")}
    committed = {Path(p).name for p in tracked("docs/figures")
                 if Path(p).parent == Path("docs/figures")
                 and Path(p).name.startswith(("snapshot_", "composite_"))}
    assert committed and drawn == committed
    plt.close("all")
