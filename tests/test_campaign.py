"""The scenario campaign (issue 5, item 5): ``flatctl campaign --n N --seed S [--json FILE]``.

The default suite runs a small sample through the command line and checks the report's schema and
that no run ends with a silent violation; the generator is checked for feasible, regular starts and
for reproducibility; the independent checker is shown to catch each kind of silent failure on a
tampered result. The slow-marked test runs 10 000 scenarios (``pytest -m slow``).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import flatctl as fc
import flatctl.studies.campaign as campaign
from flatctl.cli import main
from flatctl.constraints import Box, HalfSpace
from flatctl.studies.campaign import check_result, generate_scenario, run_campaign, run_one
from flatctl.systems import DoubleIntegrator


def _assert_schema(report: dict[str, Any], n: int) -> None:
    assert isinstance(report["runs"], int) and report["runs"] == n
    assert isinstance(report["violations"], int) and report["violations"] >= 0
    assert isinstance(report["errors"], dict)
    for name, count in report["errors"].items():
        assert isinstance(name, str) and isinstance(count, int) and count > 0
    assert report["ok"] + report["violations"] + sum(report["errors"].values()) == n
    assert sum(entry["runs"] for entry in report["by_system"].values()) == n


def test_cli_campaign_small_sample_has_no_silent_violation(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "reports" / "campaign.json"
    code = main(["campaign", "--n", "12", "--seed", "0", "--workers", "1", "--json", str(out)])
    printed = capsys.readouterr().out
    report = json.loads(out.read_text())
    _assert_schema(report, 12)
    assert report["violations"] == 0, report["violation_details"]
    assert code == 0
    # Every error is one of the library's own classes: anything else is a bug.
    assert report["unexpected"] == []
    assert set(report["errors"]) <= {
        cls for cls in fc.__all__ if cls.endswith(("Error", "Violation"))
    }
    assert report["seed"] == 0 and report["wall_s"] > 0
    assert "silent violations: 0" in printed and "system" in printed and "total" in printed
    assert [p.name for p in out.parent.iterdir()] == ["campaign.json"]  # no temporary left over


def test_run_campaign_python_api_other_seed() -> None:
    report = run_campaign(6, seed=7)
    _assert_schema(report, 6)
    assert report["violations"] == 0, report["violation_details"]
    assert report["unexpected"] == []


def test_cli_exit_status_reports_silent_violations(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    fake = {
        "runs": 1,
        "violations": 1,
        "errors": {},
        "seed": 0,
        "wall_s": 0.1,
        "ok": 0,
        "relaxed_exceedances": 0,
        "by_system": {"wmr": {"runs": 1, "ok": 0, "violations": 1, "errors": {}}},
        "unexpected": [],
        "violation_details": [{"index": 0, "system": "wmr", "problems": ["made up"]}],
        "failures": [],
    }
    monkeypatch.setattr(campaign, "run_campaign", lambda n, seed, **options: fake)
    assert main(["campaign", "--n", "1", "--workers", "1"]) == 1
    assert "silent violations: 1" in capsys.readouterr().out


def test_campaign_rejects_a_negative_count() -> None:
    with pytest.raises(ValueError, match="n must be >= 0"):
        run_campaign(-1, 0)
    assert run_campaign(0, 0)["runs"] == 0


# ----------------------------------------------------------------------------- the generator


@pytest.fixture(scope="module")
def drawn() -> list[campaign.CampaignScenario]:
    return [generate_scenario(3, i) for i in range(45)]


def test_generator_draws_every_registered_system(drawn: list[campaign.CampaignScenario]) -> None:
    names = {sc.system_name for sc in drawn}
    assert names == set(campaign.campaign_systems()) == set(fc.available_systems())


def test_generator_is_reproducible() -> None:
    a, b = generate_scenario(11, 5), generate_scenario(11, 5)
    assert json.dumps(a.description, default=str) == json.dumps(b.description, default=str)
    assert generate_scenario(11, 6).description != a.description
    first, again = run_one(11, 5), run_one(11, 5)
    for key in ("system", "status", "error", "max_violation"):
        assert first.get(key) == again.get(key)


def test_generated_starts_are_feasible_and_regular(drawn: list[campaign.CampaignScenario]) -> None:
    for sc in drawn:
        system, x0 = sc.system, sc.x0
        assert 1.0 <= sc.t_final <= 3.0
        y0 = np.asarray(system.flat_output(x0), float).reshape(-1)
        for c in sc.output_constraints:
            assert np.all(np.asarray(c(y0, 0.0), float) < 0), (sc.index, c)
        regular = np.asarray(system.functions["regular"](x0), float).reshape(-1)
        assert np.all(regular > 0), sc.index
        for g, label in sc.state_limits:
            assert np.all(g(x0[None, :], np.zeros(1)) < 0), (sc.index, label)
        reference = sc.cascade.layers[0].cost.reference
        assert reference.smoothness >= system.order, sc.index
        assert reference.times[-1] >= sc.t_final
        for layer in sc.cascade.layers:
            if layer.barrier.relaxed:
                assert layer.barrier.smoothness >= system.order + 2


def test_generated_wmr_starts_along_the_reference(drawn: list[campaign.CampaignScenario]) -> None:
    wmr = [sc for sc in drawn if sc.system_name == "wmr"]
    assert wmr
    for sc in wmr:
        ref = sc.cascade.layers[0].cost.reference
        tangent = ref.ppoly.derivative(1)(0.0)
        assert sc.x0[3] > 0
        assert abs(np.angle(np.exp(1j * (sc.x0[2] - np.arctan2(tangent[1], tangent[0]))))) < 0.5


# ----------------------------------------------------------------------------- the checker


@pytest.fixture(scope="module")
def clean_run() -> tuple[campaign.CampaignScenario, fc.Result]:
    """A hand-made campaign scenario: a planar point mass next to a wall, with input limits."""
    system = DoubleIntegrator(dims=2)
    ref = fc.SplineReference([0.0, 1.0, 2.0, 3.0], [[0.0, 0.0], [1.0, 0.0], [2.0, 0.5], [3.0, 1.0]])
    wall = HalfSpace([0.0, 1.0], -0.6)  # y_1 <= 0.6; the reference crosses it
    limits = Box([-4.0, -4.0], [4.0, 4.0])
    cascade = fc.Cascade(
        system,
        [
            fc.OutputTVO(fc.Tracking(ref), [wall], poles=[-3.0, -3.0]),
            fc.InputTVO([limits], gain=30.0),
        ],
    )
    sc = campaign.CampaignScenario(
        index=0,
        system_name="double_integrator",
        system=system,
        cascade=cascade,
        x0=np.array([0.0, 0.0, 1.0, 0.0]),
        t_final=2.0,
        simulation={"method": "cvodes"},
        output_constraints=[wall],
        input_constraints=[limits],
        output_relaxed=False,
        input_relaxed=False,
    )
    result = fc.simulate(cascade, sc.x0, sc.t_final)
    return sc, result


def _copy(result: fc.Result) -> fc.Result:
    return result.truncated(result.times.size)


def test_checker_passes_a_clean_run(clean_run: tuple[Any, fc.Result]) -> None:
    sc, result = clean_run
    problems, relaxed_max = check_result(sc, result)
    assert problems == []
    assert relaxed_max == float("-inf")


def test_checker_catches_an_output_violation(clean_run: tuple[Any, fc.Result]) -> None:
    sc, result = clean_run
    bad = _copy(result)
    bad.states = bad.states.copy()
    bad.states[1500, 1] = 0.61  # past the wall; the stored constraint values are left untouched
    bad.y = bad.y.copy()
    bad.y[1500, 1] = 0.61
    problems, _ = check_result(sc, bad)
    assert any("output constraint HalfSpace" in p and "t = 1.5000 s" in p for p in problems)


def test_checker_catches_an_input_violation(clean_run: tuple[Any, fc.Result]) -> None:
    sc, result = clean_run
    bad = _copy(result)
    bad.u = bad.u.copy()
    bad.u[700, 0] = -4.0
    problems, _ = check_result(sc, bad)
    assert any("input constraint Box" in p and ">= 0" in p for p in problems)


def test_checker_catches_inconsistent_outputs(clean_run: tuple[Any, fc.Result]) -> None:
    sc, result = clean_run
    bad = _copy(result)
    bad.y = bad.y + 1e-3
    problems, _ = check_result(sc, bad)
    assert any("differs from the flat output" in p for p in problems)


def test_checker_catches_a_short_or_non_finite_run(clean_run: tuple[Any, fc.Result]) -> None:
    sc, result = clean_run
    problems, _ = check_result(sc, result.truncated(1000))
    assert any(p.startswith("incomplete run") for p in problems)
    bad = _copy(result)
    bad.u = bad.u.copy()
    bad.u[10, 1] = np.nan
    problems, _ = check_result(sc, bad)
    assert "non-finite u" in problems


def test_checker_catches_a_singular_state_and_a_state_limit(
    clean_run: tuple[Any, fc.Result],
) -> None:
    sc, result = clean_run

    class Pretend(DoubleIntegrator):
        def regular(self, x: Any) -> Any:  # pretend p_0 > -1 is the regular region
            return x[0] + 1.0

    system = Pretend(dims=2)
    bad = _copy(result)
    bad.states = bad.states.copy()
    bad.states[900:, 0] = -2.0
    bad.y = bad.y.copy()
    bad.y[900:, 0] = -2.0
    problems, _ = check_result(replace(sc, system=system), bad)
    assert any("singular state at t = 0.9000 s" in p for p in problems)

    top = float(np.max(result.states[:, 2]))

    def speed_cap(x: np.ndarray, t: np.ndarray) -> np.ndarray:
        return (x[:, 2] - (top - 0.01))[:, None]  # v_0 <= a cap the run exceeds

    problems, _ = check_result(replace(sc, state_limits=[(speed_cap, "speed limit")]), result)
    assert any(p.startswith("speed limit exceeded by 0.01") for p in problems)
    capped = replace(sc, state_limits=[(lambda x, t: (x[:, 2] - 10.0)[:, None], "speed limit")])
    assert check_result(capped, result)[0] == []


def test_checker_attributes_a_state_limit_breach_to_a_reported_relaxed_input(
    clean_run: tuple[Any, fc.Result],
) -> None:
    """A CBF input constraint keeps the state limit: under an exact input barrier a breach is a
    silent violation; under a relaxed one it is explained only if the input constraints went
    positive (and ``max_violation()`` says so)."""
    sc, result = clean_run
    top = float(np.max(result.states[:, 2]))
    limit = [(lambda x, t: (x[:, 2] - (top - 0.01))[:, None], "speed limit")]
    strict = replace(sc, state_limits=limit)
    assert any(p.startswith("speed limit exceeded") for p in check_result(strict, result)[0])
    relaxed = replace(sc, state_limits=limit, input_relaxed=True)
    # Relaxed, but the input constraints stayed negative: the breach is still unexplained.
    assert any(p.startswith("speed limit exceeded") for p in check_result(relaxed, result)[0])
    crossed = _copy(result)
    crossed.u = crossed.u.copy()
    crossed.u[700, 0] = 4.01  # Box.upper[0] exceeded by 0.01 ...
    crossed.input_constraints = crossed.input_constraints.copy()
    crossed.input_constraints[700, 2] = 0.01  # ... and reported
    problems, relaxed_max = check_result(relaxed, crossed)
    assert problems == [] and relaxed_max == pytest.approx(0.01)


def test_checker_demands_honest_reporting_of_relaxed_constraints(
    clean_run: tuple[Any, fc.Result],
) -> None:
    sc, result = clean_run
    relaxed = replace(sc, output_relaxed=True)
    bad = _copy(result)
    bad.states, bad.y = bad.states.copy(), bad.y.copy()
    bad.states[1200, 1] = bad.y[1200, 1] = 0.62  # a relaxed wall exceeded by 0.02 ...
    problems, relaxed_max = check_result(relaxed, bad)
    assert relaxed_max == pytest.approx(0.02)
    # ... but the stored constraint values (what max_violation() reads) do not show it.
    assert any("under-reports" in p for p in problems)
    honest = _copy(bad)
    honest.output_constraints = honest.output_constraints.copy()
    honest.output_constraints[1200, 0] = 0.02
    assert check_result(relaxed, honest)[0] == []


# ----------------------------------------------------------------------------- plug-in hooks


def test_each_plugin_draws_its_own_part_and_binds_its_state_limits(
    drawn: list[campaign.CampaignScenario],
) -> None:
    """The core knows no plug-in: the systems' ``campaign_draw`` hooks give the start, reference
    and input limits; a state limit is bound to its plant's labels (no fallback index)."""
    from flatctl.scenario.draws import CampaignDraw

    for name in campaign.campaign_systems():
        part = fc.registry.plugin_class("flatctl.systems", name).campaign_draw(
            np.random.default_rng([0, 1]), 2.0
        )
        assert isinstance(part, CampaignDraw)
        assert part.x0.shape == (part.system.n_states,)
    limits = [c for sc in drawn for c in sc.input_constraints if getattr(c, "uses_state", False)]
    assert limits, "no speed or thrust limit drawn"
    assert all(c.bound for c in limits)
    for sc in drawn:  # the state-limit checks come from the constraints themselves
        assert len(sc.state_limits) == sum(
            c.state_limits(np.zeros(sc.system.n_states), 0.0) is not None
            for c in sc.input_constraints
        )


