"""Checks of a sweep's arguments: parameter values, executor, database, protocol, task.

Part of :mod:`asestiff.protocols.sweep`: the validation that :class:`SweepRunner
<asestiff.protocols.sweep.runner.SweepRunner>` and the product sweeps share, done
up front so that a bad argument fails before any task runs.
"""

import inspect
import math
import numbers
import os
import pickle

import ase.db
import numpy as np

from ... import store
from .execution import _import_dask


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


def _named_parameters(function):
    """The parameter names a callable takes by keyword (not through ``**kwargs``)."""
    try:
        parameters = inspect.signature(function).parameters.values()
    except (TypeError, ValueError):  # no signature (some builtins): pass nothing extra
        return set()
    return {p.name for p in parameters
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}


def check_db(db):
    if isinstance(db, ase.db.core.Database):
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
