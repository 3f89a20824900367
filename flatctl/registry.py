"""Plug-in discovery through entry points (groups ``flatctl.systems`` and ``flatctl.constraints``).

The bundled plug-ins register exactly as a third party's would: in ``pyproject.toml``. Plug-ins
are found by name and loaded when asked, never at import time. A class defined in a session (a
notebook, a script) registers without packaging through :func:`register_system` or
:func:`register_constraint`; it is then found by name in that process like an installed one
(:func:`load_system`, scenario files, ``flatctl list``).
"""

from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points
from typing import Any

from .errors import ConfigurationError, UnknownPluginError

__all__ = [
    "CONSTRAINTS_GROUP",
    "SYSTEMS_GROUP",
    "available_constraints",
    "available_systems",
    "load_constraint",
    "load_system",
    "plugin_class",
    "register_constraint",
    "register_system",
]

SYSTEMS_GROUP = "flatctl.systems"
CONSTRAINTS_GROUP = "flatctl.constraints"

# Classes registered in this process, per group (looked up before the entry points).
_REGISTERED: dict[str, dict[str, type]] = {SYSTEMS_GROUP: {}, CONSTRAINTS_GROUP: {}}


def _entry_points(group: str) -> dict[str, EntryPoint]:
    return {ep.name: ep for ep in entry_points(group=group)}


def _names(group: str) -> list[str]:
    return sorted(set(_entry_points(group)) | set(_REGISTERED[group]))


def available_systems() -> list[str]:
    """Names of the registered flat systems (entry points and :func:`register_system`), sorted."""
    return _names(SYSTEMS_GROUP)


def available_constraints() -> list[str]:
    """Names of the registered constraints (entry points and :func:`register_constraint`),
    sorted."""
    return _names(CONSTRAINTS_GROUP)


def _register(group: str, base_name: str, name: str, cls: Any, replace: bool) -> type:
    from .constraint import Constraint
    from .system import FlatSystem

    base = {SYSTEMS_GROUP: FlatSystem, CONSTRAINTS_GROUP: Constraint}[group]
    if not isinstance(name, str) or not name.strip() or name != name.strip():
        raise ConfigurationError(
            f"register_{base_name}: name must be a non-empty string, got {name!r}"
        )
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise ConfigurationError(
            f"register_{base_name}({name!r}, ...): {cls!r} is not a subclass of {base.__name__}"
        )
    taken = name in _REGISTERED[group] or name in _entry_points(group)
    current = _REGISTERED[group].get(name)
    if taken and not replace and current is not cls:
        raise ConfigurationError(
            f"register_{base_name}: {name!r} is already registered in {group}; pass "
            "replace=True to replace it in this process"
        )
    _REGISTERED[group][name] = cls
    return cls


def register_system(name: str, cls: type, *, replace: bool = False) -> type:
    """Register a :class:`~flatctl.system.FlatSystem` subclass under ``name`` in this process.

    After this, ``load_system(name)``, scenario files (``[system] name = "..."``) and
    ``flatctl list`` (run in the same process, e.g. through ``flatctl.cli.main``) find it, as
    they find an entry point of the group ``flatctl.systems``. Nothing is written anywhere: a
    new process knows only the installed plug-ins.

    Parameters
    ----------
    name : str
        The plug-in name.
    cls : type
        A subclass of :class:`~flatctl.system.FlatSystem`.
    replace : bool
        Replace a class already registered (or installed) under ``name``; without it such a
        name is refused (registering the same class twice is allowed).

    Returns
    -------
    type
        ``cls`` (so the function also works as a decorator helper).

    Raises
    ------
    ConfigurationError
        ``cls`` is not a ``FlatSystem`` subclass, or ``name`` is taken.

    Examples
    --------
    >>> import flatctl as fc
    >>> from flatctl.systems import DoubleIntegrator
    >>> class Point(DoubleIntegrator):
    ...     pass
    >>> _ = fc.register_system("doc_point", Point)
    >>> type(fc.load_system("doc_point", dims=1)).__name__
    'Point'
    """
    return _register(SYSTEMS_GROUP, "system", name, cls, replace)


def register_constraint(name: str, cls: type, *, replace: bool = False) -> type:
    """Register a :class:`~flatctl.constraint.Constraint` subclass under ``name`` in this
    process (see :func:`register_system`); scenario files then accept ``type = name``.

    Parameters
    ----------
    name : str
        The plug-in name.
    cls : type
        A subclass of :class:`~flatctl.constraint.Constraint`.
    replace : bool
        Replace a class already registered (or installed) under ``name``.

    Returns
    -------
    type
        ``cls``.

    Raises
    ------
    ConfigurationError
        ``cls`` is not a ``Constraint`` subclass, or ``name`` is taken.
    """
    return _register(CONSTRAINTS_GROUP, "constraint", name, cls, replace)


def plugin_class(group: str, name: str) -> type:
    """The class registered under ``name`` in ``group`` (this process first, then entry points).

    Parameters
    ----------
    group : str
        The entry-point group (``"flatctl.systems"`` or ``"flatctl.constraints"``).
    name : str
        The entry point's name (e.g. ``"wmr"``).

    Returns
    -------
    type
        The loaded class.

    Raises
    ------
    UnknownPluginError
        When ``name`` is not registered; the message lists the known names.
    """
    if name in _REGISTERED.get(group, {}):
        return _REGISTERED[group][name]
    eps = _entry_points(group)
    if name not in eps:
        known = ", ".join(_names(group)) or "(none: is flatctl installed?)"
        raise UnknownPluginError(f"unknown {group} plug-in {name!r}; known: {known}")
    return eps[name].load()


def load_system(name: str, **params: Any) -> Any:
    """Make the flat system registered as ``name`` with keyword ``params``.

    Parameters
    ----------
    name : str
        A name of :func:`available_systems` (e.g. ``"wmr"``).
    **params
        Keyword arguments of the system's constructor.

    Returns
    -------
    FlatSystem

    Raises
    ------
    UnknownPluginError
        ``name`` is not registered (the message lists the known names).
    ConfigurationError
        The constructor refuses ``params`` (an unknown or missing keyword, or a bad value).

    Examples
    --------
    >>> import flatctl as fc
    >>> robot = fc.load_system("wmr")
    """
    cls = plugin_class(SYSTEMS_GROUP, name)
    try:
        return cls(**params)
    except TypeError as exc:
        raise ConfigurationError(f"system {name!r}: bad parameters {params}: {exc}") from exc


def load_constraint(name: str, **params: Any) -> Any:
    """Make the constraint registered as ``name`` with keyword ``params``.

    Parameters
    ----------
    name : str
        A name of :func:`available_constraints` (e.g. ``"halfspace"``).
    **params
        Keyword arguments of the constraint's constructor.

    Returns
    -------
    Constraint

    Raises
    ------
    UnknownPluginError
        ``name`` is not registered (the message lists the known names).
    ConfigurationError
        The constructor refuses ``params`` (an unknown or missing keyword, or a bad value).
    """
    cls = plugin_class(CONSTRAINTS_GROUP, name)
    try:
        return cls(**params)
    except TypeError as exc:
        raise ConfigurationError(f"constraint {name!r}: bad parameters {params}: {exc}") from exc
