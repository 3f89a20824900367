"""The package as a user gets it: a wheel installed into a fresh virtual environment.

Checks that ``flatctl.systems`` / ``flatctl.constraints`` / ``flatctl.scenarios`` install under
``flatctl`` (not as top-level ``systems`` or ``constraints``) and that the bundled plug-ins are
found through their entry points there, exactly as a third party's would be.
"""

from __future__ import annotations

import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            str(ROOT),
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(out),
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    (found,) = out.glob("flatctl-*.whl")
    return found


def test_the_wheel_holds_the_plugins_under_flatctl(wheel: Path) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    assert "flatctl/systems/wmr.py" in names
    assert "flatctl/constraints/halfspace.py" in names
    assert "flatctl/scenarios/wmr_paper.toml" in names
    tops = {n.split("/")[0] for n in names}
    assert not tops & {"systems", "constraints", "scenarios"}, tops
    entry_points = next(n for n in names if n.endswith("entry_points.txt"))
    text = zipfile.ZipFile(wheel).read(entry_points).decode()
    assert "[flatctl.systems]" in text and "wmr = flatctl.systems.wmr:WheeledMobileRobot" in text


def test_a_fresh_environment_finds_the_plugins(wheel: Path, tmp_path: Path) -> None:
    env = tmp_path / "env"
    venv.create(env, with_pip=True)
    python = env / "bin" / "python"
    subprocess.run(
        [str(python), "-m", "pip", "install", "-q", str(wheel)],
        check=True,
        capture_output=True,
        text=True,
        timeout=900,
    )
    probe = (
        "import flatctl as fc, importlib.util as u;"
        "print(fc.available_systems());"
        "r = fc.load_system('wmr'); r.verify(n_samples=3);"
        "print(type(r).__module__, fc.__file__);"
        "print(u.find_spec('systems'), u.find_spec('constraints'))"
    )
    run = subprocess.run(
        [str(python), "-c", probe], check=True, capture_output=True, text=True, cwd=tmp_path
    )
    lines = run.stdout.splitlines()
    assert lines[0] == "['double_integrator', 'planar_quadrotor', 'wmr']"
    assert lines[1].startswith("flatctl.systems.wmr ") and str(env) in lines[1]
    assert lines[2] == "None None"
