"""The compiled Dormand-Prince 5(4) driver (``method="dopri5"``, flatctl/engine/dopri5.py).

It must agree with a tight CVODES reference within its tolerance on every bundled scenario
(short runs) and converge as the tolerance tightens, keep the run's checks, never return an
output sample outside a strict set (its dense output between step ends is guarded), and report
a blow-up or an exhausted step budget as an IntegrationError naming the time, with the partial
result. Its speed is measured by ``python -m flatctl.studies.integrators`` and ``flatctl
bench``, never asserted.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import flatctl as fc
from flatctl.constraints import Box, HalfSpace
from flatctl.engine.compiled import find_compiler
from flatctl.engine.dopri5 import Dopri5
from flatctl.engine.integrator import IntegratorOptions, MethodFallbackWarning
from flatctl.engine.loop_functions import loop_functions
from flatctl.errors import ConfigurationError, ConstraintViolation, IntegrationError
from flatctl.layers import BuildContext, Layer
from flatctl.layers.base import Guard
from flatctl.scenario.builder import bundled_scenario, load_scenario, parse_scenario
from flatctl.studies.integrators import REFERENCE
from flatctl.systems import DoubleIntegrator

pytestmark = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
SCENARIOS = ["wmr_paper", "double_integrator", "planar_quadrotor"]
T_FINAL = 1.0


@pytest.fixture(scope="module", params=SCENARIOS)
def runs(request: Any) -> dict[str, Any]:
    """A scenario's short run by dopri5 at its tolerance and 100x tighter, and the reference
    (the loop library compiled once per scenario, cached on disk)."""
    scenario = load_scenario(bundled_scenario(request.param))
    sim = {k: v for k, v in scenario.simulation.items() if k not in ("jit", "method", "multistep")}

    def run(**options: Any) -> fc.Result:
        merged = {**sim, **options}
        return fc.simulate(scenario.cascade, scenario.x0, T_FINAL, jit=True, check=False, **merged)

    rtol, atol = sim["rtol"], sim["atol"]
    return {
        "name": request.param,
        "rtol": rtol,
        "dopri5": run(method="dopri5"),
        "tight": run(method="dopri5", rtol=rtol / 100, atol=atol / 100),
        "reference": run(**REFERENCE),
    }


def _deviation(result: fc.Result, reference: fc.Result) -> float:
    """Largest deviation of the plant states, relative to the trajectory's size."""
    scale = 1.0 + np.max(np.abs(reference.states), axis=0)
    return float(np.max(np.abs(result.states - reference.states) / scale))


def test_dopri5_matches_a_tight_cvodes_run_within_its_tolerance(runs: dict[str, Any]) -> None:
    result, reference = runs["dopri5"], runs["reference"]
    assert result.meta["method"] == "dopri5"
    np.testing.assert_allclose(result.times, reference.times)
    # A tolerance-controlled method's global error over a 1 s run: within 100 x rtol.
    assert _deviation(result, reference) < 100 * runs["rtol"]
    counts = result.meta["integrator"]
    assert counts["steps"] > 0 and counts["jacobians"] == 0
    assert counts["rhs"] >= 6 * counts["steps"]  # six new stages per accepted step (FSAL)


def test_dopri5_converges_as_the_tolerance_tightens(runs: dict[str, Any]) -> None:
    loose = _deviation(runs["dopri5"], runs["reference"])
    tight = _deviation(runs["tight"], runs["reference"])
    assert tight < loose / 10 or tight < 1e-9  # 100x the tolerance: at least 10x the accuracy
    assert runs["tight"].meta["integrator"]["steps"] > runs["dopri5"].meta["integrator"]["steps"]


def test_dopri5_keeps_the_runs_checks(runs: dict[str, Any]) -> None:
    result = runs["dopri5"]
    assert np.all(np.isfinite(result.states)) and np.all(np.isfinite(result.u))
    assert result.max_violation() < 0  # every strict constraint kept at every sample


class Runaway(Layer):
    """``u = 10 x^2``: the double integrator escapes in finite time (about 0.7 s from 1 m)."""

    input_ports = ("x",)
    output_ports = ("u",)

    def declare(self, ctx: BuildContext) -> None:
        pass

    def outputs(self, ctx: BuildContext, inputs: dict[str, Any]) -> dict[str, Any]:
        return {"u": 10.0 * inputs["x"][0] ** 2}

    def state_rate(self, ctx: BuildContext, inputs: dict[str, Any]) -> None:
        pass


@pytest.fixture(scope="module")
def runaway() -> fc.Cascade:
    return fc.Cascade(DoubleIntegrator(1), [Runaway("runaway")])


