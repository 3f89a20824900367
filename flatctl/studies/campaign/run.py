"""Campaign, step 2: run each drawn scenario (and the NMPC on it, if asked), as sweep tasks.

:func:`run_one` draws, simulates with :func:`flatctl.simulate` (catching the library's errors by
class) and checks run ``index``; with ``against_nmpc`` the NMPC baseline gets the same problem and
each IC-TVO failure is classified as one on a feasible or a likely infeasible problem
(:mod:`flatctl.studies.feasibility`). :func:`run_campaign` gives the runs to
:func:`flatctl.studies.sweep.sweep` (in process, on a local Dask cluster or on a running
scheduler), each built from its ``(seed, index)`` on the worker, so the records are the same on any
number of workers.
"""

from __future__ import annotations

import json
import time as _time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ...engine.simulate import simulate
from ...errors import ConfigurationError, FlatctlError
from ..records import message_of
from .check import check_result
from .execute import run_tasks
from .generate import TUNINGS, CampaignScenario, generate_scenario, system_of
from .report import summarize

__all__ = [
    "NMPC_MODES",
    "campaign_task",
    "campaign_tasks",
    "nmpc_records_of",
    "run_campaign",
    "run_one",
]


#: ``against_nmpc`` modes: run the NMPC on every run (RMSE ratios) or on IC-TVO's failures only.
NMPC_MODES = ("all", "failures")


def _run_ictvo(
    seed: int, index: int, tuning: str = "drawn"
) -> tuple[dict[str, Any], CampaignScenario | None, Any]:
    """Generate, simulate and check run ``index``: its record, scenario and result (or None)."""
    start = _time.perf_counter()
    record: dict[str, Any] = {"index": int(index), "system": None, "status": "ok"}
    if tuning != "drawn":
        record["tuning"] = tuning
    stage = "build"
    scenario, result = None, None
    try:
        scenario = generate_scenario(seed, index, tuning)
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
            record["system"] = system_of(seed, index)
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


def run_one(
    seed: int,
    index: int,
    against_nmpc: str | None = None,
    tuning: str = "drawn",
    nmpc_record: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Generate, simulate and check run ``index``; returns a JSON-ready record.

    Parameters
    ----------
    seed, index : int
        The run (drawn from ``default_rng([seed, index])``).
    against_nmpc : {None, "all", "failures"}
        Also run the NMPC baseline on the same problem: on every run, or only where IC-TVO raised.
    tuning : {"drawn", "defaults"}
        The layers' tuning (:func:`~flatctl.studies.campaign.generate_scenario`); the problem,
        and so the NMPC's run, is the same for both.
    nmpc_record : dict, optional
        The NMPC's record of this run from an earlier campaign of the same seed (its ``nmpc``
        field), used instead of running the NMPC again; ignored when ``None``.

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
    record, scenario, result = _run_ictvo(seed, index, tuning)
    if against_nmpc is None:
        return record
    from ..feasibility import certificate, classify, run_nmpc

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
        if nmpc_record is not None:
            nmpc = dict(nmpc_record, reused=True)
        else:
            nmpc, _ = run_nmpc(scenario)
        proof = certificate(scenario) if failed else None
    record["nmpc"] = nmpc
    record["certificate"] = proof
    record["class"] = classify(record, nmpc, proof)
    return record


def campaign_task(task: dict[str, Any]) -> dict[str, Any]:
    """A sweep task's run: ``{"seed", "index"[, "nmpc"]}`` -> :func:`run_one`'s record.

    Module-level so that Dask workers import it; the task is two integers (and the NMPC mode),
    the scenario is drawn on the worker.
    """
    return run_one(
        int(task["seed"]),
        int(task["index"]),
        task.get("nmpc"),
        task.get("tuning", "drawn"),
        task.get("nmpc_record"),
    )


def campaign_tasks(
    n: int,
    seed: int,
    against_nmpc: str | None = None,
    tuning: str = "drawn",
    nmpc_records: dict[int, dict[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """The ``n`` tasks of the campaign seeded by ``seed``.

    The NMPC mode, the tuning and (when given) the NMPC's earlier record of each run are part
    of its task.
    """
    base: dict[str, Any] = {"seed": int(seed)}
    if against_nmpc is not None:
        base["nmpc"] = against_nmpc
    if tuning != "drawn":
        base["tuning"] = tuning
    tasks = []
    for i in range(int(n)):
        task = {**base, "index": i}
        earlier = (nmpc_records or {}).get(i)
        if earlier is not None:
            task["nmpc_record"] = earlier
        tasks.append(task)
    return tasks


def nmpc_records_of(path: str | Path, seed: int) -> dict[int, dict[str, Any]]:
    """The NMPC's record of each run in a campaign's records file (JSON lines), by index.

    Parameters
    ----------
    path : str or Path
        ``--records`` of an earlier ``--against-nmpc`` campaign.
    seed : int
        The seed this campaign runs; the file's runs must be of the same seed (their NMPC runs
        are then of the same problems; checked by the system each run draws).

    Raises
    ------
    ConfigurationError
        The file is missing, holds no NMPC record, or is of another seed.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigurationError(f"--nmpc-from: no records file at {path}")
    out: dict[int, dict[str, Any]] = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        record = json.loads(line)
        index = int(record["index"])
        if record.get("system") != system_of(seed, index):
            raise ConfigurationError(
                f"--nmpc-from: {path} line {number}: run {index} is a {record.get('system')} "
                f"run, but run {index} of seed {seed} draws {system_of(seed, index)}: the file is "
                "of another seed"
            )
        if record.get("nmpc") is not None:
            out[int(record["index"])] = record["nmpc"]
    if not out:
        raise ConfigurationError(f"--nmpc-from: {path} holds no NMPC record (--against-nmpc)")
    return out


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
    tuning: str = "drawn",
    nmpc_from: str | Path | None = None,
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
    tuning : {"drawn", "defaults"}
        The layers' tuning (:func:`~flatctl.studies.campaign.generate_scenario`).
    nmpc_from : str or Path, optional
        With ``against_nmpc``: the records file of an earlier ``--against-nmpc`` campaign of the
        same seed; its NMPC records are reused (the problems are the same whatever the tuning),
        and the NMPC runs only where that file has none.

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
    n, seed = int(n), int(seed)
    if n < 0:
        raise ValueError(f"run_campaign: n must be >= 0, got {n}")
    if against_nmpc not in (None, *NMPC_MODES):
        raise ConfigurationError(
            f"against_nmpc must be one of {NMPC_MODES} or None, got {against_nmpc!r}"
        )

    if tuning not in TUNINGS:
        raise ConfigurationError(f"campaign tuning must be one of {TUNINGS}, got {tuning!r}")
    if nmpc_from is not None and against_nmpc is None:
        raise ConfigurationError("--nmpc-from needs --against-nmpc")
    earlier = None if nmpc_from is None else nmpc_records_of(nmpc_from, seed)

    def summary(done: list[dict[str, Any]], elapsed_s: float) -> dict[str, Any]:
        report = {**summarize(done, seed), "wall_s": elapsed_s}  # this call's, not the runs' sum
        report["tuning"] = tuning
        return report

    return run_tasks(
        campaign_tasks(n, seed, against_nmpc, tuning, earlier),
        campaign_task,
        summary,
        description="campaign",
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
