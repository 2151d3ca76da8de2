"""The import graph of the ``asestiff`` package: cycles, upward arrows, function-level imports.

Every module of the package is parsed with :mod:`ast` (nothing is imported); each
``import``/``from ... import`` of an ``asestiff`` module is an edge, *module-level*
when it runs at import time (module or class body, ``try``/``if`` blocks included),
*function-level* when it sits inside a ``def`` (it runs only when called).

Edges go to the module that is named: ``from .. import store`` is an edge to
``asestiff.store``, ``from . import __version__`` one to ``asestiff`` (its
``__init__``), ``from .protocols import PhaseDiagram`` one to ``asestiff.protocols``.
An import of ``asestiff.a.b`` from outside ``asestiff.a`` also runs
``asestiff/a/__init__.py``, so it adds an edge to the sub-package ``asestiff.a``
(the top package ``asestiff`` is left out of this rule: it is being initialised
whenever one of its modules runs).

Printed:

* the cycles among module-level imports (an import-time circle: the order in which
  modules are first imported decides whether it fails) and those among all imports
  (a function-level edge hides a circle, it does not remove it);
* the upward arrows against :data:`LAYERS` (STYLE.md principle 2: cell geometry →
  kernels → calculators → optimizer → protocols → store / plot / cli);
* every function-level import, with the function it sits in.

Run:  python benchmarks/import_graph.py [--quiet] [--root PATH/asestiff]

Exit status 1 when a cycle exists among module-level imports, else 0.
``tests/test_import_graph.py`` runs :func:`module_cycles` and checks that no
protocol imports ``asestiff.plot``.
"""

import argparse
import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "asestiff"
PACKAGE = "asestiff"

#: Layer of each module (longest matching prefix wins); an import from a lower to a higher
#: layer is an upward arrow. Equal layers may import each other (one way).
LAYERS = {
    "asestiff._version": 0,          # a leaf: the version string
    "asestiff.store": 0,             # rows, task keys and backends; knows no model, imports
                                     # nothing of ours but the version (the sweeps write to it)
    "asestiff.defaults": 0,
    "asestiff.cell": 0,
    "asestiff.analysis": 0,          # pure functions on stored rows; imports nothing of ours
    "asestiff.figures": 0,           # the figure plug-in registry: protocols name a figure,
                                     # asestiff.plot registers it; imports nothing of ours
    "asestiff.kernels": 1,
    "asestiff.calculators": 2,
    "asestiff.rigid": 2,
    "asestiff.optimize": 3,
    "asestiff.structures": 4,
    "asestiff.build": 4,             # the deprecated alias of asestiff.structures
    "asestiff.export": 5,            # file formats of a state (extxyz, GSD, ...)
    "asestiff.trajectory": 5,
    "asestiff.protocols": 6,
    "asestiff.plot": 7,
    "asestiff.plot_stiffening": 7,
    "asestiff.cli": 8,
    "asestiff": 8,                   # the package's __init__ re-exports the public names
}


def module_name(path, root=ROOT):
    """Dotted name of the module at ``path`` (``__init__.py`` names its package)."""
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules(root=ROOT):
    """{dotted name: path} of every module of the package."""
    return {module_name(p, root): p for p in sorted(root.rglob("*.py"))
            if "__pycache__" not in p.parts}


