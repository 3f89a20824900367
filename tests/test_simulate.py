"""Tests of :func:`flatctl.simulate`: checks before integrating, errors raised during a run, and
the contents of a successful run.

Before integrating: an initial state of the wrong size or not finite is a ``ConfigurationError``,
a singular one (WMR at speed 0, quadrotor at thrust 0) a ``SingularityError``, one outside an
output or input constraint an ``InfeasibleStartError``. During a run: a trajectory pushed through a
constraint (an input box too tight for the output constraint, or a wall faster than the robot)
raises ``ConstraintViolation`` with ``.time``, ``.constraint``, ``.value`` and ``.partial`` (a
``Result`` whose last sample is the violation), for CVODES and RK4 alike.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import flatctl as fc
from flatctl.constraints import Box, HalfSpace
from flatctl.errors import (
    ConfigurationError,
    ConstraintViolation,
    InfeasibleStartError,
    IntegrationError,
    SingularityError,
)
from flatctl.layers import BuildContext, Layer
from flatctl.systems import DoubleIntegrator, PlanarQuadrotor, WheeledMobileRobot


def di_cascade(wall: float = 5.0, a_max: float = 10.0, target: float = 0.0) -> fc.Cascade:
    """One-axis double integrator below a wall ``p < wall`` with ``|a| < a_max``."""
    return fc.Cascade(
        DoubleIntegrator(1),
        [
            fc.OutputTVO(
                fc.Tracking([target]),
                [HalfSpace([1.0], -wall)],
                poles=[-2.0, -2.0],
                barrier=fc.LogBarrier(5.0, 0.3),
            ),
            fc.InputTVO(  # the plain layer (output_weight 0): these tests pin its errors
                [Box([-a_max], [a_max])],
                barrier=fc.LogBarrier(20.0, 0.3),
                gain=20.0,
                output_weight=0,
            ),
        ],
    )


# ----------------------------------------------------------------------------- before integrating


@given(data=st.data(), t0=st.floats(0.0, 2.0), with_input_layer=st.booleans())
def test_start_outside_an_output_constraint_is_refused(
    data: Any, t0: float, with_input_layer: bool
) -> None:
    wall = data.draw(st.floats(-2.0, 2.0), label="wall")
    p0 = wall + data.draw(st.floats(1e-3, 3.0), label="beyond")  # past the wall
    cascade = di_cascade(wall=wall)
    if not with_input_layer:
        cascade = fc.Cascade(DoubleIntegrator(1), [cascade.layers[0]])
    where = rf"outside the output constraint HalfSpace of output_tvo at t = {t0:g}"
    with pytest.raises(InfeasibleStartError, match=where):
        fc.simulate(cascade, [p0, 0.0], t0 + 0.5, t0=t0)


def test_start_on_the_boundary_is_refused_and_just_inside_is_accepted() -> None:
    cascade = fc.Cascade(DoubleIntegrator(1), [di_cascade(wall=1.0).layers[0]])
    with pytest.raises(InfeasibleStartError, match=r"HalfSpace .* value 0 must be < 0"):
        fc.simulate(cascade, [1.0, 0.0], 0.1)
    cascade = di_cascade(wall=1.0)
    with pytest.raises(InfeasibleStartError):
        fc.simulate(cascade, [1.0, 0.0], 0.1)
    result = fc.simulate(cascade, [1.0 - 1e-3, -1.0], 0.1)
    assert result.max_violation() < 0


def test_start_on_an_output_boundary_names_the_output_constraint() -> None:
    with pytest.raises(InfeasibleStartError, match="outside the output constraint HalfSpace"):
        fc.simulate(di_cascade(wall=1.0), [1.0, 0.0], 0.1)


def test_start_with_an_empty_input_set_is_refused() -> None:
    layer = fc.InputTVO([HalfSpace([1.0], 1.0), HalfSpace([-1.0], 1.0)], check_convexity=False)
    cascade = fc.Cascade(DoubleIntegrator(1), [fc.OutputTVO(fc.Tracking([0.0])), layer])
    with pytest.raises(InfeasibleStartError, match="no input strictly inside"):
        fc.simulate(cascade, [0.0, 0.0], 0.5)


@given(i=st.integers(0, 3), bad=st.sampled_from([np.nan, np.inf, -np.inf]))
def test_non_finite_initial_state_is_refused(i: int, bad: float) -> None:
    x0 = np.zeros(4)
    x0[i] = bad
    names = ("p0", "p1", "v0", "v1")
    with pytest.raises(ConfigurationError, match=rf"not finite in \['{names[i]}'\]"):
        fc.simulate(
            fc.Cascade(DoubleIntegrator(2), [fc.OutputTVO(fc.Tracking([0.0, 0.0]))]), x0, 0.5
        )


@given(n=st.integers(0, 9).filter(lambda n: n != 4))
def test_wrong_size_initial_state_is_refused(n: int) -> None:
    cascade = fc.Cascade(DoubleIntegrator(2), [fc.OutputTVO(fc.Tracking([0.0, 0.0]))])
    with pytest.raises(ConfigurationError, match=rf"must have 4 entries .* got {n}"):
        fc.simulate(cascade, np.zeros(n), 0.5)


@given(speed=st.floats(-2.0, 0.0), th=st.floats(-3.0, 3.0))
def test_wmr_at_rest_or_backwards_is_singular(speed: float, th: float) -> None:
    cascade = fc.Cascade(WheeledMobileRobot(), [fc.OutputTVO(fc.Tracking([1.0, 1.0]))])
    with pytest.raises(SingularityError, match=r"speed s = .* must be > 0"):
        fc.simulate(cascade, [0.0, 0.0, th, speed], 0.5)


def test_quadrotor_at_zero_thrust_is_singular() -> None:
    times = np.linspace(0.0, 3.0, 7)
    ref = fc.SplineReference(times, np.zeros((7, 2)), degree=5)
    cascade = fc.Cascade(PlanarQuadrotor(), [fc.OutputTVO(fc.Tracking(ref))])
    with pytest.raises(SingularityError, match="thrust T = 0 must be > 0"):
        fc.simulate(cascade, np.zeros(8), 0.5)


def test_bad_options_are_refused() -> None:
    cascade = di_cascade()
    with pytest.raises(ConfigurationError, match="method must be one of"):
        fc.simulate(cascade, [0.0, 0.0], 1.0, method="euler")
    with pytest.raises(ConfigurationError, match="dt must be positive"):
        fc.simulate(cascade, [0.0, 0.0], 1.0, dt=-1e-3)
    with pytest.raises(ConfigurationError, match="t_final must be finite and > t0"):
        fc.simulate(cascade, [0.0, 0.0], 0.0)
    with pytest.raises(ConfigurationError, match="t_final must be finite and > t0"):
        fc.simulate(cascade, [0.0, 0.0], float("nan"))
    with pytest.raises(ConfigurationError, match="neither a Cascade nor a baseline"):
        fc.simulate(object(), [0.0, 0.0], 1.0)


@pytest.mark.parametrize("method", ["cvodes", "rk4"])
def test_t_final_off_the_output_grid_is_refused_not_rounded(method: str) -> None:
    cascade = di_cascade()
    with pytest.raises(
        ConfigurationError,
        match=r"simulate: t_final = 1.0004 s is not on the output grid t0 \+ k dt \(t0 = 0 s, "
        r"dt = 0.001 s\): the run would end at 1 s instead",
    ):
        fc.simulate(cascade, [0.0, 0.0], 1.0004, method=method, dt=1e-3)
    with pytest.raises(ConfigurationError, match=r"t_final = 0.0004 s is not on the output grid"):
        fc.simulate(cascade, [0.0, 0.0], 0.0004, method=method, dt=1e-3)
    result = fc.simulate(cascade, [0.0, 0.0], 0.3, t0=0.1, method=method, dt=1e-3)
    assert result.times[0] == 0.1 and result.times[-1] == pytest.approx(0.3, abs=1e-12)


# ----------------------------------------------------------------------------- during a run


def check_violation(exc: ConstraintViolation, kind: str = "output") -> None:
    """The error's fields and its partial result agree: last sample = the violation."""
    partial = exc.partial
    assert isinstance(partial, fc.Result)
    assert partial.meta.get("partial") is True
    assert exc.time == pytest.approx(partial.times[-1], abs=1e-12)
    values = partial.output_constraints if kind == "output" else partial.input_constraints
    labels = partial.output_labels if kind == "output" else partial.input_labels
    j = labels.index(exc.constraint)
    assert exc.value == pytest.approx(values[-1, j], rel=1e-12, abs=1e-15)
    assert exc.value >= 0
    assert np.all(partial.output_constraints[:-1] < 0)
    assert np.all(partial.input_constraints[:-1] < 0)
    n = partial.times.size
    for name in ("states", "controller_states", "y", "u", "u_nominal", "eta", "sigma"):
        assert getattr(partial, name).shape[0] == n, name
    assert np.allclose(np.diff(partial.times), partial.meta["dt"])
    assert f"t = {exc.time:.4f} s" in str(exc)


