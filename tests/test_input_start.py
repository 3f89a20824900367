"""The input layer's start as one compiled Function (flatctl/layers/input_initial.py).

``input_start`` (box clip, then damped Newton with its feasibility-keeping line search, as folds
of one CasADi Function) must give the ``ub(0)`` of the damped Newton iteration written out in
Python below (the algorithm it replaced), on the virtual machine and compiled, from random
requested inputs and states; a start with no input strictly inside must raise the same
:class:`~flatctl.errors.InfeasibleStartError`, naming the limit, its value and the time.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import flatctl as fc
from flatctl.constraints import Box, NormBound
from flatctl.engine.compiled import find_compiler
from flatctl.engine.loop_functions import loop_functions
from flatctl.errors import InfeasibleStartError
from flatctl.layers.input_initial import StartSolver
from flatctl.scenario.builder import bundled_scenario, load_scenario
from flatctl.systems import DoubleIntegrator

needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")


def python_start(layer: Any, system: Any, inputs: dict[str, np.ndarray], t0: float) -> np.ndarray:
    """``ub(0)`` by the damped Newton iteration in Python: the box clip (or the projection onto
    a general set), then Newton steps with Armijo backtracking that keeps every limit < 0."""
    functions = layer.initial_functions(system, "barrier_curvature" in inputs)
    x0, ur0 = np.asarray(inputs["x"], float), np.asarray(inputs["u"], float)
    curvature = np.asarray(inputs.get("barrier_curvature", np.zeros(0)), float).reshape(-1)
    ub = ur0.copy()
    for lower, upper in (c.bounds() for c in layer.constraints if c.bounds() is not None):
        lo, hi = lower.numeric(t0), upper.numeric(t0)
        pad = layer.margin * (hi - lo)
        ub = np.clip(ub, lo + pad, hi - pad)
    if not np.all(np.asarray(functions["values"](ub, ur0, t0, x0)) < 0):
        ub = layer._strictly_inside(system, functions, ub, ur0, t0, x0)
    if layer.initial == "projected":
        return ub
    newton = functions["newton"]
    L, sigma, lam, _ = (np.asarray(a, float) for a in newton(ub, ur0, t0, x0, curvature))
    for _ in range(100):
        sigma = sigma.reshape(-1)
        if np.linalg.norm(sigma) < 1e-12:
            break
        step = -np.linalg.solve(lam, sigma)
        decrease = 1e-4 * float(sigma @ step)
        s = 1.0
        while s > 1e-12:
            trial = ub + s * step
            L1, sigma1, lam1, l_max = (
                np.asarray(a, float) for a in newton(trial, ur0, t0, x0, curvature)
            )
            better = L1.item() <= L.item() + s * decrease or np.linalg.norm(sigma1) < (
                1.0 - 1e-4 * s
            ) * np.linalg.norm(sigma)
            if l_max.item() < 0 and better:
                break
            s *= 0.5
        else:
            break
        ub, L, sigma, lam = trial, L1, sigma1, lam1
    return ub


def _input_start(cascade: fc.Cascade) -> tuple[Any, StartSolver, Any, Any]:
    """The loop, the input layer's initializer, its input function and its layer."""
    loop = cascade.closed_loop
    _, inputs, _, start = loop.initializers[-1]
    assert isinstance(start, StartSolver)
    return loop, start, inputs, start.layer


def _inputs(loop: Any, inputs: Any, x0: np.ndarray, t0: float) -> dict[str, np.ndarray]:
    X0 = np.zeros(loop.n_states)
    X0[: loop.n_plant] = x0
    for _, f, where, initial in loop.initializers[:-1]:  # the layers before the input layer
        ins = {k: v.reshape(-1) for k, v in zip(f.f.name_out(), f(X0, t0), strict=True)}
        X0[where] = initial(ins, t0)
    return {k: v.reshape(-1) for k, v in zip(inputs.f.name_out(), inputs(X0, t0), strict=True)}


@pytest.fixture(scope="module")
def wmr() -> Any:
    return load_scenario(bundled_scenario("wmr_paper"))


@pytest.fixture(scope="module")
def wmr_compiled() -> Any:
    """The paper scenario's start from the compiled loop library (compiled once per module; the
    library is cached on disk)."""
    if find_compiler() is None:
        pytest.skip("no C compiler")
    scenario = load_scenario(bundled_scenario("wmr_paper"))
    loop = scenario.cascade.closed_loop
    # the loop's own library (not the shared one, whose start stays on the virtual machine)
    loop_functions(loop, True, shared=False)  # compiles the start with the loop and loads it
    return scenario


def _draw_case(scenario: Any, data: Any) -> tuple[dict[str, np.ndarray], float]:
    loop, _, inputs, _ = _input_start(scenario.cascade)
    x0 = np.asarray(scenario.x0, float).copy()
    x0[:2] += data.draw(st.lists(st.floats(-0.3, 0.3), min_size=2, max_size=2))
    x0[2] += data.draw(st.floats(-0.5, 0.5))
    x0[3] = data.draw(st.floats(0.3, 1.15))  # below the speed limit of 1.2 m/s
    t0 = data.draw(st.floats(0.0, 2.0))
    values = _inputs(loop, inputs, x0, t0)
    # The requested input anywhere, also outside the box and past the speed limit.
    values["u"] = np.asarray(data.draw(st.lists(st.floats(-6, 6), min_size=2, max_size=2)))
    return values, t0


