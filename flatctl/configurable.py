"""One rule for parameters changed after a build: the change takes effect on the next run.

Systems, costs, references, constraints, barriers, layers and cascades are :class:`Configurable`.
A class's parameters are the arguments of its constructor (its declared parameter spec), and the
constructor is the one place that coerces and checks them: assigning a parameter after
construction runs the constructor again with the other arguments as they were, so the value is
coerced and checked exactly as at construction (a bad value raises
:class:`~flatctl.errors.ConfigurationError` at the assignment, the object left as it was) and
everything derived from it (sizes, labels, private caches) is made anew. Every assignment bumps
the object's version. A built closed loop remembers the versions of every object it was built
from (:func:`stamp`); the next run compares them and rebuilds when one changed, so a parameter
set after a run is never silently ignored. Three mistakes raise instead: assigning an attribute
the object does not have (a misspelt parameter, ``layer.tau = 0.3`` on a layer without ``tau``),
assigning an attribute derived from the parameters (``box.dim``: set ``lower`` and ``upper``)
and editing a stored array in place (arrays are stored read-only).
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import numbers
from collections.abc import Iterator
from typing import Any

import numpy as np

from .errors import ConfigurationError, FlatctlError

__all__ = ["Configurable", "constructing", "real", "stamp"]


@contextlib.contextmanager
def constructing(obj: Any) -> Iterator[None]:
    """Treat assignments to ``obj`` inside the block as construction (new attributes allowed).

    Parameters
    ----------
    obj : Configurable
        The object being constructed.
    """
    depth = obj.__dict__.get("_init_depth", 0)
    object.__setattr__(obj, "_init_depth", depth + 1)
    try:
        yield
    finally:
        object.__setattr__(obj, "_init_depth", depth)


def real(owner: str, name: str, value: Any) -> float:
    """``value`` as a float, or a :class:`~flatctl.errors.ConfigurationError` naming the parameter.

    The coercion a constructor applies to a real scalar parameter (and so an assignment, which
    runs the constructor again): a real number (a NumPy scalar or 0-d array too) is accepted; a
    string, ``None``, a sequence or a complex number is refused with the class, the parameter and
    the value. Its range is the caller's to check.

    Parameters
    ----------
    owner : str
        The class's name, as the message begins.
    name : str
        The parameter's name.
    value : object
        What was given.

    Returns
    -------
    float

    Raises
    ------
    ConfigurationError
        ``value`` is not a real scalar.
    """
    if isinstance(value, numbers.Real) or (
        isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "biuf"
    ):
        return float(value)
    raise ConfigurationError(f"{owner}: {name} must be a real number, got {value!r}")


class Configurable:
    """Mixin: a constructor argument reassigned after construction is coerced and checked by the
    constructor again; every public assignment bumps :attr:`version`; public arrays are stored
    read-only.

    After construction, assigning a public attribute that is not a constructor argument raises
    :class:`~flatctl.errors.ConfigurationError`: an unknown name lists the parameters, a
    derived attribute (set by the constructor from the parameters) names them too.
    """

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        init = cls.__dict__.get("__init__")
        if init is None:
            return
        signature = inspect.signature(init)

        @functools.wraps(init)
        def wrapped(self: Any, *args: Any, **kw: Any) -> None:
            outer = not self.__dict__.get("_init_depth", 0)
            bound = signature.bind(self, *args, **kw) if outer else None
            with constructing(self):
                init(self, *args, **kw)
            if bound is not None:
                bound.apply_defaults()
                for key, value in bound.arguments.items():
                    if isinstance(value, (list, dict, np.ndarray)):  # the caller may edit it
                        bound.arguments[key] = value.copy()
                object.__setattr__(self, "_init_args", (signature, bound))

        cls.__init__ = wrapped  # type: ignore[method-assign]

    def parameters(self) -> tuple[str, ...]:
        """The names a user may reassign: the constructor's arguments (``*args`` and
        ``**kwargs`` excluded); empty for an object not made by its constructor (a cascade from
        :class:`~flatctl.engine.cascade.CascadeBuilder`)."""
        record = self.__dict__.get("_init_args")
        if record is None:
            return ()
        return tuple(
            name
            for i, (name, p) in enumerate(record[0].parameters.items())
            if i and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD) and not name.startswith("_")
        )

    def __setattr__(self, name: str, value: Any) -> None:
        if name.startswith("_"):
            object.__setattr__(self, name, value)
            return
        if self.__dict__.get("_init_depth", 0):
            if isinstance(value, np.ndarray) and value.flags.writeable:
                value = value.copy()
                value.setflags(write=False)
            object.__setattr__(self, name, value)
            object.__setattr__(self, "_version", self.__dict__.get("_version", 0) + 1)
            _EPOCH[0] += 1
            return
        params = self.parameters()
        if name not in params:
            cls = type(self).__name__
            known = name in self.__dict__ or hasattr(type(self), name)
            if not params and "_init_args" not in self.__dict__ and known:
                raise ConfigurationError(
                    f"{cls}.{name} cannot be reassigned: this {cls} was not made by its "
                    "constructor (its parameters are fixed); build a new one"
                )
            if known:
                raise ConfigurationError(
                    f"{cls}.{name} is derived from its parameters, not one of them; set one of "
                    f"{list(params)} (or build a new {cls})"
                )
            raise ConfigurationError(f"{cls} has no parameter {name!r}; its parameters: {params}")
        self._reconstruct(name, value)

    def _reconstruct(self, name: str, value: Any) -> None:
        """Run the constructor again with ``name = value`` and the other arguments as stored,
        then take the new object's attributes (the old ones are kept if it raises)."""
        signature, bound = self.__dict__["_init_args"]
        arguments = dict(bound.arguments)
        for key in arguments:
            # The arguments as given, so what the constructor derives from them (a default
            # label, a tolerance of 10 delta) is derived again, as in a fresh build; but the
            # objects it holds (constraints, a barrier, layers) stay the same objects, with
            # the parameters they have now.
            held = self.__dict__.get(key)
            if held is not None and _children(held):
                arguments[key] = held
        arguments[name] = value
        call = inspect.BoundArguments(signature, arguments)  # type: ignore[arg-type]
        fresh = type(self).__new__(type(self))
        try:
            fresh.__init__(*call.args[1:], **call.kwargs)
        except FlatctlError:
            raise
        except Exception as exc:  # a value the constructor's own checks did not anticipate
            raise ConfigurationError(
                f"{type(self).__name__}.{name} = {value!r} is not a valid value: {exc}"
            ) from exc
        version = self.__dict__.get("_version", 0) + 1
        self.__dict__.clear()
        self.__dict__.update(fresh.__dict__)
        object.__setattr__(self, "_version", version)
        _EPOCH[0] += 1

    @property
    def version(self) -> int:
        """Number of public attribute assignments so far (construction included)."""
        return self.__dict__.get("_version", 0)


