"""Parameter sweeps: many tasks of one model, one ``ase.db`` row each, resumable.

:class:`SweepRunner` runs any model's tasks: a task function, the tasks'
parameter dicts, a results database and the task's
:class:`~asestiff.store.TaskSchema` (which parameters define a task; the
``schema`` of a (model, protocol)'s :class:`~asestiff.protocols.tasks.TaskSpec`).
It owns the execution (serial, process pool, dask), the progress display, resume
and the one-row-per-task writes. :class:`ProductSweep` is the one sweep over
parameter products of any task spec; :class:`PhaseDiagram` is the rope model's
(and :class:`~asestiff.RheologySweep` the composite's) thin subclass of it:
the Cartesian product

    seeds (seed0 .. seed0 + samples − 1) × φ0 values × λ_c values

at fixed dimension and particle number, with one set of protocol keyword
arguments (``d_eps``, ``fmax``, ``refine``, ... of the compression protocol).
Each element is a *task*, identified across runs by
:func:`asestiff.store.task_key` of its parameters. Tasks are ordered seed-major,
so an interrupted sweep leaves every (φ0, λ_c) point with about the same number
of samples.

Execution
---------
``workers=1``
    serially in this process (no pool; easiest to debug).
``workers=None`` or ``W > 1``
    ``concurrent.futures.ProcessPoolExecutor`` with ``W`` (default all CPUs)
    processes; the task function must be picklable (a module-level function).
    The workers exit when this process dies, even by SIGKILL (Linux:
    ``prctl(PR_SET_PDEATHSIG)``; elsewhere a thread that polls the parent).
    A worker that dies (killed, out of memory) fails the tasks it and the others
    had in flight; the pool is rebuilt and the sweep goes on.
``scheduler='tcp://host:8786'``
    a running dask.distributed scheduler, through
    ``dask.distributed.Client(scheduler).get_executor()`` (``pip install
    asestiff[dask]``). dask reruns a task whose worker died; one that keeps
    killing workers fails with ``KilledWorker`` and is retried by the next run.

At most about two tasks per worker are submitted at a time; before a task is
submitted, and again when its result is written, the database is asked whether
the task is stored already (another sweep on the same database may have written
it). Only this (parent) process writes to the database, one row per finished
task, as soon as it finishes, so an interruption loses only the tasks in flight.
Rerunning the same sweep skips tasks whose key is stored (resume); no task is
written twice, also with two sweeps writing into one database at once (see
:func:`asestiff.store.write_result`).

A task that raises is logged to stderr with its parameters and counted in
``n_failed``; it gets no row, so the next run retries it. A result that cannot
be stored (a key name ase.db rejects, a non-scalar value: a bug in the task
function, the same for every task) stops the sweep with a ``ValueError``. A
database that cannot be written any more (:class:`asestiff.store.StoreIOError`:
a full disk, a PostgreSQL server that stopped) loses nothing: each result then
goes to :func:`asestiff.store.fallback_path`, a JSON ``ase.db`` file
(``n_unsaved``, ``fallback``), and the sweep goes on. The next run puts the
results of that file into the database before anything else
(:func:`asestiff.store.merge_fallback`: each task once, the file deleted once
all are in), so those tasks are not run again.

Interruptions: Ctrl-C (``KeyboardInterrupt``) and, while :meth:`SweepRunner.run`
runs in the main thread with SIGTERM's default action, SIGTERM
(:class:`SweepTerminated`, a ``KeyboardInterrupt``) stop the sweep: queued tasks
are dropped, the workers are terminated, the rows written so far stay, and the
next run resumes.

Checkpoints: a task function with a ``checkpoint`` parameter (such as
:func:`asestiff.protocols.rheology.run_rheology`) gets
``checkpoint=<db>.checkpoints/<task key>.pkl`` for a local database (not with
dask, whose workers may not share the folder), a file where it keeps its
finished steps; an interrupted task resumes from it in the next run. The file
is deleted once the task's row is written. A task function with a ``progress``
parameter gets the runner's ``progress`` flag (per-step lines). Neither enters
the task key or the row.
"""

import collections
import ctypes
import glob
import inspect
import itertools
import math
import numbers
import os
import pickle
import signal
import sys
import threading
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager

import numpy as np

from .. import store

__all__ = ["PhaseDiagram", "ProductSweep", "SweepRunner", "SweepTerminated",
           "sigterm_as_interrupt"]

#: Errors of a database that cannot be read or written now (as opposed to a result
#: that cannot be stored, a ValueError): the store's one normalised error type.
_WRITE_ERRORS = (store.StoreIOError,)

#: Rebuilds of a process pool after a worker died, per run; beyond, the
#: remaining tasks are left for the next run.
_POOL_REBUILDS = 3

#: Seconds between checks of the parent by a worker's fallback watchdog thread.
_WATCH_INTERVAL = 1.0


def as_tuple(value, name, check):
    """A non-empty tuple of validated floats from a scalar or a sequence."""
    if isinstance(value, (str, bytes)):
        raise ValueError(f"{name} must be a number or a sequence of numbers, got {value!r}")
    if isinstance(value, np.ndarray):
        if value.ndim > 1:
            raise ValueError(f"{name} must be a number or a 1D sequence, got shape "
                             f"{value.shape}")
        value = value.tolist()
    values = (value,) if isinstance(value, numbers.Real) else tuple(value)
    if not values:
        raise ValueError(f"{name} must not be empty")
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
            raise ValueError(f"{name} values must be finite numbers, got {v!r}")
        if not check(float(v)):
            raise ValueError(f"{name} = {v!r} is out of range")
        out.append(float(v))
    return tuple(out)


