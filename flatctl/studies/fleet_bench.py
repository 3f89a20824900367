"""The ``fleet_coupled_N`` cases of ``flatctl bench``: N robots on a circle swap to their antipodes
while a disc crosses the middle (``scenarios/fleet_circle.toml`` with ``robots = N``).

IC-TVO runs decentralized: one cascade per robot, each separation split at the references'
midpoint, so robot ``i``'s cascade carries only its own pairs and the work grows with the number
of coupled pairs (the centralized cascade's output layer solves one ``2N x 2N`` system, built
symbolically, whose size grows with ``N^2`` and its solve with ``N^3``; it is timed too, where it
builds in reasonable time, as ``central_wall_s``). The NMPC solves the stacked problem with the true
distances and clearances, through the same ``simulate``. Times are whole runs after a warm-up
(:func:`~flatctl.studies.compare.side_by_side`); speed is measured, never asserted.
"""

from __future__ import annotations

import copy
import math
import statistics
import time
import tomllib
from typing import Any

import numpy as np

from ..scenario.builder import build_scenario, bundled_scenario
from .compare import NMPCRuns, finite, side_by_side, timed

__all__ = ["FleetRun", "fleet_case", "fleet_scenario", "run_decentralized"]

#: Sizes of the bench.
ROBOTS = (2, 4, 8, 16, 32)


class FleetRun:
    """One fleet run's arrays and metrics (what a case record reads).

    Attributes
    ----------
    times : ndarray, shape (S,)
    y : ndarray, shape (S, 2N)
        Stacked positions (m).
    rmse : float
        Tracking error over agents and samples (m).
    min_separation_margin, min_clearance_margin : float
        Smallest pairwise distance minus its limit, smallest disc clearance (m), over the samples.
    max_violation : float
        Largest constraint value of any agent's run (negative: strictly inside).
    """

    def __init__(self, problem: Any, times: Any, y: Any, max_violation: float) -> None:
        self.times, self.y = np.asarray(times), np.asarray(y)
        margins = problem.margins(self.times, self.y)
        self.min_separation_margin = float(margins["separation"].min())
        self.min_clearance_margin = float(margins["clearance"].min())
        self.rmse = problem.rmse(self.times, self.y)
        self.max_violation = float(max_violation)

    def rmse_units(self) -> str:
        """Units of :attr:`rmse`."""
        return "m"


def fleet_scenario(robots: int) -> Any:
    """``scenarios/fleet_circle.toml`` with ``robots`` agents."""
    path = bundled_scenario("fleet_circle")
    data = copy.deepcopy(tomllib.loads(path.read_text()))
    data["fleet"]["robots"] = int(robots)
    return build_scenario(data, f"{path} (robots = {robots})")


def run_decentralized(
    cascades: list[Any],
    problem: Any,
    x0: Any,
    sim: dict[str, Any],
    t_final: float | None = None,
    counts: dict[str, int] | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Every robot's cascade run by :func:`flatctl.simulate` from its part of ``x0``: the times,
    the stacked positions and the largest constraint value of any robot. ``counts``: a dict
    the integrator's steps, right-hand-side and Jacobian evaluations summed over the robots
    are written into."""
    from ..engine.simulate import simulate

    ys, worst = [], -math.inf
    total = {"steps": 0, "rhs": 0, "jacobians": 0}
    for i, cascade in enumerate(cascades):
        r = simulate(cascade, x0[problem.fleet.state_slice(i)], t_final or problem.t_final, **sim)
        ys.append(r.y)
        worst = max(worst, r.max_violation())
        for key in total:
            total[key] += int(r.meta["integrator"][key])
    if counts is not None:
        counts.update(total)
    return r.times, np.hstack(ys), worst


def libraries(cascades: list[Any]) -> int:
    """How many compiled libraries the cascades' closed loops run on (0: the virtual machine;
    cascades whose loops differ only in numbers share one, :mod:`flatctl.engine.lifted`)."""
    paths = set()
    for cascade in cascades:
        for key, functions in cascade.closed_loop.cache.items():
            if isinstance(key, tuple) and key[0] == "loop_functions" and functions.library:
                paths.add(functions.library.path)
    return len(paths)


class _CPU:
    """Process CPU time of each call of a run (s): on this shared machine less inflated by the
    load than wall time."""

    def __init__(self, run: Any) -> None:
        self.run, self.times = run, []

    def __call__(self) -> Any:
        start = time.process_time()
        out = self.run()
        self.times.append(time.process_time() - start)
        return out

    def timed(self) -> list[float]:
        """The timed runs' CPU times (the warm-up, first, left out)."""
        return self.times[1:] or self.times


