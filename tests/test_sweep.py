"""The sweep executor (issue 15): Dask workers, nothing lost, same answers on any worker count.

One local cluster of two worker processes serves the whole module (``cluster`` fixture); the
campaigns are tiny. The tasks the workers run live in ``tests/sweep_tasks.py`` (importable by a
worker process).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import sweep_tasks
from hypothesis import given, settings
from hypothesis import strategies as st

import flatctl as fc
from flatctl.cli import main
from flatctl.errors import ConfigurationError
from flatctl.studies.campaign import campaign_task, campaign_tasks, run_campaign
from flatctl.studies.sweep import RecordFile, iter_records, sweep


@pytest.fixture(scope="module")
def cluster() -> Iterator[str]:
    """A local Dask cluster of 2 single-threaded worker processes; yields its address."""
    import logging

    from distributed import LocalCluster

    with LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",
        silence_logs=logging.ERROR,
    ) as local:
        yield local.scheduler_address


def _without_timing(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Records sorted by key, without the measured wall times (the only field that may differ)."""

    def strip(value: Any) -> Any:
        if isinstance(value, dict):
            return {k: strip(v) for k, v in value.items() if k != "wall_s"}
        return value

    return sorted((strip(r) for r in records), key=lambda r: r["key"])


def test_two_worker_campaign_equals_the_serial_one(cluster: str, tmp_path: Path) -> None:
    tasks = campaign_tasks(6, seed=5)
    serial = sweep(tasks, campaign_task, workers=1, out=tmp_path / "serial.jsonl")
    parallel = sweep(tasks, campaign_task, scheduler=cluster, out=tmp_path / "parallel.jsonl")
    assert _without_timing(serial) == _without_timing(parallel)
    # ... and the files hold the very records the calls returned, one line each.
    for name, records in (("serial", serial), ("parallel", parallel)):
        lines = list(iter_records(tmp_path / f"{name}.jsonl"))
        assert _without_timing(lines) == _without_timing(records)
    assert {r["status"] for r in serial} <= {"ok", "error"}
    assert [r["index"] for r in serial] == list(range(6))  # returned in task order


@pytest.mark.parametrize("batch", [1, 2])
def test_a_worker_killed_mid_task_is_retried_and_its_run_appears_once(
    cluster: str, tmp_path: Path, batch: int
) -> None:
    marker = tmp_path / "killed"
    tasks = [{"x": i, "victim": 2, "marker": str(marker)} for i in range(6)]
    out = tmp_path / "records.jsonl"
    records = sweep(
        tasks, sweep_tasks.dies_once, scheduler=cluster, out=out, retries=3, batch=batch
    )
    assert marker.exists()  # the first attempt of task 2 did kill its worker
    lines = list(iter_records(out))
    assert len(lines) == 6
    assert sorted(r["key"] for r in lines) == sorted({r["key"] for r in lines})
    assert sorted(r["y"] for r in lines) == [i * i for i in range(6)]
    assert all(r["status"] == "ok" for r in records)


