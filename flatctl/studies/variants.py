"""Variants of a scenario's tuning scored on its family's training draws (docs/tuning.md).

``python -m flatctl.studies.variants SCENARIO [--draws SEED:N ...] [--set SECTION.KEY=VALUE ...]
[--scale SECTION.KEY=FACTOR ...] [--cache FILE] [--nmpc-from FILE] [--workers W] [--json FILE]``
runs draws ``0 .. N-1`` of each seed of the scenario's ``[family]`` with IC-TVO, the scenario's
tables changed on every draw by the ``--set`` lines (``VALUE`` in TOML; ``none`` removes the
key) and the ``--scale`` lines (a number or a list of numbers times ``FACTOR``), and prints per
seed and pooled: the IC-TVO failures where the NMPC kept every constraint, and the RMSE ratio
IC-TVO / NMPC (median / p90) over the draws IC-TVO completed (as ``flatctl compare --family``
reports it) and with a failure counted as :func:`flatctl.studies.tune.objective` counts it.

IC-TVO runs without JIT (as in ``flatctl tune``); the NMPC's run of a draw does not depend on the
variant (it reads neither layer's tuning) and is computed once per draw and cached in the JSON
file ``--cache`` (default ``<scenario stem>.variants.nmpc.json`` here), keyed by the scenario
file's text, the seed and the draw, through :func:`flatctl.studies.tune.nmpc_records`: the same
NMPC runs as ``flatctl tune``'s; ``--nmpc-from`` takes them instead from a ``flatctl compare
--family --json`` record of the same file (its seed's draws). Example (the planar quadrotor
with the anti-windup and a barrier twice as sharp, on 8 draws of seeds 7 and 0)::

    python -m flatctl.studies.variants scenarios/planar_quadrotor.toml --draws 7:8 --draws 0:8 \\
        --set output_layer.anti_windup=true --scale output_layer.c0=2 --scale output_layer.c_max=2
"""

from __future__ import annotations

import argparse
import copy
import json
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigurationError, ScenarioError
from ..jsonfile import write_json
from ..scenario.builder import build_scenario
from .tune.executor import _Executor
from .tune.runs import _draw_tables, nmpc_records
from .tune.score import FAIL_RATIO, objective

__all__ = ["apply_changes", "main", "parse_change", "score_variant"]


def parse_change(text: str, scale: bool = False) -> tuple[str, str, Any]:
    """``SECTION.KEY=VALUE`` as ``(section, key, value)``: ``VALUE`` read as TOML (``none``:
    ``None``, remove the key); with ``scale``, a number (the factor).

    Raises
    ------
    ConfigurationError
        No ``.`` or ``=``, or a value that is not TOML (not a number with ``scale``).
    """
    target, sep, raw = text.partition("=")
    section, dot, key = target.strip().rpartition(".")
    if not (sep and dot and section and key and raw.strip()):
        raise ConfigurationError(f"variants: want SECTION.KEY=VALUE, got {text!r}")
    raw = raw.strip()
    if raw == "none" and not scale:
        return section, key, None
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError(f"variants: {text!r}: the value is not TOML: {exc}") from exc
    if scale and (isinstance(value, bool) or not isinstance(value, (int, float))):
        raise ConfigurationError(f"variants: {text!r}: a scale factor must be a number")
    return section, key, value


def _scaled(value: Any, factor: float, where: str) -> Any:
    if isinstance(value, bool) or not isinstance(value, (int, float, list)):
        raise ConfigurationError(f"variants: {where} is {value!r}, not a number to scale")
    if isinstance(value, list):
        return [_scaled(v, factor, where) for v in value]
    return float(value) * factor


