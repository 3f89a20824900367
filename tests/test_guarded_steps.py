"""CVODES never accepts a step across a barrier the law keeps (simulate's NaN guard).

Where the WMR speed limit's CBF takes over from the acceleration box (t = 56 ms with CBF gain 90,
from full acceleration), the applied input sits about 2.6e-3 m/s^2 inside both. Without the guard
an error-controlled step at rtol 1e-6 landed across that margin (+0.096) and the run stopped with
a ConstraintViolation the law does not make; RK4 at 10 us confirms the law keeps the margin.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from hand_tunings import hand_scenario

import flatctl as fc
from flatctl.engine.batch import check_batch
from flatctl.errors import ConstraintViolation
from flatctl.scenario.builder import parse_scenario
from flatctl.studies.bench import batch_case

A0, A1 = 61.0 * 1.07**2, 12.0 * 1.07  # s^2 + a1 s + a0: a tuning with faster poles
OUTPUT_LAYER = f"""[output_layer]
c = "1 / (exp(-3 * t) / 3.2 + 1 / 13) + 1 / (exp(-20 * (t - 4.38)) / 13 + 1 / 700)"
reach = 0.25
coefficients = [{A0}, {A1}]
"""


def _scenario() -> fc.Scenario:
    text = hand_scenario("wmr_paper").read_text()  # its sharp input layer
    text = re.sub(r"\[output_layer\]\n(?:[a-z]+ = .*\n)+", OUTPUT_LAYER, text, count=1)
    text = re.sub(r"^output_weight = .*\n", "output_weight = 0.0\n", text, flags=re.M)  # plain
    text = text.replace("s_max = 1.2\ngain = 20.0", "s_max = 1.2\ngain = 90.0")
    text = text.replace("jit = true", "jit = false")
    assert OUTPUT_LAYER in text and "gain = 90.0" in text
    return parse_scenario(text)


def test_cvodes_keeps_the_margin_the_law_keeps_at_the_box_to_cbf_hand_over() -> None:
    scenario = _scenario()
    settings = dict(scenario.simulation, rtol=1e-6, atol=1e-8)
    cvodes = fc.simulate(scenario.cascade, scenario.x0, 0.2, **settings)
    fine = fc.simulate(scenario.cascade, scenario.x0, 0.2, method="rk4", dt=1e-5)
    margin = fine.input_constraints.max(axis=0)
    assert np.all(margin < 0)
    np.testing.assert_allclose(cvodes.input_constraints.max(axis=0), margin, rtol=1e-2, atol=1e-5)
    # the hand-over happens inside the window: the CBF is the active bound at the end
    speed_limit = cvodes.input_labels.index("SpeedLimit.max")
    assert cvodes.input_constraints[-1, speed_limit] > -1e-2


def test_the_sampled_data_controller_keeps_the_same_margin() -> None:
    # Its prediction between samples is CVODES on the same guarded vector field. Sampled every
    # 0.1 s and asked for the input every 10 ms across the hand-over, it keeps the margin the
    # fine RK4 run keeps; unguarded, the same tolerances reported a crossing at t = 60 ms.
    scenario = _scenario()
    fine = fc.simulate(scenario.cascade, scenario.x0, 0.2, method="rk4", dt=1e-5)
    ctrl = scenario.cascade.controller(scenario.x0, t0=0.0, rtol=1e-5, atol=1e-7)
    inputs = []
    for sample in (1, 2):
        inputs += [ctrl.input(0.1 * (sample - 1) + 0.01 * j) for j in range(1, 11)]
        ctrl.update(fine.states[10000 * sample], 0.1 * sample)
    np.testing.assert_allclose(inputs, fine.u[1000::1000], rtol=1e-2, atol=1e-3)


def test_the_bench_batch_keeps_the_same_margin() -> None:
    # flatctl bench's batch stacks the robots into one CVODES call on the guarded vector field.
    # Unguarded, two robots at rtol 1e-6 came back with a speed-limit constraint at +38.9 (one
    # step size for both, landing across the hand-over); now every robot keeps the margin.
    scenario = _scenario()
    scenario.simulation.update(rtol=1e-6, atol=1e-8)
    case = batch_case("guarded_batch", scenario, 2, 0.2, 1, "ipopt", False, with_nmpc=False)
    assert -1e-3 < case["ictvo_max_violation"] < 0


def test_a_batch_robot_that_crosses_raises_like_simulate() -> None:
    # The batch's check names the first sample where any robot lost a strict constraint, with
    # robot, constraint, time and value (guards of 2 robots over 3 samples; robot 1 crosses the
    # wall at the last sample, robot 0 an input bound there too, but the wall comes first).
    loop = _scenario().cascade.closed_loop
    labels = loop.guard_labels()
    wall = next(j for j, (kind, _, _) in enumerate(labels) if kind == "output")
    guards = -np.ones((len(labels), 2, 3))
    guards[wall, 1, 2] = 0.1
    guards[wall + 1, 0, 2] = 0.2
    times = np.array([0.0, 0.001, 0.002])
    with pytest.raises(
        ConstraintViolation, match=r"batch robot 1 at t = 0\.0020 s: output constraint HalfSpace"
    ) as info:
        check_batch(loop, guards, times)
    assert info.value.time == 0.002 and info.value.value == 0.1
    guards[wall, 1, 2] = -0.1
    guards[wall + 1, 0, 2] = -0.2
    check_batch(loop, guards, times)  # all strictly inside: no error
