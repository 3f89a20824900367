"""The exported C controller (flatctl/deploy/export.py, flatctl/deploy/c/).

Compiled with the system's C compiler (skipped without one) and run through ctypes, it must match
the Python sampled-data controller fed the same measurements, start from the same initial
controller state, and answer bad measurements with status codes instead of crashing.
"""

from __future__ import annotations

import subprocess
from importlib import resources

import numpy as np
import pytest

import flatctl as fc
from flatctl.cli import main
from flatctl.deploy.export import CController, build
from flatctl.engine.compiled import find_compiler
from flatctl.scenario.builder import load_scenario

pytestmark = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
OK, NONFINITE, CONSTRAINT_LOST, TIME_BACKWARDS = 0, 1, 2, 5


def _exported(name: str, folder) -> tuple[object, CController]:
    scenario = load_scenario(resources.files("flatctl.scenarios") / f"{name}.toml")
    scenario.cascade.export_c(folder, x0=scenario.x0, t_final=0.2, name=name)
    loop = scenario.cascade.closed_loop
    ctrl = CController(build(folder), loop.n_states, loop.n_plant, scenario.system.n_inputs)
    return scenario, ctrl


@pytest.mark.parametrize("name", ["wmr_paper", "double_integrator", "planar_quadrotor"])
def test_the_c_controller_matches_the_python_controller(name: str, tmp_path) -> None:
    scenario, c = _exported(name, tmp_path)
    cascade, x0 = scenario.cascade, scenario.x0
    assert c.init(x0, 0.0) == OK
    np.testing.assert_allclose(c.state, cascade.initial_state(x0, 0.0), atol=1e-9)
    assert c.set_max_step(1e-4) == OK
    run = fc.simulate(cascade, x0, 0.5, jit=False)
    # the same fixed 0.1 ms RK4 steps in Python: equal to rounding; CVODES at 1e-11: equal to
    # the integration error (about 1e-6 of relative error on the tuned double integrator,
    # whatever the C step: CVODES's own between-sample interpolation)
    python = cascade.controller(x0, jit=False, method="rk4", max_step=1e-4)
    accurate = cascade.controller(x0, jit=False, rtol=1e-11, atol=1e-12)
    for k in range(1, 51):  # 10 ms samples
        t = 0.01 * k
        status, u = c.input(t - 0.005)
        assert status == OK
        np.testing.assert_allclose(u, python.input(t - 0.005), atol=1e-9, rtol=1e-9)
        np.testing.assert_allclose(u, accurate.input(t - 0.005), atol=1e-5, rtol=1e-5)
        measured = run.states[round(t / 1e-3)]
        assert c.update(measured, t) == OK
        python.update(measured, t)
        accurate.update(measured, t)
        np.testing.assert_allclose(c.state[len(x0) :], python.state, atol=1e-9, rtol=1e-9)
        np.testing.assert_allclose(c.state[len(x0) :], accurate.state, atol=1e-5, rtol=1e-5)


def test_bad_measurements_give_status_codes_and_keep_the_state(tmp_path) -> None:
    scenario, c = _exported("wmr_paper", tmp_path)
    assert c.init(scenario.x0, 0.0) == OK
    assert c.update(scenario.x0, 0.01) == OK
    before = c.state
    assert c.update([0.0, float("nan"), 1.1526, 1.0], 0.02) == NONFINITE
    assert c.update([3.0, 0.0, 0.0, 1.0], 0.02) == CONSTRAINT_LOST  # across the wall
    assert c.update(scenario.x0, 0.005) == TIME_BACKWARDS
    assert c.input(float("nan"))[0] == NONFINITE
    np.testing.assert_array_equal(c.state, before)
    assert "strict constraint" in c.status_text(CONSTRAINT_LOST)


def test_the_export_command_writes_a_library_whose_example_runs(tmp_path) -> None:
    scenario = resources.files("flatctl.scenarios") / "double_integrator.toml"
    assert main(["export", str(scenario), "--out", str(tmp_path)]) == 0
    header = (tmp_path / "flatctl_controller.h").read_text()
    assert "X[0] = " in header and "FLATCTL_NX" in header
    assert {"Makefile", "main.c", "flatctl_functions.c"} <= {p.name for p in tmp_path.iterdir()}
    build(tmp_path)
    out = subprocess.run([str(tmp_path / "example")], capture_output=True, text=True, check=True)
    rows = np.loadtxt(out.stdout.splitlines())
    assert rows.shape[0] == round(load_scenario(scenario).t_final * 1000)
    assert np.all(np.isfinite(rows))


def test_generate_c_still_writes_source_that_compiles(tmp_path) -> None:
    scenario = load_scenario(resources.files("flatctl.scenarios") / "double_integrator.toml")
    path = scenario.cascade.generate_c(tmp_path / "controller.c")
    assert path.exists() and path.with_suffix(".h").exists()
    subprocess.run(
        [find_compiler(), "-c", str(path), "-o", str(tmp_path / "controller.o")], check=True
    )


def test_the_python_rk4_controller_is_the_c_controller(tmp_path) -> None:
    scenario, c = _exported("wmr_paper", tmp_path)
    cascade, x0 = scenario.cascade, scenario.x0
    assert c.init(x0, 0.0) == OK
    python = cascade.controller(x0, jit=True, method="rk4", max_step=5e-4)
    run = fc.simulate(cascade, x0, 0.3, jit=False)
    for k in range(1, 31):
        t = 0.01 * k
        status, u = c.input(t - 0.004)
        assert status == OK
        np.testing.assert_allclose(u, python.input(t - 0.004), rtol=1e-9, atol=1e-9)
        assert c.update(run.states[round(t / 1e-3)], t) == OK
        python.update(run.states[round(t / 1e-3)], t)
        np.testing.assert_allclose(c.state[len(x0) :], python.state, rtol=1e-9, atol=1e-9)
