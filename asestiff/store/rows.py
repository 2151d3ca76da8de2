"""Rows: writing a task's row (and the fallback file), reading rows, statistics.

Part of :mod:`asestiff.store` (see its docstring, "Schema of a row" and "One
row per task"): :func:`done_keys`, :func:`write_result`, :func:`write_fallback`,
:func:`merge_fallback`, :func:`read_rows`, :func:`read_atoms`,
:func:`unique_rows` and :func:`summary`, through the backends of
:mod:`asestiff.store.backends` and the keys of :mod:`asestiff.store.keys`.
"""

import math
import os
import re
import tempfile
import warnings
from collections import defaultdict
from urllib.parse import urlsplit

import ase.db
import numpy as np
from ase import Atoms

from .. import _version
from .backends import _io_errors, _local_path, _session, _store, _url_text, backend
from .keys import (_OWN_KEYS, _check_key, _scalar, _schema, canonical_json, minor_version,
                   task_key)

#: Per-atom arrays that an ase.db row keeps by itself; any other entry of
#: ``atoms.arrays`` goes to ``data['atoms_arrays']``.
_ROW_ARRAYS = {"numbers", "positions", "momenta", "masses", "tags", "initial_magmoms",
               "initial_charges"}


def done_keys(db):
    """Set of the task keys stored in ``db`` (an open database or a URL).

    Reads only the key-value pairs (no atoms, no data), in one connection:
    about 0.1 s per 1000 rows with SQLite (measured on a busy 2-core machine).
    """
    return {kvp["task"] for kvp in _task_rows(db)}


def is_stored(db, key):
    """Whether a row with task key ``key`` is stored in ``db`` now (one query)."""
    with _io_errors(db, "read"):
        return _store(db).count(task=key) > 0


def stored_versions(db):
    """Set of the asestiff versions that wrote rows of ``db``."""
    return {kvp.get("version", "0.0") for kvp in _task_rows(db)}


def _task_rows(db):
    """The key-value pairs of every row with a task key (no atoms, no data), read in
    one connection; raises :class:`StoreIOError` if the database cannot be read."""
    with _io_errors(db, "read"):
        db = _store(db)
        with _session(db):
            return [row.key_value_pairs
                    for row in db.select("task", columns=["key_value_pairs"],
                                         include_data=False)]


# -- writing ----------------------------------------------------------------------

def _row_content(result, params, schema, keep_atoms=True):
    """(atoms, key_value_pairs, data) to write for ``result`` of task ``params``.

    Without ``keep_atoms`` the row's atoms are an empty ``Atoms`` with the final
    cell and pbc (no positions, no per-atom arrays): the compact rows of a
    store committed to a repository (``data/``), a few kB instead of ~150 kB for
    an L = 15 composite.
    """

    if not isinstance(result, dict):
        raise ValueError(f"result must be a dict, got {type(result).__name__}")
    unknown = sorted(set(result) - {"atoms", "key_value_pairs", "data"})
    if unknown or "atoms" not in result:
        raise ValueError("result must be {'atoms': Atoms, 'key_value_pairs': dict, "
                         f"'data': dict}}, got keys {sorted(result)}")
    atoms = result["atoms"]
    if not hasattr(atoms, "get_positions") or not hasattr(atoms, "arrays"):
        raise ValueError(f"result['atoms'] must be an ase.Atoms, got {type(atoms).__name__}")
    kvp_in = result.get("key_value_pairs") or {}
    data_in = result.get("data") or {}
    if not isinstance(kvp_in, dict) or not isinstance(data_in, dict):
        raise ValueError("result['key_value_pairs'] and result['data'] must be dicts")
    own = _OWN_KEYS & set(kvp_in)
    if own:
        raise ValueError(f"result key-value pairs {sorted(own)} are written by the store")

    typed = schema.typed(params)
    kvp = {}
    for key, value in kvp_in.items():
        _check_key(key)
        value = _scalar(value, key)
        if value is not None:
            kvp[key] = value
    kvp.update({key: typed[key] for key in schema.names})
    kvp["model"] = schema.model
    if schema.protocol_name is not None:
        kvp["protocol_name"] = schema.protocol_name
    kvp["protocol"] = canonical_json(typed["protocol"])
    kvp["task"] = task_key(params, schema=schema)
    kvp["version"] = str(_version.__version__)

    data = dict(data_in)
    if not keep_atoms:
        atoms = Atoms(cell=atoms.cell, pbc=atoms.pbc)
    extra = {name: np.array(a) for name, a in atoms.arrays.items() if name not in _ROW_ARRAYS}
    if extra:
        if "atoms_arrays" in data:
            raise ValueError("result data may not use the name 'atoms_arrays' (the store "
                             "keeps the atoms' extra per-atom arrays there)")
        data["atoms_arrays"] = extra
    return atoms, kvp, data