def test_a_system_without_a_hook_is_not_drawn(monkeypatch: pytest.MonkeyPatch) -> None:
    real = campaign.generate.plugin_class

    class Plain:  # a registered system that offers no campaign_draw
        pass

    def fake(group: str, name: str) -> Any:
        return Plain if name == "wmr" else real(group, name)

    monkeypatch.setattr(campaign.generate, "plugin_class", fake)
    assert campaign.campaign_systems() == ["double_integrator", "planar_quadrotor"]


def test_state_limits_select_by_label() -> None:
    from flatctl.constraints import SpeedLimit, ThrustLimit

    robot, quad = fc.load_system("wmr"), fc.load_system("planar_quadrotor")
    limit = robot.speed_limit(s_max=1.2, gain=5.0)
    assert (limit.speed_index, limit.accel_index) == (3, 0)
    assert float(limit([0.5, 0.0], 0.0, [0.0, 0.0, 0.0, 1.0])) == pytest.approx(-0.5)
    thrust = quad.thrust_limit(1.0, 20.0, 4.0)
    assert (thrust.thrust_index, thrust.thrust_rate_index, thrust.input_index) == (6, 7, 0)
    # Another robot's labels: a point mass whose speed is v0, driven by a0.
    point = DoubleIntegrator(dims=1)
    on_point = SpeedLimit(s_max=2.0, gain=1.0, state="v0", input="a0").bind(point)
    assert (on_point.speed_index, on_point.accel_index) == (1, 0)
    with pytest.raises(fc.ConfigurationError, match=r"no state labelled 's' \(its states: p0, v0"):
        SpeedLimit(s_max=1.0).bind(point)
    with pytest.raises(fc.ConfigurationError, match="must be different states"):
        ThrustLimit(1.0, 2.0, 1.0, state="T", rate="T")
    with pytest.warns(fc.FlatctlWarning, match="not bound to a system"):
        SpeedLimit(s_max=1.0)([0.0, 0.0], 0.0, [0.0, 0.0, 0.0, 1.0])


