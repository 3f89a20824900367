"""``flatctl tune``: a 3-trial study on a short scenario resumes (6 trials after a second call),
writes a scenario that loads and runs, and its pieces (box, objective, tables) keep their
promises."""

from __future__ import annotations

import json
import re
import tomllib
import warnings
from pathlib import Path

import numpy as np
import optuna
import pytest
from hand_tunings import hand_scenario
from hypothesis import given, settings
from hypothesis import strategies as st

import flatctl as fc
from flatctl.cli import main
from flatctl.errors import ConfigurationError
from flatctl.layers.hurwitz import hurwitz_coefficients
from flatctl.model.bandwidth import reference_bandwidth
from flatctl.scenario.builder import LAW_KEYS, WINDUP_KEYS, build_scenario
from flatctl.studies.tune import (
    FAIL_RATIO,
    FEASIBLE_FAILURE_PENALTY,
    INPUT_RATE_WEIGHT,
    Scales,
    _box,
    objective,
    scales_of,
    study_name,
    tune,
    tuned_tables,
    tuning_of,
)


def _short(tmp_path: Path) -> Path:
    """The double integrator cut to a 1 s run (two draws of it take a second or two)."""
    text = fc.bundled_scenario("double_integrator").read_text()
    text = re.sub(r"(?m)^t_final\s*=.*$", "t_final = 1.0", text).replace(
        "jit = true", "jit = false"
    )
    path = tmp_path / "short.toml"
    path.write_text(text)
    return path


def _trials(db: Path, name: str) -> list[optuna.trial.FrozenTrial]:
    study = optuna.load_study(study_name=study_name(name, 0, 2), storage=f"sqlite:///{db}")
    return list(study.trials)


def test_tune_runs_resumes_and_writes_a_scenario_that_loads_and_runs(tmp_path: Path) -> None:
    scenario = _short(tmp_path)
    out = tmp_path / "tuned.toml"
    first = tune(scenario, 3, draws=2, out=out, progress=False)
    db = Path(first["storage"])
    assert db == Path(str(out) + ".db") and db.is_file()
    assert first["trials"] == 3 and len(_trials(db, "double_integrator")) == 3
    assert first["nmpc_s"] > 0
    # the second call, through the command line, resumes the study and reuses the NMPC cache
    report = tmp_path / "report.json"
    code = main(
        ["tune", str(scenario), "--trials", "3", "--draws", "2", "--out", str(out), "--json",
         str(report)]
    )  # fmt: skip
    assert code == 0
    second = json.loads(report.read_text())
    trials = _trials(db, "double_integrator")
    assert second["trials"] == 6 and len(trials) == 6
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in trials)
    assert second["nmpc_s"] == 0.0 and second["nmpc"] == first["nmpc"]
    best = min(trials, key=lambda t: t.value)
    assert second["best"]["number"] == best.number
    # the tuned file: the base's tables with the tuned keys replaced, loadable, runnable
    loaded = fc.load_scenario(out)
    data = tomllib.loads(out.read_text())
    base = tomllib.loads(scenario.read_text())
    for section, keys in second["best"]["tuning"].items():
        for key, value in keys.items():
            assert data[section][key] == value
    for section in ("system", "reference", "family", "nmpc", "initial"):
        assert data[section] == base[section]
    assert data["output_layer"]["constraints"] == base["output_layer"]["constraints"]
    assert "poles" not in data["output_layer"]  # replaced by the tuned coefficients
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = fc.simulate(loaded.cascade, loaded.x0, loaded.t_final, **loaded.simulation)
    assert result.max_violation() < 0 and np.isfinite(result.rmse())


def test_an_interrupted_trial_is_marked_failed_and_not_counted(tmp_path: Path) -> None:
    scenario = _short(tmp_path)
    out = tmp_path / "tuned.toml"
    tune(scenario, 1, draws=2, out=out, progress=False)
    db = Path(str(out) + ".db")
    study = optuna.load_study(
        study_name=study_name("double_integrator", 0, 2), storage=f"sqlite:///{db}"
    )
    study.ask()  # a trial left running, as by a call that was killed
    report = tune(scenario, 1, draws=2, out=out, progress=False)
    states = [t.state for t in _trials(db, "double_integrator")]
    assert report["trials"] == 3 and report["complete"] == 2
    assert states.count(optuna.trial.TrialState.FAIL) == 1


