"""``flatctl campaign --fleet``: records, resume, the exit status and the independent check."""

from __future__ import annotations

import dataclasses
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

import flatctl as fc
from flatctl.cli import main
from flatctl.scenario.fleet import FleetProblem, swap_references
from flatctl.studies.campaign import check_fleet, generate_fleet, simulate_fleet
from flatctl.systems import DoubleIntegrator


def test_fleet_campaign_writes_records_resumes_and_reports(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    records, report = tmp_path / "fleet.jsonl", tmp_path / "fleet.json"
    argv = ["campaign", "--fleet", "--n", "1", "--seed", "5", "--workers", "1"]
    argv += ["--records", str(records), "--json", str(report)]
    assert main(argv) == 0
    first = json.loads(report.read_text())
    lines = records.read_text().splitlines()
    assert len(lines) == 1 and json.loads(lines[0])["index"] == 0
    assert first["kind"] == "fleet" and first["runs"] == 1 and first["violations"] == 0
    assert first["command"].startswith("flatctl campaign --fleet --n 1 --seed 5")
    out = capsys.readouterr().out
    assert "fleet campaign: 1 runs" in out and "silent violations: 0" in out
    # resumed: nothing left to run, the same record and counts
    assert main([*argv, "--resume"]) == 0
    assert records.read_text().splitlines() == lines
    again = json.loads(report.read_text())
    assert {k: again[k] for k in ("runs", "ok", "errors", "violations")} == {
        k: first[k] for k in ("runs", "ok", "errors", "violations")
    }


def test_fleet_campaign_refuses_the_nmpc_and_a_stray_tuning(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["campaign", "--fleet", "--n", "1", "--against-nmpc"]) == 2
    assert "--against-nmpc is not available with --fleet" in capsys.readouterr().err
    assert main(["campaign", "--n", "1", "--tuning", "wmr"]) == 2
    assert "--tuning wmr is for --fleet" in capsys.readouterr().err
    assert main(["campaign", "--fleet", "--n", "1", "--tuning", "drawn"]) == 2
    assert "--tuning is defaults or wmr" in capsys.readouterr().err


def test_fleet_draws_are_reproducible_and_well_posed() -> None:
    a, b = generate_fleet(3, 7), generate_fleet(3, 7)
    assert a.description == b.description and np.array_equal(a.x0, b.x0)
    problem = a.problem
    times = np.linspace(0.0, problem.t_final, 201)
    refs = np.stack([r.numeric(times) for r in problem.references])
    for i in range(len(refs)):
        for j in range(i + 1, len(refs)):
            assert np.linalg.norm(refs[i] - refs[j], axis=1).min() >= 0.5 * problem.distance
    for disc in problem._discs(0, "position"):
        centre = np.stack([disc.center.numeric(t) for t in times])
        radius = float(disc.radius.numeric(0.0)[0])
        assert np.linalg.norm(refs - centre[None], axis=2).min() >= 0.5 * radius + 0.1 - 1e-9


def test_the_check_finds_a_distance_the_run_did_not_keep() -> None:
    """The independent check reads the true distances: the same run against a larger limit
    than its cascades kept is a silent violation, named with its time."""
    refs = swap_references([[-1.5, 0.0], [1.5, 0.0]], [[1.5, 0.0], [-1.5, 0.0]], 2.0, bend=0.4)
    problem = FleetProblem(
        [DoubleIntegrator(), DoubleIntegrator()],
        refs,
        0.3,
        2.0,
        input_lower=[-4.0, -4.0],
        input_upper=[4.0, 4.0],
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fc.FlatctlWarning)
        runs, names = simulate_fleet(
            problem, problem.initial_state(), "centralized", {"method": "rk4", "dt": 2e-3}
        )
    problems, metrics = check_fleet(problem, runs, names)
    assert problems == [] and metrics["min_separation_margin"] > 0
    wider = dataclasses.replace(problem, distance=metrics["min_separation_margin"] + 0.35)
    problems, _ = check_fleet(wider, runs, names)
    assert len(problems) == 1
    assert problems[0].startswith("smallest pairwise distance - d = -0.05")
    assert "t = " in problems[0]
