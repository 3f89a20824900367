"""The scenario schema (``flatctl.scenario.schema``), declared once and read by the builder, the
tuner and the docs; a user's robot by ``[system] class = "module:Class"`` and ``--plugin``."""

from __future__ import annotations

import json
import math
import os
import sys
import textwrap
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flatctl import registry
from flatctl.cli import main
from flatctl.errors import ConfigurationError, ScenarioError
from flatctl.scenario.builder import build_scenario, bundled_scenario, load_scenario, parse_scenario
from flatctl.scenario.schema import REQUIRED, SCHEMA, search_box, tuned_keys
from flatctl.studies import tune

WMR = bundled_scenario("wmr_paper").read_text()
WMR_DATA = tomllib.loads(WMR)

TINY = """\
name = "tiny"
[system]
{system}
[initial]
state = [0.0, 0.0]
[simulation]
t_final = 0.2
dt = 0.01
[reference]
times = [0.0, 0.5, 1.0, 1.5]
points = [[0.0], [0.3], [0.5], [0.5]]
[output_layer]
poles = [-3.0, -3.0]
[input_layer]
gain = 30.0
[[input_layer.constraints]]
type = "box"
lower = [-2.0]
upper = [2.0]
"""

CART = '''\
"""A user's robot: a cart on a rail, ``pddot = a``."""
import casadi as ca

from flatctl import FlatSystem


class Cart(FlatSystem):
    states = ("p", "v")
    inputs = ("a",)
    outputs = ("p",)
    order = 2

    def __init__(self, mass: float = 1.0) -> None:
        self.mass = float(mass)
        super().__init__()

    def dynamics(self, x, u):
        return ca.vertcat(x[1], u[0] / self.mass)

    def forward(self, x, u):
        return x, u / self.mass

    def reverse(self, z, v):
        return z, v * self.mass


class NotARobot:
    pass
'''


def _line(text: str, start: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), 1) if line.startswith(start))


# ----------------------------------------------------------------------------- the schema
def test_every_declared_default_is_what_the_builder_applies() -> None:
    """A key the file leaves out takes its declared default, in the run settings and in the
    layers' parameters of the same name."""
    data = tomllib.loads(TINY.format(system='name = "double_integrator"\nparams = { dims = 1 }'))
    built = build_scenario(data, "tiny.toml")
    sim = SCHEMA["simulation"]
    for name, value in built.simulation.items():
        if name not in data["simulation"]:
            assert value == sim[name].default, name
    checked = 0
    for layer, table in zip(built.cascade.layers, ("output_layer", "input_layer"), strict=True):
        for key in SCHEMA[table].keys:
            if key.default in (None, REQUIRED) or key.name in data[table] | {"barrier": 0}:
                continue
            if key.name in ("c0", "rate"):
                continue  # no barrier key given: the layer derives its barrier
            if key.name == "law":  # the file names the law's kind, the layer holds the law
                assert (layer.law is None) == (key.default == "none")
                checked += 1
            elif key.name in ("anti_windup", "preserve"):  # the file says whether, the layer
                assert (getattr(layer, key.name) is None) == (not key.default)  # holds one
                checked += 1
            elif key.name in vars(layer) or hasattr(type(layer), key.name):
                assert getattr(layer, key.name) == key.default, (table, key.name)
                checked += 1
    assert checked >= 2


FLOAT_KEYS = [
    (table.name, key.name)
    for table in SCHEMA.values()
    for key in table.keys
    if key.kind == "float" and key.check is not None and table.name
]


@pytest.mark.parametrize(("section", "key"), FLOAT_KEYS)
@settings(max_examples=10, deadline=None)
@given(value=st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=3))
def test_a_checked_number_is_taken_or_refused_with_its_line(
    section: str, key: str, value: Any
) -> None:
    """Any value for a checked number key is either accepted as declared or refused naming the
    file, the line and the field; never taken silently out of its declared range."""
    from flatctl.scenario.builder import _Reader

    spec = SCHEMA[section][key]
    text = f"[{section}]\nother = 1\n{key} = {json.dumps(value)}\n"
    reader = _Reader(text, "f.toml")
    try:
        got = reader.get({key: value}, section, key)
    except ScenarioError as exc:
        assert str(exc).startswith(f"f.toml:3: field '{section}.{key}'"), str(exc)
        return
    if isinstance(got, str):
        assert got in spec.literals
        return
    assert isinstance(got, float) and math.isfinite(got)
    assert spec.check(got) is None


