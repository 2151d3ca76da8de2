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


def python(script, env=None):
    """Popen of ``python -c script`` with tests/ on its path (and ``env`` added)."""
    code = f"import sys; sys.path.insert(0, {TESTS!r})\n" + textwrap.dedent(script)
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, **(env or {})})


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


def test_a_schema_may_pin_its_code_version(db_path):
    """A model whose code is pinned keeps its keys (and its rows in use) across minor
    releases of asestiff; unpinned schemas follow the installed minor version."""
    params = dict(L=5, z=3.5, seed=1)
    pinned = store.TaskSchema("toy", sweep_tasks.TOY_PARAMETERS, code="0.4")
    assert pinned.code_version() == "0.4" and TOY.code_version() == store.code_version()
    assert pinned.key(params) == store.task_key(params, code="0.4", schema=TOY)
    assert pinned != TOY and "code='0.4'" in repr(pinned)
    # rows written by asestiff 0.4 or later were computed by the pinned code
    assert pinned.current(dict(version="0.4.0")) and pinned.current(dict(version="0.10.1"))
    assert not pinned.current(dict(version="0.3.9")) and not pinned.current({})
    # a sweep under the pinned schema resumes rows written under the same pin
    first = SweepRunner(sweep_tasks.toy_task, [params], db_path, schema=pinned, workers=1,
                        progress=False).run()
    again = SweepRunner(sweep_tasks.toy_task, [params], db_path, schema=pinned, workers=1,
                        progress=False).run()
    assert (first.n_done, again.n_done, again.n_skipped) == (1, 0, 1)
    for bad in ("0.4.1", "latest", 0.4):
        with pytest.raises(ValueError, match="code"):
            store.TaskSchema("toy", sweep_tasks.TOY_PARAMETERS, code=bad)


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


# -- a database that fails late (issue 11, item 8) -------------------------------------------

def test_results_survive_a_database_that_stops_taking_writes(db_path, monkeypatch, capsys):
    """Every finished result lands in the fallback JSON database; nothing is lost."""
    real_write = store.backends.ase.db.sqlite.SQLite3Database.write
    calls = []

    def failing_write(self, *args, **kwargs):
        calls.append(1)
        if len(calls) > 1:                 # the first row goes in, then the disk is full
            raise OSError(28, "No space left on device")
        return real_write(self, *args, **kwargs)

    monkeypatch.setattr(store.backends.ase.db.sqlite.SQLite3Database, "write", failing_write)
    run = PhaseDiagram(2, 4, (0.5, 0.6), samples=2, db=db_path, task=sweep_tasks.rope_result,
                       workers=1, progress=False).run()
    assert (run.n_done, run.n_unsaved, run.n_failed) == (1, 3, 0)
    assert run.fallback == db_path + ".unsaved.json"
    err = capsys.readouterr().err
    assert err.count("No space left on device") == 1 and "--insert-into" in err
    monkeypatch.undo()
    saved = store.read_rows(run.fallback)
    assert len(saved) == 3 and len(store.read_rows(db_path)) == 1
    keys = {key for key, _ in run.tasks()}
    assert {r["task"] for r in saved} | store.done_keys(db_path) == keys
    np.testing.assert_array_equal(saved[0]["data"]["eps"], -0.01 * np.arange(1, 4))


@pytest.mark.parametrize("content, match", [
    (b"", None),                                              # an empty file is a new db
    (b"SQLite format 3\x00" + b"\x00" * 84, "cannot be read"),  # truncated
    (bytes(range(256)) * 8, "cannot be read"),                # not SQLite at all
])
def test_check_store_reads_the_file_up_front(tmp_path, content, match):
    path = tmp_path / "x.db"
    path.write_bytes(content)
    if match is None:
        assert store.check_store(path).count() == 0
    else:
        with pytest.raises(store.StoreError, match=match):
            store.check_store(path)
        with pytest.raises(store.StoreError, match=match):
            PhaseDiagram(2, 4, 0.5, samples=1, db=str(path), task=sweep_tasks.rope_result,
                         workers=1, progress=False).check()


def test_check_store_folders(tmp_path, monkeypatch):
    with pytest.raises(store.StoreError, match="does not exist"):
        store.check_store(tmp_path / "missing" / "x.db")
    with pytest.raises(store.StoreError, match="is a directory"):
        store.check_store(tmp_path)
    with pytest.raises(store.StoreError, match="no such database"):
        store.check_store(tmp_path / "none.db", write=False)
    # A read-only folder (simulated: root may write anywhere).
    real_access = os.access
    monkeypatch.setattr(store.backends.os, "access",
                        lambda p, mode: False if mode & os.W_OK else real_access(p, mode))
    with pytest.raises(store.StoreError, match="not writable"):
        store.check_store(tmp_path / "x.db")


