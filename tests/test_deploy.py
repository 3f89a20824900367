"""The sampled-data controller (:class:`flatctl.deploy.controller.SampledController`).

Fed the exact plant state at every sample, it must reproduce the simulated closed loop (its
continuous-time input between samples is the same law integrated from the same state); it must
refuse to go back in time, raise on a violated constraint, and check time-varying parameters and
barrier schedules ahead of the time it reaches.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import flatctl as fc
from flatctl.constraints import Box, HalfSpace
from flatctl.errors import ConfigurationError, ConstraintViolation
from flatctl.systems import DoubleIntegrator

TOL = {"rtol": 1e-10, "atol": 1e-12}
ATOL, RTOL = 1e-4, 1e-5  # on the input (limit 20): near the limit the barrier law is stiff


def _cascade(barrier: fc.LogBarrier | None = None, wall: float = 1.0) -> fc.Cascade:
    limit = HalfSpace(normal=[1.0], offset=-wall)  # y <= wall
    return fc.Cascade(
        DoubleIntegrator(1),
        [
            fc.OutputTVO(
                fc.Tracking(np.array([3.0])),
                [limit],
                barrier=barrier or fc.LogBarrier(5.0, 0.5),
                poles=[-4, -4],
            ),
            fc.InputTVO(  # the plain layer: the controller is checked against simulate to 1e-5
                [Box([-20.0], [20.0])], barrier=fc.LogBarrier(20.0, 0.5), gain=30.0, output_weight=0
            ),
        ],
    )


@settings(deadline=None, max_examples=8)
@given(
    p0=st.floats(-1.0, 0.5),
    v0=st.floats(-0.5, 0.5),
    period=st.sampled_from([0.01, 0.05, 0.1]),
)
def test_exact_measurements_reproduce_the_simulated_closed_loop(
    p0: float, v0: float, period: float
) -> None:
    cascade = _cascade()
    x0 = np.array([p0, v0])
    run = fc.simulate(cascade, x0, 2.0, **TOL)
    ctrl = cascade.controller(x0, t0=0.0, **TOL)
    for k in range(1, round(2.0 / period) + 1):
        t = k * period
        i = round(t / 1e-3)
        mid = t - period / 2  # between samples: the continuous-time input
        np.testing.assert_allclose(ctrl.input(mid), run.u[round(mid / 1e-3)], rtol=RTOL, atol=ATOL)
        ctrl.update(run.states[i], t)
        assert ctrl.time == t
        np.testing.assert_allclose(ctrl.state, run.controller_states[i], rtol=RTOL, atol=ATOL)


def test_a_time_before_the_last_update_is_refused() -> None:
    ctrl = _cascade().controller([0.0, 0.0])
    ctrl.update([0.01, 0.1], 0.1)
    with pytest.raises(ConfigurationError, match=r"time 0.05 s is before the last update"):
        ctrl.input(0.05)


def test_a_measured_state_past_a_constraint_raises_with_its_value() -> None:
    ctrl = _cascade(wall=1.0).controller([0.0, 0.0])
    with pytest.raises(ConstraintViolation, match=r"t = 0.1000 s: output constraint") as err:
        ctrl.update([1.2, 0.0], 0.1)  # y = 1.2 > 1: outside the wall
    assert err.value.time == pytest.approx(0.1)
    assert err.value.value == pytest.approx(0.2)


def test_a_law_that_cannot_stop_before_the_wall_raises_at_the_crossing() -> None:
    # From 0.5 m before the wall at 3 m/s with |a| <= 1 the robot needs 4.5 m to stop. The guarded
    # prediction cannot step past the wall; the controller names the crossed constraint (not a
    # bare integrator failure).
    cascade = fc.Cascade(
        DoubleIntegrator(1),
        [
            fc.OutputTVO(
                fc.Tracking(np.array([3.0])),
                [HalfSpace(normal=[1.0], offset=-1.0)],
                barrier=fc.LogBarrier(5.0, 0.5),
                poles=[-4, -4],
            ),
            # the plain layer: with the default output weight the box is named instead (the
            # weight grows without bound as the wall nears, and the input barrier gives way)
            fc.InputTVO(
                [Box([-1.0], [1.0])], barrier=fc.LogBarrier(20.0, 0.5), gain=30.0, output_weight=0
            ),
        ],
    )
    ctrl = cascade.controller([0.5, 3.0])
    with pytest.raises(
        ConstraintViolation, match=r"t = 0.2000 s: output constraint HalfSpace"
    ) as err:
        for k in range(1, 21):
            ctrl.input(0.1 * k)
    assert err.value.time == pytest.approx(0.2) and err.value.value > 0


def test_a_schedule_that_turns_negative_is_refused_one_window_ahead() -> None:
    barrier = fc.ScheduledLogBarrier(lambda t: 20.0 - 10.0 * t, label="20 - 10 t")
    ctrl = _cascade(barrier).controller([0.0, 0.0], window=0.5)  # checked on [0, 0.5]
    ctrl.update([0.0, 0.0], 0.4)
    with pytest.raises(
        ConfigurationError, match=r"c\(t\) must stay positive and finite, got .* at t = 2"
    ):
        for k in range(5, 21):  # windows [0.5, 1], [1, 1.5], [1.5, 2], [2, 2.5]: fails there
            ctrl.update([0.0, 0.0], 0.1 * k)
    assert ctrl.time > 1.0  # the updates before the bad window went through


def test_a_window_must_be_positive() -> None:
    with pytest.raises(ConfigurationError, match="window must be positive"):
        _cascade().controller([0.0, 0.0], window=0.0)