def test_flatctl_tune_takes_its_keys_and_box_from_the_schema() -> None:
    assert tuned_keys("output_layer") == tune._OUTPUT_KEYS
    assert tuned_keys("input_layer") == tune._INPUT_KEYS
    for order in (1, 2, 4):
        scales = tune.Scales(time=1.0, constraint=1.0, input=1.0, order=order)
        box = tune._box(scales)
        assert box == search_box(order)
        assert len({name for name, *_ in box}) == len(box)
        assert all(0 < lo < hi for _, lo, hi, _ in box)
    names = {name for name, *_ in search_box(2)}
    assert {"omega", "damping"} <= names and "pole" not in names
    assert "pole" in {name for name, *_ in search_box(4)}
    # every key the tuning sets is one the tuned tables drop from the base first
    point = {name: lo for name, lo, _, _ in search_box(2)}
    tuning = tune.tuning_of(point, tune.Scales(1.0, 1.0, 1.0, 2))
    for section, keys in tuning.items():
        assert set(keys) <= set(tuned_keys(section)), section


def test_a_relaxed_barrier_key_with_the_log_barrier_is_refused() -> None:
    text = WMR.replace("[output_layer]\n", "[output_layer]\ndelta = 0.1\n", 1)
    with pytest.raises(ScenarioError, match=r"wmr.toml:\d+: field 'output_layer.delta': is for"):
        parse_scenario(text, "wmr.toml")


def test_a_choice_is_refused_with_its_line() -> None:
    text = TINY.format(system='name = "double_integrator"\nparams = { dims = 1 }')
    bad = text.replace("gain = 30.0", 'gain = 30.0\ninitial = "best"')
    line = _line(bad, "initial =")
    with pytest.raises(ScenarioError, match=rf"t.toml:{line}: field 'input_layer.initial'"):
        parse_scenario(bad, "t.toml")


# ----------------------------------------------------------------------------- labels
def test_a_label_is_not_parsed_as_a_time_expression() -> None:
    """``state = "s"`` names the WMR's speed state; a time-varying bound is still an expression."""
    assert 'type = "speed_limit"' in WMR
    labelled = WMR.replace('type = "speed_limit"\n', 'type = "speed_limit"\nstate = "s"\n')
    scenario = parse_scenario(labelled, "wmr.toml")
    limit = next(c for c in scenario.input_constraints if type(c).__name__ == "SpeedLimit")
    assert limit.bind(scenario.system).speed_index == 3
    timed = WMR.replace("s_max = 1.2", 's_max = "1.2 + 0.1 * t"')
    parse_scenario(timed, "wmr.toml")


def test_a_wrong_label_and_a_bad_expression_name_the_line() -> None:
    wrong = WMR.replace('type = "speed_limit"\n', 'type = "speed_limit"\nstate = "v"\n')
    line = _line(wrong, 'state = "v"')
    with pytest.raises(ScenarioError) as info:
        parse_scenario(wrong, "wmr.toml")
    assert str(info.value).startswith(f"wmr.toml:{line}: field 'input_layer.constraints.state'")
    assert "no state labelled 'v'" in str(info.value)  # not read as an expression of t
    bad = WMR.replace("s_max = 1.2", 's_max = "1.2 + v"')
    line = _line(bad, 's_max = "1.2 + v"')
    with pytest.raises(
        ScenarioError,
        match=rf"wmr.toml:{line}: field 'input_layer.constraints.s_max': .*unknown name 'v'",
    ):
        parse_scenario(bad, "wmr.toml")