@given(data=st.data(), method=st.sampled_from(["cvodes", "rk4"]))
def test_input_box_too_tight_for_the_wall_is_a_constraint_violation(data: Any, method: str) -> None:
    """Moving at ``v0`` towards a wall at ``d`` with ``|a| < a_max`` and ``v0^2 / (2 a_max) > d``:
    even full braking from the start crosses the wall."""
    d = data.draw(st.floats(0.2, 1.0), label="wall distance")
    a_max = data.draw(st.floats(0.2, 1.0), label="a_max")
    v0 = np.sqrt(2 * a_max * d * data.draw(st.floats(1.5, 3.0), label="overshoot"))
    cascade = di_cascade(wall=d, a_max=a_max, target=d + 1.0)
    with pytest.raises(ConstraintViolation, match="strict feasibility lost") as info:
        fc.simulate(cascade, [0.0, v0], 5.0, method=method)
    exc = info.value
    # the wall goes first; with RK4 the stiff input layer pinned at its bound may slip first
    kind = "output" if exc.constraint == "HalfSpace" else "input"
    assert kind == "output" or method == "rk4", str(exc)
    if kind == "input":
        check_violation(exc, "input")
        return
    # no earlier than full throttle, no later than full braking (|ub| < a_max)
    t_throttle = (np.sqrt(v0**2 + 2 * a_max * d) - v0) / a_max
    t_brake = (v0 - np.sqrt(v0**2 - 2 * a_max * d)) / a_max
    assert t_throttle - 2e-3 <= exc.time <= t_brake + 2e-3, (t_throttle, exc.time, t_brake)
    check_violation(exc)
    assert np.all(np.abs(exc.partial.u[:-1]) < a_max)  # the input layer kept the box