def test_a_blow_up_is_an_integration_error_naming_the_time(runaway: fc.Cascade) -> None:
    with pytest.raises(IntegrationError, match=r"dopri5 failed (?:near|at) t = 0\.\d{4} s") as info:
        fc.simulate(runaway, [1.0, 0.0], 2.0, method="dopri5", jit=True)
    err = info.value
    assert 0.0 < err.time < 2.0
    assert "step size underflow" in str(err)
    assert isinstance(err.partial, fc.Result) and np.all(np.isfinite(err.partial.states))
    assert err.partial.times[-1] <= err.time + 1e-12
    assert err.partial.times.size > 1  # the samples before the blow-up are kept


def test_an_exhausted_step_budget_is_an_integration_error(runaway: fc.Cascade) -> None:
    with pytest.raises(IntegrationError, match=r"too many steps") as info:
        fc.simulate(runaway, [1.0, 0.0], 0.5, method="dopri5", jit=True, max_num_steps=1, dt=0.1)
    assert info.value.time >= 0.0


def test_dopri5_needs_the_compiled_path(runaway: fc.Cascade) -> None:
    with pytest.raises(ConfigurationError, match=r"dopri5.*compiled path"):
        fc.simulate(runaway, [0.1, 0.0], 0.1, method="dopri5", jit=False)


def test_the_default_is_dopri5_compiled_and_cvodes_on_the_virtual_machine() -> None:
    cascade = fc.Cascade(DoubleIntegrator(1), [Grazing("grazing")])
    x0 = _grazing_start(0.0, 1e-3)
    compiled = fc.simulate(cascade, x0, 0.5, jit=True, check=False)
    machine = fc.simulate(cascade, x0, 0.5, jit=False, check=False)
    assert compiled.meta["method"] == "dopri5" and machine.meta["method"] == "cvodes"
    np.testing.assert_allclose(compiled.states, machine.states, atol=1e-6)
    ctrl = cascade.controller(x0, jit=True)
    assert ctrl.method == "dopri5"
    assert cascade.controller(x0, jit=False).method == "cvodes"


def test_the_scenario_key_selects_dopri5() -> None:
    text = bundled_scenario("double_integrator").read_text()
    scenario = parse_scenario(text.replace("[simulation]", '[simulation]\nmethod = "dopri5"'))
    assert scenario.simulation["method"] == "dopri5"


@pytest.mark.parametrize("name", ["double_integrator", "wmr_paper"])
def test_the_dopri5_controller_predicts_as_a_tight_cvodes_one(name: str) -> None:
    scenario = load_scenario(bundled_scenario(name))
    sim = {k: v for k, v in scenario.simulation.items() if k not in ("jit", "method")}
    run = fc.simulate(scenario.cascade, scenario.x0, 0.2, jit=True, check=False, **sim)
    tol = {"rtol": sim["rtol"], "atol": sim["atol"]}
    fast = scenario.cascade.controller(scenario.x0, jit=True, method="dopri5", **tol)
    reference = scenario.cascade.controller(scenario.x0, jit=True, rtol=1e-11, atol=1e-13)
    worst, size = 0.0, 0.0
    for k in range(1, 20):
        t = 0.01 * k
        measured = run.states[round(t / run.meta["dt"])]
        u_fast, u_ref = fast.input(t - 0.005), reference.input(t - 0.005)
        worst, size = max(worst, np.max(np.abs(u_fast - u_ref))), max(size, np.max(np.abs(u_ref)))
        fast.update(measured, t)
        reference.update(measured, t)
    assert worst < 100 * sim["rtol"] * (1.0 + size)
    np.testing.assert_allclose(fast.state, reference.state, rtol=1e-4, atol=1e-6)


def test_the_dopri5_controller_needs_the_compiled_path(runaway: fc.Cascade) -> None:
    with pytest.raises(ConfigurationError, match=r"dopri5.*compiled path"):
        runaway.controller([0.1, 0.0], jit=False, method="dopri5")


# ----------------------------------------------------------- the guarded dense output
W = 8.0  # rad/s: the forcing's frequency
BOUND = 1.0 / W**2  # m: the peak of x = -sin(W t) / W^2, which u = sin(W t) drives


