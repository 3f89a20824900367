"""The NMPC baseline: constraints at its nodes, the shared ``simulate`` entry, failure counting."""

from __future__ import annotations

import numpy as np
import pytest

import flatctl as fc
from flatctl.baselines import NMPC

TOL = 1e-6


@pytest.fixture(scope="module")
def wmr() -> fc.Scenario:
    return fc.load_scenario(fc.bundled_scenario("wmr_paper"))


@pytest.fixture(scope="module")
def wmr_inputs() -> list:
    """The paper's limits with the speed limit as a state-dependent (CBF) input constraint."""
    return [
        fc.load_constraint("box", lower=[-3.0, -2.0], upper=[3.0, 2.0]),
        fc.load_constraint("speed_limit", s_max=1.2, gain=5.0),
    ]


@pytest.fixture(scope="module")
def wmr_result(wmr: fc.Scenario, wmr_inputs: list) -> fc.Result:
    nmpc = NMPC.from_scenario(wmr, jit=False, input_constraints=wmr_inputs)
    return fc.simulate(nmpc, wmr.x0, 1.2)


@pytest.fixture(scope="module")
def double_integrator() -> dict:
    """A planar double integrator tracking a spline through a moving wall, shrinking limits."""
    system = fc.load_system("double_integrator", dims=2)
    reference = fc.SplineReference([0.0, 0.5, 1.0, 1.5], [[0, 0], [0.6, 0.5], [1.2, 0.4], [1.6, 0]])
    wall = fc.load_constraint("halfspace", normal=[0.0, 1.0], offset=lambda t: -0.3 + 0.05 * t)
    limits = fc.load_constraint(
        "box", lower=lambda t: [-3.0 + t, -3.0 + t], upper=lambda t: [3.0 - t, 3.0 - t]
    )
    return {
        "system": system,
        "cost": fc.Tracking(reference),
        "out": [wall],
        "in": [limits],
        "x0": np.array([0.0, 0.0, 1.0, 0.0]),
    }


def _values(constraint: fc.Constraint, signal: np.ndarray, t: float, x: np.ndarray) -> np.ndarray:
    value = constraint(signal, t, x if constraint.uses_state else None)
    return np.asarray(value, dtype=float).reshape(-1)


def _assert_nodes_feasible(result: fc.Result, out: list, inp: list, system: fc.FlatSystem) -> None:
    meta = result.meta
    assert meta["failures"] == 0, meta["statuses"]
    assert meta["max_node_violation"] <= TOL
    ts, xs, us = meta["sample_times"], meta["sample_states"], meta["sample_inputs"]
    assert len(ts) == len(xs) == len(us) == meta["solves"]
    for t, x, u in zip(ts, xs, us, strict=True):
        y = np.asarray(system.flat_output(x), dtype=float).reshape(-1)
        for c in out:
            assert np.all(_values(c, y, t, x) <= TOL), (c, t, x)
        for c in inp:
            assert np.all(_values(c, u, t, x) <= TOL), (c, t, u, x)


def test_wmr_respects_every_constraint_at_its_nodes(
    wmr: fc.Scenario, wmr_inputs: list, wmr_result: fc.Result
) -> None:
    _assert_nodes_feasible(wmr_result, wmr.output_constraints, wmr_inputs, wmr.system)
    # the held input also keeps the input constraints between samples (hold_constraints=True)
    assert wmr_result.input_constraints.max() <= TOL
    # the speed limit binds, so the state-dependent constraint is really exercised
    column = wmr_result.input_labels.index("SpeedLimit.max")
    assert wmr_result.input_constraints[:, column].max() > -1e-3


def test_simulate_returns_a_result_like_a_cascade(wmr_result: fc.Result) -> None:
    r = wmr_result
    assert isinstance(r, fc.Result)
    assert r.meta["controller"] == "NMPC" and r.meta["solver"] == "ipopt"
    n_samples = r.times.size
    assert n_samples == 1201 and np.allclose(np.diff(r.times), 1e-3)
    assert r.states.shape == (n_samples, 4) and r.u.shape == (n_samples, 2)
    assert np.all(np.isnan(r.u_nominal)) and np.all(np.isnan(r.c_output))
    assert np.all(np.isnan(r.c_input))
    assert r.eta.shape == (n_samples, 0) and r.sigma.shape == (n_samples, 0)
    assert r.output_constraints.shape == (n_samples, 1) and len(r.output_labels) == 1
    assert r.input_constraints.shape[1] == len(r.input_labels)
    assert np.isfinite(r.rmse()) and r.meta["solves"] == 36
    assert r.meta["per_step_ms"] > 0 and r.meta["wall_s"] > 0
    # zero-order hold: the input is constant between samples
    assert np.allclose(r.u[1:34], r.u[1])


