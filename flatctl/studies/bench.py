"""The benchmark suite of ``flatctl bench``: IC-TVO and the NMPC side by side on scaling cases.

Cases: the bundled scenarios; the paper scenario with 1 / 10 / 100 half-spaces; run lengths of
5 / 50 / 500 s on a circle reference (exact at any length); fleets of 10 / 100 robots as one
CVODES batch (:mod:`flatctl.engine.batch`). Every case is built by
:func:`flatctl.scenario.builder.build_scenario`
from the tables of a scenario file, so a case runs the layers its scenario says. Times are
medians of whole runs after a warm-up, in one process (:mod:`flatctl.studies.compare`); speed is
measured and reported, never asserted.
"""

from __future__ import annotations

import copy
import functools
import math
import statistics
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..engine.batch import BatchSimulator, perturbed_starts
from ..engine.integrator import RUN_DEFAULTS
from ..errors import ConfigurationError, FlatctlError
from ..scenario.builder import (
    LAW_KEYS,
    WINDUP_KEYS,
    Scenario,
    build_scenario,
    bundled_scenario,
    load_scenario,
)
from .compare import NMPCRuns, finite, side_by_side, simulation_settings

__all__ = [
    "batch_case",
    "constraints_scenario",
    "horizon_scenario",
    "run_bench",
    "scenario_case",
]

HORIZON_NOTE = (
    "circle of radius 2 m at 1 m/s against a wall x <= 1.5 + 0.2 sin(0.3 t); "
    "output barrier c0 = 10, rate = 1, c_max = 18; "
    "input barrier capped at c_max = 1e3 when the scenario has no cap"
)


def _case_record(
    name: str, timing: dict[str, dict[str, Any]], nmpc_results: list[Any], **extra: Any
) -> dict[str, Any]:
    ic = timing.get("ictvo")
    nm = timing.get("nmpc")
    record: dict[str, Any] = {
        "name": name,
        "ictvo_wall_s": ic["wall_s"] if ic else None,
        "nmpc_wall_s": nm["wall_s"] if nm else None,
        "ratio": (nm["wall_s"] / ic["wall_s"]) if ic and nm else None,
        # min and median of the timed runs (the medians are the keys above), same run
        "ictvo_wall_min_s": ic["wall_min_s"] if ic else None,
        "nmpc_wall_min_s": nm["wall_min_s"] if nm else None,
        "ratio_min": (nm["wall_min_s"] / ic["wall_min_s"]) if ic and nm else None,
        "ictvo_runs": len(ic["walls"]) if ic else None,
    }
    if ic:
        r = ic["result"]
        counts = getattr(r, "meta", {}).get("integrator")
        if counts:  # CVODES steps, RHS and Jacobian evaluations of the last timed run
            record.update({f"ictvo_{k}": v for k, v in counts.items()})
        record["ictvo_rmse"] = finite(r.rmse() if callable(r.rmse) else r.rmse)
        record["ictvo_max_violation"] = finite(
            r.max_violation() if callable(r.max_violation) else r.max_violation
        )
        record["ictvo_first_s"] = ic["first_s"]
        if hasattr(r, "rmse_units"):
            record["rmse_units"] = r.rmse_units()
    if nm:
        r = nm["result"]
        last = r if isinstance(r, list) else [r]
        record["nmpc_rmse"] = finite(float(np.sqrt(np.mean([x.rmse() ** 2 for x in last]))))
        record["nmpc_max_violation"] = finite(max(x.max_violation() for x in last))
        timed = nmpc_results[len(last) :] or nmpc_results
        record["nmpc_per_step_ms"] = statistics.median(x.meta["per_step_ms"] for x in timed)
        record["nmpc_failures"] = max(int(x.meta["failures"]) for x in timed)
        record["nmpc_first_s"] = nm["first_s"]
    record.update(extra)
    return record


class _Metrics:
    """What a case record reads of a batch run: RMSE and largest constraint value."""

    def __init__(self, rmse: float, max_violation: float, units: str) -> None:
        self.rmse, self.max_violation, self.units = rmse, max_violation, units

    def rmse_units(self) -> str:
        """Units of :attr:`rmse`."""
        return self.units


def _nmpc_overrides(solver: str, jit: bool | None) -> dict[str, Any]:
    overrides: dict[str, Any] = {"solver": solver}
    if jit is not None:
        overrides["jit"] = jit
    return overrides


