"""Checks before a run: the reference against the limits, declared smoothness, the plant's maps,
and the regularity guard (issue: a controller that holds beyond one scenario)."""

from __future__ import annotations

import warnings
from typing import Any

import casadi as ca
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import flatctl as fc
from flatctl.constraints import Box, HalfSpace
from flatctl.engine.checks import ReferenceWarning
from flatctl.errors import FlatnessError, ReferenceSmoothnessError, SingularityError
from flatctl.layers.regularity import RegularityGuard
from flatctl.systems import DoubleIntegrator, PlanarQuadrotor, WheeledMobileRobot


class Sine(fc.Reference):
    """``r(t) = A sin(w t)``: needs ``|u| <= A w^2`` on a double integrator."""

    smoothness = float("inf")

    def __init__(self, amplitude: float, frequency: float) -> None:
        self.amplitude, self.frequency, self.dim = amplitude, frequency, 1

    def __call__(self, t: Any) -> Any:
        return self.amplitude * ca.sin(self.frequency * t)


@settings(max_examples=10, deadline=None)
@given(amplitude=st.floats(0.5, 2.0), frequency=st.floats(1.0, 3.0), limit=st.floats(0.2, 0.9))
def test_the_check_names_the_limit_and_the_time_a_reference_needs_beyond(
    amplitude: float, frequency: float, limit: float
) -> None:
    need = amplitude * frequency**2  # the peak acceleration exact tracking needs
    bound = limit * need
    cascade = fc.Cascade(
        DoubleIntegrator(1),
        [
            fc.OutputTVO(fc.Tracking(Sine(amplitude, frequency)), poles=[-3, -3]),
            fc.InputTVO([Box([-bound], [bound])]),
        ],
    )
    t_final = 2 * np.pi / frequency
    findings = [f for f in cascade.check([0.0, amplitude * frequency], t_final)]
    upper = [f for f in findings if f.label == "Box.upper[0]"]
    lower = [f for f in findings if f.label == "Box.lower[0]"]
    assert upper and lower and all(f.kind == "input limit" for f in upper + lower)
    # u_r = -A w^2 sin(w t): above +bound around t = 3 pi / (2 w), by need - bound at worst
    worst = max(upper, key=lambda f: f.value)
    assert worst.t_worst == pytest.approx(1.5 * np.pi / frequency, abs=2e-3)
    assert worst.value == pytest.approx(need - bound, rel=1e-4)
    assert worst.reference_input[0] == pytest.approx(need, rel=1e-4)
    # the interval is where |u_r| > bound: sin(w t) < -limit
    half_width = (np.pi / 2 - np.arcsin(limit)) / frequency
    assert worst.t_end - worst.t_start == pytest.approx(2 * half_width, abs=3e-3)


def test_simulate_warns_with_the_findings_and_a_fitting_reference_is_quiet() -> None:
    def cascade(bound: float) -> fc.Cascade:
        return fc.Cascade(
            DoubleIntegrator(1),
            [
                fc.OutputTVO(fc.Tracking(Sine(1.0, 2.0)), poles=[-3, -3]),
                fc.InputTVO([Box([-bound], [bound])]),
            ],
        )

    with pytest.warns(ReferenceWarning, match=r"beyond the limit a0 (<=|>=) -?2 over t = "):
        fc.simulate(cascade(2.0), [0.0, 2.0], 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ReferenceWarning)
        fc.simulate(cascade(10.0), [0.0, 2.0], 1.0)
        fc.simulate(cascade(2.0), [0.0, 2.0], 1.0, check=False)


def test_the_check_reports_output_constraints_and_a_run_past_the_last_knot() -> None:
    ref = fc.SplineReference([0, 1, 2, 3], [(0.0, 0.0), (1.0, 0.5), (2.0, 1.5), (3.0, 1.5)])
    wall = HalfSpace([0.0, 1.0], -1.0)  # y2 <= 1
    cascade = fc.Cascade(DoubleIntegrator(2), [fc.OutputTVO(fc.Tracking(ref), [wall])])
    findings = cascade.check([0, 0, 1, 0], 4.0)
    kinds = {f.kind for f in findings}
    assert kinds == {"output constraint", "past last knot"}
    crossing = next(f for f in findings if f.kind == "output constraint")
    assert 1.0 < crossing.t_start < 2.0 and crossing.t_end == pytest.approx(4.0)
    assert 0.4 < crossing.value < 1.0  # the cubic spline overshoots its 0.5 above the wall


