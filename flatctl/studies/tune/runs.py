"""The runs of ``flatctl tune``: one family draw run by IC-TVO with a tuning or by the NMPC (a
sweep task each), and the NMPC's records cached on disk.
"""

from __future__ import annotations

import functools
import hashlib
import json
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ...errors import ScenarioError
from ...jsonfile import write_json
from ...scenario.builder import build_scenario
from ..family import draw_data
from .tuned import tuned_tables


# ----------------------------------------------------------------------------- runs
@functools.lru_cache(maxsize=256)
def _draw(text: str, seed: int, index: int, path: str) -> tuple[str, dict[str, Any]]:
    """Draw ``index`` (seed ``seed``) of the family of ``text``: its tables as JSON, and what was
    drawn. Cached per process (a worker draws each once)."""
    tables, drawn = draw_data(tomllib.loads(text), seed, index, path)
    return json.dumps(tables), drawn


def _draw_tables(text: str, seed: int, index: int, path: str) -> dict[str, Any]:
    return json.loads(_draw(text, seed, index, path)[0])


def _ictvo_task(task: dict[str, Any]) -> dict[str, Any]:
    """A sweep task: one draw run by IC-TVO with one tuning (no JIT)."""
    from ..family import _run

    start = time.perf_counter()
    tables = tuned_tables(
        _draw_tables(task["text"], task["seed"], task["index"], task["path"]), task["tuning"]
    )
    tables.setdefault("simulation", {})["jit"] = False
    try:
        scenario = build_scenario(tables, f"{task['path']} [draw {task['index']}]")
    except ScenarioError as exc:
        record = {"completed": False, "error": f"ScenarioError: {exc}"}
    else:
        t_final = scenario.t_final if task.get("t_final") is None else float(task["t_final"])
        record = _run(scenario.cascade, scenario, t_final, dict(scenario.simulation))
    record.update(trial=task["trial"], index=task["index"], task_s=time.perf_counter() - start)
    return {"status": "ok" if record["completed"] else "failed", **record}


def _nmpc_task(task: dict[str, Any]) -> dict[str, Any]:
    """A sweep task: one draw run by the NMPC (no JIT)."""
    from ...baselines import NMPC
    from ...errors import FlatctlError
    from ..family import _run

    start = time.perf_counter()
    tables = _draw_tables(task["text"], task["seed"], task["index"], task["path"])
    scenario = build_scenario(tables, f"{task['path']} [draw {task['index']}]")
    t_final = scenario.t_final if task.get("t_final") is None else float(task["t_final"])
    try:
        nmpc = NMPC.from_scenario(scenario, jit=False)
    except FlatctlError as exc:
        record: dict[str, Any] = {"completed": False, "error": f"{type(exc).__name__}: {exc}"}
    else:
        record = _run(nmpc, scenario, t_final, {})
    record.update(index=task["index"], task_s=time.perf_counter() - start)
    return {"status": "ok" if record["completed"] else "failed", **record}


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def nmpc_records(
    text: str,
    path: str,
    seed: int,
    draws: int,
    cache: Path,
    *,
    t_final: float | None = None,
    run: Callable[[list[dict[str, Any]], Callable], list[dict[str, Any]]] | None = None,
) -> list[dict[str, Any]]:
    """The NMPC's record of each training draw, from the cache file or computed and cached.

    Parameters
    ----------
    text, path : str
        The base scenario's TOML text and its path (for messages).
    seed, draws : int
        The training draws ``0 .. draws-1`` of seed ``seed``.
    cache : Path
        JSON file ``{key: record}``; a draw's key is made of the scenario text's digest, the
        seed, the index and the run length, so a changed scenario is run again.
    t_final : float, optional
        Run length (s); default the scenario's.
    run : callable, optional
        ``run(tasks, fn) -> records`` (default: in this process, in order).

    Returns
    -------
    list of dict
        One record per draw (``completed``, ``rmse``, ``max_violation``, ``wall_s``, ...).
    """
    stored: dict[str, Any] = json.loads(cache.read_text()) if cache.is_file() else {}
    digest = _digest(text)

    def key(i: int) -> str:
        return f"{digest}:{seed}:{i}:{t_final}"

    missing = [
        {"text": text, "path": path, "seed": seed, "index": i, "t_final": t_final}
        for i in range(draws)
        if key(i) not in stored
    ]
    if missing:
        records = (run or _serial)(missing, _nmpc_task)
        for task, record in zip(missing, records, strict=True):
            stored[key(task["index"])] = {k: v for k, v in record.items() if k != "key"}
        write_json(cache, stored, indent=1, allow_nan=False)
    return [stored[key(i)] for i in range(draws)]


def _serial(tasks: list[dict[str, Any]], fn: Callable) -> list[dict[str, Any]]:
    return [fn(task) for task in tasks]
