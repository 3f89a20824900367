"""Tracking cost (M1) and the barriers with their penalty schedules (M1–M3, docs/theory.md §4)."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flatctl.errors import ConfigurationError
from flatctl.model.barrier import LogBarrier, RelaxedLogBarrier
from flatctl.model.cost import Tracking
from flatctl.model.reference import ConstantReference, SplineReference

# --- Tracking -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("weight", "match"),
    [
        ([[1.0, 2.0], [2.0, 1.0]], "positive definite"),
        (-1.0, "positive definite"),
        (0.0, "positive definite"),
        ([1.0, 0.0], "positive definite"),
        ([[1.0, 1.0], [0.0, 1.0]], "symmetric"),
        (np.eye(3), r"with m = 2; got shape \(3, 3\)"),
        ([1.0, 2.0, 3.0], "with m = 2"),
        (np.nan, "finite"),
        ([[1.0, np.inf], [np.inf, 1.0]], "finite"),
    ],
)
def test_tracking_refuses_bad_weights(weight: object, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        Tracking([0.0, 0.0], weight=weight)


@pytest.mark.parametrize(
    "weight",
    [2.5, [1.0, 3.0], [[2.0, 0.5], [0.5, 1.0]]],
    ids=["scalar", "diagonal", "matrix"],
)
def test_tracking_value_and_hessian(weight: object) -> None:
    w = np.asarray(weight, dtype=float)
    w = w * np.eye(2) if w.ndim == 0 else (np.diag(w) if w.ndim == 1 else w)
    times = np.linspace(0.0, 4.0, 5)
    ref = SplineReference(times, np.c_[np.sin(times), times])
    cost = Tracking(ref, weight=weight)
    np.testing.assert_array_equal(cost.weight, w)
    assert cost.smoothness == 2 and cost.reference is ref
    y, t = ca.SX.sym("y", 2), ca.SX.sym("t")
    f = ca.Function("f", [y, t], [cost(y, t), ca.hessian(cost.f0(y, t), y)[0], ref(t)])
    rng = np.random.default_rng(1)
    for _ in range(5):
        yy, tt = rng.normal(size=2), rng.uniform(0, 4)
        value, hess, r = f(yy, tt)
        e = yy - np.asarray(r).reshape(-1)
        assert float(value) == pytest.approx(e @ w @ e, rel=1e-12)
        np.testing.assert_allclose(np.asarray(hess), 2 * w, rtol=1e-12)


def test_tracking_of_a_constant_point() -> None:
    cost = Tracking([1.0, -2.0, 0.5])
    assert isinstance(cost.reference, ConstantReference)
    assert cost.smoothness == float("inf")
    assert float(cost([0.0, 0.0, 0.0], 3.0)) == pytest.approx(1.0 + 4.0 + 0.25)


# --- LogBarrier -----------------------------------------------------------------------------


@settings(deadline=None)
@given(
    c0=st.floats(1e-2, 1e3),
    rate=st.floats(0.0, 2.0),
    t=st.floats(0.0, 10.0),
)
def test_penalty_schedule_is_exponential(c0: float, rate: float, t: float) -> None:
    barrier = LogBarrier(c0=c0, rate=rate)
    assert float(barrier.penalty(t)) == pytest.approx(c0 * math.exp(rate * t), rel=1e-14)
    tsym = ca.SX.sym("t")
    f = ca.Function("c", [tsym], [barrier.penalty(tsym), ca.jacobian(barrier.penalty(tsym), tsym)])
    c, dc = f(t)
    assert float(c) == pytest.approx(c0 * math.exp(rate * t), rel=1e-14)
    assert float(dc) == pytest.approx(rate * c0 * math.exp(rate * t), rel=1e-12, abs=1e-300)


@settings(deadline=None)
@given(c0=st.floats(0.1, 100.0), rate=st.floats(0.01, 3.0), ratio=st.floats(1.01, 1e4))
def test_smooth_cap_stays_below_c_max(c0: float, rate: float, ratio: float) -> None:
    c_max = c0 * ratio
    barrier = LogBarrier(c0=c0, rate=rate, c_max=c_max)
    tsym = ca.SX.sym("t")
    c = barrier.penalty(tsym)
    f = ca.Function("c", [tsym], [c, ca.jacobian(c, tsym)])
    times = np.linspace(0.0, 200.0, 401)
    values, slopes = (np.asarray(v).reshape(-1) for v in f.map(times.size)(times.reshape(1, -1)))
    assert np.all(values <= c_max * (1 + 4 * np.finfo(float).eps))  # < c_max up to rounding
    assert np.all(values <= c0 * np.exp(rate * times) * (1 + 1e-14))
    assert np.all(slopes >= 0)
    assert values[0] == pytest.approx(1.0 / (1.0 / c0 + 1.0 / c_max), rel=1e-12)
    if rate * times[-1] > math.log(1e7 * ratio):  # saturated by the end of the grid
        assert values[-1] == pytest.approx(c_max, rel=1e-6)


def test_capped_penalty_derivatives_stay_finite_after_saturation() -> None:
    barrier = LogBarrier(c0=5.0, rate=50.0, c_max=1e4)
    tsym = ca.SX.sym("t")
    c = barrier.penalty(tsym)
    dc = ca.jacobian(c, tsym)
    f = ca.Function("c", [tsym], [c, dc, ca.jacobian(dc, tsym)])
    assert all(np.isfinite(float(v)) for v in f(20.0))


def test_log_barrier_term() -> None:
    barrier = LogBarrier(c0=4.0, rate=0.5)
    values = ca.DM([-0.5, -2.0, -1e-3])
    expected = -np.sum(np.log([0.5, 2.0, 1e-3])) / (4.0 * math.exp(0.5 * 1.5))
    assert float(barrier(values, 1.5)) == pytest.approx(expected, rel=1e-14)
    assert barrier(ca.DM.zeros(0, 1), 0.0) == 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"c0": 0.0}, "c0 must be positive"),
        ({"c0": -1.0}, "c0 must be positive"),
        ({"c0": math.inf}, "c0 must be positive and finite"),
        ({"c0": math.nan}, "c0 must be positive"),
        ({"c0": 1.0, "rate": -0.1}, "rate must be >= 0"),
        ({"c0": 1.0, "rate": math.nan}, "rate must be >= 0"),
        ({"c0": 1.0, "c_max": 0.0}, "c_max must be positive"),
        ({"c0": 1.0, "c_max": math.nan}, "c_max must be positive"),
    ],
)
def test_log_barrier_refuses_bad_parameters(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        LogBarrier(**kwargs)


# --- RelaxedLogBarrier ----------------------------------------------------------------------


def _slack_derivatives(barrier: RelaxedLogBarrier, order: int) -> ca.Function:
    s = ca.SX.sym("s")
    exprs = [barrier.slack_barrier(s)]
    for _ in range(order):
        exprs.append(ca.jacobian(exprs[-1], s))
    return ca.Function("B", [s], exprs)


def _log_derivatives(order: int) -> ca.Function:
    s = ca.SX.sym("s")
    exprs = [-ca.log(s)]
    for _ in range(order):
        exprs.append(ca.jacobian(exprs[-1], s))
    return ca.Function("minus_log", [s], exprs)


@pytest.mark.parametrize("degree", [2, 4, 6])
@settings(deadline=None)
@given(delta=st.floats(1e-3, 1.0), factor=st.floats(1.0 + 1e-9, 1e3))
def test_relaxed_equals_log_above_delta(degree: int, delta: float, factor: float) -> None:
    barrier = RelaxedLogBarrier(c0=1.0, delta=delta, degree=degree)
    s = delta * factor
    assert float(barrier.slack_barrier(s)) == pytest.approx(-math.log(s), rel=1e-14, abs=1e-14)


@pytest.mark.parametrize("degree", [2, 4, 6, 8])
@pytest.mark.parametrize("delta", [1e-3, 0.05, 0.7])
def test_relaxed_is_c_p_at_delta(degree: int, delta: float) -> None:
    barrier = RelaxedLogBarrier(c0=1.0, delta=delta, degree=degree)
    assert barrier.smoothness == degree
    relaxed = _slack_derivatives(barrier, degree + 1)(delta)  # s > delta is false: the polynomial
    exact = _log_derivatives(degree + 1)(delta)
    for j in range(degree + 1):
        scale = math.factorial(max(j - 1, 0)) / delta**j
        assert float(relaxed[j]) == pytest.approx(float(exact[j]), rel=1e-9, abs=1e-12 * scale)
    # and no smoother: the polynomial's derivative p + 1 vanishes, -log's does not
    assert float(relaxed[degree + 1]) == 0.0
    assert float(exact[degree + 1]) != 0.0
    # the if_else takes the -log branch just above delta, and agrees there too
    above = _slack_derivatives(barrier, degree)(delta * (1 + 1e-12))
    for j in range(degree + 1):
        assert float(above[j]) == pytest.approx(float(relaxed[j]), rel=1e-8)


def test_relaxed_quadratic_form() -> None:
    """p = 2: ``1/2 [((s - 2 delta)/delta)^2 - 1] - ln delta`` (docs/theory.md §4)."""
    delta = 0.1
    barrier = RelaxedLogBarrier(c0=1.0, delta=delta, degree=2)
    for s in [-3.0, -0.1, 0.0, 0.03, 0.1]:
        expected = 0.5 * (((s - 2 * delta) / delta) ** 2 - 1) - math.log(delta)
        assert float(barrier.slack_barrier(s)) == pytest.approx(expected, rel=1e-13)


@pytest.mark.parametrize("degree", [2, 4, 6])
def test_relaxed_is_convex_below_delta(degree: int) -> None:
    delta = 0.2
    f = _slack_derivatives(RelaxedLogBarrier(c0=1.0, delta=delta, degree=degree), 2)
    slacks = np.r_[np.linspace(-20.0, delta, 500), np.linspace(delta, 5.0, 100)]
    second = np.asarray(f.map(slacks.size)(slacks.reshape(1, -1))[2]).reshape(-1)
    assert np.all(second > 0)
    # p = 2 holds the curvature at 1/delta^2 below delta; a higher p lets it grow again
    if degree == 2:
        below = second[slacks <= delta]
        np.testing.assert_allclose(below, 1 / delta**2, rtol=1e-10)


@pytest.mark.parametrize("degree", [2, 4, 6])
def test_relaxed_is_finite_for_violated_constraints(degree: int) -> None:
    barrier = RelaxedLogBarrier(c0=2.0, rate=0.1, delta=0.05, degree=degree)
    f = _slack_derivatives(barrier, 2)
    for s in [0.0, -1e-12, -1.0, -1e3]:
        assert all(np.isfinite(float(v)) for v in f(s))
    # the barrier term itself, for constraint values f = -s > 0 (violated)
    values = ca.DM([0.5, -0.2, 0.0])
    assert np.isfinite(float(barrier(values, 1.0)))
    y = ca.SX.sym("y", 3)
    g = ca.Function("g", [y], [ca.gradient(barrier(y, 1.0), y)])
    assert np.all(np.isfinite(np.asarray(g([0.5, -0.2, 0.0]))))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"delta": 0.0}, "delta must be > 0"),
        ({"delta": -1.0}, "delta must be > 0"),
        ({"degree": 3}, "degree must be even"),
        ({"degree": 0}, "degree must be even and >= 2"),
    ],
)
def test_relaxed_refuses_bad_parameters(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        RelaxedLogBarrier(c0=1.0, **kwargs)