def check_executor(workers, scheduler):
    """Validated ``(workers, scheduler)``: a positive pool size or a dask address, not both."""
    if workers is not None:
        workers = _int(workers, "workers", 1)
    if scheduler is not None:
        if workers is not None:
            raise ValueError("workers and scheduler are exclusive: a dask scheduler "
                             "has its own workers")
        if not isinstance(scheduler, str) or not scheduler:
            raise ValueError(f"scheduler must be an address string such as "
                             f"'tcp://host:8786', got {scheduler!r}")
        _import_dask()  # fail now, not after setting up
    return workers, scheduler


def _int(value, name, minimum):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def _format_seconds(seconds):
    if not math.isfinite(seconds):
        return "?"
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    if hours:
        return f"{hours}h{minutes:02d}m"
    if minutes:
        return f"{minutes}m{secs:02d}s"
    return f"{secs}s"


class _Progress:
    """tqdm bar on stderr when tqdm is importable, else one line per finished task."""

    def __init__(self, total, skipped, enabled, name="sweep"):
        self.total, self.skipped, self.enabled, self.name = total, skipped, enabled, name
        self.done = self.failed = 0
        self.start = time.perf_counter()
        self.bar = None
        if enabled and total:
            try:
                from tqdm import tqdm
            except ImportError:
                tqdm = None
            if tqdm is not None:
                self.bar = tqdm(total=total, file=sys.stderr, unit="task", desc=name,
                                dynamic_ncols=True)
                self.bar.set_postfix(skipped=skipped, failed=0)

    def log(self, message):
        """A message on stderr (always, also with progress off) that leaves the bar intact."""
        if self.bar is not None:
            self.bar.write(message, file=sys.stderr)
        else:
            print(message, file=sys.stderr, flush=True)

    def skip(self):
        """A task found stored by another writer before it was submitted."""
        self.skipped += 1
        self.total -= 1
        if self.bar is not None:
            self.bar.total = self.total
            self.bar.set_postfix(skipped=self.skipped, failed=self.failed, refresh=True)

    def update(self, ok):
        if ok:
            self.done += 1
        else:
            self.failed += 1
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.set_postfix(skipped=self.skipped, failed=self.failed, refresh=False)
            self.bar.update(1)
            return
        finished = self.done + self.failed
        elapsed = time.perf_counter() - self.start
        eta = elapsed / finished * (self.total - finished)
        self.log(f"{self.name}: {finished}/{self.total} done, {self.skipped} skipped, "
                 f"{self.failed} failed, elapsed {_format_seconds(elapsed)}, "
                 f"ETA {_format_seconds(eta)}")

    def close(self):
        if self.bar is not None:
            self.bar.close()




# -- interruptions and worker lifetime ------------------------------------------------

class SweepTerminated(KeyboardInterrupt):
    """SIGTERM arrived during a sweep; raised in the main thread like Ctrl-C's
    ``KeyboardInterrupt`` (of which it is a subclass, so that the same clean-up
    runs and no ``except Exception`` swallows it). ``exit_code`` is 128 + 15."""

    exit_code = 128 + signal.SIGTERM


@contextmanager
def sigterm_as_interrupt():
    """Within the block, SIGTERM raises :class:`SweepTerminated` in the main thread.

    Does nothing outside the main thread, or where SIGTERM already has a
    handler other than the default (someone else decided what it does).
    """
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL):
        yield
        return

    def handler(signum, frame):
        raise SweepTerminated("terminated by SIGTERM")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _parent_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else (pid reused): gone for us
        return False
    return True


def _die_with_parent_linux():
    """Ask the kernel for SIGKILL when the parent dies; True if it accepted."""
    if not sys.platform.startswith("linux"):
        return False
    pr_set_pdeathsig = 1
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(sweep_pid, parent_pid):
    """Fallback where prctl is missing: exit once the parent is gone.

    A thread, so it runs only while the task releases the GIL (pure Python,
    sleeping, I/O); compiled kernels that hold it delay the exit to their return.
    """
    while True:
        time.sleep(_WATCH_INTERVAL)
        if os.getppid() != parent_pid or not _parent_alive(sweep_pid):
            os._exit(1)


def _worker_init(sweep_pid):
    """Initializer of every pool worker: exit with the parent, leave signals to it."""
    # A forked worker inherits the parent's Python-level SIGTERM handler, which
    # would only run between bytecodes (never inside a compiled kernel).
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # Ctrl-C reaches the whole process group; the parent stops the workers.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent_pid = os.getppid()   # the sweep, or a fork server that exits with it
    watched = _die_with_parent_linux()
    if not _parent_alive(sweep_pid) or os.getppid() != parent_pid:
        os._exit(1)             # the parent died before the kernel was asked
    if not watched:
        threading.Thread(target=_watch_parent, args=(sweep_pid, parent_pid), daemon=True,
                         name="asestiff-parent-watch").start()


def _terminate_pool(executor, processes):
    """Shut a process pool down now: drop queued tasks, kill the running ones."""
    executor.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    deadline = time.monotonic() + 5.0
    for process in processes:
        process.join(max(0.0, deadline - time.monotonic()))
        if process.is_alive():
            process.kill()


# -- the runner -------------------------------------------------------------------------