class Grazing(Layer):
    """``u = sin(W t)`` with the strict guard ``x < 1 / W^2``: from ``x0 = (-sin(W t0) / W^2 -
    delta, -cos(W t0) / W)`` the exact trajectory grazes the bound at every peak with the margin
    ``delta``. The peaks fall anywhere inside a step, between the stage points, where only the
    dense output sees them."""

    input_ports = ("x",)
    output_ports = ("u",)

    def declare(self, ctx: BuildContext) -> None:
        pass

    def outputs(self, ctx: BuildContext, inputs: dict[str, Any]) -> dict[str, Any]:
        ctx.guards.append(Guard(self.name, ("x < bound",), inputs["x"][0] - BOUND, "output"))
        return {"u": ca.sin(W * ctx.t)}

    def state_rate(self, ctx: BuildContext, inputs: dict[str, Any]) -> None:
        pass


@pytest.fixture(scope="module")
def grazing() -> fc.Cascade:
    return fc.Cascade(DoubleIntegrator(1), [Grazing("grazing")])


def _grazing_start(t0: float, delta: float) -> np.ndarray:
    return np.array([-np.sin(W * t0) / W**2 - delta, -np.cos(W * t0) / W])


def _inside_or_named_error(cascade: fc.Cascade, x0: np.ndarray, t0: float, **options: Any) -> str:
    """Run dopri5 without the run's checks (they would turn a returned infeasible sample into
    an error); assert that every sample it returns, completed or partial, is strictly inside."""
    try:
        result = fc.simulate(
            cascade, x0, t0 + 3.0, t0=t0, method="dopri5", jit=True, check=False, **options
        )
        outcome = "ok"
    except (IntegrationError, ConstraintViolation) as exc:
        assert f"{exc.time:.4f}" in str(exc) or "t = " in str(exc)  # names the time
        result, outcome = exc.partial, type(exc).__name__
    assert np.all(result.states[:, 0] < BOUND), np.max(result.states[:, 0]) - BOUND
    return outcome


def test_the_unguarded_dense_output_leaves_the_set_and_the_guarded_one_does_not(
    grazing: fc.Cascade,
) -> None:
    # At rtol 1e-3 the steps are about 0.2 s: the interpolant between step ends overshoots
    # the bound (margin 1e-6) by about 4e-6 while every stage stays inside. The guarded
    # driver rejects such a step; in one call its solution's own error then exceeds the
    # margin, so no shorter step stays inside either (a step size underflow). simulate
    # reruns in chunks after a failure, each restarted from its last good sample: there it
    # completes, every sample inside (or it would end in a named error, never outside).
    x0, rtol = _grazing_start(0.0, 1e-6), 1e-3
    loop = grazing.closed_loop
    library = loop_functions(loop, True, shared=False).library
    options = IntegratorOptions(rtol, rtol / 100)
    unguarded = Dopri5(library, loop.n_states, 3000, 1e-3, options, guard_dense=False)
    (states,) = unguarded(x0, np.array([0.0, 1.0]))
    assert np.max(states[:, 0]) > BOUND  # the case this test is about: it does cross
    guarded = Dopri5(library, loop.n_states, 3000, 1e-3, options)
    with pytest.raises(RuntimeError, match="step size underflow"):
        guarded(x0, np.array([0.0, 1.0]))
    assert guarded.stats()["ndense_rejected"] >= 1  # rejected for a sample, not a stage
    _inside_or_named_error(grazing, x0, 0.0, rtol=rtol, atol=rtol / 100)


@settings(suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    log_rtol=st.floats(-6.0, -2.0),
    log_delta=st.floats(-10.0, -3.0),
    t0=st.floats(0.0, 1.0),
)
def test_dopri5_never_returns_a_sample_outside_a_strict_set(
    grazing: fc.Cascade, log_rtol: float, log_delta: float, t0: float
) -> None:
    rtol = 10.0**log_rtol
    x0 = _grazing_start(t0, 10.0**log_delta)
    _inside_or_named_error(grazing, x0, t0, rtol=rtol, atol=rtol / 100)


# ----------------------------------------------------------- the shared library and the controller
def _walled(wall: float, box: float = 20.0) -> fc.Cascade:
    """The double integrator tracking 3 m behind the wall ``y <= wall``."""
    return fc.Cascade(
        DoubleIntegrator(1),
        [
            fc.OutputTVO(
                fc.Tracking(np.array([3.0])),
                [HalfSpace(normal=[1.0], offset=-wall)],
                barrier=fc.LogBarrier(5.0, 0.5),
                poles=[-4, -4],
            ),
            fc.InputTVO(
                [Box([-box], [box])], barrier=fc.LogBarrier(20.0, 0.5), gain=30.0, output_weight=0
            ),
        ],
    )