def test_result_saves_and_loads(wmr_result: fc.Result, tmp_path) -> None:
    path = wmr_result.save(tmp_path / "nmpc.npz")
    back = fc.Result.load(path)
    assert back.meta["controller"] == "NMPC" and back.meta["failures"] == 0
    np.testing.assert_allclose(back.y, wmr_result.y)


def test_double_integrator_nodes_and_moving_limits(double_integrator: dict) -> None:
    d = double_integrator
    nmpc = NMPC(d["system"], d["cost"], d["out"], d["in"], horizon=15, dt=0.05, weight=10.0)
    result = fc.simulate(nmpc, d["x0"], 1.0)
    _assert_nodes_feasible(result, d["out"], d["in"], d["system"])
    # shrinking bounds: the held input stays inside them over the whole hold interval
    assert result.input_constraints.max() <= TOL
    np.testing.assert_allclose(result.input_upper[:, 0], 3.0 - result.times)
    assert np.isfinite(result.input_lower).all()


def test_node_only_form_lets_the_held_input_cross_moving_bounds(double_integrator: dict) -> None:
    d = double_integrator
    args = (d["system"], d["cost"], d["out"], d["in"])
    nodes_only = fc.simulate(
        NMPC(*args, horizon=15, dt=0.05, weight=10.0, hold_constraints="none"), d["x0"], 0.5
    )
    assert nodes_only.meta["max_node_violation"] <= TOL
    # the bounds shrink at 1 m/s^3 while the input is held at them: crossed between samples
    assert 0.0 < nodes_only.input_constraints.max() <= 0.05 + TOL


@pytest.mark.parametrize("solver", ["fatrop", "sqpmethod"])
def test_other_solvers_agree_with_ipopt(double_integrator: dict, solver: str) -> None:
    d = double_integrator
    args = (d["system"], d["cost"], d["out"], d["in"])
    ref = fc.simulate(NMPC(*args, horizon=15, dt=0.05, weight=10.0), d["x0"], 0.3)
    other = fc.simulate(NMPC(*args, horizon=15, dt=0.05, weight=10.0, solver=solver), d["x0"], 0.3)
    assert other.meta["solver"] == solver and other.meta["failures"] == 0
    np.testing.assert_allclose(other.meta["sample_inputs"], ref.meta["sample_inputs"], atol=1e-4)


def test_failed_solves_are_counted_not_hidden(wmr: fc.Scenario) -> None:
    nmpc = NMPC.from_scenario(wmr, jit=False, max_iter=1)
    result = fc.simulate(nmpc, wmr.x0, 0.2)
    meta = result.meta
    assert meta["solves"] == 6
    assert meta["failures"] == len(meta["failure_times"]) > 0
    assert sum(meta["statuses"].values()) == meta["failures"]
    assert np.all(np.isfinite(result.u))


def test_from_scenario_takes_the_nmpc_table_and_overrides(wmr: fc.Scenario) -> None:
    nmpc = NMPC.from_scenario(wmr, jit=False, horizon=10, solver="sqpmethod")
    assert nmpc.horizon == 10 and nmpc.solver_name == "sqpmethod"
    assert nmpc.dt == pytest.approx(wmr.nmpc["dt"])
    np.testing.assert_allclose(nmpc.weight, wmr.nmpc["weight"] * np.eye(2))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"solver": "acados"}, "solver must be one of"),
        ({"horizon": 0}, "horizon must be a positive integer"),
        ({"dt": -0.1}, "dt must be positive"),
        ({"input_weight": [[1.0, 2.0], [0.0, 1.0]]}, "input_weight must be symmetric"),
        ({"hold_constraints": "ends"}, "hold_constraints must be"),
    ],
)
def test_bad_settings_are_refused(double_integrator: dict, kwargs: dict, match: str) -> None:
    d = double_integrator
    with pytest.raises(fc.ConfigurationError, match=match):
        NMPC(d["system"], d["cost"], d["out"], d["in"], **kwargs)


@pytest.mark.parametrize(
    ("name", "t_final"), [("wmr_paper", 4.5), ("double_integrator", 2.0), ("planar_quadrotor", 2.0)]
)
def test_bundled_scenarios_keep_every_constraint_at_the_nodes(name: str, t_final: float) -> None:
    # The three bundled scenarios as `flatctl compare` runs them (the WMR one through its meeting
    # with the moving wall, t = 3.6-4.4 s): every output and input constraint at every node.
    scenario = fc.load_scenario(fc.bundled_scenario(name))
    result = fc.simulate(NMPC.from_scenario(scenario, jit=False), scenario.x0, t_final)
    _assert_nodes_feasible(
        result, scenario.output_constraints, scenario.input_constraints, scenario.system
    )
    assert result.meta["solves"] == round(t_final / scenario.nmpc["dt"])