# ----------------------------------------------------------------------------- against the NMPC


def _wall_scenario(speed: float, wall: float, a_max: float) -> campaign.CampaignScenario:
    """A point mass on a line at 0 m moving at ``speed`` towards a wall ``p <= wall`` with
    ``|a| <= a_max``; its reference runs through the wall."""
    system = DoubleIntegrator(dims=1)
    ref = fc.SplineReference([0.0, 0.5, 1.0, 1.5], [[0.0], [0.5 * speed], [speed], [1.5 * speed]])
    halfspace = HalfSpace([1.0], -wall)
    box = Box([-a_max], [a_max])
    cascade = fc.Cascade(
        system,
        [
            fc.OutputTVO(fc.Tracking(ref), [halfspace], poles=[-3.0, -3.0]),
            fc.InputTVO([box], gain=30.0),
        ],
    )
    return campaign.CampaignScenario(
        index=0,
        system_name="double_integrator",
        system=system,
        cascade=cascade,
        x0=np.array([0.0, speed]),
        t_final=1.0,
        simulation={"method": "cvodes"},
        output_constraints=[halfspace],
        input_constraints=[box],
        output_relaxed=False,
        input_relaxed=False,
    )


FAILED = {"status": "error", "error": "ConstraintViolation"}


def test_an_infeasible_wall_is_classified_infeasible() -> None:
    """At 2 m/s, 0.3 m from the wall, with 1 m/s^2 of braking: the stopping distance is 2 m."""
    from flatctl.studies.feasibility import certificate, classify, run_nmpc

    sc = _wall_scenario(speed=2.0, wall=0.3, a_max=1.0)
    proof = certificate(sc)
    assert proof is not None and "full braking" in proof and "t = 0.1" in proof
    nmpc, _ = run_nmpc(sc)
    assert nmpc["status"] != "ok" or nmpc["max_violation"] > 1e-3  # the NMPC loses it too
    assert classify(FAILED, nmpc, proof) == "infeasible"
    assert classify(FAILED, nmpc, None) in ("infeasible", "unclassified")


