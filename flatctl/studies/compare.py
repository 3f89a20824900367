"""IC-TVO, the NMPC and the CBF-QP baselines side by side on one scenario: timing and metrics.

Both controllers are timed in one process, on the same problem objects, each as the median wall
time of whole :func:`flatctl.simulate` calls after one warm-up run (which pays for building the
closed loop, the NLP solver and any JIT compilation). The runs alternate between the controllers,
so a change in machine load affects both alike. Speed is measured here and reported, never
asserted. ``flatctl compare`` prints what :func:`compare_scenario` returns.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..scenario.builder import Scenario, load_scenario

__all__ = [
    "CBFRuns",
    "NMPCRuns",
    "cbf_record",
    "compare_scenario",
    "finite",
    "fleet_figures",
    "fleet_record",
    "nmpc_stats",
    "side_by_side",
    "simulation_settings",
    "timed",
]


def finite(value: Any) -> float | None:
    """A JSON-safe number: ``None`` for NaN and infinities (strict JSON has neither)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def timed(run: Callable[[], Any]) -> tuple[Any, float]:
    """``run()`` and its wall time (s)."""
    start = time.perf_counter()
    out = run()
    return out, time.perf_counter() - start


class NMPCRuns:
    """Runs of one NMPC, built on the first run (so the build is paid in the warm-up) and every
    result kept for the per-solve statistics.

    Parameters
    ----------
    build : callable
        ``() -> NMPC``.
    """

    def __init__(self, build: Callable[[], Any]) -> None:
        self._build, self._nmpc = build, None
        self.results: list[Any] = []

    def run(self, x0: Any, t_final: float) -> Any:
        """One closed-loop run from ``x0`` to ``t_final`` (s)."""
        from ..engine.simulate import simulate

        if self._nmpc is None:
            self._nmpc = self._build()
        result = simulate(self._nmpc, x0, t_final)
        self.results.append(result)
        return result


class CBFRuns:
    """Runs of one CBF-QP baseline, built on the first run; a run that raises a
    :class:`~flatctl.errors.FlatctlError` (an infeasible QP) returns that error instead of a
    result, so that the other controllers' timing goes on.

    Parameters
    ----------
    build : callable
        ``() -> CBFQP``.
    """

    def __init__(self, build: Callable[[], Any]) -> None:
        self._build, self._filter = build, None

    def run(self, x0: Any, t_final: float) -> Any:
        """One closed-loop run from ``x0`` to ``t_final`` (s): a Result, or the error raised."""
        from ..engine.simulate import simulate
        from ..errors import FlatctlError

        try:
            if self._filter is None:
                self._filter = self._build()
            return simulate(self._filter, x0, t_final)
        except FlatctlError as exc:
            return exc


def cbf_record(result: Any, wall_s: float) -> dict[str, Any]:
    """The CBF-QP baseline's JSON record: ``completed``, ``rmse``, ``max_violation``, ``wall_s``,
    ``per_step_ms``, ``failures`` (samples that needed slack), ``feasible`` (completed within 1e-3
    of every constraint); for a run that raised, ``error`` and ``error_time`` instead."""
    if isinstance(result, Exception):
        return {
            "completed": False,
            "feasible": False,
            "rmse": None,
            "error": f"{type(result).__name__}: {str(result).splitlines()[0]}",
            "error_time": finite(getattr(result, "time", None)),
        }
    violation = finite(result.max_violation())
    return {
        "completed": True,
        "feasible": violation is None or violation <= 1e-3,
        "rmse": finite(result.rmse()),
        "max_violation": violation,
        "wall_s": wall_s,
        "per_step_ms": finite(result.meta.get("per_step_ms")),
        "failures": int(result.meta.get("failures", 0)),
    }