def test_an_interrupted_campaign_resumed_gives_the_full_record_set(tmp_path: Path) -> None:
    full, part = tmp_path / "full.jsonl", tmp_path / "part.jsonl"
    args = ["campaign", "--n", "6", "--seed", "2", "--workers", "1"]
    assert main([*args, "--records", str(full)]) == 0
    # An interrupted run: 3 complete lines, then a line cut short by the crash.
    lines = full.read_text().splitlines(keepends=True)
    part.write_text("".join(lines[:3]) + lines[3][: len(lines[3]) // 2])
    report = tmp_path / "report.json"
    code = main([*args, "--records", str(part), "--resume", "--json", str(report)])
    assert code == 0
    assert part.read_text().endswith("\n")
    assert _without_timing(list(iter_records(part))) == _without_timing(list(iter_records(full)))
    assert json.loads(report.read_text())["runs"] == 6


def test_an_interrupted_sweep_keeps_what_it_finished(tmp_path: Path) -> None:
    out = tmp_path / "records.jsonl"
    tasks = [{"x": i} for i in range(5)]

    def stop_after_two(record: dict[str, Any]) -> None:
        if len(list(iter_records(out))) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sweep(tasks, sweep_tasks.square, workers=1, out=out, on_record=stop_after_two)
    assert len(list(iter_records(out))) == 2
    resumed = sweep(tasks, sweep_tasks.square, workers=1, out=out, resume=True)
    assert [r["y"] for r in resumed] == [0, 1, 4, 9, 16]
    assert len(list(iter_records(out))) == 5


def test_a_bad_scheduler_address_fails_at_once_naming_it(
    capsys: pytest.CaptureFixture[str],
) -> None:
    code = main(["campaign", "--n", "2", "--scheduler", "tcp://127.0.0.1:1"])
    err = capsys.readouterr().err
    assert code == 2
    assert "tcp://127.0.0.1:1" in err and "no Dask scheduler reachable" in err
    with pytest.raises(ConfigurationError, match="'nonsense' is not a Dask scheduler address"):
        sweep([{"x": 1}], sweep_tasks.square, scheduler="nonsense")


def test_a_run_that_raises_is_a_record(cluster: str) -> None:
    tasks = [{"x": -1}, {"x": 3}]
    for where in ({"workers": 1}, {"scheduler": cluster}):
        first, second = sweep(tasks, sweep_tasks.square, **where)
        assert first == {
            "key": '{"x":-1}',
            "status": "error",
            "error": "ConfigurationError",
            "flatctl": True,
            "message": "negative x = -1",
        }
        assert second["y"] == 9


def test_python_api_campaign_on_the_cluster(cluster: str) -> None:
    report = run_campaign(3, seed=9, scheduler=cluster)
    assert report["runs"] == 3 and report["workers"] == cluster
    assert report["ok"] + report["violations"] + sum(report["errors"].values()) == 3
    assert report["violations"] == 0
    assert fc.sweep is sweep


def test_output_files_that_are_not_this_sweeps_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "records.jsonl"
    sweep([{"x": 1}], sweep_tasks.square, workers=1, out=out)
    with pytest.raises(ConfigurationError, match="already holds records"):
        sweep([{"x": 1}], sweep_tasks.square, workers=1, out=out)
    with pytest.raises(ConfigurationError, match="records of tasks not in this sweep"):
        sweep([{"x": 2}], sweep_tasks.square, workers=1, out=out, resume=True)
    with pytest.raises(ConfigurationError, match="two tasks have the key"):
        sweep([{"x": 2}, {"x": 2}], sweep_tasks.square, workers=1)
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"key": "a"}\nnot json\n{"key": "b"}\n')
    with pytest.raises(ConfigurationError, match=r"bad.jsonl:2 is not a JSON record"):
        RecordFile(bad, resume=True)
    assert main(["campaign", "--n", "1", "--resume"]) == 2
    assert "--resume needs --records" in capsys.readouterr().err


@settings(max_examples=40, deadline=None)
@given(
    values=st.lists(st.integers(-5, 5), min_size=1, max_size=6, unique=True),
    cut=st.floats(0.0, 1.0),
)
def test_resume_after_a_crash_at_any_byte_gives_the_uninterrupted_file(
    tmp_path_factory: pytest.TempPathFactory, values: list[int], cut: float
) -> None:
    """A crash leaves any prefix of the file (whole lines, maybe a partial last one); a resume
    then produces the same records as a sweep that was never interrupted."""
    folder = tmp_path_factory.mktemp("resume")
    tasks = [{"x": v} for v in values]
    whole = folder / "whole.jsonl"
    expected = sweep(tasks, sweep_tasks.square, workers=1, out=whole)
    data = whole.read_bytes()
    crashed = folder / "crashed.jsonl"
    crashed.write_bytes(data[: int(cut * len(data))])
    resumed = sweep(tasks, sweep_tasks.square, workers=1, out=crashed, resume=True)
    assert resumed == expected
    assert sorted(crashed.read_bytes().splitlines()) == sorted(data.splitlines())


def test_a_local_cluster_prints_its_dashboard(capsys: pytest.CaptureFixture[str]) -> None:
    records = sweep([{"x": i} for i in range(4)], sweep_tasks.square, workers=2, batch=3)
    assert [r["y"] for r in records] == [0, 1, 4, 9]
    err = capsys.readouterr().err
    assert "local cluster of 2 worker processes, dashboard http://" in err


def test_cli_campaign_on_a_scheduler(cluster: str, tmp_path: Path) -> None:
    out = tmp_path / "records.jsonl"
    code = main(
        ["campaign", "--n", "3", "--seed", "4", "--scheduler", cluster, "--records", str(out)]
    )
    assert code == 0
    records = list(iter_records(out))
    assert sorted(r["index"] for r in records) == [0, 1, 2]
    assert all(
        r["key"] == json.dumps({"index": r["index"], "seed": 4}).replace(" ", "") for r in records
    )