def test_cmaes_takes_over_from_tpe_and_resumes(tmp_path: Path) -> None:
    # a tiny study: 2 TPE trials, then CMA-ES from their best; a second call goes on with CMA-ES
    scenario = _short(tmp_path)
    out = tmp_path / "tuned.toml"
    first = tune(scenario, 3, draws=1, out=out, progress=False, sampler="tpe+cmaes", tpe_trials=2)
    db = Path(first["storage"])
    study = optuna.load_study(
        study_name=study_name("double_integrator", 0, 1), storage=f"sqlite:///{db}"
    )
    samplers = [t.user_attrs["sampler"] for t in study.trials]
    assert samplers == ["TPESampler", "TPESampler", "CmaEsSampler"]
    for t in study.trials:  # the input rate is scored wherever the draw completed
        assert (t.user_attrs["input_rate"] is None) == (t.user_attrs["failures"] == 1)
    second = tune(scenario, 1, draws=1, out=out, progress=False, sampler="tpe+cmaes", tpe_trials=2)
    assert second["trials"] == 4 and second["sampler"] == "tpe+cmaes"
    study = optuna.load_study(
        study_name=study_name("double_integrator", 0, 1), storage=f"sqlite:///{db}"
    )
    assert study.trials[-1].user_attrs["sampler"] == "CmaEsSampler"
    with pytest.raises(ConfigurationError, match="sampler must be one of"):
        tune(scenario, 1, draws=1, out=out, sampler="random")


def test_the_box_does_not_depend_on_the_knot_spacing(tmp_path: Path) -> None:
    # the same path at the same speed through knots 0.25 s apart instead of 1 s: the same box
    text = fc.bundled_scenario("double_integrator").read_text()
    base = fc.load_scenario(fc.bundled_scenario("double_integrator"))
    knots = np.arange(0.0, base.t_final + 1e-9, 0.25)
    points = base.cost.reference.numeric(knots)
    fine = re.sub(
        r"(?ms)^\[reference\].*?^degree = 3$",
        "[reference]\ntimes = " + json.dumps(knots.tolist())
        + "\npoints = " + json.dumps(np.round(points, 9).tolist()) + "\ndegree = 3",
        text,
    )  # fmt: skip
    path = tmp_path / "fine.toml"
    path.write_text(fine)
    coarse, dense = scales_of(base), scales_of(fc.load_scenario(path))
    assert len(tomllib.loads(fine)["reference"]["times"]) == knots.size
    assert dense.time == pytest.approx(coarse.time, rel=0.05)
    params = {name: hi for name, _, hi, _ in _box(coarse)}  # the box's fastest corner
    fast = tuning_of(params, dense)["output_layer"]["coefficients"]
    assert fast == pytest.approx(tuning_of(params, coarse)["output_layer"]["coefficients"], 0.1)


def test_the_objective_adds_the_median_input_rate() -> None:
    ok = {"completed": True, "rmse": 0.2, "max_violation": -1e-3, "input_rate_rms": 3.0}
    smooth = dict(ok, input_rate_rms=1.0)
    nm = {"completed": True, "rmse": 0.1, "max_violation": -1e-3}
    plain = objective([ok, ok], [nm, nm])
    assert plain["input_rate"] is None
    rough = objective([ok, ok], [nm, nm], rate_scale=2.0)
    assert rough["input_rate"] == pytest.approx(1.5)
    assert rough["value"] == pytest.approx(plain["value"] + INPUT_RATE_WEIGHT * 1.5)
    assert objective([smooth, smooth], [nm, nm], rate_scale=2.0)["value"] < rough["value"]


def test_tune_refuses_bad_counts_and_a_scenario_without_a_family(tmp_path: Path) -> None:
    scenario = _short(tmp_path)
    with pytest.raises(ConfigurationError, match="trials must be >= 1"):
        tune(scenario, 0, out=tmp_path / "x.toml")
    plain = tmp_path / "plain.toml"
    plain.write_text(scenario.read_text().split("\n[family]\n")[0])
    with pytest.raises(fc.ScenarioError, match="no \\[family\\]"):
        tune(plain, 1, out=tmp_path / "y.toml")
    with pytest.raises(ConfigurationError, match="no scenario file"):
        tune(tmp_path / "missing.toml", 1)


@settings(max_examples=30)
@given(order=st.sampled_from([2, 3, 4]), unit=st.floats(0.0, 1.0), scale=st.floats(0.1, 10.0))
def test_every_point_of_the_box_is_a_valid_tuning(order: int, unit: float, scale: float) -> None:
    scales = Scales(time=scale, constraint=2 * scale, input=3 / scale, order=order)
    params = {
        name: float(np.exp(np.log(lo) + unit * (np.log(hi) - np.log(lo)))) if log
        else lo + unit * (hi - lo)
        for name, lo, hi, log in _box(scales)
    }  # fmt: skip
    tuning = tuning_of(params, scales)
    out, inp = tuning["output_layer"], tuning["input_layer"]
    assert out["c0"] > 0 and out["rate"] > 0 and out["c_max"] >= out["c0"] * 0.999
    assert out["reach"] > 0 and inp["c0"] > 0 and inp["gain"] > 0 and inp["output_weight"] > 0
    # the target system is Hurwitz
    hurwitz_coefficients(order, out.get("poles"), out.get("coefficients"))
    # units: the penalties scale as one over the constraint scale, rates as one over time
    doubled = tuning_of(params, Scales(2 * scale, 4 * scale, 3 / scale, order))
    assert doubled["output_layer"]["rate"] == pytest.approx(out["rate"] / 2, rel=1e-3)
    assert doubled["output_layer"]["c0"] == pytest.approx(out["c0"] / 2, rel=1e-3)
    assert doubled["output_layer"]["reach"] == pytest.approx(out["reach"] * 2, rel=1e-3)