def test_a_feasible_wall_is_classified_feasible() -> None:
    """At 0.5 m/s, 1 m from the wall, with 4 m/s^2 of braking: 3 cm suffice."""
    from flatctl.studies.feasibility import certificate, classify, run_nmpc

    sc = _wall_scenario(speed=0.5, wall=1.0, a_max=4.0)
    assert certificate(sc) is None
    nmpc, result = run_nmpc(sc)
    assert nmpc["status"] == "ok" and nmpc["max_violation"] <= 1e-3, nmpc
    assert result.times[-1] == pytest.approx(1.0)
    assert classify(FAILED, nmpc, None) == "feasible"
    assert classify({"status": "ok"}, nmpc, None) is None  # only failures are classified
    assert classify(FAILED, {"status": "error", "error": "IntegrationError"}, None) == (
        "unclassified"
    )


def test_the_nmpc_sees_the_reference_continued_past_its_last_knot() -> None:
    """A generated reference ends before the NMPC's last horizon: held, it would make it brake."""
    import warnings

    from flatctl.studies.feasibility import nmpc_settings, run_nmpc

    sc = campaign.generate_scenario(0, 0)
    reference = sc.cascade.layers[0].cost.reference
    options = nmpc_settings(sc.system_name)
    reach = sc.t_final + options["horizon"] * options["dt"]
    assert reference.end_time < reach  # the case the continuation is for
    with warnings.catch_warnings():
        warnings.simplefilter("error", fc.HorizonWarning)
        record, result = run_nmpc(sc)
    assert record["status"] == "ok", record
    # the RMSE is against the run's own reference: the continuation only starts after it
    times = np.asarray(result.times)
    errors = np.asarray(result.y) - reference.numeric(times)
    assert record["rmse"] == pytest.approx(float(np.sqrt(np.mean(np.sum(errors**2, axis=1)))))