class _SweepResults:
    """Read-only results of the last ``run()``, shared by :class:`SweepRunner` and the
    sweeps built on it (``_results`` is None before a run)."""

    def _result(self, name):
        if self._results is None:
            raise RuntimeError(f"{self._result_owner()}.{name} is known after run(); "
                               "call run() first")
        return self._results[name]

    def _result_owner(self):
        return getattr(self, "name", type(self).__name__)

    def results(self):
        """The counts, seconds and failures of the last run as a dict, or None before one."""
        return None if self._results is None else dict(self._results)

    n_done = property(lambda self: self._result("n_done"),
                      doc="Tasks run and written by the last :meth:`run`.")
    n_skipped = property(lambda self: self._result("n_skipped"),
                         doc="Tasks found stored (at the start, or before submitting).")
    n_failed = property(lambda self: self._result("n_failed"),
                        doc="Tasks that raised in the last :meth:`run` (no row written).")
    n_duplicates = property(lambda self: self._result("n_duplicates"),
                            doc="Tasks computed but stored meanwhile by another writer.")
    n_unsaved = property(lambda self: self._result("n_unsaved"),
                         doc="Results written to :attr:`fallback`, not to the database.")
    fallback = property(lambda self: self._result("fallback"),
                        doc="The JSON ase.db file of results the database refused, or None.")
    seconds = property(lambda self: self._result("seconds"),
                       doc="Wall time of the last :meth:`run` in seconds.")
    failures = property(lambda self: self._result("failures"),
                        doc="Per failed task: params, key, error, traceback.")


class _ModelSweep(_SweepResults):
    """A model's sweep over parameter products, run on :meth:`runner` (a
    :class:`SweepRunner`): the checks and the run that :class:`PhaseDiagram` and
    :class:`~asestiff.RheologySweep` share."""

    def check(self):
        """:meth:`SweepRunner.check`: the database is usable, before any work."""
        return store.check_store(self.db, write=True)

    def run(self):
        """Run every task not yet stored; write each result as it finishes. Returns self."""
        runner = self.runner()
        try:
            runner.run()
        finally:
            if runner.results() is not None:
                self._results = runner.results()
        return self


