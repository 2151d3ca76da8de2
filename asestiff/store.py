"""Results store: one ``ase.db`` row per task, unique under concurrent writers, and resume.

Backends
--------
The store is an interface of a few operations, the same for every kind of
database: :func:`check_store` (open it up front or say why not), :func:`done_keys`
(the tasks stored), :func:`write_result` (write a task's row unless it is
stored), :func:`read_rows` / :func:`read_atoms`, and one error type,
:class:`StoreIOError`, for a database that cannot be read or written now. Each
kind of database is a :class:`Backend` (:data:`BACKENDS`, asked in order):

``rope.db`` (a path ending in ``.db``): :class:`SQLiteBackend`
    an ``ase.db`` SQLite file; nothing to install.
``postgresql://user:password@host:port/dbname``: :class:`PostgreSQLBackend`
    a PostgreSQL server through ase.db's ``ase-db-backends`` package and
    psycopg2 (``pip install -e ".[postgres]"``). libpq's other URL forms work
    too (``postgresql://user@/dbname?host=/run/postgresql`` for a local socket).
any other ``ase.db`` name (``rope.json``, ``mysql://...``): :class:`Backend`
    whatever ``ase.db.connect`` opens, with the one-row-per-task check made just
    before writing.

The backends know no model: rows and task keys are those below, whatever the
backend.

Task schemas
------------
A *task* is one sample of one model at one parameter point, run by one protocol
with one set of protocol keyword arguments. Which parameters define a task, and
their types, is a :class:`TaskSchema`; the store and the sweep runner
(:class:`asestiff.protocols.sweep.SweepRunner`) know nothing else about a model.
The store declares no schema itself: each (model, protocol) declares its task
beside its protocol (:class:`asestiff.protocols.tasks.TaskSpec`, whose
``schema`` is a :class:`TaskSchema`) and registers it
(:func:`asestiff.protocols.tasks.register`), which also hands the store its
*default schema* (:func:`set_default_schema`, the rope model's compression task,
for the callers that predate schemas) and the compatibility names
``asestiff.store.ROPE_SCHEMA``, ``FIBER_SCHEMA`` and ``PARAMETER_KEYS`` (the
default schema's parameter names), registered through :func:`register_schema`.
Every function below that needs the parameters takes ``schema=`` (default the
default schema). A task's ``params`` dict holds exactly the schema's parameters
plus, optionally, ``protocol`` (a dict of the task function's further keyword
arguments; missing or None means ``{}``). The task key hashes the typed
parameters, the protocol, the code's minor version, the model name (unless
``key_includes_model=False``: the rope model's keys predate it) and the protocol
name (``protocol_name``; None for a model's first protocol, the rope model's
compression and the composite's rheology, whose keys predate protocol names: it
is implied there, so their keys are those written before). One database may hold
rows of several models and protocols.

Schema of a row
---------------
One row per finished task. The row's atoms are the state the task returns (the
rope model's :func:`~asestiff.protocols.compression.run_sample`: the relaxed state
at ε_j, or the last one where ε_j was not reached; the composite's: the final state
of its last branch); the rest is:

key-value pairs (str, int, float or bool only; ase.db rejects anything else)
    the schema's parameters (for the rope model ``dim, n, phi0, lambda_c, seed``:
    int, int, float, float, int); these override a value of the same name
    returned by the task function.
    ``model``
        the schema's model name (``'rope'``); rows of asestiff ≤ 0.3 lack it and
        are rope rows.
    ``protocol_name``
        the schema's protocol name, only where it has one (a model's later
        protocols; the first one's rows lack it, their protocol is implied).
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

One row per task
----------------
:func:`write_result` writes a task's row only if no row with its task key is
stored (it returns None otherwise), so two sweeps writing into one database at
once store each task once. With SQLite the check and the insert are one
``BEGIN IMMEDIATE`` transaction (SQLite's own lock, released by the OS if the
process dies). In PostgreSQL a unique index on the task key (created with the
tables, under an advisory lock so that two first writers do not collide) makes
a second row of a task impossible: the later writer's insert fails and counts
as "stored already". Other backends check just before writing, which leaves a
narrow race. Databases written before this rule may hold duplicates:
:func:`unique_rows` and :func:`summary` count each task once and report the
extra rows. SQLite stores are opened without ase.db's ``.lock`` file (SQLite
locks by itself; a lock file left behind by a killed process would block every
later write, and it needs a writable directory).

Failures
--------
:func:`check_store` opens a database up front and raises :class:`StoreError`
for what can be known before any work (no such directory, not writable, not an
ase.db file, a PostgreSQL server that is down or unreachable: named by host and
port, never with the URL's password). A read or write that fails later (disk
full, permissions changed, the server stopped) raises :class:`StoreIOError`
(an ``OSError``) from the backend's error; the sweep runner then keeps the
result in :func:`write_fallback`'s JSON database (:func:`fallback_path`), and
its next run puts those results into the database (:func:`merge_fallback`).
Messages show a server URL through :func:`display_url` (password as ``***``).

Summary statistics of critical strains over samples: :func:`summary`.
"""

