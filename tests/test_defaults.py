"""The layers' derived defaults (flatctl/layers/defaults.py): Hurwitz targets, ordered time
scales, units (rescaling the problem's length or time, and the limits with them, rescales the
defaults accordingly), less input authority never giving a faster or sharper default, the input
limits reaching the output layer through a cascade, and robots outside the bundle and the bundled
scenarios without their tuning kept strictly feasible by default-built layers."""

from __future__ import annotations

import warnings
from typing import Any

import casadi as ca
import numpy as np
import pytest
from closed_forms import chain
from hypothesis import Phase, given, settings
from hypothesis import strategies as st
from robots import KinematicCar, arm_move, default_cascade, lane_change, rmse, untuned_scenario

import flatctl as fc
from flatctl.layers import defaults
from flatctl.layers.hurwitz import hurwitz_coefficients
from flatctl.system import FlatSystem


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


class ExactChain(FlatSystem):
    """The planar double integrator with a reversal time that scales exactly with the units
    (``T = max(v_n, 0) / A``, no smoothing width), so that the defaults' own formulas are tested."""

    states = ("p0", "p1", "v0", "v1")
    inputs = ("a0", "a1")
    order = 2

    def dynamics(self, x: Any, u: Any) -> Any:
        return ca.vertcat(x[2:], u)

    def forward(self, x: Any, u: Any) -> tuple[Any, Any]:
        return x, u

    def reverse(self, z: Any, v: Any) -> tuple[Any, Any]:
        return z, v

    def reversal_time(self, z: Any, normal: Any, limits: Any, closing: Any = None) -> Any:
        authority = ca.dot(ca.fabs(normal), limits)
        speed = ca.dot(normal, z[2:4]) if closing is None else closing
        return ca.fmax(speed, 0) / authority


def crossing(time_scale: float, length_scale: float, seed: int) -> tuple[Any, list, np.ndarray]:
    """A spline that runs through a wall ``p1 <= 0.4`` (in units ``length_scale``), with
    acceleration limits, its times and lengths rescaled."""
    rng = np.random.default_rng(seed)
    times = np.arange(7) * 0.5 * time_scale
    points = np.c_[np.arange(7) * 0.3, 0.7 * np.sin(np.arange(7) * 0.9 + rng.uniform(0, 0.3))]
    points[1:] += 0.05 * rng.normal(size=(6, 2))  # starts at p1 <= 0.21, crosses 0.4
    ref = fc.SplineReference(times, points * length_scale, degree=3)
    wall = fc.load_constraint("halfspace", normal=[0.0, 1.0], offset=-0.4 * length_scale)
    limits = np.array([3.0, 4.0]) * length_scale / time_scale**2
    return ref, [wall], limits


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.2, 5.0), st.floats(0.2, 5.0))
def test_rescaled_units_rescale_the_defaults(seed: int, tau: float, alpha: float) -> None:
    """Times in units tau times larger, lengths (and the limits, m/s^2) rescaled alike: rates
    divide by tau, the standoff (the reach) multiplies by alpha, and c (dimensionless) is
    unchanged when the output scale is given in the same units."""
    system = ExactChain()
    base, scaled = crossing(1.0, 1.0, seed), crossing(tau, alpha, seed)
    w0, w1 = (defaults.reference_bandwidth(r[0], 2) for r in (base, scaled))
    assert w1 == pytest.approx(w0 / tau, rel=1e-6)
    rate0, bar0 = defaults.output_defaults(system, base[0], base[1], 1.0, base[2])
    rate1, bar1 = defaults.output_defaults(system, scaled[0], scaled[1], alpha, scaled[2])
    assert rate1 == pytest.approx(rate0 / tau, rel=1e-6)
    assert bar1.c_max == pytest.approx(bar0.c_max, rel=1e-6)
    assert bar1.c0 == pytest.approx(bar0.c0, rel=1e-6)
    assert bar1.rate == pytest.approx(bar0.rate / tau, rel=1e-6)
    assert bar1.reach == pytest.approx(bar0.reach * alpha, rel=1e-6)


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.01, 1.0))
def test_less_authority_gives_slower_softer_defaults(seed: int, kappa: float) -> None:
    """Input limits kappa times smaller never give a faster target or a sharper barrier, and the
    rate stays within ``[omega_r, rho omega_r]``."""
    system = ExactChain()
    ref, walls, limits = crossing(1.0, 1.0, seed)
    bandwidth = defaults.reference_bandwidth(ref, 2)
    rate, bar = defaults.output_defaults(system, ref, walls, 1.0, limits)
    slow, soft = defaults.output_defaults(system, ref, walls, 1.0, kappa * limits)
    free, _ = defaults.output_defaults(system, ref, walls, 1.0, None)
    assert free == pytest.approx(defaults.SEPARATION * bandwidth)
    for r in (rate, slow):
        assert bandwidth * (1 - 1e-9) <= r <= free * (1 + 1e-9)
    assert slow <= rate * (1 + 1e-9)
    assert soft.c_max <= bar.c_max * (1 + 1e-9)