def write_result(db, result, params, *, schema=None, unique=True, keep_atoms=True):
    """Write one finished task as one row; return the row id.

    Parameters
    ----------
    db : ase.db Database or str
        Open database or URL.
    result : dict
        What a task function returns: ``{'atoms': ase.Atoms (final state),
        'key_value_pairs': dict of scalars, 'data': dict of arrays}``.
        ``None`` values are omitted, numpy scalars converted (see the schema in
        the module docstring).
    params : dict
        The task's parameters, as for :func:`task_key`; written as key-value
        pairs with ``model``, ``protocol``, ``task`` and ``version``.
    schema : TaskSchema, optional
        The task's schema; default :func:`default_schema` (the rope model's
        compression task).
    unique : bool
        Write only if no row of the same task key is stored (atomically with
        SQLite and PostgreSQL, see the module docstring); False writes
        regardless, except into a PostgreSQL store with its unique task index,
        which never takes a second row of a task (None is returned).
    keep_atoms : bool
        Store the final state (default). False stores an empty ``Atoms`` with
        the final cell instead: every key-value pair and ``data`` array is
        kept, so analysis, figures and resume work alike (:func:`read_atoms`
        then gives atoms without positions).

    Returns
    -------
    int or None
        The new row's id; None if the task was already stored (e.g. by another
        sweep writing into the same database).

    Raises
    ------
    ValueError
        A key name that ase.db rejects or would misread, a value that is not a
        scalar, or a malformed ``result`` / ``params``; nothing is written then.
    StoreIOError
        The database cannot be written now (disk full, server down; nothing is
        written then either). An ``OSError``.
    """
    schema = _schema(schema)
    if not isinstance(keep_atoms, bool):
        raise ValueError(f"keep_atoms must be True or False, got {keep_atoms!r}")
    atoms, kvp, data = _row_content(result, params, schema, keep_atoms)
    with _io_errors(db, "write to"):
        db = _store(db)
        return backend(db).write(db, atoms, kvp, data, unique)


def fallback_path(url):
    """Where :func:`write_fallback` keeps results that ``url`` could not take.

    ``<db>.unsaved.json`` next to a local database when its folder is
    writable, else ``<name>.unsaved.json`` in the current folder, else in the
    temporary folder. For a server URL, the current folder (else the temporary
    one) holds ``asestiff-unsaved-<host>-<port>-<dbname>.json``: one file per
    database, so that :func:`merge_fallback` puts each result back where it
    belongs.
    """
    path = _local_path(url)
    if path is None:
        name = "asestiff-unsaved-" + _server_slug(url) + ".json"
        folders = [os.getcwd(), tempfile.gettempdir()]
    else:
        name = os.path.basename(path) + ".unsaved.json"
        folders = [os.path.dirname(os.path.abspath(path)), os.getcwd(),
                   tempfile.gettempdir()]
    for folder in folders:
        if os.path.isdir(folder) and os.access(folder, os.W_OK | os.X_OK):
            return os.path.join(folder, name)
    return os.path.join(folders[-1], name)


def _server_slug(url):
    """``host-port-dbname`` of a server URL as a file name part (no user, no password)."""
    parts = urlsplit(_url_text(url))
    text = f"{parts.hostname or 'local'}-{parts.port or 'default'}-{parts.path.lstrip('/')}"
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "server"


def write_fallback(path, result, params, *, schema=None, keep_atoms=True):
    """Write one result into the ``ase.db`` JSON file ``path``; return the row id.

    For results whose database write failed: the rows are those
    :func:`write_result` writes (not checked for uniqueness). The next sweep on
    the database puts them in (:func:`merge_fallback`); ``ase db PATH
    --insert-into DB`` does too, without the one-row-per-task check.

    Raises ``OSError`` if ``path`` cannot be written either.
    """
    schema = _schema(schema)
    atoms, kvp, data = _row_content(result, params, schema, keep_atoms)
    return ase.db.connect(path, type="json").write(atoms, key_value_pairs=kvp, data=data)