def _resolve(name, level, current, is_package):
    """Absolute module named by ``from <level dots><name> import ...`` in ``current``."""
    if level == 0:
        return name
    base = current.split(".")
    if not is_package:
        base = base[:-1]
    if level > 1:
        base = base[:len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


class _Visitor(ast.NodeVisitor):
    def __init__(self, current, is_package, known):
        self.current, self.is_package, self.known = current, is_package, known
        self.scope = []
        self.imports = []          # (target, lineno, function name or None)

    def _add(self, target, node):
        if target == PACKAGE or target.startswith(PACKAGE + "."):
            while target not in self.known and "." in target:
                target = target.rsplit(".", 1)[0]    # a name inside a module
            if target in self.known:
                self.imports.append((target, node.lineno, ".".join(self.scope) or None))

    def _function(self, node):
        self.scope.append(node.name)
        self.generic_visit(node)
        self.scope.pop()

    visit_FunctionDef = visit_AsyncFunctionDef = _function

    def visit_Lambda(self, node):
        self.scope.append("<lambda>")
        self.generic_visit(node)
        self.scope.pop()

    def visit_ClassDef(self, node):
        # A class body runs at import time: its imports are module-level unless inside a def.
        self.generic_visit(node)

    def visit_Import(self, node):
        for alias in node.names:
            self._add(alias.name, node)

    def visit_ImportFrom(self, node):
        base = _resolve(node.module or "", node.level, self.current, self.is_package)
        for alias in node.names:
            sub = f"{base}.{alias.name}"
            # ``from pkg import module`` names the module, ``from pkg import name`` the package.
            self._add(sub if sub in self.known else base, node)


def imports(root=ROOT, implicit=True):
    """List of (source, target, lineno, function or None), one per imported asestiff module,
    plus (``implicit``) the edges to the sub-packages those imports run (with the line and
    function of the import that runs them)."""
    mods = modules(root)
    edges = []
    for name, path in mods.items():
        visitor = _Visitor(name, path.name == "__init__.py", set(mods))
        visitor.visit(ast.parse(path.read_text(), filename=str(path)))
        for target, lineno, func in visitor.imports:
            if target != name:
                edges.append((name, target, lineno, func))
            # an import of asestiff.a.b from outside asestiff.a runs asestiff/a/__init__.py
            parts = target.split(".") if implicit else ()
            for k in range(2, len(parts)):
                parent = ".".join(parts[:k])
                if parent in mods and not (name == parent or name.startswith(parent + ".")):
                    edges.append((name, parent, lineno, func))
    # one edge per import statement and target (``from m import a, b`` is one)
    return list(dict.fromkeys(edges))


def graph(edges, module_level_only):
    out = {}
    for src, dst, _, func in edges:
        if module_level_only and func is not None:
            continue
        out.setdefault(src, set()).add(dst)
    return out


def cycles(adjacency):
    """Every elementary cycle of a directed graph, each as a list of modules starting at its
    smallest name, sorted (Johnson's enumeration is overkill at this size: a DFS per start
    node that only visits nodes greater than the start finds each cycle once)."""
    nodes = sorted(set(adjacency) | {d for ds in adjacency.values() for d in ds})
    found = []
    for start in nodes:
        stack = [(start, iter(sorted(adjacency.get(start, ()))))]
        path, on_path = [start], {start}
        while stack:
            node, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                stack.pop()
                on_path.discard(path.pop())
                continue
            if nxt == start:
                found.append(list(path))
            elif nxt > start and nxt not in on_path:
                path.append(nxt)
                on_path.add(nxt)
                stack.append((nxt, iter(sorted(adjacency.get(nxt, ())))))
    return sorted(found, key=lambda c: (len(c), c))


def module_cycles(root=ROOT):
    """The cycles among module-level imports (empty: none)."""
    return cycles(graph(imports(root), module_level_only=True))


def layer(name):
    best = None
    for prefix, value in LAYERS.items():
        if name == prefix or name.startswith(prefix + "."):
            if best is None or len(prefix) > len(best[0]):
                best = (prefix, value)
    return None if best is None else best[1]


def upward(edges):
    """The edges from a lower to a higher layer of :data:`LAYERS`."""
    out = []
    for src, dst, lineno, func in edges:
        a, b = layer(src), layer(dst)
        if a is not None and b is not None and b > a:
            out.append((src, dst, lineno, func))
    return out


def _arrow(cycle):
    return " -> ".join(cycle + [cycle[0]])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quiet", action="store_true", help="print only the cycles")
    parser.add_argument("--root", type=Path, default=ROOT,
                        help="the package folder (default: this checkout's asestiff/)")
    args = parser.parse_args(argv)
    root = args.root.resolve()

    edges = imports(root)
    module_level = cycles(graph(edges, module_level_only=True))
    every = cycles(graph(edges, module_level_only=False))
    print(f"{len(modules(root))} modules, {len(edges)} import edges, sub-package edges included "
          f"({sum(f is None for *_, f in edges)} module-level)")
    print(f"\ncycles among module-level imports: {len(module_level)}")
    for c in module_level:
        print("  " + _arrow(c))
    print(f"\ncycles among all imports (function-level included): {len(every)}")
    for c in every:
        hops = []
        for a, b in zip(c, c[1:] + c[:1]):
            func = min((f or "", n) for s, d, n, f in edges if (s, d) == (a, b))
            hops.append(f"{a} -[{'def ' + func[0] if func[0] else 'module'}:{func[1]}]->")
        print("  " + " ".join(hops) + f" {c[0]}")
    if not args.quiet:
        up = upward(edges)
        print(f"\nupward imports against LAYERS: {len(up)}")
        for src, dst, lineno, func in up:
            where = f"in {func}()" if func else "module-level"
            print(f"  {src}:{lineno} -> {dst}  ({where}, layer {layer(src)} -> {layer(dst)})")
        local = [e for e in imports(root, implicit=False) if e[3] is not None]
        print(f"\nfunction-level imports of asestiff modules: {len(local)}")
        for src, dst, lineno, func in sorted(local):
            print(f"  {src}:{lineno} in {func}() -> {dst}")
    return 1 if module_level else 0


if __name__ == "__main__":
    sys.exit(main())