# -- killed parents and workers (issue 11, item 9) ---------------------------------------------

def sleepy_sweep_script(db, piddir, quick_seeds, workers=2):
    return f"""
        import sys
        import sweep_tasks
        from asestiff.protocols.sweep import PhaseDiagram
        pd = PhaseDiagram(2, 4, 0.5, samples=3, db={db!r}, task=sweep_tasks.sleepy_task,
                          workers={workers}, progress=False,
                          protocol={{"piddir": {piddir!r}, "quick_seeds": {quick_seeds!r}}})
        try:
            pd.run()
        except KeyboardInterrupt as exc:
            print("interrupted:", type(exc).__name__, file=sys.stderr)
            sys.exit(getattr(exc, "exit_code", 130))
        print("counts", pd.n_done, pd.n_skipped)
    """


def worker_pids(piddir, seeds=None):
    return {int(name.split(".")[1]) for name in os.listdir(piddir)
            if seeds is None or int(name.split(".")[0]) in seeds}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_die_with_a_killed_parent(tmp_path, db_path):
    piddir = tmp_path / "pids"
    piddir.mkdir()
    parent = python(sleepy_sweep_script(db_path, str(piddir), []))
    try:
        wait_for(lambda: len(worker_pids(piddir)) == 2, what="two busy workers")
        workers = worker_pids(piddir)
        assert all(alive(pid) for pid in workers)
        parent.kill()                                      # SIGKILL: no clean-up possible
        parent.communicate(timeout=DEADLINE)
        wait_for(lambda: not any(alive(pid) for pid in workers), ORPHAN_GRACE,
                 "the orphaned workers to exit")
    finally:
        if parent.poll() is None:
            parent.kill()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_stops_a_sweep_like_ctrl_c_and_it_resumes(tmp_path, db_path):
    piddir = tmp_path / "pids"
    piddir.mkdir()
    parent = python(sleepy_sweep_script(db_path, str(piddir), [0]))
    try:
        wait_for(lambda: os.path.exists(db_path) and store.open_store(db_path).count() == 1
                 and len(worker_pids(piddir, {1, 2})) == 2, what="a row and two busy workers")
        workers = worker_pids(piddir)
        parent.send_signal(signal.SIGTERM)
        _, err = parent.communicate(timeout=DEADLINE)
    finally:
        if parent.poll() is None:
            parent.kill()
    assert parent.returncode == 128 + signal.SIGTERM, err
    assert "interrupted: SweepTerminated" in err and "Traceback" not in err
    wait_for(lambda: not any(alive(pid) for pid in workers), ORPHAN_GRACE,
             "the workers to be stopped")
    assert len(store.read_rows(db_path)) == 1
    again = python(sleepy_sweep_script(db_path, str(piddir), [0]), env={"SLEEPY_NAP": "0"})
    out, err = again.communicate(timeout=DEADLINE)
    assert again.returncode == 0, err
    assert "counts 2 1" in out
    assert set(task_counts(db_path).values()) == {1} and len(task_counts(db_path)) == 3


def test_sigterm_handler_only_in_the_main_thread_and_restored():
    from asestiff.protocols.sweep import sigterm_as_interrupt

    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    with sigterm_as_interrupt():
        with pytest.raises(SweepTerminated):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)                      # the handler runs between bytecodes
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_a_sigterm_that_a_ctypes_callback_swallows_still_stops_the_sweep(db_path):
    # asestiff 0.9 recorded such a task as failed and went on with the next one.
    sweep = PhaseDiagram(2, 4, 0.5, samples=3, db=db_path, task=sweep_tasks.swallowed_sigterm_task,
                         workers=1, progress=False)
    with pytest.raises(SweepTerminated) as caught:
        sweep.run()
    # The task got past the signal to its own failure: the handler's raise was swallowed.
    assert isinstance(caught.value.__cause__, RuntimeError)
    assert len(store.read_rows(db_path)) == 1                      # seed 0; seed 2 never ran
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    again = PhaseDiagram(2, 4, 0.5, samples=3, db=db_path, task=sweep_tasks.rope_result,
                         workers=1, progress=False).run()
    assert (again.n_done, again.n_skipped, again.n_failed) == (2, 1, 0)


