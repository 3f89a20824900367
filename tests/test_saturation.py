"""The cascade under saturation: the input layer's rate limit and the default output weight.

The rate limit (``InputTVO(rate_limit=r)``) must keep ``|du/dt| < r`` on a run where the plain
layer exceeds it, leave a layer without it bit-for-bit unchanged, keep strict feasibility against
a fixed box for any request (however far outside the box), and refuse a limit that is not
positive, naming the time. The default output weight (``output_weight="auto"``) must leave a
layer without an output layer upstream the plain one, equal ``output_weight=1`` after one, and
turn a run that used to end in ``IntegrationError`` with a runaway nominal input into a complete,
strictly feasible one.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import casadi as ca
import matplotlib.pyplot as plt
import numpy as np
import pytest
from closed_forms import TwoJointArm as Arm
from hypothesis import given
from hypothesis import strategies as st

import flatctl as fc
from flatctl.constraints import Box
from flatctl.errors import (
    AlgebraicLoopError,
    ConfigurationError,
    ConstraintViolation,
    IntegrationError,
    ScenarioError,
)
from flatctl.layers import BuildContext, Layer
from flatctl.plotting import inputs_figure
from flatctl.scenario.builder import parse_scenario
from flatctl.studies.campaign import check_result, generate_scenario
from flatctl.systems import DoubleIntegrator


def arm_cascade(rate_limit: Any = None) -> fc.Cascade:
    """Joint limits the reference leaves, torque limits that bind: the torque moves fast."""
    ref = fc.SplineReference(
        [0.0, 0.5, 1.0, 1.5], [(0.0, 0.0), (0.6, -0.4), (1.0, -0.6), (1.1, -0.5)]
    )
    joints = Box(lower=[-1.0, -0.55], upper=[0.9, 1.0])  # rad
    torque = Box(lower=[-2.0, -1.0], upper=[2.0, 1.0])  # N m
    return fc.Cascade(
        Arm(),
        [
            fc.OutputTVO(
                fc.Tracking(ref), [joints], barrier=fc.LogBarrier(5.0, 1.0), poles=[-5, -5]
            ),
            fc.InputTVO(
                [torque], barrier=fc.LogBarrier(20.0, 0.5), gain=40.0, rate_limit=rate_limit
            ),
        ],
    )


def max_rate(result: fc.Result) -> np.ndarray:
    """``max |du/dt|`` per input between samples, shape (m,)."""
    return np.max(np.abs(np.diff(result.u, axis=0)) / np.diff(result.times)[:, None], axis=0)


pytestmark = pytest.mark.filterwarnings("ignore::flatctl.engine.checks.ReferenceWarning")


@pytest.fixture(scope="module")
def arm_runs() -> dict[str, fc.Result]:
    return {
        "plain": fc.simulate(arm_cascade(), np.zeros(4), 1.0),
        "limited": fc.simulate(arm_cascade(10.0), np.zeros(4), 1.0),
    }


# ----------------------------------------------------------------------------- rate limit


def test_the_rate_limit_holds_where_the_plain_layer_exceeds_it(
    arm_runs: dict[str, fc.Result],
) -> None:
    plain, limited = arm_runs["plain"], arm_runs["limited"]
    assert max_rate(plain)[0] > 15.0  # the plain layer moves the shoulder torque faster
    assert np.all(max_rate(limited) <= 10.0)
    assert limited.max_violation() < 0  # every constraint kept strictly
    np.testing.assert_allclose(limited.signals["input_tvo.rate_limit"], 10.0)
    # It still tracks: better than a robot that stays at its start. (How much tracking a rate
    # limit costs is a property of the tuning, measured, not pinned here.)
    standing = np.asarray(limited.reference) - np.asarray(limited.y)[0]
    assert limited.rmse() < np.sqrt(np.mean(np.sum(standing**2, axis=1)))


def test_without_a_rate_limit_the_layer_is_bit_for_bit_the_plain_one() -> None:
    cascade = arm_cascade()
    first = fc.simulate(cascade, np.zeros(4), 0.3)
    cascade.layers[1].rate_limit = 10.0
    limited = fc.simulate(cascade, np.zeros(4), 0.3)
    cascade.layers[1].rate_limit = None
    again = fc.simulate(cascade, np.zeros(4), 0.3)
    assert not np.array_equal(first.u, limited.u)
    for name in ("states", "u", "u_nominal", "y"):
        assert np.array_equal(getattr(first, name), getattr(again, name)), name
    assert "input_tvo.rate_limit" not in again.signals


def test_a_time_varying_per_channel_limit() -> None:
    limit = lambda t: ca.vertcat(8.0 + 4.0 * t, 3.0)  # noqa: E731 (N m / s)
    result = fc.simulate(arm_cascade(limit), np.zeros(4), 1.0)
    r = np.asarray(result.signals["input_tvo.rate_limit"])
    rates = np.abs(np.diff(result.u, axis=0)) / np.diff(result.times)[:, None]
    assert np.all(rates <= np.maximum(r[1:], r[:-1]) * (1 + 1e-5))  # integration error
    assert result.max_violation() < 0


class Request(Layer):
    """Requests ``ur(t) = amp sin(freq t)``: far outside the box when ``amp`` is large."""

    input_ports = ()
    output_ports = ("u",)

    def __init__(self, amp: float, freq: float) -> None:
        super().__init__("request")
        self.amp, self.freq = amp, freq

    def outputs(self, ctx: BuildContext, inputs: dict[str, Any]) -> dict[str, Any]:
        return {"u": self.amp * ca.sin(self.freq * ctx.t)}


@given(
    amp=st.floats(0.1, 50.0),
    freq=st.floats(0.5, 30.0),
    width=st.floats(0.05, 2.0),
    r=st.floats(0.05, 20.0),
    c0=st.floats(1.0, 100.0),
    gain=st.floats(1.0, 100.0),
)
def test_a_fixed_box_is_kept_strictly_for_any_request_and_rate_limit(
    amp: float, freq: float, width: float, r: float, c0: float, gain: float
) -> None:
    layer = fc.InputTVO(
        [Box([-width], [width])], barrier=fc.LogBarrier(c0, 0.5), gain=gain, rate_limit=r
    )
    cascade = fc.Cascade(DoubleIntegrator(1), [Request(amp, freq), layer])
    result = fc.simulate(
        cascade, np.zeros(2), 0.5, method="cvodes", rtol=1e-9, atol=1e-11, max_num_steps=20000
    )
    u = np.asarray(result.u)[:, 0]
    assert np.all(np.abs(u) < width)
    assert np.all(max_rate(result) <= r * (1 + 1e-5))  # integration error


def test_a_limit_that_lags_a_moving_bound_raises_a_named_violation() -> None:
    # The upper bound falls at 4 N m/s, the torque may fall at 1 N m/s: the bound catches it.
    torque = Box(lower=[-3.0], upper=lambda t: 2.0 - 4.0 * t)
    layer = fc.InputTVO([torque], gain=30.0, rate_limit=1.0)
    cascade = fc.Cascade(DoubleIntegrator(1), [Request(1.5, 0.0), layer])
    with pytest.raises(ConstraintViolation, match=r"input constraint Box\.upper\[0\]"):
        fc.simulate(cascade, np.zeros(2), 1.0)


def test_rate_limits_that_are_not_positive_are_refused() -> None:
    system = DoubleIntegrator(2)
    box = Box([-1.0, -1.0], [1.0, 1.0])
    with pytest.raises(ConfigurationError, match="rate_limit must be positive"):
        fc.Cascade(system, [Request(1.0, 1.0), fc.InputTVO([box], rate_limit=[1.0, 0.0])])
    with pytest.raises(ConfigurationError, match="rate_limit has 3 entries"):
        fc.Cascade(system, [Request(1.0, 1.0), fc.InputTVO([box], rate_limit=[1.0, 1.0, 1.0])])
    cascade = fc.Cascade(
        DoubleIntegrator(1),
        [Request(1.0, 1.0), fc.InputTVO([Box([-1.0], [1.0])], rate_limit=lambda t: 1.0 - t)],
    )
    with pytest.raises(ConfigurationError, match=r"rate_limit must stay positive.*t = 1 s"):
        fc.simulate(cascade, np.zeros(2), 2.0)


SCENARIO = """
name = "tiny"
[system]
name = "double_integrator"
params = { dims = 1 }
[initial]
state = [0.0, 0.0]
[simulation]
t_final = 0.5
[reference]
times = [0.0, 0.5, 1.0, 1.5]
points = [[0.0], [0.5], [0.0], [0.2]]
degree = 3
[output_layer]
c0 = 2.0
[input_layer]
gain = 30.0
rate_limit = 4.0
[[input_layer.constraints]]
type = "box"
lower = [-1.0]
upper = [1.0]
"""


def test_the_scenario_key_sets_the_rate_limit() -> None:
    scenario = parse_scenario(SCENARIO, "tiny.toml")
    assert scenario.cascade.layers[1].rate_limit == 4.0
    timed = parse_scenario(SCENARIO.replace("= 4.0", '= "4.0 + t"'), "tiny.toml")
    assert callable(timed.cascade.layers[1].rate_limit)
    lines = SCENARIO.splitlines()
    line = next(i for i, text in enumerate(lines, 1) if text.startswith("rate_limit"))
    with pytest.raises(ScenarioError, match=rf"tiny.toml:{line}: field 'input_layer.rate_limit'"):
        parse_scenario(SCENARIO.replace("= 4.0", "= -4.0"), "tiny.toml")
    with pytest.raises(ScenarioError, match=r"field 'input_layer.rate_limit'.*t = 0.4"):
        parse_scenario(SCENARIO.replace("= 4.0", '= "0.4 - t"'), "tiny.toml")


def test_the_inputs_figure_gives_the_largest_rate_and_the_limit(
    arm_runs: dict[str, fc.Result],
) -> None:
    fig = inputs_figure({"IC-TVO": arm_runs["limited"]})
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    applied = next(text for text in labels if "applied" in text)
    peak = float(re.search(r"max \|du/dt\| ([0-9.]+)", applied).group(1))
    assert peak == pytest.approx(max_rate(arm_runs["limited"])[0], rel=1e-2)
    assert "(N m)/s" in applied and "limit 10" in applied
    plt.close(fig)
    fig = inputs_figure({"IC-TVO": arm_runs["plain"]})
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert not any("limit" in text for text in labels)
    plt.close(fig)


# ----------------------------------------------------------------------------- anti-windup


def test_the_auto_output_weight_needs_no_output_layer() -> None:
    # [request, InputTVO]: nothing provides barrier_curvature, so the layer is the plain one.
    layer = fc.InputTVO([Box([-1.0], [1.0])])
    assert layer.output_weight == "auto" and layer.beta(False) == 0.0
    cascade = fc.Cascade(DoubleIntegrator(1), [Request(2.0, 3.0), layer])
    assert ("input_tvo", "barrier_curvature") not in cascade.wires
    assert "barrier_curvature" not in cascade.input_ports  # not a cascade input either
    plain = fc.Cascade(
        DoubleIntegrator(1), [Request(2.0, 3.0), fc.InputTVO([Box([-1.0], [1.0])], output_weight=0)]
    )
    a, b = fc.simulate(cascade, np.zeros(2), 0.3), fc.simulate(plain, np.zeros(2), 0.3)
    assert np.array_equal(a.u, b.u) and np.array_equal(a.states, b.states)
    # A number > 0 still requires the port.
    with pytest.raises(AlgebraicLoopError, match="barrier_curvature"):
        fc.Cascade(
            DoubleIntegrator(1),
            [Request(2.0, 3.0), fc.InputTVO([Box([-1.0], [1.0])], output_weight=1.0)],
        )
    with pytest.raises(ConfigurationError, match="output_weight must be 'auto' or a number"):
        fc.InputTVO(output_weight="on")


def test_auto_is_the_plain_layer_while_the_request_is_inside_the_limits(
    arm_runs: dict[str, fc.Result],
) -> None:
    cascade = arm_cascade()
    assert cascade.wires[("input_tvo", "barrier_curvature")] == ("output_tvo", "barrier_curvature")
    # The arm's torque limits bind: the gated weight acts, the run differs from the plain one.
    plain = arm_cascade()
    plain.layers[1].output_weight = 0.0
    assert not np.array_equal(fc.simulate(plain, np.zeros(4), 1.0).u, arm_runs["plain"].u)
    # Far limits (the request stays inside by far more than the gate's band): the plain layer
    # to rounding (the gate is exactly 0; the expression graph differs by the zero term).
    far = [Box(lower=[-200.0, -100.0], upper=[200.0, 100.0])]
    auto, zero = arm_cascade(), arm_cascade()
    auto.layers[1].constraints = tuple(far)
    zero.layers[1].constraints = tuple(far)
    zero.layers[1].output_weight = 0.0
    a, b = fc.simulate(auto, np.zeros(4), 0.5), fc.simulate(zero, np.zeros(4), 0.5)
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.states, b.states, rtol=0, atol=1e-12)


RUNAWAY_DRAWS = json.loads((Path(__file__).parent / "data" / "runaway_draws.json").read_text())


@pytest.mark.parametrize(
    "draw", RUNAWAY_DRAWS["draws"], ids=lambda d: f"seed{d['seed']}-{d['index']}"
)
def test_a_runaway_nominal_input_that_ended_in_an_integration_error_now_completes(
    draw: dict[str, int],
) -> None:
    """Campaign draws (``tests/data/runaway_draws.json``, found by ``runaway_draws.py``) where
    the plain input layer's nominal input runs away (over 1000 times its bound) until CVODES
    gives up: with the default output weight each run completes, and the campaign's independent
    check finds it strictly feasible, regular and complete."""
    scenario = generate_scenario(draw["seed"], draw["index"])
    layer = scenario.cascade.layers[-1]
    assert layer.output_weight == "auto"
    layer.output_weight = 0.0
    with pytest.raises(IntegrationError) as info:
        fc.simulate(scenario.cascade, scenario.x0, scenario.t_final, **scenario.simulation)
    partial = info.value.partial
    bound = np.max(np.abs(np.concatenate([partial.input_upper, partial.input_lower])), axis=0)
    assert np.any(np.max(np.abs(partial.u_nominal), axis=0) > 1e3 * bound), (
        "not a runaway draw any more: regenerate tests/data/runaway_draws.json"
    )
    layer.output_weight = "auto"
    result = fc.simulate(scenario.cascade, scenario.x0, scenario.t_final, **scenario.simulation)
    assert check_result(scenario, result)[0] == []
    assert result.max_violation() < 0