@given(data=st.data())
def test_the_start_is_the_python_damped_newton_on_the_virtual_machine(wmr: Any, data: Any) -> None:
    _, start, _, layer = _input_start(wmr.cascade)
    values, t0 = _draw_case(wmr, data)
    expected = python_start(layer, wmr.system, values, t0)
    got = start(values, t0)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)
    lv = np.asarray(start._build()["values"](got, values["u"], t0, values["x"])).reshape(-1)
    assert np.all(lv < 0)  # strictly inside every limit


@needs_cc
@given(data=st.data())
def test_the_compiled_start_is_the_python_damped_newton(wmr_compiled: Any, data: Any) -> None:
    _, start, _, layer = _input_start(wmr_compiled.cascade)
    assert "External" in start._build()["start"].class_name()  # the compiled one
    values, t0 = _draw_case(wmr_compiled, data)
    expected = python_start(layer, wmr_compiled.system, values, t0)
    np.testing.assert_allclose(start(values, t0), expected, rtol=1e-9, atol=1e-9)


@given(
    lower=st.floats(0.6, 2.0),
    radius=st.floats(0.1, 0.5),
    t0=st.floats(0.0, 3.0),
    projected=st.booleans(),
)
def test_an_empty_input_set_raises_the_same_error(
    lower: float, radius: float, t0: float, projected: bool
) -> None:
    """A box beyond a norm ball (disjoint): no input strictly inside, at any requested input."""
    limits = [Box([lower, lower], [lower + 1.0, lower + 1.0]), NormBound(radius)]
    layer = fc.InputTVO(limits, initial="projected" if projected else "optimal")
    cascade = fc.Cascade(
        DoubleIntegrator(2),
        [fc.OutputTVO(fc.Tracking(np.array([1.0, 1.0])), poles=[-2.0, -2.0]), layer],
    )
    loop, start, inputs, _ = _input_start(cascade)
    values = _inputs(loop, inputs, np.zeros(4), t0)
    with pytest.raises(InfeasibleStartError) as expected:
        python_start(layer, cascade.system, values, t0)
    with pytest.raises(InfeasibleStartError) as got:
        start(values, t0)
    assert str(got.value) == str(expected.value)
    assert f"at t = {t0:g} s" in str(got.value)
    assert "Box.lower" in str(got.value) or "NormBound =" in str(got.value)  # the limit named


def test_an_optimal_start_that_does_not_converge_is_refused_by_its_residual(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With the iteration cut to one damped Newton step (a cap reached), the start from far
    outside a narrow box under a sharp barrier is not optimal: refused by name with its residual,
    not returned with sigma(0) != 0; the full cap converges."""
    import flatctl.layers.input_initial as initial

    system = DoubleIntegrator(1)

    def cascade() -> fc.Cascade:
        return fc.Cascade(
            system,
            [
                fc.OutputTVO(fc.Tracking(fc.ConstantReference([50.0])), poles=[-4.0, -4.0]),
                fc.InputTVO([Box([-1.0], [1.0])], barrier=fc.LogBarrier(1e3, 0.0)),
            ],
        )

    sharp = cascade()
    result = fc.simulate(sharp, [0.0, 0.0], 0.01, method="rk4", jit=False)
    assert abs(result.sigma[0, 0]) < 1e-6
    monkeypatch.setattr(initial, "NEWTON_ITERATIONS", 1)
    with pytest.raises(InfeasibleStartError) as caught:
        fc.simulate(cascade(), [0.0, 0.0], 0.01, method="rk4", jit=False)
    message = str(caught.value)
    assert "input_tvo: the optimal start ub(0) did not converge at t = 0 s" in message
    assert "|sigma| = " in message and "Newton step |Lam^-1 sigma| = " in message
    # the projected start is not an optimum: nothing to converge
    projected = cascade()
    projected.layers[1].initial = "projected"
    fc.simulate(projected, [0.0, 0.0], 0.01, method="rk4", jit=False)


@given(
    log_c=st.floats(-2.0, 7.0),
    log_ur=st.floats(-1.0, 5.0),
    direction=st.floats(-np.pi, np.pi),
    widths=st.tuples(st.floats(-3.0, 2.0), st.floats(-3.0, 2.0)),
    huber=st.booleans(),
)
def test_the_optimal_start_converges_within_the_cap(
    log_c: float, log_ur: float, direction: float, widths: tuple[float, float], huber: bool
) -> None:
    """Sharp barriers, requests up to 1e5 outside boxes 1e-3 to 1e2 wide, quadratic or
    pseudo-Huber deviation: the start converges (no refusal) to a Newton step at rounding."""
    system = DoubleIntegrator(2)
    upper = [10.0**w for w in widths]
    layer = fc.InputTVO(
        [Box([-u for u in upper], upper)],
        barrier=fc.LogBarrier(10.0**log_c, 0.0),
        **({"deviation_scale": "box"} if huber else {}),
    )
    layer.setup(system)
    functions = layer.initial_functions(system, False)
    ur = 10.0**log_ur * np.array([np.cos(direction), np.sin(direction)])
    ub = layer._initial(system, functions, {"x": np.zeros(4), "u": ur}, 0.0)
    assert np.all(np.abs(ub) < upper)