import hashlib
import json
import math
import numbers
import os
import re
import sqlite3
import tempfile
import warnings
from collections import defaultdict
from contextlib import contextmanager, nullcontext
from urllib.parse import parse_qsl, unquote, urlsplit, urlunsplit

import ase.db
import numpy as np
from ase import Atoms
from ase.db.core import reserved_keys as _ase_reserved_keys
from ase.formula import Formula
from ase.io.formats import UnknownFileTypeError

from . import _version

__all__ = [
    "BACKENDS",
    "Backend",
    "PostgreSQLBackend",
    "RESERVED_KEYS",
    "SQLiteBackend",
    "StoreError",
    "StoreIOError",
    "TIME_KEYS",
    "TaskSchema",
    "backend",
    "canonical_json",
    "check_store",
    "code_version",
    "default_schema",
    "display_url",
    "done_keys",
    "fallback_path",
    "is_stored",
    "merge_fallback",
    "open_store",
    "read_atoms",
    "read_rows",
    "register_schema",
    "set_default_schema",
    "stored_versions",
    "summary",
    "task_key",
    "unique_rows",
    "write_fallback",
    "write_result",
]

#: Keys a result may not use: ase.db's reserved names, plus the names that a
#: selection maps to system columns (``db.select(volume=...)`` compares the
#: cell volume, not a key-value pair), plus the ones this module writes itself
#: (``task``, ``protocol``, ``version``, ``model``, ``protocol_name`` are set by
#: :func:`write_result`).
RESERVED_KEYS = frozenset(_ase_reserved_keys) | {"volume", "mass", "charge"}

#: Key-value pairs that the store writes itself.
_OWN_KEYS = frozenset({"task", "protocol", "version", "model", "protocol_name"})

#: Per-atom arrays that an ase.db row keeps by itself; any other entry of
#: ``atoms.arrays`` goes to ``data['atoms_arrays']``.
_ROW_ARRAYS = {"numbers", "positions", "momenta", "masses", "tags", "initial_magmoms",
               "initial_charges"}

#: Floats in task keys are rounded to this many significant digits first, so that
#: a parameter computed as 0.1 + 0.2 names the same task as 0.3.
_KEY_DIGITS = 12


_CURRENT = object()


class StoreError(ValueError):
    """A results database that cannot be used: missing folder, not writable, not ase.db."""


# -- key and value rules ------------------------------------------------------------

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


# -- task schemas -------------------------------------------------------------------

_TYPES = {int: "an integer", float: "a number", str: "a string", bool: "True or False"}