def test_the_objective_counts_failures_where_the_nmpc_kept_every_constraint_as_worst() -> None:
    ok = {"completed": True, "rmse": 0.2, "max_violation": -1e-3}
    nm = {"completed": True, "rmse": 0.1, "max_violation": 5e-4}  # within 1e-3: feasible
    nm_lost = {"completed": True, "rmse": 0.1, "max_violation": 0.01}
    failed = {"completed": False, "error": "ConstraintViolation: lost"}
    clean = objective([ok, ok], [nm, nm])
    assert clean["median"] == pytest.approx(2.0) and clean["failures"] == 0
    assert clean["value"] == pytest.approx(2.0)
    one = objective([ok, failed], [nm, nm])
    assert one["failures_where_nmpc_feasible"] == 1 and one["ratios"][1] == FAIL_RATIO
    other = objective([ok, failed], [nm, nm_lost])
    assert other["failures"] == 1 and other["failures_where_nmpc_feasible"] == 0
    assert one["value"] - other["value"] >= FEASIBLE_FAILURE_PENALTY / 2
    nmpc_failed = objective([ok, ok], [nm, {"completed": False}])
    assert nmpc_failed["ratios"] == [2.0, None] and nmpc_failed["failures"] == 0


def test_tuned_tables_replace_a_schedule_and_poles_and_keep_the_rest() -> None:
    data = tomllib.loads(hand_scenario("wmr_paper").read_text())  # c = "...": an expression
    scales = scales_of(fc.load_scenario(hand_scenario("wmr_paper")))
    sc = fc.load_scenario(hand_scenario("wmr_paper"))
    bandwidth = reference_bandwidth(sc.cost.reference, 0.0, sc.t_final)
    assert scales.order == 2 and scales.time == pytest.approx(1.0 / bandwidth)
    params = {name: lo for name, lo, _, _ in _box(scales)}
    tables = tuned_tables(data, tuning_of(params, scales))
    out = tables["output_layer"]
    assert "c" not in out and {"c0", "rate", "c_max", "reach", "coefficients"} <= set(out)
    assert out["constraints"] == data["output_layer"]["constraints"]
    assert tables["input_layer"]["constraints"] == data["input_layer"]["constraints"]
    assert tables["family"] == data["family"] and "c" in data["output_layer"]  # base unchanged
    build_scenario(tables)  # it builds


@pytest.mark.parametrize("name", ["wmr_paper", "double_integrator", "planar_quadrotor"])
def test_the_bundled_tunings_are_of_the_family_tune_searches(name: str) -> None:
    # Each bundled scenario is its hand-tuned original (tests/data) with only the tuning replaced
    # by a point of tune's search box: the problem and its family are unchanged.
    data = tomllib.loads(fc.bundled_scenario(name).read_text())
    hand = tomllib.loads(hand_scenario(name).read_text())
    out, inp = data["output_layer"], data["input_layer"]
    # order 2: frequency and damping as coefficients; other orders: repeated real poles
    keys = ("c0", "rate", "c_max", "reach", "coefficients" if "coefficients" in out else "poles")
    assert "c" not in out and set(keys) <= set(out)
    assert {"c0", "rate", "gain", "output_weight"} <= set(inp)
    law = tuple(k for k in LAW_KEYS + WINDUP_KEYS if k in out)  # its law (docs/tuning.md)
    # the input layer's options chosen beside the search (docs/tuning.md, the quadrotor)
    options = tuple(k for k in ("receding_band", "regular_braking") if k in inp)
    tuning = {
        "output_layer": {k: out[k] for k in keys + law},
        "input_layer": {k: inp[k] for k in ("c0", "rate", "gain", "output_weight", *options)},
    }
    expected = tuned_tables(hand, tuning)
    for key in ("name", "description"):
        expected[key] = data[key]
    assert data == expected  # the hand scenario's problem and family, only the tuning changed
    assert fc.load_scenario(fc.bundled_scenario(name)).name == name