def merge_fallback(db, path):
    """Write the rows of the fallback file ``path`` into ``db``, each task once.

    Each row goes in as :func:`write_result` would have written it (its key-value
    pairs, task key and version included), unless a row of its task is stored
    already. Once every row is in ``db``, the file (and the ``.lock`` file that
    ase.db's JSON backend leaves next to it) is deleted; if a write fails, the
    file stays as it was and a later call resumes (rows written already are then
    found stored).

    Parameters
    ----------
    db : str or ase.db Database
        The results database.
    path : str
        A file written by :func:`write_fallback`; nothing happens if it does not
        exist.

    Returns
    -------
    (int, int)
        Rows written, and rows whose task was stored already.

    Raises
    ------
    StoreIOError
        ``db`` cannot be written (the file is kept).
    """
    if not os.path.exists(path):
        return 0, 0
    rows = list(ase.db.connect(path, type="json").select())
    written = stored = 0
    with _io_errors(db, "write to"):
        db = _store(db)
        kind = backend(db)
        for row in rows:
            kvp = dict(row.key_value_pairs)
            if "task" not in kvp:
                raise ValueError(f"{path}: row {row.id} has no task key; not a file that "
                                 "asestiff.store.write_fallback wrote")
            if kind.write(db, row.toatoms(), kvp, dict(row.data), True) is None:
                stored += 1
            else:
                written += 1
    for name in (path, path + ".lock"):
        if os.path.exists(name):
            os.remove(name)
    return written, stored


# -- reading ------------------------------------------------------------------------

def _rows(db, selection):
    db = _store(db)
    for key in selection:
        if not isinstance(key, str) or not key.isidentifier():
            raise ValueError(f"selection key {key!r} is not an identifier")
    return db.select(**selection)


def read_rows(db, **selection):
    """Rows as plain dicts, for plotting and statistics.

    Parameters
    ----------
    db : str or ase.db Database
        URL/path or an open database.
    **selection
        Equality on key-value pairs, e.g. ``dim=2, lambda_c=1.0``.

    Returns
    -------
    list of dict
        Per row: its key-value pairs, ``'id'`` (the row id) and ``'data'`` (a
        dict of numpy arrays), in row order. A key that the task returned as None
        is absent (use ``row.get('eps_c')``). Duplicate rows of one task (see
        :func:`unique_rows`) are all returned.
    """
    out = []
    with _io_errors(db, "read"):
        db = _store(db)
        with _session(db):
            for row in _rows(db, selection):
                record = dict(row.key_value_pairs)
                record["id"] = row.id
                record["data"] = dict(row.data)
                out.append(record)
    return out


def read_atoms(db, **selection):
    """Final states as ``ase.Atoms``, with ``data['atoms_arrays']`` restored.

    Selection as in :func:`read_rows`; each Atoms carries its row's key-value
    pairs in ``atoms.info``.
    """
    out = []
    with _io_errors(db, "read"):
        db = _store(db)
        with _session(db):
            for row in _rows(db, selection):
                atoms = row.toatoms()
                for name, values in row.data.get("atoms_arrays", {}).items():
                    atoms.arrays[name] = np.array(values)
                atoms.info.update(row.key_value_pairs)
                out.append(atoms)
    return out


def unique_rows(rows):
    """Each task once: the first row (lowest id, else first in order) per task key.

    Parameters
    ----------
    rows : iterable of dict
        As returned by :func:`read_rows`; rows without a ``task`` key are kept.

    Returns
    -------
    (list of dict, int)
        The rows in their order with later duplicates left out, and the number
        left out.
    """
    rows = list(rows)
    first = {}
    for i, row in enumerate(rows):
        key = row.get("task")
        if key is None:
            continue
        rank = (row.get("id", math.inf), i)
        if key not in first or rank < first[key][0]:
            first[key] = (rank, i)
    keep = {i for _, i in first.values()}
    out = [row for i, row in enumerate(rows) if row.get("task") is None or i in keep]
    return out, len(rows) - len(out)


# -- statistics -----------------------------------------------------------------------

#: Keys of a row's run time: ``seconds``, the task's whole time (the rope packing's or
#: the fiber network's build included, as every asestiff version wrote it), then its
#: parts. :func:`summary` takes ``seconds`` and sums the parts only for a row without it
#: (asestiff ≤ 0.7 added them to it, counting the build twice).
TIME_KEYS = ("seconds", "seconds_packing", "seconds_build")


def row_seconds(row):
    """A row's run time in s (:data:`TIME_KEYS`), or None if it recorded none."""
    if row.get("seconds") is not None:
        return float(row["seconds"])
    parts = [row[k] for k in TIME_KEYS[1:] if row.get(k) is not None]
    return float(sum(parts)) if parts else None


