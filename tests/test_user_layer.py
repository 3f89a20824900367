"""A user's layer is first-class: ports, signals, constraints, reuse, and parameter changes.

The layer below is written the way a user would write it, outside the package: a stateful
first-order filter on the nominal input, placed between the output and the input layer.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import flatctl as fc
from flatctl.constraints import Box, HalfSpace
from flatctl.errors import AlgebraicLoopError, ConfigurationError, ConstraintViolation
from flatctl.layers import BuildContext, Layer
from flatctl.systems import DoubleIntegrator, PlanarQuadrotor, WheeledMobileRobot


class FirstOrderFilter(Layer):
    """``w' = (u_in - w) / tau``, output ``u = w``; optional constraints on ``w``."""

    input_ports = ("u",)
    output_ports = ("u",)

    def __init__(self, tau: float, constraints: tuple = (), name: str = "filter") -> None:
        super().__init__(name)
        self.tau = tau
        self.constraints = tuple(constraints)

    def declare(self, ctx: BuildContext) -> None:
        ctx.new_state(self.name, ctx.system.n_inputs)

    def outputs(self, ctx: BuildContext, inputs: dict[str, Any]) -> dict[str, Any]:
        w = ctx.state_of(self.name)
        values = ctx.constrain(self.name, self.constraints, w, kind="input", where="w")
        ctx.monitor(self.name, "lag", inputs["u"] - w)
        ctx.monitor(self.name, "constraints", values)
        return {"u": w}

    def state_rate(self, ctx: BuildContext, inputs: dict[str, Any]) -> None:
        w = ctx.state_of(self.name)
        ctx.set_rate(w, (inputs["u"] - w) / self.tau)

    def initial_state(self, system: Any, inputs: dict[str, np.ndarray], t0: float) -> np.ndarray:
        return np.asarray(inputs["u"], float)


def _problem() -> tuple[Any, fc.OutputTVO, fc.InputTVO, list[float]]:
    robot = WheeledMobileRobot()
    ref = fc.SplineReference([0, 1, 2, 3], [(0, -3), (1, -2.5), (2, -3), (3, -2)])
    wall = HalfSpace(normal=[1, 2], offset=lambda t: 0.2 * t - 0.1)
    out = fc.OutputTVO(
        fc.Tracking(ref), [wall], fc.LogBarrier(10.0, 1.0, c_max=18.0), poles=[-6.0, -6.0]
    )
    inp = fc.InputTVO([Box([-3.0, -2.0], [3.0, 2.0])], fc.LogBarrier(20.0, 0.5), gain=60.0)
    return robot, out, inp, [0.0, -3.0, 1.1526, 1.0]


def test_a_user_layer_composes_mid_cascade_and_its_monitors_reach_the_result(tmp_path) -> None:
    robot, out, inp, x0 = _problem()
    filt = FirstOrderFilter(0.05, [Box([-50.0, -50.0], [50.0, 50.0])])
    cascade = fc.Cascade(robot, [out, filt, inp])
    assert cascade.wires[("filter", "u")] == ("output_tvo", "u")
    assert cascade.wires[("input_tvo", "u")] == ("filter", "u")
    result = fc.simulate(cascade, x0, 1.0)
    lag = result.signals["filter.lag"]
    assert lag.shape == (result.times.size, 2)
    # the monitor is what the layer says it is: u_in - w, with w the filter's own state
    w = result.controller_states[:, :2]
    np.testing.assert_allclose(lag, result.u_nominal - w, atol=1e-9)
    assert lag[0] == pytest.approx([0.0, 0.0], abs=1e-12)  # w(0) = u_in(0)
    # its constraints are guarded like the bundled layers' ones
    assert "filter.constraints" in result.signals
    # the filter's box, the input box and the regularity guard (speed >= 0.02 m/s)
    assert result.input_constraints.shape[1] == 4 + 4 + 1
    # every layer's monitors are there, and they round-trip through a file
    for name in ("output_tvo.eta", "output_tvo.c", "input_tvo.sigma", "input_tvo.requested"):
        assert name in result.signals
    loaded = fc.Result.load(result.save(tmp_path / "run.npz"))
    assert loaded == result
    assert set(loaded.signals) == set(result.signals)


def test_a_user_layers_constraints_are_validated() -> None:
    robot, out, inp, x0 = _problem()
    wrong_size = FirstOrderFilter(0.05, [Box([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0])])
    with pytest.raises(ConfigurationError, match="size 3"):
        _ = fc.Cascade(robot, [out, wrong_size, inp]).closed_loop
    crossing = FirstOrderFilter(0.05, [Box(lambda t: [20.0 * t - 9.0, -9.0], [9.0, 9.0])])
    with pytest.raises(ConfigurationError, match="lower"):
        fc.simulate(fc.Cascade(robot, [out, crossing, inp]), x0, 1.0)
    tight = FirstOrderFilter(0.05, [Box([-1e-3, -1e-3], [1e-3, 1e-3])])
    with pytest.raises(fc.InfeasibleStartError, match="filter"):
        fc.simulate(fc.Cascade(robot, [out, tight, inp]), x0, 1.0)


def test_a_lost_user_constraint_raises_with_its_name() -> None:
    robot, out, inp, x0 = _problem()
    # the filter's output is not protected by any barrier: a bound it reaches is lost
    filt = FirstOrderFilter(0.05, [Box([-10.0, -10.0], [10.0, 0.9])])
    with pytest.raises(ConstraintViolation, match="filter"):
        fc.simulate(fc.Cascade(robot, [out, filt, inp]), x0, 3.0)


