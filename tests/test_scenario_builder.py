"""One scenario-to-objects builder: every field of a layer table reaches the built layer, and the
bench's derived cases run the layers their scenario says (a second builder once dropped
``output_weight`` there)."""

from __future__ import annotations

import copy
import tomllib
from typing import Any

import numpy as np
import pytest
from hand_tunings import hand_scenario

import flatctl as fc
from flatctl.scenario.builder import build_scenario
from flatctl.studies.bench import TIME_ONLY_BARRIER, constraints_scenario, horizon_scenario


def _plain(value: Any) -> Any:
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    if isinstance(value, (list, tuple, np.ndarray)):
        return tuple(_plain(v) for v in np.asarray(value, dtype=object).reshape(-1))
    return type(value).__name__


def describe(layer: Any) -> dict[str, Any]:
    """Every setting of a layer and its barrier, as plain values (callables by their label)."""
    out = {
        k: _plain(v)
        for k, v in vars(layer).items()
        if k not in ("cost", "constraints", "barrier") and not k.startswith("__")
    }
    barrier = layer.barrier
    if barrier is None:  # the layer's derived default
        out["barrier"] = ("default",)
        return out
    settings = sorted((k, _plain(v)) for k, v in vars(barrier).items() if k != "schedule")
    out["barrier"] = (type(barrier).__name__, *settings)
    return out


@pytest.fixture(scope="module")
def wmr_data() -> dict[str, Any]:
    # the hand tuning: its output layer gives c as an expression, which the fields below change
    data = tomllib.loads(hand_scenario("wmr_paper").read_text())
    data["simulation"]["jit"] = False
    return data


def _layers(data: dict[str, Any]) -> list[dict[str, Any]]:
    return [describe(layer) for layer in build_scenario(data).cascade.layers]


# (section, changes): each change alone must alter what the builder makes of that section
CHANGES = [
    ("input_layer", {"c0": 25.0}),
    ("input_layer", {"rate": 0.7}),
    ("input_layer", {"c_max": 500.0}),
    ("input_layer", {"gain": 45.0}),
    ("input_layer", {"output_weight": 0.02}),
    ("input_layer", {"initial": "projected"}),
    ("input_layer", {"reach": 0.5}),
    ("input_layer", {"barrier": "relaxed"}),
    ("input_layer", {"barrier": "relaxed", "delta": 0.02}),
    ("input_layer", {"barrier": "relaxed", "degree": 6}),
    ("input_layer", {"barrier": "relaxed", "tolerance": 0.5}),
    ("input_layer", {"deviation_scale": "box"}),
    ("input_layer", {"deviation_scale": 0.5}),
    ("output_layer", {"reach": 0.3}),
    ("output_layer", {"coefficients": [60.0, 12.0]}),
    ("output_layer", {"c": "10 + t"}),
]


@pytest.mark.parametrize(("section", "change"), CHANGES)
def test_every_layer_field_reaches_the_built_layer(
    wmr_data: dict[str, Any], section: str, change: dict[str, Any]
) -> None:
    base = _layers(wmr_data)
    data = copy.deepcopy(wmr_data)
    data[section].update(change)
    index = 0 if section == "output_layer" else 1
    assert _layers(data)[index] != base[index], change


def test_plain_output_barrier_fields_reach_the_built_layer(wmr_data: dict[str, Any]) -> None:
    data = copy.deepcopy(wmr_data)
    for key in ("c", "reach"):
        data["output_layer"].pop(key)
    base = _layers(data)[0]
    for change in ({"c0": 7.0}, {"rate": 0.9}, {"c_max": 30.0}, {"poles": [-4.0, -5.0]}):
        moved = copy.deepcopy(data)
        moved["output_layer"].update(change)
        if "poles" in change:
            moved["output_layer"].pop("coefficients")
        assert _layers(moved)[0] != base, change


