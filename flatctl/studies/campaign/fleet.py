"""Fleet campaign: random fleet problems, each run and checked for silent violations.

The fleet counterpart of the single-robot campaign, on the same executor
(:func:`flatctl.studies.sweep.sweep`: in process, a local Dask cluster or a running scheduler,
records appended as runs finish, ``resume``) and the same independent check
(:func:`~flatctl.studies.campaign.check.check_result`). Run ``i`` of seed ``s`` draws from
``numpy.random.default_rng([s, i])`` (:func:`generate_fleet`), so any run is reproduced alone:

- a swap: 2 to 4 wheeled robots on a circle swap to their antipodes, or 4 at the corners of a
  square swap diagonally; the layout turned by a random angle, each reference's ends jittered
  (so the paths are not symmetric), bent to their right by a random amount, a random duration and
  minimum distance; each robot starts off its reference by a random offset;
- 0 to 2 moving discs of random radius on random straight paths (some with a sideways wobble)
  through the middle of the layout at random times and speeds;
- random acceleration, turn-rate and (most of the time) speed limits;
- the centralized cascade (one on the stacked fleet) or the decentralized one (one cascade per
  robot, separations split at the references' midpoint), at random.

A draw is kept only if the problem is well posed, checked on the references: no two references
closer than half the minimum distance (so no pair needs to leave its path by more than a quarter
of it; crossing references would be refused by the separation itself), each reference at least
``radius / 2 + 0.1`` m from every disc's centre (it may run into a disc, not through its centre,
where the keep-out normal turns arbitrarily fast), starts and goals at least ``radius + 0.3`` m
outside the discs, starts strictly inside every constraint, and the references' speeds within
70 % of the speed limit. An ill-posed part is drawn again (a disc at most 30 times, then dropped).

Each error-free run is checked independently of the simulator's guards: every constraint object
of every cascade re-evaluated on the 1 kHz samples (``check_result``: strictly negative, finite,
complete, regular, state limits kept), and the true smallest pairwise distance and disc clearance
of the stacked positions (:meth:`FleetProblem.margins`) strictly positive at every sample. A run
that fails any without an error is a *silent violation*.
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ...engine.simulate import simulate
from ...errors import ConfigurationError, FlatctlError
from ...registry import load_system
from ...scenario.fleet import WMR_TUNING, FleetProblem, circle_swap, square_swap, swap_references
from ..records import message_of
from .check import check_result
from .execute import run_tasks
from .generate import CampaignScenario, _state_limit_checks
from .report import format_report, summarize

__all__ = [
    "TUNINGS",
    "FleetDraw",
    "check_fleet",
    "fleet_task",
    "fleet_tasks",
    "format_fleet_report",
    "generate_fleet",
    "run_fleet_campaign",
    "run_fleet_one",
    "simulate_fleet",
]

#: Layer tunings a fleet campaign can run: the layers' own defaults (what the fleet scenarios
#: use) or the bundled single-robot WMR scenario's.
TUNINGS = ("defaults", "wmr")

#: Integrator settings of every run: the fleet scenarios' (1 kHz samples).
SIMULATION = {"method": "cvodes", "rtol": 1e-6, "atol": 1e-8, "dt": 1e-3, "max_num_steps": 500}


class FleetDraw:
    """One drawn fleet problem: the :class:`FleetProblem`, the start, the controller and a
    JSON-ready description.

    Attributes
    ----------
    problem : FleetProblem
    x0 : ndarray, shape (n,)
        The stacked start (each robot off its reference by ``offsets``).
    controller : {"centralized", "decentralized"}
    layout : str
        ``"circle_<N>"`` or ``"square_4"``.
    description : dict
        The drawn parameters.
    """

    def __init__(
        self,
        problem: FleetProblem,
        x0: np.ndarray,
        controller: str,
        layout: str,
        description: dict[str, Any],
    ) -> None:
        self.problem, self.x0, self.controller = problem, x0, controller
        self.layout, self.description = layout, description


def _rotation(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def _ref_samples(refs: list[Any], t_final: float, n: int = 401) -> tuple[np.ndarray, np.ndarray]:
    times = np.linspace(0.0, t_final, n)
    return times, np.stack([r.numeric(times) for r in refs])


def _disc_center(p: np.ndarray, v: np.ndarray, tc: float, wobble: float, omega: float) -> Any:
    """``o(t) = p + v (t - tc) + wobble sin(omega t) v_perp / |v|`` (m), a callable of t."""
    side = np.array([-v[1], v[0]]) / max(float(np.linalg.norm(v)), 1e-12)

    def center(t: Any) -> list[Any]:
        w = wobble * ca.sin(omega * t)
        return [p[k] + v[k] * (t - tc) + w * side[k] for k in range(2)]

    return center


def _center_numeric(center: Any, times: np.ndarray) -> np.ndarray:
    t = ca.SX.sym("t")
    f = ca.Function("center", [t], [ca.vertcat(*center(t))]).map(times.size)
    return np.asarray(f(times.reshape(1, -1)), float).T


def _draw_disc(
    rng: np.random.Generator,
    k: int,
    scale: float,
    t_final: float,
    times: np.ndarray,
    refs: np.ndarray,
) -> dict[str, Any] | None:
    """A disc well posed against every reference (at most 30 draws), or None."""
    for _ in range(30):
        radius = float(rng.uniform(0.2, 0.6))
        p = rng.uniform(-0.6, 0.6, 2) * scale
        heading = rng.uniform(0.0, 2 * np.pi)
        v = float(rng.uniform(0.05, 0.4)) * np.array([np.cos(heading), np.sin(heading)])
        tc = float(rng.uniform(0.2, 0.8) * t_final)
        wobble = float(rng.uniform(0.1, 0.4)) if rng.random() < 0.3 else 0.0
        omega = float(rng.uniform(0.3, 1.0))
        center = _disc_center(p, v, tc, wobble, omega)
        o = _center_numeric(center, times)  # (S, 2)
        dist = np.linalg.norm(refs - o[None], axis=2)  # (N, S)
        if dist.min() < 0.5 * radius + 0.1:
            continue
        if dist[:, 0].min() < radius + 0.3 or dist[:, -1].min() < radius + 0.3:
            continue
        return {
            "center": center,
            "radius": radius,
            "name": f"disc{k}",
            "_desc": {
                "radius": radius,
                "crossing_point": p.tolist(),
                "velocity": v.tolist(),
                "crossing_time": tc,
                "wobble": wobble,
                "wobble_rate": omega,
            },
        }
    return None


def _tuning(name: str) -> tuple[dict[str, Any], dict[str, Any]]:
    if name not in TUNINGS:
        raise ConfigurationError(f"fleet campaign: tuning must be one of {TUNINGS}, got {name!r}")
    if name == "wmr":
        return dict(WMR_TUNING["output"]), dict(WMR_TUNING["input"])
    return {}, {}


def generate_fleet(seed: int, index: int, tuning: str = "defaults") -> FleetDraw:
    """Draw fleet problem ``index`` of the campaign seeded by ``seed`` (reproducible on its own).

    Parameters
    ----------
    seed, index : int
        The run (drawn from ``default_rng([seed, index])``).
    tuning : {"defaults", "wmr"}
        The layers' tuning (:data:`TUNINGS`).

    Returns
    -------
    FleetDraw

    Raises
    ------
    FlatctlError
        Whatever the library raises while building the problem (counted by the campaign).
    """
    output, inputs = _tuning(tuning)
    rng = np.random.default_rng([int(seed), int(index)])
    square = rng.random() < 0.25
    robots = 4 if square else int(rng.integers(2, 5))
    scale = float(rng.uniform(1.5, 2.5))  # circle radius, half the square's side (m)
    t_final = round(float(rng.uniform(5.0, 8.0)), 2)
    angle = float(rng.uniform(0.0, 2 * np.pi))
    if square:
        base_starts, base_goals = square_swap(2.0 * scale)
    else:
        base_starts, base_goals = circle_swap(robots, scale)
    turn = _rotation(angle)
    base_starts, base_goals = base_starts @ turn.T, base_goals @ turn.T
    for _ in range(100):
        distance = float(rng.uniform(0.3, 0.7))
        bend = float(rng.uniform(0.2, 0.8))
        starts = base_starts + rng.uniform(-0.25, 0.25, base_starts.shape)
        goals = base_goals + rng.uniform(-0.25, 0.25, base_goals.shape)
        refs = swap_references(starts, goals, t_final, bend=bend)
        times, r = _ref_samples(refs, t_final)
        gaps = [
            np.linalg.norm(r[i] - r[j], axis=1).min()
            for i in range(robots)
            for j in range(i + 1, robots)
        ]
        if min(gaps) >= 0.5 * distance:
            break
    else:  # pragma: no cover - a bend of 0.2 m already keeps the drawn layouts apart
        raise ConfigurationError(f"fleet campaign: run {index} drew no well-posed references")
    n_discs = int(rng.choice([0, 1, 2], p=[0.15, 0.55, 0.30]))
    discs = [_draw_disc(rng, k, scale, t_final, times, r) for k in range(n_discs)]
    discs = [d for d in discs if d is not None]
    a_max, w_max = float(rng.uniform(1.0, 2.5)), float(rng.uniform(1.5, 3.0))
    speed = np.linalg.norm(np.gradient(r, times, axis=1), axis=2).max()
    speed_max = float(rng.uniform(1.2, 2.0)) if rng.random() < 0.7 else None
    if speed_max is not None:
        speed_max = max(speed_max, float(speed) / 0.7)
    offsets = [rng.uniform(-0.1, 0.1, 2) for _ in range(robots)]
    controller = "centralized" if rng.random() < 0.3 else "decentralized"
    agents = [load_system("wmr") for _ in range(robots)]
    problem = FleetProblem(
        agents,
        refs,
        distance,
        t_final,
        obstacles=[{k: v for k, v in d.items() if k != "_desc"} for d in discs],
        input_lower=[-a_max, -w_max],
        input_upper=[a_max, w_max],
        speed_max=speed_max,
        output=output,
        input=inputs,
    )
    x0 = problem.initial_state(np.array(offsets))
    layout = f"square_{robots}" if square else f"circle_{robots}"
    description = {
        "index": int(index),
        "layout": layout,
        "robots": robots,
        "t_final": t_final,
        "angle": angle,
        "starts": starts.tolist(),
        "goals": goals.tolist(),
        "bend": bend,
        "distance": distance,
        "offsets": [o.tolist() for o in offsets],
        "discs": [d["_desc"] for d in discs],
        "discs_dropped": n_discs - len(discs),
        "input_upper": [a_max, w_max],
        "speed_max": speed_max,
        "reference_gap_min": float(min(gaps)),
        "controller": controller,
        "tuning": tuning,
    }
    return FleetDraw(problem, x0, controller, layout, description)


def _layer_constraints(cascade: Any) -> tuple[list[Any], list[Any]]:
    """The output and input layers' constraints of a two-layer cascade."""
    layers = list(cascade.layers)
    return list(layers[0].constraints), list(layers[1].constraints)