def apply_changes(
    tables: dict[str, Any],
    sets: list[tuple[str, str, Any]] = (),  # type: ignore[assignment]
    scales: list[tuple[str, str, float]] = (),  # type: ignore[assignment]
) -> dict[str, Any]:
    """A copy of a scenario's tables with the keys set (``None``: removed), then scaled.

    Parameters
    ----------
    tables : dict
        A scenario's (or a family draw's) tables.
    sets : list of (section, key, value)
        Keys to set; a section ``a.b`` is the table ``b`` inside ``a``.
    scales : list of (section, key, factor)
        Existing numeric keys (numbers or lists of numbers) to multiply by ``factor``.

    Raises
    ------
    ConfigurationError
        A scaled key that does not exist or is not numeric.
    """
    out = copy.deepcopy(tables)

    def table(section: str) -> dict[str, Any]:
        node = out
        for part in section.split("."):
            node = node.setdefault(part, {})
        return node

    for section, key, value in sets:
        if value is None:
            table(section).pop(key, None)
        else:
            table(section)[key] = copy.deepcopy(value)
    for section, key, factor in scales:
        node = table(section)
        if key not in node:
            raise ConfigurationError(f"variants: [{section}] has no {key!r} to scale")
        node[key] = _scaled(node[key], float(factor), f"{section}.{key}")
    return out


def _ictvo_task(task: dict[str, Any]) -> dict[str, Any]:
    """A sweep task: one draw run by IC-TVO with the variant's changes (no JIT)."""
    from .family import _run

    start = time.perf_counter()
    tables = apply_changes(
        _draw_tables(task["text"], task["seed"], task["index"], task["path"]),
        [tuple(s) for s in task["sets"]],
        [tuple(s) for s in task["scales"]],
    )
    tables.setdefault("simulation", {})["jit"] = False
    try:
        scenario = build_scenario(tables, f"{task['path']} [draw {task['index']}]")
    except ScenarioError as exc:
        record = {"completed": False, "error": f"ScenarioError: {exc}"}
    else:
        record = _run(scenario.cascade, scenario, scenario.t_final, dict(scenario.simulation))
    record.update(seed=task["seed"], index=task["index"], task_s=time.perf_counter() - start)
    return {"status": "ok" if record["completed"] else "failed", **record}


def score_variant(
    scenario: str | Path,
    draws: list[tuple[int, int]],
    sets: list[tuple[str, str, Any]] = (),  # type: ignore[assignment]
    scales: list[tuple[str, str, float]] = (),  # type: ignore[assignment]
    *,
    cache: str | Path | None = None,
    workers: int = 1,
    nmpc_from: str | Path | None = None,
) -> dict[str, Any]:
    """Score one variant of a scenario's tuning on training draws.

    Parameters
    ----------
    scenario : str or Path
        A scenario file with a ``[family]``.
    draws : list of (seed, n)
        Draws ``0 .. n-1`` of each seed.
    sets, scales
        The variant (see :func:`apply_changes`).
    cache : str or Path, optional
        The NMPC records' JSON cache (default ``<stem>.variants.nmpc.json`` here).
    workers : int
        Tasks run on a local Dask cluster of this many processes (1: in this process).
    nmpc_from : str or Path, optional
        A ``flatctl compare FILE --family N --seed S --json`` record of the same scenario file:
        the NMPC's records of the draws it holds (its seed, draws ``0 .. N-1``) are taken from it
        instead of run (any other seed's from the cache).

    Returns
    -------
    dict
        ``seeds``: per seed the :func:`~flatctl.studies.tune.objective` record (``median``,
        ``p90``, ``failures``, ``failures_where_nmpc_feasible``, ``ratios``) with the IC-TVO
        errors; ``pooled``: the same over every draw; ``sets``, ``scales``, ``wall_s``.
    """
    start = time.perf_counter()
    path = Path(scenario)
    if not path.is_file():
        raise ConfigurationError(f"variants: no scenario file at {path}")
    text = path.read_text()
    cache_path = Path(cache) if cache is not None else Path(f"{path.stem}.variants.nmpc.json")
    sets, scales = list(sets), list(scales)
    apply_changes(tomllib.loads(text), sets, scales)  # a bad change fails before any run
    out: dict[str, Any] = {"sets": sets, "scales": scales, "seeds": {}}
    all_ic: list[dict[str, Any]] = []
    all_nm: list[dict[str, Any]] = []
    with _Executor(int(workers)) as run:
        for seed, n in draws:
            nmpc = _recorded(nmpc_from, int(seed), int(n))
            if nmpc is None:
                nmpc = nmpc_records(text, str(path), int(seed), int(n), cache_path, run=run)
            tasks = [
                {
                    "text": text,
                    "path": str(path),
                    "seed": int(seed),
                    "index": i,
                    "sets": [list(s) for s in sets],
                    "scales": [list(s) for s in scales],
                }
                for i in range(int(n))
            ]
            ictvo = run(tasks, _ictvo_task)
            score = objective(ictvo, nmpc)
            score["errors"] = {r["index"]: r.get("error") for r in ictvo if not r.get("completed")}
            out["seeds"][str(seed)] = _completed(score, ictvo)
            all_ic += ictvo
            all_nm += nmpc
    out["pooled"] = _completed(objective(all_ic, all_nm), all_ic)
    out["wall_s"] = time.perf_counter() - start
    return out