def test_campaign_against_nmpc_report_fields(tmp_path: Path) -> None:
    out = tmp_path / "against.json"
    args = ["campaign", "--n", "3", "--seed", "0", "--workers", "1", "--against-nmpc"]
    code = main([*args, "--nmpc-on", "failures", "--json", str(out)])
    report = json.loads(out.read_text())
    assert code == 0
    _assert_schema(report, 3)
    for key in ("failures_feasible", "failures_infeasible", "rmse_ratio_median", "rmse_ratio_p90"):
        assert key in report
    assert report["failures_feasible"] + report["failures_infeasible"] + report[
        "failures_unclassified"
    ] == sum(report["errors"].values())


# ----------------------------------------------------------------------------- the big one


@pytest.mark.slow
def test_campaign_of_ten_thousand_runs_has_no_silent_violation(tmp_path: Path) -> None:
    out = tmp_path / "campaign_10000.json"
    code = main(["campaign", "--n", "10000", "--seed", "0", "--json", str(out)])  # every core
    report = json.loads(out.read_text())
    _assert_schema(report, 10000)
    assert report["violations"] == 0, report["violation_details"][:5]
    assert report["unexpected"] == [], report["unexpected"][:5]
    assert code == 0


@settings(max_examples=10, deadline=None)
@given(
    mass=st.floats(0.5, 2.0),
    thrust_rate=st.floats(-40.0, 5.0),
    upper=st.floats(2.0, 40.0),
    t_final=st.floats(0.5, 3.0),
    seed=st.integers(0, 2**16),
)
def test_quadrotor_certificate_is_sound(
    mass: float, thrust_rate: float, upper: float, t_final: float, seed: int
) -> None:
    """A thrust certificate holds for every admissible input: the best case (Tddot at its upper
    bound) and random inputs inside the box all bring the thrust to zero by the stated time; and
    without a certificate the best case keeps it positive."""
    from scipy.integrate import solve_ivp

    from flatctl.constraints import Box
    from flatctl.systems import PlanarQuadrotor

    quad = PlanarQuadrotor(mass=mass)
    hover = mass * quad.gravity
    x0 = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, hover, thrust_rate])
    box = Box(lower=[-upper, -1.0], upper=[upper, 1.0])
    proof = quad.infeasibility_certificate(x0, t_final, [], [box])
    rng = np.random.default_rng(seed)
    knots = np.linspace(0.0, t_final, 20)
    inputs = [np.full(knots.size, upper), rng.uniform(-upper, upper, knots.size)]
    x, u = ca.SX.sym("x", 8), ca.SX.sym("u", 2)
    f = ca.Function("f", [x, u], [quad.dynamics(x, u)])
    for u0 in inputs:

        def rhs(t: float, x: np.ndarray, u0: np.ndarray = u0) -> np.ndarray:
            return np.asarray(f(x, [np.interp(t, knots, u0), 0.0]), float).reshape(-1)

        grid = np.linspace(0.0, t_final, round(t_final / 1e-3) + 1)
        sol = solve_ivp(rhs, (0.0, t_final), x0, t_eval=grid, max_step=1e-2, rtol=1e-9, atol=1e-9)
        thrust = sol.y[6]
        if proof is not None:
            when = float(proof.split("t = ")[1].split(" s")[0])
            reached = sol.t[np.argmax(thrust <= 1e-6)] if np.any(thrust <= 1e-6) else np.inf
            assert reached <= when + 2e-3, (proof, reached)
        elif u0 is inputs[0]:
            assert thrust.min() > -1e-6  # not proven: the best input keeps the thrust up


