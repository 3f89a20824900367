"""The bundled WMR tuning is not a knife edge: nudging its gains keeps the wall (docs/tuning.md).

The 16 corners of the perturbation box of ``docs/wmr_tuning.py`` (the whole ``c(t)`` scaled by
0.9 or 1.1, the poles by 0.93 or 1.07, the reach by 0.9 or 1.1, ``c(t)`` shifted in time by -0.1
or +0.1 s) must all complete strictly feasible, with a tracking error near the nominal one. The
perturbations are the script's own, loaded from its file, so the test and the documented command
cannot drift apart.
"""

from __future__ import annotations

import importlib.util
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


def test_bundled_tuning_survives_perturbed_gains() -> None:
    tuning = _script()
    text = fc.bundled_scenario("wmr_paper").read_text()
    nominal = tuning.run(text).rmse()
    assert np.isfinite(nominal)
    corners = tuning.perturbations(corners=True)
    assert len(corners) == 16
    for f, fp, fr, dt in corners:
        result = tuning.run(tuning.perturbed(text, f, fp, fr, dt))  # raises if the wall is lost
        assert result.max_violation() < 0
        assert abs(result.rmse() - nominal) < 0.03 * nominal, (f, fp, fr, dt, result.rmse())


def test_bundled_tuning_completes_from_the_bench_starts() -> None:
    """The 100 starts of ``flatctl bench``'s batch cases (position moved by up to 0.1 m)."""
    tuning = _script()
    text = fc.bundled_scenario("wmr_paper").read_text()
    assert tuning.run_starts(text, 100) == []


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