def scenario_case(
    name: str,
    scenario: Scenario,
    t_final: float,
    repeats: int,
    solver: str,
    jit: bool | None,
    with_nmpc: bool = True,
    **extra: Any,
) -> dict[str, Any]:
    """One scenario, IC-TVO and (optionally) the NMPC side by side; the case's JSON record."""
    from ..baselines import NMPC
    from ..engine.simulate import simulate

    sim = simulation_settings(scenario, jit=jit)
    overrides = _nmpc_overrides(solver, jit)
    nmpc = NMPCRuns(lambda: NMPC.from_scenario(scenario, **overrides))

    def run_ictvo() -> Any:
        return simulate(scenario.cascade, scenario.x0, t_final, **sim)

    runs = {
        "ictvo": run_ictvo,
        "nmpc": (lambda: nmpc.run(scenario.x0, t_final)) if with_nmpc else None,
    }
    # IC-TVO runs in bursts between the NMPC's runs, for a min and median of many samples
    timing = side_by_side(runs, repeats, burst={"ictvo": 0.3})
    return _case_record(name, timing, nmpc.results, t_final=t_final, **extra)


def extra_halfspaces(count: int, center: tuple[float, float], radius: float) -> list[dict]:
    """``count`` half-spaces tangent to a circle around the path (inactive walls), as scenario
    constraint tables."""
    tables = []
    for i in range(count):
        a = 2 * np.pi * (i + 0.5) / max(count, 1)
        nx, ny = math.cos(a), math.sin(a)
        offset = -(nx * center[0] + ny * center[1] + radius)
        tables.append({"type": "halfspace", "normal": [nx, ny], "offset": offset})
    return tables


#: The time-only output barrier ``flatctl tune`` found for the paper scenario (the search's
#: tuning, docs/tuning.md "Tuning the bundled scenarios"; kept in the comments of
#: scenarios/wmr_paper.toml): ``c(t) = 1 / (exp(-rate t) / c0 + 1 / c_max)``. The bundled
#: scenario runs the anticipating law with the anti-windup and a barrier 16 times as sharp; a
#: time-only barrier that sharp loses the paper's wall (t = 4.05 s), and the anticipating law keeps
#: states per constraint, so the constraint-count case runs the search's time-only tuning, under
#: which the paper's run keeps its wall (docs/tuning.md, the validation table).
TIME_ONLY_BARRIER = {"c0": 3.704, "rate": 0.1202, "c_max": 17.48}

CONSTRAINTS_NOTE = (
    "the paper scenario with count - 1 inactive half-spaces tangent to a circle of 6 m around "
    "(2, -2.5), under the search's time-only output barrier (c0 = 3.704, rate = 0.1202, "
    "c_max = 17.48; no anticipating law, no anti-windup: the bundled law keeps 4 states per "
    "constraint, and a time-only barrier as sharp as the bundled one loses the wall)"
)


def constraints_scenario(base: dict[str, Any], count: int, path: str = "<bench>") -> Scenario:
    """The constraint-count case: the scenario's tables with ``count - 1`` inactive half-spaces
    added to its output constraints (tangent to a circle of radius 6 m around ``(2, -2.5)``),
    under the search's time-only output barrier (:data:`TIME_ONLY_BARRIER`).

    The bundled law is not run here: the anticipating law (``law = "anticipating"``) keeps a
    state per constraint, so its closed loop would grow with the count whatever the barrier
    does; and its barrier, 16 times the search's, is sharp only because the law and the
    anti-windup (``anti_windup = true``) ride with it: time-only, it loses the paper's wall.
    The law's and the anti-windup's keys are dropped and the output barrier is the one the
    search found for the time-only law, so every count runs a loop that keeps its walls; the
    rest of the scenario (reach, target system, input layer, reference) is as bundled.

    Parameters
    ----------
    base : dict
        The tables of the paper scenario (``Scenario.data``).
    count : int
        Output constraints in all (>= 1): the scenario's wall and ``count - 1`` inactive ones.
    path : str
        Where the scenario is said to come from (error messages).
    """
    data = copy.deepcopy(base)
    output = data["output_layer"]
    for key in (*LAW_KEYS, *WINDUP_KEYS, "c"):
        output.pop(key, None)
    output.update(TIME_ONLY_BARRIER)
    output["constraints"] = list(output.get("constraints", []))
    output["constraints"] += extra_halfspaces(count - 1, (2.0, -2.5), 6.0)
    return build_scenario(data, path)


