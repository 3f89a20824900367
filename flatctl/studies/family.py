"""Scenario families: seeded draws around a scenario, and IC-TVO against the NMPC on each draw.

A ``[family]`` table in a scenario file says how draws differ from the base scenario; every
entry is optional (absent: no change):

``waypoint_jitter = r``
    Every way-point of a spline reference but the first (the start is on it) moves by a vector
    drawn uniformly in the ball of radius ``r`` (units of the flat output); a circle reference's
    centre moves likewise.
``normal_rotation = a``
    Every output constraint with a ``normal`` (a half-space) turns by an angle drawn uniformly in
    ``[-a, a]`` degrees (in two dimensions a rotation; in more, towards a random orthogonal
    direction), about the point of its boundary nearest to where the reference comes closest to
    it (so the draw still meets the constraint where the base scenario does).
``offset_shift = s``
    Every output constraint's ``offset`` (a half-space) and each entry of its ``center`` (a ball)
    shifts by an amount drawn uniformly in ``[-s, s]``.
``speed_scale = [k_lo, k_hi]``
    Every time-varying parameter of the output constraints is evaluated at ``k t`` instead of
    ``t``, ``k`` drawn uniformly in the range: the constraints move ``k`` times as fast.
``input_scale = [k_lo, k_hi]``
    The ``lower`` and ``upper`` limits of every input constraint are multiplied by ``k``, drawn
    uniformly in the range.
``start_jitter = { label = a, ... }``
    Each named state entry (by the plug-in's state label) moves by an amount drawn uniformly in
    ``[-a, a]``.

A draw is a function of ``(scenario, seed, index)`` only: its generator is
``numpy.random.default_rng([seed, index])``. A draw whose start is not strictly inside its output
constraints is drawn again from the same generator (at most 100 times).

:class:`DrawTask` runs one draw with both controllers and returns a JSON-ready record; tasks are
independent and picklable, so any executor can run them (:func:`run_tasks`), and
:func:`run_family` sends them through :func:`flatctl.studies.sweep.sweep` (Dask) with ``workers``.
"""

from __future__ import annotations

import copy
import math
import re
import time
import tomllib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import FlatctlError, ScenarioError
from ..scenario.builder import FAMILY_KEYS, Scenario, build_scenario
from .feasibility import FEASIBLE_TOL as FEASIBLE_TOLERANCE  # the one tolerance of "feasible"

__all__ = [
    "FAMILY_KEYS",
    "DrawTask",
    "draw_data",
    "draw_scenario",
    "family_tasks",
    "run_draw",
    "run_family",
    "run_tasks",
    "summarize",
]

_ATTEMPTS = 100
_T = re.compile(r"\bt\b")


# ----------------------------------------------------------------------------- the table
def _family(data: dict[str, Any], path: str) -> dict[str, Any]:
    """The ``[family]`` table, checked: numbers where numbers belong, ranges ``[lo, hi]``."""
    table = data.get("family")
    if not isinstance(table, dict):
        raise ScenarioError(f"{path}: no [family] table: the scenario describes no family")
    out: dict[str, Any] = {}
    for key, value in table.items():
        where = f"{path}: field 'family.{key}'"
        if key not in FAMILY_KEYS:
            raise ScenarioError(f"{where}: unknown field; known: {sorted(FAMILY_KEYS)}")
        if key in ("waypoint_jitter", "normal_rotation", "offset_shift"):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
                raise ScenarioError(f"{where}: must be a number >= 0, got {value!r}")
            out[key] = float(value)
        elif key in ("speed_scale", "input_scale"):
            ok = (
                isinstance(value, list)
                and len(value) == 2
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
                and 0 < value[0] <= value[1]
            )
            if not ok:
                raise ScenarioError(f"{where}: must be [low, high] with 0 < low <= high")
            out[key] = (float(value[0]), float(value[1]))
        else:  # start_jitter
            bad = not isinstance(value, dict) or any(
                isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0
                for v in value.values()
            )
            if bad:
                raise ScenarioError(f"{where}: must be a table {{state label = amplitude >= 0}}")
            out[key] = {str(k): float(v) for k, v in value.items()}
    return out


# ----------------------------------------------------------------------------- one draw
def _in_ball(rng: np.random.Generator, dim: int, radius: float) -> np.ndarray:
    """A point drawn uniformly in the ball of ``radius`` in ``dim`` dimensions."""
    direction = rng.normal(size=dim)
    direction /= np.linalg.norm(direction) or 1.0
    return radius * rng.uniform() ** (1.0 / dim) * direction