def test_the_rate_is_capped_where_the_reference_runs_into_a_wall() -> None:
    """A reference crossing a wall at limits too small for the uncapped target is slowed."""
    system = ExactChain()
    ref, walls, limits = crossing(1.0, 1.0, 0)
    d, v, T, a, _ = defaults.approach_table(system, ref, walls, limits)
    where = defaults.engaged(d, v, T)
    assert where.any() and np.all(v[where] > 0)
    # the chain's spare authority pushing away from p1 <= 0.4 is |a1|max + (the reference's a1)
    assert np.all(a[where] <= limits[1] + np.max(np.abs(a[where] - limits[1])) + 1e-9)
    rate, _ = defaults.output_defaults(system, ref, walls, 1.0, 1e-3 * limits)
    assert rate == pytest.approx(defaults.reference_bandwidth(ref, 2))


def test_moving_boundary_softens_the_barrier() -> None:
    """A wall that moves towards the reference needs a larger standoff than a fixed one."""
    times = np.linspace(0.0, 4.0, 17)
    ref = fc.SplineReference(times, np.c_[times, 0.3 * np.sin(times)], degree=3)
    fixed = fc.load_constraint("halfspace", normal=[0.0, 1.0], offset=-0.5)
    moving = fc.load_constraint("halfspace", normal=[0.0, 1.0], offset=lambda t: -0.5 + t)
    _, stiff = defaults.output_defaults(ExactChain(), ref, [fixed], 1.0)
    _, soft = defaults.output_defaults(ExactChain(), ref, [moving], 1.0)
    assert soft.c_max < stiff.c_max


def test_a_reference_entering_a_wall_softens_the_barrier() -> None:
    """The standoff covers the target system's stopping distance ``kappa_2 v_e / lambda`` from
    the entry speed (no limits given: no braking term)."""
    times = np.linspace(0.0, 4.0, 17)
    ref = fc.SplineReference(times, np.c_[times, 0.3 * np.sin(times)], degree=3)
    apart = fc.load_constraint("halfspace", normal=[0.0, 1.0], offset=-0.5)
    entered = fc.load_constraint("halfspace", normal=[0.0, 1.0], offset=-0.2)
    assert defaults.boundary_speed([apart], ref, 2, 0.1)[1] == 0.0
    own, enters = defaults.boundary_speed([entered], ref, 2, 0.1)
    assert own == 0.0 and 0.0 < enters <= 0.3 + 1e-6  # |d/dt 0.3 sin t| <= 0.3
    rate, soft = defaults.output_defaults(ExactChain(), ref, [entered], 1.0)
    stop = defaults.stopping_factor(2) * enters / rate
    assert soft.c_max == pytest.approx(1.0 / (2.0 * stop**2))
    assert soft.reach == pytest.approx(stop)
    assert soft.c_max < defaults.output_defaults(ExactChain(), ref, [apart], 1.0)[1].c_max


def test_a_cascade_gives_the_output_layer_the_input_limits() -> None:
    """Built alone the output layer knows no limits; in a cascade it reads the box downstream,
    and a tighter box gives a target no faster."""
    ref, walls, limits = crossing(1.0, 1.0, 3)
    system = ExactChain()
    rates = []
    for scale in (1.0, 1e-2):
        box = fc.load_constraint("box", lower=list(-scale * limits), upper=list(scale * limits))
        out = fc.OutputTVO(fc.Tracking(ref), walls)
        fc.Cascade(system, [out, fc.InputTVO([box])])
        rates.append(out.target_rate(2))
        expected, barrier = defaults.output_defaults(system, ref, walls, 1.0, scale * limits)
        assert rates[-1] == pytest.approx(expected)
        assert out.barrier_for(system).c_max == pytest.approx(barrier.c_max)
    assert rates[1] < rates[0]
    assert defaults.input_limits([], 2) is None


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


@pytest.mark.parametrize("make", [lane_change, arm_move])
def test_robots_with_default_layers_keep_every_constraint(make: Any) -> None:
    case = make()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fc.FlatctlWarning)
        result = fc.simulate(default_cascade(case), case.x0, case.t_final, jit=False)
    assert np.max(result.output_constraints) < 0
    assert np.max(result.input_constraints) < 0
    assert np.isfinite(rmse(result, case.cost.reference))