@given(data=st.data(), method=st.sampled_from(["cvodes", "rk4"]))
def test_a_wall_faster_than_the_robot_is_a_constraint_violation(data: Any, method: str) -> None:
    speed = data.draw(st.floats(1.0, 3.0), label="wall speed")
    gap = data.draw(st.floats(0.2, 1.0), label="gap")
    wall = HalfSpace([0.0, -1.0], lambda t: -gap + speed * t)  # y1 > -gap + speed t
    cascade = fc.Cascade(
        DoubleIntegrator(2),
        [
            # the barrier given (the engine's report is tested, not the defaults: with the
            # default reach, RK4's fixed step meets a NaN stage first, an IntegrationError)
            fc.OutputTVO(
                fc.Tracking([0.0, 0.0]),
                [wall],
                barrier=fc.LogBarrier(0.5, rate=2.0, c_max=2.0),
                poles=[-2.0, -2.0],
            ),
            fc.InputTVO([Box([-0.5, -0.5], [0.5, 0.5])], gain=20.0, output_weight=0),
        ],
    )
    with pytest.raises(ConstraintViolation) as info:
        fc.simulate(cascade, [0.0, 0.0, 0.0, 0.0], 4.0, method=method)
    exc = info.value
    # the wall, or (RK4 on the stiff input layer pinned at its bound) the box, goes first
    kind = "output" if exc.constraint == "HalfSpace" else "input"
    assert kind == "output" or method == "rk4", str(exc)
    # |y1| <= 0.25 t^2 with |a| < 0.5 from rest: the wall at -gap + speed t meets y1 between
    # the times it meets -0.25 t^2 and 0.25 t^2
    t_first = 2.0 * (np.sqrt(speed**2 + gap) - speed)
    t_last = 2.0 * (speed - np.sqrt(speed**2 - gap))
    assert t_first - 2e-3 <= exc.time <= t_last + 2e-3, (t_first, exc.time, t_last)
    check_violation(exc, kind)


def test_run_into_a_singularity_raises_with_regular_samples_only() -> None:
    """The WMR must reverse to reach a point behind it: its speed goes to 0."""
    cascade = fc.Cascade(WheeledMobileRobot(), [fc.OutputTVO(fc.Tracking([-2.0, 0.0]))])
    for method in ("cvodes", "rk4"):
        with pytest.raises((SingularityError, IntegrationError)) as info:
            fc.simulate(cascade, [0.0, 0.0, 0.0, 1.0], 2.0, method=method)
        partial = info.value.partial
        assert partial is not None and partial.times.size >= 1
        assert np.all(partial.states[:, 3] > 0)


