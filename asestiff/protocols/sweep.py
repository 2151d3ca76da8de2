"""Phase-diagram sweeps: many rope-model samples, one ``ase.db`` row each, resumable.

A sweep is the Cartesian product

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
``scheduler='tcp://host:8786'``
    a running dask.distributed scheduler, through
    ``dask.distributed.Client(scheduler).get_executor()`` (``pip install
    asestiff[dask]``).

Only this (parent) process writes to the database, one row per finished task,
as soon as it finishes, so an interruption loses only the tasks in flight.
Rerunning the same sweep skips tasks whose key is stored (resume); no task is
written twice. A task that raises is logged to stderr with its parameters and
counted in ``n_failed``; it gets no row, so the next run retries it. A result
that cannot be stored (a key name ase.db rejects, a non-scalar value: a bug in
the task function, the same for every task) stops the sweep with a
``ValueError``.
"""

import math
import numbers
import os
import pickle
import sys
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

from .. import store

__all__ = ["PhaseDiagram"]


def _default_task():
    # Imported here, not at module level: the compression module may be absent or
    # broken while a sweep (with another task) is still usable.
    from .compression import run_sample

    return run_sample


def _as_tuple(value, name, check):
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

    def __init__(self, total, skipped, enabled):
        self.total, self.skipped, self.enabled = total, skipped, enabled
        self.done = self.failed = 0
        self.start = time.perf_counter()
        self.bar = None
        if enabled and total:
            try:
                from tqdm import tqdm
            except ImportError:
                tqdm = None
            if tqdm is not None:
                self.bar = tqdm(total=total, file=sys.stderr, unit="task", desc="PhaseDiagram",
                                dynamic_ncols=True)
                self.bar.set_postfix(skipped=skipped, failed=0)

    def log(self, message):
        """A message on stderr (always, also with progress off) that leaves the bar intact."""
        if self.bar is not None:
            self.bar.write(message, file=sys.stderr)
        else:
            print(message, file=sys.stderr, flush=True)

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
        self.log(f"PhaseDiagram: {finished}/{self.total} done, {self.skipped} skipped, "
                 f"{self.failed} failed, elapsed {_format_seconds(elapsed)}, "
                 f"ETA {_format_seconds(eta)}")

    def close(self):
        if self.bar is not None:
            self.bar.close()