def _checked_scenario(
    index: int, system: Any, cascade: Any, x0: Any, t_final: float, simulation: dict[str, Any]
) -> CampaignScenario:
    out_cons, in_cons = _layer_constraints(cascade)
    return CampaignScenario(
        index=int(index),
        system_name=type(system).__name__,
        system=system,
        cascade=cascade,
        x0=np.asarray(x0, float),
        t_final=t_final,
        simulation=dict(simulation),
        output_constraints=out_cons,
        input_constraints=in_cons,
        output_relaxed=False,
        input_relaxed=False,
        state_limits=_state_limit_checks(system, in_cons),
    )


def simulate_fleet(
    problem: FleetProblem,
    x0: Any,
    controller: str = "decentralized",
    simulation: dict[str, Any] | None = None,
    index: int = 0,
    where: dict[str, Any] | None = None,
) -> tuple[list[tuple[CampaignScenario, Any]], list[str]]:
    """Run a fleet problem with the centralized cascade or one cascade per robot.

    Parameters
    ----------
    problem : FleetProblem
    x0 : array_like, shape (n,)
        The stacked start.
    controller : {"centralized", "decentralized"}
    simulation : dict, optional
        :func:`flatctl.simulate` keywords (default :data:`SIMULATION`, no JIT).
    index : int
        Run number (for the checked scenarios).
    where : dict, optional
        Receives ``"agent"``: the name of the cascade being run (``"fleet"`` for the
        centralized one), so that a caller catching an error knows whose run raised.

    Returns
    -------
    runs : list of (CampaignScenario, Result)
        Each cascade's checkable scenario (its constraints) and result, for :func:`check_fleet`.
    names : list of str
        A name per run.

    Raises
    ------
    FlatctlError
        Whatever a run raises (the constraint lost, the integrator's failure).
    """
    if controller not in ("centralized", "decentralized"):
        raise ConfigurationError(
            f"fleet campaign: controller must be centralized or decentralized, got {controller!r}"
        )
    sim = {"jit": False, **(SIMULATION if simulation is None else simulation)}
    x0 = np.asarray(x0, float)
    if controller == "centralized":
        cascades, systems, starts = [problem.centralized()], [problem.fleet], [x0]
        names = ["fleet"]
    else:
        cascades = problem.decentralized()
        systems = list(problem.fleet.agents)
        starts = [x0[problem.fleet.state_slice(i)] for i in range(len(systems))]
        names = list(problem.fleet.names)
    where = {} if where is None else where
    runs = []
    for cascade, system, start, name in zip(cascades, systems, starts, names, strict=True):
        where["agent"] = name
        result = simulate(cascade, start, problem.t_final, check=False, **sim)
        checked = _checked_scenario(index, system, cascade, start, problem.t_final, sim)
        runs.append((checked, result))
    where["agent"] = None
    return runs, names