def side_by_side(
    runs: dict[str, Callable[[], Any] | None],
    repeats: int,
    burst: dict[str, float] | None = None,
) -> dict[str, dict[str, Any]]:
    """One warm-up run each, then ``repeats`` alternating rounds of timed runs; medians of whole
    runs.

    ``burst``: a time budget per round (s) of a name: after its first timed run, it runs as
    many times a round as fit in the budget (1 to 20), so a fast controller is timed many times
    between the slow one's runs, under the same load (default: once a round).

    Returns, per name: ``result`` (the last run's), ``wall_s`` (median), ``wall_min_s``,
    ``walls`` and ``first_s`` (the warm-up, including any build).
    """
    burst = burst or {}
    out: dict[str, dict[str, Any]] = {}
    for name, run in runs.items():
        if run is not None:
            result, first = timed(run)
            out[name] = {"result": result, "first_s": first, "walls": []}
    for _ in range(max(0, repeats)):
        for name, run in runs.items():
            if run is not None:
                count = 1
                if name in burst and out[name]["walls"]:
                    count = int(max(1, min(20, burst[name] // max(out[name]["walls"][0], 1e-6))))
                for _ in range(count):
                    out[name]["result"], wall = timed(run)
                    out[name]["walls"].append(wall)
    for entry in out.values():
        walls = entry["walls"] or [entry["first_s"]]
        entry["wall_s"] = statistics.median(walls)
        entry["wall_min_s"] = min(walls)
    return out


def nmpc_stats(results: list[Any]) -> dict[str, Any]:
    """Per-solve median (ms) and failures over the NMPC results of the timed runs."""
    per = [r.meta["per_step_ms"] for r in results]
    return {
        "per_step_ms": statistics.median(per),
        "failures": max(int(r.meta["failures"]) for r in results),
        "solves": int(results[-1].meta["solves"]),
        "max_node_violation": finite(results[-1].meta.get("max_node_violation")),
    }


def simulation_settings(scenario: Any, *, jit: bool | None = None) -> dict[str, Any]:
    """The scenario's :func:`flatctl.simulate` keywords, ``jit`` overridden when given."""
    sim = dict(scenario.simulation)
    if jit is not None and "jit" in sim:
        sim["jit"] = jit
    return sim


def compare_scenario(
    path: str | Path | Scenario,
    *,
    repeats: int = 5,
    solver: str | None = None,
    t_final: float | None = None,
    out: Path | None = None,
    jit: bool | None = None,
    hold: str | None = None,
    gif: bool = False,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Run IC-TVO and NMPC on one scenario; time both; optionally write the figures.

    On a fleet scenario (``scenario.fleet``, a :class:`~flatctl.scenario.fleet.FleetProblem`)
    the NMPC solves the stacked problem with the true distances, the payload gains a ``fleet``
    entry (each controller's smallest separation and clearance margins and fleet RMSE, their
    ratio) and the figures are the fleet's (:mod:`flatctl.fleet_plots`): each controller's paths
    fading in time with the discs, its inputs against their bounds, and one figure of both
    controllers' smallest pairwise distance and disc clearance against their limits.

    Parameters
    ----------
    path : str, Path or Scenario
        Scenario file, or a scenario already built.
    repeats : int
        Timed whole runs of each controller after one warm-up each; the median is reported.
    solver : {"ipopt", "fatrop", "sqpmethod"}, optional
        NMPC solver; default the scenario's ``[nmpc] solver``.
    t_final : float, optional
        Run length (s); default the scenario's.
    out : Path, optional
        Folder for Fig. 2 and Fig. 3 (``<name>_compare_trajectory.png``, ``..._inputs.png``).
    jit : bool, optional
        Override the scenario's ``jit`` setting for both controllers.
    hold : {"all", "bounds", "none"}, optional
        The NMPC's ``hold_constraints`` (default ``"all"``).
    gif : bool
        On a fleet scenario with ``out``: also each controller's animation
        (``<name>_compare_<controller>_fleet.gif``).

    Returns
    -------
    payload : dict
        The JSON record (see the command's help).
    details : dict
        ``results`` (the last IC-TVO and NMPC results), ``figures`` (paths), ``nmpc`` (extra
        NMPC statistics), ``first_s`` (warm-up times), the scenario and the settings used.
    """
    from ..baselines import CBFQP, NMPC
    from ..engine.simulate import simulate

    scenario = path if isinstance(path, Scenario) else load_scenario(path)
    t_end = scenario.t_final if t_final is None else float(t_final)
    sim = simulation_settings(scenario, jit=jit)
    overrides: dict[str, Any] = {}
    if solver is not None:
        overrides["solver"] = solver
    if jit is not None:
        overrides["jit"] = jit
    if hold is not None:
        overrides["hold_constraints"] = hold
    nmpc = NMPCRuns(lambda: NMPC.from_scenario(scenario, **overrides))

    def run_ictvo() -> Any:
        return simulate(scenario.cascade, scenario.x0, t_end, **sim)

    cbf = CBFRuns(lambda: CBFQP.from_scenario(scenario))
    timing = side_by_side(
        {
            "ictvo": run_ictvo,
            "nmpc": lambda: nmpc.run(scenario.x0, t_end),
            "cbf_qp": lambda: cbf.run(scenario.x0, t_end),
        },
        repeats,
    )
    nmpc_results = nmpc.results
    r_ic, r_nm = timing["ictvo"]["result"], timing["nmpc"]["result"]
    timed = nmpc_results[1:] or nmpc_results
    stats = nmpc_stats(timed)
    ic_wall, nm_wall = timing["ictvo"]["wall_s"], timing["nmpc"]["wall_s"]
    payload = {
        "scenario": scenario.name,
        "ictvo": {
            "rmse": finite(r_ic.rmse()),
            "max_violation": finite(r_ic.max_violation()),
            "wall_s": ic_wall,
        },
        "nmpc": {
            "rmse": finite(r_nm.rmse()),
            "max_violation": finite(r_nm.max_violation()),
            "wall_s": nm_wall,
            "per_step_ms": stats["per_step_ms"],
            "failures": stats["failures"],
        },
        "ratio_wall": nm_wall / ic_wall,
        "cbf_qp": cbf_record(timing["cbf_qp"]["result"], timing["cbf_qp"]["wall_s"]),
    }
    if payload["cbf_qp"]["rmse"] is not None and payload["nmpc"]["rmse"]:
        payload["cbf_qp"]["rmse_ratio_nmpc"] = payload["cbf_qp"]["rmse"] / payload["nmpc"]["rmse"]
    problem = getattr(scenario, "fleet", None)
    figures: list[str] = []
    if problem is not None:
        payload["fleet"] = fleet_record(problem, {"ictvo": r_ic, "nmpc": r_nm})
        if out is not None:
            runs = {"IC-TVO": r_ic, "NMPC": r_nm}
            figures = fleet_figures(problem, runs, out, scenario.name, gif)
    elif out is not None:
        from ..plotting import plot_comparison

        figs = plot_comparison(
            {"IC-TVO": r_ic, "NMPC": r_nm},
            out / f"{scenario.name}_compare",
            title=f"{scenario.name}: IC-TVO vs NMPC ({r_nm.meta['solver']})",
        )
        figures = [str(getattr(f, "saved_path", "")) for f in figs]
        import matplotlib.pyplot as plt

        for f in figs:
            plt.close(f)
    details = {
        "scenario": scenario,
        "results": {"ictvo": r_ic, "nmpc": r_nm, "cbf_qp": timing["cbf_qp"]["result"]},
        "figures": figures,
        "nmpc": stats,
        "first_s": {k: v["first_s"] for k, v in timing.items()},
        "t_final": t_end,
        "repeats": repeats,
        "solver": r_nm.meta["solver"],
    }
    return payload, details


def fleet_record(problem: Any, results: dict[str, Any]) -> dict[str, Any]:
    """A fleet comparison's JSON entry: ``robots``, ``coupled_pairs``, per controller its
    ``min_separation_margin``, ``min_clearance_margin`` (m, None without discs) and ``rmse``
    (fleet RMSE, m), and ``rmse_ratio`` (IC-TVO / NMPC)."""
    out: dict[str, Any] = {"robots": problem.fleet.n_agents, "coupled_pairs": len(problem.pairs)}
    for name, result in results.items():
        margins = problem.margins(result.times, result.y)
        out[name] = {
            "min_separation_margin": finite(margins["separation"].min()),
            "min_clearance_margin": finite(margins["clearance"].min()),
            "rmse": finite(problem.rmse(result.times, result.y)),
        }
    ic, nm = out["ictvo"]["rmse"], out["nmpc"]["rmse"]
    out["rmse_ratio"] = ic / nm if ic is not None and nm else None
    return out


def fleet_figures(
    problem: Any, results: dict[str, Any], out: Path, name: str, gif: bool = False
) -> list[str]:
    """Each controller's fleet figures (``<name>_compare_<label>_fleet_paths.png``, ``_inputs``,
    ``_margins``), both controllers' margins in ``<name>_compare_fleet_margins.png``, and with
    ``gif`` each one's animation; the paths written."""
    from ..fleet_plots import animate_fleet, plot_fleet, plot_fleet_margins

    paths: list[str] = []
    for label, result in results.items():
        tag = label.lower().replace("-", "")
        prefix = out / f"{name}_compare_{tag}"
        figs = plot_fleet(problem, result.times, result.y, result.u, prefix, title=label)
        paths += [str(f.saved_path) for f in figs]
        if gif:
            paths.append(str(animate_fleet(problem, result.times, result.y, f"{prefix}_fleet.gif")))
    runs = {label: (r.times, r.y) for label, r in results.items()}
    paths.append(str(plot_fleet_margins(problem, runs, out / f"{name}_compare_fleet_margins.png")))
    return paths
