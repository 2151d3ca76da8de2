"""benchmarks/mutations.py stays applicable: every snippet matches its file as declared.

The script stops at the first mutant whose snippet no longer matches (the code moved
on), so a stale snippet hides every mutant after it. This checks the text only; no
mutant is applied or run.
"""

import importlib.util
import os
import re

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(ROOT, "benchmarks", "mutations.py")

if not os.path.exists(SCRIPT):  # a copy of tests/ alone (benchmarks/mutations.py --tests)
    pytest.skip("benchmarks/mutations.py is not next to this tests/ folder",
                allow_module_level=True)


def _load():
    spec = importlib.util.spec_from_file_location("asestiff_mutations", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


MUTANTS = _load().MUTANTS


def test_mutant_names_are_unique():
    names = [m.name for m in MUTANTS]
    assert len(names) == len(set(names))


@pytest.mark.parametrize("mutant", MUTANTS, ids=lambda m: m.name)
def test_snippet_matches_its_file(mutant):
    with open(os.path.join(ROOT, mutant.path), encoding="utf-8") as fh:
        text = fh.read()
    assert text.count(mutant.original) == mutant.count, (
        f"{mutant.name}: snippet found {text.count(mutant.original)} times in {mutant.path}, "
        f"expected {mutant.count}")
    assert mutant.mutated != mutant.original


@pytest.mark.parametrize("mutant", MUTANTS, ids=lambda m: m.name)
def test_named_tests_exist(mutant):
    """Each node id names a test file, and a test function defined in it."""
    assert mutant.tests
    for node in mutant.tests:
        path, _, name = node.partition("::")
        with open(os.path.join(ROOT, path), encoding="utf-8") as fh:
            source = fh.read()
        if name:
            name = re.sub(r"\[.*\]$", "", name.split("::")[-1])
            assert re.search(rf"^def {re.escape(name)}\(", source, re.M), node
