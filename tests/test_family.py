"""Scenario families: draws are reproducible by seed, differ across indices, change what the
[family] table says and nothing else, and ``compare --family`` writes the promised JSON."""

from __future__ import annotations

import json
import pickle
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import flatctl as fc
from flatctl.cli import main
from flatctl.studies.family import (
    DrawTask,
    draw_data,
    draw_scenario,
    family_tasks,
    run_family,
    run_tasks,
    summarize,
)

KEYS = {
    "draws",
    "ictvo_failures",
    "nmpc_failures",
    "ictvo_failures_where_nmpc_feasible",
    "rmse_ratio_median",
    "rmse_ratio_p90",
    "ratio_wall",
    "cbf_qp_failures",
    "cbf_qp_infeasible_qp",
    "cbf_qp_failures_where_nmpc_feasible",
    "cbf_qp_rmse_ratio_median",
    "cbf_qp_rmse_ratio_p90",
    "ictvo_wall_s_median",
    "nmpc_wall_s_median",
    "cbf_qp_wall_s_median",
    "per_draw",
}
BUNDLED = ("wmr_paper", "double_integrator", "planar_quadrotor")


def _text(name: str) -> str:
    return fc.bundled_scenario(name).read_text()


def _short(name: str, t_final: float) -> str:
    text = re.sub(r"(?m)^t_final\s*=.*$", f"t_final = {t_final}", _text(name))
    return text.replace("jit = true", "jit = false")


@settings(max_examples=5)
@given(name=st.sampled_from(BUNDLED), seed=st.integers(0, 2**31), index=st.integers(0, 1000))
def test_a_draw_is_a_function_of_scenario_seed_and_index(name: str, seed: int, index: int) -> None:
    data = tomllib.loads(_text(name))
    first, drawn = draw_data(data, seed, index)
    again, drawn_again = draw_data(tomllib.loads(_text(name)), seed, index)
    assert first == again and drawn == drawn_again
    other, _ = draw_data(data, seed, index + 1)
    assert other != first
    reseeded, _ = draw_data(data, seed + 1, index)
    assert reseeded != first
    assert "family" not in first and "family" in data  # the base tables are left as they were


def test_every_bundled_scenario_has_a_family_and_its_draws_build() -> None:
    for name in BUNDLED:
        data = tomllib.loads(_text(name))
        assert data.get("family"), name
        scenario = draw_scenario(_text(name), 0, 0)
        assert scenario.data["drawn"]["attempts"] >= 1


def test_the_wmr_family_moves_what_it_says() -> None:
    data = tomllib.loads(_text("wmr_paper"))
    base_points = np.asarray(data["reference"]["points"])
    for index in range(8):
        tables, drawn = draw_data(data, 7, index)
        points = np.asarray(tables["reference"]["points"])
        np.testing.assert_array_equal(points[0], base_points[0])  # the start stays on it
        assert np.all(np.linalg.norm(points - base_points, axis=1) <= 0.35 + 1e-12)
        (wall,) = tables["output_layer"]["constraints"]
        normal = np.asarray(wall["normal"])
        cos = normal @ [1.0, 2.0] / (np.linalg.norm(normal) * np.sqrt(5.0))
        angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
        assert angle == pytest.approx(abs(drawn["normal_rotation_deg"][0]), abs=1e-9)
        assert angle <= 20.0 and 0.5 <= drawn["speed_scale"] <= 1.5
        assert np.linalg.norm(normal) == pytest.approx(np.sqrt(5.0))
        # the same limits and start
        assert tables["input_layer"] == data["input_layer"]
        assert tables["initial"] == data["initial"]


def test_a_draw_turns_the_wall_about_where_the_reference_meets_it() -> None:
    # the pivot is on both the base and the turned boundary at the meeting time
    text = (
        _text("wmr_paper")
        .replace("speed_scale = [0.5, 1.5]\n", "")
        .replace("waypoint_jitter = 0.35\n", "")
    )
    data = tomllib.loads(text)
    base = fc.scenario.build_scenario({k: v for k, v in data.items() if k != "family"})
    tables, _ = draw_data(data, 0, 3)
    turned = fc.scenario.build_scenario(tables)
    times = np.linspace(0.0, base.t_final, 201)
    ref = base.cost.reference.numeric(times)
    f = np.array([float(base.output_constraints[0](r, t)) for r, t in zip(ref, times, strict=True)])
    i = int(np.argmin(np.abs(f)))
    pivot = ref[i] - f[i] * np.array([1.0, 2.0]) / 5.0
    assert float(turned.output_constraints[0](pivot, times[i])) == pytest.approx(0.0, abs=1e-9)


