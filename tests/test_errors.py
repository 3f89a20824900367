"""Every error flatctl raises on purpose: its class, and a message naming the cause, the time and
the offending value (issue 5, item 1; integrator faults, item 4).

Each case is pinned with ``pytest.raises(SpecificError, match=...)``. Cases where the library is
wrong today are marked ``xfail(strict=True)`` with the bug in the reason, so that they turn into
failures (to be unmarked) the moment the bug is fixed.
"""

from __future__ import annotations

import inspect
import re
from typing import Any

import casadi as ca
import numpy as np
import pytest
from hand_tunings import hand_scenario

import flatctl as fc
import flatctl.errors as errors_module
from flatctl.constraint import Constraint
from flatctl.constraints import Ball, Box, HalfSpace, NormBound, SpeedLimit, ThrustLimit
from flatctl.engine.simulate import Simulator
from flatctl.errors import (
    ConfigurationError,
    FlatctlError,
    FlatnessError,
    InfeasibleStartError,
    IntegrationError,
    NonConvexConstraintError,
    ReferenceSmoothnessError,
    ScenarioError,
    SingularityError,
    UnknownPluginError,
)
from flatctl.scenario.builder import parse_scenario
from flatctl.systems import DoubleIntegrator, PlanarQuadrotor, WheeledMobileRobot

WMR_X0 = [0.0, -3.0, 1.1526, 1.0]
HOVER = [0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 9.81, 0.0]


def paper_reference() -> fc.SplineReference:
    return fc.SplineReference(
        [0.0, 1.25, 2.5, 3.75, 5.0],
        [[0.0, -3.0], [1.0, -2.5], [2.0, -3.0], [3.0, -2.0], [4.0, -2.0]],
    )


def quad_reference(degree: int = 5) -> fc.SplineReference:
    return fc.SplineReference(
        [0.0, 1.0, 2.0, 3.0, 4.0, 5.0],
        [[0.0, 1.0], [0.5, 1.0], [1.5, 0.6], [2.5, 0.2], [3.5, 0.6], [4.0, 1.0]],
        degree=degree,
    )


def wmr_cascade(
    output: list[Any] = (),
    inputs: list[Any] | None = (),
    poles: Any = (-4.0, -4.0),  # type: ignore[assignment]
) -> fc.Cascade:
    """The paper's WMR set-up with fixed barriers; ``inputs=None`` leaves the input layer out."""
    layers: list[Any] = [
        fc.OutputTVO(
            fc.Tracking(paper_reference()),
            list(output),
            barrier=fc.LogBarrier(5.0, 0.5),
            poles=list(poles),
        )
    ]
    if inputs is not None:
        layers.append(fc.InputTVO(list(inputs), barrier=fc.LogBarrier(20.0, 0.5), gain=40.0))
    return fc.Cascade(WheeledMobileRobot(), layers)


def quad_cascade(inputs: list[Any]) -> fc.Cascade:
    return fc.Cascade(
        PlanarQuadrotor(),
        [
            fc.OutputTVO(fc.Tracking(quad_reference()), poles=[-2.0] * 4),
            fc.InputTVO(inputs, gain=40.0),
        ],
    )


class KeepOut(Constraint):
    """A keep-out disc ``r^2 - ||s - c||^2 <= 0``: concave, so not allowed in a layer."""

    dim = 2

    @property
    def size(self) -> int:
        return 1

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        return 1.0 - ca.sumsqr(signal - ca.DM([5.0, 5.0]))

    def labels(self) -> tuple[str, ...]:
        return ("KeepOut",)


# ============================================================================ the hierarchy

ERROR_CLASSES = [
    getattr(errors_module, name)
    for name in errors_module.__all__
    if inspect.isclass(getattr(errors_module, name))
    and issubclass(getattr(errors_module, name), Exception)
    and not issubclass(getattr(errors_module, name), Warning)
]


@pytest.mark.parametrize("cls", ERROR_CLASSES, ids=lambda c: c.__name__)
def test_every_error_is_a_flatctl_error(cls: type) -> None:
    assert issubclass(cls, FlatctlError)
    assert cls.__module__ == "flatctl.errors"
    assert getattr(fc, cls.__name__) is cls


def test_the_issue_names_every_kind_of_error() -> None:
    names = {cls.__name__ for cls in ERROR_CLASSES}
    assert {
        "FlatnessError",
        "InfeasibleStartError",
        "ConstraintViolation",
        "SingularityError",
        "IntegrationError",
        "ConfigurationError",
    } <= names
    # Configuration problems are also ValueErrors, unknown names also KeyErrors (for callers
    # that catch the built-in kinds).
    assert issubclass(ConfigurationError, ValueError)
    assert issubclass(UnknownPluginError, KeyError)
    for cls in (NonConvexConstraintError, ReferenceSmoothnessError, ScenarioError):
        assert issubclass(cls, ConfigurationError)
    assert not issubclass(FlatnessError, ConfigurationError)


