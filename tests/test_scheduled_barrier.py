"""A penalty schedule ``c(t)`` of the user's (:class:`flatctl.ScheduledLogBarrier`).

It must be the same law as :class:`flatctl.LogBarrier` when given the same schedule, refuse a
schedule that is not positive and finite over the run (naming the time and value, before anything
is integrated), and be reachable from a scenario file as ``c = "..."``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hand_tunings import hand_scenario
from hypothesis import given, settings
from hypothesis import strategies as st

import flatctl as fc
from flatctl.constraints import Box, HalfSpace
from flatctl.errors import ConfigurationError, ScenarioError
from flatctl.scenario.builder import parse_scenario
from flatctl.systems import DoubleIntegrator

SCENARIO = hand_scenario("double_integrator").read_text()  # c0 = 2.0, rate = 0.5, poles
C0 = "c0 = 2.0\nrate = 0.5\n"

TOL = {"rtol": 1e-10, "atol": 1e-12}


def _cascade(barrier: fc.LogBarrier, limits: bool = True) -> fc.Cascade:
    wall = HalfSpace(normal=[1.0], offset=lambda t: -1.0 - 0.2 * t)  # y <= 1 + 0.2 t
    layers: list = [
        fc.OutputTVO(fc.Tracking(np.array([3.0])), [wall], barrier=barrier, poles=[-4, -4])
    ]
    if limits:
        layers.append(
            fc.InputTVO([Box([-20.0], [20.0])], barrier=fc.LogBarrier(20.0, 0.5), gain=30.0)
        )
    return fc.Cascade(DoubleIntegrator(1), layers)


@settings(deadline=None, max_examples=5)
@given(c0=st.floats(0.5, 20.0), rate=st.floats(0.0, 1.5))
def test_schedule_of_the_exponential_is_the_log_barrier(c0: float, rate: float) -> None:
    # without input limits the nominal input is applied: the wall holds for any schedule
    x0 = np.array([0.0, 0.0])
    plain = fc.simulate(_cascade(fc.LogBarrier(c0, rate), limits=False), x0, 2.0, **TOL)
    exp_schedule = fc.ScheduledLogBarrier(lambda t: c0 * ca.exp(rate * t))
    scheduled = fc.simulate(_cascade(exp_schedule, limits=False), x0, 2.0, **TOL)
    np.testing.assert_allclose(scheduled.c_output, plain.c_output, rtol=1e-12)
    np.testing.assert_allclose(scheduled.states, plain.states, atol=1e-8)
    np.testing.assert_allclose(scheduled.eta, plain.eta, atol=1e-7)


def test_a_rising_schedule_brings_the_output_closer_to_the_wall() -> None:
    """The barrier's offset from an active wall is ~1/c: raising c late closes it."""
    x0 = np.array([0.0, 0.0])
    flat = fc.simulate(_cascade(fc.LogBarrier(5.0)), x0, 4.0, **TOL)
    rising = fc.simulate(
        _cascade(fc.ScheduledLogBarrier(lambda t: 5.0 + 195.0 / (1 + ca.exp(-4 * (t - 2.0))))),
        x0,
        4.0,
        **TOL,
    )
    early, late = flat.times < 1.0, flat.times > 3.5
    np.testing.assert_allclose(rising.y[early], flat.y[early], atol=0.05)
    gap_flat = -flat.output_constraints[late, 0]
    gap_rising = -rising.output_constraints[late, 0]
    assert np.all(gap_rising > 0) and np.all(gap_rising < gap_flat / 10)


def test_a_schedule_that_turns_negative_is_refused_with_its_time() -> None:
    barrier = fc.ScheduledLogBarrier(lambda t: 20.0 - 10.0 * t, label="20 - 10 t")
    with pytest.raises(
        ConfigurationError,
        match=r"ScheduledLogBarrier 20 - 10 t: c\(t\) must stay positive and finite, got "
        r"-0.01 at t = 2.001 s",
    ):
        fc.simulate(_cascade(barrier), np.zeros(2), 3.0)
    fc.simulate(_cascade(barrier), np.zeros(2), 1.9)  # positive on [0, 1.9]: runs


def test_a_vector_schedule_is_refused() -> None:
    with pytest.raises(ConfigurationError, match=r"c\(t\) must be a scalar, got 2 values"):
        fc.ScheduledLogBarrier(lambda t: ca.vertcat(t, t))