_EPOCH = [0]  # bumped by every version change of any Configurable in this process


def epoch() -> int:
    """A counter of this process's parameter assignments (any :class:`Configurable`): while it
    stays the same, every :func:`stamp` stays the same, so a caller that checks often (each
    sample of a controller, each run) recomputes the stamp only after it moved."""
    return _EPOCH[0]


def _children(value: Any) -> list[Any]:
    if isinstance(value, Configurable):
        return [value]
    if isinstance(value, (list, tuple)):
        return [c for item in value for c in _children(item)]
    if isinstance(value, dict):
        return [c for item in value.values() for c in _children(item)]
    return []


def stamp(*roots: Any) -> tuple[tuple[int, int], ...]:
    """``(id, version)`` of every :class:`Configurable` reachable from ``roots`` through public
    attributes (lists, tuples and dicts followed), each once, in a fixed order.

    Two stamps differ exactly when some object in the tree was reassigned or replaced.

    Parameters
    ----------
    *roots : object
        Where to start (objects, or lists/tuples/dicts of them).

    Returns
    -------
    tuple of (int, int)
    """
    seen: dict[int, int] = {}
    stack = [c for root in roots for c in _children(root)]
    while stack:
        obj = stack.pop()
        if id(obj) in seen:
            continue
        seen[id(obj)] = obj.version
        for name, value in vars(obj).items():
            if not name.startswith("_"):
                stack.extend(_children(value))
    return tuple(sorted(seen.items()))
