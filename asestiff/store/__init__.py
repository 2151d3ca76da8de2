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

# The store is a package of three modules, re-exported here: keys (task keys and
# schemas), backends (kinds of database, opening, errors) and rows (writing,
# reading, statistics). The names are those of the one module before the split.
from . import keys
from .backends import (BACKENDS, Backend, PostgreSQLBackend, SQLiteBackend, StoreError,
                       StoreIOError, backend, check_store, display_url, open_store)
from .keys import (_SCHEMA_NAMES, RESERVED_KEYS, TaskSchema, canonical_json, code_version,
                   default_schema, register_schema, set_default_schema, task_key)
from .rows import (TIME_KEYS, done_keys, fallback_path, is_stored, merge_fallback, read_atoms,
                   read_rows, stored_versions, summary, unique_rows, write_fallback,
                   write_result)

# Public but not in __all__, as before the split.
from .keys import minor_version  # noqa: F401
from .rows import row_seconds  # noqa: F401

# Private names that other modules and the tests use: TaskSpec.key's default code
# (asestiff.protocols.tasks), a row's content and the PostgreSQL task index (tests).
from .backends import _TASK_INDEX  # noqa: F401
from .keys import _CURRENT  # noqa: F401
from .rows import _row_content  # noqa: F401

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


def __getattr__(name):
    # The compatibility names: registered schemas, and PARAMETER_KEYS, the default
    # schema's parameter names (the rope model's, as before schemas). The default
    # schema is read from its module at call time: set_default_schema rebinds it there.
    if name in _SCHEMA_NAMES:
        return _SCHEMA_NAMES[name]
    if name == "PARAMETER_KEYS" and keys._DEFAULT_SCHEMA is not None:
        return keys._DEFAULT_SCHEMA.names
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