def horizon_scenario(base: dict[str, Any], length: float) -> Scenario:
    """The run-length case: the paper scenario's tables with a circle reference of radius 2 m at
    1 m/s, a wall ``x <= 1.5 + 0.2 sin(0.3 t)``, the start ``(0, -2, 0, 1)`` and a plain output
    barrier (``c0 = 10, rate = 1, c_max = 18``, no reach: the scenario's schedule is timed for its
    own wall); the input layer as the scenario says, its barrier capped at ``c_max = 1e3`` when
    the scenario has no cap.

    Parameters
    ----------
    base : dict
        The tables of the paper scenario (``Scenario.data``).
    length : float
        Run length (s).
    """
    data = copy.deepcopy(base)
    data["initial"] = {"state": [0.0, -2.0, 0.0, 1.0]}
    data["simulation"] = dict(data.get("simulation", {}), t_final=float(length))
    data["reference"] = {
        "type": "circle",
        "center": [0.0, 0.0],
        "radius": 2.0,
        "rate": 0.5,
        "phase": -np.pi / 2,
    }
    output = {k: v for k, v in data["output_layer"].items() if k in ("poles", "coefficients")}
    output.update(c0=10.0, rate=1.0, c_max=18.0)
    output["constraints"] = [
        {"type": "halfspace", "normal": [1.0, 0.0], "offset": "-1.5 - 0.2 * sin(0.3 * t)"}
    ]
    data["output_layer"] = output
    if "input_layer" in data and "c" not in data["input_layer"]:
        data["input_layer"].setdefault("c_max", 1e3)
    data["name"] = f"wmr_horizon_{length:g}s"
    return build_scenario(data, f"{base.get('name', 'wmr_paper')} (run-length case)")


def batch_case(
    name: str,
    scenario: Scenario,
    robots: int,
    t_final: float,
    repeats: int,
    solver: str,
    jit: bool | None,
    with_nmpc: bool,
    seed: int = 0,
) -> dict[str, Any]:
    """``robots`` copies of the scenario's plant from perturbed starts, as one batch.

    IC-TVO: one :class:`~flatctl.engine.batch.BatchSimulator` run (one stacked CVODES call); the
    time of
    ``robots`` separate ``simulate`` calls is reported too (``ictvo_loop_wall_s``). NMPC: one
    independent NLP per robot and sample, so ``robots`` separate runs.
    """
    from ..baselines import NMPC
    from ..engine.simulate import simulate

    sim = simulation_settings(scenario, jit=jit)
    x0s = perturbed_starts(scenario.x0, robots, seed)
    fleet = BatchSimulator(
        scenario.cascade,
        robots,
        t_final,
        dt=sim.get("dt"),
        rtol=sim.get("rtol", RUN_DEFAULTS.rtol),
        atol=sim.get("atol", RUN_DEFAULTS.atol),
        jit=bool(sim.get("jit")),
        reference=scenario.cost.reference,
    )

    units = ", ".join(dict.fromkeys(u for u in scenario.system.output_units if u))

    def run_ictvo() -> _Metrics:
        run = fleet.run(x0s)
        return _Metrics(run.rmse, run.max_violation, units)

    def run_loop() -> None:
        for x in x0s:
            simulate(scenario.cascade, x, t_final, **sim)

    overrides = _nmpc_overrides(solver, jit)
    nmpc = NMPCRuns(lambda: NMPC.from_scenario(scenario, **overrides))

    def run_nmpc() -> list[Any]:
        return [nmpc.run(x, t_final) for x in x0s]

    timing = side_by_side(
        {"ictvo": run_ictvo, "loop": run_loop, "nmpc": run_nmpc if with_nmpc else None}, repeats
    )
    loop_timing = timing.pop("loop")
    note = "IC-TVO: one stacked CVODES call for the whole batch; NMPC: one run per robot"
    if not with_nmpc:
        note += "; NMPC not run at this size (one NLP per robot and sample)"
    return _case_record(
        name,
        timing,
        nmpc.results,
        robots=robots,
        t_final=t_final,
        ictvo_loop_wall_s=loop_timing["wall_s"],
        note=note,
    )