class SweepRunner(_SweepResults):
    """Run the tasks of one model into a results database, each task stored once.

    Parameters
    ----------
    task : callable
        ``task(**parameters, **protocol)`` → ``{'atoms': Atoms, 'key_value_pairs':
        dict, 'data': dict}`` (see :func:`asestiff.store.write_result`). Must be
        picklable (a module-level function) for a process pool or dask.
    tasks : iterable of dict
        One dict per task: the schema's parameters and optionally ``protocol``
        (a dict of further keyword arguments of ``task``). Tasks of equal key
        are run once, in first-seen order.
    db : str, path-like or ase.db Database
        Results database (any ``ase.db`` URL); see :mod:`asestiff.store`.
    schema : asestiff.store.TaskSchema or asestiff.protocols.tasks.TaskSpec
        The task's schema (of a spec: its ``schema``); default the store's
        default schema (:func:`asestiff.store.default_schema`, the rope model's
        compression task).
    workers : int, optional
        1: serially in this process. None (all CPUs) or more: a process pool.
        Not allowed together with ``scheduler``.
    scheduler : str, optional
        Address of a dask.distributed scheduler (``'tcp://host:8786'``).
    progress : bool
        Progress bar (tqdm, if installed) or one line per task on stderr.
        Failures and problems are logged to stderr either way.
    name : str
        Label of the progress display and log lines.
    keep_atoms : bool
        Store each task's final state (default); False stores compact rows
        without positions (:func:`asestiff.store.write_result`), e.g. for a
        store that is committed to a repository.

    Attributes
    ----------
    checkpoints : str or None
        The folder ``<db>.checkpoints`` of the tasks' checkpoint files (module
        docstring), or None: the task function takes no ``checkpoint``, the database
        is not a local file, or dask runs the tasks.

    Attributes (after :meth:`run`)
    ------------------------------
    n_done, n_skipped, n_failed : int
        Tasks written in this run, already stored (skipped), failed (no row).
    n_duplicates : int
        Tasks computed here but stored meanwhile by another writer (discarded).
    n_unsaved : int
        Results the database could not take, written to ``fallback`` instead.
    fallback : str or None
        The JSON ``ase.db`` file of those results.
    seconds : float
        Wall time of the run.
    failures : list of dict
        Per failed task: ``params``, ``key``, ``error`` (repr of the exception)
        and ``traceback`` (text).

    Examples
    --------
    >>> schema = store.TaskSchema("toy", [("L", int), ("z", float), ("seed", int)])
    >>> tasks = [dict(L=4, z=z, seed=s) for s in range(3) for z in (3.0, 3.5)]
    >>> SweepRunner(toy_task, tasks, "toy.db", schema).run().n_done  # doctest: +SKIP
    6
    """

    def __init__(self, task, tasks, db, schema=None, *, workers=None, scheduler=None,
                 progress=True, name="sweep", keep_atoms=True):
        schema = getattr(schema, "schema", schema)    # a TaskSpec: its schema
        self.schema = store.default_schema() if schema is None else schema
        if not isinstance(self.schema, store.TaskSchema):
            raise ValueError(f"schema must be an asestiff.store.TaskSchema, got {schema!r}")
        if not callable(task):
            raise ValueError(f"task must be callable, got {task!r}")
        self.task = task
        self.db = check_db(db)
        self.workers, self.scheduler = check_executor(workers, scheduler)
        if self.scheduler is not None or self.workers != 1:
            _check_picklable(task)
        if not isinstance(progress, bool):
            raise ValueError(f"progress must be True or False, got {progress!r}")
        self.progress = progress
        if not isinstance(name, str) or not name:
            raise ValueError(f"name must be a non-empty string, got {name!r}")
        self.name = name
        if not isinstance(keep_atoms, bool):
            raise ValueError(f"keep_atoms must be True or False, got {keep_atoms!r}")
        self.keep_atoms = keep_atoms
        accepted = _named_parameters(task)
        db_file = isinstance(self.db, str) and "://" not in self.db
        self.checkpoints = (f"{self.db}.checkpoints" if "checkpoint" in accepted and db_file
                            and self.scheduler is None else None)
        self._pass_progress = "progress" in accepted
        self._tasks = []
        seen = set()
        for params in tasks:
            key = store.task_key(params, schema=self.schema)
            if key not in seen:
                seen.add(key)
                self._tasks.append((key, params))
        self._results = None
        self._fallback = None

    def __repr__(self):
        task = getattr(self.task, "__qualname__", repr(self.task))
        return (f"SweepRunner(task={task}, tasks={len(self._tasks)}, "
                f"db={store.display_url(self.db)!r}, "
                f"schema={self.schema!r}, workers={self.workers}, "
                f"scheduler={self.scheduler!r}, progress={self.progress})")

    @property
    def tasks(self):
        """The distinct tasks in order: list of ``(key, params)``."""
        return list(self._tasks)

    # -- results ------------------------------------------------------------------------

    def counts(self):
        """The counts and wall time of the last :meth:`run` as a dict."""
        self._result("n_done")
        return {k: v for k, v in self._results.items() if k != "failures"}

    # -- running ------------------------------------------------------------------------

    def check(self):
        """Open the database as :meth:`run` will, before any work; return it.

        Raises :class:`asestiff.store.StoreError` (a ``ValueError``) for a
        missing or read-only folder, or a file that is not an ``ase.db``
        database.
        """
        return store.check_store(self.db, write=True)

    def run(self):
        """Run every task not yet stored; write each result as it finishes. Returns self.

        The database is checked first (:meth:`check`): a bad one raises before
        any task runs.
        """
        start = time.perf_counter()
        results = dict(n_done=0, n_skipped=0, n_failed=0, n_duplicates=0, n_unsaved=0,
                       fallback=None, seconds=0.0, failures=[])
        self._fallback = None
        progress = None
        with sigterm_as_interrupt():
            try:
                db = self.check()
                self._merge_fallback(db)
                done = store.done_keys(db)
                todo = [(key, params) for key, params in self._tasks if key not in done]
                for key, _ in self._tasks:
                    if key in done:   # stored, but stopped before its checkpoint was deleted
                        self._drop_checkpoint(key)
                results["n_skipped"] = len(self._tasks) - len(todo)
                progress = _Progress(len(todo), results["n_skipped"], self.progress, self.name)
                if todo and self.progress:
                    self._log_other_versions(db, done, todo, progress)
                if not todo:
                    pass
                elif self.scheduler is None and self.workers == 1:
                    self._run_serial(todo, db, results, progress)
                else:
                    self._run_executor(todo, db, results, progress)
            finally:
                if progress is not None:
                    progress.close()
                results["seconds"] = time.perf_counter() - start
                results["fallback"] = self._fallback
                self._results = results
        if progress is not None and (self.progress or results["n_failed"]
                                     or results["n_unsaved"]):
            text = (f"{self.name}: {results['n_done']} written, {results['n_skipped']} "
                    f"skipped, {results['n_failed']} failed")
            if results["n_duplicates"]:
                text += f", {results['n_duplicates']} discarded (stored by another writer)"
            if results["n_unsaved"]:
                text += f", {results['n_unsaved']} unsaved in {self._fallback}"
            progress.log(f"{text} in {_format_seconds(results['seconds'])} ({self._where()})")
        return self

    def _log_other_versions(self, db, done, todo, progress):
        """Say when tasks to run have rows from other minor versions (kept, not reused)."""
        current = self.schema.code_version()
        for version in sorted(store.stored_versions(db)):
            code = ".".join(version.split(".")[:2])
            if code == current:
                continue
            # asestiff <= 0.2 wrote keys without the code version (code=None)
            n = sum(store.task_key(params, code=code, schema=self.schema) in done
                    or store.task_key(params, code=None, schema=self.schema) in done
                    for _, params in todo)
            if n:
                progress.log(f"{self.name}: {n} of the tasks to run have rows written by "
                             f"asestiff {version}; they are kept but not reused (results "
                             f"depend on the minor version, see asestiff.store.task_key)")

    def _where(self):
        if self.scheduler is not None:
            return f"dask scheduler {self.scheduler}"
        if self.workers == 1:
            return "serial"
        return f"{self.workers or _cpu_count()} processes"

    def _stored_now(self, db, key):
        """Whether another writer stored the task since the run began."""
        try:
            return store.is_stored(db, key)
        except _WRITE_ERRORS:  # unreadable now: compute it; the write will tell
            return False

    def checkpoint_path(self, key):
        """The checkpoint file of the task of key ``key``, or None (no checkpoints)."""
        return None if self.checkpoints is None else os.path.join(self.checkpoints,
                                                                  f"{key}.pkl")

    def _kwargs(self, key, params):
        """The task function's keyword arguments: its parameters, and the checkpoint file
        and progress flag where it takes them (not part of its key)."""
        kwargs = self.schema.kwargs(params)
        if self.checkpoints is not None:
            os.makedirs(self.checkpoints, exist_ok=True)
            kwargs["checkpoint"] = self.checkpoint_path(key)
        if self._pass_progress:
            kwargs["progress"] = self.progress
        return kwargs

    def _drop_checkpoint(self, key):
        """Delete a stored task's checkpoint (and temporary files that a killed task left),
        and the folder once it is empty."""
        path = self.checkpoint_path(key)
        if path is None or not os.path.isdir(self.checkpoints):
            return
        for name in [path] + glob.glob(f"{glob.escape(path)}.*.tmp"):
            if os.path.exists(name):
                os.remove(name)
        try:
            os.rmdir(self.checkpoints)   # only once empty: other tasks may be in flight
        except OSError:
            pass

    def _finished(self, db, key, params, result, exc, results, progress):
        """Store one finished task, or record its failure (its checkpoint stays)."""
        if exc is None:
            self._store(db, key, params, result, results, progress)
            self._drop_checkpoint(key)
            return
        self._failed(key, params, exc, results, progress)

    def _store(self, db, key, params, result, results, progress):
        """Write one task's result (to the fallback file if the database refuses it)."""
        try:
            row = store.write_result(db, result, params, schema=self.schema,
                                     keep_atoms=self.keep_atoms)
        except ValueError as err:
            raise ValueError(f"the result of task {self.schema.describe(params)} cannot "
                             f"be stored: {err}") from err
        except _WRITE_ERRORS as err:
            self._write_fallback(db, key, params, result, err, results, progress)
            progress.update(True)
            return
        if row is None:
            results["n_duplicates"] += 1
            progress.log(f"{self.name}: task {self.schema.describe(params)} (key {key}) "
                         "was stored meanwhile by another writer; this result is "
                         "discarded")
        else:
            results["n_done"] += 1
        progress.update(True)

    def _failed(self, key, params, exc, results, progress):
        results["n_failed"] += 1
        text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
        results["failures"].append(dict(params=params, key=key, error=repr(exc),
                                        traceback=text))
        progress.log(f"{self.name}: task {self.schema.describe(params)} (key {key}) failed: "
                     f"{type(exc).__name__}: {exc}")
        progress.update(False)

    def _write_fallback(self, db, key, params, result, err, results, progress):
        path = self._fallback or store.fallback_path(self.db)
        try:
            store.write_fallback(path, result, params, schema=self.schema,
                                 keep_atoms=self.keep_atoms)
        except (OSError, ValueError) as err2:
            raise store.StoreError(
                f"the result of task {self.schema.describe(params)} could be written "
                f"neither to {self._db_name()} ({err}) nor to {path} "
                f"({type(err2).__name__}: {err2})") from err
        if self._fallback is None:
            progress.log(f"{self.name}: {err}; results go to {path} instead (the next run "
                         f"of this sweep puts them in; or: ase db {path} --insert-into "
                         f"{self._db_name()})")
        self._fallback = path
        results["n_unsaved"] += 1

    def _db_name(self):
        """The database for messages (a server URL without its password)."""
        return store.display_url(self.db)

    def _merge_fallback(self, db):
        """Put the results that an earlier run left in the fallback file into ``db``."""
        path = store.fallback_path(self.db)
        if not os.path.exists(path):
            return
        try:
            written, stored = store.merge_fallback(db, path)
        # The sweep can go on without them (they stay in the file, and new results
        # that the database refuses join them there): say so, do not stop it.
        except (OSError, ValueError) as err:
            print(f"{self.name}: the results that an earlier run kept in {path} could not "
                  f"be put in {self._db_name()} ({err}); they stay there", file=sys.stderr,
                  flush=True)
            return
        print(f"{self.name}: {written + stored} results that an earlier run kept in {path} "
              f"are in {self._db_name()} now ({written} written, {stored} stored already); "
              "file removed", file=sys.stderr, flush=True)

    def _run_serial(self, todo, db, results, progress):
        for key, params in todo:
            if self._stored_now(db, key):
                results["n_skipped"] += 1
                progress.skip()
                continue
            try:
                result = self.task(**self._kwargs(key, params))
            # A failing sample must not stop the sweep: record it and go on (the
            # next run retries it). KeyboardInterrupt and SystemExit still stop it.
            except Exception as exc:  # noqa: BLE001
                self._finished(db, key, params, None, exc, results, progress)
            else:
                self._finished(db, key, params, result, None, results, progress)

    def _pool_size(self, n_tasks):
        return max(1, min(self.workers or _cpu_count(), n_tasks))

    def _new_pool(self, n_tasks):
        return ProcessPoolExecutor(max_workers=self._pool_size(n_tasks),
                                   initializer=_worker_init, initargs=(os.getpid(),))

    def _run_executor(self, todo, db, results, progress):
        client = None
        if self.scheduler is not None:
            client = _import_dask().Client(self.scheduler)
            executor = client.get_executor()

            def capacity():
                return 2 * max(1, sum(client.nthreads().values()))
        else:
            executor = self._new_pool(len(todo))
            slots = 2 * self._pool_size(len(todo))

            def capacity():
                return slots
        queue = collections.deque(todo)
        pending = {}
        rebuilds = 0
        clean = False
        try:
            while queue or pending:
                broken = False
                limit = capacity()
                while queue and len(pending) < limit:
                    key, params = queue[0]
                    if self._stored_now(db, key):
                        queue.popleft()
                        results["n_skipped"] += 1
                        progress.skip()
                        continue
                    try:
                        future = executor.submit(self.task, **self._kwargs(key, params))
                    except BrokenProcessPool:
                        broken = True
                        break
                    queue.popleft()
                    pending[future] = (key, params)
                if pending:
                    finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for future in finished:
                        key, params = pending.pop(future)
                        exc = future.exception()
                        if isinstance(exc, BrokenProcessPool):
                            broken = True
                            exc = BrokenProcessPool(
                                "a worker process died (killed, out of memory or crashed) "
                                "while this task was in flight")
                        result = None if exc is not None else future.result()
                        self._finished(db, key, params, result, exc, results, progress)
                if broken and client is None and not pending and queue:
                    executor.shutdown(wait=True)
                    rebuilds += 1
                    if rebuilds > _POOL_REBUILDS:
                        progress.log(f"{self.name}: the process pool broke {rebuilds} times; "
                                     f"{len(queue)} tasks are left for the next run")
                        error = RuntimeError(f"not run: the process pool broke {rebuilds} "
                                             "times")
                        while queue:
                            key, params = queue.popleft()
                            self._finished(db, key, params, None, error, results, progress)
                        break
                    progress.log(f"{self.name}: a worker process died; starting a new pool")
                    executor = self._new_pool(len(queue) or 1)
            clean = True
        finally:
            # On an interruption, drop the queued tasks and stop those in flight:
            # their rows are lost, the next run redoes them.
            if client is None:
                if clean:
                    executor.shutdown(wait=True)
                else:
                    # ProcessPoolExecutor has no public way to stop running tasks
                    # before Python 3.14 (terminate_workers); its process table is
                    # the only handle on them.
                    processes = getattr(executor, "_processes", None) or {}
                    _terminate_pool(executor, list(processes.values()))
            else:  # dask's executor cancels everything on wait=False
                executor.shutdown(wait=clean)
                client.close()


