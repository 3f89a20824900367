"""The README's example runs as written (in a temporary folder), and its Quick start is CI's."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_the_readme_example_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    block = re.search(r"## What a user writes\n\n```python\n(.*?)```", README, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(block, "README.md", "exec"), namespace)
    result = namespace["result"]
    assert result.max_violation() < 0
    assert 0 < result.rmse() < 0.5
    assert (tmp_path / "run_trajectory.png").is_file() and (tmp_path / "run.npz").is_file()
    assert (tmp_path / "wmr_controller.c").is_file()


def test_ci_runs_the_readme_test_command() -> None:
    quick = re.search(r"## Quick start\n\n```bash\n(.*?)```", README, re.S).group(1).splitlines()
    assert len(quick) == 2 and quick[0].endswith("flatctl demo")
    ci = (ROOT / ".ci" / "run").read_text()
    assert quick[1] in ci
    assert os.access(ROOT / ".ci" / "run", os.X_OK)
