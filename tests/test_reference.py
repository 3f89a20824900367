"""SplineReference: exact symbolic values and time derivatives against scipy (docs/theory.md §2)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flatctl.errors import ConfigurationError
from flatctl.model.reference import ConstantReference, SplineReference

DEGREES = [3, 5, 7]


@st.composite
def spline_data(draw: st.DrawFn, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Strictly increasing knot times (gaps 0.2–2 s) and way-points, shape (N,) and (N, m)."""
    n = draw(st.integers(degree + 1, degree + 5))
    m = draw(st.integers(1, 3))
    t0 = draw(st.floats(-5, 5, allow_nan=False))
    gaps = draw(st.lists(st.floats(0.2, 2.0), min_size=n - 1, max_size=n - 1))
    times = t0 + np.r_[0.0, np.cumsum(gaps)]
    values = draw(st.lists(st.floats(-10, 10), min_size=n * m, max_size=n * m))
    return times, np.reshape(values, (n, m))


def _derivatives(ref: SplineReference, order: int) -> ca.Function:
    """``[r, r', ..., r^(order)]`` by AD of the symbolic spline."""
    t = ca.SX.sym("t")
    exprs = [ref(t)]
    for _ in range(order):
        exprs.append(ca.jacobian(exprs[-1], t))
    return ca.Function("derivatives", [t], exprs)


def _inside(times: np.ndarray) -> np.ndarray:
    """Sample times strictly inside every knot interval (away from the jumps of r^(degree))."""
    fractions = np.array([0.013, 0.29, 0.5, 0.71, 0.987])
    return (times[:-1, None] + np.diff(times)[:, None] * fractions).reshape(-1)


@pytest.mark.parametrize("degree", DEGREES)
@settings(deadline=None)
@given(data=st.data())
def test_values_and_derivatives_match_scipy(degree: int, data: st.DataObject) -> None:
    times, points = data.draw(spline_data(degree))
    ref = SplineReference(times, points, degree=degree)
    f = _derivatives(ref, degree).map(_inside(times).size)
    samples = _inside(times)
    ours = f(samples.reshape(1, -1))
    for nu, value in enumerate(ours):
        expected = ref.scipy_spline(samples, nu)  # (n_samples, m)
        got = np.asarray(value, dtype=float).T
        scale = max(1.0, float(np.max(np.abs(expected))))
        np.testing.assert_allclose(
            got, expected, rtol=1e-10, atol=1e-10 * scale, err_msg=f"derivative order {nu}"
        )


@pytest.mark.parametrize("degree", DEGREES)
@settings(deadline=None)
@given(data=st.data())
def test_numeric_matches_scipy(degree: int, data: st.DataObject) -> None:
    times, points = data.draw(spline_data(degree))
    ref = SplineReference(times, points, degree=degree)
    samples = _inside(times)
    expected = ref.scipy_spline(samples)
    scale = max(1.0, float(np.max(np.abs(expected))))
    np.testing.assert_allclose(ref.numeric(samples), expected, rtol=1e-10, atol=1e-10 * scale)


@pytest.mark.parametrize("degree", DEGREES)
@settings(deadline=None)
@given(data=st.data())
def test_interpolates_the_way_points(degree: int, data: st.DataObject) -> None:
    times, points = data.draw(spline_data(degree))
    ref = SplineReference(times, points, degree=degree)
    # scipy's interpolation solve is only as accurate as its conditioning (degree 7, uneven gaps)
    scale = max(1.0, float(np.max(np.abs(points))))
    np.testing.assert_allclose(ref.numeric(times[:-1]), points[:-1], rtol=0, atol=1e-7 * scale)


@pytest.mark.parametrize("degree", DEGREES)
def test_smoothness_is_degree_minus_one(degree: int) -> None:
    times = np.arange(degree + 3, dtype=float)
    points = np.sin(times)[:, None] * [1.0, -2.0]
    ref = SplineReference(times, points, degree=degree)
    assert ref.smoothness == degree - 1
    assert ref.dim == 2
    # derivatives up to degree - 1 are continuous across every interior break point of scipy's
    # piecewise polynomial; the degree-th derivative is not in general
    f = _derivatives(ref, degree)
    eps = 1e-9
    breaks = ref.ppoly.x[1:-1]
    breaks = breaks[(breaks > times[0]) & (breaks < times[-1])]
    jumps = []
    for b in breaks:
        left, right = f(b - eps), f(b + eps)
        for nu in range(degree):
            np.testing.assert_allclose(
                np.asarray(left[nu]), np.asarray(right[nu]), atol=1e-5, err_msg=f"order {nu}"
            )
        jumps.append(float(np.max(np.abs(np.asarray(left[degree] - right[degree])))))
    assert max(jumps) > 1e-6