def _turned(rng: np.random.Generator, normal: np.ndarray, degrees: float) -> tuple:
    """``normal`` turned by an angle uniform in ``[-degrees, degrees]``; (new normal, angle)."""
    angle = math.radians(rng.uniform(-degrees, degrees))
    if normal.size == 2:
        c, s = math.cos(angle), math.sin(angle)
        return np.array([c * normal[0] - s * normal[1], s * normal[0] + c * normal[1]]), angle
    other = rng.normal(size=normal.size)
    other -= other @ normal / (normal @ normal) * normal
    other *= np.linalg.norm(normal) / (np.linalg.norm(other) or 1.0)
    return math.cos(angle) * normal + math.sin(angle) * other, angle


def _add(value: Any, shift: float) -> Any:
    """A scenario parameter (number or expression of ``t``) plus ``shift``."""
    if isinstance(value, str):
        return f"({value}) + {shift!r}"
    return float(value) + shift


def _scaled(value: Any, k: float) -> Any:
    """A parameter (number, expression or list of them) times ``k``."""
    if isinstance(value, list):
        return [_scaled(v, k) for v in value]
    if isinstance(value, str):
        return f"{k!r} * ({value})"
    return float(value) * k


def _time_scaled(value: Any, k: float) -> Any:
    """A parameter with ``t`` replaced by ``k t`` (numbers unchanged)."""
    if isinstance(value, list):
        return [_time_scaled(v, k) for v in value]
    if isinstance(value, str):
        return _T.sub(f"({k!r} * t)", value)
    return value


def _pivot(scenario: Scenario, index: int, normal: np.ndarray) -> np.ndarray:
    """The boundary point of output constraint ``index`` (a half-space) nearest to where the
    reference comes closest to it, on a grid of 201 times over the run."""
    times = np.linspace(0.0, scenario.t_final, 201)
    reference = scenario.cost.reference.numeric(times)
    constraint = scenario.output_constraints[index]
    values = np.array(
        [
            float(np.asarray(constraint(r, t)).reshape(-1)[0])
            for r, t in zip(reference, times, strict=True)
        ]
    )
    i = int(np.argmin(np.abs(values)))
    return reference[i] - values[i] * normal / (normal @ normal)


def _draw_once(
    base: dict[str, Any], family: dict[str, Any], rng: np.random.Generator, path: str
) -> tuple[dict[str, Any], dict[str, Any]]:
    data = copy.deepcopy(base)
    data.pop("family", None)
    drawn: dict[str, Any] = {}
    ref = data.get("reference", {})
    if family.get("waypoint_jitter"):
        r = family["waypoint_jitter"]
        if ref.get("type", "spline") == "circle":
            move = _in_ball(rng, len(ref["center"]), r)
            ref["center"] = (np.asarray(ref["center"], float) + move).tolist()
            drawn["center_moved"] = move.tolist()
        else:
            points = np.asarray(ref["points"], dtype=float)
            moves = np.zeros_like(points)
            for j in range(1, points.shape[0]):
                moves[j] = _in_ball(rng, points.shape[1], r)
            ref["points"] = (points + moves).tolist()
            drawn["waypoints_moved"] = moves[1:].tolist()
    constraints = data.get("output_layer", {}).get("constraints", [])
    if "speed_scale" in family:
        k = float(rng.uniform(*family["speed_scale"]))
        for table in constraints:
            for key in [key for key in table if key != "type"]:
                table[key] = _time_scaled(table[key], k)
        drawn["speed_scale"] = k
    if family.get("offset_shift"):
        s, shifts = family["offset_shift"], []
        for table in constraints:
            if "offset" in table or "normal" in table:
                shift = float(rng.uniform(-s, s))
                table["offset"] = _add(table.get("offset", 0.0), shift)
                shifts.append(shift)
            if "center" in table:
                moves = rng.uniform(-s, s, size=len(table["center"]))
                table["center"] = [
                    _add(c, float(d)) for c, d in zip(table["center"], moves, strict=True)
                ]
                shifts.append(moves.tolist())
        drawn["offset_shift"] = shifts
    if family.get("normal_rotation") and any("normal" in c for c in constraints):
        located = build_scenario(data, path)  # the drawn reference, to find the pivots
        angles = []
        for i, table in enumerate(constraints):
            if "normal" not in table:
                continue
            normal = np.asarray(table["normal"], dtype=float)
            pivot = _pivot(located, i, normal)
            turned, angle = _turned(rng, normal, family["normal_rotation"])
            table["normal"] = turned.tolist()
            table["offset"] = _add(table.get("offset", 0.0), float((normal - turned) @ pivot))
            angles.append(math.degrees(angle))
        drawn["normal_rotation_deg"] = angles
    if "input_scale" in family:
        k = float(rng.uniform(*family["input_scale"]))
        for table in data.get("input_layer", {}).get("constraints", []):
            for key in ("lower", "upper"):
                if key in table:
                    table[key] = _scaled(table[key], k)
        drawn["input_scale"] = k
    if family.get("start_jitter"):
        state = list(data["initial"]["state"])
        labels = _state_labels(base, path)
        moves = {}
        for label, amplitude in family["start_jitter"].items():
            if label not in labels:
                raise ScenarioError(
                    f"{path}: field 'family.start_jitter': no state {label!r}; states: {labels}"
                )
            move = float(rng.uniform(-amplitude, amplitude))
            state[labels.index(label)] += move
            moves[label] = move
        data["initial"]["state"] = state
        drawn["start_moved"] = moves
    return data, drawn


