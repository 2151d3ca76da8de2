"""Results store: one ``ase.db`` row per sample, and resume of interrupted sweeps.

Any ``ase.db`` URL works (:func:`open_store` is ``ase.db.connect``): a plain path
is an SQLite file (``rope.db``), ``postgresql://user@host/name`` goes through the
``ase-db-backends`` package, and so on.

Schema
------
One row per finished sample (a *task*). The row's atoms are the sample's final
state; the rest is:

key-value pairs (str, int, float or bool only; ase.db rejects anything else)
    ``dim, n, phi0, lambda_c, seed``
        the task's parameters (int, int, float, float, int); these override a
        value of the same name returned by the task function.
    ``protocol``
        the protocol keyword arguments of the task as canonical JSON (sorted
        keys, floats written with ``repr``), e.g. ``'{"d_eps":-0.01}'``; ``'{}'``
        for none. Select on it by equality with :func:`canonical_json`.
    ``task``
        :func:`task_key` of the parameters above and of the code's major.minor
        version: a 16-hex-digit hash that identifies the task across runs
        (resume skips rows whose key exists; rows of another minor version are
        kept, and not reused).
    ``version``
        ``asestiff.__version__`` of the code that wrote the row.
    everything else the task function returned in ``key_value_pairs``
        (for the compression protocol: ``eps_c, eps_j, converged, seconds, ...``).
        A key whose value is ``None`` is *omitted*: ε_c not reached means no
        ``eps_c`` key (``row.get('eps_c')`` is then None). numpy scalars are
        converted to Python scalars.

data (``row.data``, any JSON-able values, numpy arrays kept with dtype and shape)
    what the task function returned in ``data`` (per-step arrays), plus
    ``atoms_arrays``: per-atom arrays of the final state that ase.db does not
    keep by itself (e.g. ``radii``); :func:`read_atoms` puts them back.

Key names must be Python identifiers and must not be names that ase.db uses for
its own columns or treats specially in a selection: :data:`RESERVED_KEYS`
(``id, energy, fmax, natoms, volume, mass, charge, age, user, calculator,
formula, positions, ...`` and the chemical symbols), nor chemical formulas such
as ``'H'`` or ``'HV'`` (a selection on them would search the formula).
:func:`write_result` raises ``ValueError`` naming the key.

Summary statistics of critical strains over samples: :func:`summary`.
"""

import hashlib
import json
import math
import numbers
from collections import defaultdict
from contextlib import nullcontext

import ase.db
import numpy as np
from ase.db.core import reserved_keys as _ase_reserved_keys
from ase.formula import Formula

__all__ = [
    "PARAMETER_KEYS",
    "RESERVED_KEYS",
    "canonical_json",
    "code_version",
    "done_keys",
    "open_store",
    "read_atoms",
    "read_rows",
    "stored_versions",
    "summary",
    "task_key",
    "write_result",
]

#: The parameters that, with the protocol dict, define one task.
PARAMETER_KEYS = ("dim", "n", "phi0", "lambda_c", "seed")

#: Keys a result may not use: ase.db's reserved names, plus the names that a
#: selection maps to system columns (``db.select(volume=...)`` compares the
#: cell volume, not a key-value pair), plus the ones this module writes itself
#: (``task``, ``protocol``, ``version`` are set by :func:`write_result`).
RESERVED_KEYS = frozenset(_ase_reserved_keys) | {"volume", "mass", "charge"}

#: Per-atom arrays that an ase.db row keeps by itself; any other entry of
#: ``atoms.arrays`` goes to ``data['atoms_arrays']``.
_ROW_ARRAYS = {"numbers", "positions", "momenta", "masses", "tags", "initial_magmoms",
               "initial_charges"}

#: Floats in task keys are rounded to this many significant digits first, so that
#: a parameter computed as 0.1 + 0.2 names the same task as 0.3.
_KEY_DIGITS = 12


def open_store(url):
    """Open (or create) a results database: ``ase.db.connect(url)``.

    Parameters
    ----------
    url : str or path-like
        Any ``ase.db`` name: a path (``.db`` → SQLite, ``.json`` → JSON) or a
        server URL (``postgresql://...``, needs ``ase-db-backends``).
    """
    return ase.db.connect(url)


def _store(db):
    """An open database from a URL/path or an already-open database."""
    if isinstance(db, ase.db.core.Database):
        return db
    return open_store(db)


def _session(db):
    """``with db:`` (one connection for many reads, ~4x faster for SQLite),
    unless the caller already holds one (ase's SQLite backend cannot nest them)."""
    if getattr(db, "connection", None) is not None:
        return nullcontext()
    return db


# -- task keys ------------------------------------------------------------------