def check_fleet(
    problem: FleetProblem, runs: list[tuple[CampaignScenario, Any]], label: list[str]
) -> tuple[list[str], dict[str, float]]:
    """Problems of an error-free fleet run, found without the simulator's guards.

    Parameters
    ----------
    problem : FleetProblem
    runs : list of (CampaignScenario, Result)
        One per cascade (one for the centralized controller, one per robot otherwise).
    label : list of str
        A name per run, prefixed to its problems.

    Returns
    -------
    problems : list of str
        Empty when every constraint of every cascade is strictly negative at every sample and
        the true distances and clearances are strictly positive.
    metrics : dict
        ``min_separation_margin``, ``min_clearance_margin`` (m; None without discs),
        ``max_violation`` (largest constraint value of any run), ``rmse`` (m).
    """
    problems: list[str] = []
    for (scenario, result), name in zip(runs, label, strict=True):
        found, _ = check_result(scenario, result)
        problems += [f"{name}: {p}" for p in found]
    if problems:
        return problems, {}
    times = np.asarray(runs[0][1].times, float)
    y = np.hstack([np.asarray(r.y, float) for _, r in runs])
    margins = problem.margins(times, y)
    clearance = float(margins["clearance"].min())
    metrics = {
        "min_separation_margin": float(margins["separation"].min()),
        "min_clearance_margin": clearance if np.isfinite(clearance) else None,
        "max_violation": float(max(r.max_violation() for _, r in runs)),
        "rmse": problem.rmse(times, y),
    }
    for key, what in (("separation", "pairwise distance - d"), ("clearance", "disc clearance")):
        values = margins[key]
        if not np.all(values > 0):
            j = int(np.argmin(values))
            problems.append(
                f"smallest {what} = {values[j]:.4g} m <= 0 at t = {times[j]:.4f} s without an error"
            )
    return problems, metrics