def summary(rows, by=("dim", "phi0", "lambda_c"), quantities=("eps_c", "eps_j")):
    """Mean, standard deviation and counts of critical strains per parameter group.

    Parameters
    ----------
    rows : list of dict
        As returned by :func:`read_rows` (or any dicts of key-value pairs).
        Several rows of one task (same ``task`` key, e.g. written by two sweeps
        at once by asestiff ≤ 0.3.0) count once, the first; a
        ``RuntimeWarning`` says how many were left out.
    by : sequence of str
        Keys that define a group (rows lacking one of them are grouped under None).
        A group that pools rows of different ``n``, ``L``, ``protocol`` or
        asestiff minor version (none of them in ``by``) is kept, with a
        ``RuntimeWarning`` naming the keys to add.
    quantities : sequence of str
        Quantities to average; a row without the key (e.g. ε_c not reached within
        the strain range) counts as *not reached* and is left out of mean and sd.

    Returns
    -------
    list of dict
        One dict per group, sorted by the group values, with the ``by`` keys,
        ``count`` (samples in the group), ``duplicates`` (extra rows of the
        group's tasks left out) and, per quantity ``q``: ``q_reached``
        (samples where it was reached), ``q_mean`` and ``q_sd`` (sample standard
        deviation, ddof = 1) over those; NaN where fewer samples than needed
        (mean: 1, sd: 2); ``q_certain`` and ``q_uncertain``, the samples whose
        row says ``q_certain`` is True or False (rows of asestiff ≤ 0.3 say
        neither). Also ``converged`` (the samples whose row says every
        relaxation converged), ``seeds`` (sorted; rows without one left out) and
        ``seconds``, the group's run time in s: per row :func:`row_seconds`
        (NaN if no row has any).
    """
    by = tuple(by)
    rows = list(rows)
    unique, n_duplicates = unique_rows(rows)
    if n_duplicates:
        warnings.warn(f"summary: {n_duplicates} duplicate rows (a task stored more than "
                      "once) left out; each task counts once", RuntimeWarning, stacklevel=2)
    kept = {id(row) for row in unique}
    groups = defaultdict(list)
    dropped = defaultdict(int)
    for row in rows:
        group = tuple(row.get(k) for k in by)
        if id(row) in kept:
            groups[group].append(row)
        else:
            dropped[group] += 1

    def order(item):  # None-safe sort on mixed groups
        return tuple((v is None, v if v is not None else 0) for v in item[0])

    out = []
    for values, members in sorted(groups.items(), key=order):
        record = dict(zip(by, values, strict=True))
        record["count"] = len(members)
        record["duplicates"] = dropped.get(values, 0)
        for q in quantities:
            x = np.array([m[q] for m in members if m.get(q) is not None], float)
            record[f"{q}_reached"] = len(x)
            record[f"{q}_mean"] = float(np.mean(x)) if len(x) else math.nan
            record[f"{q}_sd"] = float(np.std(x, ddof=1)) if len(x) > 1 else math.nan
            # bool() so that NumPy booleans count too; None (not recorded) counts neither way
            flags = [bool(m[f"{q}_certain"]) for m in members
                     if m.get(q) is not None and m.get(f"{q}_certain") is not None]
            record[f"{q}_certain"] = sum(flags)
            record[f"{q}_uncertain"] = len(flags) - sum(flags)
        record["converged"] = sum(bool(m.get("converged")) for m in members)
        record["seeds"] = sorted(m["seed"] for m in members if m.get("seed") is not None)
        times = [t for t in map(row_seconds, members) if t is not None]
        record["seconds"] = float(sum(times)) if times else math.nan
        out.append(record)
        mixed = _mixed_keys(members, by)
        if mixed:
            warnings.warn(f"summary: the group {dict(zip(by, values, strict=True))} pools rows "
                          f"of different {', '.join(mixed)}; add "
                          f"{' and '.join(repr(k) for k in mixed)} to `by` to keep them apart",
                          RuntimeWarning, stacklevel=2)
    return out


#: Row keys that a group of :func:`summary` should not pool unless asked to: another
#: system size, protocol or minor version is another measurement.
_SEPARATE = ("n", "L", "protocol", "version")


def _mixed_keys(members, by):
    """The keys of :data:`_SEPARATE` not in ``by`` on which ``members`` differ."""
    mixed = []
    for key in _SEPARATE:
        if key in by:
            continue
        if key == "version":
            values = {minor_version(m["version"]) for m in members if m.get("version")}
        else:
            values = {str(m[key]) for m in members if m.get(key) is not None}
        if len(values) > 1:
            mixed.append(key)
    return mixed