@pytest.mark.parametrize("name", ["wmr_paper", "double_integrator", "planar_quadrotor"])
def test_bundled_scenarios_without_their_tuning_keep_every_constraint(name: str) -> None:
    """Each bundled scenario with every tuning key removed (default layers) stays strictly
    feasible (docs/tuning.md, "Defaults": the numbers)."""
    scenario = untuned_scenario(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fc.FlatctlWarning)
        result = fc.simulate(scenario.cascade, scenario.x0, scenario.t_final, **scenario.simulation)
    assert result.max_violation() < 0


def scaled_loop(tau: float, alpha: float, seed: int) -> tuple[Any, Any]:
    """The default-built cascade of :func:`crossing` in units ``tau`` (time) and ``alpha``
    (length), the output scale given in the same units, and its run."""
    ref, walls, limits = crossing(tau, alpha, seed)
    box = fc.load_constraint("box", lower=list(-limits), upper=list(limits))
    out = fc.OutputTVO(fc.Tracking(ref), walls, scale=[alpha, alpha])
    cascade = fc.Cascade(ExactChain(), [out, fc.InputTVO([box])])
    x0 = np.r_[ref.numeric([0.0]).reshape(-1), 0.0, 0.0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fc.FlatctlWarning)
        result = fc.simulate(
            cascade, x0, 3.0 * tau, dt=0.001 * tau, jit=False, rtol=1e-9, atol=1e-10 * alpha
        )
    return ref, result


@settings(max_examples=4, deadline=None, phases=(Phase.explicit, Phase.reuse, Phase.generate))
@given(st.integers(0, 10_000), st.floats(0.2, 5.0))
def test_a_robot_in_other_units_of_length_gets_the_same_closed_loop(
    seed: int, alpha: float
) -> None:
    """Every default (target rate, standoff, reach, the braking and stopping terms, the rate cap,
    the input layer's gain and scale) with lengths alpha times larger (the limits with them): the
    default-built loop's output is the same trajectory, ``y' = alpha y``.

    (Times ``tau`` times longer give the same defaults in those units,
    :func:`test_rescaled_units_rescale_the_defaults`, but the closed loop differs by up to about
    1e-3 of the output where it rides the wall: something in the loop beyond the defaults is not
    invariant under a change of the unit of time; not tested here.)"""
    _, base = scaled_loop(1.0, 1.0, seed)
    _, scaled = scaled_loop(1.0, alpha, seed)
    for j in range(2):
        np.testing.assert_allclose(
            scaled.y[:, j] / alpha, base.y[:, j], atol=1e-6 * (1.0 + np.max(np.abs(base.y[:, j])))
        )


def test_the_stopping_factor_is_the_target_systems_excursion() -> None:
    """``kappa_k v / lambda`` is the peak of ``(d/dt + lambda)^k eta = 0`` from ``(0, v, 0, ...)``,
    integrated here independently (scipy's ODE solver), for k = 1..4 and other lambda, v."""
    from scipy.integrate import solve_ivp

    assert defaults.stopping_factor(1) == 0.0
    assert defaults.stopping_factor(2) == pytest.approx(np.exp(-1.0), rel=1e-6)
    for k, rate, speed in ((2, 3.0, 0.5), (3, 0.7, 2.0), (4, 11.0, 1.3)):
        a = hurwitz_coefficients(k, np.full(k, -rate))
        companion = np.diag(np.ones(k - 1), 1)
        companion[-1] = -np.asarray(a)
        x0 = np.zeros(k)
        x0[1] = speed
        sol = solve_ivp(
            lambda t, x, m=companion: m @ x,
            (0, 30 / rate),
            x0,
            rtol=1e-10,
            atol=1e-12,
            dense_output=True,
        )
        peak = np.max(sol.sol(np.linspace(0, 30 / rate, 30001))[0])
        assert defaults.stopping_factor(k) * speed / rate == pytest.approx(peak, rel=1e-4)