def _recorded(source: str | Path | None, seed: int, n: int) -> list[dict[str, Any]] | None:
    """The NMPC's records of draws ``0 .. n-1`` of ``seed`` from a family record, or ``None``
    when it holds another seed (or there is none)."""
    if source is None:
        return None
    draws = {
        int(r["index"]): r["nmpc"]
        for r in json.loads(Path(source).read_text())["per_draw"]
        if int(r.get("seed", -1)) == seed and "nmpc" in r
    }
    if not draws:
        return None
    missing = [i for i in range(n) if i not in draws]
    if missing:
        raise ConfigurationError(f"variants: {source} has no NMPC record of draws {missing}")
    return [draws[i] for i in range(n)]


def _completed(score: dict[str, Any], ictvo: list[dict[str, Any]]) -> dict[str, Any]:
    """``score`` with ``completed_median`` and ``completed_p90``: the ratio's percentiles over
    the draws IC-TVO completed (as ``flatctl compare --family`` reports them; ``median`` and
    ``p90`` count a failure as :data:`~flatctl.studies.tune.FAIL_RATIO`, as the tuner does)."""
    done = [
        r for r, ic in zip(score["ratios"], ictvo, strict=True) if r is not None and ic["completed"]
    ]
    score["completed_median"] = float(np.percentile(done, 50)) if done else None
    score["completed_p90"] = float(np.percentile(done, 90)) if done else None
    return score


def _line(name: str, score: dict[str, Any]) -> str:
    def f(value: float | None) -> str:
        return "-" if value is None else f"{value:.3f}"

    return (
        f"{name}: lost {score['failures_where_nmpc_feasible']} (failures {score['failures']}), "
        f"completed draws: median {f(score['completed_median'])}, p90 "
        f"{f(score['completed_p90'])}; failures as {FAIL_RATIO:g}: median {f(score['median'])}, "
        f"p90 {f(score['p90'])}"
    )


def main(argv: list[str] | None = None) -> None:
    """Command line (see the module's description)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario")
    parser.add_argument(
        "--draws", action="append", default=[], metavar="SEED:N", help="training draws"
    )
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    parser.add_argument("--scale", action="append", default=[], metavar="SECTION.KEY=FACTOR")
    parser.add_argument("--cache", help="the NMPC records' JSON cache")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--nmpc-from", help="a flatctl compare --family JSON: its NMPC records")
    parser.add_argument("--json", help="write the scores here")
    args = parser.parse_args(argv)
    draws = []
    for item in args.draws or ["7:8"]:
        seed, _, n = item.partition(":")
        try:
            draws.append((int(seed), int(n)))
        except ValueError:
            raise SystemExit(f"--draws wants SEED:N, got {item!r}") from None
    result = score_variant(
        args.scenario,
        draws,
        [parse_change(s) for s in args.set],
        [parse_change(s, scale=True) for s in args.scale],  # type: ignore[misc]
        cache=args.cache,
        workers=args.workers,
        nmpc_from=args.nmpc_from,
    )
    for seed, score in result["seeds"].items():
        print(_line(f"seed {seed}", score))
        ratios = ", ".join(
            "failed" if i in score["errors"] else "-" if r is None else f"{r:.2f}"
            for i, r in enumerate(score["ratios"])
        )
        print(f"  ratios (capped at {FAIL_RATIO:g}): {ratios}")
        for index, error in score["errors"].items():
            print(f"  draw {index}: {error}")
    print(_line("pooled", result["pooled"]))
    if args.json:
        write_json(args.json, result)


if __name__ == "__main__":
    main()
