"""The regularity guard by the distance to stop (``RegularityGuard(braking=kappa)``).

On the guard's safe set ``h_b = h - p(-hdot)^2 / (2 A) >= 0`` the box holds an input that keeps
the guard (the full recovery), so the guard and the box never leave the input layer an empty set
there; the exponential CBF does, where the thrust still can be stopped but falls too fast for its
gain.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import flatctl as fc
from flatctl.constraints import Box
from flatctl.errors import ConfigurationError
from flatctl.layers.regularity import RegularityGuard
from flatctl.systems import PlanarQuadrotor, WheeledMobileRobot

EPS = 0.5  # N


def guard(hi: float, kappa: float | None) -> RegularityGuard:
    box = Box([-hi, -0.05], [hi, 0.05])
    return RegularityGuard(
        PlanarQuadrotor(), [EPS], 5.0, braking=kappa, boxes=[box.bounds()] if kappa else ()
    )


def value(g: RegularityGuard, u: np.ndarray, x: np.ndarray, t: float = 0.0) -> float:
    return float(ca.DM(g(ca.DM(u), t, ca.DM(x)))[0])


@given(
    thrust=st.floats(EPS, 30.0),
    rate=st.floats(-30.0, 30.0),
    hi=st.floats(3.0, 30.0),
    kappa=st.floats(0.2, 1.0),
    rest=st.lists(st.floats(-2.0, 2.0), min_size=6, max_size=6),
    tau=st.floats(-0.05, 0.05),
)
def test_the_box_keeps_the_braking_guard_wherever_the_thrust_can_be_stopped(
    thrust: float, rate: float, hi: float, kappa: float, rest: list[float], tau: float
) -> None:
    """``h_b >= 0`` (the thrust stoppable under ``kappa`` of the box) => the box's largest thrust
    acceleration keeps the guard: ``c((hi, tau), x) <= 0``."""
    g = guard(hi, kappa)
    x = np.array([*rest[:3], *rest[3:], thrust, rate])
    w = -rate
    delta = 0.1 * np.sqrt(2 * kappa * hi * EPS)
    p = (w + np.sqrt(w**2 + delta**2)) / 2
    h_b = thrust - EPS - p**2 / (2 * kappa * hi)
    if h_b >= 0:
        assert value(g, np.array([hi, tau]), x) <= 1e-9 * (1 + abs(rate) ** 2)


def test_where_the_exponential_cbf_leaves_no_input_the_braking_guard_does() -> None:
    """T = 3 N falling at 8 N/s, |Tddot| <= 15: stoppable (64 / 30 < 2.5), but the exponential
    CBF (gain 5) asks for Tddot >= 17.2 > 15; the braking guard (kappa = 1) asks for less than
    the box's bound."""
    x = np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 3.0, -8.0])
    top = np.array([15.0, 0.0])
    assert value(guard(15.0, None), top, x) > 0  # the box's best input breaks it
    assert value(guard(15.0, 1.0), top, x) < 0


def test_a_time_varying_box_enters_the_recovery() -> None:
    """``A(t)`` follows the box's upper bound: a narrowing box tightens the guard."""
    system = PlanarQuadrotor()
    box = Box(lambda t: ca.vertcat(-15.0 + t, -0.05), lambda t: ca.vertcat(15.0 - t, 0.05))
    g = RegularityGuard(system, [EPS], 5.0, braking=1.0, boxes=[box.bounds()])
    x = np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 3.0, -8.0])
    u = np.array([5.0, 0.0])
    assert value(g, u, x, 0.0) < value(g, u, x, 2.0)


def test_braking_is_checked() -> None:
    box = Box([-15.0, -0.05], [15.0, 0.05])
    with pytest.raises(ConfigurationError, match="braking must be in"):
        RegularityGuard(PlanarQuadrotor(), [EPS], braking=1.5, boxes=[box.bounds()])
    with pytest.raises(ConfigurationError, match="needs the input boxes"):
        RegularityGuard(PlanarQuadrotor(), [EPS], braking=0.8)
    # the WMR's speed has relative degree 1: braking leaves its exponential CBF unchanged
    wmr = WheeledMobileRobot()
    wbox = Box([-3.0, -2.0], [3.0, 2.0])
    plain = RegularityGuard(wmr, [0.02])
    braked = RegularityGuard(wmr, [0.02], braking=0.8, boxes=[wbox.bounds()])
    x, u = np.array([0.0, 0.0, 0.3, 1.0]), np.array([-1.0, 0.5])
    assert value(plain, u, x) == value(braked, u, x)
    layer = fc.InputTVO([box], regular_braking=0.8)
    assert layer.guards(PlanarQuadrotor())[0].braking == 0.8