class TaskSchema:
    """The parameters that define one task of a model, and their types.

    Parameters
    ----------
    model : str
        Model name (an identifier), written to every row as ``model``.
    parameters : sequence of (str, type)
        Parameter names in order, each with ``int``, ``float``, ``str`` or
        ``bool``. Names follow the key rules of the module docstring and may not
        be ``protocol``, ``task``, ``version``, ``model``, ``protocol_name`` or
        ``code``.
    key_includes_model : bool
        Hash the model name into the task key (default). False only for the rope
        model, whose keys predate schemas and must not change.
    protocol_name : str, optional
        The protocol whose task this is (an identifier), hashed into the task key
        and written to every row as ``protocol_name``. None (default): the model's
        first protocol, implied (its keys predate protocol names and must not
        change); a model's second protocol names itself, so that its tasks and
        rows never mix with the first one's.
    code : str, optional
        The code version this model's results depend on, ``'major.minor'``:
        the asestiff minor version in which they last changed. Default None:
        the installed minor version (:func:`code_version`), so that every minor
        release retires every model's rows. Pinned, a minor release that
        changes one model's results only (and bumps that model's ``code``)
        leaves the other models' rows in use. The pin must then move with every
        change to the model's results.

    Examples
    --------
    >>> schema = TaskSchema("toy", [("L", int), ("z", float), ("seed", int)])
    >>> schema.names
    ('L', 'z', 'seed')
    >>> schema.key(dict(L=4, z=3.5, seed=0)) == schema.key(dict(seed=0, z=3.5, L=4))
    True
    """

    def __init__(self, model, parameters, *, key_includes_model=True, code=None,
                 protocol_name=None):
        if code is not None and not (isinstance(code, str)
                                     and re.fullmatch(r"\d+\.\d+", code)):
            raise ValueError(f"code must be None or a 'major.minor' version, got {code!r}")
        if not isinstance(model, str) or not model.isidentifier():
            raise ValueError(f"model must be an identifier, got {model!r}")
        if protocol_name is not None and not (isinstance(protocol_name, str)
                                              and protocol_name.isidentifier()):
            raise ValueError(f"protocol_name must be None or an identifier, got "
                             f"{protocol_name!r}")
        params = tuple(parameters)
        if not params:
            raise ValueError("parameters must name at least one parameter")
        names = []
        for item in params:
            if not (isinstance(item, tuple) and len(item) == 2):
                raise ValueError(f"parameters must be (name, type) pairs, got {item!r}")
            name, kind = item
            _check_key(name)
            if name in _OWN_KEYS | {"code"}:
                raise ValueError(f"parameter name {name!r} is used by the store itself")
            if kind not in _TYPES:
                raise ValueError(f"parameter {name!r}: type must be int, float, str or "
                                 f"bool, got {kind!r}")
            if name in names:
                raise ValueError(f"parameter {name!r} is named twice")
            names.append(name)
        self.model = model
        self.parameters = params
        self.names = tuple(names)
        self.key_includes_model = bool(key_includes_model)
        self.code = code
        self.protocol_name = protocol_name

    def __repr__(self):
        params = ", ".join(f"({n!r}, {k.__name__})" for n, k in self.parameters)
        extra = "" if self.key_includes_model else ", key_includes_model=False"
        if self.code is not None:
            extra += f", code={self.code!r}"
        if self.protocol_name is not None:
            extra += f", protocol_name={self.protocol_name!r}"
        return f"TaskSchema({self.model!r}, [{params}]{extra})"

    def __eq__(self, other):
        return (isinstance(other, TaskSchema) and self.model == other.model
                and self.parameters == other.parameters
                and self.key_includes_model == other.key_includes_model
                and self.code == other.code and self.protocol_name == other.protocol_name)

    def __hash__(self):
        return hash((self.model, self.parameters, self.key_includes_model, self.code,
                     self.protocol_name))

    def code_version(self):
        """The code part of this model's task keys: ``code``, else :func:`code_version`."""
        return self.code if self.code is not None else code_version()

    def current(self, row):
        """Whether ``row`` (a dict with ``version``) was computed by this model's current
        code: written by asestiff at or after :meth:`code_version` (a model's code only
        moves forward)."""
        return minor_version(row.get("version", "0.0")) >= minor_version(self.code_version())

    def typed(self, params):
        """Validated, typed copy of a task's ``params`` (parameters and ``protocol``)."""
        if not isinstance(params, dict):
            raise ValueError(f"params must be a dict, got {type(params).__name__}")
        missing = [k for k in self.names if k not in params]
        if missing:
            raise ValueError(f"params lacks {missing} (the {self.model} schema: "
                             f"{list(self.names)})")
        unknown = sorted(set(params) - set(self.names) - {"protocol"})
        if unknown:
            raise ValueError(f"params has unknown keys {unknown}; protocol parameters go in "
                             "params['protocol']")
        out = {}
        for name, kind in self.parameters:
            value = params[name]
            if isinstance(value, np.generic):
                value = value.item()
            if kind is bool:
                ok = isinstance(value, bool)
            elif kind is str:
                ok = isinstance(value, str)
            elif isinstance(value, bool):
                ok = False
            elif kind is int:
                ok = isinstance(value, numbers.Integral)
            else:
                ok = isinstance(value, numbers.Real)
            if not ok:
                raise ValueError(f"{name} must be {_TYPES[kind]}, got {value!r}")
            if kind is float:
                value = _canonical(float(value), name)
            elif kind is str:
                value = _scalar(value, name)
            else:
                value = kind(value)
            out[name] = value
        protocol = params.get("protocol") or {}
        if not isinstance(protocol, dict):
            raise ValueError(f"protocol must be a dict, got {type(protocol).__name__}")
        clash = sorted(set(protocol) & set(self.names))
        if clash:
            raise ValueError(f"protocol must not set the task parameters {clash}")
        out["protocol"] = _canonical(protocol, "protocol")
        return out

    def key(self, params, code=_CURRENT):
        """:func:`task_key` of ``params`` under this schema (``code`` as there)."""
        return task_key(params, code=code, schema=self)

    def kwargs(self, params):
        """The task function's keyword arguments: the parameters, then the protocol."""
        out = {name: params[name] for name in self.names}
        out.update(params.get("protocol") or {})
        return out

    def describe(self, params):
        """``'dim=2, n=30, ..., d_eps=-0.01'`` for messages."""
        text = ", ".join(f"{name}={params[name]}" for name in self.names)
        protocol = params.get("protocol") or {}
        if protocol:
            text += ", " + ", ".join(f"{k}={v!r}" for k, v in protocol.items())
        return text


# -- the default schema and the compatibility names ----------------------------------

#: The schema of ``schema=None`` (:func:`set_default_schema`), and the names that
#: :func:`register_schema` gave schemas as attributes of this module.
_DEFAULT_SCHEMA = None
_SCHEMA_NAMES = {}


def set_default_schema(schema):
    """Make ``schema`` (a :class:`TaskSchema`) the one of every ``schema=None`` below.

    The protocols set it when they register their tasks
    (:func:`asestiff.protocols.tasks.register`): the rope model's compression task,
    whose callers predate schemas. The store itself names no model.
    """
    global _DEFAULT_SCHEMA
    if not isinstance(schema, TaskSchema):
        raise ValueError(f"schema must be a TaskSchema, got {schema!r}")
    _DEFAULT_SCHEMA = schema