def test_bad_family_tables_are_refused() -> None:
    text = _text("wmr_paper")
    with pytest.raises(fc.ScenarioError, match=r"family\.speed_scale"):
        family_tasks(text.replace("speed_scale = [0.5, 1.5]", "speed_scale = [2.0, 1.0]"), 2)
    with pytest.raises(fc.ScenarioError, match="no state 'speed'"):
        draw_data(tomllib.loads(text + "start_jitter = { speed = 0.1 }\n"), 0, 0)
    with pytest.raises(fc.ScenarioError, match="unknown field"):
        fc.scenario.parse_scenario(text + "jitter = 0.1\n")
    with pytest.raises(fc.ScenarioError, match="no \\[family\\] table"):
        family_tasks(text[: text.index("[family]")], 2)


def test_a_draw_task_is_picklable_and_its_record_is_json() -> None:
    task = family_tasks(_short("double_integrator", 0.3), 1, seed=4)[0]
    assert pickle.loads(pickle.dumps(task)) == task
    assert isinstance(task, DrawTask)
    records = run_tasks([task], executor=map)  # a map-like executor gives the same records
    assert json.loads(json.dumps(records, allow_nan=False))[0]["index"] == 0
    assert records[0]["ictvo"]["completed"] and records[0]["nmpc"]["completed"]


def test_summary_counts_failures_honestly() -> None:
    ok = {"completed": True, "rmse": 1.0, "max_violation": -0.1, "wall_s": 0.01}
    lost = {"completed": False, "error": "ConstraintViolation: lost", "error_time": 4.6}
    records = [
        {
            "ictvo": dict(ok, rmse=1.2),
            "nmpc": ok,
            "rmse_ratio": 1.2,
            "ictvo_failed_where_nmpc_feasible": False,
        },
        {"ictvo": lost, "nmpc": ok, "rmse_ratio": None, "ictvo_failed_where_nmpc_feasible": True},
        {
            "ictvo": lost,
            "nmpc": lost,
            "rmse_ratio": None,
            "ictvo_failed_where_nmpc_feasible": False,
        },
        {"error": "ScenarioError: no start inside"},
    ]
    s = summarize(records)
    assert (s["draws"], s["ictvo_failures"], s["nmpc_failures"]) == (4, 3, 2)
    assert s["ictvo_failures_where_nmpc_feasible"] == 1
    assert s["rmse_ratio_median"] == pytest.approx(1.2) and s["ratio_wall"] == pytest.approx(1.0)


def test_compare_family_writes_the_promised_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scenario = tmp_path / "wmr_short.toml"
    scenario.write_text(_short("wmr_paper", 0.5))
    target = tmp_path / "family.json"
    args = ["compare", str(scenario), "--family", "2", "--seed", "5", "--json", str(target)]
    assert main(args) == 0
    payload = json.loads(target.read_text())
    assert set(payload) == KEYS
    assert payload["draws"] == 2 and len(payload["per_draw"]) == 2
    assert [r["index"] for r in payload["per_draw"]] == [0, 1]
    counts = ("ictvo_failures", "nmpc_failures", "ictvo_failures_where_nmpc_feasible")
    assert all(isinstance(payload[k], int) for k in counts)
    for record in payload["per_draw"]:
        assert record["seed"] == 5 and {"ictvo", "nmpc", "drawn", "rmse_ratio"} <= set(record)
        assert {"cbf_qp", "cbf_qp_feasible", "cbf_qp_rmse_ratio"} <= set(record)
        cbf = record["cbf_qp"]
        if record["cbf_qp_feasible"] and record["nmpc"]["completed"]:
            assert record["cbf_qp_rmse_ratio"] == pytest.approx(
                cbf["rmse"] / record["nmpc"]["rmse"]
            )
    feasible = [r for r in payload["per_draw"] if r["cbf_qp_feasible"]]
    assert payload["cbf_qp_failures"] == 2 - len(feasible)
    out = capsys.readouterr().out
    assert "IC-TVO failures where the NMPC completed within 1e-3 of every constraint" in out
    assert "CBF-QP failures:" in out and "RMSE ratio CBF-QP / NMPC" in out
    assert main(["compare", str(scenario), "--family", "0"]) == 2


def test_the_sweep_executor_gives_the_same_records() -> None:
    # flatctl.sweep with one worker (this process) and the serial loop: the same draws and outcomes
    text = _short("double_integrator", 0.2)
    timing = {"wall_s", "elapsed_s"}

    def untimed(records: list) -> list:
        return [
            {
                k: (
                    {kk: vv for kk, vv in v.items() if kk not in timing}
                    if isinstance(v, dict)
                    else v
                )
                for k, v in r.items()
            }
            for r in records
        ]

    serial = run_family(text, 2, seed=3)["per_draw"]
    swept = run_family(text, 2, seed=3, workers=1)["per_draw"]
    assert untimed(swept) == untimed(serial)