@functools.lru_cache(maxsize=4)
def _fleet_scenario(text: str) -> Scenario:
    """The scenario of a fleet task, built once per worker process and scenario text."""
    return build_scenario(tomllib.loads(text), "<fleet>", text=text)


def fleet_run(task: dict[str, Any]) -> dict[str, Any]:
    """One robot of a fleet as an independent sweep task (``flatctl.sweep``).

    Parameters
    ----------
    task : dict
        ``{"scenario": TOML text, "x0": start, "t_final": s, "index": robot}``: small and
        picklable; each worker builds (and caches) the closed loop itself.

    Returns
    -------
    dict
        ``index``, ``rmse``, ``max_violation`` and ``wall_s`` of the run.
    """
    from ..engine.simulate import simulate

    scenario = _fleet_scenario(task["scenario"])
    sim = simulation_settings(scenario, jit=None)
    result = simulate(scenario.cascade, task["x0"], task["t_final"], check=False, **sim)
    return {
        "index": task["index"],
        "rmse": result.rmse(),
        "max_violation": result.max_violation(),
        "wall_s": result.meta["wall_s"],
    }


def fleet_sweep_case(path: Path, robots: int, workers: int, seed: int = 0) -> dict[str, Any]:
    """``robots`` perturbed starts of a scenario as independent runs on the sweep executor.

    Parameters
    ----------
    path : Path
        The scenario file.
    robots : int
        Number of independent runs.
    workers : int
        Local Dask workers (1: in process).
    seed : int
        Seed of the perturbed starts (the batch cases' draw).

    Returns
    -------
    dict
        The case record: ``ictvo_sweep_wall_s`` (all runs, cluster started), the mean run,
        and the worst constraint value over the fleet.
    """
    import time

    from .sweep import sweep

    text = path.read_text()
    sc = load_scenario(path)
    x0s = perturbed_starts(sc.x0, robots, seed)
    tasks = [
        {"scenario": text, "x0": [float(v) for v in x], "t_final": sc.t_final, "index": i}
        for i, x in enumerate(x0s)
    ]
    start = time.perf_counter()
    records = sweep(tasks, fleet_run, workers=workers, progress=False, quiet=True)
    wall = time.perf_counter() - start
    failed = [r for r in records if "error" in r]
    worst = max((r["max_violation"] for r in records if "max_violation" in r), default=None)
    return {
        "name": f"wmr_fleet_{robots}_sweep_{workers}w",
        "ictvo_wall_s": None,
        "nmpc_wall_s": None,
        "ratio": None,
        "robots": robots,
        "workers": workers,
        "ictvo_sweep_wall_s": wall,
        "run_mean_s": float(np.mean([r["wall_s"] for r in records if "wall_s" in r] or [np.nan])),
        "max_violation": worst,
        "failed": len(failed),
        "note": "independent runs as Dask tasks (cluster start and per-worker builds included)",
    }


def _empty(name: str, **why: str) -> dict[str, Any]:
    return {"name": name, "ictvo_wall_s": None, "nmpc_wall_s": None, "ratio": None, **why}


