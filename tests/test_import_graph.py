"""The package's import graph (``benchmarks/import_graph.py``, read with ``ast``): no circle
among module-level imports, and the layers STYLE.md principle 2 names where they meet the
figures: no protocol imports :mod:`asestiff.plot`, and the figures import no protocol."""

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "import_graph.py"


@pytest.fixture(scope="module")
def graph():
    spec = importlib.util.spec_from_file_location("import_graph", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def edges(graph):
    return graph.imports()


def _is(name, package):
    return name == package or name.startswith(package + ".")


def test_the_graph_sees_the_imports(graph, edges):
    # not vacuous: known arrows of both kinds are found, with the line of the import
    pairs = {(s, d, f is None) for s, d, _, f in edges}
    assert ("asestiff.protocols.compression", "asestiff.protocols.quasistatic", True) in pairs
    assert ("asestiff.plot.network", "asestiff.cell", True) in pairs
    assert ("asestiff.plot.fig4", "asestiff.defaults", True) in pairs
    assert any(_is(s, "asestiff.cli") and _is(d, "asestiff.plot") and f is not None
               for s, d, _, f in edges)
    assert "asestiff.plot.rope" in graph.modules()


def test_cycles_are_found(graph):
    adjacency = {"a": {"b"}, "b": {"c", "a"}, "c": {"a"}, "d": {"a"}}
    assert graph.cycles(adjacency) == [["a", "b"], ["a", "b", "c"]]
    assert graph.cycles({"a": {"b"}, "b": {"c"}}) == []


def test_a_module_level_circle_fails_and_a_function_level_one_does_not(graph, tmp_path):
    pkg = tmp_path / "asestiff"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .sub.b import f\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "b.py").write_text("def f():\n    from .. import a\n")
    assert graph.module_cycles(pkg) == []
    (pkg / "sub" / "b.py").write_text("from ..a import f\n")
    assert graph.module_cycles(pkg) == [["asestiff.a", "asestiff.sub.b"]]
    assert graph.main(["--quiet", "--root", str(pkg)]) == 1


def test_no_cycle_among_module_level_imports(graph):
    assert graph.module_cycles() == []
    assert graph.main(["--quiet"]) == 0


def test_no_protocol_imports_plot(edges):
    """Not even inside a function: a protocol's ``plot()`` (STYLE.md 7) names its figure in
    the plug-in registry :mod:`asestiff.figures`, which the figures fill."""
    bad = [(s, d, line, f) for s, d, line, f in edges if _is(s, "asestiff.protocols")
           and (_is(d, "asestiff.plot") or d == "asestiff.plot_stiffening")]
    assert bad == []
    registry = {s for s, d, _, _ in edges if d == "asestiff.figures"}
    assert {"asestiff.protocols.compression", "asestiff.protocols.stiffening",
            "asestiff.plot"} <= registry


def test_plot_imports_no_protocol(edges):
    """The figures read rows and results, not protocols; the protocols meet the figures in
    the registry asestiff.figures, a leaf that imports nothing of asestiff."""
    bad = [(s, d, line) for s, d, line, _ in edges
           if (_is(s, "asestiff.plot") or s == "asestiff.plot_stiffening")
           and (_is(d, "asestiff.protocols") or d == "asestiff")]
    assert bad == []
    assert not [d for s, d, _, _ in edges if s == "asestiff.figures"]


def test_no_cycle_even_through_function_level_imports(graph, edges):
    """Not only the module-level graph: no circle is hidden inside a function either."""
    assert graph.cycles(graph.graph(edges, module_level_only=False)) == []


def test_no_arrow_points_up(graph, edges):
    """Arrows point down the layers of STYLE.md principle 2 (benchmarks/import_graph.py's
    LAYERS), function-level imports included."""
    assert graph.upward(edges) == []
