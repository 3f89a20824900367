"""``flatctl compare`` and ``flatctl bench --quick`` write valid JSON with the promised keys."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

import flatctl as fc
from flatctl.cli import main

PAIR_KEYS = {"rmse", "max_violation", "wall_s"}
NMPC_KEYS = PAIR_KEYS | {"per_step_ms", "failures"}
CBF_KEYS = PAIR_KEYS | {"completed", "feasible", "per_step_ms", "failures", "rmse_ratio_nmpc"}
CASE_KEYS = {"name", "ictvo_wall_s", "nmpc_wall_s", "ratio"}


@pytest.fixture(scope="module")
def short_scenario(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The paper's scenario cut to 0.6 s, without JIT compilation."""
    text = fc.bundled_scenario("wmr_paper").read_text()
    text, count = re.subn(r"(?m)^t_final\s*=.*$", "t_final = 0.6", text)
    assert count == 1
    text = re.sub(r"(?m)^jit\s*=.*$", "jit = false", text)
    path = tmp_path_factory.mktemp("scenario") / "wmr_short.toml"
    path.write_text(text)
    return path


def test_compare_writes_json_table_and_figures(
    short_scenario: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, target = tmp_path / "figs", tmp_path / "compare.json"
    code = main(
        ["compare", str(short_scenario), "--json", str(target), "--out", str(out), "--repeats", "1"]
    )
    assert code == 0
    payload = json.loads(target.read_text())
    assert set(payload) == {"scenario", "ictvo", "nmpc", "ratio_wall", "cbf_qp"}
    assert payload["scenario"] == "wmr_paper"
    assert set(payload["ictvo"]) == PAIR_KEYS
    assert set(payload["nmpc"]) == NMPC_KEYS
    assert isinstance(payload["nmpc"]["failures"], int) and payload["nmpc"]["failures"] == 0
    for side in ("ictvo", "nmpc"):
        assert payload[side]["wall_s"] > 0 and math.isfinite(payload[side]["rmse"])
    assert payload["ratio_wall"] == pytest.approx(
        payload["nmpc"]["wall_s"] / payload["ictvo"]["wall_s"]
    )
    assert sorted(p.name for p in out.iterdir()) == [
        "wmr_paper_compare_inputs.png",
        "wmr_paper_compare_outputs.png",
        "wmr_paper_compare_trajectory.png",
    ]
    # the CBF-QP baseline beside the NMPC: its record round-trips through the JSON file
    cbf = payload["cbf_qp"]
    assert cbf["completed"] and cbf["feasible"] and set(cbf) == CBF_KEYS
    assert isinstance(cbf["failures"], int) and cbf["wall_s"] > 0
    assert cbf["rmse_ratio_nmpc"] == pytest.approx(cbf["rmse"] / payload["nmpc"]["rmse"])
    table = capsys.readouterr().out
    assert "RMSE (m)" in table and "wall-time ratio NMPC / IC-TVO" in table
    assert f"RMSE ratio CBF-QP / NMPC: {cbf['rmse_ratio_nmpc']:.3f}" in table
    ratio = payload["ictvo"]["rmse"] / payload["nmpc"]["rmse"]
    assert f"RMSE ratio IC-TVO / NMPC: {ratio:.3f} ({100 * (ratio - 1):+.1f} %)" in table


def test_compare_refuses_zero_repeats(
    short_scenario: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["compare", str(short_scenario), "--repeats", "0"]) == 2
    assert "--repeats must be >= 1" in capsys.readouterr().err


def test_bench_quick_writes_every_case(tmp_path: Path) -> None:
    target = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--json", str(target)]) == 0
    payload = json.loads(target.read_text())
    assert set(payload) == {"cases"}
    names = [case["name"] for case in payload["cases"]]
    assert names[:3] == ["wmr_paper", "double_integrator", "planar_quadrotor"]
    assert {"wmr_constraints_1", "wmr_constraints_10", "wmr_batch_2"} <= set(names)
    assert sum(name.startswith("wmr_horizon_") for name in names) == 2
    sweeps = [case for case in payload["cases"] if "ictvo_sweep_wall_s" in case]
    assert [case["name"] for case in sweeps] == ["wmr_fleet_2_sweep_1w"]
    for case in sweeps:  # the fleet as independent runs on the sweep executor
        assert "error" not in case and case["failed"] == 0 and case["max_violation"] < 0, case
    for case in payload["cases"]:
        if case in sweeps:
            continue
        assert set(case) >= CASE_KEYS, case
        # every case must run: an errored or skipped case fails the test, with its message
        assert "error" not in case and "skipped" not in case, case
        assert case["ictvo_wall_s"] > 0 and math.isfinite(case["ictvo_rmse"]), case
        assert case["ictvo_max_violation"] < 0, case
        if case["nmpc_wall_s"] is not None:
            assert case["ratio"] == pytest.approx(case["nmpc_wall_s"] / case["ictvo_wall_s"])
        # min <= median of the same timed runs; the integrator's counts of a CVODES run
        assert 0 < case["ictvo_wall_min_s"] <= case["ictvo_wall_s"], case
        if not case["name"].startswith(("wmr_batch", "fleet_coupled")):  # sums of many runs
            assert case["ictvo_steps"] > 0 and case["ictvo_rhs"] >= case["ictvo_steps"], case
    wmr = payload["cases"][0]
    assert wmr["eval_median_us"] >= wmr["eval_us"] > 0
    assert wmr["update_us"] >= wmr["update_min_us"] > 0
    assert wmr["nmpc_failures"] == 0


@pytest.mark.parametrize("count", [1, 10])
def test_a_constraint_case_keeps_its_walls_over_the_whole_run(count: int) -> None:
    """The bench's constraint-count case over the scenario's full length (the quick bench cuts
    its runs to 0.5 s, before the paper's wall is met at about 4 s): it completes, every wall
    kept (a loop whose barrier loses the wall raises ConstraintViolation here)."""
    import tomllib

    from flatctl.studies import bench

    data = tomllib.loads(fc.bundled_scenario("wmr_paper").read_text())
    scenario = bench.constraints_scenario(data, count)
    assert len(scenario.output_constraints) == count
    case = bench.scenario_case(
        f"wmr_constraints_{count}",
        scenario,
        scenario.t_final,
        0,  # the warm-up run only
        "ipopt",
        False,
        with_nmpc=False,
    )
    assert case["ictvo_max_violation"] < 0, case
    assert math.isfinite(case["ictvo_rmse"]) and case["ictvo_steps"] > 0, case


def test_bench_records_an_errored_case_instead_of_hiding_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # a case that raises is recorded with its error and null times (and the test above fails)
    from flatctl.studies import bench

    def broken(*args: object, **kwargs: object) -> None:
        raise fc.IntegrationError("CVODES gave up", time=0.1, state=None)

    def quick_case(name: str, *args: object, **kwargs: object) -> dict:
        return {"name": name, "ictvo_wall_s": 1e-3, "nmpc_wall_s": None, "ratio": None}

    monkeypatch.setattr(bench, "scenario_case", quick_case)  # the other cases: no runs
    monkeypatch.setattr(bench, "batch_case", broken)
    cases = bench.run_bench(quick=True)["cases"]
    (batch,) = [c for c in cases if c["name"] == "wmr_batch_2"]
    assert batch["error"].startswith("IntegrationError: CVODES gave up")
    assert batch["ictvo_wall_s"] is None and batch["ratio"] is None


def test_compare_on_a_fleet_writes_the_fleet_figures_and_ratios(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Two robots of scenarios/fleet_circle.toml, 0.3 s, a short NMPC horizon: the fleet figures
    of both controllers, the margins of both against their limits, and the fleet ratios."""
    text = fc.bundled_scenario("fleet_circle").read_text()
    text, count = re.subn(r"(?m)^robots\s*=.*$", "robots = 2", text)
    assert count == 1
    text, count = re.subn(r"(?m)^horizon\s*=.*$", "horizon = 5", text)
    assert count == 1
    path = tmp_path / "fleet2.toml"
    path.write_text(text)
    out, target = tmp_path / "figs", tmp_path / "compare.json"
    argv = ["compare", str(path), "--json", str(target), "--out", str(out), "--repeats", "1"]
    assert main([*argv, "--t-final", "0.3"]) == 0
    payload = json.loads(target.read_text())
    fleet = payload["fleet"]
    assert fleet["robots"] == 2 and fleet["coupled_pairs"] == 1
    for side in ("ictvo", "nmpc"):
        assert set(fleet[side]) == {"min_separation_margin", "min_clearance_margin", "rmse"}
        assert fleet[side]["min_separation_margin"] > 0 and fleet[side]["min_clearance_margin"] > 0
    assert fleet["rmse_ratio"] == pytest.approx(fleet["ictvo"]["rmse"] / fleet["nmpc"]["rmse"])
    assert sorted(p.name for p in out.iterdir()) == [
        "fleet_circle_compare_fleet_margins.png",
        *(
            f"fleet_circle_compare_{side}_fleet_{kind}.png"
            for side in ("ictvo", "nmpc")
            for kind in ("inputs", "margins", "paths")
        ),
    ]
    table = capsys.readouterr().out
    assert "fleet: 2 robots, 1 coupled pairs" in table
    assert f"ratio {fleet['rmse_ratio']:.2f}" in table