def test_the_bench_cases_run_the_scenarios_input_layer(wmr_data: dict[str, Any]) -> None:
    scenario_layers = _layers(wmr_data)
    assert scenario_layers[1]["output_weight"] == wmr_data["input_layer"]["output_weight"]
    horizon_layers = horizon_scenario(wmr_data, 5.0).cascade.layers
    horizon = [describe(layer) for layer in horizon_layers]
    # the run-length case changes only the input barrier's cap (the scenario has none)
    expected = dict(scenario_layers[1])
    assert horizon[1]["barrier"] != expected.pop("barrier")
    assert {k: v for k, v in horizon[1].items() if k != "barrier"} == expected
    assert ("c_max", 1000.0) in horizon[1]["barrier"]
    base_output = build_scenario(wmr_data).cascade.layers[0]
    np.testing.assert_array_equal(  # the target system's coefficients
        horizon_layers[0].target_coefficients(2), base_output.target_coefficients(2)
    )
    walls = constraints_scenario(wmr_data, 10)
    walls_layers = [describe(layer) for layer in walls.cascade.layers]
    assert walls_layers[1] == scenario_layers[1]  # the input layer as the scenario says
    assert len(walls.output_constraints) == 10
    # the output layer: the search's time-only barrier, the scenario's reach and target system
    expected = {k: v for k, v in scenario_layers[0].items() if k != "barrier"}
    assert {k: v for k, v in walls_layers[0].items() if k != "barrier"} == expected
    walls_barrier = dict(walls_layers[0]["barrier"][1:])
    assert {k: walls_barrier[k] for k in TIME_ONLY_BARRIER} == TIME_ONLY_BARRIER
    assert walls_barrier["reach"] == wmr_data["output_layer"]["reach"]
    np.testing.assert_array_equal(
        walls.cascade.layers[0].target_coefficients(2), base_output.target_coefficients(2)
    )


def test_the_constraint_case_drops_the_stateful_law_of_the_bundled_scenario() -> None:
    bundled = tomllib.loads(fc.bundled_scenario("wmr_paper").read_text())
    assert bundled["output_layer"].get("law") == "anticipating"  # else this test checks nothing
    layer = constraints_scenario(bundled, 3).cascade.layers[0]
    assert layer.law is None and layer.anti_windup is None
    assert len(layer.constraints) == 3


def test_a_circle_reference_in_a_scenario_file(wmr_data: dict[str, Any]) -> None:
    data = copy.deepcopy(wmr_data)
    data["reference"] = {"type": "circle", "center": [0.0, 0.0], "radius": 2.0, "rate": 0.5}
    reference = build_scenario(data).cost.reference
    assert isinstance(reference, fc.CircleReference)
    np.testing.assert_allclose(
        reference.numeric([0.0, 2 * np.pi]), [[2.0, 0.0], [-2.0, 0.0]], atol=1e-12
    )
    data["reference"]["times"] = [0.0, 1.0]
    with pytest.raises(fc.ScenarioError, match="not a field of a circle reference"):
        build_scenario(data)


@pytest.mark.parametrize("bad", [-1.0, 0.0, "wide"])
def test_a_bad_deviation_scale_names_the_field(wmr_data: dict[str, Any], bad: Any) -> None:
    data = copy.deepcopy(wmr_data)
    data["input_layer"]["deviation_scale"] = bad
    with pytest.raises(fc.ScenarioError, match=r"input_layer\.deviation_scale"):
        build_scenario(data)


def test_the_build_table_runs_the_loop_of_the_constraint_cases() -> None:
    from flatctl.scenario.builder import parse_scenario
    from flatctl.studies.speed import wmr_with_halfspaces

    bundled = tomllib.loads(fc.bundled_scenario("wmr_paper").read_text())
    table = parse_scenario(wmr_with_halfspaces(3), "<build table>")
    case = constraints_scenario(bundled, 3)
    assert [describe(layer) for layer in table.cascade.layers] == [
        describe(layer) for layer in case.cascade.layers
    ]
    assert len(table.output_constraints) == len(case.output_constraints) == 3
