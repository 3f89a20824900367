"""Scenario campaign: many generated scenarios, each run and then checked for silent violations.

A campaign draws ``n`` scenarios "hypothesis-style" from a NumPy generator seeded by ``seed`` (run
``i`` uses ``numpy.random.default_rng([seed, i])``, so any single run can be reproduced on its own
with :func:`generate_scenario`). The core only orchestrates: draw ``(seed, index)`` -> scenario ->
run -> check -> record. It picks a registered plug-in that draws its own part of a scenario (the
class method ``campaign_draw(rng, t_final)`` of the system, returning a
:class:`flatctl.scenario.draws.CampaignDraw`: the system with drawn parameters, a feasible and
regular
start, a smooth reference, its input limits and state limits bound to its own state labels), and
draws the rest the same way for every plug-in: feasible output constraints (half-spaces and
keep-in balls that contain the start strictly, some of them moving), random poles, gains, barrier
schedules and integrator settings.

Each run calls :func:`flatctl.simulate` and catches the library's errors by class. Every run that
raises *no* error is then checked independently of the simulator's own guards: every output and
input constraint, re-evaluated from the constraint objects on the returned samples, must be
strictly negative over the whole run (a relaxed barrier's constraints may be slightly positive, but
:meth:`Result.max_violation` must report it), the flatness maps must stay regular, the state limits
that the input constraints keep (their ``state_limits``) must hold, every array must be finite and
the run must reach ``t_final``. A run that fails any of these without an error is a *silent
violation*; there must be none.

Runs are independent tasks of :func:`flatctl.studies.sweep.sweep` (in process, on a local Dask
cluster or
on a running scheduler), each built from its ``(seed, index)`` on the worker, so the records are
the same on any number of workers. Plug-ins are loaded through the registry (entry points),
exactly like a user's, and nothing is reused between runs. With ``against_nmpc`` each run is also
given to the NMPC baseline, and each IC-TVO failure is classified as a failure on a feasible
problem or a likely infeasible one (:mod:`flatctl.studies.feasibility`).
"""

from __future__ import annotations

import time as _time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ..engine.cascade import Cascade
from ..engine.result import Result
from ..engine.simulate import simulate
from ..errors import ConfigurationError, FlatctlError
from ..layers import InputTVO, OutputTVO
from ..model.barrier import LogBarrier, RelaxedLogBarrier
from ..model.cost import Tracking
from ..model.reference import SplineReference
from ..registry import SYSTEMS_GROUP, available_systems, load_constraint, plugin_class
from ..scenario.draws import CampaignDraw, log_uniform, unit
from ..system import FlatSystem
from .sweep import message_of

__all__ = [
    "NMPC_MODES",
    "CampaignScenario",
    "campaign_systems",
    "campaign_task",
    "campaign_tasks",
    "check_result",
    "format_report",
    "generate_scenario",
    "measure_sweep",
    "run_campaign",
    "run_one",
    "summarize",
]


@dataclass
class CampaignScenario:
    """One generated scenario: the objects to simulate and a JSON-ready description.

    Attributes
    ----------
    index : int
        Run number in the campaign.
    system_name : str
        Registered name of the plug-in.
    system : FlatSystem
    cascade : Cascade
    x0 : ndarray, shape (n,)
        Feasible, regular start.
    t_final : float
        Run length (s), 1 to 3.
    simulation : dict
        Keyword arguments of :func:`flatctl.simulate`.
    output_constraints, input_constraints : list of Constraint
    output_relaxed, input_relaxed : bool
        Whether the layer's barrier is a :class:`RelaxedLogBarrier` (its constraints may then be
        slightly violated, honestly reported).
    state_limits : list of (callable, str)
        ``(g(x, t) -> array of values that must be < 0, label)`` for the plant-state limits that
        the CBF input constraints keep (speed, thrust).
    description : dict
        The drawn parameters, for reports.
    """

    index: int
    system_name: str
    system: Any
    cascade: Cascade
    x0: np.ndarray
    t_final: float
    simulation: dict[str, Any]
    output_constraints: list[Any]
    input_constraints: list[Any]
    output_relaxed: bool
    input_relaxed: bool
    state_limits: list[tuple[Callable[[np.ndarray, np.ndarray], np.ndarray], str]] = field(
        default_factory=list
    )
    description: dict[str, Any] = field(default_factory=dict)


# ----------------------------------------------------------------------------- drawing


