"""A robot or constraint defined in a session registers without packaging and then loads by name
(``load_system``, scenario files, ``flatctl list``) in that process."""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

import casadi as ca
import numpy as np
import pytest

import flatctl as fc
from flatctl import registry
from flatctl.cli import main
from flatctl.scenario.builder import parse_scenario


class Cart(fc.FlatSystem):
    """A 1-D cart (position, velocity; force input), as a notebook would write it."""

    states = ("q", "qd")
    inputs = ("F",)
    outputs = ("q",)
    order = 2

    def __init__(self, mass: float = 2.0) -> None:
        super().__init__()
        self.mass = float(mass)

    def dynamics(self, x: Any, u: Any) -> Any:
        return ca.vertcat(x[1], u[0] / self.mass)

    def forward(self, x: Any, u: Any) -> tuple[Any, Any]:
        return ca.vertcat(x[0], x[1]), u[0] / self.mass

    def reverse(self, z: Any, v: Any) -> tuple[Any, Any]:
        return ca.vertcat(z[0], z[1]), self.mass * v[0]


class Ceiling(fc.Constraint):
    """``y_0 <= top``."""

    def __init__(self, top: float) -> None:
        self.top = float(top)

    @property
    def size(self) -> int:
        return 1

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        return signal[0] - self.top


@pytest.fixture(autouse=True)
def _clean_registry(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    fresh = {group: dict(names) for group, names in registry._REGISTERED.items()}
    monkeypatch.setattr(registry, "_REGISTERED", fresh)
    yield


SCENARIO = """
name = "cart"
[system]
name = "notebook_cart"
params = { mass = 3.0 }
[initial]
state = [0.0, 0.0]
[simulation]
t_final = 0.2
[reference]
times = [0.0, 1.0, 2.0, 3.0]
points = [[0.0], [0.5], [0.2], [0.0]]
[output_layer]
c0 = 5.0
poles = [-3.0, -3.0]
[[output_layer.constraints]]
type = "notebook_ceiling"
top = 0.4
"""


def test_a_registered_system_loads_by_name_and_from_a_scenario_file() -> None:
    assert "notebook_cart" not in fc.available_systems()
    with pytest.raises(fc.UnknownPluginError, match="notebook_cart"):
        fc.load_system("notebook_cart")
    assert fc.register_system("notebook_cart", Cart) is Cart
    fc.register_constraint("notebook_ceiling", Ceiling)
    assert "notebook_cart" in fc.available_systems()
    assert "notebook_ceiling" in fc.available_constraints()
    cart = fc.load_system("notebook_cart", mass=4.0)
    assert isinstance(cart, Cart) and cart.mass == 4.0
    cart.verify(n_samples=3)
    scenario = parse_scenario(SCENARIO, "cart.toml")
    assert isinstance(scenario.system, Cart) and scenario.system.mass == 3.0
    assert isinstance(scenario.output_constraints[0], Ceiling)
    result = fc.simulate(scenario.cascade, scenario.x0, scenario.t_final)
    assert result.max_violation() < 0 and np.isfinite(result.rmse())


def test_flatctl_list_shows_a_registered_system(capsys: pytest.CaptureFixture[str]) -> None:
    fc.register_system("notebook_cart", Cart)
    fc.register_constraint("notebook_ceiling", Ceiling)
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"notebook_cart\s+order 2\s+states q, qd\s+inputs F\s+outputs q", out)
    assert re.search(r"notebook_ceiling\s+Ceiling", out)


def test_registration_refuses_wrong_classes_and_taken_names() -> None:
    with pytest.raises(fc.ConfigurationError, match="not a subclass of FlatSystem"):
        fc.register_system("not_a_system", dict)
    with pytest.raises(fc.ConfigurationError, match="not a subclass of Constraint"):
        fc.register_constraint("not_a_constraint", Cart)
    with pytest.raises(fc.ConfigurationError, match="non-empty string"):
        fc.register_system(" ", Cart)
    with pytest.raises(fc.ConfigurationError, match="'wmr' is already registered"):
        fc.register_system("wmr", Cart)  # an installed plug-in is not shadowed silently
    fc.register_system("notebook_cart", Cart)
    fc.register_system("notebook_cart", Cart)  # the same class again is fine
    with pytest.raises(fc.ConfigurationError, match="already registered"):
        fc.register_system("notebook_cart", type("Other", (Cart,), {}))
    other = type("Other", (Cart,), {})
    fc.register_system("notebook_cart", other, replace=True)
    assert type(fc.load_system("notebook_cart")) is other
