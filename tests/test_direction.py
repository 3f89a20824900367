"""The direction-preserving request of the output layer (theory M15)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import flatctl as fc
from flatctl.constraints import Box
from flatctl.errors import ConfigurationError
from flatctl.layers.direction import smooth_max_one
from flatctl.systems import DoubleIntegrator, WheeledMobileRobot

finite = st.floats(-20.0, 20.0)


def alpha_of(preserve: fc.DirectionPreserving, system, z, v_b, v_t, limits) -> float:
    zs = ca.SX.sym("z", z.size)
    vb, vt = ca.SX.sym("vb", v_b.size), ca.SX.sym("vt", v_t.size)
    f = ca.Function("a", [zs, vb, vt], [preserve.alpha(system, zs, vb, vt, limits)])
    return float(f(z, v_b, v_t))


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-3.0, 3.0),
    onset=st.floats(0.1, 0.9),
    width=st.floats(0.05, 1.0),
)
def test_smooth_max_is_one_below_the_onset_and_never_below_rho(
    x: float, onset: float, width: float
) -> None:
    width = min(width, 2.0 * (1.0 - onset))
    rho = ca.SX.sym("rho")
    f = ca.Function("s", [rho], [smooth_max_one(rho, onset, width)])
    grad = ca.Function("g", [rho], [ca.gradient(smooth_max_one(rho, onset, width), rho)])
    r = max(0.0, onset + x)
    value = float(f(r))
    assert value >= max(1.0, r) - 1e-12
    if r <= onset:
        assert value == 1.0
    # C^1 at both ends of the blend (the slope is 0 before it and 1 after it)
    for end, slope in ((onset, 0.0), (onset + width, 1.0)):
        assert abs(float(grad(end - 1e-9)) - slope) < 1e-6
        assert abs(float(grad(end + 1e-9)) - slope) < 1e-6


@settings(max_examples=60, deadline=None)
@given(
    v_b=st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2),
    v_t=st.lists(finite, min_size=2, max_size=2),
    limits=st.lists(st.floats(0.5, 5.0), min_size=2, max_size=2),
    reach=st.floats(0.5, 4.0),
)
def test_the_scaled_tracking_part_fits_the_box_and_keeps_its_direction(
    v_b: list, v_t: list, limits: list, reach: float
) -> None:
    # a double integrator: u = v, so the scaled nominal input is u_B + alpha v_T
    system = DoubleIntegrator(dims=2)
    preserve = fc.DirectionPreserving(reach=reach)
    z = np.zeros(4)
    v_b, v_t, lim = np.array(v_b), np.array(v_t), np.array(limits)
    alpha = alpha_of(preserve, system, z, v_b, v_t, lim)
    assert 0.0 < alpha <= 1.0
    scaled = alpha * v_t
    room = reach * lim - np.abs(v_b)
    # inside the box the barrier's part leaves (where it leaves more than its margin), up to the
    # margin's smoothing (at most 0.1 log 2 of the box)
    big = room > 0.5 * reach * lim
    assert np.all(np.abs(scaled[big]) <= room[big] + 0.07 * reach * lim[big])
    rho = np.linalg.norm(v_t / (reach * lim), 8)
    if rho <= 0.5 * 0.5 and np.all(room > 0.8 * reach * lim):  # well below the default onset
        assert alpha == 1.0


def test_a_saturating_request_is_scaled_as_a_whole() -> None:
    # A unicycle asked to turn far beyond its turn-rate limit while braking: without the option the
    # input layer would cut the turn rate alone; with it both inputs are scaled by one factor.
    system = WheeledMobileRobot()
    ref = fc.SplineReference([0.0, 1.0, 2.0, 3.0], [[0, 0], [0.2, 0.9], [0.0, 1.8], [-0.3, 2.5]])
    box = Box(lower=[-3.0, -2.0], upper=[3.0, 2.0])
    x0 = [0.0, 0.0, 0.0, 1.0]  # heading along x, the reference along y: misaligned by 90 deg
    u = {}
    for name, preserve in (("plain", None), ("preserved", fc.DirectionPreserving())):
        out = fc.OutputTVO(fc.Tracking(ref), poles=[-5.0, -5.0], preserve=preserve)
        cascade = fc.Cascade(system, [out, fc.InputTVO([box], gain=30.0)])
        sig = cascade.closed_loop.signals.call({"X": cascade.initial_state(x0), "t": 0.0})
        u[name] = np.asarray(sig["u_nominal"], float).reshape(-1)
    ratio = np.abs(u["plain"]) / [3.0, 2.0]
    assert ratio.max() > 2.0  # the plain request is far outside the box
    # the preserved one is the plain one scaled by one factor (no barrier here) into the box
    factor = u["preserved"] / u["plain"]
    assert factor[0] == pytest.approx(factor[1], rel=1e-9)
    assert np.max(np.abs(u["preserved"]) / [3.0, 2.0]) <= 1.0 + 1e-9


def test_without_a_box_it_is_refused_by_name() -> None:
    ref = fc.ConstantReference([1.0, 0.0])
    out = fc.OutputTVO(fc.Tracking(ref), poles=[-3.0, -3.0], preserve=fc.DirectionPreserving())
    with pytest.raises(ConfigurationError, match="needs the input box"):
        fc.Cascade(DoubleIntegrator(dims=2), [out]).closed_loop  # noqa: B018


@pytest.mark.parametrize(
    "kwargs",
    [
        {"onset": 0.0},
        {"onset": 0.9, "width": 1.0},
        {"power": 3},
        {"margin": 1.0},
        {"reach": -1},
        {"limits": [1.0, -2.0]},
    ],
)
def test_bad_parameters_are_refused(kwargs: dict) -> None:
    with pytest.raises(ConfigurationError, match="DirectionPreserving"):
        fc.DirectionPreserving(**kwargs)
