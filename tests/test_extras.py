"""The core install works without the optional extras, and a missing extra is named.

No extra virtual environment is built: a child Python blocks the extras' modules with a
``sys.meta_path`` finder, as an environment with only the core install would lack them.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import flatctl as fc
from flatctl.errors import MissingExtraError
from flatctl.extras import EXTRAS, import_extra

ROOT = Path(__file__).resolve().parents[1]

CHILD = textwrap.dedent(
    """
    import importlib.abc, json, sys

    BLOCKED = {blocked!r}

    class Blocker(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ModuleNotFoundError(f"No module named {{name!r}} (blocked)", name=name)
            return None

    sys.meta_path.insert(0, Blocker())

    import flatctl as fc
    from flatctl.cli import main
    from flatctl.studies.sweep import noop

    out = {out!r}
    codes = {{
        "demo": main(["demo", "--out", out, "--quiet"]),
        "run": main(["run", {scenario!r}, "--out", out, "--quiet"]),
        "tune": main(["tune", {scenario!r}, "--trials", "1"]),
        "campaign": main(["campaign", "--n", "1", "--workers", "2"]),
    }}
    records = fc.sweep([{{"x": 1}}], noop, workers=1)
    try:
        fc.sweep([{{"x": 1}}], noop, workers=2)
    except fc.MissingExtraError as exc:
        codes["sweep"] = str(exc)
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
    print("RESULT " + json.dumps({{"codes": codes, "records": records, "loaded": loaded}}))
    """
)


@pytest.fixture(scope="module")
def core_only(tmp_path_factory: pytest.TempPathFactory) -> subprocess.CompletedProcess[str]:
    blocked = sorted({m for modules in EXTRAS.values() for m in modules})
    code = CHILD.format(
        blocked=set(blocked),
        out=str(tmp_path_factory.mktemp("core")),
        scenario=str(ROOT / "scenarios" / "double_integrator.toml"),
    )
    return subprocess.run(
        [sys.executable, "-W", "always", "-c", code],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )


def _result(proc: subprocess.CompletedProcess[str]) -> dict:
    import json

    assert proc.returncode == 0, proc.stderr
    line = next(x for x in proc.stdout.splitlines() if x.startswith("RESULT "))
    return json.loads(line[len("RESULT ") :])


def test_the_core_install_runs_the_demo_and_a_scenario(
    core_only: subprocess.CompletedProcess[str],
) -> None:
    result = _result(core_only)
    assert result["codes"]["demo"] == 0 and result["codes"]["run"] == 0
    assert result["records"][0]["status"] == "ok"  # a sweep in this process needs no extra
    assert result["loaded"] == []  # nothing of an extra was imported, not even tried past the block


def test_a_missing_extra_is_named(core_only: subprocess.CompletedProcess[str]) -> None:
    result = _result(core_only)
    assert result["codes"]["tune"] == 2
    assert result["codes"]["campaign"] == 2
    assert "pip install 'flatctl[sweep]'" in result["codes"]["sweep"]
    assert (
        "flatctl: MissingExtraError: flatctl tune needs the Python package 'optuna'"
        in core_only.stderr
    )
    assert "flatctl[tune]" in core_only.stderr
    needs = "campaign on 2 workers (1 runs in this process) needs the Python package 'dask'"
    assert needs in core_only.stderr


def test_the_run_report_warns_once(core_only: subprocess.CompletedProcess[str]) -> None:
    """The demo's reference findings are printed once each, not warned again per timed run."""
    assert "ReferenceWarning" not in core_only.stderr
    lines = [x for x in core_only.stdout.splitlines() if x.startswith("reference check")]
    assert lines and len(lines) == len(set(lines))
    assert any("beyond the limit w >= -2 over t = " in x for x in lines)


def test_missing_extra_error_is_an_import_error_naming_the_extra() -> None:
    exc = MissingExtraError("optuna", "tune", "flatctl tune")
    assert isinstance(exc, ImportError) and isinstance(exc, fc.FlatctlError)
    assert exc.name == "optuna" and exc.extra == "tune"
    with pytest.raises(MissingExtraError, match=r"pip install 'flatctl\[tune\]'"):
        raise exc
    with pytest.raises(ValueError, match="not a module of flatctl"):
        import_extra("numpy", "tune", "a test")
    assert import_extra("tqdm", "sweep", "a test").__name__ == "tqdm"  # installed here


def test_the_build_line_says_what_the_first_run_does(capsys: pytest.CaptureFixture[str]) -> None:
    from flatctl.cli import _print_metrics

    metrics = {
        "scenario": "s",
        "system": "S",
        "rmse": 0.1,
        "rmse_units": "m",
        "max_violation": -0.1,
        "wall_s": 0.01,
        "total_s": 0.02,
        "build_s": 0.1,
        "first_run_s": 0.5,
        "nominal_input_crosses_bounds": False,
        "figures": [],
        "metrics_file": "m.json",
    }
    _print_metrics({**metrics, "compiled": False})
    out = capsys.readouterr().out
    assert "runs on CasADi's virtual machine, jit = false" in out and "compiles" not in out
    _print_metrics({**metrics, "compiled": True})
    assert "compiles the closed loop to C" in capsys.readouterr().out
