"""Task specs: the task of one (model, protocol), declared beside its protocol.

A :class:`TaskSpec` names a model, a protocol and the protocol's task function
(``task(**parameters, **protocol) → {'atoms', 'key_value_pairs', 'data'}``), and
says which of the function's parameters define a task (the rest are protocol
keyword arguments). Names, defaults and, where it can, types are read from the
function's signature (:func:`inspect.signature`), so they are written once, in
the function. Its :attr:`TaskSpec.schema` is the :class:`asestiff.store.TaskSchema`
that the store and :class:`~asestiff.protocols.sweep.SweepRunner` see: the store
knows no model, only the schemas handed to it.

The specs of this package, each declared next to its task function and
registered here (:func:`register`, :func:`get`, :func:`registered`):

``('rope', 'compression')``
    :data:`asestiff.protocols.compression.ROPE_COMPRESSION`,
    :func:`~asestiff.protocols.compression.run_sample`; the store's default schema
    and ``asestiff.store.ROPE_SCHEMA``.
``('fiber', 'rheology')``
    :data:`asestiff.protocols.rheology.FIBER_RHEOLOGY`,
    :func:`~asestiff.protocols.rheology.run_rheology`;
    ``asestiff.store.FIBER_SCHEMA``.

Their protocol names are *implied* (``implied_protocol=True``): they are each
model's first protocol, their task keys and rows predate protocol names, and
they stay as they were. Any other protocol's spec hashes its protocol name into
its task keys and writes it to its rows (``protocol_name``), so that its rows
never mix with another protocol's of the same model and parameters.

Adding a protocol: write its task function, declare
``MY_TASK = tasks.register(TaskSpec('fiber', 'creep', run_creep, [...]))`` beside
it, and sweep it with :class:`~asestiff.protocols.sweep.ProductSweep` (or a
thin subclass, as :class:`~asestiff.PhaseDiagram` and
:class:`~asestiff.RheologySweep` are) or any :class:`SweepRunner`.
"""

import importlib
import inspect
import json

from .. import store

__all__ = ["TaskSpec", "register", "get", "registered"]

#: Parameters a task function may take that the sweep runner passes itself
#: (:mod:`asestiff.protocols.sweep`): never task parameters, nor protocol options.
RUNNER_PARAMETERS = ("checkpoint", "progress")

_KINDS = (bool, int, float, str)


