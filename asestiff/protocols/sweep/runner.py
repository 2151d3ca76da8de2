"""The sweep runner: any model's tasks into a results database, each stored once.

Part of :mod:`asestiff.protocols.sweep` (see its docstring): :class:`SweepRunner`
(serial, process pool or dask execution, resume, the one-row-per-task writes, the
fallback file and the checkpoints) and the read-only results of a run that the
sweeps built on it share.
"""

import collections
import glob
import os
import sys
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from ... import store
from .checks import _check_picklable, _named_parameters, check_db, check_executor
from .execution import (_cpu_count, _format_seconds, _import_dask, _Progress,
                        _terminate_pool, _worker_init, raise_if_terminated,
                        sigterm_as_interrupt)

#: Errors of a database that cannot be read or written now (as opposed to a result
#: that cannot be stored, a ValueError): the store's one normalised error type.
_WRITE_ERRORS = (store.StoreIOError,)

#: Rebuilds of a process pool after a worker died, per run; beyond, the
#: remaining tasks are left for the next run.
_POOL_REBUILDS = 3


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
            # next run retries it). KeyboardInterrupt and SystemExit still stop it,
            # and so does a SIGTERM whose exception a ctypes callback swallowed.
            except Exception as exc:  # noqa: BLE001
                raise_if_terminated(exc)
                self._finished(db, key, params, None, exc, results, progress)
            else:
                self._finished(db, key, params, result, None, results, progress)
                raise_if_terminated()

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
                    raise_if_terminated()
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