def _poles(rng: np.random.Generator, k: int) -> list[complex] | list[float]:
    """``k`` Hurwitz poles: real ones, or conjugate pairs (1/s)."""
    lo, hi = (1.5, 5.0) if k <= 2 else (1.0, 3.0)
    if k % 2 == 0 and rng.random() < 0.3:
        poles: list[complex] = []
        for _ in range(k // 2):
            sigma = rng.uniform(lo, hi)
            omega = rng.uniform(0.0, sigma)
            poles += [complex(-sigma, omega), complex(-sigma, -omega)]
        return poles
    return [-float(rng.uniform(lo, hi)) for _ in range(k)]


def _barrier(
    rng: np.random.Generator, c0_range: tuple[float, float], k: int, p_relaxed: float
) -> tuple[LogBarrier, dict[str, Any]]:
    c0 = log_uniform(rng, *c0_range)
    rate = float(rng.uniform(0.0, 1.0)) if rng.random() < 0.7 else 0.0
    c_max = (
        log_uniform(rng, 20.0 * c0_range[0], 500.0 * c0_range[0]) if rng.random() < 0.3 else None
    )
    desc: dict[str, Any] = {"c0": c0, "rate": rate, "c_max": c_max}
    if rng.random() < p_relaxed:
        delta = log_uniform(rng, 0.01, 0.1)
        degree = k + 2 + 2 * int(rng.integers(0, 2))
        desc.update(kind="relaxed", delta=delta, degree=degree)
        return RelaxedLogBarrier(c0, rate, delta=delta, degree=degree, c_max=c_max), desc
    desc["kind"] = "log"
    return LogBarrier(c0, rate, c_max=c_max), desc


def _output_constraints(
    rng: np.random.Generator, y0: np.ndarray, ref: SplineReference, t_final: float
) -> tuple[list[Any], list[dict[str, Any]]]:
    """0 to 3 half-spaces / keep-in balls, each containing ``y0`` strictly at ``t = 0``."""
    m = y0.size
    constraints, desc = [], []
    for _ in range(int(rng.integers(0, 4))):
        if rng.random() < 0.6:
            # A wall that the reference runs into, most of the time.
            target = ref.ppoly(rng.uniform(0.3, 1.0) * t_final)
            direction = target - y0
            if np.linalg.norm(direction) < 1e-3:
                direction = unit(rng, m)
            normal_dir = direction / np.linalg.norm(direction) + 0.5 * rng.normal(size=m)
            normal_dir /= np.linalg.norm(normal_dir)
            ahead = float(normal_dir @ (target - y0))
            if ahead > 0.25 and rng.random() < 0.7:
                d = float(rng.uniform(0.2, 0.8) * ahead)  # the reference crosses the wall
            else:
                d = float(rng.uniform(0.1, 1.5))
            d = max(d, 0.05)
            normal = normal_dir * rng.uniform(0.5, 2.0)
            scale = float(np.linalg.norm(normal))
            b0 = float(-normal @ y0 - d * scale)
            bdot = float(rng.uniform(-0.2, 0.2) * scale) if rng.random() < 0.4 else 0.0
            offset: Any = b0 if bdot == 0.0 else (lambda t, b0=b0, bdot=bdot: b0 + bdot * t)
            constraints.append(load_constraint("halfspace", normal=normal, offset=offset))
            desc.append(
                {"type": "halfspace", "normal": normal.tolist(), "offset": b0, "offset_rate": bdot}
            )
        else:
            radius = float(rng.uniform(0.6, 3.0))
            c0 = y0 + unit(rng, m) * rng.uniform(0.0, 0.7) * radius
            vc = rng.normal(scale=0.15, size=m) if rng.random() < 0.4 else np.zeros(m)
            rdot = float(rng.uniform(-0.15, 0.15)) if rng.random() < 0.3 else 0.0
            rdot = max(rdot, -0.5 * radius / t_final)
            center: Any = (
                c0
                if not vc.any()
                else (lambda t, c0=c0, vc=vc: [c0[i] + vc[i] * t for i in range(c0.size)])
            )
            rad: Any = radius if rdot == 0.0 else (lambda t, r=radius, rd=rdot: r + rd * t)
            constraints.append(load_constraint("ball", center=center, radius=rad))
            desc.append(
                {
                    "type": "ball",
                    "center": c0.tolist(),
                    "center_rate": vc.tolist(),
                    "radius": radius,
                    "radius_rate": rdot,
                }
            )
    return constraints, desc


def _state_limit_checks(
    system: Any, constraints: list[Any]
) -> list[tuple[Callable[[np.ndarray, np.ndarray], np.ndarray], str]]:
    """Numeric ``g(x (N, n), t (N,)) -> (N, rows)`` of every constraint's ``state_limits``.

    Read from the constraint objects themselves (a plug-in's speed or thrust limit says which
    state limits its CBF keeps), so the checker knows no plug-in's state layout.
    """
    checks = []
    x, t = ca.SX.sym("x", system.n_states), ca.SX.sym("t")
    for c in constraints:
        values = c.state_limits(x, t)
        if values is None or not values.numel():
            continue
        f = ca.Function("state_limits", [x, t], [values])

        def check(xs: np.ndarray, ts: np.ndarray, f: ca.Function = f) -> np.ndarray:
            mapped = f.map(xs.shape[0])
            return np.asarray(mapped(xs.T, np.asarray(ts, float)[None, :]), float).T

        label = " / ".join(c.state_limit_labels()) or repr(c)
        checks.append((check, label))
    return checks


def _hook(name: str) -> Callable[[np.random.Generator, float], CampaignDraw] | None:
    """The ``campaign_draw`` class method of the system registered as ``name``, if it has one."""
    cls = plugin_class(SYSTEMS_GROUP, name)
    if (
        not (isinstance(cls, type) and issubclass(cls, FlatSystem))
        or not cls.provides_campaign_draw()
    ):
        return None
    return cls.campaign_draw


def campaign_systems() -> list[str]:
    """Registered systems that draw their own campaign scenarios (a ``campaign_draw`` hook)."""
    return [name for name in available_systems() if _hook(name) is not None]


def generate_scenario(seed: int, index: int) -> CampaignScenario:
    """Draw scenario ``index`` of the campaign seeded by ``seed`` (reproducible on its own).

    Raises
    ------
    FlatctlError
        Whatever the library raises while building the objects (counted by the campaign).
    """
    rng = np.random.default_rng([int(seed), int(index)])
    names = campaign_systems()
    name = names[int(rng.integers(len(names)))]
    # On the 1 ms output grid, so that the last sample is exactly t_final.
    t_final = round(float(rng.uniform(1.0, 3.0)), 2)
    hook = _hook(name)
    assert hook is not None
    drawn = hook(rng, t_final)
    if not isinstance(drawn, CampaignDraw):
        raise ConfigurationError(
            f"{name}.campaign_draw must return a flatctl.scenario.draws.CampaignDraw, got {drawn!r}"
        )
    system = drawn.system
    k = system.order
    y0 = np.asarray(system.flat_output(drawn.x0), float).reshape(-1)
    out_cons, out_desc = _output_constraints(rng, y0, drawn.reference, t_final)
    poles = _poles(rng, k)
    out_barrier, out_bdesc = _barrier(rng, (0.5, 10.0), k, p_relaxed=0.1)
    weight = log_uniform(rng, 0.3, 3.0)
    layers: list[Any] = [
        OutputTVO(
            Tracking(drawn.reference, weight=weight), out_cons, barrier=out_barrier, poles=poles
        )
    ]
    in_cons = drawn.input_constraints
    use_input = bool(in_cons) or rng.random() < 0.5
    in_bdesc: dict[str, Any] | None = None
    gain = None
    if use_input:
        in_barrier, in_bdesc = _barrier(rng, (5.0, 50.0), k, p_relaxed=0.05)
        gain = float(max(abs(complex(p)) for p in poles) * rng.uniform(5.0, 15.0))
        layers.append(InputTVO(in_cons, barrier=in_barrier, gain=gain))
    else:
        in_cons = []
    cascade = Cascade(system, layers)
    if rng.random() < 0.8:
        rtol, atol = (1e-6, 1e-8) if rng.random() < 0.7 else (1e-8, 1e-10)
        # CVODES's step budget is per output interval (1 ms): a regular run here needs well under
        # 200 steps in one, and the default 20000 only makes a stiff, failing run 40x slower.
        simulation: dict[str, Any] = {
            "method": "cvodes",
            "rtol": rtol,
            "atol": atol,
            "max_num_steps": 500,
        }
    else:
        simulation = {"method": "rk4", "dt": float(rng.choice([1e-3, 2e-3]))}
    description = {
        "index": int(index),
        "system": name,
        "t_final": t_final,
        "x0": drawn.x0.tolist(),
        "reference": {
            "degree": drawn.reference.degree,
            "times": drawn.reference.times.tolist(),
            "points": drawn.reference.points.tolist(),
        },
        "tracking_weight": weight,
        "poles": [str(p) for p in poles],
        "output_barrier": out_bdesc,
        "output_constraints": out_desc,
        "input_layer": None if not use_input else {"barrier": in_bdesc, "gain": gain},
        "simulation": simulation,
        **drawn.description,
    }
    return CampaignScenario(
        index=int(index),
        system_name=name,
        system=system,
        cascade=cascade,
        x0=drawn.x0,
        t_final=t_final,
        simulation=simulation,
        output_constraints=out_cons,
        input_constraints=in_cons,
        output_relaxed=bool(out_barrier.relaxed),
        input_relaxed=bool(use_input and layers[-1].barrier.relaxed),
        state_limits=_state_limit_checks(system, in_cons),
        description=description,
    )


# ----------------------------------------------------------------------------- checking


def _mapped(constraint: Any, dim: int, n_states: int | None, n: int) -> ca.Function:
    s, t = ca.SX.sym("s", dim), ca.SX.sym("t")
    x = ca.SX.sym("x", n_states) if n_states is not None else None
    args = [s, t] + ([x] if x is not None else [])
    return ca.Function("check", args, [constraint(s, t, x)]).map(n)


def check_result(scenario: CampaignScenario, result: Result) -> tuple[list[str], float]:
    """Problems of an error-free run, found independently of the simulator's guards.

    Returns
    -------
    problems : list of str
        Empty when the run is strictly feasible, regular, finite and complete.
    relaxed_max : float
        Largest value of a constraint under a relaxed barrier (``-inf`` without one); it may be
        positive, but :meth:`Result.max_violation` must not report less.

    Notes
    -----
    A state limit (speed, thrust) is kept by a CBF input constraint. When the input layer's
    barrier is relaxed and that layer's constraints went positive (reported by
    ``max_violation()``), a breach of the state limit is the consequence of that reported
    violation and is not counted as a problem; with an exact input barrier it is.
    """
    problems: list[str] = []
    system, times = scenario.system, np.asarray(result.times, float)
    n = times.size
    dt = scenario.simulation.get("dt") or 1e-3
    expected = round(scenario.t_final / dt) + 1
    if n != expected or abs(times[-1] - scenario.t_final) > 1e-9 * max(1.0, scenario.t_final):
        problems.append(
            f"incomplete run: {n} samples up to t = {times[-1]:.6g} s, expected {expected} "
            f"up to {scenario.t_final:.6g} s"
        )
    for name in ("states", "u", "y"):
        if not np.all(np.isfinite(getattr(result, name))):
            problems.append(f"non-finite {name}")
    if problems:
        return problems, float("-inf")
    states, u = np.asarray(result.states, float), np.asarray(result.u, float)
    y = np.asarray(system.functions["flat_state"].map(n)(states.T), float).T[:, : system.n_inputs]
    if not np.allclose(y, result.y, atol=1e-9, rtol=1e-9):
        problems.append("Result.y differs from the flat output of Result.states")
    relaxed_max, relaxed_input_max = float("-inf"), float("-inf")
    t_row = times[None, :]
    groups = [
        ("output", scenario.output_constraints, y, scenario.output_relaxed),
        ("input", scenario.input_constraints, u, scenario.input_relaxed),
    ]
    for kind, constraints, signal, relaxed in groups:
        for c in constraints:
            f = _mapped(c, signal.shape[1], system.n_states if c.uses_state else None, n)
            args = [signal.T, t_row] + ([states.T] if c.uses_state else [])
            values = np.asarray(f(*args), float)
            worst = float(np.max(values)) if values.size else float("-inf")
            if relaxed:
                relaxed_max = max(relaxed_max, worst)
                if kind == "input":
                    relaxed_input_max = max(relaxed_input_max, worst)
            elif not worst < 0:
                j = int(np.argmax(np.max(values, axis=0)))
                problems.append(
                    f"{kind} constraint {c!r} = {worst:.4g} >= 0 at t = {times[j]:.4f} s "
                    "without an error"
                )
    if relaxed_max > -np.inf and result.max_violation() < relaxed_max - 1e-9:
        problems.append(
            f"max_violation() = {result.max_violation():.4g} under-reports a relaxed constraint "
            f"value {relaxed_max:.4g}"
        )
    regular = np.asarray(system.functions["regular"].map(n)(states.T), float)
    if regular.size and not np.all(regular > 0):
        j = int(np.argmax(np.min(regular, axis=0) <= 0))
        problems.append(
            f"singular state at t = {times[j]:.4f} s ({system.regular_labels()}) without an error"
        )
    for g, label in scenario.state_limits:
        values = g(states, times)
        if not np.all(values < 0) and not relaxed_input_max >= 0:
            j = int(np.argmax(np.max(values, axis=1) >= 0))
            problems.append(
                f"{label} exceeded by {float(np.max(values)):.4g} at t = {times[j]:.4f} s "
                "without an error"
            )
    return problems, relaxed_max


# ----------------------------------------------------------------------------- running

#: ``against_nmpc`` modes: run the NMPC on every run (RMSE ratios) or on IC-TVO's failures only.
NMPC_MODES = ("all", "failures")


def _run_ictvo(seed: int, index: int) -> tuple[dict[str, Any], CampaignScenario | None, Any]:
    """Generate, simulate and check run ``index``: its record, scenario and result (or None)."""
    start = _time.perf_counter()
    record: dict[str, Any] = {"index": int(index), "system": None, "status": "ok"}
    stage = "build"
    scenario, result = None, None
    try:
        scenario = generate_scenario(seed, index)
        record["system"] = scenario.system_name
        stage = "simulate"
        result = simulate(
            scenario.cascade,
            scenario.x0,
            scenario.t_final,
            check=False,
            # each generated problem runs once: compiling it to C would cost more than it saves
            **{"jit": False, **scenario.simulation},
        )
    except Exception as exc:  # counted by class; non-flatctl classes are library bugs
        record.update(
            status="error",
            error=type(exc).__name__,
            flatctl=isinstance(exc, FlatctlError),
            stage=stage,
            message=message_of(exc),
            time=exc.time if isinstance(exc, FlatctlError) else None,
        )
        if record["system"] is None:
            record["system"] = _system_of(seed, index)
        result = None
    else:
        problems, relaxed_max = check_result(scenario, result)
        record["max_violation"] = result.max_violation()
        if relaxed_max >= 0:
            record["relaxed_exceedance"] = relaxed_max
        if problems:
            record.update(status="violation", problems=problems)
            record["scenario"] = scenario.description
    record["wall_s"] = _time.perf_counter() - start
    return record, scenario, result


def run_one(seed: int, index: int, against_nmpc: str | None = None) -> dict[str, Any]:
    """Generate, simulate and check run ``index``; returns a JSON-ready record.

    Parameters
    ----------
    seed, index : int
        The run (drawn from ``default_rng([seed, index])``).
    against_nmpc : {None, "all", "failures"}
        Also run the NMPC baseline on the same problem: on every run, or only where IC-TVO raised.

    Returns
    -------
    dict
        ``index``, ``system``, ``status`` (``"ok"``, ``"error"`` or ``"violation"``), ``error``
        (class name), ``flatctl``, ``stage``, ``time`` and ``message`` for an error, ``problems``
        and ``scenario`` for a violation, ``max_violation`` and ``wall_s``. With ``against_nmpc``
        also ``rmse`` (a completed IC-TVO run), ``nmpc`` (see
        :func:`flatctl.studies.feasibility.run_nmpc`), ``certificate`` (a proof of infeasibility, or
        ``None``) and ``class`` (of an IC-TVO failure: ``"feasible"``, ``"infeasible"`` or
        ``"unclassified"``, see :func:`flatctl.studies.feasibility.classify`).
    """
    if against_nmpc not in (None, *NMPC_MODES):
        raise ConfigurationError(
            f"against_nmpc must be one of {NMPC_MODES} or None, got {against_nmpc!r}"
        )
    record, scenario, result = _run_ictvo(seed, index)
    if against_nmpc is None:
        return record
    from .feasibility import certificate, classify, run_nmpc

    if result is not None:
        record["rmse"] = result.rmse()
    failed = record["status"] == "error"
    nmpc, proof = None, None
    if scenario is None and failed:
        # The scenario could not even be built: regenerate it for the NMPC if the draw itself
        # worked (it raised while building the cascade).
        try:
            scenario = generate_scenario(seed, index)
        except Exception:  # no problem objects, nothing to compare
            scenario = None
    if scenario is not None and (failed or against_nmpc == "all"):
        nmpc, _ = run_nmpc(scenario)
        proof = certificate(scenario) if failed else None
    record["nmpc"] = nmpc
    record["certificate"] = proof
    record["class"] = classify(record, nmpc, proof)
    return record


def _system_of(seed: int, index: int) -> str:
    rng = np.random.default_rng([int(seed), int(index)])
    names = campaign_systems()
    return names[int(rng.integers(len(names)))]


def campaign_task(task: dict[str, Any]) -> dict[str, Any]:
    """A sweep task's run: ``{"seed", "index"[, "nmpc"]}`` -> :func:`run_one`'s record.

    Module-level so that Dask workers import it; the task is two integers (and the NMPC mode),
    the scenario is drawn on the worker.
    """
    return run_one(int(task["seed"]), int(task["index"]), task.get("nmpc"))


def campaign_tasks(n: int, seed: int, against_nmpc: str | None = None) -> list[dict[str, Any]]:
    """The ``n`` tasks of the campaign seeded by ``seed`` (the NMPC mode is part of each task)."""
    base: dict[str, Any] = {"seed": int(seed)}
    if against_nmpc is not None:
        base["nmpc"] = against_nmpc
    return [{**base, "index": i} for i in range(int(n))]


def run_campaign(
    n: int,
    seed: int = 0,
    *,
    progress: Callable[[int, dict[str, Any]], None] | None = None,
    workers: int | None = 1,
    scheduler: str | None = None,
    client: Any = None,
    records: str | Path | None = None,
    resume: bool = False,
    against_nmpc: str | None = None,
    show_progress: bool | None = False,
    quiet: bool = True,
    batch: int = 1,
) -> dict[str, Any]:
    """Run ``n`` generated scenarios and count silent violations and errors by class.

    The runs are independent tasks of :func:`flatctl.studies.sweep.sweep`: in this process
    (``workers=1``, the default here), on a local Dask cluster (``workers=N``, ``None`` for one
    per core), or on a running scheduler (``scheduler="tcp://host:8786"``). Records are the same
    in every case (run ``i`` draws from ``default_rng([seed, i])``).

    Parameters
    ----------
    n : int
        Number of runs, ``>= 0``.
    seed : int
        Seed of the generator.
    progress : callable, optional
        Called after each new run with ``(i, record)``, ``i`` counting the runs finished so far.
    workers, scheduler, client : optional
        Where the runs execute (see :func:`flatctl.studies.sweep.sweep`).
    records : str or Path, optional
        JSON-lines file receiving one record per run as it finishes.
    resume : bool
        Keep the records already in ``records`` and run only the missing ones.
    against_nmpc : {None, "all", "failures"}
        Also run the NMPC baseline (see :func:`run_one`); adds the top-level fields
        ``failures_feasible``, ``failures_infeasible``, ``failures_unclassified``,
        ``rmse_ratio_median``, ``rmse_ratio_p90`` and ``against_nmpc`` (counts per plug-in and
        error class) to the report.
    show_progress : bool, optional
        The sweep's progress bar (``None``: when standard error is a terminal).
    quiet : bool
        Do not print the local cluster's dashboard address.
    batch : int
        Runs per Dask task (see :func:`flatctl.studies.sweep.sweep`).

    Returns
    -------
    dict
        ``{"runs": int, "violations": int, "errors": {class_name: count}}`` plus ``seed``,
        ``wall_s``, ``ok``, ``relaxed_exceedances`` (runs where a constraint under a relaxed
        barrier reached or crossed zero, reported by ``max_violation()``), ``relaxed_worst``
        (the largest such value, with its run), ``by_system``
        (per system: runs, ok, violations, errors), ``unexpected`` (errors that are not
        :class:`FlatctlError`: library bugs), ``violation_details`` and ``failures`` (the first
        50 records of each kind), ``workers`` (where it ran).
    """
    from .sweep import sweep

    n, seed = int(n), int(seed)
    if n < 0:
        raise ValueError(f"run_campaign: n must be >= 0, got {n}")
    if against_nmpc not in (None, *NMPC_MODES):
        raise ConfigurationError(
            f"against_nmpc must be one of {NMPC_MODES} or None, got {against_nmpc!r}"
        )
    start = _time.perf_counter()
    count = 0

    def on_record(record: dict[str, Any]) -> None:
        nonlocal count
        if progress is not None:
            progress(count, record)
        count += 1

    done = sweep(
        campaign_tasks(n, seed, against_nmpc),
        campaign_task,
        out=records,
        resume=resume,
        workers=workers,
        scheduler=scheduler,
        client=client,
        on_record=on_record,
        progress=show_progress,
        description="campaign",
        quiet=quiet,
        batch=batch,
    )
    report = summarize(done, seed)
    report["wall_s"] = _time.perf_counter() - start
    report["workers"] = scheduler or ("client" if client is not None else (workers or "per core"))
    return report


def summarize(records: list[dict[str, Any]], seed: int) -> dict[str, Any]:
    """The campaign report of a list of run records (any order; counted in index order).

    See :func:`run_campaign` for the fields; ``wall_s`` here is the sum of the runs' own times.
    """
    records = sorted(records, key=lambda r: int(r.get("index", -1)))
    errors: Counter[str] = Counter()
    by_system: dict[str, dict[str, Any]] = {}
    violations, ok, relaxed = [], 0, 0
    relaxed_worst: dict[str, Any] | None = None
    failures, unexpected = [], []
    for record in records:
        entry = by_system.setdefault(
            str(record.get("system")), {"runs": 0, "ok": 0, "violations": 0, "errors": Counter()}
        )
        entry["runs"] += 1
        if record["status"] == "ok":
            ok += 1
            entry["ok"] += 1
        elif record["status"] == "violation":
            violations.append(record)
            entry["violations"] += 1
        else:
            errors[record["error"]] += 1
            entry["errors"][record["error"]] += 1
            brief = {
                k: record.get(k) for k in ("index", "system", "error", "stage", "time", "message")
            }
            if len(failures) < 50:
                failures.append(brief)
            if not record.get("flatctl", False):
                unexpected.append(brief)
        if "relaxed_exceedance" in record:
            relaxed += 1
            if relaxed_worst is None or record["relaxed_exceedance"] > relaxed_worst["value"]:
                relaxed_worst = {
                    "index": record["index"],
                    "system": record["system"],
                    "value": record["relaxed_exceedance"],
                }
    report: dict[str, Any] = {
        "runs": len(records),
        "violations": len(violations),
        "errors": dict(sorted(errors.items())),
        "seed": int(seed),
        "wall_s": float(sum(float(r.get("wall_s") or 0.0) for r in records)),
        "ok": ok,
        "relaxed_exceedances": relaxed,
        "relaxed_worst": relaxed_worst,
        "by_system": {
            name: {**entry, "errors": dict(sorted(entry["errors"].items()))}
            for name, entry in sorted(by_system.items())
        },
        "unexpected": unexpected[:50],
        "violation_details": violations[:50],
        "failures": failures,
    }
    if any("class" in r for r in records):
        report.update(_against_nmpc_summary(records))
    return report


def _against_nmpc_summary(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts of IC-TVO failures by class, per plug-in and error class; RMSE ratios."""
    from .feasibility import FEASIBLE_TOL, ratio_stats

    kinds = ("feasible", "infeasible", "unclassified")
    totals: Counter[str] = Counter()
    table: dict[str, dict[str, dict[str, int]]] = {}
    ratios: list[float] = []
    certified = 0
    for r in records:
        kind = r.get("class")
        if kind is not None:
            totals[kind] += 1
            row = table.setdefault(str(r["system"]), {}).setdefault(
                r["error"], dict.fromkeys(kinds, 0)
            )
            row[kind] += 1
            certified += bool(r.get("certificate"))
        nmpc = r.get("nmpc") or {}
        if r["status"] == "ok" and nmpc.get("status") == "ok":
            ic, nm = r.get("rmse"), nmpc.get("rmse")
            if ic is not None and nm is not None and np.isfinite(ic) and nm > 0:
                ratios.append(float(ic) / float(nm))
    median, p90 = ratio_stats(ratios)
    return {
        "failures_feasible": totals["feasible"],
        "failures_infeasible": totals["infeasible"],
        "failures_unclassified": totals["unclassified"],
        "rmse_ratio_median": median,
        "rmse_ratio_p90": p90,
        "against_nmpc": {
            "tolerance": FEASIBLE_TOL,
            "nmpc_runs": sum(1 for r in records if r.get("nmpc") is not None),
            "certified_infeasible": certified,
            "both_complete": len(ratios),
            "by_system": {k: dict(sorted(v.items())) for k, v in sorted(table.items())},
        },
    }


def format_report(report: dict[str, Any]) -> str:
    """A short text table of a campaign report."""
    lines = [
        f"campaign: {report['runs']} runs, seed {report['seed']}, {report['wall_s']:.1f} s "
        f"({1e3 * report['wall_s'] / max(report['runs'], 1):.0f} ms per run)",
        f"{'system':<20}{'runs':>6}{'ok':>6}{'errors':>8}{'violations':>12}",
    ]
    for name, entry in report["by_system"].items():
        lines.append(
            f"{name:<20}{entry['runs']:>6}{entry['ok']:>6}{sum(entry['errors'].values()):>8}"
            f"{entry['violations']:>12}"
        )
    n_err = sum(report["errors"].values())
    lines.append(
        f"{'total':<20}{report['runs']:>6}{report['ok']:>6}{n_err:>8}{report['violations']:>12}"
    )
    if report["errors"]:
        lines.append("errors by class:")
        lines += [f"  {name:<26}{count:>6}" for name, count in report["errors"].items()]
    if report.get("relaxed_exceedances"):
        worst = report.get("relaxed_worst") or {}
        lines.append(
            f"relaxed barriers exceeded (reported by max_violation, not raised): "
            f"{report['relaxed_exceedances']} runs, worst {worst.get('value', float('nan')):.3g} "
            f"(run {worst.get('index')}, {worst.get('system')})"
        )
    if report.get("unexpected"):
        lines.append(
            f"errors that are not FlatctlError (library bugs): {len(report['unexpected'])}"
        )
    if "failures_feasible" in report:
        lines += _format_against_nmpc(report)
    lines.append(f"silent violations: {report['violations']}")
    for v in report.get("violation_details", [])[:10]:
        lines.append(f"  run {v['index']} ({v['system']}): {'; '.join(v['problems'])}")
    return "\n".join(lines)


def _format_against_nmpc(report: dict[str, Any]) -> list[str]:
    """The ``--against-nmpc`` part of the text report."""
    info = report["against_nmpc"]
    fails = sum(report["errors"].values())
    lines = [
        f"IC-TVO failures against the NMPC ({info['nmpc_runs']} NMPC runs; feasible: the NMPC "
        f"keeps every constraint within {info['tolerance']:g}):",
        f"  {'system':<20}{'error':<24}{'feasible':>10}{'infeasible':>12}{'unclassified':>14}",
    ]
    for name, rows in info["by_system"].items():
        for error, counts in rows.items():
            lines.append(
                f"  {name:<20}{error:<24}{counts['feasible']:>10}{counts['infeasible']:>12}"
                f"{counts['unclassified']:>14}"
            )
    lines.append(
        f"  {'total':<44}{report['failures_feasible']:>10}{report['failures_infeasible']:>12}"
        f"{report['failures_unclassified']:>14}"
    )
    runs = max(report["runs"], 1)
    lines.append(
        f"  failures on feasible problems: {report['failures_feasible']} of {fails} failures, "
        f"{100 * report['failures_feasible'] / runs:.1f} % of all runs; "
        f"{info['certified_infeasible']} proven infeasible by a certificate"
    )
    median, p90 = report["rmse_ratio_median"], report["rmse_ratio_p90"]
    if median is not None:
        lines.append(
            f"  RMSE ratio IC-TVO / NMPC on {info['both_complete']} runs both complete: median "
            f"{median:.3f}, 90th percentile {p90:.3f}"
        )
    return lines


def measure_sweep(
    n: int = 400, seed: int = 0, workers: int = 2, records: str | Path | None = None
) -> dict[str, Any]:
    """Time a campaign on 1 worker and on a local cluster of ``workers``: the sweep bench case.

    Parameters
    ----------
    n, seed : int
        The campaign (the same runs on both).
    workers : int
        Worker processes of the local cluster (one thread each).
    records : str or Path, optional
        Folder for the two campaigns' JSON-lines files (kept; default a temporary folder), so the
        timings include writing every record.

    Returns
    -------
    dict
        ``serial_s`` (1 worker, in process), ``cluster_start_s``, ``parallel_s`` (the campaign on
        the started cluster), ``speedup`` (serial over parallel, cluster start excluded) and
        ``speedup_with_start``, ``run_ms`` and ``run_ms_parallel`` (mean of the runs' own
        ``wall_s``, serial and on the cluster: their ratio shows how much of the cores the
        machine's other load left),
        ``overhead_ms_in_process`` and ``overhead_ms_cluster`` (per task, from
        :func:`flatctl.studies.sweep.measure_overhead` with and without the cluster, records
        written),
        ``same_records`` (the two campaigns' records agree but for wall times), ``load_before``
        and ``load_after`` (the machine's 1-minute load average), ``cores``.
    """
    import logging
    import os
    import tempfile

    from distributed import Client, LocalCluster

    from .sweep import available_workers, iter_records, measure_overhead

    def strip(record: dict[str, Any]) -> dict[str, Any]:
        return {
            k: ({kk: vv for kk, vv in v.items() if kk != "wall_s"} if isinstance(v, dict) else v)
            for k, v in record.items()
            if k != "wall_s"
        }

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(records or tmp)
        folder.mkdir(parents=True, exist_ok=True)
        serial_path, parallel_path = folder / "serial.jsonl", folder / "parallel.jsonl"
        for path in (serial_path, parallel_path):
            path.unlink(missing_ok=True)
        load_before = os.getloadavg()[0]
        start = _time.perf_counter()
        run_campaign(n, seed, workers=1, records=serial_path)
        serial_s = _time.perf_counter() - start
        overhead_local = measure_overhead(1000, out=folder / "noop_local.jsonl")
        (folder / "noop_local.jsonl").unlink(missing_ok=True)
        start = _time.perf_counter()
        with (
            LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",
                silence_logs=logging.ERROR,
            ) as cluster,
            Client(cluster, set_as_default=False) as client,
        ):
            client.wait_for_workers(workers)
            cluster_start_s = _time.perf_counter() - start
            start = _time.perf_counter()
            run_campaign(n, seed, client=client, records=parallel_path)
            parallel_s = _time.perf_counter() - start
            overhead_cluster = measure_overhead(1000, client=client, out=folder / "noop.jsonl")
            (folder / "noop.jsonl").unlink(missing_ok=True)
        serial = sorted(iter_records(serial_path), key=lambda r: r["index"])
        parallel = sorted(iter_records(parallel_path), key=lambda r: r["index"])
        run_ms = 1e3 * float(np.mean([r["wall_s"] for r in serial])) if serial else float("nan")
        run_ms_parallel = (
            1e3 * float(np.mean([r["wall_s"] for r in parallel])) if parallel else float("nan")
        )
        return {
            "runs": int(n),
            "seed": int(seed),
            "workers": int(workers),
            "cores": available_workers(),
            "serial_s": serial_s,
            "cluster_start_s": cluster_start_s,
            "parallel_s": parallel_s,
            "speedup": serial_s / parallel_s,
            "speedup_with_start": serial_s / (parallel_s + cluster_start_s),
            "run_ms": run_ms,
            "run_ms_parallel": run_ms_parallel,
            "overhead_ms_in_process": overhead_local["ms_per_task"],
            "overhead_ms_cluster": overhead_cluster["ms_per_task"],
            "same_records": [strip(r) for r in serial] == [strip(r) for r in parallel],
            "load_before": load_before,
            "load_after": os.getloadavg()[0],
        }