# ----------------------------------------------------------------------------- a user's robot
@pytest.fixture
def robot_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A folder with the user's module ``my_robot.py`` and a scenario using it; the current
    directory elsewhere, and the imported module forgotten afterwards."""
    (tmp_path / "my_robot.py").write_text(CART)
    (tmp_path / "cart.toml").write_text(
        TINY.format(system='class = "my_robot:Cart"\nparams = { mass = 2.0 }')
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    monkeypatch.delitem(sys.modules, "my_robot", raising=False)
    monkeypatch.delenv(registry.PLUGINS_ENV, raising=False)
    snapshot = {group: dict(classes) for group, classes in registry._REGISTERED.items()}
    monkeypatch.setattr(registry, "_REGISTERED", snapshot)
    yield tmp_path
    sys.modules.pop("my_robot", None)


def test_a_class_next_to_the_scenario_file(robot_folder: Path) -> None:
    scenario = load_scenario(robot_folder / "cart.toml")
    assert type(scenario.system).__name__ == "Cart" and scenario.system.mass == 2.0
    assert scenario.cascade.system is scenario.system


def test_a_class_in_the_current_directory(
    robot_folder: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    text = (robot_folder / "cart.toml").read_text()
    monkeypatch.chdir(robot_folder)
    scenario = parse_scenario(text, "<scenario>")  # no file: the current directory
    assert type(scenario.system).__name__ == "Cart"


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("nowhere:Cart", r"no module 'nowhere'"),
        ("my_robot:Bike", r"module 'my_robot' .* has no class 'Bike'; its classes: .*'Cart'"),
        ("my_robot:NotARobot", r"my_robot:NotARobot: .* is not a subclass of flatctl.FlatSystem"),
        ("my_robot", r"a plug-in class is 'module:Class', got 'my_robot'"),
        ("broken:Cart", r"importing module 'broken' from .*broken.py failed: ZeroDivisionError"),
    ],
)
def test_a_class_that_cannot_be_used_is_refused_with_why(
    robot_folder: Path, spec: str, message: str
) -> None:
    (robot_folder / "broken.py").write_text("1 / 0\n")
    path = robot_folder / "cart.toml"
    path.write_text(path.read_text().replace("my_robot:Cart", spec))
    line = _line(path.read_text(), "class =")
    with pytest.raises(ScenarioError, match=rf"cart.toml:{line}: field 'system.class': {message}"):
        load_scenario(path)
    sys.modules.pop("broken", None)


def test_name_and_class_together_are_refused(robot_folder: Path) -> None:
    path = robot_folder / "cart.toml"
    path.write_text(path.read_text().replace("[system]\n", '[system]\nname = "wmr"\n'))
    with pytest.raises(ScenarioError, match=r"field 'system.name': give either name or class"):
        load_scenario(path)


def test_the_cli_runs_a_class_from_the_scenario_and_by_plugin(
    robot_folder: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = robot_folder / "out"
    assert main(["run", str(robot_folder / "cart.toml"), "--quiet", "--out", str(out)]) == 0
    named = robot_folder / "named.toml"
    named.write_text(TINY.format(system='name = "cart"'))
    assert main(["run", str(named), "--quiet", "--out", str(out)]) == 2  # not registered
    assert "unknown flatctl.systems plug-in 'cart'" in capsys.readouterr().err
    assert main(["run", str(named), "--plugin", "my_robot:Cart", "--quiet", "--out", str(out)]) == 0
    # a process started by the command (a sweep's worker) finds the name too
    entries = json.loads(os.environ[registry.PLUGINS_ENV])
    assert entries == [{"name": "cart", "spec": "my_robot:Cart", "folders": [str(robot_folder)]}]
    registry._REGISTERED[registry.SYSTEMS_GROUP].clear()
    assert type(registry.load_system("cart")).__name__ == "Cart"
    assert main(["run", str(named), "--plugin", "my_robot:Bike", "--quiet"]) == 2
    assert "has no class 'Bike'" in capsys.readouterr().err


def test_load_class_refuses_a_class_that_is_neither_a_system_nor_a_constraint(
    robot_folder: Path,
) -> None:
    with pytest.raises(ConfigurationError, match=r"neither a flatctl\.FlatSystem nor"):
        registry.register_plugin("my_robot:NotARobot", folders=[robot_folder])
    cls = registry.load_class("my_robot:Cart", [robot_folder])
    assert np.isclose(cls(mass=3.0).mass, 3.0)


def test_a_class_in_a_package_folder(robot_folder: Path) -> None:
    package = robot_folder / "robots"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "rail.py").write_text(textwrap.dedent(CART))
    cls = registry.load_class("robots.rail:Cart", [robot_folder])
    assert cls.__name__ == "Cart"
    for name in [m for m in sys.modules if m == "robots" or m.startswith("robots.")]:
        del sys.modules[name]


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "s.toml"],
        ["compare", "s.toml"],
        ["tune", "s.toml", "--trials", "1"],
        ["export", "s.toml", "--out", "c"],
    ],
)
def test_every_command_that_reads_a_scenario_takes_plugin(argv: list[str]) -> None:
    from flatctl.cli import _parser

    args = _parser().parse_args([*argv, "--plugin", "my_robot:Cart", "--plugin", "x=m:K"])
    assert args.plugin == ["my_robot:Cart", "x=m:K"]
