"""The bundled constraint plug-ins: values, derivatives, convexity and configuration errors."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import flatctl as fc
from flatctl.constraint import Constraint
from flatctl.constraints import (
    Ball,
    Box,
    HalfSpace,
    NormBound,
    Polytope,
    SpeedLimit,
    ThrustLimit,
)
from flatctl.errors import ConfigurationError, NonConvexConstraintError

A_POLY = np.array([[1.0, 0.5], [-1.0, 0.2], [0.3, -1.0]])


@dataclass(frozen=True)
class Case:
    """A sample constraint, the numpy formula of its values and the sizes it needs."""

    name: str
    make: Callable[[], Constraint]
    formula: Callable[[np.ndarray, float, np.ndarray], np.ndarray]
    dim: int
    n_states: int = 1  # the plant state passed in; ignored by state-free constraints

    def __str__(self) -> str:
        return self.name


def _speed(a: np.ndarray, t: float, x: np.ndarray) -> np.ndarray:
    lam, a0, s = 5.0, a[0], x[3]
    s_max, s_max_dot = 1.2 + 0.1 * np.sin(t), 0.1 * np.cos(t)
    s_min, s_min_dot = 0.2 + 0.05 * t, 0.05
    return np.array([a0 - s_max_dot - lam * (s_max - s), -a0 + s_min_dot - lam * (s - s_min)])


def _thrust(u: np.ndarray, t: float, x: np.ndarray) -> np.ndarray:
    lam, tddot, thrust, rate = 4.0, u[0], x[6], x[7]
    hi, hi1, hi2 = 20 + np.sin(2 * t), 2 * np.cos(2 * t), -4 * np.sin(2 * t)
    lo, lo1, lo2 = 1 + 0.1 * t**2, 0.2 * t, 0.2
    return np.array(
        [
            tddot - hi2 + 2 * lam * (rate - hi1) - lam**2 * (hi - thrust),
            -tddot + lo2 - 2 * lam * (rate - lo1) - lam**2 * (thrust - lo),
        ]
    )


CASES = [
    Case(
        "halfspace_const",
        lambda: HalfSpace([1.0, 2.0], -0.5),
        lambda s, t, x: np.array([s[0] + 2 * s[1] - 0.5]),
        2,
    ),
    Case(
        "halfspace_moving_wall",
        lambda: HalfSpace(normal=[1, 2], offset=lambda t: 0.2 * t - 0.1),
        lambda s, t, x: np.array([s[0] + 2 * s[1] + 0.2 * t - 0.1]),
        2,
    ),
    Case(
        "halfspace_3d_sin",
        lambda: HalfSpace([0.5, -1.0, 2.0], lambda t: ca.sin(t)),
        lambda s, t, x: np.array([0.5 * s[0] - s[1] + 2 * s[2] + np.sin(t)]),
        3,
    ),
    Case(
        "box_const",
        lambda: Box([-1.0, -2.0], [1.0, 2.0]),
        lambda s, t, x: np.r_[np.array([-1.0, -2.0]) - s, s - np.array([1.0, 2.0])],
        2,
    ),
    Case(
        "box_time_varying",
        lambda: Box(lambda t: [-1.5 + 0.1 * t, -2.0], lambda t: [1.5, 2.0 + ca.cos(t)]),
        lambda s, t, x: np.r_[
            np.array([-1.5 + 0.1 * t, -2.0]) - s, s - np.array([1.5, 2.0 + np.cos(t)])
        ],
        2,
    ),
    Case(
        "box_scalar_lower",
        lambda: Box(-1.0, lambda t: [1.0 + 0.1 * t, 2.0, 3.0]),
        lambda s, t, x: np.r_[-1.0 - s, s - np.array([1.0 + 0.1 * t, 2.0, 3.0])],
        3,
    ),
    Case(
        "ball_const",
        lambda: Ball([0.5, -0.5], 2.0),
        lambda s, t, x: np.array([np.sum((s - np.array([0.5, -0.5])) ** 2) - 4.0]),
        2,
    ),
    Case(
        "ball_moving_growing",
        lambda: Ball(lambda t: [0.1 * t, -0.2, ca.sin(t)], lambda t: 2.0 + 0.1 * t),
        lambda s, t, x: np.array(
            [np.sum((s - np.array([0.1 * t, -0.2, np.sin(t)])) ** 2) - (2.0 + 0.1 * t) ** 2]
        ),
        3,
    ),
    Case(
        "polytope_time_varying",
        lambda: Polytope(A_POLY, lambda t: [1.0 + 0.1 * t, 2.0, 0.5 * t + 1.0]),
        lambda s, t, x: A_POLY @ s - np.array([1.0 + 0.1 * t, 2.0, 0.5 * t + 1.0]),
        2,
    ),
    Case(
        "polytope_scalar_b",
        lambda: Polytope(A_POLY, 1.5),
        lambda s, t, x: A_POLY @ s - 1.5,
        2,
    ),
    Case(
        "norm_bound_origin",
        lambda: NormBound(2.0),
        lambda s, t, x: np.array([np.sum(s**2) - 4.0]),
        3,
    ),
    Case(
        "norm_bound_time_varying",
        lambda: NormBound(lambda t: 1.0 + 0.1 * t, center=[0.5, -0.5]),
        lambda s, t, x: np.array([np.sum((s - np.array([0.5, -0.5])) ** 2) - (1.0 + 0.1 * t) ** 2]),
        2,
    ),
    Case(
        "speed_limit_time_varying",
        lambda: SpeedLimit(
            s_min=lambda t: 0.2 + 0.05 * t, s_max=lambda t: 1.2 + 0.1 * ca.sin(t), gain=5.0
        ),
        _speed,
        2,
        4,
    ),
    Case(
        "speed_limit_const_max",
        lambda: SpeedLimit(s_max=1.2, gain=3.0),
        lambda u, t, x: np.array([u[0] - 3.0 * (1.2 - x[3])]),
        2,
        4,
    ),
    Case(
        "thrust_limit_time_varying",
        lambda: ThrustLimit(
            T_min=lambda t: 1 + 0.1 * t**2, T_max=lambda t: 20 + ca.sin(2 * t), gain=4.0
        ),
        _thrust,
        2,
        8,
    ),
]


def _point(case: Case, seed: int) -> tuple[np.ndarray, float, np.ndarray]:
    rng = np.random.default_rng(seed)
    return (
        rng.uniform(-2, 2, case.dim),
        float(rng.uniform(0, 5)),
        rng.uniform(-2, 2, case.n_states),
    )


def _numeric(constraint: Constraint, s: Any, t: float, x: np.ndarray) -> np.ndarray:
    return np.asarray(constraint(s, t, x), dtype=float).reshape(-1)


def _symbolic(constraint: Constraint, case: Case, sym: Any = ca.SX) -> ca.Function:
    s, t, x = sym.sym("s", case.dim), sym.sym("t"), sym.sym("x", case.n_states)
    values = constraint(s, t, x)
    return ca.Function(
        "f",
        [s, t, x],
        [values, ca.jacobian(values, s), ca.jacobian(values, t)],
        ["s", "t", "x"],
        ["f", "df_ds", "df_dt"],
    )


@pytest.fixture(params=CASES, ids=str)
def case(request: pytest.FixtureRequest) -> Case:
    return request.param


@settings(deadline=None)
@given(data=st.data())
@pytest.mark.parametrize("case", CASES, ids=str)
def test_values_match_numpy_formula(case: Case, data: st.DataObject) -> None:
    floats = st.floats(-3, 3, allow_nan=False)
    s = np.array(data.draw(st.lists(floats, min_size=case.dim, max_size=case.dim)))
    x = np.array(data.draw(st.lists(floats, min_size=case.n_states, max_size=case.n_states)))
    t = data.draw(st.floats(0, 10, allow_nan=False))
    constraint = case.make()
    expected = case.formula(s, t, x)
    np.testing.assert_allclose(_numeric(constraint, s, t, x), expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        _numeric(constraint, ca.DM(s), t, x), expected, rtol=1e-12, atol=1e-12
    )


@pytest.mark.parametrize("sym", [ca.SX, ca.MX], ids=["SX", "MX"])
def test_symbolic_values_match(case: Case, sym: Any) -> None:
    constraint = case.make()
    f = _symbolic(constraint, case, sym)
    for seed in range(5):
        s, t, x = _point(case, seed)
        np.testing.assert_allclose(
            np.asarray(f(s, t, x)[0]).reshape(-1), case.formula(s, t, x), rtol=1e-12, atol=1e-12
        )


def test_time_as_expression(case: Case) -> None:
    """A compound time expression (not a bare symbol) is accepted, e.g. a time shift."""
    constraint = case.make()
    s, tau, x = ca.SX.sym("s", case.dim), ca.SX.sym("tau"), ca.SX.sym("x", case.n_states)
    f = ca.Function("f", [s, tau, x], [constraint(s, 2 * tau + 0.5, x)])
    s0, t0, x0 = _point(case, 7)
    np.testing.assert_allclose(
        np.asarray(f(s0, t0, x0)).reshape(-1),
        case.formula(s0, 2 * t0 + 0.5, x0),
        rtol=1e-12,
        atol=1e-12,
    )


def test_signal_gradient_matches_finite_differences(case: Case) -> None:
    constraint = case.make()
    f = _symbolic(constraint, case)
    h = 1e-6
    for seed in range(5):
        s, t, x = _point(case, seed)
        jac = np.asarray(f(s, t, x)[1], dtype=float)
        fd = np.column_stack(
            [
                (_numeric(constraint, s + h * e, t, x) - _numeric(constraint, s - h * e, t, x))
                / (2 * h)
                for e in np.eye(case.dim)
            ]
        )
        np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-6)


def test_time_derivative_matches_finite_differences(case: Case) -> None:
    """The layers differentiate constraints in time by AD (M9); check that path too."""
    constraint = case.make()
    f = _symbolic(constraint, case)
    h = 1e-5
    for seed in range(5):
        s, t, x = _point(case, seed)
        dt = np.asarray(f(s, t, x)[2], dtype=float).reshape(-1)
        fd = (_numeric(constraint, s, t + h, x) - _numeric(constraint, s, t - h, x)) / (2 * h)
        np.testing.assert_allclose(dt, fd, rtol=1e-6, atol=1e-6)


def test_check_convex_passes(case: Case) -> None:
    constraint = case.make()
    n_states = case.n_states if constraint.uses_state else None
    constraint.check_convex(case.dim, n_states=n_states)


def test_labels_and_sizes(case: Case) -> None:
    constraint = case.make()
    labels = constraint.labels()
    assert len(labels) == constraint.size == case.formula(*_point(case, 0)).size
    assert len(set(labels)) == len(labels)
    assert all(label.startswith(type(constraint).__name__) for label in labels)
    assert constraint.dim in (None, case.dim)
    assert type(constraint).__name__ in repr(constraint)


class KeepOut(Constraint):
    """A deliberately non-convex constraint: stay outside the unit disc."""

    dim = 2

    @property
    def size(self) -> int:
        return 1

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        return 1 - ca.sumsqr(signal)


def test_non_convex_constraint_is_refused() -> None:
    with pytest.raises(NonConvexConstraintError, match=r"KeepOut\[0\] is not convex"):
        KeepOut().check_convex()


def test_keep_out_ball_subclass_is_refused() -> None:
    class Obstacle(Ball):
        def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
            return -super().evaluate(signal, t, x)

    with pytest.raises(NonConvexConstraintError, match="not convex"):
        Obstacle([0.0, 0.0], 1.0).check_convex()


def test_box_labels() -> None:
    assert Box([-1, -2], [1, 2]).labels() == (
        "Box.lower[0]",
        "Box.lower[1]",
        "Box.upper[0]",
        "Box.upper[1]",
    )


def test_box_stores_bounds_of_full_size() -> None:
    box = Box(-1.0, lambda t: [1.0 + t, 2.0])
    assert box.lower.size == box.upper.size == box.dim == 2
    np.testing.assert_allclose(box.lower.numeric(3.0), [-1.0, -1.0])
    np.testing.assert_allclose(box.upper.numeric(3.0), [4.0, 2.0])


def test_box_crossed_constant_bounds() -> None:
    with pytest.raises(
        ConfigurationError, match=r"crossed bounds in component 1 at t = 0 s: lower\[1\] = 2"
    ):
        Box([0.0, 2.0], [1.0, 1.0])
    with pytest.raises(ConfigurationError, match="crossed bounds in component 0"):
        Box(1.0, 1.0)


def test_box_crossed_time_varying_bounds() -> None:
    box = Box(lambda t: [-1.0, -1.0 + (2.0 / 3.01) * t], [1.0, 1.0])
    box.validate(3.0)
    with pytest.raises(ConfigurationError, match=r"crossed bounds in component 1 at t = 3.025 s"):
        box.validate(5.0, samples=201)
    with pytest.raises(ConfigurationError, match="crossed bounds in component 1 at t = 4 s"):
        box.check_bounds([0.0, 1.0, 4.0, 5.0])
    with pytest.raises(ConfigurationError, match="t0 <= t_final"):
        box.validate(-1.0)


def test_speed_limit_is_the_cbf_with_time_varying_limit() -> None:
    """``a - s_max'(t) - lam (s_max(t) - s) <= 0`` with ``s_max = 1.2 - 0.1 t`` (WMR.md)."""
    lam = 4.0
    limit = SpeedLimit(s_max=lambda t: 1.2 - 0.1 * t, gain=lam)
    a, s, t = 0.7, 0.9, 2.0
    value = float(limit([a, 0.3], t, [0.0, 0.0, 0.1, s]))
    assert value == pytest.approx(a - (-0.1) - lam * ((1.2 - 0.1 * t) - s), abs=1e-14)
    # the same at a symbolic time, where s_max' comes from ca.jacobian
    tsym = ca.SX.sym("t")
    f = ca.Function("f", [tsym], [limit([a, 0.3], tsym, [0.0, 0.0, 0.1, s])])
    assert float(f(t)) == pytest.approx(value, abs=1e-14)