def test_loops_differing_only_in_numbers_share_the_driver(tmp_path: Any, monkeypatch: Any) -> None:
    # The shared library's driver calls the lifted field with each loop's own numbers: the same
    # trajectory as the loop's own library, and a moved wall compiles nothing.
    monkeypatch.setenv("FLATCTL_CACHE_DIR", str(tmp_path))
    options = IntegratorOptions(1e-8, 1e-10)
    libraries = []
    for wall in (1.3, 1.7):
        loop = _walled(wall).closed_loop
        shared = loop_functions(loop, True)
        own = loop_functions(loop, True, shared=False)
        assert shared.shared and not own.shared
        libraries.append(shared.library)
        X0 = np.r_[0.0, 0.0, np.zeros(loop.n_states - 2) + 0.1]
        p = np.array([0.0, 1.0])
        runs = [
            Dopri5(f.library, loop.n_states, 500, 1e-3, options, constants=f.constants)(X0, p)[0]
            for f in (shared, own)
        ]
        np.testing.assert_allclose(runs[0], runs[1], rtol=1e-12, atol=1e-12)
        assert np.max(runs[0][:, 0]) < wall  # the wall is this loop's
    assert libraries[0].path == libraries[1].path and not libraries[1].compiled


def test_the_dopri5_controller_names_a_measurement_past_the_wall() -> None:
    ctrl = _walled(1.0).controller([0.0, 0.0], jit=True, method="dopri5")
    ctrl.update([0.5, 0.0], 0.05)
    with pytest.raises(ConstraintViolation, match=r"t = 0.1000 s: output constraint") as err:
        ctrl.update([1.2, 0.0], 0.1)  # y = 1.2 > 1: outside the wall
    assert err.value.value == pytest.approx(0.2)
    assert ctrl.time == pytest.approx(0.05)  # the state is left as it was


def test_the_dopri5_controller_names_the_crossing_of_a_law_that_cannot_stop() -> None:
    # 0.5 m before the wall at 3 m/s with |a| <= 1: no guarded step stays inside; the
    # controller names the crossed constraint, not a bare integrator failure.
    ctrl = _walled(1.0, box=1.0).controller([0.5, 3.0], jit=True, method="dopri5")
    with pytest.raises(ConstraintViolation, match=r"output constraint HalfSpace") as err:
        for k in range(1, 21):
            ctrl.input(0.1 * k)
    assert err.value.value > 0


def test_a_default_run_that_fails_under_dopri5_is_rerun_with_cvodes(monkeypatch: Any) -> None:
    # Where dopri5's solution reaches a grazed boundary that CVODES' keeps (a quadrotor draw,
    # docs/speed.md), the default method returns the CVODES run with a warning; dopri5 asked
    # for by name raises its own error. The driver's failure is simulated here.
    cascade = _walled(1.0)

    def underflow(self: Dopri5, X0: Any, p: Any, out: Any = None) -> Any:
        raise RuntimeError(f"dopri5: at t = {float(p[0]) + 0.05:.9g} s, step size underflow")

    monkeypatch.setattr(Dopri5, "__call__", underflow)
    with pytest.warns(MethodFallbackWarning, match=r"dopri5 .* failed at t = 0\.0500 s"):
        result = fc.simulate(cascade, [0.0, 0.0], 0.2, jit=True)
    assert result.meta["method"] == "cvodes" and "step size underflow" in result.meta["fallback"]
    assert result.times[-1] == pytest.approx(0.2) and result.max_violation() < 0
    with pytest.raises(IntegrationError, match="step size underflow"):
        fc.simulate(cascade, [0.0, 0.0], 0.2, jit=True, method="dopri5")


def test_the_default_controller_predicts_an_interval_dopri5_fails_on_by_cvodes(
    monkeypatch: Any,
) -> None:
    cascade = _walled(1.0)
    reference = cascade.controller([0.0, 0.0], jit=True, method="cvodes")

    def underflow(self: Dopri5, *args: Any) -> Any:
        raise RuntimeError("dopri5: at t = 0.01 s, step size underflow")

    monkeypatch.setattr(Dopri5, "update", underflow)
    ctrl = cascade.controller([0.0, 0.0], jit=True)
    assert ctrl.method == "dopri5"
    with pytest.warns(MethodFallbackWarning, match="predicted by CVODES"):
        ctrl.update([0.01, 0.1], 0.05)
    reference.update([0.01, 0.1], 0.05)
    np.testing.assert_allclose(ctrl.state, reference.state, rtol=1e-12, atol=1e-12)
    named = cascade.controller([0.0, 0.0], jit=True, method="dopri5")
    with pytest.raises(IntegrationError, match="step size underflow"):
        named.update([0.01, 0.1], 0.05)