def test_scenario_key_c_builds_a_schedule() -> None:
    assert C0 in SCENARIO
    text = SCENARIO.replace(C0, 'c = "2 + 30 / (1 + exp(-8 * (t - 0.8)))"\n')
    scenario = parse_scenario(text, "tiny.toml")
    barrier = scenario.cascade.closed_loop.layers_of(fc.OutputTVO)[0].barrier
    assert isinstance(barrier, fc.ScheduledLogBarrier)
    assert float(ca.DM(barrier.penalty(0.8))) == pytest.approx(17.0)
    result = fc.simulate(scenario.cascade, scenario.x0, scenario.t_final)
    np.testing.assert_allclose(
        result.c_output, 2 + 30 / (1 + np.exp(-8 * (result.times - 0.8))), rtol=1e-12
    )


def test_scenario_refuses_c_with_c0_and_a_negative_schedule() -> None:
    both = SCENARIO.replace(C0, C0 + 'c = "2 + t"\n')
    with pytest.raises(
        ScenarioError, match=r"tiny.toml:\d+: field 'output_layer.c': give either c or c0, rate"
    ):
        parse_scenario(both, "tiny.toml")
    negative = SCENARIO.replace(C0, 'c = "1 - 2 * t"\n')
    with pytest.raises(
        ScenarioError,
        match=r"field 'output_layer.c': ScheduledLogBarrier '1 - 2 \* t': c\(t\) must stay "
        r"positive and finite, got -0.002 at t = 0.501 s",
    ):
        parse_scenario(negative, "tiny.toml")
    malformed = SCENARIO.replace(C0, 'c = "2 ^ t"\n')
    with pytest.raises(ScenarioError) as err:
        parse_scenario(malformed, "tiny.toml")
    message = str(err.value)  # one field named, once: the schedule's, not the poles'
    assert message.count("field ") == 1 and "'output_layer.c'" in message, message


# ----------------------------------------------------------------------------- reach


@settings(deadline=None)
@given(reach=st.floats(0.01, 10.0), c0=st.floats(0.1, 100.0))
def test_barrier_with_reach_is_log_near_the_boundary_and_fades_beyond(
    reach: float, c0: float
) -> None:
    s = ca.SX.sym("s")
    barrier = fc.LogBarrier(c0, reach=reach)
    b = barrier.slack_barrier(s)
    f = ca.Function("b", [s], [b, ca.gradient(b, s), ca.hessian(b, s)[0]])
    grid = reach * np.logspace(-6, 1.3, 200)
    value, slope, curvature = (np.asarray(v).reshape(-1) for v in f(grid.reshape(1, -1)))
    assert np.all(slope < 0) and np.all(curvature > 0)  # decreasing and convex: a barrier
    near = grid < 1e-4 * reach
    np.testing.assert_allclose(value[near], -np.log(grid[near]), rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(slope, -1.0 / (reach * np.expm1(grid / reach)), rtol=1e-9)
    assert np.all(grid * np.abs(slope) <= 1.0 + 1e-12)  # each constraint's gap share <= 1/c
    far = grid > 5 * reach
    assert np.all(grid[far] * np.abs(slope[far]) < 0.04)  # > 25 times weaker than log's 1/s


def test_reach_is_validated_and_read_from_a_scenario() -> None:
    with pytest.raises(ConfigurationError, match=r"reach must be positive and finite, got 0"):
        fc.LogBarrier(1.0, reach=0.0)
    text = SCENARIO.replace(C0, C0 + "reach = 0.5\n")
    barrier = parse_scenario(text).cascade.closed_loop.layers_of(fc.OutputTVO)[0].barrier
    assert barrier.reach == 0.5 and "reach=0.5" in repr(barrier)
    scheduled = SCENARIO.replace(C0, 'c = "2 + t"\nreach = 0.25\n')
    barrier = parse_scenario(scheduled).cascade.closed_loop.layers_of(fc.OutputTVO)[0].barrier
    assert isinstance(barrier, fc.ScheduledLogBarrier) and barrier.reach == 0.25
    relaxed = SCENARIO.replace(C0, C0 + 'barrier = "relaxed"\nreach = 0.5\n')
    with pytest.raises(ScenarioError, match=r"'output_layer.reach': is for the log barrier"):
        parse_scenario(relaxed)
    with pytest.raises(ScenarioError, match=r"'output_layer.reach': must be > 0"):
        parse_scenario(SCENARIO.replace(C0, C0 + "reach = -1.0\n"))