def _canonical(value, name):
    """JSON-ready canonical form: Python scalars, rounded floats, lists, sorted dicts."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value}")
        return float(f"{value:.{_KEY_DIGITS}g}")
    if isinstance(value, str) or value is None:
        return value
    if isinstance(value, dict):
        for key in value:
            if not isinstance(key, str):
                raise ValueError(f"{name} keys must be strings, got {key!r}")
        return {key: _canonical(value[key], f"{name}[{key!r}]") for key in sorted(value)}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_canonical(v, f"{name}[{i}]") for i, v in enumerate(value)]
    raise ValueError(f"{name} must be a number, string, bool, None, list or dict "
                     f"(JSON-able), got {type(value).__name__}")


def canonical_json(value):
    """Canonical JSON text of ``value``: sorted keys, no spaces, floats by ``repr``.

    Floats are first rounded to 12 significant digits; numpy scalars count as
    the Python scalars of the same value, tuples as lists.
    """
    return json.dumps(_canonical(value, "value"), sort_keys=True, separators=(",", ":"),
                      allow_nan=False)


def _task_parameters(params):
    """Validated, typed copy of a task's parameters (see :func:`task_key`)."""
    if not isinstance(params, dict):
        raise ValueError(f"params must be a dict, got {type(params).__name__}")
    missing = [k for k in PARAMETER_KEYS if k not in params]
    if missing:
        raise ValueError(f"params lacks {missing}")
    unknown = sorted(set(params) - set(PARAMETER_KEYS) - {"protocol"})
    if unknown:
        raise ValueError(f"params has unknown keys {unknown}; protocol parameters go in "
                         "params['protocol']")
    out = {}
    for key in ("dim", "n", "seed"):
        value = params[key]
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
            raise ValueError(f"{key} must be an integer, got {value!r}")
        out[key] = int(value)
    for key in ("phi0", "lambda_c"):
        value = params[key]
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
            raise ValueError(f"{key} must be a number, got {value!r}")
        out[key] = _canonical(float(value), key)
    protocol = params.get("protocol") or {}
    if not isinstance(protocol, dict):
        raise ValueError(f"protocol must be a dict, got {type(protocol).__name__}")
    out["protocol"] = _canonical(protocol, "protocol")
    return out


def code_version():
    """The code part of a task key: asestiff's major.minor version, e.g. ``'0.3'``.

    Minor versions are where defaults or algorithms change results (see the
    changelog in README.md); patch versions do not. A sweep therefore reuses
    rows written by the same major.minor and recomputes the others.
    """
    from . import __version__

    return ".".join(str(__version__).split(".")[:2])


_CURRENT = object()


def task_key(params, code=_CURRENT):
    """Stable short identifier of one task.

    Parameters
    ----------
    params : dict
        ``dim, n, phi0, lambda_c, seed`` and optionally ``protocol`` (a dict of
        the protocol's keyword arguments; missing or None means ``{}``). Other
        keys are an error, so that results never leak into the key.
    code : str or None, optional
        The code version the result depends on; default :func:`code_version`
        (what a sweep of this installation uses). ``None`` gives the key
        without it, as written by asestiff ≤ 0.2 (those rows are kept but not
        resumed by later versions: their algorithms differ).

    Returns
    -------
    str
        The first 16 hex digits of the SHA-1 of :func:`canonical_json` of the
        typed parameters (ints as ints, floats rounded to 12 significant digits)
        and the code version. Independent of dict order, of int-versus-float
        for ``phi0`` and ``lambda_c``, and of numpy-versus-Python scalars. A
        digest that reads as a number (all decimal digits, or like
        ``81167963491e1222``) gets the prefix ``'t'``: ase.db refuses to store
        such strings as text.
    """
    typed = _task_parameters(params)
    if code is _CURRENT:
        code = code_version()
    if code is not None:
        if not isinstance(code, str) or not code:
            raise ValueError(f"code must be a version string or None, got {code!r}")
        typed["code"] = code
    text = canonical_json(typed)
    key = hashlib.sha1(text.encode()).hexdigest()[:16]
    try:
        float(key)
    except ValueError:
        return key
    return "t" + key


def done_keys(db):
    """Set of the task keys stored in ``db`` (an open database or a URL).

    Reads only the key-value pairs (no atoms, no data), in one connection:
    about 0.1 s per 1000 rows with SQLite (measured on a busy 2-core machine).
    """
    db = _store(db)
    with _session(db):
        return {row.key_value_pairs["task"]
                for row in db.select("task", columns=["key_value_pairs"], include_data=False)}


def stored_versions(db):
    """Set of the asestiff versions that wrote rows of ``db``."""
    db = _store(db)
    with _session(db):
        return {row.key_value_pairs.get("version", "0.0")
                for row in db.select("task", columns=["key_value_pairs"], include_data=False)}


# -- writing ----------------------------------------------------------------------

