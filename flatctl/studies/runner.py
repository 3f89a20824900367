"""Run one scenario with IC-TVO and write its report: figures, the result and its metrics.

What ``flatctl run`` and ``flatctl demo`` do; the CLI prints the metrics.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from ..jsonfile import write_json

__all__ = ["run_scenario"]


def run_scenario(path: str | Path, out: Path, *, progress: Any = None) -> dict[str, Any]:
    """Run a scenario with IC-TVO; write its figures, result and metrics into ``out``.

    The run is repeated three times after the first to time it (medians).

    Parameters
    ----------
    path : str or Path
        Scenario file.
    out : Path
        Folder for ``<name>_*.png``, ``<name>.npz`` and ``<name>_metrics.json``.
    progress : callable, optional
        Called with the completed fraction of the first run, in [0, 1].

    Returns
    -------
    dict
        The metrics (as written to ``<name>_metrics.json``) and ``metrics_file``.
    """
    from ..engine.simulate import simulate
    from ..plotting import plot_result
    from ..scenario.builder import load_scenario

    scenario = load_scenario(path)
    build_start = time.perf_counter()
    loop = scenario.cascade.closed_loop
    build_s = time.perf_counter() - build_start
    result = simulate(
        scenario.cascade,
        scenario.x0,
        scenario.t_final,
        progress=progress,
        check=False,
        **scenario.simulation,
    )
    first_run_s = time.perf_counter() - build_start - build_s
    findings = scenario.cascade.check(scenario.x0, scenario.t_final)
    walls, totals = [], []
    for _ in range(3):
        start = time.perf_counter()
        # check=False: the findings are reported once, by the metrics, not warned on every run
        timed = simulate(
            scenario.cascade, scenario.x0, scenario.t_final, check=False, **scenario.simulation
        )
        totals.append(time.perf_counter() - start)
        walls.append(timed.meta["wall_s"])
    out.mkdir(parents=True, exist_ok=True)
    figs = plot_result(result, out / scenario.name, title=f"{scenario.name}: IC-TVO")
    fleet_metrics = _fleet_outputs(scenario, result, out, figs)
    nominal_crosses = _nominal_crosses_bounds(result)
    metrics = {
        "scenario": scenario.name,
        "system": type(scenario.system).__name__,
        "rmse": result.rmse(),
        "rmse_units": result.rmse_units(),
        "max_violation": result.max_violation(),
        "max_output_constraint": float(result.output_constraints.max())
        if result.output_constraints.size
        else None,
        "max_input_constraint": float(result.input_constraints.max())
        if result.input_constraints.size
        else None,
        "wall_s": float(np.median(walls)),
        "total_s": float(np.median(totals)),
        "build_s": build_s,
        "first_run_s": first_run_s,
        "compiled": bool(result.meta.get("jit")),
        "closed_loop_states": loop.n_states,
        "nominal_input_crosses_bounds": nominal_crosses,
        "figures": [str(f.saved_path) for f in figs],
        "result": str(result.save(out / f"{scenario.name}.npz")),
        "reference_findings": [str(f) for f in findings],
        **fleet_metrics,
    }
    write_json(out / f"{scenario.name}_metrics.json", metrics)
    metrics["metrics_file"] = str(out / f"{scenario.name}_metrics.json")
    return metrics


def _fleet_outputs(scenario: Any, result: Any, out: Path, figs: list[Any]) -> dict[str, Any]:
    """For a fleet scenario: its figures and GIF (appended to ``figs``), and its margins."""
    problem = getattr(scenario, "fleet", None)
    if problem is None:
        return {}
    from ..fleet_plots import animate_fleet, plot_fleet

    figs += plot_fleet(problem, result.times, result.y, result.u, out / scenario.name)
    gif = animate_fleet(problem, result.times, result.y, out / f"{scenario.name}_fleet.gif")
    margins = problem.margins(result.times, result.y)
    return {
        "robots": problem.fleet.n_agents,
        "coupled_pairs": len(problem.pairs),
        "min_separation_margin": float(margins["separation"].min()),
        "min_clearance_margin": float(margins["clearance"].min()),
        "fleet_rmse": problem.rmse(result.times, result.y),
        "animation": str(gif),
    }


def _nominal_crosses_bounds(result: Any) -> bool:
    lo, hi, ur = result.input_lower, result.input_upper, result.u_nominal
    with np.errstate(invalid="ignore"):
        return bool(np.any(ur < lo) or np.any(ur > hi))