# ----------------------------------------------------------------------------- tunings


@pytest.mark.parametrize("index", [0, 3, 7])
def test_the_defaults_tuning_poses_the_same_problem_untuned(index: int) -> None:
    drawn_sc = generate_scenario(5, index)
    plain = generate_scenario(5, index, tuning="defaults")
    assert plain.system_name == drawn_sc.system_name and plain.t_final == drawn_sc.t_final
    np.testing.assert_array_equal(plain.x0, drawn_sc.x0)
    a, b = (sc.cascade.layers[0].cost for sc in (drawn_sc, plain))
    np.testing.assert_array_equal(a.reference.points, b.reference.points)
    np.testing.assert_array_equal(a.weight, b.weight)
    for cons in ("output_constraints", "input_constraints"):
        assert [type(c) for c in getattr(plain, cons)] == [type(c) for c in getattr(drawn_sc, cons)]
    out = plain.cascade.layers[0]
    assert out.poles is None and out.barrier is None  # derived at setup, from the robot
    assert drawn_sc.cascade.layers[0].poles is not None
    assert plain.simulation == {} and plain.description["tuning"] == "defaults"
    with pytest.raises(fc.ConfigurationError, match="tuning must be one of"):
        generate_scenario(5, index, tuning="hand")


def test_nmpc_records_are_reused_by_a_campaign_of_the_same_seed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from flatctl.studies import feasibility

    records = tmp_path / "drawn.jsonl"
    first = campaign.run_campaign(2, 4, against_nmpc="all", records=records)
    earlier = campaign.nmpc_records_of(records, 4)
    assert sorted(earlier) == [0, 1]

    def no_nmpc(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("the NMPC ran again")

    monkeypatch.setattr(feasibility, "run_nmpc", no_nmpc)
    again = tmp_path / "defaults.jsonl"
    second = campaign.run_campaign(
        2, 4, against_nmpc="all", records=again, tuning="defaults", nmpc_from=records
    )
    assert second["tuning"] == "defaults" and first["tuning"] == "drawn"
    reused = [json.loads(line) for line in again.read_text().splitlines()]
    for record in reused:
        assert record["nmpc"]["reused"] is True and record["tuning"] == "defaults"
        assert record["nmpc"]["rmse"] == earlier[record["index"]]["rmse"]
    with pytest.raises(fc.ConfigurationError, match="of another seed"):
        campaign.nmpc_records_of(records, 1)  # seed 1 draws a quadrotor as run 0
