"""The campaigns' one runner: tasks on :func:`flatctl.studies.sweep.sweep`, then their report.

:func:`run_tasks` is what the single-robot campaign (:func:`~flatctl.studies.campaign.run_campaign`)
and the fleet campaign (:func:`~flatctl.studies.campaign.fleet.run_fleet_campaign`) share: the
progress callback counting the runs finished, the sweep (records, ``resume``, workers, scheduler or
client, batches) and the report, made by the campaign's own summary from the records and this call's
wall time, with where the runs executed. Each campaign passes in its tasks, the module-level
function that runs one and its summary.
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["run_tasks"]


def run_tasks(
    tasks: list[dict[str, Any]],
    task: Callable[[dict[str, Any]], dict[str, Any]],
    summary: Callable[[list[dict[str, Any]], float], dict[str, Any]],
    *,
    description: str,
    progress: Callable[[int, dict[str, Any]], None] | None = None,
    records: str | Path | None = None,
    show_progress: bool | None = False,
    **where: Any,
) -> dict[str, Any]:
    """Run a campaign's tasks as one sweep and report on their records.

    Parameters
    ----------
    tasks : list of dict
        The campaign's task descriptions (small and picklable: a seed and an index, ...).
    task : callable
        ``task(description) -> record``, module-level so that Dask workers import it.
    summary : callable
        ``summary(records, elapsed_s) -> report``: the campaign's report from every record (those
        resumed from ``records`` too) and this call's wall time in seconds so far.
    description : str
        The sweep's name on its progress bar (``"campaign"``, ``"fleet campaign"``).
    progress : callable, optional
        Called after each new run with ``(i, record)``, ``i`` counting the runs finished so far
        (from 0; the runs resumed from ``records`` are not counted).
    records : str or Path, optional
        JSON-lines file receiving one record per run as it finishes (the sweep's ``out``).
    show_progress : bool, optional
        The sweep's progress bar (its ``progress``; ``None``: when standard error is a terminal).
    **where
        The sweep's other options, as the campaigns take them: ``workers``, ``scheduler``,
        ``client`` (where the runs execute), ``resume``, ``quiet`` and ``batch`` (see
        :func:`flatctl.studies.sweep.sweep`).

    Returns
    -------
    dict
        ``summary``'s report with ``workers``: where the runs executed (the scheduler's address,
        ``"client"`` for a client passed in, else the number of workers, ``"per core"`` for
        ``None``).
    """
    from ..sweep import sweep

    start = _time.perf_counter()
    count = 0

    def on_record(record: dict[str, Any]) -> None:
        nonlocal count
        if progress is not None:
            progress(count, record)
        count += 1

    done = sweep(
        tasks,
        task,
        out=records,
        on_record=on_record,
        progress=show_progress,
        description=description,
        **where,
    )
    report = summary(done, _time.perf_counter() - start)
    workers, scheduler = where.get("workers"), where.get("scheduler")
    client = where.get("client")
    report["workers"] = scheduler or ("client" if client is not None else (workers or "per core"))
    return report