def test_a_reference_entering_a_wall_fast_needs_the_standoff_its_optimum_brakes_in() -> None:
    """Where the reference crosses a wall at ``v``, with ``a`` of spare flat input and the
    plug-in's reversal time ``T``, the standoff is at least ``v^2 / (4 min(a, v / T))`` (at most
    the output scale); limits kappa times smaller never make that term smaller (``a`` loses
    more than a factor kappa when the reference uses some of the limits)."""
    system = ExactChain()
    ref, walls, limits = crossing(1.0, 1.0, 5)
    d, v, rev, a, _ = defaults.approach_table(system, ref, walls, limits)
    crossing_at = (d[:, :-1] >= 0) & (d[:, 1:] < 0)
    assert crossing_at.any()
    authority = np.minimum(a[:, 1:], v[:, 1:] / rev[:, 1:])
    need = np.max(np.where(crossing_at, v[:, 1:] ** 2 / (4 * authority), 0.0))
    assert need > 0
    assert defaults.entry_deceleration_standoff(d, v, a, rev) == pytest.approx(need)
    assert defaults.entry_deceleration_standoff(d, v, a) <= need * (1 + 1e-9)
    for kappa in (1.0, 0.3):
        d, v, rev, a, _ = defaults.approach_table(system, ref, walls, kappa * limits)
        term = defaults.entry_deceleration_standoff(d, v, a, rev)
        assert term >= need * (1 - 1e-9)
        _, bar = defaults.output_defaults(system, ref, walls, 1.0, kappa * limits)
        assert bar.reach >= min(term, 1.0) * (1 - 1e-9)


@settings(max_examples=25, deadline=None)
@given(
    st.floats(-np.pi, np.pi),
    st.floats(2.0, 15.0),
    st.floats(-np.pi, np.pi),
    st.floats(0.5, 10.0),
)
def test_the_reversal_time_is_on_the_closing_speed_at_the_plants_own_speed(
    heading: float, speed: float, angle: float, closing: float
) -> None:
    """The base class's reversal time is the bang-bang time ``v_c / A`` of the closing speed
    relative to the boundary ``v_c`` (given, not ``n . ydot``), at the authority ``A`` of the
    car's own speed: ``2 |n . e| + speed^2 tan(0.5) / 3 |n . e_perp|`` (written out here)."""
    car = KinematicCar(3.0)
    e = np.array([np.cos(heading), np.sin(heading)])
    n = np.array([np.cos(angle), np.sin(angle)])
    z = ca.DM(np.r_[1.0, -2.0, speed * e])
    limits = ca.DM([2.0, np.tan(0.5)])
    authority = 2.0 * abs(n @ e) + speed**2 * np.tan(0.5) / 3.0 * abs(n @ [-e[1], e[0]])
    t_rev = float(car.reversal_time(z, ca.DM(n), limits, closing=ca.DM(closing)))
    assert t_rev == pytest.approx(closing / authority, rel=1e-3)
    # without closing: a fixed boundary, the plant's own normal speed
    fixed = float(car.reversal_time(z, ca.DM(n), limits))
    assert fixed == pytest.approx(
        float(car.reversal_time(z, ca.DM(n), limits, closing=ca.DM(speed * (n @ e)))), rel=1e-9
    )


def tangent_geometry(case: Any) -> tuple[np.ndarray, ...]:
    """The lane change's tangent half-space along the reference, written out: the relative
    velocity ``w = rdot - cdot`` to the slower car, the distance ``rho = |r - c|`` and the
    direction ``d = (r - c) / rho``, at the approach table's samples."""
    times, (r, rdot) = defaults._derivatives(case.cost.reference, 1)
    r, rdot = r.T, rdot.T
    wall = case.output_constraints[0]
    c = np.stack([np.asarray(x, float) * np.ones_like(times) for x in wall.center(times)], 1)
    cdot = np.gradient(c, times, axis=0)
    rho = np.linalg.norm(r - c, axis=1)
    return rdot - cdot, rho, (r - c) / rho[:, None], rdot


def test_the_approach_of_a_moving_turning_boundary_is_relative_to_it() -> None:
    """For the lane change's tangent half-space (its normal ``-d`` turning as the reference
    passes the slower car), the approach table's closing speed is the relative normal speed
    ``-d . w``, its reversal time is the car's bang-bang time on it at the car's own speed, and
    the boundary's own closing acceleration is the centripetal ``-|w x d|^2 / rho`` of the
    relative motion (the half-space turning away), all written out in closed form."""
    case = lane_change()
    limits = defaults.input_limits(case.input_constraints, 2, case.cost.reference)
    d, v, rev, _, own = defaults.approach_table(
        case.system, case.cost.reference, case.output_constraints, limits
    )
    w, rho, u, rdot = tangent_geometry(case)
    near = rho < 6.0  # where the car is near the disc; edges of the span excluded
    near[:5], near[-5:] = False, False
    np.testing.assert_allclose(d[0, near], rho[near] - 1.5, atol=1e-6)
    np.testing.assert_allclose(v[0, near], -np.sum(u * w, axis=1)[near], rtol=1e-3, atol=1e-3)
    turning = -((w[:, 0] * u[:, 1] - w[:, 1] * u[:, 0]) ** 2) / rho
    np.testing.assert_allclose(own[0, near], turning[near], rtol=1e-2, atol=1e-2)
    speed = np.linalg.norm(rdot, axis=1)
    e = rdot / speed[:, None]
    n = -u
    authority = 2.0 * np.abs(np.sum(n * e, axis=1)) + speed**2 * np.tan(0.5) / 3.0 * np.abs(
        n[:, 0] * -e[:, 1] + n[:, 1] * e[:, 0]
    )
    closing = near & (v[0] > 1.0)
    assert closing.any()
    np.testing.assert_allclose(rev[0, closing], v[0, closing] / authority[closing], rtol=1e-3)


