"""Figures as a plug-in (asestiff.figures): protocols import no figure code."""

import os
import subprocess
import sys

import pytest

from asestiff import figures


def test_a_protocols_plot_loads_the_backend_on_first_use():
    """In a fresh interpreter: importing asestiff and running a protocol loads neither
    asestiff.plot nor matplotlib; plot() loads them and draws into the given Axes."""
    pytest.importorskip("matplotlib")
    code = """
import sys
from asestiff import UniaxialCompression
from asestiff.structures import rope_packing
comp = UniaxialCompression(rope_packing(2, 30, 0.75, seed=1), d_eps=-0.1).run()
assert "asestiff.plot" not in sys.modules and "matplotlib" not in sys.modules
import matplotlib.pyplot as plt
_, ax = plt.subplots()
assert comp.plot(ax=ax) is ax
assert "asestiff.plot" in sys.modules
print("ok")
"""
    env = dict(os.environ, MPLBACKEND="Agg")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=600, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_an_unknown_figure_is_named_in_the_error():
    with pytest.raises(LookupError, match="no figure 'no-such-figure'.*compression"):
        figures.draw("no-such-figure", None)


def test_a_figure_must_be_callable():
    with pytest.raises(TypeError, match="figure 'x': function must be callable"):
        figures.register("x", 3)


def test_a_registered_figure_is_drawn_with_its_options():
    seen = []
    figures.register("test-figure", lambda result, **kw: seen.append((result, kw)) or "axes")
    try:
        assert figures.draw("test-figure", 7, ax=None) == "axes"
        assert seen == [(7, {"ax": None})]
    finally:
        figures._FIGURES.pop("test-figure")