# ============================================================================ wrong array sizes


def test_initial_state_of_the_wrong_size() -> None:
    with pytest.raises(
        ConfigurationError,
        match=r"initial state of WheeledMobileRobot must have 4 entries "
        r"\('px', 'py', 'th', 's'\), got 3",
    ):
        fc.simulate(wmr_cascade(), [0.0, -3.0, 1.0], 1.0)


def test_poles_of_the_wrong_count() -> None:
    with pytest.raises(ConfigurationError, match=r"need 2 poles for flat order 2, got 3"):
        wmr_cascade(poles=[-1.0, -2.0, -3.0])
    with pytest.raises(ConfigurationError, match=r"need 4 poles for flat order 4, got 2"):
        fc.Cascade(PlanarQuadrotor(), [fc.OutputTVO(fc.Tracking(quad_reference()), poles=[-1, -2])])


def test_coefficients_of_the_wrong_count() -> None:
    with pytest.raises(ConfigurationError, match=r"need 2 coefficients for flat order 2, got 1"):
        fc.Cascade(DoubleIntegrator(1), [fc.OutputTVO(fc.Tracking([0.0]), coefficients=[1.0])])


def test_tracking_weight_of_the_wrong_size() -> None:
    with pytest.raises(ConfigurationError, match=r"m = 2; got shape \(3, 3\)"):
        fc.Tracking(paper_reference(), weight=[1.0, 2.0, 3.0])


def test_input_cost_weight_of_the_wrong_size() -> None:
    layers = [fc.OutputTVO(fc.Tracking(paper_reference())), fc.InputTVO([], cost=np.eye(3))]
    with pytest.raises(
        ConfigurationError, match=r"cost weight must be symmetric positive definite \(2x2\)"
    ):
        fc.Cascade(WheeledMobileRobot(), layers)


def test_output_constraint_of_the_wrong_dimension() -> None:
    with pytest.raises(
        ConfigurationError,
        match=r"HalfSpace\(normal=\[1.0, 2.0, 3.0\].*applies to a signal of size 3, but the flat "
        r"output of WheeledMobileRobot has size 2",
    ):
        wmr_cascade(output=[HalfSpace([1.0, 2.0, 3.0], 0.0)])


def test_input_constraint_of_the_wrong_dimension() -> None:
    with pytest.raises(
        ConfigurationError,
        match=r"applies to a signal of size 3, but the input of WheeledMobileRobot has size 2",
    ):
        wmr_cascade(inputs=[Box([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0])])


def test_reference_of_the_wrong_dimension() -> None:
    with pytest.raises(
        ConfigurationError,
        match=r"the reference has 3 entries, the flat output of WheeledMobileRobot has 2",
    ):
        fc.Cascade(WheeledMobileRobot(), [fc.OutputTVO(fc.Tracking(np.zeros(3)))])


def test_box_bounds_of_different_sizes() -> None:
    with pytest.raises(
        ConfigurationError, match=r"Box: lower and upper must have the same size.*2 and 3"
    ):
        Box([-1.0, -1.0], [1.0, 1.0, 1.0])


# ============================================================================ NaN and infinity


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_initial_state(bad: float) -> None:
    x0 = [0.0, bad, 1.1526, 1.0]
    with pytest.raises(
        ConfigurationError,
        match=rf"initial state at t = 0 s is not finite in \['py'\]: \[0.0, {bad}",
    ):
        fc.simulate(wmr_cascade(), x0, 1.0)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_box_bounds(bad: float) -> None:
    with pytest.raises(ConfigurationError, match=rf"Box.lower must be finite, got \[{bad}, -1.0\]"):
        Box([bad, -1.0], [1.0, 1.0])
    with pytest.raises(ConfigurationError, match=rf"Box.upper must be finite, got \[1.0, {bad}\]"):
        Box([-1.0, -1.0], [1.0, bad])


def test_time_varying_box_bound_that_becomes_infinite_is_caught_before_integrating(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(Simulator, "_integrate", _must_not_integrate)
    limits = Box(lambda t: [-3.0, ca.log(2.0 - t)], [3.0, 2.0])  # -inf at t = 2 s
    with pytest.raises(
        ConfigurationError,
        match=r"Box: bounds are not finite at t = 2 s: lower = \[-3.0, -inf\], "
        r"upper = \[3.0, 2.0\]",
    ):
        fc.simulate(wmr_cascade(inputs=[limits]), WMR_X0, 4.0)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_halfspace(bad: float) -> None:
    with pytest.raises(
        ConfigurationError, match=rf"HalfSpace: normal must be finite, got \[{bad}, 1.0\]"
    ):
        HalfSpace([bad, 1.0], 0.0)
    with pytest.raises(
        ConfigurationError, match=rf"HalfSpace.offset must be finite, got \[{bad}\]"
    ):
        HalfSpace([1.0, 1.0], bad)


def test_zero_halfspace_normal() -> None:
    with pytest.raises(
        ConfigurationError, match=r"HalfSpace: normal must be nonzero, got \[0.0, 0.0\]"
    ):
        HalfSpace([0.0, 0.0], 1.0)


@pytest.mark.parametrize("bad", [np.nan, np.inf, 0.0, -1.0])
def test_bad_log_barrier_c0(bad: float) -> None:
    with pytest.raises(
        ConfigurationError, match=rf"LogBarrier: c0 must be positive and finite, got {bad}"
    ):
        fc.LogBarrier(c0=bad)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -0.5])
