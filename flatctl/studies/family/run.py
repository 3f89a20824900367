"""Running a scenario family: one draw by IC-TVO, the NMPC and the CBF-QP baseline as a
picklable task, the tasks run serially, by any executor or as a sweep, and the summary.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...errors import FlatctlError, ScenarioError
from ...scenario.builder import Scenario
from ..feasibility import FEASIBLE_TOL as FEASIBLE_TOLERANCE  # the one tolerance of "feasible"
from .draw import _family, _parse, draw_scenario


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
    from ...engine.cascade import Cascade
    from ...engine.simulate import simulate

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
        from ...baselines import CBFQP, NMPC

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

    from ..sweep import sweep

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
