"""Old module paths of flatctl, kept importable with a warning that names the new one.

The modules once side by side in ``flatctl/`` now live in sub-packages (``flatctl.model``,
``flatctl.engine``, ``flatctl.deploy``, ``flatctl.scenario``, ``flatctl.studies``,
``flatctl.cli``). ``import flatctl.simulate`` (or ``from flatctl.result import Result``) still
works: a finder on :data:`sys.meta_path` answers for every name in :data:`MOVED` with the module
at its new path (the same module object, so the same classes and functions) and warns with
:class:`MovedModuleWarning`. Names that :mod:`flatctl` itself exports (``flatctl.simulate`` the
function, ``flatctl.sweep`` the function) stay what they are after such an import.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings

from .errors import FlatctlWarning

#: Old module path -> new module path.
MOVED: dict[str, str] = {
    f"flatctl.{old}": f"flatctl.{new}"
    for old, new in {
        "reference": "model.reference",
        "cost": "model.cost",
        "barrier": "model.barrier",
        "fields": "model.fields",
        "jit": "model.jit",
        "regularity": "layers.regularity",
        "cascade": "engine.cascade",
        "checks": "engine.checks",
        "simulate": "engine.simulate",
        "integrator": "engine.integrator",
        "rk4": "engine.rk4",
        "loop_functions": "engine.loop_functions",
        "compiled": "engine.compiled",
        "batch": "engine.batch",
        "result": "engine.result",
        "export": "deploy.export",
        "expressions": "scenario.expressions",
        "draws": "scenario.draws",
        "compare": "studies.compare",
        "bench": "studies.bench",
        "speed": "studies.speed",
        "campaign": "studies.campaign",
        "family": "studies.family",
        "tune": "studies.tune",
        "sweep": "studies.sweep",
        "feasibility": "studies.feasibility",
        "runner": "studies.runner",
        "cli_compare": "cli.compare",
        "cli_campaign": "cli.campaign",
        "cli_export": "cli.export",
        "cli_tune": "cli.tune",
    }.items()
}
# ``flatctl.deploy``, ``flatctl.scenario`` and ``flatctl.cli`` kept their names: they are
# packages now, and re-export what the old modules offered (``flatctl.deploy.SampledController``,
# ``flatctl.scenario.load_scenario``, ``flatctl.cli.main``).


class MovedModuleWarning(FlatctlWarning, DeprecationWarning):
    """A module imported by the path it had before it moved into a sub-package."""


class _Alias(importlib.abc.Loader):
    """Loads an old path as the module at its new path (the same object, not a copy)."""

    def __init__(self, old: str, new: str) -> None:
        self.old = old
        self.new = new

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        return importlib.import_module(self.new)

    def exec_module(self, module: types.ModuleType) -> None:
        warnings.warn(
            f"{self.old}: this module moved to {self.new}; import {self.new} instead",
            MovedModuleWarning,
            stacklevel=2,
        )


class _MovedFinder(importlib.abc.MetaPathFinder):
    """Answers for the old paths in :data:`MOVED`, and only for them."""

    def find_spec(self, fullname, path=None, target=None):
        new = MOVED.get(fullname)
        if new is None:
            return None
        return importlib.machinery.ModuleSpec(fullname, _Alias(fullname, new))


class _Package(types.ModuleType):
    """``flatctl`` itself: an old path's import does not replace a name the package exports."""

    def __setattr__(self, name: str, value: object) -> None:
        if (
            isinstance(value, types.ModuleType)
            and f"{self.__name__}.{name}" in MOVED
            and name in self.__dict__
            and not isinstance(self.__dict__[name], types.ModuleType)
        ):
            return
        super().__setattr__(name, value)


def install(package: types.ModuleType) -> None:
    """Put the finder on :data:`sys.meta_path` once and guard ``package``'s exported names."""
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _MovedFinder())
    package.__class__ = _Package
