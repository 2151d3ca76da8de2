"""Sweeps over parameter products: :class:`ProductSweep` and the rope model's
:class:`PhaseDiagram`.

Part of :mod:`asestiff.protocols.sweep` (see its docstring): the tasks of a
(model, protocol)'s task spec over seeds × parameter values, run on a
:class:`~asestiff.protocols.sweep.runner.SweepRunner`.
"""

import itertools

from ... import store
from ...structures.rope_packing import PHI_MAX
from ..compression import ROPE_COMPRESSION
from .checks import _int, as_tuple, check_db, check_executor, check_protocol, check_task
from .runner import SweepRunner, _SweepResults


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
        super().__init__(ROPE_COMPRESSION, fixed, axes, samples=samples, seed0=seed0,
                         db=db, protocol=protocol, workers=workers, scheduler=scheduler,
                         task=task, progress=progress, keep_atoms=keep_atoms,
                         selection=("dim", "n"))

    def _check(self):
        """φ0 above what the default task's packings reach fails once, here, not per task."""
        if self.task is not None:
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