def _named_parameters(function):
    """The parameter names a callable takes by keyword (not through ``**kwargs``)."""
    try:
        parameters = inspect.signature(function).parameters.values()
    except (TypeError, ValueError):  # no signature (some builtins): pass nothing extra
        return set()
    return {p.name for p in parameters
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}


def check_db(db):
    if isinstance(db, store.ase.db.core.Database):
        return db
    if isinstance(db, (str, os.PathLike)) and os.fspath(db):
        return os.fspath(db)
    raise ValueError(f"db must be a path, an ase.db URL or an open database, got {db!r}")


def _check_picklable(task):
    try:
        pickle.dumps(task)
    except (pickle.PicklingError, AttributeError, TypeError) as exc:
        raise ValueError(f"task {task!r} cannot be pickled for a process pool "
                         f"(use a module-level function, or workers=1): {exc}") from None


class ProductSweep(_ModelSweep):
    """A sweep over the Cartesian product of parameter values × seeds, for any task spec.

    The one sweep body of :class:`PhaseDiagram` and :class:`~asestiff.RheologySweep`
    (thin subclasses that validate their model's parameters): the tasks are

        seeds × axis 1 × axis 2 × ...

    seed-major (an interrupted sweep leaves every point with about the same number of
    samples), at the ``fixed`` parameter values, each ``spec.params(...)`` with one
    ``protocol`` dict, keyed by the spec's schema (:meth:`TaskSpec.key
    <asestiff.protocols.tasks.TaskSpec.key>`), and run by a :class:`SweepRunner`.

    Parameters
    ----------
    spec : asestiff.protocols.tasks.TaskSpec
        The (model, protocol) task.
    fixed : dict
        Task parameters held fixed (validated values).
    axes : dict of sequence
        Task parameters swept, in product order (outermost first after the seed).
        ``fixed``, ``axes`` and ``seed`` together are the spec's parameters.
    samples, seed0 : int
        Seeds ``seed0 .. seed0 + samples − 1``.
    db, protocol, workers, scheduler, task, progress, keep_atoms
        As for :class:`PhaseDiagram`; ``task`` None runs the spec's function.
    name : str
        Label of the progress display (default the class name).
    selection : sequence of str
        The ``fixed`` parameters that :meth:`rows` selects on in the database (with
        ``model`` unless the spec keeps rows without one).
    integer : callable, optional
        ``integer(value, name, minimum)`` → int, the check of ``samples`` and
        ``seed0`` (default: Python integers only).

    Examples
    --------
    >>> from asestiff.protocols.rheology import FIBER_RHEOLOGY
    >>> sweep = ProductSweep(FIBER_RHEOLOGY, dict(dim=3, L=6, attached=True),
    ...                      dict(phi0=(0.0, 0.3), z=(4.0,), kappa=(1e-4,),
    ...                           branch=("extension",)), samples=2, db="fiber.db")
    >>> len(sweep.tasks())
    4
    """

    def __init__(self, spec, fixed, axes, *, samples=1, seed0=0, db, protocol=None,
                 workers=None, scheduler=None, task=None, progress=True, keep_atoms=True,
                 name=None, selection=(), integer=None):
        integer = _int if integer is None else integer
        self.spec = spec
        self.fixed, self.axes = dict(fixed), {k: tuple(v) for k, v in axes.items()}
        given = list(self.fixed) + list(self.axes) + ["seed"]
        if sorted(given) != sorted(spec.names):
            raise ValueError(f"fixed {sorted(self.fixed)}, axes {list(self.axes)} and seed "
                             f"must be the task parameters {list(spec.names)} of {spec!r}")
        self.selection = tuple(selection)
        self.samples = integer(samples, "samples", 1)
        self.seed0 = integer(seed0, "seed0", 0)
        self.db = check_db(db)
        self.protocol = check_protocol(protocol, spec.schema)
        self.workers, self.scheduler = check_executor(workers, scheduler)
        self.task = check_task(task, workers, scheduler)
        self._check()
        if not isinstance(progress, bool):
            raise ValueError(f"progress must be True or False, got {progress!r}")
        self.progress = progress
        if not isinstance(keep_atoms, bool):
            raise ValueError(f"keep_atoms must be True or False, got {keep_atoms!r}")
        self.keep_atoms = keep_atoms
        self.name = type(self).__name__ if name is None else name
        self._results = None

    def _check(self):
        """A subclass's checks after the executor's and the task's (none here)."""

    @property
    def seeds(self):
        """The seeds, ``range(seed0, seed0 + samples)``."""
        return range(self.seed0, self.seed0 + self.samples)

    def tasks(self):
        """The distinct tasks, seed-major: list of ``(key, params)``.

        ``params`` is the dict that :func:`asestiff.store.task_key` and
        :func:`asestiff.store.write_result` take (the spec's parameters in its
        order, then ``protocol``). Repeated values give one task.
        """
        out, seen = [], set()
        for seed in self.seeds:
            for values in itertools.product(*self.axes.values()):
                params = self.spec.params(protocol=self.protocol, seed=seed, **self.fixed,
                                          **dict(zip(self.axes, values, strict=True)))
                key = self.spec.key(params)
                if key not in seen:
                    seen.add(key)
                    out.append((key, params))
        return out

    def _task_function(self):
        return self.spec.function if self.task is None else self.task

    def rows(self):
        """This sweep's stored rows (:func:`asestiff.store.read_rows`), in row order."""
        keys = {key for key, _ in self.tasks()}
        selection = {} if self.spec.rows_without_model else {"model": self.spec.model}
        selection.update({name: self.fixed[name] for name in self.selection})
        return [row for row in store.read_rows(self.db, **selection)
                if row.get("task") in keys]

    def runner(self):
        """The :class:`SweepRunner` of this sweep's tasks."""
        return SweepRunner(self._task_function(), [params for _, params in self.tasks()],
                           self.db, self.spec.schema, workers=self.workers,
                           scheduler=self.scheduler, progress=self.progress,
                           name=self.name, keep_atoms=self.keep_atoms)

    def __repr__(self):
        task = getattr(self._task_function(), "__qualname__", repr(self.task))
        return (f"{self.name}(spec=({self.spec.model!r}, {self.spec.protocol!r}), "
                f"fixed={self.fixed!r}, axes={self.axes!r}, samples={self.samples}, "
                f"seed0={self.seed0}, db={store.display_url(self.db)!r}, "
                f"protocol={self.protocol!r}, workers={self.workers}, "
                f"scheduler={self.scheduler!r}, task={task}, progress={self.progress})")


