"""Backends: the kinds of ``ase.db`` database, opening and checking a store, its errors.

Part of :mod:`asestiff.store` (see its docstring, "Backends", "One row per task"
and "Failures"): :class:`Backend` and its SQLite and PostgreSQL subclasses
(:data:`BACKENDS`), :func:`open_store`, :func:`check_store`, :class:`StoreError`,
:class:`StoreIOError` and :func:`display_url`. Knows no model and no task.
"""

import hashlib
import json
import os
import sqlite3
import warnings
from contextlib import contextmanager, nullcontext
from urllib.parse import parse_qsl, unquote, urlsplit, urlunsplit

import ase.db
from ase.io.formats import UnknownFileTypeError


class StoreError(ValueError):
    """A results database that cannot be used: missing folder, not writable, not ase.db."""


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