class PhaseDiagram:
    """Critical strains over (φ0, λ_c) and seeds, stored in an ``ase.db`` database.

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

    Attributes (after :meth:`run`)
    ------------------------------
    n_done, n_skipped, n_failed : int
        Tasks written in this run, already stored (skipped), failed (no row).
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

    def __init__(self, dim, n, phi0, *, lambda_c=(1.0,), samples=15, seed0=0, db="rope.db",
                 protocol=None, workers=None, scheduler=None, task=None, progress=True):
        if isinstance(dim, bool) or dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim!r}")
        self.dim = int(dim)
        self.n = _int(n, "n", 1)
        self.phi0 = _as_tuple(phi0, "phi0", lambda v: 0.0 < v < 1.0)
        self.lambda_c = _as_tuple(lambda_c, "lambda_c", lambda v: v > 0.0)
        self.samples = _int(samples, "samples", 1)
        self.seed0 = _int(seed0, "seed0", 0)
        if isinstance(db, store.ase.db.core.Database):
            self.db = db
        elif isinstance(db, (str, os.PathLike)) and os.fspath(db):
            self.db = os.fspath(db)
        else:
            raise ValueError(f"db must be a path, an ase.db URL or an open database, got {db!r}")
        protocol = {} if protocol is None else protocol
        if not isinstance(protocol, dict):
            raise ValueError(f"protocol must be a dict of keyword arguments, got "
                             f"{type(protocol).__name__}")
        clash = sorted(set(protocol) & set(store.PARAMETER_KEYS))
        if clash:
            raise ValueError(f"protocol must not set the sweep parameters {clash}")
        for key in protocol:
            if not isinstance(key, str) or not key.isidentifier():
                raise ValueError(f"protocol keys must be identifiers, got {key!r}")
        store.canonical_json(protocol)  # JSON-able and finite, or a ValueError now
        self.protocol = dict(protocol)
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
        self.workers = workers
        self.scheduler = scheduler
        if task is not None:
            if not callable(task):
                raise ValueError(f"task must be callable, got {task!r}")
            if scheduler is None and workers != 1:
                try:
                    pickle.dumps(task)
                except (pickle.PicklingError, AttributeError, TypeError) as exc:
                    raise ValueError(f"task {task!r} cannot be pickled for a process pool "
                                     f"(use a module-level function, or workers=1): "
                                     f"{exc}") from None
        self.task = task
        if not isinstance(progress, bool):
            raise ValueError(f"progress must be True or False, got {progress!r}")
        self.progress = progress
        self._results = None

    # -- parameters ------------------------------------------------------------------

    @property
    def seeds(self):
        """The seeds, ``range(seed0, seed0 + samples)``."""
        return range(self.seed0, self.seed0 + self.samples)

    def tasks(self):
        """The distinct tasks, seed-major: list of ``(key, params)``.

        ``params`` is the dict that :func:`asestiff.store.task_key` and
        :func:`asestiff.store.write_result` take. Repeated φ0 or λ_c values
        give one task.
        """
        out, seen = [], set()
        for seed in self.seeds:
            for phi0 in self.phi0:
                for lambda_c in self.lambda_c:
                    params = dict(dim=self.dim, n=self.n, phi0=phi0, lambda_c=lambda_c,
                                  seed=seed, protocol=dict(self.protocol))
                    key = store.task_key(params)
                    if key not in seen:
                        seen.add(key)
                        out.append((key, params))
        return out

    def _task_function(self):
        return _default_task() if self.task is None else self.task

    def __repr__(self):
        task = "run_sample" if self.task is None else getattr(self.task, "__qualname__",
                                                              repr(self.task))
        return (f"PhaseDiagram(dim={self.dim}, n={self.n}, phi0={self.phi0}, "
                f"lambda_c={self.lambda_c}, samples={self.samples}, seed0={self.seed0}, "
                f"db={self.db!r}, protocol={self.protocol!r}, workers={self.workers}, "
                f"scheduler={self.scheduler!r}, task={task}, progress={self.progress})")

    def to_dict(self):
        """Parameters and, after :meth:`run`, the counts (for logs and storage)."""
        out = dict(dim=self.dim, n=self.n, phi0=list(self.phi0), lambda_c=list(self.lambda_c),
                   samples=self.samples, seed0=self.seed0,
                   db=self.db if isinstance(self.db, str) else repr(self.db),
                   protocol=dict(self.protocol))
        if self._results is not None:
            out.update({k: v for k, v in self._results.items() if k != "failures"})
        return out

    # -- results ------------------------------------------------------------------------

    def _result(self, name):
        if self._results is None:
            raise RuntimeError(f"PhaseDiagram.{name} is known after run(); call run() first")
        return self._results[name]

    n_done = property(lambda self: self._result("n_done"),
                      doc="Tasks run and written by the last :meth:`run`.")
    n_skipped = property(lambda self: self._result("n_skipped"),
                         doc="Tasks already in the database when :meth:`run` started.")
    n_failed = property(lambda self: self._result("n_failed"),
                        doc="Tasks that raised in the last :meth:`run` (no row written).")
    seconds = property(lambda self: self._result("seconds"),
                       doc="Wall time of the last :meth:`run` in seconds.")
    failures = property(lambda self: self._result("failures"),
                        doc="Per failed task: params, key, error, traceback.")

    def rows(self):
        """This sweep's stored rows (:func:`asestiff.store.read_rows`), in row order."""
        keys = {key for key, _ in self.tasks()}
        return [row for row in store.read_rows(self.db, dim=self.dim, n=self.n)
                if row.get("task") in keys]

    def summary(self, by=("dim", "phi0", "lambda_c")):
        """:func:`asestiff.store.summary` of :meth:`rows`: ε_c, ε_j mean, sd, counts."""
        return store.summary(self.rows(), by=by)

    # -- running ------------------------------------------------------------------------

    def run(self):
        """Run every task not yet stored; write each result as it finishes. Returns self."""
        start = time.perf_counter()
        task = self._task_function()
        db = store.open_store(self.db) if isinstance(self.db, str) else self.db
        done = store.done_keys(db)
        tasks = self.tasks()
        todo = [(key, params) for key, params in tasks if key not in done]
        results = dict(n_done=0, n_skipped=len(tasks) - len(todo), n_failed=0,
                       seconds=0.0, failures=[])
        progress = _Progress(len(todo), results["n_skipped"], self.progress)
        if todo and self.progress:
            self._log_other_versions(db, done, todo, progress)
        try:
            if not todo:
                pass
            elif self.scheduler is None and self.workers == 1:
                self._run_serial(task, todo, db, results, progress)
            else:
                self._run_executor(task, todo, db, results, progress)
        finally:
            progress.close()
            results["seconds"] = time.perf_counter() - start
            self._results = results
        if self.progress or results["n_failed"]:
            progress.log(f"PhaseDiagram: {results['n_done']} written, "
                         f"{results['n_skipped']} skipped, {results['n_failed']} failed "
                         f"in {_format_seconds(results['seconds'])} ({self._where()})")
        return self

    @staticmethod
    def _log_other_versions(db, done, todo, progress):
        """Say when tasks to run have rows from other minor versions (kept, not reused)."""
        current = store.code_version()
        for version in sorted(store.stored_versions(db)):
            code = ".".join(version.split(".")[:2])
            if code == current:
                continue
            # asestiff <= 0.2 wrote keys without the code version (code=None)
            n = sum(store.task_key(params, code=code) in done
                    or store.task_key(params, code=None) in done for _, params in todo)
            if n:
                progress.log(f"PhaseDiagram: {n} of the tasks to run have rows written by "
                             f"asestiff {version}; they are kept but not reused (results "
                             f"depend on the minor version, see asestiff.store.task_key)")

    def _where(self):
        if self.scheduler is not None:
            return f"dask scheduler {self.scheduler}"
        if self.workers == 1:
            return "serial"
        return f"{self.workers or _cpu_count()} processes"

    @staticmethod
    def _kwargs(params):
        kwargs = {k: params[k] for k in store.PARAMETER_KEYS}
        kwargs.update(params["protocol"])
        return kwargs

    def _finished(self, db, key, params, result, exc, results, progress):
        """Store one finished task, or record its failure."""
        if exc is None:
            try:
                store.write_result(db, result, params)
            except ValueError as err:
                raise ValueError(f"the result of task {self._describe(params)} cannot be "
                                 f"stored: {err}") from err
            results["n_done"] += 1
            progress.update(True)
            return
        results["n_failed"] += 1
        text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
        results["failures"].append(dict(params=params, key=key, error=repr(exc),
                                        traceback=text))
        progress.log(f"PhaseDiagram: task {self._describe(params)} (key {key}) failed: "
                     f"{type(exc).__name__}: {exc}")
        progress.update(False)

    @staticmethod
    def _describe(params):
        text = ", ".join(f"{k}={params[k]}" for k in store.PARAMETER_KEYS)
        if params["protocol"]:
            text += ", " + ", ".join(f"{k}={v!r}" for k, v in params["protocol"].items())
        return text

    def _run_serial(self, task, todo, db, results, progress):
        for key, params in todo:
            try:
                result = task(**self._kwargs(params))
            # A failing sample must not stop the sweep: record it and go on (the
            # next run retries it). KeyboardInterrupt and SystemExit still stop it.
            except Exception as exc:  # noqa: BLE001
                self._finished(db, key, params, None, exc, results, progress)
            else:
                self._finished(db, key, params, result, None, results, progress)

    def _run_executor(self, task, todo, db, results, progress):
        if self.scheduler is not None:
            client = _import_dask().Client(self.scheduler)
            executor = client.get_executor()
        else:
            client = None
            executor = ProcessPoolExecutor(max_workers=min(self.workers or _cpu_count(),
                                                           len(todo)))
        clean = False
        try:
            futures = {executor.submit(task, **self._kwargs(params)): (key, params)
                       for key, params in todo}
            for future in as_completed(futures):
                key, params = futures.pop(future)
                exc = future.exception()
                result = None if exc is not None else future.result()
                self._finished(db, key, params, result, exc, results, progress)
            clean = True
        finally:
            # On an interruption, drop the queued tasks and do not wait for those in
            # flight: their rows are lost, the next run redoes them.
            if client is None:
                executor.shutdown(wait=clean, cancel_futures=True)
            else:  # dask's executor cancels everything on wait=False
                executor.shutdown(wait=clean)
                client.close()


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
