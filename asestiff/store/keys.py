"""Task keys and task schemas: which parameters define a task, and its key.

Part of :mod:`asestiff.store` (see its docstring, "Task schemas" and "Schema of
a row"): the key and value rules of a row, :class:`TaskSchema`, the default
schema and the compatibility names, :func:`canonical_json`, the version helpers
and :func:`task_key`. Knows no model and no backend.
"""

import hashlib
import json
import math
import numbers
import re
import sys

import ase.db
import numpy as np
from ase.db.core import reserved_keys as _ase_reserved_keys
from ase.formula import Formula

from .. import _version

#: Keys a result may not use: ase.db's reserved names, plus the names that a
#: selection maps to system columns (``db.select(volume=...)`` compares the
#: cell volume, not a key-value pair), plus the ones this module writes itself
#: (``task``, ``protocol``, ``version``, ``model``, ``protocol_name`` are set by
#: :func:`write_result`).
RESERVED_KEYS = frozenset(_ase_reserved_keys) | {"volume", "mass", "charge"}

#: Key-value pairs that the store writes itself.
_OWN_KEYS = frozenset({"task", "protocol", "version", "model", "protocol_name"})

#: Floats in task keys are rounded to this many significant digits first, so that
#: a parameter computed as 0.1 + 0.2 names the same task as 0.3.
_KEY_DIGITS = 12


_CURRENT = object()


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
    # the names of this module and of the package that re-exports it
    if name in globals() or name in vars(sys.modules[__package__]):
        raise ValueError(f"asestiff.store.{name} exists already")
    _SCHEMA_NAMES[name] = schema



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