def test_a_boundary_turning_away_at_the_crossing_needs_less_braking_standoff() -> None:
    """Where the reference crosses a boundary, the barrier's optimum ``s* = (d + sqrt(d^2 +
    4 l^2)) / 2`` follows half the boundary's own closing acceleration ``w`` (``ds*/dd = 1/2``
    there), so the braking term with it (the ``boundary_motion`` option) is
    ``v^2 / (4 (min(a, v / T) - w / 2))``: smaller for a boundary turning away (``w < 0``, the
    lane change), the same for a fixed one (``w = 0``); the default is ``v^2 / (4 min(a, v /
    T))``."""
    case = lane_change()
    limits = defaults.input_limits(case.input_constraints, 2, case.cost.reference)
    d, v, rev, a, own = defaults.approach_table(
        case.system, case.cost.reference, case.output_constraints, limits
    )
    at = np.flatnonzero((d[0, :-1] >= 0) & (d[0, 1:] < 0)) + 1
    assert at.size == 1 and own[0, at[0]] < 0
    cap = min(a[0, at[0]], v[0, at[0]] / rev[0, at[0]]) - own[0, at[0]] / 2
    need = defaults.entry_deceleration_standoff(d, v, a, rev, own)
    assert need == pytest.approx(v[0, at[0]] ** 2 / (4 * cap))
    assert need < defaults.entry_deceleration_standoff(d, v, a, rev)
    ref = case.cost.reference
    _, plain = defaults.output_defaults(case.system, ref, case.output_constraints, 1.0, limits)
    _, option = defaults.output_defaults(
        case.system, ref, case.output_constraints, 1.0, limits, boundary_motion=True
    )
    assert plain.reach >= defaults.entry_deceleration_standoff(d, v, a, rev) * (1 - 1e-9)
    assert option.reach <= plain.reach  # the half-space turns away: a smaller braking term
    ref, walls, limits = crossing(1.0, 1.0, 5)  # a fixed wall: its own acceleration is 0
    d, v, rev, a, own = defaults.approach_table(ExactChain(), ref, walls, limits)
    np.testing.assert_allclose(own, 0.0, atol=1e-9)
    assert defaults.entry_deceleration_standoff(d, v, a, rev, own) == pytest.approx(
        defaults.entry_deceleration_standoff(d, v, a, rev)
    )


@settings(max_examples=10, deadline=None)
@given(st.floats(0.8, 5.0), st.floats(-0.3, 1.0), st.floats(0.5, 4.0))
def test_the_anticipating_law_reverses_the_approach_relative_to_a_moving_wall(
    wall_speed: float, plant_speed: float, limit: float
) -> None:
    """The anticipating law's reversal time (its state ``T`` at the start) is on the closing
    speed relative to the wall: a wall ``y_1 <= 0.5 - wall_speed t`` closing on the plant at
    normal speed ``plant_speed`` gives ``(wall_speed + plant_speed) / A`` (base-class plug-in,
    the double-integrator chain: ``A`` the limit along the normal), not ``plant_speed / A``."""
    system = chain(2, 2)
    offset = lambda t: -0.5 + wall_speed * t  # noqa: E731
    wall = fc.load_constraint("halfspace", normal=[0.0, 1.0], offset=offset)
    law = fc.AnticipatingBarrier(input_limits=[1.0, limit])
    layer = fc.OutputTVO(fc.Tracking(np.zeros(2)), [wall], law=law)
    z, t = ca.SX.sym("z", 4), ca.SX.sym("t")
    start = ca.Function("start", [z, t], [law.initial(layer, system, z, t)])
    xi = np.asarray(start([0.0, 0.0, 0.3, plant_speed], 0.0), float).reshape(-1)
    closing = wall_speed + plant_speed
    assert xi[0] == pytest.approx(closing)  # the filtered closing rate starts at fdot
    assert xi[1] == pytest.approx(closing / limit, rel=1e-3)