def run_fleet_one(seed: int, index: int, tuning: str = "defaults") -> dict[str, Any]:
    """Draw, simulate and check fleet run ``index``; returns a JSON-ready record.

    Returns
    -------
    dict
        ``index``, ``system`` (the layout, ``"circle_3"``), ``robots``, ``controller``,
        ``discs``, ``status`` (``"ok"``, ``"error"`` or ``"violation"``); for an error ``error``
        (class name), ``flatctl``, ``stage``, ``agent``, ``time``, ``message`` and ``scenario``
        (the draw); for a violation ``problems`` and ``scenario``; for a checked run
        ``min_separation_margin``, ``min_clearance_margin``, ``max_violation``, ``rmse``; and
        ``wall_s``.
    """
    start = _time.perf_counter()
    record: dict[str, Any] = {"index": int(index), "system": None, "status": "ok"}
    stage, where = "build", {"agent": None}
    draw: FleetDraw | None = None
    try:
        draw = generate_fleet(seed, index, tuning)
        problem = draw.problem
        record.update(
            system=draw.layout,
            robots=problem.fleet.n_agents,
            controller=draw.controller,
            discs=len(problem.obstacles),
        )
        stage = "simulate"
        runs, names = simulate_fleet(problem, draw.x0, draw.controller, index=index, where=where)
    except Exception as exc:  # counted by class; non-flatctl classes are library bugs
        record.update(
            status="error",
            error=type(exc).__name__,
            flatctl=isinstance(exc, FlatctlError),
            stage=stage,
            agent=where["agent"],
            message=message_of(exc),
            time=exc.time if isinstance(exc, FlatctlError) else None,
        )
        if record["system"] is None:
            record["system"] = "draw"
        if draw is not None:
            record["scenario"] = draw.description
    else:
        problems, metrics = check_fleet(problem, runs, names)
        record.update(metrics)
        if problems:
            record.update(status="violation", problems=problems, scenario=draw.description)
    record["wall_s"] = _time.perf_counter() - start
    return record


def fleet_task(task: dict[str, Any]) -> dict[str, Any]:
    """A sweep task's run: ``{"seed", "index", "tuning"}`` -> :func:`run_fleet_one`'s record
    (module-level, so that Dask workers import it; the problem is drawn on the worker)."""
    return run_fleet_one(int(task["seed"]), int(task["index"]), task.get("tuning", "defaults"))