@pytest.mark.parametrize("degree", DEGREES)
def test_holds_end_values_outside_the_knots(degree: int) -> None:
    times = np.linspace(0.0, 5.0, degree + 2)
    points = np.c_[np.cos(times), times**2]
    ref = SplineReference(times, points, degree=degree)
    f = _derivatives(ref, degree)
    # after the last knot the hold is exact up to rounding in casadi.pw_const's sum of steps, which
    # the powers of (t - t_N) amplify far from the knots; a few seconds on it stays tiny
    for t, end in [(5.5, points[-1]), (12.0, points[-1]), (-0.5, points[0]), (-50.0, points[0])]:
        out = f(t)
        np.testing.assert_allclose(np.asarray(out[0]).reshape(-1), end, rtol=0, atol=1e-12)
        for nu in range(1, degree + 1):
            np.testing.assert_allclose(np.asarray(out[nu]).reshape(-1), 0.0, rtol=0, atol=1e-12)


def test_one_dimensional_points() -> None:
    times = np.array([0.0, 1.25, 2.5, 3.75, 5.0])
    ref = SplineReference(times, [-3.0, -2.5, -3.0, -2.0, -2.0])
    assert ref.dim == 1
    np.testing.assert_allclose(ref.numeric([0.3, 4.9]), ref.scipy_spline([0.3, 4.9]), atol=1e-12)


def test_bc_type_is_passed_to_scipy() -> None:
    times = np.linspace(0.0, 4.0, 5)
    ref = SplineReference(times, times**2, bc_type="clamped")
    assert float(ref.scipy_spline(0.0, 1)[0]) == pytest.approx(0.0, abs=1e-12)
    f = _derivatives(ref, 1)
    assert float(f(1e-9)[1]) == pytest.approx(0.0, abs=1e-6)


def test_call_at_numeric_time() -> None:
    ref = SplineReference([0.0, 1.0, 2.0, 3.0], [0.0, 1.0, 0.0, 1.0])
    assert float(ref(0.5)) == pytest.approx(1.0)


def test_constant_reference() -> None:
    ref = ConstantReference([1.0, 2.0])
    assert ref.dim == 2 and ref.smoothness == float("inf")
    np.testing.assert_allclose(ref.numeric([0.0, 3.0]), [[1.0, 2.0], [1.0, 2.0]])
    with pytest.raises(ConfigurationError, match="finite"):
        ConstantReference([np.nan])


@pytest.mark.parametrize(
    ("times", "points", "degree", "match"),
    [
        ([0.0, 1.0, 1.0, 2.0, 3.0], [0.0, 1.0, 2.0, 3.0, 4.0], 3, r"increasing; times\[1\]"),
        ([0.0, 2.0, 1.0, 3.0, 4.0], [0.0, 1.0, 2.0, 3.0, 4.0], 3, "strictly increasing"),
        ([0.0, 1.0, np.nan, 3.0, 4.0], [0.0, 1.0, 2.0, 3.0, 4.0], 3, "finite"),
        ([0.0, 1.0, 2.0, 3.0, 4.0], [0.0, 1.0, np.inf, 3.0, 4.0], 3, "finite"),
        ([0.0, 1.0, 2.0, 3.0, 4.0], [0.0, 1.0, 2.0, 3.0], 3, r"points must have shape \(5, m\)"),
        ([0.0, 1.0, 2.0, 3.0], np.zeros((4, 2, 2)), 3, "points must have shape"),
        ([0.0, 1.0, 2.0], [0.0, 1.0, 2.0], 3, "needs at least 4 points, got 3"),
        (np.arange(6.0), np.arange(6.0), 7, "needs at least 8 points"),
        (np.arange(6.0), np.arange(6.0), 4, "degree must be 3, 5 or 7"),
    ],
)
def test_bad_inputs_are_refused(times: list, points: list, degree: int, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        SplineReference(times, points, degree=degree)


@pytest.mark.parametrize("degree", DEGREES)
@settings(deadline=None, max_examples=20)
@given(data=st.data(), extra=st.floats(0.1, 3.0))
def test_continued_reference_is_the_spline_then_its_final_velocity(
    degree: int, data: st.DataObject, extra: float
) -> None:
    times, points = data.draw(spline_data(degree))
    ref = SplineReference(times, points, degree=degree)
    end = float(times[-1])
    longer = ref.continued(end + extra)
    assert longer.hold_time == pytest.approx(end + extra) and ref.hold_time == end
    inside = _inside(times)
    np.testing.assert_allclose(longer.numeric(inside), ref.numeric(inside), rtol=0, atol=1e-9)
    slope = ref.ppoly.derivative(1)(end)
    after = np.array([end + 0.25 * extra, end + extra, end + 2 * extra])
    expected = points[-1] + np.outer(np.minimum(after, end + extra) - end, slope)
    np.testing.assert_allclose(longer.numeric(after), expected, rtol=1e-9, atol=1e-9)
    f = _derivatives(longer, 1)
    np.testing.assert_allclose(
        np.asarray(f(end + 0.5 * extra)[1]).reshape(-1), slope, rtol=1e-9, atol=1e-9
    )


def test_continued_reference_refuses_an_end_before_the_last_knot() -> None:
    ref = SplineReference([0.0, 1.0, 2.0, 3.0], [[0.0], [1.0], [2.0], [3.0]])
    for until in (2.0, 3.0, float("nan")):
        with pytest.raises(ConfigurationError, match="after the last knot t = 3 s"):
            ref.continued(until)
