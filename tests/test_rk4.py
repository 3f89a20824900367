"""RK4 that halves a step rather than cross a strict guard (:mod:`flatctl.engine.rk4`): the same
numbers
as plain fixed steps wherever no step would cross, strict feasibility kept at steps where plain
RK4 crosses, a blow-up still reported, and the option validated."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import flatctl as fc
from flatctl.constraints import Box, HalfSpace
from flatctl.errors import ConfigurationError, ConstraintViolation, IntegrationError
from flatctl.systems import DoubleIntegrator

REFERENCE = fc.SplineReference([0.0, 1.0, 2.0, 3.0], [[0.0], [0.8], [0.1], [0.6]])


def _cascade(limit: float, wall: float) -> fc.Cascade:
    """1-D double integrator: a wall ``y <= wall`` and an acceleration box ``|a| <= limit``."""
    return fc.Cascade(
        DoubleIntegrator(1),
        [
            fc.OutputTVO(
                fc.Tracking(REFERENCE),
                [HalfSpace(normal=[1.0], offset=-wall)],
                barrier=fc.LogBarrier(4.0, 0.5),
                poles=[-4.0, -4.0],
            ),
            fc.InputTVO(
                [Box(lower=[-limit], upper=[limit])], barrier=fc.LogBarrier(20.0, 0.5), gain=60.0
            ),
        ],
    )


@settings(max_examples=8, deadline=None)
@given(dt=st.sampled_from([2e-3, 5e-3, 1e-2]), shift=st.floats(-0.05, 0.05))
def test_far_from_every_boundary_the_refined_step_is_the_plain_step(
    dt: float, shift: float
) -> None:
    # a wall 10 m away and limits 100 times what the reference needs: no step comes near a guard
    cascade = _cascade(limit=200.0, wall=10.0)
    x0 = [shift, 0.0]
    refined = fc.simulate(cascade, x0, 3.0, method="rk4", dt=dt)
    plain = fc.simulate(cascade, x0, 3.0, method="rk4", dt=dt, rk4_refine=0)
    np.testing.assert_array_equal(refined.states, plain.states)
    np.testing.assert_array_equal(refined.controller_states, plain.controller_states)


@pytest.mark.parametrize(("limit", "wall"), [(0.6, 0.5), (0.5, 0.5), (0.4, 0.7)])
def test_where_plain_steps_cross_the_refined_ones_stay_inside(limit: float, wall: float) -> None:
    # tight acceleration limits: the applied input rides its bound at a thin slack, and 20 ms
    # plain steps land across it; the refined run keeps every constraint, as CVODES does
    cascade = _cascade(limit=limit, wall=wall)
    with pytest.raises((ConstraintViolation, IntegrationError)):
        fc.simulate(cascade, [0.0, 0.0], 3.0, method="rk4", dt=0.02, rk4_refine=0)
    refined = fc.simulate(cascade, [0.0, 0.0], 3.0, method="rk4", dt=0.02)
    assert refined.max_violation() < 0
    adaptive = fc.simulate(cascade, [0.0, 0.0], 3.0, rtol=1e-8, atol=1e-10)
    assert refined.rmse() == pytest.approx(adaptive.rmse(), rel=0.02)
    np.testing.assert_allclose(refined.u, adaptive.u[::20], atol=0.05)  # on the same 20 ms grid


@pytest.mark.parametrize("bad", [-1, 31, 2.5, "10"])
def test_rk4_refine_is_validated(bad: object) -> None:
    with pytest.raises(ConfigurationError, match="rk4_refine"):
        fc.simulate(_cascade(2.0, 1.0), [0.0, 0.0], 1.0, method="rk4", rk4_refine=bad)