def test_bad_log_barrier_rate(bad: float) -> None:
    with pytest.raises(
        ConfigurationError, match=rf"LogBarrier: rate must be >= 0 and finite, got {bad}"
    ):
        fc.LogBarrier(c0=1.0, rate=bad)


def test_bad_log_barrier_cap() -> None:
    with pytest.raises(ConfigurationError, match=r"LogBarrier: c_max must be positive, got nan"):
        fc.LogBarrier(c0=1.0, c_max=np.nan)


def test_non_finite_poles_and_gains() -> None:
    with pytest.raises(
        ConfigurationError, match=r"target-system coefficients must be finite, got \[nan"
    ):
        wmr_cascade(poles=[np.nan, -2.0])
    with pytest.raises(
        ConfigurationError, match=r"InputTVO: gain b must be positive and finite, got nan"
    ):
        fc.InputTVO([], gain=np.nan)
    with pytest.raises(ConfigurationError, match=r"Tracking: weight must be finite"):
        fc.Tracking(paper_reference(), weight=np.nan)


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_non_finite_tracking_weight_names_the_value() -> None:
    with pytest.raises(ConfigurationError, match=r"weight must be finite.*inf"):
        fc.Tracking(paper_reference(), weight=np.inf)


def test_non_finite_system_parameter() -> None:
    with pytest.raises(
        ConfigurationError, match=r"PlanarQuadrotor: mass must be a positive finite number, got nan"
    ):
        PlanarQuadrotor(mass=np.nan)


def test_non_finite_simulation_settings() -> None:
    cascade = wmr_cascade()
    with pytest.raises(ConfigurationError, match=r"simulate: dt must be positive, got nan"):
        fc.simulate(cascade, WMR_X0, 1.0, dt=np.nan)
    with pytest.raises(
        ConfigurationError, match=r"simulate: t_final must be finite and > t0 = 0, got inf"
    ):
        fc.simulate(cascade, WMR_X0, np.inf)


def test_non_finite_reference() -> None:
    with pytest.raises(
        ConfigurationError, match=r"SplineReference: times and points must be finite"
    ):
        fc.SplineReference([0.0, 1.0, 2.0, 3.0], [0.0, np.nan, 1.0, 2.0])


# ============================================================================ poles not Hurwitz


@pytest.mark.parametrize(
    ("poles", "bad"),
    [
        ([1.0, -2.0], r"\[\(1\+0j\)\]"),
        ([0.0, -1.0], r"\[0j\]"),
        ([1 + 1j, 1 - 1j], r"\[\(1\+1j\), \(1-1j\)\]"),
    ],
    ids=["unstable", "marginal", "unstable-pair"],
)
def test_poles_not_hurwitz(poles: list[complex], bad: str) -> None:
    with pytest.raises(
        ConfigurationError,
        match=rf"the target system is not Hurwitz: pole\(s\) {bad} have real part >= 0",
    ):
        wmr_cascade(poles=poles)


def test_coefficients_not_hurwitz() -> None:
    with pytest.raises(
        ConfigurationError,
        match=r"not Hurwitz: pole\(s\) \[\(0.5\+0.866025j\), \(0.5-0.866025j\)\].*"
        r"coefficients a_0..a_1 = \[1.0, -1.0\]",
    ):
        fc.Cascade(
            DoubleIntegrator(1), [fc.OutputTVO(fc.Tracking([0.0]), coefficients=[1.0, -1.0])]
        )


def test_complex_poles_without_their_conjugate() -> None:
    with pytest.raises(ConfigurationError, match=r"complex poles must come in conjugate pairs"):
        wmr_cascade(poles=[-1 + 1j, -1 - 2j])


# ============================================================================ crossed bounds


def _must_not_integrate(self: Simulator, *args: Any, **kwargs: Any) -> Any:
    raise AssertionError("simulate integrated although the problem was invalid")


def test_constant_crossed_bounds() -> None:
    with pytest.raises(
        ConfigurationError,
        match=r"Box: crossed bounds in component 0 at t = 0 s: lower\[0\] = 1 >= upper\[0\] = 0 "
        r"\(need lower < upper; the bounds are constant",
    ):
        Box([1.0, -1.0], [0.0, 1.0])


