"""Plug-in discovery through entry points (groups ``flatctl.systems`` and ``flatctl.constraints``).

The bundled plug-ins register exactly as a third party's would: in ``pyproject.toml``. Plug-ins
are found by name and loaded when asked, never at import time.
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
]

SYSTEMS_GROUP = "flatctl.systems"
CONSTRAINTS_GROUP = "flatctl.constraints"


def _entry_points(group: str) -> dict[str, EntryPoint]:
    return {ep.name: ep for ep in entry_points(group=group)}


def available_systems() -> list[str]:
    """Names of the registered flat systems, sorted."""
    return sorted(_entry_points(SYSTEMS_GROUP))


def available_constraints() -> list[str]:
    """Names of the registered constraints, sorted."""
    return sorted(_entry_points(CONSTRAINTS_GROUP))


def plugin_class(group: str, name: str) -> type:
    """The class registered under ``name`` in entry-point ``group``.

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
    eps = _entry_points(group)
    if name not in eps:
        known = ", ".join(sorted(eps)) or "(none: is flatctl installed?)"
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
