"""The layers' derived defaults (flatctl/layers/defaults.py): Hurwitz targets, ordered time
scales, units (rescaling the problem's length or time rescales the defaults accordingly), and a
robot outside the bundle kept strictly feasible by default-built layers."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from closed_forms import chain
from hypothesis import given, settings
from hypothesis import strategies as st
from robots import default_cascade, lane_change, rmse, run_case

import flatctl as fc
from flatctl.layers import defaults
from flatctl.layers.hurwitz import hurwitz_coefficients


def spline(times_scale: float, length_scale: float, seed: int) -> fc.SplineReference:
    """A random planar cubic spline, its times and points rescaled."""
    rng = np.random.default_rng(seed)
    times = np.arange(7) * 0.5 * times_scale
    points = rng.normal(size=(7, 2)) * length_scale
    return fc.SplineReference(times, points, degree=3)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 3), st.floats(0.05, 20.0))
def test_time_scales_are_ordered_and_target_hurwitz(seed: int, order: int, speed: float) -> None:
    ref = spline(1.0 / speed, 1.0, seed)
    bandwidth = defaults.reference_bandwidth(ref, order)
    poles = defaults.target_poles(order, bandwidth)
    a = hurwitz_coefficients(order, poles)  # raises if not Hurwitz
    rate = float(np.max(np.abs(np.roots(np.r_[1.0, a[::-1]]))))
    assert bandwidth > 0
    assert rate > bandwidth  # the target system is faster than the reference
    assert defaults.input_gain(rate) > rate  # the input layer is faster than the target


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.1, 10.0), st.floats(0.1, 10.0))
def test_rescaled_units_rescale_the_defaults(seed: int, tau: float, alpha: float) -> None:
    """Times in units tau times larger and lengths alpha times larger: rates divide by tau, the
    barrier's standoff multiplies by alpha, and c (dimensionless) is unchanged when the output
    scale is given in the same units."""
    order = 2
    base, scaled = spline(1.0, 1.0, seed), spline(tau, alpha, seed)
    w0, w1 = (defaults.reference_bandwidth(r, order) for r in (base, scaled))
    assert w1 == pytest.approx(w0 / tau, rel=1e-6)
    p0, p1 = defaults.target_poles(order, w0), defaults.target_poles(order, w1)
    np.testing.assert_allclose(p1, p0 / tau, rtol=1e-6)
    wall0 = fc.load_constraint("halfspace", normal=[0.0, 1.0], offset=-2.0)
    wall1 = fc.load_constraint("halfspace", normal=[0.0, 1.0], offset=-2.0 * alpha)
    b0 = defaults.output_barrier(base, [wall0], order, 1.0, -p0[0])
    b1 = defaults.output_barrier(scaled, [wall1], order, alpha, -p1[0])
    assert b1.c_max == pytest.approx(b0.c_max, rel=1e-6)
    assert b1.c0 == pytest.approx(b0.c0, rel=1e-6)
    assert b1.rate == pytest.approx(b0.rate / tau, rel=1e-6)


def test_moving_boundary_softens_the_barrier() -> None:
    """A wall that moves towards the reference needs a larger standoff than a fixed one."""
    times = np.linspace(0.0, 4.0, 17)
    ref = fc.SplineReference(times, np.c_[times, 0.3 * np.sin(times)], degree=3)
    fixed = fc.load_constraint("halfspace", normal=[0.0, 1.0], offset=-0.5)
    moving = fc.load_constraint("halfspace", normal=[0.0, 1.0], offset=lambda t: -0.5 + t)
    stiff = defaults.output_barrier(ref, [fixed], 2, 1.0, 3.0)
    soft = defaults.output_barrier(ref, [moving], 2, 1.0, 3.0)
    assert soft.c_max < stiff.c_max


def test_a_reference_entering_a_wall_softens_the_barrier() -> None:
    """The standoff covers the target system's stopping distance from the entry speed."""
    times = np.linspace(0.0, 4.0, 17)
    ref = fc.SplineReference(times, np.c_[times, 0.3 * np.sin(times)], degree=3)
    apart = fc.load_constraint("halfspace", normal=[0.0, 1.0], offset=-0.5)
    entered = fc.load_constraint("halfspace", normal=[0.0, 1.0], offset=-0.2)
    assert defaults.boundary_speed([apart], ref, 2, 0.1)[1] == 0.0
    own, enters = defaults.boundary_speed([entered], ref, 2, 0.1)
    assert own == 0.0 and 0.0 < enters <= 0.3 + 1e-6  # |d/dt 0.3 sin t| <= 0.3
    soft = defaults.output_barrier(ref, [entered], 2, 1.0, 3.0)
    assert soft.c_max == pytest.approx(1.0 / (2.0 * (enters / 3.0) ** 2))
    assert soft.c_max < defaults.output_barrier(ref, [apart], 2, 1.0, 3.0).c_max


def test_input_scale_is_the_box_half_width() -> None:
    box = fc.load_constraint("box", lower=[-2.0, -0.5], upper=[2.0, 1.5])
    np.testing.assert_allclose(defaults.input_scale([box], 2), [2.0, 1.0])
    assert defaults.input_scale([], 2) is None
    layer = fc.InputTVO(constraints=[box])
    np.testing.assert_allclose(np.diag(layer.weight(chain(2, 2))), [0.25, 1.0])
    # a given barrier keeps the plug-in's scale (none: 1), as tuned scenarios expect
    tuned = fc.InputTVO(constraints=[box], barrier=fc.LogBarrier(5.0))
    np.testing.assert_allclose(tuned.weight(chain(2, 2)), np.eye(2))


def test_default_layers_wire_the_target_rate() -> None:
    system = chain(2, 1)
    out = fc.OutputTVO(fc.Tracking(fc.CircleReference((0.0, 0.0), 1.0, 2.0)))
    assert out.target_rate(2) == pytest.approx(defaults.SEPARATION * 2.0, rel=1e-3)
    inp = fc.InputTVO()
    assert "target_rate" in inp.optional_input_ports
    assert inp.gain_of(out.target_rate(2)) == pytest.approx(
        defaults.SEPARATION * out.target_rate(2)
    )
    assert inp.gain_of(None) == defaults.SEPARATION * defaults.FALLBACK_RATE
    assert fc.InputTVO(gain=7.0).gain_of(3.0) == 7.0
    del system


def test_car_with_default_layers_keeps_every_constraint() -> None:
    case = lane_change()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fc.FlatctlWarning)
        result = fc.simulate(default_cascade(case), case.x0, case.t_final, jit=False)
    assert np.max(result.output_constraints) < 0
    assert np.max(result.input_constraints) < 0
    assert np.isfinite(rmse(result, case.cost.reference))


@pytest.mark.slow
def test_car_with_default_layers_tracks_near_the_nmpc() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fc.FlatctlWarning)
        row = run_case(lane_change())
    assert row["ratio"] < 6.0  # loose: the measured ratio (4.3, a miss of 1.5) is in docs/tuning.md