def _parameter(name):
    """A read-only attribute of a :class:`ProductSweep` subclass: the value(s) of one task
    parameter (fixed: the value; swept: the tuple of values)."""

    def get(self):
        return self.fixed[name] if name in self.fixed else self.axes[name]

    return property(get, doc=f"The task parameter ``{name}`` (fixed value or swept values).")


def _rope_compression():
    # Imported here, not at module level: the compression module (and its compiled
    # kernels) loads with the first rope sweep, not with every sweep of another task.
    from .compression import ROPE_COMPRESSION

    return ROPE_COMPRESSION


class PhaseDiagram(ProductSweep):
    """Critical strains over (φ0, λ_c) and seeds, stored in an ``ase.db`` database.

    The rope model's sweep: a :class:`ProductSweep` over seeds × φ0 × λ_c of
    its compression task (:data:`asestiff.protocols.compression.ROPE_COMPRESSION`),
    run on a :class:`SweepRunner`, which does the execution, resume and writing.

    Parameters
    ----------
    dim : {2, 3}
        Dimension.
    n : int
        Particles per sample.
    phi0 : float or sequence of float
        Initial volume (area) fractions, each in (0, 1).
    lambda_c : float or sequence of float
        Rope slack extensions λ_c, each > 0.
    samples : int
        Samples (seeds) per (φ0, λ_c) point, ≥ 1: seeds ``seed0 .. seed0 + samples − 1``.
    seed0 : int
        First seed, ≥ 0.
    db : str, path-like or ase.db Database
        Results database (any ``ase.db`` URL); see :mod:`asestiff.store` for the rows.
    protocol : dict, optional
        Keyword arguments of the task function beyond the five parameters (for the
        default task: :class:`~asestiff.protocols.compression.UniaxialCompression`
        arguments such as ``d_eps``, ``refine``). Part of every task's key: a
        different protocol is a different task.
    workers : int, optional
        1: run serially in this process. None (all CPUs) or more: a process pool.
        Not allowed together with ``scheduler``.
    scheduler : str, optional
        Address of a dask.distributed scheduler (``'tcp://host:8786'``).
    task : callable, optional
        ``task(dim=, n=, phi0=, lambda_c=, seed=, **protocol)`` → ``{'atoms':
        Atoms, 'key_value_pairs': dict, 'data': dict}``; default
        :func:`asestiff.protocols.compression.run_sample`. Must be a module-level
        (picklable) function for a process pool.
    progress : bool
        Progress bar (tqdm, if installed) or one line per task on stderr.
        Failures are logged to stderr either way.
    keep_atoms : bool
        Store each sample's final state (default); False: compact rows without
        positions (:class:`SweepRunner`).

    Attributes (after :meth:`run`)
    ------------------------------
    n_done, n_skipped, n_failed : int
        Tasks written in this run, already stored (skipped), failed (no row).
    n_duplicates, n_unsaved : int; fallback : str or None
        As for :class:`SweepRunner`: results discarded because another writer
        stored the task first; results written to the ``fallback`` JSON file
        because the database could not take them.
    seconds : float
        Wall time of the run.
    failures : list of dict
        Per failed task: ``params``, ``key``, ``error`` (repr of the exception)
        and ``traceback`` (text).

    Examples
    --------
    >>> sweep = PhaseDiagram(2, 100, phi0=[0.5, 0.6, 0.7], lambda_c=[1.0, 1.2],
    ...                      samples=15, db="rope2d.db", protocol={"d_eps": -0.01})
    >>> sweep.run().summary()              # doctest: +SKIP
    """

    dim, n, phi0, lambda_c = (_parameter(k) for k in ("dim", "n", "phi0", "lambda_c"))

    def __init__(self, dim, n, phi0, *, lambda_c=(1.0,), samples=15, seed0=0, db="rope.db",
                 protocol=None, workers=None, scheduler=None, task=None, progress=True,
                 keep_atoms=True):
        if isinstance(dim, bool) or dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim!r}")
        fixed = dict(dim=int(dim), n=_int(n, "n", 1))
        axes = dict(phi0=as_tuple(phi0, "phi0", lambda v: 0.0 < v < 1.0),
                    lambda_c=as_tuple(lambda_c, "lambda_c", lambda v: v > 0.0))
        super().__init__(_rope_compression(), fixed, axes, samples=samples, seed0=seed0,
                         db=db, protocol=protocol, workers=workers, scheduler=scheduler,
                         task=task, progress=progress, keep_atoms=keep_atoms,
                         selection=("dim", "n"))

    def _check(self):
        """φ0 above what the default task's packings reach fails once, here, not per task."""
        if self.task is not None:
            return
        try:
            from ..structures.rope_packing import PHI_MAX
        except ImportError:  # the task reports it then
            return
        high = [v for v in self.phi0 if v > PHI_MAX[self.dim]]
        if high:
            raise ValueError(f"phi0 = {high} above {PHI_MAX[self.dim]}, the largest phi0 "
                             f"that radius growth reaches in {self.dim}D")

    def __repr__(self):
        task = "run_sample" if self.task is None else getattr(self.task, "__qualname__",
                                                              repr(self.task))
        return (f"PhaseDiagram(dim={self.dim}, n={self.n}, phi0={self.phi0}, "
                f"lambda_c={self.lambda_c}, samples={self.samples}, seed0={self.seed0}, "
                f"db={store.display_url(self.db)!r}, protocol={self.protocol!r}, "
                f"workers={self.workers}, "
                f"scheduler={self.scheduler!r}, task={task}, progress={self.progress})")

    def to_dict(self):
        """Parameters and, after :meth:`run`, the counts (for logs and storage)."""
        out = dict(dim=self.dim, n=self.n, phi0=list(self.phi0), lambda_c=list(self.lambda_c),
                   samples=self.samples, seed0=self.seed0,
                   db=store.display_url(self.db),
                   protocol=dict(self.protocol))
        if self._results is not None:
            out.update({k: v for k, v in self._results.items() if k != "failures"})
        return out

    def summary(self, by=("dim", "phi0", "lambda_c")):
        """:func:`asestiff.store.summary` of :meth:`rows`: ε_c, ε_j mean, sd, counts."""
        return store.summary(self.rows(), by=by)


