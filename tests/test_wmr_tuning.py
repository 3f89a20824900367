"""The tuning-robustness script (``docs/wmr_tuning.py``) does what it says and reports failures
honestly. It measures a tuning; it does not pin one: the bundled tuning's own numbers are
measured by running the script (docs/tuning.md), not asserted here.
"""

from __future__ import annotations

import importlib.util
import itertools
import re
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

import flatctl as fc

SCRIPT = Path(__file__).resolve().parents[1] / "docs" / "wmr_tuning.py"


def _script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("wmr_tuning", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _short(t_final: float = 0.3) -> str:
    text = fc.bundled_scenario("wmr_paper").read_text()
    return re.sub(r"(?m)^t_final\s*=.*$", f"t_final = {t_final}", text)


def test_the_perturbation_box() -> None:
    tuning = _script()
    runs = tuning.perturbations()
    axes = (tuning.C_SCALES, tuning.POLE_SCALES, tuning.REACH_SCALES, tuning.SHIFTS)
    assert runs == list(itertools.product(*axes)) and len(runs) == 81
    assert runs[40] == (1.0, 1.0, 1.0, 0.0)  # the nominal run, as the docstring says
    corners = tuning.perturbations(corners=True)
    assert len(corners) == 16 == len(set(corners))
    for corner in corners:
        assert all(v in (axis[0], axis[-1]) for v, axis in zip(corner, axes, strict=True))


def test_the_perturbation_changes_what_it_says() -> None:
    tuning = _script()
    text = fc.bundled_scenario("wmr_paper").read_text()
    base = fc.scenario.parse_scenario(text).cascade.layers[0]
    moved = fc.scenario.parse_scenario(tuning.perturbed(text, 1.1, 0.93, 0.9, 0.1))
    layer = moved.cascade.layers[0]
    times = np.linspace(0.0, 5.0, 11)
    c_base = np.array([float(base.barrier.penalty(t)) for t in times - 0.1])
    c_moved = np.array([float(layer.barrier.penalty(t)) for t in times])
    np.testing.assert_allclose(c_moved, 1.1 * c_base, rtol=1e-12)
    assert layer.barrier.reach == pytest.approx(0.9 * base.barrier.reach)
    base.setup(moved.system)
    layer.setup(moved.system)
    # s^2 + a1 s + a0: the poles scaled by 0.93 scale a0 by 0.93^2, a1 by 0.93
    a0, a1 = base.target_coefficients(2)
    np.testing.assert_allclose(layer.target_coefficients(2), [0.93**2 * a0, 0.93 * a1], rtol=1e-12)
    identity = fc.scenario.parse_scenario(tuning.perturbed(text, 1.0, 1.0, 1.0, 0.0))
    same = identity.cascade.layers[0]
    c_same = np.array([float(same.barrier.penalty(t)) for t in times])
    c_orig = np.array([float(base.barrier.penalty(t)) for t in times])
    np.testing.assert_allclose(c_same, c_orig, rtol=1e-12)


def test_failed_runs_are_counted_and_the_script_exits_1(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    # Whatever the tuning, a run that raises is printed with its class and time, counted, and
    # makes the script fail: here every run with c scaled by 1.1 loses the wall.
    tuning = _script()
    real_run = tuning.run

    def run(text: str) -> fc.Result:
        if 'c = "1.1 * (' in text:
            raise fc.ConstraintViolation(
                "lost the wall", time=4.6, constraint="HalfSpace", value=0.1
            )
        return real_run(text)

    monkeypatch.setattr(tuning, "run", run)
    path = tmp_path / "short.toml"
    path.write_text(_short().replace("jit = true", "jit = false"))
    assert tuning.main([str(path), "--corners"]) == 1
    out = capsys.readouterr().out
    assert out.count("ConstraintViolation at t = 4.600 s") == 8  # the 8 corners with c x1.1
    assert "8 of 16 perturbed runs fail" in out


def test_starts_that_fail_are_each_reported() -> None:
    # a wall through the start: every start fails, and each is named with its error
    tuning = _script()
    text = _short().replace('offset = "0.2 * t - 0.1"', 'offset = "6.5 + 0.2 * t"')
    lines = tuning.run_starts(text, 3)
    assert len(lines) == 3
    assert all(line.startswith(f"start {i} ") for i, line in enumerate(lines))
    assert all("InfeasibleStartError" in line for line in lines)
    assert tuning.run_starts(_short(), 2) == []
