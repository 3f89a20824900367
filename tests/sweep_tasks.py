"""Tasks for tests/test_sweep.py, importable by Dask workers (they run in other processes)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from flatctl.errors import ConfigurationError


def square(task: dict[str, Any]) -> dict[str, Any]:
    """``{"status": "ok", "y": x^2}``; a negative ``x`` raises a flatctl error."""
    x = task["x"]
    if x < 0:
        raise ConfigurationError(f"negative x = {x}")
    return {"status": "ok", "y": x * x, "pid": None}


def dies_once(task: dict[str, Any]) -> dict[str, Any]:
    """Kill the worker process on the first attempt of the task ``x == task["victim"]``.

    The first attempt leaves a marker file, then ``os._exit``: the worker dies mid-task, as if
    killed. The retry (on another or a restarted worker) sees the marker and completes.
    """
    if task["x"] == task["victim"]:
        marker = Path(task["marker"])
        if not marker.exists():
            marker.write_text(str(os.getpid()))
            os._exit(13)
    return {"status": "ok", "y": task["x"] * task["x"]}