class TaskSpec:
    """The task of one (model, protocol): its function, parameters, defaults and schema.

    Parameters
    ----------
    model : str
        Model name (an identifier), as :class:`asestiff.store.TaskSchema`'s.
    protocol : str
        Protocol name (an identifier).
    function : callable
        The task function. A sweep calls the function bound to its module's
        name *when it runs* (:attr:`function`), so that a module attribute
        replaced later (tests, plug-ins) is what runs.
    parameters : sequence of str or (str, type)
        The function's parameters that define a task, in the order of the
        rows' key-value pairs. A bare name takes its type from the function's
        annotation, else from the type of its default (``lambda_c=1.0`` is a
        float); each name must be a parameter of the function, and every
        parameter of the function without a default must be named.
    implied_protocol : bool
        The model's first protocol, whose keys and rows predate protocol names:
        the protocol name is left out of the key and the rows (the schema's
        ``protocol_name`` is None). Default False: hashed and written.
    key_includes_model, code
        As for :class:`asestiff.store.TaskSchema`.
    rows_without_model : bool
        Rows without a ``model`` key (asestiff ≤ 0.3) are this spec's rows
        (:meth:`matches`); only the rope model's.

    Attributes
    ----------
    schema : asestiff.store.TaskSchema
        What the store and the runner see.
    names : tuple of str
        The task parameters.
    defaults : dict
        The task parameters' defaults in the function's signature.
    options : dict
        The function's other parameters with a default, by name (the protocol
        keyword arguments it names; the runner's ``checkpoint`` and ``progress``
        are not among them).
    """

    def __init__(self, model, protocol, function, parameters, *, implied_protocol=False,
                 key_includes_model=True, code=None, rows_without_model=False):
        if not isinstance(protocol, str) or not protocol.isidentifier():
            raise ValueError(f"protocol must be an identifier, got {protocol!r}")
        if not callable(function):
            raise ValueError(f"function must be callable, got {function!r}")
        try:
            signature = inspect.signature(function)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"function {function!r} has no signature: {exc}") from None
        named = {p.name: p for p in signature.parameters.values()
                 if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
        typed = []
        for item in parameters:
            name, kind = (item, None) if isinstance(item, str) else item
            if name not in named or name in RUNNER_PARAMETERS:
                raise ValueError(f"parameter {name!r} is not a keyword parameter of "
                                 f"{_qualname(function)}{signature}")
            typed.append((name, _kind(kind, named[name], function)))
        names = [name for name, _ in typed]
        required = [name for name, p in named.items() if p.default is p.empty
                    and name not in names]
        if required:
            raise ValueError(f"{_qualname(function)} requires {required}, which are not "
                             f"task parameters {names}")
        self.model = model
        self.protocol = protocol
        self.implied_protocol = bool(implied_protocol)
        self.rows_without_model = bool(rows_without_model)
        self.schema = store.TaskSchema(model, typed, key_includes_model=key_includes_model,
                                       code=code,
                                       protocol_name=None if implied_protocol else protocol)
        self.names = self.schema.names
        self.defaults = {name: named[name].default for name in names
                         if named[name].default is not named[name].empty}
        self.options = {name: p.default for name, p in named.items()
                        if name not in names and name not in RUNNER_PARAMETERS
                        and p.default is not p.empty}
        self.signature = signature
        self._module = function.__module__
        self._name = function.__name__
        self._function = function

    def __repr__(self):
        params = ", ".join(f"({n!r}, {k.__name__})" for n, k in self.schema.parameters)
        implied = ", implied_protocol=True" if self.implied_protocol else ""
        return (f"TaskSpec({self.model!r}, {self.protocol!r}, {self._module}.{self._name}, "
                f"[{params}]{implied})")

    @property
    def function(self):
        """The task function now bound to its name in its module (see the class doc)."""
        module = importlib.import_module(self._module)
        return getattr(module, self._name, self._function)

    def key(self, params, code=store._CURRENT):
        """:func:`asestiff.store.task_key` of ``params`` under :attr:`schema`."""
        return store.task_key(params, code=code, schema=self.schema)

    def params(self, protocol=None, **values):
        """A task's ``params`` dict: the task parameters (a missing one takes its default
        in the function's signature), in :attr:`names` order, and ``protocol``."""
        unknown = sorted(set(values) - set(self.names))
        if unknown:
            raise ValueError(f"{unknown} are not parameters of the {self.model} "
                             f"{self.protocol} task {list(self.names)}; protocol options "
                             "go in protocol=")
        values = dict(self.defaults, **values)
        missing = [name for name in self.names if name not in values]
        if missing:
            raise ValueError(f"the {self.model} {self.protocol} task needs {missing}")
        out = {name: values[name] for name in self.names}
        out["protocol"] = dict(protocol or {})
        return out

    def row_params(self, row):
        """The ``params`` of a stored row (a dict of key-value pairs), as written."""
        params = {name: row[name] for name in self.names}
        params["protocol"] = json.loads(row.get("protocol") or "{}")
        return params

    def matches(self, row):
        """Whether ``row`` (a dict of key-value pairs) is a row of this spec's tasks:
        of its model and protocol, with a task key and every task parameter."""
        model = row.get("model", self.model if self.rows_without_model else None)
        return (model == self.model and row.get("protocol_name") == self.schema.protocol_name
                and "task" in row and all(name in row for name in self.names))


def _qualname(function):
    return getattr(function, "__qualname__", repr(function))


def _kind(kind, parameter, function):
    """The type of a task parameter: given, annotated, or that of its default."""
    if kind is None and parameter.annotation in _KINDS:
        kind = parameter.annotation
    if kind is None and parameter.default is not parameter.empty:
        kind = next((k for k in _KINDS if type(parameter.default) is k), None)
    if kind is None:
        raise ValueError(f"parameter {parameter.name!r} of {_qualname(function)}: give its "
                         "type ((name, type)), annotate it, or give it a default")
    return kind


#: The registered specs by (model, protocol).
_REGISTRY = {}


def register(spec, *, store_name=None, default=False):
    """Register ``spec`` under (model, protocol) and return it.

    ``store_name`` makes its schema readable as ``asestiff.store.<store_name>``
    (:func:`asestiff.store.register_schema`); ``default`` makes it the store's
    default schema (:func:`asestiff.store.set_default_schema`). Registering a
    second, different spec under the same (model, protocol) raises ``ValueError``.
    """
    if not isinstance(spec, TaskSpec):
        raise ValueError(f"spec must be a TaskSpec, got {spec!r}")
    key = (spec.model, spec.protocol)
    old = _REGISTRY.get(key)
    if old is not None and (old.schema != spec.schema or old._module != spec._module
                            or old._name != spec._name):
        raise ValueError(f"a task spec for {key} is registered already: {old!r}")
    if old is None and store_name is not None:
        store.register_schema(store_name, spec.schema)
    _REGISTRY[key] = spec if old is None else old
    if default:
        store.set_default_schema(_REGISTRY[key].schema)
    return _REGISTRY[key]


def get(model, protocol):
    """The spec registered for (model, protocol); ``KeyError`` naming the registered ones."""
    try:
        return _REGISTRY[(model, protocol)]
    except KeyError:
        raise KeyError(f"no task spec for ({model!r}, {protocol!r}); registered: "
                       f"{sorted(_REGISTRY)}") from None


def registered():
    """The registered specs, in registration order."""
    return tuple(_REGISTRY.values())