def fleet_case(
    robots: int,
    *,
    repeats: int = 1,
    solver: str = "ipopt",
    with_nmpc: bool = True,
    with_central: bool = False,
    quick: bool = False,
    jit: bool | None = True,
    ictvo_extra: int = 4,
) -> dict[str, Any]:
    """The ``fleet_coupled_<robots>`` record: IC-TVO (decentralized; centralized if asked) and
    the NMPC side by side, wall and process CPU times.

    ``jit``: the decentralized cascades compiled (default: every robot's loop has the same
    operations, so one library serves them all, :mod:`flatctl.engine.lifted`); the centralized
    cascade runs as the scenario says (the virtual machine: its one big loop would compile for
    minutes); ``ictvo_extra`` more timed IC-TVO runs after the alternating rounds."""
    from ..baselines import NMPC
    from ..engine.simulate import simulate

    sc = fleet_scenario(robots)
    problem = sc.fleet
    t_run = 0.5 if quick else problem.t_final
    sim = dict(sc.simulation)
    cascades = problem.decentralized()
    nmpc = NMPCRuns(lambda: NMPC.from_scenario(sc, solver=solver))

    def run_nmpc() -> tuple[np.ndarray, np.ndarray, float]:
        r = nmpc.run(sc.x0, t_run)
        return r.times, r.y, r.max_violation()

    def run_central() -> tuple[np.ndarray, np.ndarray, float]:
        r = simulate(sc.cascade, sc.x0, t_run, **sim)
        return r.times, r.y, r.max_violation()

    counts: dict[str, int] = {}
    own = dict(sim, jit=jit)
    cpu = {
        "ictvo": _CPU(lambda: run_decentralized(cascades, problem, sc.x0, own, t_run, counts)),
        "central": _CPU(run_central) if with_central else None,
        "nmpc": _CPU(run_nmpc) if with_nmpc else None,
    }
    timing = side_by_side(dict(cpu), repeats)
    ic = timing["ictvo"]
    for _ in range(ictvo_extra):  # IC-TVO is cheap: more timed runs, after the NMPC's
        ic["result"], wall = timed(cpu["ictvo"])
        ic["walls"].append(wall)
    ic["wall_s"], ic["wall_min_s"] = statistics.median(ic["walls"]), min(ic["walls"])
    cpu_s = {k: statistics.median(c.timed()) for k, c in cpu.items() if c is not None}
    cpu_min = {k: min(c.timed()) for k, c in cpu.items() if c is not None}
    for entry in timing.values():  # metrics outside the timed runs
        entry["result"] = FleetRun(problem, *entry["result"])
    ic, nm, ce = timing.get("ictvo"), timing.get("nmpc"), timing.get("central")
    record: dict[str, Any] = {
        "name": f"fleet_coupled_{robots}",
        "robots": int(robots),
        "coupled_pairs": len(problem.pairs),
        "t_final": t_run,
        "ictvo_runs": len(ic["walls"]),
        "ictvo_wall_s": ic["wall_s"],
        "ictvo_wall_min_s": ic["wall_min_s"],
        "ictvo_first_s": ic["first_s"],
        "ictvo_cpu_s": cpu_s["ictvo"],
        "ictvo_cpu_min_s": cpu_min["ictvo"],
        "ictvo_first_cpu_s": cpu["ictvo"].times[0],
        "ictvo_steps": counts["steps"],
        "ictvo_rhs": counts["rhs"],
        "ictvo_jacobians": counts["jacobians"],
        "ictvo_libraries": libraries(cascades),
        "nmpc_cpu_s": cpu_s.get("nmpc"),
        "ratio_cpu": cpu_s["nmpc"] / cpu_s["ictvo"] if nm else None,
        "nmpc_wall_s": nm["wall_s"] if nm else None,
        "ratio": nm["wall_s"] / ic["wall_s"] if nm else None,
        "nmpc_wall_min_s": nm["wall_min_s"] if nm else None,
        "ratio_min": nm["wall_min_s"] / ic["wall_min_s"] if nm else None,
        "min_separation_margin": ic["result"].min_separation_margin,
        "min_clearance_margin": ic["result"].min_clearance_margin,
        "ictvo_rmse": ic["result"].rmse,
        "ictvo_max_violation": finite(ic["result"].max_violation),
        "nmpc_rmse": nm["result"].rmse if nm else None,
        "nmpc_min_separation_margin": nm["result"].min_separation_margin if nm else None,
        "nmpc_min_clearance_margin": nm["result"].min_clearance_margin if nm else None,
        "central_wall_s": ce["wall_s"] if ce else None,
        "central_first_s": ce["first_s"] if ce else None,
        "central_cpu_s": cpu_s.get("central"),
        "central_min_separation_margin": ce["result"].min_separation_margin if ce else None,
        "controller": "decentralized (one cascade per robot, separations split at midpoints)"
        + (", compiled" if jit is not False else ", virtual machine"),
    }
    if nm:
        record["nmpc_failures"] = max(int(x.meta["failures"]) for x in nmpc.results)
    return record


def fleet_cases(
    *,
    quick: bool = False,
    repeats: int = 1,
    solver: str = "ipopt",
    nmpc_budget_s: float = 120.0,
    on_case: Any = None,
    robots: tuple[int, ...] | None = None,
) -> list[dict[str, Any]]:
    """Every ``fleet_coupled_N`` case. The NMPC runs at a size only while its previous size's run
    took less than half of ``nmpc_budget_s`` (the stacked NMPC's run time at least doubles when
    the fleet doubles), so it stops where it would not finish within the budget; the record says
    so.
    """
    from ..errors import FlatctlError

    sizes = robots or ((2,) if quick else ROBOTS)
    out, nmpc_last = [], 0.0
    for n in sizes:
        with_nmpc = nmpc_last < nmpc_budget_s / 2.0
        try:
            record = fleet_case(
                n,
                repeats=repeats,
                solver=solver,
                with_nmpc=with_nmpc,
                with_central=n <= 8,
                quick=quick,
            )
        except FlatctlError as exc:
            record = {
                "name": f"fleet_coupled_{n}",
                "robots": n,
                "error": f"{type(exc).__name__}: {exc}",
            }
        if not with_nmpc:
            record["nmpc_skipped"] = (
                f"the NMPC took {nmpc_last:.0f} s at the previous size; it would not finish in "
                f"{nmpc_budget_s:.0f} s"
            )
        elif record.get("nmpc_wall_s") is not None:
            nmpc_last = float(record["nmpc_wall_s"])
        out.append(record)
        if on_case is not None:
            on_case(record)
    return out