def test_speed_limit_custom_indices() -> None:
    limit = SpeedLimit(s_min=0.5, gain=2.0, speed_index=0, accel_index=1)
    assert limit.labels() == ("SpeedLimit.min",)
    assert float(limit([9.0, 0.3], 0.0, [1.0])) == pytest.approx(-0.3 - 2.0 * (1.0 - 0.5))


def test_thrust_limit_is_second_order_cbf() -> None:
    """``Tddot - T_max'' + 2 lam (Tdot - T_max') - lam^2 (T_max - T)`` and the mirror."""
    lam = 3.0
    limit = ThrustLimit(T_min=2.0, T_max=lambda t: 10.0 + t**2, gain=lam)
    t, tddot, thrust, rate = 1.5, 0.4, 6.0, -1.0
    x = np.r_[np.zeros(6), thrust, rate]
    upper, lower = _numeric(limit, [tddot, 0.0], t, x)
    assert upper == pytest.approx(
        tddot - 2.0 + 2 * lam * (rate - 2 * t) - lam**2 * (10.0 + t**2 - thrust), abs=1e-12
    )
    assert lower == pytest.approx(-tddot - 2 * lam * rate - lam**2 * (thrust - 2.0), abs=1e-12)


def test_state_limits_need_the_state() -> None:
    with pytest.raises(ConfigurationError, match="depends on the plant state; pass x"):
        SpeedLimit(s_max=1.0)([0.0, 0.0], 0.0)
    with pytest.raises(ConfigurationError, match="pass n_states"):
        SpeedLimit(s_max=1.0).check_convex(2)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: HalfSpace([0.0, 0.0]), "nonzero"),
        (lambda: HalfSpace([1.0, np.nan]), "finite"),
        (lambda: HalfSpace([[1.0, 2.0], [3.0, 4.0]]), "vector"),
        (lambda: HalfSpace([1.0, 2.0], offset=[1.0, 2.0]), "scalar"),
        (lambda: HalfSpace([1.0, 2.0], offset=np.inf), "finite"),
        (lambda: Box([0.0, 0.0], [1.0, 1.0, 1.0]), "same size"),
        (lambda: Box([0.0, np.nan], [1.0, 1.0]), "finite"),
        (lambda: Box([], []), "empty"),
        (lambda: Ball([0.0, 0.0], 0.0), "positive"),
        (lambda: Ball([0.0, 0.0], -1.0), "positive"),
        (lambda: Ball([0.0, 0.0], [1.0, 2.0]), "scalar"),
        (lambda: Ball([np.nan, 0.0], 1.0), "finite"),
        (lambda: Ball([], 1.0), "empty"),
        (lambda: Polytope([[1.0, 0.0], [0.0, 0.0]], 1.0), r"row 1 of A is zero"),
        (lambda: Polytope([[1.0, 0.0]], [1.0, 2.0]), "size 1"),
        (lambda: Polytope(np.ones((2, 2, 2)), 1.0), "matrix"),
        (lambda: Polytope([[1.0, np.inf]], 1.0), "finite"),
        (lambda: NormBound(0.0), "positive"),
        (lambda: NormBound([1.0, 2.0]), "scalar"),
        (lambda: SpeedLimit(), "give s_max"),
        (lambda: SpeedLimit(s_max=1.0, gain=0.0), "gain must be positive"),
        (lambda: SpeedLimit(s_max=1.0, gain=np.nan), "gain must be positive"),
        (lambda: SpeedLimit(s_min=2.0, s_max=1.0), "s_min < s_max"),
        (lambda: SpeedLimit(s_max=1.0, speed_index=-1), ">= 0"),
        (lambda: SpeedLimit(s_max=1.0, accel_index=1.5), "integer"),
        (lambda: SpeedLimit(s_max=[1.0, 2.0]), "scalar"),
        (lambda: ThrustLimit(0.0, 10.0, 1.0), "T_min must be positive"),
        (lambda: ThrustLimit(5.0, 2.0, 1.0), "T_min < T_max"),
        (lambda: ThrustLimit(1.0, 10.0, -1.0), "gain must be positive"),
        (lambda: ThrustLimit(1.0, 10.0, 1.0, thrust_index=7), "must differ"),
    ],
)
def test_bad_configuration_is_refused(make: Callable[[], Any], match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        make()


@pytest.mark.parametrize(
    ("constraint", "args", "match"),
    [
        (HalfSpace([1.0, 2.0]), ([1.0, 2.0, 3.0], 0.0), "size 2"),
        (Box([-1.0], [1.0]), ([0.0, 0.0], 0.0), "size 1"),
        (SpeedLimit(s_max=1.0), ([0.0, 0.0], 0.0, [0.0, 0.0, 0.0]), "speed_index 3 is out"),
        (SpeedLimit(s_max=1.0, accel_index=2), ([0.0, 0.0], 0.0, np.zeros(4)), "accel_index"),
        (ThrustLimit(1.0, 2.0, 1.0), ([0.0, 0.0], 0.0, np.zeros(7)), "state index 7"),
    ],
)
def test_bad_signal_is_refused(constraint: Constraint, args: tuple, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        constraint(*args)


def test_validate_radius_of_callable() -> None:
    Ball([0.0, 0.0], lambda t: 2.0 - t).validate(1.5)
    with pytest.raises(ConfigurationError, match=r"radius must be positive.*t = 2 s"):
        Ball([0.0, 0.0], lambda t: 2.0 - t).validate(4.0, samples=5)
    with pytest.raises(
        ConfigurationError,
        match=r"NormBound: radius must be positive and the centre finite; at t = 2 s",
    ):
        NormBound(lambda t: 2.0 - t).validate(4.0, samples=5)


def test_polytope_contains() -> None:
    square = Polytope([[1, 0], [-1, 0], [0, 1], [0, -1]], lambda t: 1.0 + t)
    assert square.contains([0.5, -0.5], 0.0)
    assert not square.contains([1.5, 0.0], 0.0)
    assert square.contains([1.5, 0.0], 1.0)


@pytest.mark.parametrize(
    ("name", "cls", "params"),
    [
        ("halfspace", HalfSpace, {"normal": [1, 2], "offset": -0.1}),
        ("box", Box, {"lower": [-1.0], "upper": [1.0]}),
        ("ball", Ball, {"center": [0.0], "radius": 1.0}),
        ("polytope", Polytope, {"A": [[1.0]], "b": 1.0}),
        ("norm_bound", NormBound, {"radius": 1.0}),
        ("speed_limit", SpeedLimit, {"s_max": 1.2, "gain": 5.0}),
        ("thrust_limit", ThrustLimit, {"T_min": 1.0, "T_max": 20.0, "gain": 4.0}),
    ],
)
def test_entry_points_load_the_bundled_classes(name: str, cls: type, params: dict) -> None:
    assert isinstance(fc.load_constraint(name, **params), cls)