def run_bench(
    *,
    quick: bool = False,
    repeats: int | None = None,
    solver: str = "ipopt",
    on_case: Callable[[dict[str, Any]], Any] | None = None,
    only: Any = None,
    fleet_sizes: tuple[int, ...] | None = None,
) -> dict[str, Any]:
    """The benchmark suite; returns ``{"cases": [...]}`` (see ``flatctl bench --help``).

    A case that raises a :class:`~flatctl.errors.FlatctlError` is recorded with an ``"error"``
    (its class and message) and null times; a bundled scenario that is missing, with a
    ``"skipped"``.

    Parameters
    ----------
    quick : bool
        Short runs and small sizes (for tests): 0.5 s runs, 1 and 10 constraints, run lengths
        0.5 and 1 s, a batch of 2, one timed repeat, no JIT.
    repeats : int, optional
        Timed runs per controller and case after a warm-up (default 3, quick 1).
    solver : {"ipopt", "fatrop", "sqpmethod"}
        NMPC solver for every case.
    on_case : callable, optional
        Receives each case's record when it is finished.
    only : collection of str, optional
        Run only the cases of these names (``"build_table"``: the build table; ``"fleet"``:
        only the ``fleet_coupled_N`` cases of :mod:`flatctl.studies.fleet_bench`); default all.
    fleet_sizes : tuple of int, optional
        Their fleet sizes (default 2, 4, 8, 16, 32; quick: 2).
    """
    from .fleet_bench import fleet_cases

    if only is not None and "fleet" in only:
        reps = 1 if repeats is None else int(repeats)
        cases = fleet_cases(
            quick=quick, repeats=reps, solver=solver, on_case=on_case, robots=fleet_sizes
        )
        return {"cases": cases}
    reps = (1 if quick else 3) if repeats is None else int(repeats)
    jit = False if quick else None
    short = 0.5 if quick else None
    cases: list[dict[str, Any]] = []

    def record(entry: dict[str, Any]) -> None:
        cases.append(entry)
        if on_case is not None:
            on_case(entry)

    def guarded(name: str, build: Callable[[], dict[str, Any]]) -> None:
        if only is not None and name not in only:
            return
        try:
            record(build())
        except FlatctlError as exc:
            record(_empty(name, error=f"{type(exc).__name__}: {exc}"))

    for name in ("wmr_paper", "double_integrator", "planar_quadrotor"):
        try:
            path = bundled_scenario(name)
        except ConfigurationError:
            record(_empty(name, skipped=f"no scenario file {name}.toml"))
            continue

        def build(path: Path = path, name: str = name) -> dict[str, Any]:
            from .speed import case_fields

            sc = load_scenario(path)
            entry = scenario_case(
                name, sc, short or sc.t_final, reps, solver, jit, scenario_name=sc.name
            )
            if quick and name != "wmr_paper":  # quick: the speed fields of one case only
                return entry
            return {**entry, **case_fields(sc, quick)}  # eval_us, update_us, c_update_us

        guarded(name, build)

    wmr_path = bundled_scenario("wmr_paper")
    data = tomllib.loads(wmr_path.read_text())
    for count in (1, 10) if quick else (1, 10, 100, 300, 1000):

        def build_c(count: int = count) -> dict[str, Any]:
            sc = constraints_scenario(data, count, f"{wmr_path} + {count - 1} half-spaces")
            return scenario_case(
                f"wmr_constraints_{count}",
                sc,
                short or sc.t_final,
                reps,
                solver,
                jit,
                with_nmpc=count <= 100,
                output_constraints=count,
                note=CONSTRAINTS_NOTE + ("" if count <= 100 else "; NMPC not run"),
            )

        guarded(f"wmr_constraints_{count}", build_c)

    for length in (0.5, 1.0) if quick else (5.0, 50.0, 500.0):

        def build_h(length: float = length) -> dict[str, Any]:
            sc = horizon_scenario(data, length)
            note = HORIZON_NOTE + ("" if length <= 50.0 else "; NMPC not run (15 000 solves)")
            return scenario_case(
                f"wmr_horizon_{length:g}s",
                sc,
                length,
                reps if length < 500.0 else min(reps, 1),
                solver,
                jit,
                with_nmpc=length <= 50.0,
                note=note,
            )

        guarded(f"wmr_horizon_{length:g}s", build_h)

    base = load_scenario(wmr_path)
    for robots in (2,) if quick else (10, 100):

        def build_b(robots: int = robots) -> dict[str, Any]:
            return batch_case(
                f"wmr_batch_{robots}",
                base,
                robots,
                short or base.t_final,
                reps,
                solver,
                jit,
                with_nmpc=robots <= 10,
            )

        guarded(f"wmr_batch_{robots}", build_b)
    for workers in (1,) if quick else (1, 2):
        guarded(
            f"wmr_fleet_sweep_{workers}w",
            lambda workers=workers: fleet_sweep_case(wmr_path, 2 if quick else 100, workers),
        )
    if only is None:  # a subset by name runs no fleet case (``only=["fleet"]``: above)
        for entry in fleet_cases(quick=quick, solver=solver, robots=fleet_sizes):
            record(entry)
    if quick:
        return {"cases": cases}
    from .campaign import measure_sweep  # a 400-run campaign on 1 worker and on 2

    guarded(
        "campaign_sweep_400", lambda: {"name": "campaign_sweep_400", **measure_sweep(400, 0, 2)}
    )
    from .speed import build_table  # build + first run against 1..1000 half-spaces, cold cache

    if only is not None and "build_table" not in only:
        return {"cases": cases}
    return {"cases": cases, "build_table": build_table()}
