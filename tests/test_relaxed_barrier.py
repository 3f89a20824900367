"""The relaxed log barrier (docs/theory.md §4): smoothness at ``delta``, the ``C^(k+2)``
requirement, and the trade it makes: plain fixed-step RK4 (``rk4_refine=0``) survives a step at
which the exact barrier loses feasibility, at the price of a slight, honestly reported violation.

The demonstration is the paper's WMR experiment (WMR.md, the bundled scenario without the speed
limit): wall ``(1, 2) . p + 0.2 t - 0.1 <= 0``, box limits ``|a| <= 3``, ``|w| <= 2``, 5 s. With
the exact barriers, RK4 at ``dt = 0.02 s`` loses the turn-rate bound at ``t ~ 3.86 s`` when the
robot meets the wall (the input ``w`` rides its lower bound at a slack of ~6e-4, thinner than one
step's error). With relaxed barriers (``delta_u = 0.01``) the same run completes, finite, with the
turn-rate bound exceeded by ~0.011 rad/s (about ``delta_u``) and the wall still strictly kept.
Numbers are recorded in ``docs/relaxed_barrier.md``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import flatctl as fc
from flatctl.constraints import Box, HalfSpace
from flatctl.errors import ConfigurationError, ConstraintViolation, IntegrationError
from flatctl.systems import DoubleIntegrator, PlanarQuadrotor, WheeledMobileRobot

X0 = [0.0, -3.0, 1.1526, 1.0]
T_FINAL = 5.0
DELTA_OUT, DELTA_IN = 0.05, 0.01


def paper_cascade(relaxed: bool) -> fc.Cascade:
    """The bundled WMR experiment, with exact or relaxed barriers on both layers."""
    ref = fc.SplineReference(
        [0.0, 1.25, 2.5, 3.75, 5.0],
        [[0.0, -3.0], [1.0, -2.5], [2.0, -3.0], [3.0, -2.0], [4.0, -2.0]],
    )
    wall = HalfSpace(normal=[1.0, 2.0], offset=lambda t: 0.2 * t - 0.1)
    limits = Box(lower=[-3.0, -2.0], upper=[3.0, 2.0])
    if relaxed:
        out_barrier = fc.RelaxedLogBarrier(2.0, 0.5, delta=DELTA_OUT, degree=4)
        in_barrier = fc.RelaxedLogBarrier(20.0, 0.5, delta=DELTA_IN, degree=4)
    else:
        out_barrier, in_barrier = fc.LogBarrier(2.0, 0.5), fc.LogBarrier(20.0, 0.5)
    return fc.Cascade(
        WheeledMobileRobot(),
        [
            fc.OutputTVO(fc.Tracking(ref), [wall], barrier=out_barrier, poles=[-4.0, -4.0]),
            # the plain layer: the output weight deepens the relaxed turn-rate overshoot
            fc.InputTVO([limits], barrier=in_barrier, gain=40.0, output_weight=0.0),
        ],
    )


# ----------------------------------------------------------------------------- the barrier itself


@pytest.mark.parametrize("degree", [2, 4, 6])
def test_relaxed_barrier_is_C_p_at_delta_and_exact_above(degree: int) -> None:
    """Derivatives 0..p of ``B_delta`` match ``-log`` at ``delta``; the (p+1)-th jumps there."""
    delta = 0.1
    barrier = fc.RelaxedLogBarrier(1.0, delta=delta, degree=degree)
    s = ca.SX.sym("s")
    exprs = [barrier.slack_barrier(s)]
    exact = [-ca.log(s)]
    for _ in range(degree + 1):
        exprs.append(ca.gradient(exprs[-1], s))
        exact.append(ca.gradient(exact[-1], s))
    f = ca.Function("B", [s], [ca.vertcat(*exprs)])
    g = ca.Function("L", [s], [ca.vertcat(*exact)])
    eps = 1e-9
    below = np.asarray(f(delta - eps)).ravel()
    log_below = np.asarray(g(delta - eps)).ravel()
    np.testing.assert_allclose(below[: degree + 1], log_below[: degree + 1], rtol=1e-6)
    np.testing.assert_allclose(f(delta + eps), g(delta + eps), rtol=1e-12)
    # The Taylor polynomial of degree p has a zero (p+1)-th derivative; -log's is not zero.
    assert below[degree + 1] == 0.0
    assert abs(log_below[degree + 1]) > 1.0
    # Finite and convex everywhere below delta, even far past the boundary (s < 0).
    grid = np.linspace(-2.0, delta, 401)
    values = np.asarray(ca.Function("B2", [s], [exprs[0], exprs[2]]).map(grid.size)(grid[None, :]))
    assert np.all(np.isfinite(values))
    assert np.all(values[1] > 0)


def test_relaxed_barrier_refuses_odd_or_small_degree_and_bad_delta() -> None:
    with pytest.raises(ConfigurationError, match=r"degree must be even and >= 2.*got 3"):
        fc.RelaxedLogBarrier(1.0, delta=0.1, degree=3)
    with pytest.raises(ConfigurationError, match=r"degree must be even and >= 2.*got 0"):
        fc.RelaxedLogBarrier(1.0, delta=0.1, degree=0)
    with pytest.raises(ConfigurationError, match=r"delta must be > 0, got -0.1"):
        fc.RelaxedLogBarrier(1.0, delta=-0.1)
    with pytest.raises(ConfigurationError, match=r"delta must be > 0, got nan"):
        fc.RelaxedLogBarrier(1.0, delta=float("nan"))


def test_relaxed_barrier_refuses_infinite_delta() -> None:
    with pytest.raises(ConfigurationError, match=r"delta"):
        fc.RelaxedLogBarrier(1.0, delta=float("inf"))


# ----------------------------------------------------------------------------- C^(k+2) at setup


@pytest.mark.parametrize(
    ("system", "reference", "degree", "needed"),
    [
        (DoubleIntegrator(dims=2), np.zeros(2), 2, 4),
        (WheeledMobileRobot(), np.zeros(2), 2, 4),
        (PlanarQuadrotor(), np.zeros(2), 2, 6),
        (PlanarQuadrotor(), np.zeros(2), 4, 6),
    ],
    ids=["double_integrator-p2", "wmr-p2", "quadrotor-p2", "quadrotor-p4"],
)
def test_output_layer_refuses_relaxed_barrier_below_C_k_plus_2(
    system: fc.FlatSystem, reference: np.ndarray, degree: int, needed: int
) -> None:
    layer = fc.OutputTVO(
        fc.Tracking(reference), barrier=fc.RelaxedLogBarrier(1.0, delta=0.05, degree=degree)
    )
    with pytest.raises(
        ConfigurationError,
        match=rf"RelaxedLogBarrier\(degree={degree}\) is only C\^{degree} at delta; flat order "
        rf"{system.order} needs degree >= {needed}",
    ):
        fc.Cascade(system, [layer])


@pytest.mark.parametrize(
    ("system", "degree"),
    [(DoubleIntegrator(dims=2), 4), (WheeledMobileRobot(), 4), (PlanarQuadrotor(), 6)],
    ids=["double_integrator-p4", "wmr-p4", "quadrotor-p6"],
)
def test_output_layer_accepts_relaxed_barrier_of_degree_k_plus_2(
    system: fc.FlatSystem, degree: int
) -> None:
    layer = fc.OutputTVO(
        fc.Tracking(np.zeros(2)), barrier=fc.RelaxedLogBarrier(1.0, delta=0.05, degree=degree)
    )
    fc.Cascade(system, [layer])


# ----------------------------------------------------------------------------- RK4 stability


@pytest.fixture(scope="module")
def relaxed_rk4() -> fc.Result:
    return fc.simulate(paper_cascade(relaxed=True), X0, T_FINAL, method="rk4", dt=0.02)


@pytest.mark.parametrize("dt", [0.02, 0.03, 0.05])
def test_exact_barrier_loses_feasibility_under_coarse_rk4(dt: float) -> None:
    # plain fixed steps (rk4_refine=0): what a controller with a fixed cost per step does
    with pytest.raises((ConstraintViolation, IntegrationError)) as info:
        t_final = dt * round(T_FINAL / dt)  # on the step grid (5.01 s for 30 ms)
        fc.simulate(paper_cascade(relaxed=False), X0, t_final, method="rk4", dt=dt, rk4_refine=0)
    err = info.value
    assert err.time is not None and 3.0 < err.time < T_FINAL
    assert isinstance(err.partial, fc.Result) and err.partial.times[-1] <= err.time + 1e-12
    assert np.all(np.isfinite(err.partial.states))


@pytest.mark.parametrize("dt", [0.02, 0.05])
def test_refined_rk4_keeps_the_exact_barrier_at_the_same_coarse_steps(dt: float) -> None:
    # the default RK4 halves the steps that would cross (flatctl.engine.rk4): the same run is
    # feasible
    t_final = dt * round(T_FINAL / dt)
    result = fc.simulate(paper_cascade(relaxed=False), X0, t_final, method="rk4", dt=dt)
    assert result.times[-1] == pytest.approx(t_final) and result.max_violation() < 0
    fine = fc.simulate(paper_cascade(relaxed=False), X0, t_final, method="rk4", dt=0.005)
    assert result.rmse() == pytest.approx(fine.rmse(), rel=0.05)


def test_exact_barrier_holds_with_fine_rk4() -> None:
    """The failure above is the step, not the problem: at dt = 5 ms the exact run is feasible."""
    result = fc.simulate(paper_cascade(relaxed=False), X0, T_FINAL, method="rk4", dt=0.005)
    assert result.max_violation() < 0


def test_relaxed_barrier_keeps_coarse_rk4_stable(relaxed_rk4: fc.Result) -> None:
    r = relaxed_rk4
    assert r.times[-1] == pytest.approx(T_FINAL)
    for name in (
        "states",
        "controller_states",
        "u",
        "y",
        "output_constraints",
        "input_constraints",
    ):
        assert np.all(np.isfinite(getattr(r, name))), name
    # The wall (output constraint) stays strictly feasible ...
    assert r.output_constraints.max() < -0.04
    # ... the turn-rate bound is exceeded slightly, by about delta_u, and reported honestly.
    violation = r.max_violation()
    assert 0.0 < violation < 2 * DELTA_IN
    assert violation == pytest.approx(max(r.output_constraints.max(), r.input_constraints.max()))
    worst = np.unravel_index(np.argmax(r.input_constraints), r.input_constraints.shape)
    assert r.input_labels[worst[1]] == "Box.lower[1]"
    assert r.u[worst[0], 1] == pytest.approx(-2.0 - violation)


def test_relaxed_rk4_run_agrees_with_a_fine_step(relaxed_rk4: fc.Result) -> None:
    """Stable *and* accurate: the 20 ms RK4 run tracks the 1 ms one to 0.4 mm."""
    fine = fc.simulate(paper_cascade(relaxed=True), X0, T_FINAL, method="rk4", dt=0.001)
    coarse_y = relaxed_rk4.y
    fine_y = fine.y[::20]
    assert coarse_y.shape == fine_y.shape
    assert np.max(np.linalg.norm(coarse_y - fine_y, axis=1)) < 1e-3
    assert relaxed_rk4.rmse() == pytest.approx(fine.rmse(), abs=2e-3)
    assert fine.max_violation() == pytest.approx(relaxed_rk4.max_violation(), abs=2e-3)


# ----------------------------------------------------------------------------- tolerance


def _far_request(tolerance: float | None) -> fc.Cascade:
    """The output layer asks for ~80 against a box of +-1; a weak relaxed barrier lets it pass."""
    barrier = fc.RelaxedLogBarrier(1e4, 0.0, delta=0.1, degree=4, tolerance=tolerance)
    return fc.Cascade(
        DoubleIntegrator(1),
        [
            fc.OutputTVO(fc.Tracking(np.array([5.0])), poles=[-4.0, -4.0]),
            fc.InputTVO([Box([-1.0], [1.0])], barrier=barrier, gain=20.0),
        ],
    )


def test_relaxed_barrier_raises_past_its_tolerance() -> None:
    assert fc.RelaxedLogBarrier(1.0, delta=0.1).tolerance == pytest.approx(1.0)  # 10 delta
    with pytest.raises(
        ConstraintViolation,
        match=r"relaxed input constraint Box.upper\[0\] of input_tvo = 1\.\d+ at t = 0\.\d+ s is "
        r"past the relaxed barrier's tolerance 1: not a slight violation",
    ) as caught:
        fc.simulate(_far_request(None), np.zeros(2), 2.0, rtol=1e-8, atol=1e-10)
    partial = caught.value.partial
    assert partial.input_constraints[-1, 1] >= 1.0 > partial.input_constraints[-2, 1]


def test_relaxed_barrier_with_infinite_tolerance_reports_instead() -> None:
    result = fc.simulate(_far_request(float("inf")), np.zeros(2), 2.0, rtol=1e-8, atol=1e-10)
    assert result.max_violation() > 1.0  # far outside, returned, and reported


def test_relaxed_barrier_refuses_negative_tolerance() -> None:
    with pytest.raises(ConfigurationError, match=r"tolerance must be >= 0, got -1"):
        fc.RelaxedLogBarrier(1.0, delta=0.1, tolerance=-1.0)