def _check_key(key):
    if not isinstance(key, str) or not key.isidentifier():
        raise ValueError(f"key-value pair name {key!r} is not an identifier")
    if key in RESERVED_KEYS:
        raise ValueError(f"key-value pair name {key!r} is reserved by ase.db; rename it "
                         f"(e.g. {key + '_'!r})")
    try:
        Formula(key, strict=True)
    except ValueError:
        return
    raise ValueError(f"key-value pair name {key!r} is a chemical formula: ase.db would "
                     "select on the formula instead; rename it")


def _scalar(value, key):
    """A value ase.db accepts as a key-value pair (or None to omit it)."""
    if value is None:
        return None
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return float(value)
    if isinstance(value, str):
        probe = {key: value}
        try:
            ase.db.core.check(probe)
        except ValueError as exc:  # e.g. '1.5' would be read back as a float
            raise ValueError(f"key-value pair {key!r}: {exc}") from None
        return value
    raise ValueError(f"key-value pair {key!r} must be a str, int, float or bool (or None "
                     f"to omit it), got {type(value).__name__}; put arrays in data")


def _row_content(result, params):
    """(atoms, key_value_pairs, data) to write for ``result`` of task ``params``."""
    from . import __version__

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
    own = {"task", "protocol", "version"} & set(kvp_in)
    if own:
        raise ValueError(f"result key-value pairs {sorted(own)} are written by the store")

    typed = _task_parameters(params)
    kvp = {}
    for key, value in kvp_in.items():
        _check_key(key)
        value = _scalar(value, key)
        if value is not None:
            kvp[key] = value
    kvp.update({key: typed[key] for key in PARAMETER_KEYS})
    kvp["protocol"] = canonical_json(typed["protocol"])
    kvp["task"] = task_key(params)
    kvp["version"] = str(__version__)

    data = dict(data_in)
    extra = {name: np.array(a) for name, a in atoms.arrays.items() if name not in _ROW_ARRAYS}
    if extra:
        if "atoms_arrays" in data:
            raise ValueError("result data may not use the name 'atoms_arrays' (the store "
                             "keeps the atoms' extra per-atom arrays there)")
        data["atoms_arrays"] = extra
    return atoms, kvp, data


def write_result(db, result, params):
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
        pairs with ``protocol``, ``task`` and ``version``.

    Raises
    ------
    ValueError
        A key name that ase.db rejects or would misread, a value that is not a
        scalar, or a malformed ``result`` / ``params``; nothing is written then.
    """
    atoms, kvp, data = _row_content(result, params)
    return _store(db).write(atoms, key_value_pairs=kvp, data=data)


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
        is absent (use ``row.get('eps_c')``).
    """
    db = _store(db)
    out = []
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
    db = _store(db)
    out = []
    with _session(db):
        for row in _rows(db, selection):
            atoms = row.toatoms()
            for name, values in row.data.get("atoms_arrays", {}).items():
                atoms.arrays[name] = np.array(values)
            atoms.info.update(row.key_value_pairs)
            out.append(atoms)
    return out


# -- statistics -----------------------------------------------------------------------

def summary(rows, by=("dim", "phi0", "lambda_c"), quantities=("eps_c", "eps_j")):
    """Mean, standard deviation and counts of critical strains per parameter group.

    Parameters
    ----------
    rows : list of dict
        As returned by :func:`read_rows` (or any dicts of key-value pairs).
    by : sequence of str
        Keys that define a group (rows lacking one of them are grouped under None).
    quantities : sequence of str
        Quantities to average; a row without the key (e.g. ε_c not reached within
        the strain range) counts as *not reached* and is left out of mean and sd.

    Returns
    -------
    list of dict
        One dict per group, sorted by the group values, with the ``by`` keys,
        ``count`` (samples in the group) and, per quantity ``q``: ``q_reached``
        (samples where it was reached), ``q_mean`` and ``q_sd`` (sample standard
        deviation, ddof = 1) over those; NaN where fewer samples than needed
        (mean: 1, sd: 2).
    """
    by = tuple(by)
    groups = defaultdict(list)
    for row in rows:
        groups[tuple(row.get(k) for k in by)].append(row)

    def order(item):  # None-safe sort on mixed groups
        return tuple((v is None, v if v is not None else 0) for v in item[0])

    out = []
    for values, members in sorted(groups.items(), key=order):
        record = dict(zip(by, values, strict=True))
        record["count"] = len(members)
        for q in quantities:
            x = np.array([m[q] for m in members if m.get(q) is not None], float)
            record[f"{q}_reached"] = len(x)
            record[f"{q}_mean"] = float(np.mean(x)) if len(x) else math.nan
            record[f"{q}_sd"] = float(np.std(x, ddof=1)) if len(x) > 1 else math.nan
        out.append(record)
    return out
