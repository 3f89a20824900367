"""The compiled closed loop (flatctl/engine/compiled.py, flatctl/engine/loop_functions.py).

It must give the same runs as CasADi's virtual machine on every bundled scenario, never reuse a
cached library for a changed problem, fall back to the virtual machine with a specific warning
where no compiler exists, and the stacked barrier of many constraints must equal the inlined one.
"""

from __future__ import annotations

import warnings
from importlib import resources

import casadi as ca
import numpy as np
import pytest

import flatctl as fc
import flatctl.model.barrier as barrier_module
from flatctl.constraints import Box, HalfSpace
from flatctl.engine.compiled import CompilerMissingWarning, find_compiler
from flatctl.engine.loop_functions import LoopFunctions
from flatctl.errors import ConfigurationError
from flatctl.scenario.builder import load_scenario
from flatctl.systems import DoubleIntegrator

needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
SCENARIOS = ["wmr_paper", "double_integrator", "planar_quadrotor"]


def _cascade(offset: float = -1.0, walls: int = 1, moving: bool = False) -> fc.Cascade:
    limits = [HalfSpace(normal=[1.0], offset=offset)]
    for i in range(walls - 1):
        b = -5.0 - 0.1 * i
        limits.append(
            HalfSpace(normal=[-1.0], offset=(lambda t, b=b: b + 0.1 * ca.sin(t)) if moving else b)
        )
    return fc.Cascade(
        DoubleIntegrator(1),
        [
            fc.OutputTVO(
                fc.Tracking(np.array([3.0])),
                limits,
                barrier=fc.LogBarrier(5.0, 0.5),
                poles=[-4, -4],
            ),
            fc.InputTVO([Box([-20.0], [20.0])], barrier=fc.LogBarrier(20.0, 0.5), gain=30.0),
        ],
    )


@needs_cc
@pytest.mark.parametrize("name", SCENARIOS)
def test_compiled_and_virtual_machine_runs_agree(name: str) -> None:
    scenario = load_scenario(resources.files("flatctl.scenarios") / f"{name}.toml")
    # CVODES on both paths: the same operations compiled or not (the default method, "auto",
    # would run dopri5 on the compiled path and CVODES on the virtual machine)
    sim = {k: v for k, v in scenario.simulation.items() if k != "jit"} | {"method": "cvodes"}
    t_final = min(scenario.t_final, 2.0)
    compiled = fc.simulate(scenario.cascade, scenario.x0, t_final, jit=True, **sim)
    machine = fc.simulate(scenario.cascade, scenario.x0, t_final, jit=False, **sim)
    assert compiled.meta["jit"] and not machine.meta["jit"]
    for field in ("states", "controller_states", "u", "y", "output_constraints"):
        np.testing.assert_allclose(getattr(compiled, field), getattr(machine, field), atol=1e-9)
    np.testing.assert_allclose(compiled.u_nominal, machine.u_nominal, atol=1e-9)


