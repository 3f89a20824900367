"""Scenario campaign: many generated scenarios, each run and then checked for silent violations.

A campaign draws ``n`` scenarios "hypothesis-style" from a NumPy generator seeded by ``seed`` (run
``i`` uses ``numpy.random.default_rng([seed, i])``, so any single run can be reproduced on its own
with :func:`generate_scenario`): a random registered plug-in, random feasible output constraints
(half-spaces and keep-in balls that contain the start strictly, some of them moving), a random
smooth reference (cubic for flat order ``k <= 2``, quintic for ``k = 4``), random poles, gains and
barrier schedules, input box limits (sometimes tight, sometimes time-varying), and for the WMR and
the quadrotor sometimes their state-dependent limits (:class:`SpeedLimit`, :class:`ThrustLimit`).
Starts are feasible and regular by construction.

Each run calls :func:`flatctl.simulate` and catches the library's errors by class. Every run that
raises *no* error is then checked independently of the simulator's own guards: every output and
input constraint, re-evaluated from the constraint objects on the returned samples, must be
strictly negative over the whole run (a relaxed barrier's constraints may be slightly positive, but
:meth:`Result.max_violation` must report it), the flatness maps must stay regular, the state limits
behind the CBF input constraints must hold, every array must be finite and the run must reach
``t_final``. A run that fails any of these without an error is a *silent violation*; there must be
none.

Plug-ins are loaded through the registry (entry points), exactly like a user's, and nothing is
reused between runs: each run builds its own system, constraints, cascade and integrator.
"""

from __future__ import annotations

import time as _time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from .barrier import LogBarrier, RelaxedLogBarrier
from .cascade import Cascade
from .cost import Tracking
from .draws import CampaignDraw, log_uniform, unit
from .errors import ConfigurationError, FlatctlError
from .layers import InputTVO, OutputTVO
from .reference import SplineReference
from .registry import SYSTEMS_GROUP, available_systems, load_constraint, plugin_class
from .result import Result
from .simulate import simulate

__all__ = ["CampaignScenario", "generate_scenario", "run_campaign", "run_one"]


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
    return getattr(plugin_class(SYSTEMS_GROUP, name), "campaign_draw", None)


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
            f"{name}.campaign_draw must return a flatctl.draws.CampaignDraw, got {drawn!r}"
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


def run_one(seed: int, index: int) -> dict[str, Any]:
    """Generate, simulate and check run ``index``; returns a JSON-ready record.

    The record has ``index``, ``system``, ``status`` (``"ok"``, ``"error"`` or ``"violation"``),
    ``error`` (class name) and ``message`` for an error, ``problems`` for a violation,
    ``max_violation`` and ``wall_s``.
    """
    start = _time.perf_counter()
    record: dict[str, Any] = {"index": int(index), "system": None, "status": "ok"}
    stage = "build"
    try:
        scenario = generate_scenario(seed, index)
        record["system"] = scenario.system_name
        stage = "simulate"
        result = simulate(scenario.cascade, scenario.x0, scenario.t_final, **scenario.simulation)
    except Exception as exc:  # counted by class; non-flatctl classes are library bugs
        record.update(
            status="error",
            error=type(exc).__name__,
            flatctl=isinstance(exc, FlatctlError),
            stage=stage,
            message=str(exc).strip().splitlines()[0][:300] if str(exc).strip() else "",
            time=getattr(exc, "time", None),
        )
        if record["system"] is None:
            record["system"] = _system_of(seed, index)
    else:
        problems, relaxed_max = check_result(scenario, result)
        record["max_violation"] = result.max_violation()
        if relaxed_max >= 0:
            record["relaxed_exceedance"] = relaxed_max
        if problems:
            record.update(status="violation", problems=problems)
            record["scenario"] = scenario.description
    record["wall_s"] = _time.perf_counter() - start
    return record


def _system_of(seed: int, index: int) -> str:
    rng = np.random.default_rng([int(seed), int(index)])
    names = campaign_systems()
    return names[int(rng.integers(len(names)))]


def run_campaign(
    n: int, seed: int = 0, *, progress: Callable[[int, dict[str, Any]], None] | None = None
) -> dict[str, Any]:
    """Run ``n`` generated scenarios and count silent violations and errors by class.

    Parameters
    ----------
    n : int
        Number of runs, ``>= 0``.
    seed : int
        Seed of the generator (run ``i`` draws from ``default_rng([seed, i])``).
    progress : callable, optional
        Called after each run with ``(i, record)``.

    Returns
    -------
    dict
        ``{"runs": int, "violations": int, "errors": {class_name: count}}`` plus ``seed``,
        ``wall_s``, ``ok``, ``relaxed_exceedances`` (runs where a constraint under a relaxed
        barrier reached or crossed zero, reported by ``max_violation()``), ``relaxed_worst``
        (the largest such value, with its run), ``by_system``
        (per system: runs, ok, violations, errors), ``unexpected`` (errors that are not
        :class:`FlatctlError`: library bugs), ``violation_details`` and ``failures`` (the first
        50 records of each kind).
    """
    n, seed = int(n), int(seed)
    if n < 0:
        raise ValueError(f"run_campaign: n must be >= 0, got {n}")
    start = _time.perf_counter()
    errors: Counter[str] = Counter()
    by_system: dict[str, dict[str, Any]] = {}
    violations, ok, relaxed = [], 0, 0
    relaxed_worst: dict[str, Any] | None = None
    failures, unexpected = [], []
    for i in range(n):
        record = run_one(seed, i)
        entry = by_system.setdefault(
            record["system"], {"runs": 0, "ok": 0, "violations": 0, "errors": Counter()}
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
            brief = {k: record[k] for k in ("index", "system", "error", "stage", "time", "message")}
            if len(failures) < 50:
                failures.append(brief)
            if not record["flatctl"]:
                unexpected.append(brief)
        if "relaxed_exceedance" in record:
            relaxed += 1
            if relaxed_worst is None or record["relaxed_exceedance"] > relaxed_worst["value"]:
                relaxed_worst = {
                    "index": record["index"],
                    "system": record["system"],
                    "value": record["relaxed_exceedance"],
                }
        if progress is not None:
            progress(i, record)
    return {
        "runs": n,
        "violations": len(violations),
        "errors": dict(sorted(errors.items())),
        "seed": seed,
        "wall_s": _time.perf_counter() - start,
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
    lines.append(f"silent violations: {report['violations']}")
    for v in report.get("violation_details", [])[:10]:
        lines.append(f"  run {v['index']} ({v['system']}): {'; '.join(v['problems'])}")
    return "\n".join(lines)
