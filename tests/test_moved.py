"""Old module paths (before the sub-packages) still import, warn with the new path, and give the
same objects."""

import importlib
import sys

import pytest

import flatctl as fc
from flatctl._moved import MOVED, MovedModuleWarning


def forget(name):
    """Drop ``name`` from the module cache so that its import runs the finder again."""
    sys.modules.pop(name, None)


@pytest.mark.parametrize("old", sorted(MOVED))
def test_old_path_imports_warns_and_is_the_new_module(old):
    forget(old)
    with pytest.warns(MovedModuleWarning, match=MOVED[old].replace(".", r"\.")):
        module = importlib.import_module(old)
    assert module is importlib.import_module(MOVED[old])


def test_moved_warning_is_a_flatctl_deprecation_warning():
    assert issubclass(MovedModuleWarning, fc.FlatctlWarning)
    assert issubclass(MovedModuleWarning, DeprecationWarning)


def test_from_import_gives_the_same_objects_and_keeps_the_package_functions():
    for old in ("flatctl.simulate", "flatctl.sweep", "flatctl.result"):
        forget(old)
    with pytest.warns(MovedModuleWarning, match=r"flatctl\.engine\.simulate"):
        from flatctl.simulate import Simulator, simulate
    from flatctl.engine.simulate import Simulator as NewSimulator

    assert Simulator is NewSimulator
    assert simulate is fc.simulate
    with pytest.warns(MovedModuleWarning, match=r"flatctl\.engine\.result"):
        from flatctl.result import Result
    assert Result is fc.Result
    with pytest.warns(MovedModuleWarning, match=r"flatctl\.studies\.sweep"):
        import flatctl.sweep  # noqa: F401
    # the package's names stay the functions, not the modules an old path imported
    assert callable(fc.simulate) and not isinstance(fc.simulate, type(sys))
    assert callable(fc.sweep) and not isinstance(fc.sweep, type(sys))
    assert fc.simulate.__module__ == "flatctl.engine.simulate"


def test_unknown_path_is_still_an_error():
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("flatctl.no_such_module")


def test_kept_package_paths_reexport_the_old_names():
    from flatctl.deploy import SampledController, generate_c
    from flatctl.deploy.controller import SampledController as Controller
    from flatctl.scenario import load_scenario
    from flatctl.scenario.builder import load_scenario as builder_load

    assert SampledController is Controller and callable(generate_c)
    assert load_scenario is builder_load is fc.load_scenario