def _state_labels(data: dict[str, Any], path: str) -> list[str]:
    from ..registry import load_system

    system = data.get("system", {})
    try:
        return list(load_system(system.get("name", ""), **system.get("params", {})).states)
    except FlatctlError as exc:
        raise ScenarioError(f"{path}: [system]: {exc}") from exc


def _start_inside(scenario: Scenario) -> bool:
    y0 = np.asarray(scenario.system.flat_output(scenario.x0)).reshape(-1)
    return all(np.all(np.asarray(c(y0, 0.0)) < 0) for c in scenario.output_constraints)


def draw_data(
    data: dict[str, Any], seed: int, index: int, path: str = "<scenario>"
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The tables of draw ``index`` of the family of ``data`` seeded by ``seed``.

    Parameters
    ----------
    data : dict
        The base scenario's tables, with its ``[family]``.
    seed, index : int
        The family's seed and the draw's number (>= 0).
    path : str
        For messages.

    Returns
    -------
    tables : dict
        The draw's scenario tables (without ``[family]``).
    drawn : dict
        What was drawn (JSON-ready): way-point moves, rotation angles (deg), shifts, scales,
        start moves, and ``attempts`` (draws until the start was strictly inside).

    Raises
    ------
    ScenarioError
        A malformed ``[family]``, or no draw in 100 with a start strictly inside.
    """
    family = _family(data, path)
    rng = np.random.default_rng([int(seed), int(index)])
    for attempt in range(1, _ATTEMPTS + 1):
        tables, drawn = _draw_once(data, family, rng, path)
        if _start_inside(build_scenario(tables, path)):
            drawn["attempts"] = attempt
            return tables, drawn
    raise ScenarioError(
        f"{path}: family draw {index} (seed {seed}): no start strictly inside the output "
        f"constraints in {_ATTEMPTS} draws; narrow the [family] ranges"
    )


def draw_scenario(text: str, seed: int, index: int, path: str = "<scenario>") -> Scenario:
    """Draw ``index`` of the family of the scenario ``text`` (TOML) seeded by ``seed``, built."""
    tables, drawn = draw_data(_parse(text, path), seed, index, path)
    scenario = build_scenario(tables, f"{path} [draw {index}, seed {seed}]")
    scenario.data["drawn"] = drawn
    return scenario


def _parse(text: str, path: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: malformed TOML: {exc}") from exc


# ----------------------------------------------------------------------------- one task
def _finite(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def input_rate_rms(result: Any) -> float:
    """``sqrt(mean_t ||du/dt||^2)`` of a run's applied input, by differences on its output grid
    (units of the input per second; a held input's jumps count as steep rates)."""
    u, t = np.asarray(result.u, dtype=float), np.asarray(result.times, dtype=float)
    if u.shape[0] < 2:
        return 0.0
    rates = np.diff(u, axis=0) / np.diff(t)[:, None]
    return float(np.sqrt(np.mean(np.sum(rates**2, axis=1))))


def _run(
    controller: Any, scenario: Scenario, t_final: float, sim: dict, warm_up: bool = False
) -> dict[str, Any]:
    """One run as a record; with ``warm_up``, a first run pays for building (and compiling) the
    closed loop and the record is of a second, identical run."""
    from ..engine.cascade import Cascade
    from ..engine.simulate import simulate

    start = time.perf_counter()
    if isinstance(controller, Cascade):  # a sweep reports outcomes, not warnings
        sim = {**sim, "check": False}
    try:
        result = simulate(controller, scenario.x0, t_final, **sim)
        if warm_up:
            start = time.perf_counter()
            result = simulate(controller, scenario.x0, t_final, **sim)
    except FlatctlError as exc:
        return {
            "completed": False,
            "error": f"{type(exc).__name__}: {str(exc).splitlines()[0]}",
            "error_time": _finite(exc.time),
            "elapsed_s": time.perf_counter() - start,
        }
    record = {
        "completed": True,
        "rmse": _finite(result.rmse()),
        "max_violation": _finite(result.max_violation()),
        "wall_s": _finite(result.meta.get("wall_s")),
        "elapsed_s": time.perf_counter() - start,
        "input_rate_rms": _finite(input_rate_rms(result)),
    }
    if "failures" in result.meta:
        record["solver_failures"] = int(result.meta["failures"])
    return record


@dataclass(frozen=True)
class DrawTask:
    """One family draw run by IC-TVO, the NMPC and the CBF-QP baseline: a function of its fields
    only.

    Calling it returns a JSON-ready record (see :func:`summarize`). Picklable, so that an
    executor may run it in another process.

    Attributes
    ----------
    text : str
        The scenario file's TOML text (with its ``[family]``).
    seed, index : int
        The family's seed and the draw's number.
    path : str
        For messages.
    t_final : float or None
        Run length (s); default the scenario's.
    jit : bool or None
        Override the scenario's ``jit`` for both controllers.
    """

    text: str
    seed: int
    index: int
    path: str = "<scenario>"
    t_final: float | None = None
    jit: bool | None = None

    def __call__(self) -> dict[str, Any]:
        """Draw, run both controllers, and return the record."""
        from ..baselines import CBFQP, NMPC

        record: dict[str, Any] = {"index": self.index, "seed": self.seed}
        try:
            scenario = draw_scenario(self.text, self.seed, self.index, self.path)
        except FlatctlError as exc:
            record["error"] = f"{type(exc).__name__}: {exc}"
            return record
        record["drawn"] = scenario.data.pop("drawn")
        t_final = scenario.t_final if self.t_final is None else float(self.t_final)
        sim = dict(scenario.simulation)
        if self.jit is not None:
            sim["jit"] = self.jit
        # IC-TVO builds (and compiles) its closed loop in its first run, the NMPC in its
        # constructor: the IC-TVO run is timed after a warm-up, so neither time has a build.
        # The reference findings (flatctl.engine.checks) go into the record instead of warnings.
        try:
            findings = scenario.cascade.check(scenario.x0, t_final)
        except FlatctlError as exc:
            findings = [f"{type(exc).__name__}: {exc}"]
        record["reference_findings"] = [str(f) for f in findings]
        record["ictvo"] = _run(
            scenario.cascade, scenario, t_final, dict(sim, check=False), warm_up=True
        )
        overrides = {} if self.jit is None else {"jit": self.jit}
        try:
            nmpc = NMPC.from_scenario(scenario, **overrides)
        except FlatctlError as exc:
            record["nmpc"] = {"completed": False, "error": f"{type(exc).__name__}: {exc}"}
        else:
            record["nmpc"] = _run(nmpc, scenario, t_final, {})
        try:
            cbf = CBFQP.from_scenario(scenario)
        except FlatctlError as exc:
            record["cbf_qp"] = {"completed": False, "error": f"{type(exc).__name__}: {exc}"}
        else:
            record["cbf_qp"] = _run(cbf, scenario, t_final, {})
        ic, nm, cb = record["ictvo"], record["nmpc"], record["cbf_qp"]
        nmpc_feasible = nm["completed"] and (nm.get("max_violation") or 0.0) <= FEASIBLE_TOLERANCE
        record["nmpc_feasible"] = bool(nmpc_feasible)
        record["ictvo_failed_where_nmpc_feasible"] = bool(nmpc_feasible and not ic["completed"])
        both = ic["completed"] and nm["completed"] and ic.get("rmse") and nm.get("rmse")
        record["rmse_ratio"] = ic["rmse"] / nm["rmse"] if both else None
        cbf_ok = cb["completed"] and (cb.get("max_violation") or 0.0) <= FEASIBLE_TOLERANCE
        record["cbf_qp_feasible"] = bool(cbf_ok)
        record["cbf_qp_failed_where_nmpc_feasible"] = bool(nmpc_feasible and not cbf_ok)
        with_nm = cbf_ok and nm["completed"] and cb.get("rmse") and nm.get("rmse")
        record["cbf_qp_rmse_ratio"] = cb["rmse"] / nm["rmse"] if with_nm else None
        return record


def family_tasks(
    text: str,
    n: int,
    seed: int = 0,
    *,
    path: str = "<scenario>",
    t_final: float | None = None,
    jit: bool | None = None,
) -> list[DrawTask]:
    """The tasks of draws ``0 .. n-1`` of the family of the scenario ``text``.

    Raises
    ------
    ScenarioError
        ``n < 1``, or the scenario has no valid ``[family]`` table (checked once here).
    """
    if int(n) < 1:
        raise ScenarioError(f"{path}: a family needs at least one draw, got {n}")
    _family(_parse(text, path), path)
    return [DrawTask(text, int(seed), i, path, t_final, jit) for i in range(int(n))]


Executor = Callable[[Callable[[DrawTask], Any], Iterable[DrawTask]], Iterable[Any]]


def run_tasks(
    tasks: Sequence[DrawTask],
    executor: Executor | None = None,
    on_record: Callable[[dict[str, Any]], Any] | None = None,
) -> list[dict[str, Any]]:
    """Run the tasks and return their records in task order.

    Parameters
    ----------
    tasks : sequence of DrawTask
        The draws.
    executor : callable, optional
        ``executor(fn, tasks)``, any ``map``-like callable that yields ``fn(task)`` in task order
        (e.g. ``concurrent.futures.ProcessPoolExecutor().map``); default: one after the other
        in this process.
    on_record : callable, optional
        Receives each record as it arrives (for progress).
    """
    results = (task() for task in tasks) if executor is None else executor(_call, tasks)
    records = []
    for record in results:
        records.append(record)
        if on_record is not None:
            on_record(record)
    return records


def _call(task: DrawTask) -> dict[str, Any]:
    return task()


def run_draw(task: dict[str, Any]) -> dict[str, Any]:
    """The record of one draw from its task as a dict (the fields of :class:`DrawTask`): the
    module-level function :func:`flatctl.studies.sweep.sweep` sends to its workers.

    Parameters
    ----------
    task : dict
        ``text``, ``seed``, ``index`` and optionally ``path``, ``t_final``, ``jit``.

    Returns
    -------
    dict
        The draw's record, with ``"status"`` ``"ok"`` (a draw that fails is a record too).
    """
    return {"status": "ok", **DrawTask(**task)()}


def _sweep(
    tasks: Sequence[DrawTask], workers: int, on_record: Callable[[dict[str, Any]], Any] | None
) -> list[dict[str, Any]]:
    """The draws through :func:`flatctl.studies.sweep.sweep` (Dask; ``workers = 1``: this
    process)."""
    from dataclasses import asdict

    from .sweep import sweep

    def strip(record: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in record.items() if k not in ("key", "status")}

    records = sweep(
        [asdict(task) for task in tasks],
        run_draw,
        workers=workers,
        on_record=None if on_record is None else (lambda r: on_record(strip(r))),
        description="family",
    )
    out = []
    for task, record in zip(tasks, records, strict=True):
        if "index" not in record:  # run_draw raised something that is not a FlatctlError
            record = {"index": task.index, "seed": task.seed, "error": record.get("error", "")}
        out.append(strip(record))
    return out


# ----------------------------------------------------------------------------- summary
def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def summarize(records: list[dict[str, Any]]) -> dict[str, Any]:
    """The family's JSON record from the per-draw records.

    Returns
    -------
    dict
        ``draws``; ``ictvo_failures`` and ``nmpc_failures`` (draws where the controller raised,
        or the draw itself could not be made); ``ictvo_failures_where_nmpc_feasible`` (IC-TVO
        raised where the NMPC completed within 1e-3 of every constraint); ``rmse_ratio_median``
        and ``rmse_ratio_p90`` (IC-TVO / NMPC on draws both complete); ``ratio_wall`` (NMPC /
        IC-TVO, the controllers' wall times ``Result.meta["wall_s"]`` summed over the draws
        both complete; IC-TVO's timed after a warm-up run); the CBF-QP baseline's
        ``cbf_qp_failures`` (raised, or past 1e-3 of a constraint), ``cbf_qp_infeasible_qp``
        (of which an infeasible QP), ``cbf_qp_failures_where_nmpc_feasible``,
        ``cbf_qp_rmse_ratio_median`` and ``cbf_qp_rmse_ratio_p90`` (CBF-QP / NMPC on draws both
        complete and feasible); the median wall times ``ictvo_wall_s_median``,
        ``nmpc_wall_s_median``, ``cbf_qp_wall_s_median`` (s); ``per_draw``.
    """
    ic_fail = sum(1 for r in records if not r.get("ictvo", {}).get("completed", False))
    nm_fail = sum(1 for r in records if not r.get("nmpc", {}).get("completed", False))
    ratios = [r["rmse_ratio"] for r in records if r.get("rmse_ratio") is not None]
    cbf_ratios = [r["cbf_qp_rmse_ratio"] for r in records if r.get("cbf_qp_rmse_ratio")]
    cbf = [r for r in records if "cbf_qp" in r]
    cbf_walls = [r["cbf_qp"]["wall_s"] for r in cbf if r["cbf_qp"].get("wall_s")]
    both = [
        r for r in records if r.get("ictvo", {}).get("wall_s") and r.get("nmpc", {}).get("wall_s")
    ]
    wall_ic = sum(r["ictvo"]["wall_s"] for r in both)
    wall_nm = sum(r["nmpc"]["wall_s"] for r in both)
    return {
        "draws": len(records),
        "ictvo_failures": ic_fail,
        "nmpc_failures": nm_fail,
        "ictvo_failures_where_nmpc_feasible": sum(
            1 for r in records if r.get("ictvo_failed_where_nmpc_feasible")
        ),
        "rmse_ratio_median": _percentile(ratios, 50),
        "rmse_ratio_p90": _percentile(ratios, 90),
        "ratio_wall": wall_nm / wall_ic if wall_ic > 0 else None,
        "cbf_qp_failures": sum(1 for r in cbf if not r.get("cbf_qp_feasible")),
        "cbf_qp_infeasible_qp": sum(
            1 for r in cbf if "InfeasibleQPError" in str(r["cbf_qp"].get("error", ""))
        ),
        "cbf_qp_failures_where_nmpc_feasible": sum(
            1 for r in cbf if r.get("cbf_qp_failed_where_nmpc_feasible")
        ),
        "cbf_qp_rmse_ratio_median": _percentile(cbf_ratios, 50),
        "cbf_qp_rmse_ratio_p90": _percentile(cbf_ratios, 90),
        "cbf_qp_wall_s_median": _percentile(cbf_walls, 50),
        "ictvo_wall_s_median": _percentile(
            [r["ictvo"]["wall_s"] for r in records if r.get("ictvo", {}).get("wall_s")], 50
        ),
        "nmpc_wall_s_median": _percentile(
            [r["nmpc"]["wall_s"] for r in records if r.get("nmpc", {}).get("wall_s")], 50
        ),
        "per_draw": records,
    }


def run_family(
    text: str,
    n: int,
    seed: int = 0,
    *,
    path: str = "<scenario>",
    t_final: float | None = None,
    jit: bool | None = None,
    executor: Executor | None = None,
    on_record: Callable[[dict[str, Any]], Any] | None = None,
    workers: int | None = None,
) -> dict[str, Any]:
    """Run ``n`` draws of the family of a scenario with IC-TVO and the NMPC.

    Parameters
    ----------
    text : str
        The scenario file's TOML text, with its ``[family]``.
    n : int
        Number of draws (>= 1).
    seed : int
        The family's seed.
    path : str
        For messages.
    t_final : float, optional
        Run length (s); default the scenario's.
    jit : bool, optional
        Override the scenario's ``jit`` for both controllers.
    executor, on_record : callable, optional
        See :func:`run_tasks`.
    workers : int, optional
        Run the draws through :func:`flatctl.studies.sweep.sweep` on a local Dask cluster of this
        many
        worker processes (``1``: in this process) instead of ``executor``. The records are the
        same either way (each depends on its draw only); the wall times are each process's.

    Returns
    -------
    dict
        The family's JSON record (:func:`summarize`).
    """
    tasks = family_tasks(text, n, seed, path=path, t_final=t_final, jit=jit)
    if workers is not None:
        return summarize(_sweep(tasks, workers, on_record))
    return summarize(run_tasks(tasks, executor, on_record))