def test_a_user_reference_without_declared_smoothness_is_refused() -> None:
    class Undeclared(fc.Reference):
        def __init__(self) -> None:
            self.dim = 1

        def __call__(self, t: Any) -> Any:
            return ca.sin(t)

    with pytest.raises(ReferenceSmoothnessError, match="does not declare its smoothness"):
        fc.Cascade(DoubleIntegrator(1), [fc.OutputTVO(fc.Tracking(Undeclared()))])


def test_a_wrong_reverse_fails_at_build_with_the_map_named() -> None:
    class SignError(DoubleIntegrator):
        def reverse(self, z: Any, v: Any) -> tuple[Any, Any]:
            x, u = super().reverse(z, v)
            return x, -u

    cascade = fc.Cascade(SignError(1), [fc.OutputTVO(fc.Tracking(fc.ConstantReference([1.0])))])
    with pytest.raises(FlatnessError, match="reverse"):
        fc.simulate(cascade, [0.0, 0.0], 0.1)
    fc.simulate(cascade, [0.0, 0.0], 0.1, verify=False)  # opted out: runs (wrongly) as asked


# ----------------------------------------------------------------------------- regularity guard


def _pressed(margin: Any) -> fc.Cascade:
    """A WMR between two moving walls whose turn rate is boxed tightly: without the guard the
    output layer brakes it to rest (a generated campaign problem, written out)."""
    ref = fc.SplineReference(
        [0.0, 1.0644529, 2.1289059, 3.1933588],
        [
            (0.4709068, -1.4303823),
            (-0.2811035, 0.2521713),
            (-1.1765247, 1.7349130),
            (-1.7992821, 2.1247482),
        ],
    )
    walls = [
        HalfSpace([-0.8625574, 1.4529937], lambda t: 1.0866719 + 0.1375879 * t),
        HalfSpace([-1.1172270, -0.3156674], lambda t: -1.1361107 - 0.0092240 * t),
    ]
    barrier = fc.RelaxedLogBarrier(
        4.5063447, 0.9905978, c_max=25.1786567, delta=0.0594745, degree=6
    )
    return fc.Cascade(
        WheeledMobileRobot(),
        [
            fc.OutputTVO(
                fc.Tracking(ref, weight=2.4809060), walls, barrier, poles=[-2.3330624, -4.3915945]
            ),
            fc.InputTVO(
                [Box([-6.6565895, -1.0414745], [3.8693302, 0.6669190])],
                fc.LogBarrier(13.8304818, 0.3995129),
                gain=23.4165557,
                regular_margin=margin,
            ),
        ],
    )


def test_the_regularity_guard_keeps_the_speed_where_the_plain_layer_stops() -> None:
    x0 = [0.4709068, -1.4303823, 1.9205781, 1.4847647]
    options = {"rtol": 1e-6, "atol": 1e-8, "max_num_steps": 500}
    with pytest.raises(SingularityError, match="speed s"):
        fc.simulate(_pressed(None), x0, 2.55, **options)
    result = fc.simulate(_pressed("auto"), x0, 2.55, **options)  # the WMR's margin: 0.02 m/s
    assert result.states[:, 3].min() >= 0.02 - 1e-9
    assert result.states[:, 3].min() < 0.05  # it did slow to a crawl: the guard held it
    assert result.max_violation() < 0.6  # the relaxed output barrier's tolerance
    assert "RegularityGuard[speed s]" in result.input_labels