def test_the_same_layer_instances_serve_two_cascades_and_two_plants() -> None:
    robot, out, inp, x0 = _problem()
    filt = FirstOrderFilter(0.05)
    first = fc.simulate(fc.Cascade(robot, [out, filt, inp]), x0, 1.0)
    other = fc.simulate(fc.Cascade(WheeledMobileRobot(), [out, filt, inp]), x0, 1.0)
    other.meta = dict(first.meta)  # timings differ between runs; everything else must not
    assert other == first
    # the same layers on another plant, then the first problem again: nothing leaked between
    di = fc.simulate(fc.Cascade(DoubleIntegrator(2), [out, filt, inp]), [0, -3, 1, 0.5], 1.0)
    assert di.states.shape[1] == 4
    again = fc.simulate(fc.Cascade(robot, [out, filt, inp]), x0, 1.0)
    np.testing.assert_array_equal(again.states, first.states)
    np.testing.assert_array_equal(again.u, first.u)


def test_a_nested_cascade_declares_its_ports_and_runs_like_the_flat_one() -> None:
    robot, out, inp, x0 = _problem()
    filt = FirstOrderFilter(0.05)
    inner = fc.Cascade(robot, [filt, inp], name="actuation")
    assert inner.input_ports == ("x", "u")
    assert inner.output_ports[0] == "u"
    nested = fc.Cascade(robot, [out, inner])
    flat = fc.Cascade(robot, [out, filt, inp])
    a, b = fc.simulate(nested, x0, 1.0), fc.simulate(flat, x0, 1.0)
    np.testing.assert_allclose(a.states, b.states, rtol=0, atol=1e-10)
    assert set(a.signals) == set(b.signals)
    with pytest.raises(AlgebraicLoopError, match="nested in another cascade"):
        _ = inner.closed_loop


def _changes() -> list[tuple[str, Any]]:
    return [
        ("filter.tau", 0.12),
        ("input_tvo.gain", 25.0),
        ("input_tvo.barrier.c0", 12.0),
        ("output_tvo.poles", [-4.0, -5.0]),
        ("output_tvo.barrier.rate", 0.5),
    ]


@settings(max_examples=5, deadline=None)
@given(change=st.sampled_from(_changes()))
def test_a_parameter_changed_after_a_run_takes_effect_on_the_next_run(change: Any) -> None:
    path, value = change

    def build() -> tuple[Any, dict[str, Any]]:
        robot, out, inp, _ = _problem()
        filt = FirstOrderFilter(0.05)
        return fc.Cascade(robot, [out, filt, inp]), {
            "filter": filt,
            "input_tvo": inp,
            "output_tvo": out,
        }

    cascade, layers = build()
    x0 = [0.0, -3.0, 1.1526, 1.0]
    before = fc.simulate(cascade, x0, 0.5)
    owner, *attrs = path.split(".")
    target = layers[owner]
    for name in attrs[:-1]:
        target = getattr(target, name)
    setattr(target, attrs[-1], value)
    after = fc.simulate(cascade, x0, 0.5)
    fresh_cascade, fresh_layers = build()
    target = fresh_layers[owner]
    for name in attrs[:-1]:
        target = getattr(target, name)
    setattr(target, attrs[-1], value)
    fresh = fc.simulate(fresh_cascade, x0, 0.5)
    assert not np.array_equal(after.states, before.states)
    np.testing.assert_allclose(after.states, fresh.states, rtol=0, atol=1e-12)


def test_a_plant_parameter_changed_after_a_build_rebuilds_the_maps() -> None:
    quad = PlanarQuadrotor()
    f_before = quad.functions["dynamics"]
    x, u = np.r_[0, 0, 0.1, 0, 0, 0, 9.81, 0], np.zeros(2)
    before = np.asarray(f_before(x, u)).reshape(-1)
    quad.mass = 2.0
    after = np.asarray(quad.functions["dynamics"](x, u)).reshape(-1)
    assert after[3] == pytest.approx(before[3] / 2.0)
    z, v = quad.forward(ca.DM(x), ca.DM(u))
    assert np.isfinite(np.asarray(z)).all() and np.isfinite(np.asarray(v)).all()


def test_a_misspelt_or_unknown_parameter_is_refused_not_ignored() -> None:
    _, out, inp, _ = _problem()
    with pytest.raises(ConfigurationError, match="no parameter 'tau'"):
        inp.tau = 0.3
    with pytest.raises(ConfigurationError, match="no parameter 'pole'"):
        out.pole = [-1.0, -1.0]
    with pytest.raises(ValueError, match="read-only"):
        inp.cost = np.eye(2)
        inp.cost[0, 0] = 5.0  # in place: refused (no version could see it)


def test_result_equality_compares_arrays() -> None:
    robot, out, inp, x0 = _problem()
    a = fc.simulate(fc.Cascade(robot, [out, inp]), x0, 0.2)
    b = fc.simulate(fc.Cascade(robot, [out, inp]), x0, 0.2)
    assert a != b  # the timings in meta differ
    b.meta = dict(a.meta)
    assert a == b
    assert a != fc.simulate(fc.Cascade(robot, [out, inp]), x0, 0.3)