@needs_cc
def test_a_changed_constraint_never_runs_on_the_old_numbers(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("FLATCTL_CACHE_DIR", str(tmp_path))
    first = LoopFunctions(_cascade(-1.0).closed_loop, compiled=True)
    again = LoopFunctions(_cascade(-1.0).closed_loop, compiled=True)  # same problem: reused
    moved = LoopFunctions(_cascade(-1.1).closed_loop, compiled=True)  # moved wall: new numbers
    more = LoopFunctions(_cascade(-1.0, walls=2).closed_loop, compiled=True)  # new operations
    assert first.library.compiled and not again.library.compiled
    assert again.library.path == first.library.path
    # the numbers are an input of the shared library (flatctl/engine/lifted.py): a moved wall
    # reuses it with its own numbers; another constraint is other code, another library
    assert moved.shared and not moved.library.compiled and moved.library.path == first.library.path
    assert more.library.compiled and more.library.path != first.library.path
    X = np.array([0.5, 0.2, 1.0])
    assert float(first.outputs(X, 0.0)[1][0]) == pytest.approx(0.5 - 1.0)
    assert float(moved.outputs(X, 0.0)[1][0]) == pytest.approx(0.5 - 1.1)
    assert sorted(p.suffix for p in tmp_path.iterdir()) == [".so", ".so"]  # nothing half-written


def test_without_a_compiler_the_virtual_machine_runs_with_a_warning(monkeypatch) -> None:
    monkeypatch.setenv("FLATCTL_CC", "none")
    monkeypatch.delenv("FLATCTL_COMPILE", raising=False)
    cascade = _cascade()
    with pytest.warns(CompilerMissingWarning, match="no C compiler found"):
        result = fc.simulate(cascade, [0.0, 0.0], 0.2)  # the default: compile where possible
    assert result.meta["jit"] is False
    assert result.meta["method"] == "cvodes"  # "auto" on the virtual machine
    with warnings.catch_warnings():
        warnings.simplefilter("error", CompilerMissingWarning)
        fc.simulate(cascade, [0.0, 0.0], 0.3, jit=False)  # asked for the VM: no warning


@pytest.mark.parametrize("moving", [False, True])
def test_the_stacked_barrier_equals_the_inlined_one(monkeypatch, moving: bool) -> None:
    states = np.random.default_rng(1).uniform([-0.5, -1.0, -5.0], [0.5, 1.0, 5.0], (5, 3))
    values = []
    for stack_min in (4, 10**9):
        monkeypatch.setattr(barrier_module, "STACK_MIN", stack_min)
        loop = _cascade(walls=6, moving=moving).closed_loop
        values.append(np.hstack([np.asarray(loop.rhs(X, 0.3 * i)) for i, X in enumerate(states)]))
    np.testing.assert_allclose(values[0], values[1], rtol=1e-12, atol=1e-12)


def test_the_controller_refuses_a_non_finite_measurement_and_time() -> None:
    ctrl = _cascade().controller([0.0, 0.0], jit=False)
    ctrl.update([0.01, 0.1], 0.1)
    before = ctrl.state
    with pytest.raises(ConfigurationError, match=r"measured state at t = 0.2 s is not finite"):
        ctrl.update([0.02, float("nan")], 0.2)
    with pytest.raises(ConfigurationError, match="time must be finite"):
        ctrl.update([0.02, 0.1], float("inf"))
    with pytest.raises(ConfigurationError, match="before the last update"):
        ctrl.update([0.02, 0.1], 0.05)
    np.testing.assert_array_equal(ctrl.state, before)
    assert ctrl.time == 0.1


def test_deployment_modules_do_not_import_the_cascade() -> None:
    # Deployment works on the closed loop, not the Cascade class (deploy/__init__ registers
    # cascade.controller() and export_c() with the engine; the engine never imports deploy).
    import ast
    from pathlib import Path

    import flatctl

    root = Path(flatctl.__file__).parent
    for module in (
        "deploy/controller.py",
        "deploy/export.py",
        "engine/loop_functions.py",
        "engine/compiled.py",
    ):
        tree = ast.parse((root / module).read_text())
        imported = {
            node.module.rsplit(".", 1)[-1]
            for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module is not None
        }
        assert "cascade" not in imported, module


def test_one_integrator_options_object_checks_its_values() -> None:
    from flatctl.engine.integrator import IntegratorOptions

    opts = IntegratorOptions(1e-6, 1e-8, 500).cvodes()
    assert (opts["reltol"], opts["abstol"], opts["max_num_steps"]) == (1e-6, 1e-8, 500)
    for bad in ({"rtol": 0.0}, {"atol": float("nan")}, {"max_num_steps": 0}):
        with pytest.raises(ConfigurationError, match=r"must be (a )?positive"):
            IntegratorOptions(**bad)
    with pytest.raises(ConfigurationError, match="rtol must be positive"):
        fc.simulate(_cascade(), [0.0, 0.0], 0.1, rtol=-1.0, jit=False)


def test_the_stacked_barrier_follows_a_moved_wall(monkeypatch) -> None:
    # A stacked sum built before a wall moved must not be reused after: the next build sees the
    # new offset, as a fresh cascade does.
    monkeypatch.setattr(barrier_module, "STACK_MIN", 4)
    cascade = _cascade(walls=16)
    X = np.array([0.5, 0.2, 1.0])
    before = np.asarray(cascade.closed_loop.rhs(X, 0.0), float)
    wall = cascade.layers[0].constraints[3]
    wall.offset = HalfSpace.parameter(-0.6, "HalfSpace.offset")
    moved = np.asarray(cascade.closed_loop.rhs(X, 0.0), float)
    fresh = _cascade(walls=16)
    fresh.layers[0].constraints[3].offset = HalfSpace.parameter(-0.6, "HalfSpace.offset")
    expected = np.asarray(fresh.closed_loop.rhs(X, 0.0), float)
    assert not np.allclose(moved, before)
    np.testing.assert_allclose(moved, expected, rtol=1e-12, atol=1e-12)


def test_adams_and_bdf_agree_and_a_bad_family_is_refused() -> None:
    cascade = _cascade()
    bdf = fc.simulate(cascade, [0.0, 0.0], 1.0, jit=False, rtol=1e-10, atol=1e-12)
    adams = fc.simulate(
        cascade, [0.0, 0.0], 1.0, jit=False, rtol=1e-10, atol=1e-12, multistep="adams"
    )
    np.testing.assert_allclose(adams.states, bdf.states, rtol=1e-5, atol=1e-6)
    assert adams.meta["integrator"]["steps"] > 0
    with pytest.raises(ConfigurationError, match="multistep must be one of"):
        fc.simulate(cascade, [0.0, 0.0], 0.1, jit=False, multistep="rk45")


@needs_cc
def test_the_compiled_rk4_update_is_the_virtual_machine_one() -> None:
    # One compiled call per update (steps, measurement, outputs) gives the VM's numbers.
    cascade = _cascade()
    compiled = cascade.controller([0.0, 0.0], jit=True, method="rk4")
    machine = cascade.controller([0.0, 0.0], jit=False, method="rk4")
    for k in range(1, 6):
        t, x = 0.01 * k, [0.01 * k, 0.1]
        np.testing.assert_allclose(compiled.input(t - 0.004), machine.input(t - 0.004), atol=1e-12)
        compiled.update(x, t)
        machine.update(x, t)
        np.testing.assert_allclose(compiled.state, machine.state, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    "barrier",
    [fc.LogBarrier(5.0, 0.5, reach=0.5), fc.RelaxedLogBarrier(5.0, 0.5, delta=0.05)],
    ids=["reach", "relaxed"],
)
def test_the_matrix_form_equals_the_inlined_sum_for_every_barrier(monkeypatch, barrier) -> None:
    # The stacked affine sum A s + b goes through the barrier's own slack function.
    y, t = ca.SX.sym("y", 2), ca.SX.sym("t")
    walls = [
        HalfSpace(normal=[np.cos(a), np.sin(a)], offset=(lambda t, a=a: -2.0 - 0.1 * ca.sin(a + t)))
        for a in np.linspace(0.0, 6.0, 8)
    ]
    sums = []
    for stack_min in (4, 10**9):
        monkeypatch.setattr(barrier_module, "STACK_MIN", stack_min)
        barrier.__dict__.pop("_stacked_sums", None)
        term = barrier.of_constraints(walls, y, t)
        f = ca.Function("f", [y, t], [term, ca.gradient(term, y), ca.hessian(term, y)[0]])
        sums.append([np.asarray(v, float) for v in f([0.3, -0.2], 0.7)])
    for stacked, inlined in zip(*sums, strict=True):
        np.testing.assert_allclose(stacked, inlined, rtol=1e-12, atol=1e-12)
