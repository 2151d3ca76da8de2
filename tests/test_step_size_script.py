"""benchmarks/step_size.py (issue 26's dε comparison): its pairing and verdict, on the
committed Fig. 4 store compared with itself (every difference zero: PASS), and with one
curve's G shifted by more than the sample spread (FAIL)."""

from pathlib import Path

import numpy as np
import pytest

from conftest import load_script

ROOT = Path(__file__).resolve().parents[1]
STORE = ROOT / "data" / "fig4" / "fiber3d_L15_fig4.db"


@pytest.fixture(scope="module")
def script():
    return load_script("benchmarks/step_size.py")


@pytest.fixture(scope="module")
def coarse(script):
    if not STORE.exists():
        pytest.skip("no Fig. 4 store")
    return script.curves(str(STORE), 0.025)


def test_a_store_against_itself_passes(script, coarse, capsys, monkeypatch):
    monkeypatch.setattr(script, "curves", lambda db, d_eps: coarse)
    script.report("fine", "coarse")
    out = capsys.readouterr().out
    assert "verdict: PASS" in out
    assert "| 0.4 | compression | ε(G min) |" in out


def test_a_shift_beyond_the_spread_fails(script, coarse, capsys, monkeypatch):
    key = next(k for k in coarse if k[:2] == (0.3, "compression"))
    eps, log_g, hs = coarse[key]
    fine = {key: (eps, log_g + 1.0, hs)}  # a decade above every sample's spread
    monkeypatch.setattr(script, "curves", lambda db, d_eps: fine if d_eps == 0.01 else coarse)
    script.report("fine", "coarse")
    out = capsys.readouterr().out
    assert "verdict: FAIL (0 of 1 groups)" in out


def test_the_fine_tasks_are_fig4s_at_the_papers_step(script):
    todo = script.tasks([0.4], range(1))
    assert len(todo) == 2  # both branches
    for params in todo:
        protocol = params["protocol"]
        assert protocol["d_eps"] == 0.01 and protocol["method"] == ["hessian"]
        assert protocol["eps_max"] == 0.5 and np.isclose(protocol["eps_min"], -0.35)