def test_a_worker_killed_in_a_process_pool_fails_its_tasks_not_the_sweep(tmp_path, db_path,
                                                                          capsys):
    protocol = {"marker_dir": str(tmp_path), "kill_seed": 1, "delay": 0.0}
    run = PhaseDiagram(2, 4, 0.5, samples=4, db=db_path, task=sweep_tasks.killing_task,
                       workers=2, progress=False, protocol=protocol).run()
    assert run.n_failed >= 1 and run.n_done + run.n_failed == 4
    assert "worker process died" in capsys.readouterr().err
    again = PhaseDiagram(2, 4, 0.5, samples=4, db=db_path, task=sweep_tasks.killing_task,
                         workers=2, progress=False, protocol=protocol).run()
    assert again.n_done == run.n_failed and again.n_failed == 0
    assert set(task_counts(db_path).values()) == {1} and len(task_counts(db_path)) == 4


# -- the distributed path (issue 11, item 13) -------------------------------------------------

@pytest.fixture
def local_cluster():
    """A dask.distributed LocalCluster of two single-thread worker processes."""
    if importlib.util.find_spec("distributed") is None:
        pytest.skip("dask.distributed is not installed (pip install 'asestiff[test]')")
    import logging

    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster:
        yield cluster


def test_dask_sweep_survives_a_killed_worker(local_cluster, tmp_path, db_path):
    """A worker dies mid-sweep; dask reruns its task elsewhere: each task once."""
    protocol = {"marker_dir": str(tmp_path), "kill_seed": 1, "delay": 0.2}
    sweep = PhaseDiagram(2, 4, (0.5, 0.6), samples=3, db=db_path,
                         task=sweep_tasks.killing_task, scheduler=local_cluster.scheduler_address,
                         progress=False, protocol=protocol)
    run = sweep.run()
    assert (tmp_path / "killed-1").exists()                  # a worker really died
    counts = task_counts(db_path)
    if run.n_failed:  # dask gave up on it (KilledWorker): reported, and the rerun does it
        assert "KilledWorker" in run.failures[0]["error"]
        again = sweep.run()
        assert again.n_done == run.n_failed and again.n_failed == 0
        counts = task_counts(db_path)
    assert len(counts) == 6 and set(counts.values()) == {1}
    assert os.getpid() not in {row["pid"] for row in store.read_rows(db_path)}  # on workers
    assert sweep.run().n_skipped == 6                           # resume: nothing left


# -- the real task in a pool, and the progress display (issue 11, item 14) ----------------------

class FakeTqdm:
    """Records what a tqdm bar is asked to show."""

    bars = []

    def __init__(self, total, **kwargs):
        self.total, self.kwargs, self.n, self.closed = total, kwargs, 0, False
        self.postfix, self.written = {}, []
        FakeTqdm.bars.append(self)

    def set_postfix(self, refresh=True, **kwargs):
        self.postfix = kwargs

    def update(self, n):
        self.n += n

    def write(self, message, file=None):
        self.written.append(message)

    def close(self):
        self.closed = True


@pytest.mark.parametrize("bar", [False, True], ids=["lines", "tqdm"])
def test_real_samples_on_a_process_pool_with_progress(db_path, monkeypatch, capsys, bar):
    """run_sample itself (2D, N = 40, two tasks) on two worker processes."""
    import types

    if bar:
        FakeTqdm.bars = []
        monkeypatch.setitem(sys.modules, "tqdm", types.SimpleNamespace(tqdm=FakeTqdm))
    else:
        monkeypatch.setitem(sys.modules, "tqdm", None)       # import tqdm → ImportError
    run = PhaseDiagram(2, 40, (0.7, 0.75), samples=1, db=db_path, workers=2,
                       protocol={"d_eps": -0.04}).run()
    assert (run.n_done, run.n_failed) == (2, 0), run.failures
    rows = sorted(store.read_rows(db_path), key=lambda r: r["phi0"])
    assert [r["phi0"] for r in rows] == [0.7, 0.75]
    for row in rows:
        assert row["converged"] is True and row["n"] == 40 and row["d_eps"] == -0.04
        assert -1 < row["eps_j"] <= row["eps_c"] < 0        # jams after stress sets in
        assert len(row["data"]["atoms_arrays"]["radii"]) == 40
        assert row["protocol"] == '{"d_eps":-0.04}'
    err = capsys.readouterr().err
    if bar:                                  # messages go through the bar, keeping it intact
        (tq,) = FakeTqdm.bars
        err += "\n".join(tq.written)
    assert "PhaseDiagram: 2 written, 0 skipped, 0 failed" in err and "2 processes" in err
    if bar:
        assert (tq.total, tq.n, tq.closed, tq.kwargs["desc"]) == (2, 2, True, "PhaseDiagram")
        assert tq.postfix == dict(skipped=0, failed=0)
    else:
        assert "1/2 done, 0 skipped, 0 failed" in err and "2/2 done" in err
