"""Sweeps under stress: other models, concurrent writers, broken stores, killed processes.

The tasks live in tests/sweep_tasks.py (module level, so that process pools,
subprocesses and dask workers can import them). Subprocess tests run small
Python scripts with tests/ on their path; each waits on files, not on fixed
sleeps, with a generous deadline so that a busy 2-core machine does not fail them.
"""

import collections
import importlib.util
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings

import numpy as np
import pytest

import sweep_tasks
from asestiff import store
from asestiff.protocols.sweep import PhaseDiagram, SweepRunner, SweepTerminated

TESTS = os.path.dirname(os.path.abspath(__file__))

#: Deadline for a subprocess to reach a state (seconds). Importing asestiff takes
#: ~2 s; on a loaded 2-core machine several times that.
DEADLINE = 60.0

#: How long a worker may outlive its killed parent: the kernel's death signal is
#: immediate; this is polling slack on a busy machine.
ORPHAN_GRACE = 10.0


def wait_for(predicate, deadline=DEADLINE, what="condition"):
    end = time.monotonic() + deadline
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {deadline} s waiting for {what}")


def alive(pid):
    """Whether process ``pid`` runs (a zombie counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def python(script, **kwargs):
    """Popen of ``python -c script`` with tests/ on its path."""
    code = f"import sys; sys.path.insert(0, {TESTS!r})\n" + textwrap.dedent(script)
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)


def task_counts(db):
    return collections.Counter(row["task"] for row in store.read_rows(db))


@pytest.fixture
def db_path(tmp_path):
    return str(tmp_path / "results.db")


# -- one runner, any model (issue 8, item 0) ------------------------------------------------

TOY = store.TaskSchema("toy", sweep_tasks.TOY_PARAMETERS)


def toy_tasks(seeds=range(3), z=(3.5, 4.0)):
    return [dict(L=5, z=zz, seed=s, protocol={"scale": 2.0}) for s in seeds for zz in z]


@pytest.mark.parametrize("workers", [1, 2])
def test_second_model_sweeps_stores_and_resumes_on_the_same_runner(db_path, workers):
    run = SweepRunner(sweep_tasks.toy_task, toy_tasks(seeds=range(2)), db_path, TOY,
                      workers=workers, progress=False, name="Toy").run()
    assert (run.n_done, run.n_skipped, run.n_failed) == (4, 0, 0)
    full = SweepRunner(sweep_tasks.toy_task, toy_tasks(), db_path, TOY, workers=workers,
                       progress=False).run()                       # resumes
    assert (full.n_done, full.n_skipped) == (2, 4)
    rows = store.read_rows(db_path, model="toy")
    assert len(rows) == 6 and set(task_counts(db_path).values()) == {1}
    for row in rows:
        assert type(row["L"]) is int and type(row["z"]) is float and type(row["seed"]) is int
        assert row["modulus"] == pytest.approx(2.0 * (row["z"] - 3.0) * (1 + 0.01 * row["seed"]))
        assert row["protocol"] == '{"scale":2.0}'
        assert row["task"] == TOY.key(dict(L=5, z=row["z"], seed=row["seed"],
                                           protocol={"scale": 2.0}))
        assert len(row["data"]["curve"]) == 5
    # A rope sweep shares the database without touching the toy rows.
    rope = PhaseDiagram(2, 4, 0.5, samples=2, db=db_path, task=sweep_tasks.rope_result,
                        workers=1, progress=False).run()
    assert rope.n_done == 2 and len(rope.rows()) == 2 and len(store.read_rows(db_path)) == 8
    assert {r["model"] for r in store.read_rows(db_path)} == {"toy", "rope"}


def test_schema_keys_and_validation():
    params = dict(L=5, z=3.5, seed=1)
    same = dict(seed=np.int64(1), z=np.float64(3.5), L=5, protocol=None)
    assert TOY.key(params) == TOY.key(same) == store.task_key(params, schema=TOY)
    # The model name is part of a new schema's keys, not of the rope schema's.
    other = store.TaskSchema("other", sweep_tasks.TOY_PARAMETERS)
    assert other.key(params) != TOY.key(params)
    rope = dict(dim=2, n=4, phi0=0.5, lambda_c=1.0, seed=0, protocol={})
    assert store.ROPE_SCHEMA.key(rope, code="0.3") == "6927006cbd46845e"   # pinned
    assert store.PARAMETER_KEYS == ("dim", "n", "phi0", "lambda_c", "seed")
    assert TOY.kwargs(dict(params, protocol={"scale": 2})) == dict(L=5, z=3.5, seed=1,
                                                                   scale=2)
    for bad, match in [(dict(L=5.5, z=3.5, seed=1), "L must be an integer"),
                       (dict(L=5, z="3.5", seed=1), "z must be a number"),
                       (dict(L=5, z=3.5), "lacks"),
                       (dict(L=5, z=3.5, seed=1, protocol={"seed": 2}), "protocol")]:
        with pytest.raises(ValueError, match=match):
            TOY.key(bad)
    for parameters, match in [([("energy", float)], "reserved"), ([("task", int)], "store"),
                              ([("L", list)], "type"), ([("L", int), ("L", int)], "twice"),
                              ([], "at least one")]:
        with pytest.raises(ValueError, match=match):
            store.TaskSchema("m", parameters)
    with pytest.raises(ValueError, match="schema"):
        SweepRunner(sweep_tasks.toy_task, [], "x.db", schema="toy")


# -- one row per task (issue 11, item 1) ---------------------------------------------------

def rope_params(seed=0):
    return dict(dim=2, n=4, phi0=0.5, lambda_c=1.0, seed=seed, protocol={})


def test_write_result_writes_a_task_once(db_path):
    result = sweep_tasks.rope_result(2, 4, 0.5, 1.0, 0)
    first = store.write_result(db_path, result, rope_params())
    assert isinstance(first, int)
    assert store.write_result(db_path, result, rope_params()) is None
    db = store.open_store(db_path)
    with db:                                   # inside the caller's transaction too
        assert store.write_result(db, result, rope_params()) is None
        assert store.write_result(db, result, rope_params(1)) is not None
    assert sorted(task_counts(db_path).values()) == [1, 1]
    json_db = db_path.replace(".db", ".json")  # other backends: checked before writing
    assert store.write_result(json_db, result, rope_params()) is not None
    assert store.write_result(json_db, result, rope_params()) is None


def test_two_sweeps_at_once_write_each_task_once(tmp_path, db_path):
    """Two processes, one SQLite file, the same six tasks, started together."""
    script = f"""
        import json, os, time
        import sweep_tasks
        from asestiff.protocols.sweep import PhaseDiagram
        open(os.path.join({str(tmp_path)!r}, f"ready-{{os.getpid()}}"), "w").close()
        while len([f for f in os.listdir({str(tmp_path)!r}) if f.startswith("ready-")]) < 2:
            time.sleep(0.01)
        pd = PhaseDiagram(2, 4, (0.5, 0.6), samples=3, db={db_path!r},
                          task=sweep_tasks.slow_task, workers=1, progress=False,
                          protocol={{"delay": 0.3}}).run()
        print(json.dumps(pd.to_dict()))
    """
    procs = [python(script) for _ in range(2)]
    outputs = [p.communicate(timeout=2 * DEADLINE) for p in procs]
    for proc, (out, err) in zip(procs, outputs):
        assert proc.returncode == 0, err
    counts = task_counts(db_path)
    assert len(counts) == 6 and set(counts.values()) == {1}, counts
    runs = [json.loads(out.strip().splitlines()[-1]) for out, _ in outputs]
    assert sum(r["n_done"] for r in runs) == 6
    for r in runs:  # every task was written here, found stored, or discarded as a duplicate
        assert r["n_done"] + r["n_skipped"] + r["n_duplicates"] == 6


def test_summary_counts_a_duplicated_task_once(db_path):
    """Rows that two sweeps of asestiff <= 0.3.0 wrote for one task."""
    for seed in (0, 1, 2):
        result = sweep_tasks.rope_result(2, 4, 0.5, 1.0, seed)
        store.write_result(db_path, result, rope_params(seed))
        if seed == 0:
            result["key_value_pairs"]["eps_c"] = -0.9          # a differing duplicate
            store.write_result(db_path, result, rope_params(seed), unique=False)
    rows = store.read_rows(db_path)
    assert len(rows) == 4
    unique, dropped = store.unique_rows(rows)
    assert dropped == 1 and [r["seed"] for r in unique] == [0, 1, 2]
    assert unique[0]["eps_c"] != -0.9                             # the first row is kept
    with pytest.warns(RuntimeWarning, match="1 duplicate rows"):
        (group,) = store.summary(rows)
    expected = [sweep_tasks.rope_result(2, 4, 0.5, 1.0, s)["key_value_pairs"]["eps_c"]
                for s in range(3)]
    assert (group["count"], group["duplicates"], group["eps_c_reached"]) == (3, 1, 3)
    assert group["eps_c_sd"] == pytest.approx(np.std(expected, ddof=1))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (clean,) = store.summary(unique)
    assert clean["duplicates"] == 0 and clean["eps_c_sd"] == group["eps_c_sd"]