def test_time_varying_bounds_that_cross_are_caught_before_integrating(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(Simulator, "_integrate", _must_not_integrate)
    limits = Box(lambda t: [-3.0 + t, -2.0], lambda t: [3.0 - t, 2.0])  # cross at t = 3 s
    with pytest.raises(
        ConfigurationError,
        match=r"Box: crossed bounds in component 0 at t = 3 s: lower\[0\] = 0 >= upper\[0\] = 0",
    ):
        fc.simulate(wmr_cascade(inputs=[limits]), WMR_X0, 4.0)


def test_bounds_that_cross_only_after_the_run_are_fine() -> None:
    limits = Box(lambda t: [-3.0 + t, -2.0], lambda t: [3.0 - t, 2.0])
    result = fc.simulate(wmr_cascade(inputs=[limits]), WMR_X0, 0.5)
    assert result.max_violation() < 0


def test_radius_that_turns_negative_is_caught_before_integrating(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(Simulator, "_integrate", _must_not_integrate)
    arena = Ball([0.0, -3.0], lambda t: 2.0 - t)
    with pytest.raises(
        ConfigurationError, match=r"Ball: radius must be positive.*at t = 2 s radius = 0"
    ):
        fc.simulate(wmr_cascade(output=[arena]), WMR_X0, 4.0)


def test_time_varying_speed_limits_that_cross_are_caught_before_integrating(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(Simulator, "_integrate", _must_not_integrate)
    limits = SpeedLimit(s_min=lambda t: 0.3 * t, s_max=1.2, gain=5.0)  # cross at t = 4 s
    with pytest.raises(ConfigurationError, match=r"s_min.*s_max.*t = 4"):
        fc.simulate(wmr_cascade(inputs=[limits]), WMR_X0, 5.0)


# ============================================================================ infeasible starts


def test_start_outside_an_output_constraint() -> None:
    wall = HalfSpace([1.0, 2.0], lambda t: 6.5 + 0.2 * t)  # value 0.5 at the start
    with pytest.raises(
        InfeasibleStartError,
        match=r"the start is outside the output constraint HalfSpace of output_tvo at t = 0 s: "
        r"value 0.5 must be < 0 \(x0 = \[0.0, -3.0, 1.1526, 1.0\]\)",
    ):
        fc.simulate(wmr_cascade(output=[wall], inputs=None), WMR_X0, 1.0)


def test_start_on_an_output_constraint_boundary() -> None:
    wall = HalfSpace([1.0, 2.0], 6.0)  # value exactly 0: strict feasibility is required
    with pytest.raises(
        InfeasibleStartError, match=r"HalfSpace of output_tvo at t = 0 s: value 0 must be < 0"
    ):
        fc.simulate(wmr_cascade(output=[wall], inputs=None), WMR_X0, 1.0)


@pytest.mark.parametrize(
    "limits",
    [[], [Box([-3.0, -2.0], [3.0, 2.0])], [SpeedLimit(s_max=2.0)], [NormBound(5.0)]],
    ids=["no-limits", "box", "speed-limit", "norm-bound"],
)
def test_start_outside_an_output_constraint_with_an_input_layer(limits: list[Any]) -> None:
    """Output constraints are checked before the input layer is initialised (its initial state is
    undefined outside the output set), so the message names the constraint, not a NaN."""
    wall = HalfSpace([1.0, 2.0], lambda t: 6.5 + 0.2 * t)
    with pytest.raises(
        InfeasibleStartError,
        match=r"the start is outside the output constraint HalfSpace of output_tvo at t = 0 s: "
        r"value 0.5 must be < 0",
    ):
        fc.simulate(wmr_cascade(output=[wall], inputs=limits), WMR_X0, 1.0)


def test_start_outside_an_input_constraint_speed_above_the_limit() -> None:
    """Start at 1 m/s with ``s <= 0.5`` and ``|a| <= 3``: the CBF needs ``a <= 10 (0.5 - 1) = -5``,
    which the box forbids, so no input is admissible at the start."""
    limits = [Box([-3.0, -2.0], [3.0, 2.0]), SpeedLimit(s_max=0.5, gain=10.0)]
    with pytest.raises(
        InfeasibleStartError,
        match=r"the start is outside the state constraint SpeedLimit.max: speed s <= s_max "
        r"of input_tvo at "
        r"t = 0 s: value 0.5 must be < 0",
    ):
        fc.simulate(wmr_cascade(inputs=limits), WMR_X0, 1.0)


def test_start_outside_an_input_set_that_is_empty() -> None:
    limits = [Box([1.0, 1.0], [2.0, 2.0]), NormBound(0.5)]  # disjoint: no admissible input
    with pytest.raises(
        InfeasibleStartError,
        match=r"no input strictly inside the input constraints at t = 0 s: Box.lower\[0\] = 0.5 "
        r"at the nearest point \[0.5, 0.5\]",
    ):
        fc.simulate(wmr_cascade(inputs=limits), WMR_X0, 1.0)


def test_start_slightly_above_the_speed_limit() -> None:
    limits = [Box([-3.0, -2.0], [3.0, 2.0]), SpeedLimit(s_max=0.95, gain=5.0)]
    with pytest.raises(InfeasibleStartError, match=r"SpeedLimit.max"):
        fc.simulate(wmr_cascade(inputs=limits), WMR_X0, 1.0)


def test_start_below_the_thrust_limit() -> None:
    limits = [Box([-15.0, -0.05], [15.0, 0.05]), ThrustLimit(9.0, 20.0, 4.0)]
    x0 = [0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 8.5, 0.0]
    with pytest.raises(InfeasibleStartError, match=r"ThrustLimit.min"):
        fc.simulate(quad_cascade(limits), x0, 1.0)


def test_thrust_limit_start_condition_is_enforced() -> None:
    x0 = [0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 9.5, -20.0]
    try:
        result = fc.simulate(quad_cascade([ThrustLimit(9.0, 20.0, 2.0)]), x0, 1.0)
    except InfeasibleStartError:
        return
    assert result.max_violation() < 0  # the library thinks the run was feasible ...
    assert result.states[:, 6].min() >= 9.0  # ... but the thrust went below T_min


# ============================================================================ singular regions


def test_start_at_rest_is_singular_for_the_wmr() -> None:
    with pytest.raises(
        SingularityError,
        match=r"initial state at t = 0 s is singular for WheeledMobileRobot: "
        r"speed s = 0 must be > 0",
    ):
        fc.simulate(wmr_cascade(), [0.0, -3.0, 1.1526, 0.0], 1.0)


def test_start_without_thrust_is_singular_for_the_quadrotor() -> None:
    with pytest.raises(
        SingularityError,
        match=r"initial state at t = 0 s is singular for PlanarQuadrotor: thrust T = 0 must be > 0",
    ):
        fc.simulate(quad_cascade([]), [0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0)


def test_wmr_braking_to_rest_reaches_the_singularity() -> None:
    """A reference that stops at 0.5 m after 1 s: without the regularity guard the robot brakes
    through speed 0; with it (the default) it keeps crawling at the margin instead."""
    stop = fc.SplineReference([0.0, 1.0, 2.0, 3.0, 4.0], [[0.0, 0.0]] + [[0.5, 0.0]] * 4)

    def cascade_with(margin: Any) -> fc.Cascade:
        return fc.Cascade(
            WheeledMobileRobot(),
            [
                fc.OutputTVO(fc.Tracking(stop), poles=[-3.0, -3.0]),
                fc.InputTVO([Box([-3.0, -2.0], [3.0, 2.0])], regular_margin=margin),
            ],
        )

    guarded = fc.simulate(cascade_with("auto"), [0.0, 0.0, 0.0, 1.0], 3.0)
    assert guarded.states[:, 3].min() >= 0.02 - 1e-9
    cascade = cascade_with(None)
    with pytest.raises(
        SingularityError,
        match=r"the trajectory reached a singular region at t = 1\.3\d{3} s: speed s = -[0-9.e-]+ "
        r"must be > 0 \(state .*\)\. Partial result attached",
    ) as info:
        fc.simulate(cascade, [0.0, 0.0, 0.0, 1.0], 3.0)
    err = info.value
    assert 1.3 < err.time < 1.4
    partial = err.partial
    assert isinstance(partial, fc.Result) and partial.meta.get("partial") is True
    assert partial.times[-1] < err.time
    assert np.all(partial.states[:, 3] > 0)  # regular up to the failure
    assert partial.states[-1, 3] < 1e-3


def test_quadrotor_in_free_fall_reaches_zero_thrust() -> None:
    """A reference falling at 1.3 g needs negative thrust."""
    times = np.linspace(0.0, 3.0, 7)
    fall = fc.SplineReference(
        times, np.c_[np.zeros(7), 10.0 - 0.5 * 9.81 * 1.3 * times**2], degree=5
    )
    cascade = fc.Cascade(PlanarQuadrotor(), [fc.OutputTVO(fc.Tracking(fall), poles=[-3.0] * 4)])
    with pytest.raises(
        SingularityError,
        match=r"reached a singular region at t = 0\.2\d{3} s: thrust T = -[0-9.e-]+ must be > 0",
    ) as info:
        fc.simulate(cascade, [0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 9.81, 0.0], 3.0)
    assert 0.2 < info.value.time < 0.3
    assert isinstance(info.value.partial, fc.Result)
    assert np.all(info.value.partial.states[:, 6] > 0)


def test_slow_approach_to_rest_names_the_singularity() -> None:
    """No barrier at all: the robot creeps to rest (s -> 0), the turn rate w = ... / s stiffens."""
    stop = fc.SplineReference(
        [0.0, 1.0, 2.0, 3.0], [[0.0, 0.0], [0.8, 0.0], [1.2, 0.0], [1.2, 0.0]]
    )
    cascade = fc.Cascade(
        WheeledMobileRobot(), [fc.OutputTVO(fc.Tracking(stop), poles=[-3.0, -3.0])]
    )
    with pytest.raises((SingularityError, IntegrationError), match=r"speed s"):
        fc.simulate(cascade, [0.0, 0.0, 0.0, 1.0], 3.0)


# ============================================================================ references too rough


def test_cubic_reference_is_too_rough_for_the_quadrotor() -> None:
    with pytest.raises(
        ReferenceSmoothnessError,
        match=r"output_tvo: the cost's reference is C\^2 in time, but flat order 4 of "
        r"PlanarQuadrotor needs C\^4 \(M7 uses d\^k r/dt\^k\); "
        r"use SplineReference\(\.\.\., degree=5\)",
    ):
        fc.Cascade(PlanarQuadrotor(), [fc.OutputTVO(fc.Tracking(quad_reference(degree=3)))])


def test_c1_reference_is_too_rough_for_order_two() -> None:
    class Kinked(fc.Reference):
        dim, smoothness = 2, 1

        def __call__(self, t: Any) -> Any:
            return ca.vertcat(t, ca.fmax(t - 1.0, 0.0) ** 2)

    with pytest.raises(
        ReferenceSmoothnessError,
        match=r"C\^1 in time, but flat order 2 of WheeledMobileRobot needs C\^2",
    ):
        fc.Cascade(WheeledMobileRobot(), [fc.OutputTVO(fc.Tracking(Kinked()))])


# ============================================================================ unknown plug-ins


def test_unknown_system_lists_the_known_ones() -> None:
    with pytest.raises(
        UnknownPluginError,
        match=r"unknown flatctl.systems plug-in 'segway'; known: double_integrator, "
        r"planar_quadrotor, wmr",
    ) as info:
        fc.load_system("segway")
    assert str(info.value).startswith("unknown flatctl.systems plug-in")  # not a KeyError repr


def test_unknown_constraint_lists_the_known_ones() -> None:
    import importlib.metadata

    known = sorted({e.name for e in importlib.metadata.entry_points(group="flatctl.constraints")})
    assert {"ball", "box", "halfspace", "live_separation", "thrust_limit"} <= set(known)
    with pytest.raises(
        UnknownPluginError,
        match=r"unknown flatctl.constraints plug-in 'donut'; known: " + ", ".join(known) + "$",
    ):
        fc.load_constraint("donut")


def test_bad_plugin_parameters() -> None:
    with pytest.raises(ConfigurationError, match=r"system 'wmr': bad parameters \{'wheels': 3\}"):
        fc.load_system("wmr", wheels=3)


# ============================================================================ scenario files

SCENARIO = """\
name = "tiny"

[system]
name = "wmr"

[initial]
state = [0.0, -3.0, 1.1526, 1.0]

[simulation]
t_final = 1.0

[reference]
times = [0.0, 1.25, 2.5, 3.75, 5.0]
points = [[0.0, -3.0], [1.0, -2.5], [2.0, -3.0], [3.0, -2.0], [4.0, -2.0]]

[output_layer]
c0 = 2.0
poles = [-4.0, -4.0]

[[output_layer.constraints]]
type = "halfspace"
normal = [1.0, 2.0]
offset = "0.2 * t - 0.1"

[input_layer]
gain = 40.0

[[input_layer.constraints]]
type = "box"
lower = [-3.0, -2.0]
upper = [3.0, 2.0]
"""


def _line(text: str, needle: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), 1) if needle in line)


def test_the_scenario_used_below_is_valid() -> None:
    scenario = parse_scenario(SCENARIO, "tiny.toml")
    assert scenario.t_final == 1.0 and scenario.x0.size == 4


def test_scenario_with_a_toml_syntax_error_gives_the_line() -> None:
    text = SCENARIO.replace("t_final = 1.0", "t_final = = 1.0")
    line = _line(text, "t_final")
    with pytest.raises(
        ScenarioError, match=rf"tiny.toml: malformed TOML: .*\(at line {line}, column \d+\)"
    ):
        parse_scenario(text, "tiny.toml")


def test_scenario_with_an_ill_typed_field_gives_the_line() -> None:
    text = SCENARIO.replace("t_final = 1.0", 't_final = "fast"')
    line = _line(text, "t_final")
    with pytest.raises(
        ScenarioError,
        match=rf"tiny.toml:{line}: field 'simulation.t_final': must be a finite number, got 'fast'",
    ):
        parse_scenario(text, "tiny.toml")


def test_scenario_with_a_negative_output_weight_gives_the_line() -> None:
    text = SCENARIO.replace("gain = 40.0", "gain = 40.0\noutput_weight = -0.1")
    line = _line(text, "output_weight")
    with pytest.raises(
        ScenarioError,
        match=rf"tiny.toml:{line}: field 'input_layer.output_weight': must be >= 0",
    ):
        parse_scenario(text, "tiny.toml")
    layer = list(parse_scenario(text.replace("-0.1", "0.2"), "tiny.toml").cascade.layers)[-1]
    assert getattr(layer, "output_weight", None) == 0.2


def test_scenario_with_an_unknown_field_gives_the_line() -> None:
    text = SCENARIO.replace("t_final = 1.0", "t_final = 1.0\nt_finale = 2.0")
    line = _line(text, "t_finale")
    with pytest.raises(
        ScenarioError,
        match=rf"tiny.toml:{line}: field 'simulation.t_finale': unknown field; known: \[",
    ):
        parse_scenario(text, "tiny.toml")


def test_scenario_with_a_state_of_the_wrong_size_gives_the_line() -> None:
    text = SCENARIO.replace("state = [0.0, -3.0, 1.1526, 1.0]", "state = [0.0, -3.0, 1.1526]")
    line = _line(text, "state =")
    with pytest.raises(
        ScenarioError,
        match=rf"tiny.toml:{line}: field 'initial.state': needs 4 entries "
        r"\('px', 'py', 'th', 's'\), got 3",
    ):
        parse_scenario(text, "tiny.toml")


def test_scenario_with_an_unknown_system_gives_the_line_and_the_known_names() -> None:
    text = SCENARIO.replace('name = "wmr"', 'name = "segway"')
    line = _line(text, '"segway"')
    with pytest.raises(
        ScenarioError,
        match=rf"tiny.toml:{line}: field 'system.name': unknown flatctl.systems plug-in 'segway'; "
        r"known: double_integrator, planar_quadrotor, wmr",
    ):
        parse_scenario(text, "tiny.toml")


def test_scenario_with_an_unknown_constraint_gives_the_line() -> None:
    text = SCENARIO.replace('type = "box"', 'type = "donut"')
    line = _line(text, '"donut"')
    with pytest.raises(
        ScenarioError,
        match=rf"tiny.toml:{line}: field 'input_layer.constraints.type': donut: unknown",
    ):
        parse_scenario(text, "tiny.toml")


def test_scenario_with_a_negative_gain_gives_the_line() -> None:
    text = SCENARIO.replace("gain = 40.0", "gain = -40.0")
    line = _line(text, "gain =")
    with pytest.raises(
        ScenarioError, match=rf"tiny.toml:{line}: field 'input_layer.gain': must be > 0"
    ):
        parse_scenario(text, "tiny.toml")


def test_scenario_with_unstable_poles_names_the_poles() -> None:
    text = SCENARIO.replace("poles = [-4.0, -4.0]", "poles = [4.0, -4.0]")
    line = _line(text, "poles =")
    with pytest.raises(
        ScenarioError,
        match=rf"tiny.toml:{line}: field 'output_layer.poles': the target system is not Hurwitz",
    ):
        parse_scenario(text, "tiny.toml")


def test_missing_scenario_file(tmp_path: Any) -> None:
    with pytest.raises(ConfigurationError, match=r"no scenario file at .*nowhere.toml"):
        fc.load_scenario(tmp_path / "nowhere.toml")


# ============================================================================ non-convexity


def test_non_convex_output_constraint() -> None:
    with pytest.raises(
        NonConvexConstraintError,
        match=r"KeepOut is not convex in its signal: the Hessian has eigenvalue -2 at signal = \[",
    ):
        wmr_cascade(output=[KeepOut()])


def test_non_convex_input_constraint() -> None:
    with pytest.raises(
        NonConvexConstraintError, match=r"KeepOut is not convex .* eigenvalue -2 .* t = "
    ):
        wmr_cascade(inputs=[KeepOut()])


def test_state_dependent_constraint_refused_by_the_output_layer() -> None:
    with pytest.raises(
        ConfigurationError,
        match=r"depends on the plant state; output constraints act on y and t only",
    ):
        fc.OutputTVO(fc.Tracking(paper_reference()), [SpeedLimit(s_max=1.2)])


# ============================================================================ integrator faults


def test_cvodes_too_much_work_reports_time_state_cause_and_partial() -> None:
    wall = HalfSpace([1.0, 2.0], lambda t: 0.2 * t - 0.1)
    cascade = wmr_cascade(output=[wall], inputs=[Box([-3.0, -2.0], [3.0, 2.0])])
    with pytest.raises(
        IntegrationError,
        match=r"cvodes failed (?:near|at) t = 0\.0000 s \(CV_TOO_MUCH_WORK\): "
        r"too many internal steps: the "
        r"closed loop is very stiff here; .*Plant state[a-z ]*: "
        r"px = 0, py = -3, th = 1.1526, s = 1\. "
        r"Partial result attached",
    ) as info:
        fc.simulate(cascade, WMR_X0, 2.0, max_num_steps=5)
    err = info.value
    assert err.time == pytest.approx(0.0)
    assert isinstance(err.state, np.ndarray) and err.state.size == cascade.closed_loop.n_states
    np.testing.assert_allclose(err.state[:4], WMR_X0)
    assert isinstance(err.partial, fc.Result)
    assert err.partial.times[0] == 0.0 and err.partial.times[-1] <= err.time + 1e-12
    np.testing.assert_allclose(err.partial.states[0], WMR_X0)


def test_cvodes_too_much_work_later_in_the_run_keeps_the_samples_before() -> None:
    wall = HalfSpace([1.0, 2.0], lambda t: 0.2 * t - 0.1)
    cascade = wmr_cascade(output=[wall], inputs=[Box([-3.0, -2.0], [3.0, 2.0])])
    # 100 steps per 1 ms sample suffice until the robot meets the wall (t ~ 4.2 s) at this
    # tolerance (60 do not: the run then stops at t = 2.4 s).
    with pytest.raises(
        IntegrationError, match=r"cvodes failed (?:near|at) t = 4\.\d{4} s \(CV_TOO_MUCH_WORK\)"
    ) as info:
        fc.simulate(cascade, WMR_X0, 5.0, rtol=1e-12, atol=1e-14, max_num_steps=100)
    err = info.value
    assert 4.0 < err.time < 5.0
    assert err.partial.times[-1] == pytest.approx(err.time)
    assert err.partial.times.size == round(err.time / 1e-3) + 1
    assert np.all(err.partial.output_constraints < 0) and np.all(err.partial.input_constraints < 0)
    np.testing.assert_allclose(
        err.state, np.r_[err.partial.states[-1], err.partial.controller_states[-1]]
    )


def test_cvodes_failure_pressed_against_a_wall_names_the_constraint() -> None:
    # A WMR tuning with a very sharp end barrier (c towards 2181) from a start moved by 5 cm: at
    # the speed limit the law loses its hold on the moving wall, the plant is pressed against it
    # (f ~ -1e-9) and CVODES runs out of steps at t = 4.99 s. The message names that constraint.
    # (The input layer's output_weight, which the bundled scenario uses, prevents it: removed.)
    text = re.sub(
        r"^output_weight = .*\n",
        "output_weight = 0.0\n",  # the plain layer (an absent key means "auto")
        hand_scenario("wmr_paper").read_text(),  # its input layer (c_u = 20 e^(0.5 t), gain 60)
        flags=re.M,
    )
    text = re.sub(
        r"\[output_layer\]\n(?:[a-z]+ = .*\n)+",
        "[output_layer]\n"
        'c = "1 / (exp(-3.105 * t) / 3.218 + 1 / 15.09) + '
        '1 / (exp(-20.76 * (t - 4.4023)) / 12.35 + 1 / 2181)"\n'
        "reach = 0.2318\ncoefficients = [64.12, 11.23]\n",
        text.replace("jit = true", "jit = false"),
        count=1,
    )
    scenario = parse_scenario(text)
    with pytest.raises(
        IntegrationError,
        match=r"\(CV_TOO_MUCH_WORK\): the last good sample \(t = 4\.9\d{3} s\) is pressed "
        r"against output constraint HalfSpace of output_tvo \(value -[\d.]+e-0[6-9]\)",
    ) as info:
        fc.simulate(scenario.cascade, [0.0274, -3.046, 1.1526, 1.0], 5.0, **scenario.simulation)
    assert -1e-6 < info.value.partial.output_constraints[-1, 0] < 0


def test_rk4_blow_up_reports_non_finite_state() -> None:
    """An input layer far too fast for the step (b dt = 10): RK4 amplifies it ~300x per step."""
    ref = fc.SplineReference([0.0, 1.0, 2.0, 3.0, 4.0], [[0.0], [1.0], [0.0], [1.0], [0.0]])
    cascade = fc.Cascade(
        DoubleIntegrator(1),
        [fc.OutputTVO(fc.Tracking(ref), poles=[-3.0, -3.0]), fc.InputTVO([], gain=1000.0)],
    )
    with pytest.raises(
        IntegrationError,
        match=r"rk4 failed (?:near|at) t = \d\.\d{4} s: the state became NaN or Inf\. "
        r"Plant state[a-z ]*: .*\. "
        r"Partial result attached",
    ) as info:
        fc.simulate(cascade, [0.0, 0.0], 3.0, method="rk4", dt=0.01)
    err = info.value
    assert 0.0 < err.time < 3.0
    assert np.all(np.isfinite(err.partial.states))
    assert err.partial.times[-1] < err.time


def test_rk4_blow_up_reports_the_last_good_sample() -> None:
    ref = fc.SplineReference([0.0, 1.0, 2.0, 3.0, 4.0], [[0.0], [1.0], [0.0], [1.0], [0.0]])
    cascade = fc.Cascade(
        DoubleIntegrator(1),
        [fc.OutputTVO(fc.Tracking(ref), poles=[-3.0, -3.0]), fc.InputTVO([], gain=1000.0)],
    )
    with pytest.raises(IntegrationError) as info:
        fc.simulate(cascade, [0.0, 0.0], 3.0, method="rk4", dt=0.01)
    err = info.value
    assert np.all(np.isfinite(err.state))
    np.testing.assert_allclose(err.state[:2], err.partial.states[-1])
    assert "inf" not in str(err) and "nan" not in str(err)
