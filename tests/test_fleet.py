"""Fleets and moving obstacles: keep-out half-spaces, Fleet, separations, the approximate layer."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

import flatctl as fc
from flatctl.constraints import KeepOutDisc, KeepOutEllipse, Separation, split_separation
from flatctl.layers.hurwitz import companion
from flatctl.scenario.fleet import FleetProblem, swap_references
from flatctl.systems import DoubleIntegrator, PlanarQuadrotor, WheeledMobileRobot

coord = st.floats(-5.0, 5.0, allow_nan=False)
point = st.tuples(coord, coord)


def _value(c, y, t=0.0):
    return float(c(np.asarray(y, float), t))


@settings(max_examples=60, deadline=None)
@given(point, st.floats(0.1, 2.0), point, point)
def test_keep_out_disc_allows_only_points_outside(center, radius, towards, y):
    if np.hypot(towards[0] - center[0], towards[1] - center[1]) < 1e-2:
        return
    disc = KeepOutDisc(center=center, radius=radius, towards=towards)
    if _value(disc, y) < 0:
        assert np.hypot(y[0] - center[0], y[1] - center[1]) > radius


@settings(max_examples=60, deadline=None)
@given(point, st.floats(0.1, 2.0), st.floats(0.1, 2.0), st.floats(-3.0, 3.0), point, point)
def test_keep_out_ellipse_allows_only_points_outside(center, a, b, angle, towards, y):
    if np.hypot(towards[0] - center[0], towards[1] - center[1]) < 1e-2:
        return
    e = KeepOutEllipse(center=center, semi_axes=(a, b), angle=angle, towards=towards)
    if _value(e, y) < 0:
        c, s = np.cos(angle), np.sin(angle)
        q = np.array([[c, -s], [s, c]]) @ np.diag([a, b])
        w = np.linalg.solve(q, np.asarray(y) - np.asarray(center))
        assert np.linalg.norm(w) > 1.0


@settings(max_examples=60, deadline=None)
@given(point, point, point, point, st.floats(0.1, 2.0))
def test_separation_halves_imply_the_distance(ri, rj, yi, yj, d):
    if np.hypot(ri[0] - rj[0], ri[1] - rj[1]) < 1e-2:
        return
    si, sj = split_separation(list(ri), list(rj), d, ("a", "b"))
    fleet = fc.Fleet([DoubleIntegrator(), DoubleIntegrator()])
    whole = Separation(fleet, 0, 1, d, references=(list(ri), list(rj)))
    y = np.r_[yi, yj]
    gap = np.hypot(yi[0] - yj[0], yi[1] - yj[1])
    if _value(si, yi) < 0 and _value(sj, yj) < 0:
        assert _value(whole, y) < 0
    if _value(whole, y) < 0:
        assert gap > d


def test_degenerate_geometry_names_the_obstacle_and_the_time():
    ref = fc.SplineReference([0, 1, 2, 3], [[-1, 0], [0, 0], [1, 0], [2, 0]])
    disc = KeepOutDisc(center=lambda t: [t - 1.0, 0.0], radius=0.3, towards=ref, name="rock")
    with pytest.raises(fc.GeometryError, match=r"KeepOutDisc\[rock\].*t = 0 s"):
        disc.validate(3.0)
    off = KeepOutDisc(center=[5.0, 5.0], radius=0.3, towards=ref, name="far")
    off.validate(3.0)


def test_crossing_references_and_overlapping_starts_name_the_pair():
    fleet = fc.Fleet([DoubleIntegrator(), DoubleIntegrator()], names=["a", "b"])
    ra = fc.SplineReference([0, 1, 2, 3], [[-1, 0], [0, 0], [1, 0], [2, 0]])
    rb = fc.SplineReference([0, 1, 2, 3], [[1, 0], [0, 0], [-1, 0], [-2, 0]])
    sep = Separation(fleet, "a", "b", 0.3, references=(ra, rb))
    with pytest.raises(fc.GeometryError, match=r"Separation\[a,b\].*cross at t = 1 s"):
        sep.validate(3.0)
    refs = swap_references([[-1, 0.0], [1, 0.0]], [[1, 0.0], [-1, 0.0]], 4.0, bend=0.5)
    problem = FleetProblem(
        [DoubleIntegrator(), DoubleIntegrator()],
        refs,
        0.5,
        4.0,
        input_lower=[-3, -3],
        input_upper=[3, 3],
        starts=[[0.0, 0.0], [0.1, 0.0]],
        names=["a", "b"],
    )
    cascade = problem.centralized()
    with pytest.raises(fc.InfeasibleStartError, match=r"Separation\[a,b\].*t = 0 s"):
        fc.simulate(cascade, problem.initial_state(), 1.0, rtol=1e-6, atol=1e-8)


def test_fleet_is_a_flat_system_and_mixed_orders_are_refused():
    fleet = fc.Fleet([WheeledMobileRobot(), DoubleIntegrator(), WheeledMobileRobot()])
    fleet.verify(n_samples=10)
    assert fleet.states[:4] == ("r0.px", "r0.py", "r0.th", "r0.s")
    assert fleet.n_inputs == 6 and fleet.order == 2
    assert fleet.regular_labels() == ("r0.speed s", "r2.speed s")
    with pytest.raises(fc.ConfigurationError, match="flat orders differ"):
        fc.Fleet([WheeledMobileRobot(), PlanarQuadrotor()])
    with pytest.raises(fc.ConfigurationError, match="unique names"):
        fc.Fleet([DoubleIntegrator(), DoubleIntegrator()], names=["a", "a"])


def test_position_normal_is_refused_by_the_exact_layer():
    ref = fc.SplineReference([0, 1, 2, 3], [[0, 0], [1, 0], [2, 0], [3, 0]])
    disc = KeepOutDisc(center=[1.5, 0.6], radius=0.3, normal="position")
    with pytest.raises(fc.NonConvexConstraintError, match="ApproximateOutputTVO"):
        fc.Cascade(DoubleIntegrator(), [fc.OutputTVO(fc.Tracking(ref), [disc])])


def _eta_departure(layer_class, normal):
    """Largest |eta(t) - exp(Hhat t) eta(0)| along a run with the nominal input applied."""
    ref = fc.SplineReference([0, 1, 2, 3], [[0, 0], [1, 0.2], [2, 0.0], [3, 0]])
    disc = KeepOutDisc(
        center=[1.0, 0.45],
        radius=0.3,
        towards=ref if normal == "reference" else None,
        normal=normal,
    )
    layer = layer_class(fc.Tracking(ref), [disc], barrier=fc.LogBarrier(c0=5.0), poles=[-3, -3])
    cascade = fc.Cascade(DoubleIntegrator(), [layer])
    result = fc.simulate(cascade, [0.0, 0.0, 1.0, 0.0], 2.0, rtol=1e-9, atol=1e-11, dt=1e-2)
    eta = result.signals["output_tvo.eta"]
    a = np.kron(companion(layer.target_coefficients(2)), np.eye(2))
    predicted = np.array([expm(a * t) @ eta[0] for t in result.times])
    return float(np.max(np.abs(eta - predicted))), result


def test_the_approximate_mode_warns_and_reports_its_departure():
    with pytest.warns(fc.ApproximationWarning, match="only approximately"):
        approx, result = _eta_departure(fc.ApproximateOutputTVO, "position")
    exact, _ = _eta_departure(fc.OutputTVO, "reference")
    assert fc.ApproximateOutputTVO.approximate
    assert result.max_violation() < 0
    print(f"eta departure: exact {exact:.3g}, approximate {approx:.3g}")
    assert exact < 1e-5
    assert approx > 10 * exact  # the Gauss-Newton Hessian breaks the invariant measurably


@settings(max_examples=3, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-0.15, 0.15), st.floats(-0.15, 0.15)), min_size=2, max_size=2),
    st.floats(-0.4, 0.4),
    st.floats(0.2, 0.5),
)
def test_fleet_runs_keep_every_separation_and_clearance(jitter, lane, speed):
    refs = swap_references([[-1.5, 0.0], [1.5, 0.0]], [[1.5, 0.0], [-1.5, 0.0]], 3.0, bend=0.5)
    problem = FleetProblem(
        [DoubleIntegrator(), DoubleIntegrator()],
        refs,
        0.4,
        3.0,
        obstacles=[{"center": lambda t: [lane, -1.5 + speed * t], "radius": 0.2, "name": "disc"}],
        input_lower=[-4.0, -4.0],
        input_upper=[4.0, 4.0],
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fc.FlatctlWarning)
        result = fc.simulate(
            problem.centralized(), problem.initial_state(jitter), 3.0, method="rk4", dt=2e-3
        )
    margins = problem.margins(result.times, result.y)
    assert margins["separation"].min() > 0
    assert margins["clearance"].min() > 0


def test_decentralized_cascades_keep_the_split_separation():
    refs = swap_references([[-1.5, 0.0], [1.5, 0.0]], [[1.5, 0.0], [-1.5, 0.0]], 3.0, bend=0.15)
    problem = FleetProblem(
        [DoubleIntegrator(), DoubleIntegrator()],
        refs,
        0.5,
        3.0,
        input_lower=[-4.0, -4.0],
        input_upper=[4.0, 4.0],
    )
    x0 = problem.initial_state()
    ys = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fc.FlatctlWarning)  # the references come 0.3 m apart
        for i, cascade in enumerate(problem.decentralized()):
            r = fc.simulate(cascade, x0[problem.fleet.state_slice(i)], 3.0, method="rk4", dt=2e-3)
            ys.append(r.y)
    margins = problem.margins(r.times, np.hstack(ys))
    assert margins["separation"].min() > 0


def test_fleet_scenarios_build_and_name_a_bad_field():
    sc = fc.load_scenario(fc.bundled_scenario("fleet_swap"))
    assert isinstance(sc.system, fc.Fleet) and sc.system.n_agents == 4
    assert sc.fleet.pairs and all(not getattr(c, "convex", True) for c in sc.output_constraints)
    text = fc.bundled_scenario("fleet_swap").read_text().replace("bend = 0.6", "bent = 0.6")
    with pytest.raises(fc.ScenarioError, match=r"x\.toml:\d+: field 'fleet\.bent': unknown field"):
        fc.scenario.parse_scenario(text, "x.toml")