def default_schema():
    """The schema of ``schema=None`` (:func:`set_default_schema`); ``ValueError`` if none."""
    if _DEFAULT_SCHEMA is None:
        raise ValueError("no default task schema is registered (import asestiff.protocols, "
                         "or pass schema=)")
    return _DEFAULT_SCHEMA


def _schema(schema):
    return default_schema() if schema is None else schema


def register_schema(name, schema):
    """Make ``schema`` readable as ``asestiff.store.<name>`` (compatibility names such as
    ``ROPE_SCHEMA``, registered by the protocols that declare the schemas)."""
    if not (isinstance(name, str) and name.isidentifier() and name.isupper()):
        raise ValueError(f"name must be an upper-case identifier, got {name!r}")
    if not isinstance(schema, TaskSchema):
        raise ValueError(f"schema must be a TaskSchema, got {schema!r}")
    if name in globals():
        raise ValueError(f"asestiff.store.{name} exists already")
    _SCHEMA_NAMES[name] = schema


def __getattr__(name):
    # The compatibility names: registered schemas, and PARAMETER_KEYS, the default
    # schema's parameter names (the rope model's, as before schemas).
    if name in _SCHEMA_NAMES:
        return _SCHEMA_NAMES[name]
    if name == "PARAMETER_KEYS" and _DEFAULT_SCHEMA is not None:
        return _DEFAULT_SCHEMA.names
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# -- backends ---------------------------------------------------------------------------

class StoreIOError(OSError):
    """A results database that cannot be read or written now.

    The one error type of a failed read or write for every backend: a disk that
    is full, permissions that changed, a PostgreSQL server that is down or
    unreachable. The backend's own exception (``OSError``, ``sqlite3.Error``,
    ``psycopg2.Error``) is ``__cause__``; the message is one line, names the
    database (a server by host and port) and never shows a password. An
    ``OSError``, so that code which caught the backend's ``OSError`` still does.
    """


#: Seconds that a PostgreSQL connection attempt may take (libpq's
#: ``connect_timeout``) unless the URL or ``PGCONNECT_TIMEOUT`` says otherwise:
#: without it, a host that drops packets would hang the up-front check.
_CONNECT_TIMEOUT = 10

#: Name of the unique index on the task key that asestiff adds to a PostgreSQL store.
_TASK_INDEX = "asestiff_task_key"

def _lock_key(name):
    """A 64-bit PostgreSQL advisory lock key (advisory locks are per database)."""
    return int.from_bytes(hashlib.sha1(name.encode()).digest()[:8], "big", signed=True)


#: Serialises the creation of ase.db's tables and of :data:`_TASK_INDEX` by
#: concurrent first writers.
_SETUP_LOCK = _lock_key("asestiff.store tables")

#: Serialises asestiff's writes into one PostgreSQL database: ase-db-backends takes
#: a new row's id as the id sequence's ``last_value``, which is the latest id that
#: *any* session drew, so two concurrent inserts would file their key-value pairs
#: under one row (or fail on a foreign key). Held to the end of each write's
#: transaction, it also makes the check and the insert of a unique write atomic.
_WRITE_LOCK = _lock_key("asestiff.store writes")


def display_url(url):
    """``url`` fit for a message: the password of a server URL replaced by ``***``.

    Accepts a path, a URL or an open ase.db Database (shown by its file name or
    URL). A path or a URL without a password is returned as it is.
    """
    text = _url_text(url)
    parts = urlsplit(text) if "://" in text else None
    if parts is None:
        return text
    netloc = parts.netloc
    if parts.password is not None:
        userinfo, _, hostport = netloc.rpartition("@")
        netloc = f"{userinfo.partition(':')[0]}:***@{hostport}"
    query = "&".join(f"{k}=***" if k == "password" else f"{k}={v}"
                     for k, v in parse_qsl(parts.query, keep_blank_values=True))
    return urlunsplit((parts.scheme, netloc, parts.path, query, parts.fragment))


def _url_text(url):
    """The path or URL of ``url`` (a string, path-like or open Database) as a string."""
    if isinstance(url, ase.db.core.Database):
        return str(url.filename)
    return os.fspath(url)


def _passwords(url):
    """The password strings of a server URL (as written and decoded), longest first."""
    parts = urlsplit(_url_text(url))
    found = {dict(parse_qsl(parts.query)).get("password")}
    if parts.password:
        found |= {parts.password, unquote(parts.password)}
    return sorted((p for p in found if p), key=len, reverse=True)