def check_protocol(protocol, schema):
    """A validated copy of a sweep's ``protocol`` dict (keyword arguments of its task).

    Keys must be identifiers and not the schema's parameters; values JSON-able
    and finite (they are hashed into the task keys).
    """
    protocol = {} if protocol is None else protocol
    if not isinstance(protocol, dict):
        raise ValueError(f"protocol must be a dict of keyword arguments, got "
                         f"{type(protocol).__name__}")
    clash = sorted(set(protocol) & set(schema.names))
    if clash:
        raise ValueError(f"protocol must not set the sweep parameters {clash}")
    for key in protocol:
        if not isinstance(key, str) or not key.isidentifier():
            raise ValueError(f"protocol keys must be identifiers, got {key!r}")
    store.canonical_json(protocol)  # JSON-able and finite, or a ValueError now
    return dict(protocol)


def check_task(task, workers, scheduler):
    """``task`` (None: the sweep's default), callable and, for a pool or dask, picklable."""
    if task is not None:
        if not callable(task):
            raise ValueError(f"task must be callable, got {task!r}")
        if scheduler is None and workers != 1:
            _check_picklable(task)
    return task


def _cpu_count():
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _import_dask():
    try:
        import dask.distributed
    except ImportError as exc:
        raise ImportError("a dask scheduler needs dask.distributed: "
                          "pip install 'asestiff[dask]'") from exc
    return dask.distributed