def test_the_regularity_guard_finds_the_relative_degree_by_ad() -> None:
    # WMR: speed s, sdot = a (degree 1); quadrotor: thrust T, Tddot = input (degree 2)
    wmr = RegularityGuard(WheeledMobileRobot(), 0.1, gain=2.0)
    x = np.array([0.0, 0.0, 0.3, 0.5])
    assert float(wmr([0.7, 0.0], 0.0, x)) == pytest.approx(-(0.7 + 2.0 * (0.5 - 0.1)))
    quad = PlanarQuadrotor()
    guard = RegularityGuard(quad, 1.0, gain=3.0)
    xq = np.array([0, 0, 0, 0, 0, 0, 5.0, -2.0])  # T = 5, Tdot = -2
    # -(Tddot + 2 lam Tdot + lam^2 (T - eps))
    want = -(0.4 + 2 * 3.0 * -2.0 + 9.0 * (5.0 - 1.0))
    assert float(guard([0.4, 0.0], 0.0, xq)) == pytest.approx(want)
    with pytest.raises(fc.ConfigurationError, match="declares no regular"):
        RegularityGuard(DoubleIntegrator(1), 0.1)


# ----------------------------------------------------------------------------- units


class Centimetres(DoubleIntegrator):
    """The double integrator with its positions in cm (and accelerations in cm/s^2)."""

    output_scale = (100.0, 100.0)
    input_scale = (100.0, 100.0)


@settings(max_examples=3, deadline=None)
@given(c0=st.floats(2.0, 30.0), wall=st.floats(0.3, 1.0), bound=st.floats(2.0, 4.0))
def test_declared_scales_make_one_tuning_serve_any_units(
    c0: float, wall: float, bound: float
) -> None:
    def run(system: Any, k: float) -> Any:
        ref = fc.SplineReference(
            [0, 1, 2, 3], k * np.array([(0.0, 0.0), (1.0, 0.4), (1.5, 1.5), (2.0, 2.0)])
        )
        cascade = fc.Cascade(
            system,
            [
                fc.OutputTVO(
                    fc.Tracking(ref),
                    [HalfSpace([0.0, 1.0], -k * wall)],
                    fc.LogBarrier(c0, 0.5),
                    poles=[-3.0, -3.0],
                ),
                fc.InputTVO([Box([-k * bound] * 2, [k * bound] * 2)], fc.LogBarrier(20.0, 0.5)),
            ],
        )
        return fc.simulate(
            cascade,
            k * np.array([0.0, 0.0, 0.5, 0.2]),
            2.0,
            rtol=1e-10,
            atol=1e-12 * k,
            check=False,
        )

    try:
        metres = run(DoubleIntegrator(2), 1.0)
    except fc.FlatctlError:
        assume(False)  # the property is about two runs of one problem, not about this one
    centimetres = run(Centimetres(2), 100.0)
    np.testing.assert_allclose(centimetres.states / 100.0, metres.states, rtol=1e-5, atol=1e-7)
    # without the declared scales the same numbers give another behaviour in cm (or none)
    try:
        plain = run(DoubleIntegrator(2), 100.0)
    except fc.FlatctlError:
        return
    assert np.abs(plain.states / 100.0 - metres.states).max() > 1e-3


def test_a_limit_is_named_by_label_and_bound_and_warned_once_over_many_intervals() -> None:
    """u_r = -4 sin(2 t) leaves |a0| < 2 twice per period each side: one warning per bound."""
    cascade = fc.Cascade(
        DoubleIntegrator(1),
        [
            fc.OutputTVO(fc.Tracking(Sine(1.0, 2.0)), poles=[-3, -3]),
            fc.InputTVO([Box([-2.0], [2.0])]),
        ],
    )
    t_final = 9.0  # almost three periods: each bound is exceeded in three intervals
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fc.simulate(cascade, [0.0, 2.0], t_final, method="rk4", jit=False)
    messages = [str(w.message) for w in caught if issubclass(w.category, ReferenceWarning)]
    lower = [m for m in messages if "beyond the limit a0 >= -2 over t = " in m]
    upper = [m for m in messages if "beyond the limit a0 <= 2 over t = " in m]
    assert len(lower) == 1 and len(upper) == 1, messages
    assert "Box.lower" not in lower[0]
    spans = lower[0].split(" over t = ")[1].split(" s (worst")[0].split(", ")
    assert len(spans) == 3
    finding = next(f for f in cascade.check([0.0, 2.0], t_final) if f.label == "Box.lower[0]")
    assert finding.bound == "a0 >= -2" and len(finding.intervals) == 3
    assert finding.t_start <= finding.t_worst <= finding.t_end