def _one_line(exc, url):
    """The text of ``exc`` as one line, with any password of ``url`` replaced by ``***``."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    for secret in _passwords(url):
        text = text.replace(secret, "***")
    return text


class Backend:
    """What asestiff needs of one kind of ``ase.db`` database: the plug-in interface.

    The store's public functions (:func:`open_store`, :func:`check_store`,
    :func:`done_keys`, :func:`write_result`, :func:`read_rows`, ...) find the
    backend of a database in :data:`BACKENDS` and call these methods; rows and
    task keys are the same for every backend. This base class is the plain
    ``ase.db`` file (JSON, and any other type that ``ase.db.connect`` opens):
    a unique write checks just before writing, which leaves a narrow race.
    Subclasses override what their kind does better.
    """

    def __repr__(self):
        return f"{type(self).__name__}()"

    def claims_url(self, url):
        """Whether this backend serves the path or URL ``url`` (a string)."""
        return "://" not in url

    def claims(self, db):
        """Whether this backend serves the open Database ``db``."""
        return True

    def errors(self):
        """The exceptions of this kind that mean "cannot be read or written now"."""
        return (OSError,)

    def label(self, url):
        """The database as messages name it (no password)."""
        return repr(display_url(url))

    def check(self, url, write):
        """Raise :class:`StoreError` for what is wrong before connecting (local files:
        the folder exists and is writable, the file exists when only read)."""
        if _local_path(url) is not None:
            _check_local_file(os.fspath(url), write)

    def open(self, url):
        """Open (or create) the database; return the ase.db Database."""
        return ase.db.connect(url)

    def unreadable(self, url, exc):
        """The :class:`StoreError` message for ``exc`` raised while first opening ``url``."""
        return (f"{display_url(url)!r} cannot be read as an ase.db database "
                f"({type(exc).__name__}: {_one_line(exc, url)})")

    def session(self, db):
        """Context manager: one connection for many reads, unless one is open already."""
        if getattr(db, "connection", None) is not None:
            return nullcontext()
        return db

    def write(self, db, atoms, kvp, data, unique):
        """Write one row; with ``unique``, only if no row has its task key (the row id,
        or None when the task is stored)."""
        if unique and db.count(task=kvp["task"]):
            return None
        return db.write(atoms, key_value_pairs=kvp, data=data)


class SQLiteBackend(Backend):
    """``ase.db`` SQLite files (``*.db``): the check and the insert of a unique write
    are one ``BEGIN IMMEDIATE`` transaction (SQLite's own lock, released by the OS if
    the process dies), and the tables of a new file are created under that lock.
    Files are used without ase.db's ``.lock`` file (SQLite locks by itself; a lock
    file left behind by a killed process would block every later write)."""

    def claims(self, db):
        from ase.db.sqlite import SQLite3Database

        return isinstance(db, SQLite3Database)

    def errors(self):
        return (OSError, sqlite3.Error)

    def open(self, url):
        db = ase.db.connect(url)
        if not self.claims(db):           # another file type (e.g. .json)
            return db
        db.lock = None
        path = db.filename
        if path != ":memory:" and (not os.path.exists(path) or os.path.getsize(path) == 0):
            _create_tables(db)
        elif path != ":memory:":
            _check_ase_sqlite(path, url)
        return db

    def write(self, db, atoms, kvp, data, unique):
        key = kvp["task"]
        if not unique:
            return db.write(atoms, key_value_pairs=kvp, data=data)
        if db.count(task=key):          # also creates the tables of a new SQLite file
            return None
        own = db.connection is None
        with (db if own else nullcontext()):
            con = db.connection
            if not con.in_transaction:
                # Takes SQLite's write lock now (waiting up to ase's 20 s busy
                # timeout): between here and the commit no other writer can insert.
                con.execute("BEGIN IMMEDIATE")
            if db.count(task=key):
                return None
            return db.write(atoms, key_value_pairs=kvp, data=data)


class PostgreSQLBackend(Backend):
    """PostgreSQL through ``ase-db-backends`` (``pip install -e ".[postgres]"``), for
    URLs ``postgresql://user:password@host:port/dbname``.

    Every task key is unique in the database: asestiff adds the unique index
    :data:`_TASK_INDEX` on the ``task`` values of ase.db's ``text_key_values``
    table, so a second writer of a task gets PostgreSQL's unique violation
    (taken as "stored already") instead of a second row. The tables and the
    index are created under a PostgreSQL advisory lock, so that two sweeps that
    start at once on a new database do not both create them, and each write
    (its check and its insert) holds another one (:data:`_WRITE_LOCK`: without
    it, ase-db-backends would file two concurrent rows' key-value pairs under
    one of them). Writers other than asestiff's (``ase db --insert-into``) do
    not take it: let them write only while no sweep does. A database that
    already holds duplicate rows of a task (written by asestiff <= 0.8) keeps
    them and gets no index, with a ``RuntimeWarning``; writes are then checked
    just before writing, as for :class:`Backend`.
    """

    schemes = ("postgresql", "postgres")

    def claims_url(self, url):
        return urlsplit(url).scheme in self.schemes

    def claims(self, db):
        try:
            from ase_db_backends.postgresql import PostgreSQLDatabase
        except ImportError:
            return False
        return isinstance(db, PostgreSQLDatabase)

    def errors(self):
        try:
            import psycopg2
        except ImportError:             # then nothing of psycopg2 can be raised
            return (OSError,)
        return (OSError, psycopg2.Error)

    def address(self, url):
        """``(host, port, dbname, user)`` of ``url`` as libpq reads it (defaults:
        ``PGHOST`` or the local socket, ``PGPORT`` or 5432, ``PGDATABASE``, ``PGUSER``)."""
        parts = urlsplit(_url_text(url))
        query = dict(parse_qsl(parts.query))
        host = parts.hostname or query.get("host") or os.environ.get("PGHOST") or "local socket"
        port = parts.port or query.get("port") or os.environ.get("PGPORT") or 5432
        dbname = unquote(parts.path.lstrip("/")) or query.get("dbname") or os.environ.get(
            "PGDATABASE") or "(default)"
        user = (unquote(parts.username) if parts.username else None) or query.get(
            "user") or os.environ.get("PGUSER") or "(default)"
        return host, port, dbname, user

    def label(self, url):
        host, port, dbname, user = self.address(url)
        return f"PostgreSQL database {dbname!r} at {host}:{port} (user {user!r})"

    def check(self, url, write):
        url = os.fspath(url)
        try:
            self.address(url)             # a port that is not a number raises here
        except ValueError as exc:
            raise StoreError(f"{display_url(url)!r} is not a valid PostgreSQL URL "
                             f"({_one_line(exc, url)}); the form is "
                             "postgresql://user:password@host:port/dbname") from None
        try:
            import ase_db_backends.postgresql  # noqa: F401  (imports psycopg2 too)
        except ImportError as exc:
            raise StoreError(f"a PostgreSQL database needs ase-db-backends and psycopg2 "
                             f"({exc}): pip install -e \".[postgres]\"") from None

    def unreadable(self, url, exc):
        import psycopg2

        host, port, dbname, user = self.address(url)
        if isinstance(exc, psycopg2.OperationalError):
            return (f"cannot connect to the PostgreSQL server at {host}:{port} (database "
                    f"{dbname!r}, user {user!r}): {_one_line(exc, url)}")
        return f"cannot use the {self.label(url)}: {type(exc).__name__}: {_one_line(exc, url)}"

    def open(self, url):
        url = _with_connect_timeout(url)
        db = ase.db.connect(url, type="postgresql")
        self._set_up(db)
        return db

    def _set_up(self, db):
        """Create ase.db's tables and the unique task index, one process at a time.

        ase.db looks for its tables and creates them if missing; two processes
        doing so at once on a new database collide (``UniqueViolation`` on
        ``pg_type_typname_nsp_index``). The advisory lock, held by a connection
        of its own, makes the second wait and then find them.
        """
        import psycopg2

        con = psycopg2.connect(db.filename)
        try:
            con.autocommit = True
            with con.cursor() as cur:
                cur.execute("SELECT pg_advisory_lock(%s)", (_SETUP_LOCK,))
                db.count()                # ase.db creates its tables (its own connection)
                self._ensure_index(cur, db)
        finally:
            con.close()                   # also releases the advisory lock

    def _ensure_index(self, cur, db):
        cur.execute("SELECT 1 FROM pg_indexes WHERE indexname = %s "
                    "AND schemaname = current_schema()", (_TASK_INDEX,))
        if cur.fetchone():
            return
        from psycopg2 import errors

        try:
            cur.execute(f"CREATE UNIQUE INDEX {_TASK_INDEX} ON text_key_values (value) "
                        "WHERE key = 'task'")
        except (errors.UniqueViolation, errors.InsufficientPrivilege) as exc:
            reason = ("it holds several rows of one task (see asestiff.store.unique_rows)"
                      if isinstance(exc, errors.UniqueViolation)
                      else "this user may not create indexes")
            warnings.warn(f"{self.label(db)}: no unique index on the task key, {reason}; "
                          "two sweeps writing at once may store a task twice",
                          RuntimeWarning, stacklevel=4)

    def session(self, db):
        if getattr(db, "connection", None) is not None:
            return nullcontext()
        return _pg_transaction(db)

    def write(self, db, atoms, kvp, data, unique):
        from psycopg2 import errors

        try:
            with self.session(db):
                cur = db.connection.cursor()
                cur.execute("SELECT pg_advisory_xact_lock(%s)", (_WRITE_LOCK,))
                if unique and db.count(task=kvp["task"]):
                    return None
                return db.write(atoms, key_value_pairs=kvp, data=data)
        except errors.UniqueViolation as exc:
            # A writer that does not take the lock (asestiff <= 0.8, or within a
            # transaction of the caller's) stored this task first: the index refuses
            # the second row.
            if exc.diag.constraint_name != _TASK_INDEX:
                raise
            return None


@contextmanager
def _pg_transaction(db):
    """One PostgreSQL connection and transaction for the block, committed at its end.

    ``with db:`` would do this, but ase-db-backends' connection wrapper has no
    ``rollback``, so an error inside it raises ``AttributeError`` instead and
    leaves ``db`` holding a dead connection. Here a failed block closes the
    connection uncommitted (PostgreSQL rolls it back) and ``db`` is left clean.
    """
    con = db._connect()
    db.connection = con           # ase's backends use an open db.connection when set
    db.change_count = 0
    try:
        yield
        con.commit()
    finally:
        db.connection = None
        con.close()


def _with_connect_timeout(url):
    """``url`` with ``connect_timeout`` (:data:`_CONNECT_TIMEOUT`) unless it or the
    environment sets one."""
    parts = urlsplit(url)
    if "PGCONNECT_TIMEOUT" in os.environ or "connect_timeout" in dict(parse_qsl(parts.query)):
        return url
    query = "&".join(q for q in (parts.query, f"connect_timeout={_CONNECT_TIMEOUT}") if q)
    return urlunsplit((parts.scheme, parts.netloc, parts.path, query, parts.fragment))


#: The backends, in the order they are asked (:func:`backend`): the first that
#: claims a URL or an open Database serves it; the plain file backend claims the rest.
BACKENDS = (PostgreSQLBackend(), SQLiteBackend(), Backend())


def backend(db):
    """The :class:`Backend` of ``db`` (a path, a URL or an open ase.db Database)."""
    if isinstance(db, ase.db.core.Database):
        return next(b for b in BACKENDS if b.claims(db))
    url = os.fspath(db)
    return next((b for b in BACKENDS if b.claims_url(url)), BACKENDS[-1])


@contextmanager
def _io_errors(db, action):
    """Raise the backend's errors within the block as :class:`StoreIOError`:
    ``cannot <action> <database>: <Error>: <text>`` (one line, no password)."""
    kind = backend(db)
    try:
        yield
    except StoreIOError:
        raise
    except kind.errors() as exc:
        raise StoreIOError(f"cannot {action} {kind.label(db)}: {type(exc).__name__}: "
                           f"{_one_line(exc, db)}") from exc


# -- opening ------------------------------------------------------------------------

def open_store(url):
    """Open (or create) a results database through its :class:`Backend`.

    Parameters
    ----------
    url : str or path-like
        Any ``ase.db`` name: a path (``.db`` → SQLite, ``.json`` → JSON) or a
        server URL (``postgresql://user:password@host:port/dbname``, with
        ``pip install -e ".[postgres]"``).

    Raises
    ------
    StoreError
        The path names an existing SQLite file that is not an ``ase.db``
        database (another program's: it lacks ase.db's tables). ase.db would
        add its tables to it; only its schema is read, and the file is left as
        it was (:func:`_check_ase_sqlite`).
    StoreIOError
        The database cannot be opened now (its ``__cause__`` says why: a file
        that is not SQLite, a server that does not answer).

    SQLite databases are used without ase.db's ``.lock`` file; a new PostgreSQL
    database gets its tables and the unique task index (module docstring).
    """
    url = os.fspath(url)
    with _io_errors(url, "open"):
        return backend(url).open(url)


#: The tables of every ``ase.db`` SQLite file that ase can still read (format version
#: >= 5; :data:`ase.db.sqlite.init_statements`).
_ASE_TABLES = frozenset({"systems", "species", "keys", "text_key_values",
                         "number_key_values", "information"})


def _check_ase_sqlite(path, shown):
    """Raise :class:`StoreError` (naming the file as ``shown``) unless the existing,
    non-empty SQLite file ``path`` holds ase.db's tables.

    Reads only the schema, through a connection of its own that writes nothing
    (the file's bytes and modification time stay as they were): ase.db itself
    would create its tables in any SQLite file that lacks them, e.g. another
    program's. A file that is not SQLite at all raises ``sqlite3.DatabaseError``
    here (:func:`check_store` says so).
    """
    con = sqlite3.connect(path, timeout=20)
    try:
        tables = {name for (name,) in con.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table'")}
    finally:
        con.close()
    missing = _ASE_TABLES - tables
    if missing:
        found = sorted(tables - {"sqlite_sequence"})
        if tables & _ASE_TABLES:
            detail = f"ase.db's tables {', '.join(sorted(missing))} are missing"
        elif found:
            detail = "its tables: " + ", ".join(found[:6]) + (", ..." if len(found) > 6 else "")
        else:
            detail = "no tables"
        raise StoreError(f"{shown!r} is an SQLite file but not an ase.db database ({detail}; "
                         "another program's?): left unchanged; give another file name")


def _create_tables(db):
    """Create the tables of a new SQLite file while holding SQLite's write lock.

    ase.db looks for its tables and then creates them; two processes creating
    one file at once race on that ("table systems already exists", or a
    half-made file read as an old format). Under ``BEGIN IMMEDIATE`` the second
    waits for the first, then finds the tables.
    """
    with db:
        db.connection.execute("BEGIN IMMEDIATE")
        db.count()


def _store(db):
    """An open database from a URL/path or an already-open database."""
    if isinstance(db, ase.db.core.Database):
        return db
    return open_store(db)


def _session(db):
    """One connection for many reads (~4x faster for SQLite), unless the caller
    already holds one (ase's SQLite backend cannot nest them)."""
    return backend(db).session(db)


def _local_path(url):
    """The file of a local database URL, or None for a server URL."""
    url = _url_text(url)
    return None if "://" in url else url


#: What ase.db and the drivers raise for a file that is not a database of theirs.
_READ_ERRORS = (sqlite3.DatabaseError, OSError, ValueError, KeyError, IndexError,
                json.JSONDecodeError)


def _check_local_file(path, write):
    """The checks of :func:`check_store` that need no open database, for a local file."""
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise StoreError(f"{path!r} is a directory, not a database file")
    if not os.path.isdir(folder):
        raise StoreError(f"{path!r}: the directory {folder!r} does not exist")
    exists = os.path.exists(path)
    if not write and not exists:
        raise StoreError(f"no such database {path!r}")
    if write and not os.access(folder, os.W_OK | os.X_OK):
        raise StoreError(f"{path!r}: the directory {folder!r} is not writable (the "
                         "database and its journal are written there)")
    if write and exists and not os.access(path, os.W_OK):
        raise StoreError(f"{path!r} is not writable")


def check_store(url, *, write=True):
    """Open a results database now, or raise :class:`StoreError` saying why not.

    What can be known before any work is checked. A local file: the folder
    exists (and, with ``write``, is writable: SQLite needs to create a journal
    next to the file), the file is readable as an ``ase.db`` database of its
    type (not a truncated or foreign file; an SQLite file without ase.db's
    tables, such as another program's, is refused and left as it was), and,
    without ``write``, that it exists. A PostgreSQL URL: the URL is well formed,
    the backend is installed, and the server takes a connection (a server that
    is down or unreachable is named by host and port, never with the URL's
    password).

    Parameters
    ----------
    url : str or path-like
        As for :func:`open_store`.
    write : bool
        Rows will be written (a sweep) rather than only read (plotting).

    Returns
    -------
    ase.db Database
        The open database.
    """
    if isinstance(url, ase.db.core.Database):
        return url
    if not isinstance(url, (str, os.PathLike)) or not os.fspath(url):
        raise StoreError(f"{url!r} is not a database path or URL")
    url = os.fspath(url)
    kind = backend(url)
    kind.check(url, write)
    try:
        db = kind.open(url)
        db.count()                       # reads the schema: fails for a non-ase.db file
    except StoreError:
        raise
    except _READ_ERRORS + (UnknownFileTypeError,) + kind.errors() as exc:
        raise StoreError(kind.unreadable(url, exc)) from exc
    return db


# -- task keys ------------------------------------------------------------------

def canonical_json(value):
    """Canonical JSON text of ``value``: sorted keys, no spaces, floats by ``repr``.

    Floats are first rounded to 12 significant digits; numpy scalars count as
    the Python scalars of the same value, tuples as lists.
    """
    return json.dumps(_canonical(value, "value"), sort_keys=True, separators=(",", ":"),
                      allow_nan=False)


def minor_version(version):
    """``(major, minor)`` ints of a version string (``'0.5.1'`` → ``(0, 5)``); ``(0, 0)``
    for one that is not a version (rows asestiff did not write)."""
    match = re.match(r"(\d+)\.(\d+)", str(version))
    return (int(match[1]), int(match[2])) if match else (0, 0)


def code_version():
    """The code part of a task key: asestiff's major.minor version, e.g. ``'0.3'``.

    Minor versions are where defaults or algorithms change results (see the
    changelog in README.md); patch versions do not. A sweep therefore reuses
    rows written by the same major.minor and recomputes the others.
    """

    return ".".join(str(_version.__version__).split(".")[:2])


def task_key(params, code=_CURRENT, *, schema=None):
    """Stable short identifier of one task.

    Parameters
    ----------
    params : dict
        The schema's parameters (e.g. ``dim, n, phi0, lambda_c, seed``)
        and optionally ``protocol`` (a dict of the protocol's keyword
        arguments; missing or None means ``{}``). Other keys are an error, so
        that results never leak into the key.
    code : str or None, optional
        The code version the result depends on; default the schema's
        (:meth:`TaskSchema.code_version`: its pinned ``code``, else
        :func:`code_version`; what a sweep of this installation uses). ``None`` gives the key
        without it, as written by asestiff ≤ 0.2 (those rows are kept but not
        resumed by later versions: their algorithms differ).
    schema : TaskSchema, optional
        The task's schema; default :func:`default_schema` (the rope model's
        compression task).

    Returns
    -------
    str
        The first 16 hex digits of the SHA-1 of :func:`canonical_json` of the
        typed parameters (ints as ints, floats rounded to 12 significant digits),
        the code version, (unless the schema says otherwise, as the rope
        schema does) the model name and (where the schema has one) the protocol
        name. Independent of dict order, of int-versus-float for float
        parameters, and of numpy-versus-Python scalars. A digest that reads as a number (all decimal digits, or like
        ``81167963491e1222``) gets the prefix ``'t'``: ase.db refuses to store
        such strings as text.
    """
    schema = _schema(schema)
    typed = schema.typed(params)
    if code is _CURRENT:
        code = schema.code_version()
    if code is not None:
        if not isinstance(code, str) or not code:
            raise ValueError(f"code must be a version string or None, got {code!r}")
        typed["code"] = code
    if schema.key_includes_model:
        typed["model"] = schema.model
    if schema.protocol_name is not None:
        typed["protocol_name"] = schema.protocol_name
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
