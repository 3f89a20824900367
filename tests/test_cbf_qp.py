"""The CBF-QP baseline: constraints kept, infeasibility named, the shared ``simulate`` entry; and
the NMPC's warning when its horizon runs past the reference's last knot."""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import flatctl as fc
from flatctl.baselines import CBFQP, NMPC
from flatctl.model.bandwidth import reference_bandwidth


def _double_integrator(wall: float, a_max: float, speed: float = 1.0) -> dict:
    """A 1-D double integrator driven by a reference through a wall ``p <= wall``."""
    system = fc.load_system("double_integrator", dims=1)
    reference = fc.SplineReference([0.0, 0.5, 1.0, 1.5], [[0.0], [0.6], [1.2], [1.8]])
    return {
        "system": system,
        "cost": fc.Tracking(reference),
        "output_constraints": [fc.load_constraint("halfspace", normal=[1.0], offset=-wall)],
        "input_constraints": [fc.load_constraint("box", lower=[-a_max], upper=[a_max])],
        "x0": np.array([0.0, speed]),
    }


@settings(max_examples=6, deadline=None)
@given(
    wall=st.floats(0.3, 1.0),
    a_max=st.floats(2.0, 6.0),
    poles=st.floats(2.0, 10.0),
    rate=st.floats(0.5, 4.0),
)
def test_keeps_the_wall_and_the_input_box(wall: float, a_max: float, poles: float, rate: float):
    problem = _double_integrator(wall, a_max, speed=0.2)
    x0 = problem.pop("x0")
    filt = CBFQP(**problem, poles=[-poles, -poles], cbf_rate=rate)
    result = fc.simulate(filt, x0, 1.2)
    # the reference crosses the wall; the filter keeps the output inside (to the sampling error)
    assert np.all(result.output_constraints <= 1e-4)
    assert np.all(np.abs(result.u) <= a_max + 1e-9)
    assert np.all(result.input_constraints <= 1e-9)
    assert result.meta["failures"] == 0
    assert result.meta["active_fraction"] > 0  # the wall did bind


def test_result_has_the_nmpc_fields_and_tracks_in_free_space():
    problem = _double_integrator(wall=100.0, a_max=50.0)
    x0 = problem.pop("x0")
    filt = CBFQP(**problem)
    result = fc.simulate(filt, x0, 1.0)
    assert result.meta["controller"] == "CBF-QP"
    assert result.y.shape == result.reference.shape == (1001, 1)
    assert result.u.shape == result.u_nominal.shape == (1001, 1)
    assert result.eta.shape == (1001, 0)
    # no constraint binds: the filter passes the tracking law's input through
    np.testing.assert_allclose(result.u, result.u_nominal, atol=1e-7)
    assert result.meta["active_fraction"] == 0.0
    # the tracking error decays at the law's poles (about -3.4 1/s here)
    error = np.abs(result.y[:, 0] - result.reference[:, 0])
    assert error[-1] < 0.2 * error.max()
    default = -filt.poles[0]
    assert default == pytest.approx(3.0 * reference_bandwidth(problem["cost"].reference))


def test_infeasible_qp_is_named_with_its_time_and_slack_lets_it_through():
    # 1 m/s towards a wall 0.1 m away with at most 0.5 m/s^2 of braking: no input keeps it out
    problem = _double_integrator(wall=0.1, a_max=0.5)
    x0 = problem.pop("x0")
    filt = CBFQP(**problem, poles=[-4.0, -4.0], cbf_rate=4.0)
    with pytest.raises(fc.InfeasibleQPError) as info:
        fc.simulate(filt, x0, 1.0)
    err = info.value
    assert err.time is not None and 0.0 <= err.time < 1.0
    assert f"t = {err.time:.4f} s" in str(err)
    assert any("HalfSpace" in row for row in err.rows) and "slack=True" in str(err)
    assert isinstance(err, fc.FlatctlError)
    soft = CBFQP(**problem, poles=[-4.0, -4.0], cbf_rate=4.0, slack=True)
    result = fc.simulate(soft, x0, 1.0)
    assert result.meta["failures"] > 0 and result.meta["max_slack"] > 0
    assert result.meta["failure_times"][0] == pytest.approx(err.time, abs=2e-3)
    assert np.all(np.abs(result.u) <= 0.5 + 1e-9)  # the input box stays hard


def test_bad_settings_are_named():
    problem = _double_integrator(wall=1.0, a_max=1.0)
    problem.pop("x0")
    with pytest.raises(fc.ConfigurationError, match="poles"):
        CBFQP(**problem, poles=[-1.0, 1.0])
    with pytest.raises(fc.ConfigurationError, match="cbf_rate"):
        CBFQP(**problem, cbf_rate=[1.0, 2.0, 3.0])
    with pytest.raises(fc.ConfigurationError, match="qp_solver"):
        CBFQP(**problem, qp_solver="nonesuch")


def test_speed_limit_is_a_row_on_the_wmr():
    sc = fc.load_scenario(fc.bundled_scenario("wmr_paper"))
    filt = CBFQP.from_scenario(sc)
    assert "SpeedLimit.max" in filt._row_labels and "CBF regular speed s" in filt._row_labels
    result = fc.simulate(filt, sc.x0, 0.3)
    assert result.meta["failures"] == 0
    assert np.max(result.states[:, 3]) <= 1.2 + 1e-6


def test_reference_bandwidth_is_the_frequency_of_a_sinusoid():
    class SineSym(fc.Reference):
        smoothness = float("inf")

        def __call__(self, t):
            return ca.vertcat(0.3 * ca.sin(2.5 * t + 0.4), 2 + 4 * ca.cos(2.5 * t))

    assert reference_bandwidth(SineSym(), 0.0, 2 * np.pi / 2.5 * 4) == pytest.approx(2.5, rel=1e-3)


def test_nmpc_warns_when_its_horizon_runs_past_the_last_knot():
    system = fc.load_system("double_integrator", dims=1)
    short = fc.SplineReference([0.0, 0.1, 0.2, 0.3], [[0.0], [0.1], [0.2], [0.3]])
    long = fc.SplineReference([0.0, 0.3, 0.6, 0.9], [[0.0], [0.3], [0.6], [0.9]])
    x0 = np.array([0.0, 1.0])
    nmpc = NMPC(system, fc.Tracking(short), horizon=5, dt=0.05)
    with pytest.warns(fc.HorizonWarning, match=r"last knot at t = 0\.3 s"):
        fc.simulate(nmpc, x0, 0.3)
    nmpc = NMPC(system, fc.Tracking(long), horizon=5, dt=0.05)
    with warnings.catch_warnings():
        warnings.simplefilter("error", fc.HorizonWarning)
        fc.simulate(nmpc, x0, 0.3)
    assert issubclass(fc.HorizonWarning, fc.FlatctlWarning)


def test_the_fused_run_and_the_step_by_step_run_agree():
    # one output per sample: one CasADi call per chunk; a finer output grid: sample by sample
    problem = _double_integrator(wall=0.6, a_max=3.0, speed=0.2)
    x0 = problem.pop("x0")
    filt = CBFQP(**problem, poles=[-5.0, -5.0], cbf_rate=2.0)
    fused = fc.simulate(filt, x0, 0.8)
    stepped = fc.simulate(filt, x0, 0.8, dt=5e-4)
    np.testing.assert_allclose(stepped.states[::2], fused.states, atol=1e-7)
    np.testing.assert_allclose(stepped.u[::2], fused.u, atol=1e-5)  # CVODES tolerance, x gains
    assert fused.meta["active_fraction"] == pytest.approx(stepped.meta["active_fraction"])
