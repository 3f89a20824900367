"""Plug-in discovery through entry points (groups ``flatctl.systems`` and ``flatctl.constraints``).

The bundled plug-ins register exactly as a third party's would: in ``pyproject.toml``. Plug-ins
are found by name and loaded when asked, never at import time. A class defined in a session (a
notebook, a script) registers without packaging through :func:`register_system` or
:func:`register_constraint`; it is then found by name in that process like an installed one
(:func:`load_system`, scenario files, ``flatctl list``). A class in a module of the user's is
also named by its ``"module:Class"`` path (:func:`load_class`: ``[system] class`` in a scenario
file, ``--plugin`` on the command line), without packaging.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import sys
from collections.abc import Sequence
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from typing import Any

from .errors import ConfigurationError, UnknownPluginError

__all__ = [
    "CONSTRAINTS_GROUP",
    "PLUGINS_ENV",
    "SYSTEMS_GROUP",
    "available_constraints",
    "available_systems",
    "load_class",
    "load_constraint",
    "load_system",
    "make_system",
    "plugin_class",
    "register_constraint",
    "register_plugin",
    "register_system",
]

SYSTEMS_GROUP = "flatctl.systems"
CONSTRAINTS_GROUP = "flatctl.constraints"

# Classes registered in this process, per group (looked up before the entry points).
_REGISTERED: dict[str, dict[str, type]] = {SYSTEMS_GROUP: {}, CONSTRAINTS_GROUP: {}}


# The entry points of each group as last read: reading them scans every installed distribution's
# metadata (~0.1 s), which a scenario of 1000 constraint tables would otherwise do 2000 times.
_ENTRY_POINTS: dict[str, dict[str, EntryPoint]] = {}


def _entry_points(group: str, name: str | None = None) -> dict[str, EntryPoint]:
    """The group's entry points, read once per process and again when ``name`` is not among
    them (a plug-in installed since the last read is still found)."""
    if group not in _ENTRY_POINTS or (name is not None and name not in _ENTRY_POINTS[group]):
        _ENTRY_POINTS[group] = {ep.name: ep for ep in entry_points(group=group)}
    return _ENTRY_POINTS[group]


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
    eps = _entry_points(group, name)
    if name not in eps and _register_from_environment(group, name):
        return _REGISTERED[group][name]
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


# ----------------------------------------------------------------------------- module:Class
#: Environment variable holding the ``--plugin`` registrations of a command, so that the worker
#: processes it starts (a Dask cluster's) find them by name too: a JSON list of
#: ``{"name", "spec", "folders"}``.
PLUGINS_ENV = "FLATCTL_PLUGINS"


def _import_module(module: str, folders: Sequence[str | Path]) -> Any:
    """Import ``module`` from the first of ``folders`` holding it (a ``.py`` file or a package
    folder), else as installed."""
    top = module.split(".")[0]
    for folder in folders:
        base = Path(folder).resolve()
        candidates = (base / f"{top}.py", base / top / "__init__.py")
        target = next((c for c in candidates if c.is_file()), None)
        if target is None:
            continue
        loaded = sys.modules.get(top)
        if loaded is not None and Path(getattr(loaded, "__file__", "") or "").resolve() == target:
            break
        package = [str(target.parent)] if target.name == "__init__.py" else None
        spec = importlib.util.spec_from_file_location(
            top, target, submodule_search_locations=package
        )
        if spec is None or spec.loader is None:
            continue
        mod = importlib.util.module_from_spec(spec)
        sys.modules[top] = mod
        try:
            spec.loader.exec_module(mod)
        except Exception as exc:  # the user's module failed: say which and why, keep the cause
            del sys.modules[top]
            raise ConfigurationError(
                f"importing module {top!r} from {target} failed: {type(exc).__name__}: {exc}"
            ) from exc
        break
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        where = ", ".join(str(Path(f).resolve()) for f in folders)
        raise ConfigurationError(
            f"no module {module!r}: not in {where} and not installed ({exc})"
        ) from exc


def load_class(spec: str, folders: Sequence[str | Path] = ()) -> type:
    """The class named by ``"module:Class"`` (``"package.module:Class"``).

    The module is looked for in ``folders`` (in order), then in the current directory, then
    among the installed packages; it need not be packaged or registered.

    Parameters
    ----------
    spec : str
        ``"module:Class"``, e.g. ``"my_robot:Car"`` for class ``Car`` of ``my_robot.py``.
    folders : sequence of str or Path
        Folders searched first (a scenario file's folder).

    Returns
    -------
    type

    Raises
    ------
    ConfigurationError
        ``spec`` is not ``"module:Class"``, the module is not found or fails to import (the
        message names it and why), or it has no such class.
    """
    if not isinstance(spec, str) or spec.count(":") != 1 or not all(spec.split(":")):
        raise ConfigurationError(f"a plug-in class is 'module:Class', got {spec!r}")
    module_name, class_name = spec.split(":")
    module = _import_module(module_name, [*folders, Path.cwd()])
    cls = getattr(module, class_name, None)
    if not isinstance(cls, type):
        classes = sorted(k for k, v in vars(module).items() if isinstance(v, type))
        raise ConfigurationError(
            f"module {module_name!r} ({getattr(module, '__file__', '?')}) has no class "
            f"{class_name!r}; its classes: {classes}"
        )
    return cls


def make_system(spec: str, folders: Sequence[str | Path] = (), **params: Any) -> Any:
    """Make the flat system of class ``"module:Class"`` (see :func:`load_class`) with keyword
    ``params``.

    Raises
    ------
    ConfigurationError
        The class is not found (:func:`load_class`), is not a
        :class:`~flatctl.system.FlatSystem` subclass, or refuses ``params``.
    """
    from .system import FlatSystem

    cls = load_class(spec, folders)
    if not issubclass(cls, FlatSystem):
        raise ConfigurationError(f"{spec}: {cls!r} is not a subclass of flatctl.FlatSystem")
    try:
        return cls(**params)
    except TypeError as exc:
        raise ConfigurationError(f"system {spec!r}: bad parameters {params}: {exc}") from exc


def register_plugin(
    spec: str, name: str | None = None, folders: Sequence[str | Path] = ()
) -> tuple[str, str]:
    """Register the class ``"module:Class"`` (see :func:`load_class`) by name, as a system or a
    constraint according to its base class: ``flatctl run/compare/tune --plugin``.

    The registration also goes to :data:`PLUGINS_ENV`, so processes started afterwards (a
    sweep's workers) find the name too.

    Parameters
    ----------
    spec : str
        ``"module:Class"``.
    name : str, optional
        The name scenario files use (``[system] name``, a constraint's ``type``); default the
        class name in lower case.
    folders : sequence of str or Path
        Folders searched first for the module.

    Returns
    -------
    (group, name) : tuple of str

    Raises
    ------
    ConfigurationError
        As :func:`load_class`, or the class is neither a ``FlatSystem`` nor a ``Constraint``.
    """
    from .constraint import Constraint
    from .system import FlatSystem

    cls = load_class(spec, folders)
    name = name or cls.__name__.lower()
    if issubclass(cls, FlatSystem):
        group, kind = SYSTEMS_GROUP, "system"
    elif issubclass(cls, Constraint):
        group, kind = CONSTRAINTS_GROUP, "constraint"
    else:
        raise ConfigurationError(
            f"--plugin {spec}: {cls!r} is neither a flatctl.FlatSystem nor a flatctl.Constraint"
        )
    _register(group, kind, name, cls, replace=True)
    entries = [e for e in _environment() if e["name"] != name]
    entries.append(
        {"name": name, "spec": spec, "folders": [str(Path(f).resolve()) for f in folders]}
    )
    os.environ[PLUGINS_ENV] = json.dumps(entries)
    return group, name


def _environment() -> list[dict[str, Any]]:
    try:
        entries = json.loads(os.environ.get(PLUGINS_ENV, "[]"))
    except json.JSONDecodeError as exc:
        raise ConfigurationError(f"{PLUGINS_ENV} is not JSON: {exc}") from exc
    return entries if isinstance(entries, list) else []


def _register_from_environment(group: str, name: str) -> bool:
    """Register ``name`` from :data:`PLUGINS_ENV` (set by the command that started this
    process); whether it was there."""
    for entry in _environment():
        if entry.get("name") == name:
            register_plugin(entry["spec"], name, entry.get("folders", []))
            return name in _REGISTERED[group]
    return False