def fleet_tasks(n: int, seed: int, tuning: str = "defaults") -> list[dict[str, Any]]:
    """The ``n`` tasks of the fleet campaign seeded by ``seed``."""
    _tuning(tuning)
    return [
        {"kind": "fleet", "seed": int(seed), "index": i, "tuning": tuning} for i in range(int(n))
    ]


def _fleet_summary(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Fleet figures over the checked runs: smallest margins, RMSE, counts by controller."""
    ok = [r for r in records if r["status"] == "ok"]
    by_controller: dict[str, dict[str, int]] = {}
    for r in records:
        row = by_controller.setdefault(str(r.get("controller")), {"runs": 0, "ok": 0})
        row["runs"] += 1
        row["ok"] += r["status"] == "ok"

    def smallest(key: str) -> float | None:
        values = [r[key] for r in ok if r.get(key) is not None and np.isfinite(r[key])]
        return float(min(values)) if values else None

    rmse = [float(r["rmse"]) for r in ok if r.get("rmse") is not None]
    return {
        "min_separation_margin": smallest("min_separation_margin"),
        "min_clearance_margin": smallest("min_clearance_margin"),
        "rmse_median": float(np.median(rmse)) if rmse else None,
        "rmse_p90": float(np.percentile(rmse, 90)) if rmse else None,
        "by_controller": dict(sorted(by_controller.items())),
    }


def run_fleet_campaign(
    n: int,
    seed: int = 0,
    *,
    tuning: str = "defaults",
    progress: Callable[[int, dict[str, Any]], None] | None = None,
    workers: int | None = 1,
    scheduler: str | None = None,
    client: Any = None,
    records: str | Path | None = None,
    resume: bool = False,
    show_progress: bool | None = False,
    quiet: bool = True,
    batch: int = 1,
) -> dict[str, Any]:
    """Run ``n`` drawn fleet problems on :func:`flatctl.studies.sweep.sweep`; count silent
    violations and errors by class.

    Parameters are those of :func:`flatctl.studies.campaign.run_campaign` (without the NMPC),
    and ``tuning`` (:data:`TUNINGS`).

    Returns
    -------
    dict
        :func:`~flatctl.studies.campaign.summarize`'s report (``by_system`` is by layout) with
        ``kind = "fleet"``, ``tuning``, ``wall_s`` (the sum of the runs' own wall times),
        ``elapsed_s`` (this call's), ``min_separation_margin`` and ``min_clearance_margin``
        (smallest over the checked runs, m), ``rmse_median``, ``rmse_p90`` (m) and
        ``by_controller``.
    """
    n, seed = int(n), int(seed)
    if n < 0:
        raise ValueError(f"run_fleet_campaign: n must be >= 0, got {n}")

    def summary(done: list[dict[str, Any]], elapsed_s: float) -> dict[str, Any]:
        # wall_s stays summarize's: the sum of the runs' own times (those resumed from the file too)
        report = {"kind": "fleet", "tuning": tuning, **summarize(done, seed)}
        return {**report, **_fleet_summary(done), "elapsed_s": elapsed_s}

    return run_tasks(
        fleet_tasks(n, seed, tuning),
        fleet_task,
        summary,
        description="fleet campaign",
        progress=progress,
        workers=workers,
        scheduler=scheduler,
        client=client,
        records=records,
        resume=resume,
        show_progress=show_progress,
        quiet=quiet,
        batch=batch,
    )


def format_fleet_report(report: dict[str, Any]) -> str:
    """The campaign's text table (by layout) and the fleet lines."""

    def fmt(value: float | None, spec: str) -> str:
        return "-" if value is None else format(value, spec)

    lines = format_report(report).replace("campaign:", "fleet campaign:", 1).splitlines()
    lines[1] = lines[1].replace("system", "layout", 1)
    extra = [
        f"tuning: {report['tuning']}; runs by controller: "
        + ", ".join(f"{k} {v['ok']}/{v['runs']} ok" for k, v in report["by_controller"].items()),
        f"smallest margins over the checked runs: separation "
        f"{fmt(report['min_separation_margin'], '.4f')} m, disc clearance "
        f"{fmt(report['min_clearance_margin'], '.4f')} m",
        f"fleet RMSE over the checked runs: median {fmt(report['rmse_median'], '.4f')} m, "
        f"90th percentile {fmt(report['rmse_p90'], '.4f')} m",
    ]
    at = next(i for i, line in enumerate(lines) if line.startswith("silent violations"))
    return "\n".join(lines[:at] + extra + lines[at:])