def test_integrator_failure_carries_time_state_and_partial() -> None:
    cascade = di_cascade()
    with pytest.raises(IntegrationError, match="CV_TOO_MUCH_WORK") as info:
        fc.simulate(cascade, [0.0, 0.1], 1.0, max_num_steps=1)
    exc = info.value
    assert exc.time is not None and 0.0 <= exc.time < 1.0
    assert exc.state is not None and np.all(np.isfinite(exc.state))
    assert isinstance(exc.partial, fc.Result)
    assert exc.partial.times[-1] <= exc.time + 1e-12
    assert np.allclose(exc.partial.states[0], [0.0, 0.1])


# ----------------------------------------------------------------------------- a successful run


@given(data=st.data(), method=st.sampled_from(["cvodes", "rk4"]))
def test_a_run_samples_every_signal_on_the_grid(data: Any, method: str) -> None:
    t0 = data.draw(st.floats(0.0, 1.0), label="t0")
    dt = data.draw(st.sampled_from([1e-3, 2e-3, 5e-3]), label="dt")
    x0 = np.array([data.draw(st.floats(-1.0, 1.0)), data.draw(st.floats(-1.0, 1.0))])
    cascade = di_cascade(wall=3.0, a_max=20.0, target=0.5)
    calls: list[float] = []
    result = fc.simulate(cascade, x0, t0 + 0.5, t0=t0, method=method, dt=dt, progress=calls.append)
    n = round(0.5 / dt) + 1
    assert result.times.shape == (n,)
    assert np.allclose(result.times, t0 + dt * np.arange(n), rtol=0, atol=1e-12)
    assert np.array_equal(result.states[0], x0)
    assert np.array_equal(result.y, result.states[:, :1])
    assert np.array_equal(result.u, result.controller_states)  # ub is applied
    assert result.eta.shape == (n, 2) and result.sigma.shape == (n, 1)
    assert result.output_constraints.shape == (n, 1) and result.input_constraints.shape == (n, 2)
    assert np.allclose(result.output_constraints[:, 0], result.y[:, 0] - 3.0)
    assert np.allclose(result.input_constraints, np.c_[-20.0 - result.u, result.u - 20.0])
    assert np.allclose(result.reference, 0.5)
    assert np.allclose(result.c_output, 5.0 * np.exp(0.3 * result.times))
    assert np.allclose(result.c_input, 20.0 * np.exp(0.3 * result.times))
    assert np.allclose(result.input_lower, -20.0) and np.allclose(result.input_upper, 20.0)
    assert result.meta["method"] == method and result.meta["dt"] == dt
    assert result.output_labels == ["HalfSpace"]
    assert result.input_labels == ["Box.lower[0]", "Box.upper[0]"]
    assert result.state_labels == ["p0", "v0", "input_tvo.ub[a0]"]
    assert calls and calls[-1] == pytest.approx(1.0) and calls == sorted(calls)


def test_a_baseline_is_simulated_by_its_own_method() -> None:
    class Baseline:
        def simulate(self, x0: Any, t_final: float, **kwargs: Any) -> Any:
            return ("ran", tuple(x0), t_final, kwargs["t0"])

    assert fc.simulate(Baseline(), [1.0, 2.0], 3.0, t0=0.5) == ("ran", (1.0, 2.0), 3.0, 0.5)


def test_repeated_runs_reuse_one_simulator_and_agree() -> None:
    cascade = di_cascade()
    a = fc.simulate(cascade, [0.2, 0.0], 0.5)
    b = fc.simulate(cascade, [0.2, 0.0], 0.5)
    assert len(cascade.closed_loop.cache["simulators"]) == 1
    assert np.array_equal(a.states, b.states)


class Hold(Layer):
    """A user layer without ports to the plant state: requests a constant input."""

    input_ports = ()
    output_ports = ("u",)

    def outputs(self, ctx: BuildContext, inputs: dict[str, Any]) -> dict[str, Any]:
        return {"u": ctx.t * 0 + 1.0}


def test_a_cascade_without_an_output_layer_runs_with_the_user_layer_as_nominal() -> None:
    cascade = fc.Cascade(DoubleIntegrator(1), [Hold(), fc.InputTVO([Box([-2.0], [2.0])])])
    result = fc.simulate(cascade, [0.0, 0.0], 0.5, rtol=1e-10, atol=1e-12)
    # the nominal input is the u of the first layer that makes one without reading one
    assert np.all(result.u_nominal == 1.0) and result.eta.shape == (result.times.size, 0)
    assert np.isnan(result.c_output).all() and result.output_constraints.shape[1] == 0
    # the plant integrates ub; ub -> 1 (the request) from ub(0) = barrier optimum
    assert np.allclose(
        result.states[:, 1],
        np.r_[0.0, np.cumsum(0.5 * (result.u[1:, 0] + result.u[:-1, 0]) * np.diff(result.times))],
        atol=1e-6,
    )
