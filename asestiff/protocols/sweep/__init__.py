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
next run resumes. A SIGTERM whose exception is swallowed (raised inside a ctypes
callback, as while numba compiles a kernel in a serial sweep) stops the sweep all the
same once the task returns (its row is stored) or fails (it is not counted as failed,
and the next run retries it).

Checkpoints: a task function with a ``checkpoint`` parameter (such as
:func:`asestiff.protocols.rheology.run_rheology`) gets
``checkpoint=<db>.checkpoints/<task key>.pkl`` for a local database (not with
dask, whose workers may not share the folder), a file where it keeps its
finished steps; an interrupted task resumes from it in the next run. The file
is deleted once the task's row is written. A task function with a ``progress``
parameter gets the runner's ``progress`` flag (per-step lines). Neither enters
the task key or the row.
"""

# The sweeps are a package, re-exported here: checks (of the arguments), execution
# (progress, interruptions, worker processes), runner (SweepRunner) and product
# (ProductSweep, PhaseDiagram). The names are those of the one module before the split.
from .checks import (as_tuple, check_db, check_executor, check_protocol,  # noqa: F401
                     check_task)
from .execution import SweepTerminated, sigterm_as_interrupt
from .product import PhaseDiagram, ProductSweep
from .product import _parameter  # noqa: F401  (asestiff.protocols.rheology)
from .runner import SweepRunner

__all__ = ["PhaseDiagram", "ProductSweep", "SweepRunner", "SweepTerminated",
           "sigterm_as_interrupt"]
