"""One rule for parameters changed after a build: the change takes effect on the next run.

Systems, costs, references, constraints, barriers, layers and cascades are :class:`Configurable`:
every assignment to a public attribute bumps the object's version. A built closed loop remembers
the versions of every object it was built from (:func:`stamp`); the next run compares them and
rebuilds when one changed, so a parameter set after a run is never silently ignored. Two mistakes
that no version could see raise instead: assigning an attribute the object does not have (a
misspelt parameter, ``layer.tau = 0.3`` on a layer without ``tau``) and editing a stored array in
place (arrays are stored read-only).
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterator
from typing import Any

import numpy as np

from .errors import ConfigurationError

__all__ = ["Configurable", "constructing", "stamp"]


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


class Configurable:
    """Mixin: public attribute assignments bump :attr:`version`; public arrays are stored
    read-only.

    After construction, assigning a public attribute the object does not have raises
    :class:`~flatctl.errors.ConfigurationError` naming the known parameters.
    """

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        init = cls.__dict__.get("__init__")
        if init is None:
            return

        @functools.wraps(init)
        def wrapped(self: Any, *args: Any, **kw: Any) -> None:
            with constructing(self):
                init(self, *args, **kw)

        cls.__init__ = wrapped  # type: ignore[method-assign]

    def __setattr__(self, name: str, value: Any) -> None:
        if not name.startswith("_"):
            if isinstance(value, np.ndarray) and value.flags.writeable:
                value = value.copy()
                value.setflags(write=False)
            known = name in self.__dict__ or hasattr(type(self), name)
            if not known and not self.__dict__.get("_init_depth", 0):
                params = sorted(k for k in self.__dict__ if not k.startswith("_"))
                raise ConfigurationError(
                    f"{type(self).__name__} has no parameter {name!r}; its parameters: {params}"
                )
            object.__setattr__(self, name, value)
            object.__setattr__(self, "_version", self.__dict__.get("_version", 0) + 1)
            return
        object.__setattr__(self, name, value)

    @property
    def version(self) -> int:
        """Number of public attribute assignments so far (construction included)."""
        return self.__dict__.get("_version", 0)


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
