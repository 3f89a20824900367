"""One executor for every sweep: independent runs as Dask tasks, each record streamed to a file.

A *sweep* is a list of small, picklable task descriptions (a seed and an index, a scenario file's
text and a draw number, ...) and a function ``run(task) -> record`` (a JSON-ready dict) that a
worker calls on each. :func:`sweep` submits the tasks to Dask distributed and writes each record
to the output file as soon as its task finishes:

- **Where it runs.** ``workers=N`` starts a :class:`distributed.LocalCluster` of ``N`` worker
  processes (one thread each; default one per core) and prints its dashboard address;
  ``workers=1`` runs every task in this process, with no cluster (for debugging);
  ``scheduler="tcp://host:8786"`` connects to a running Dask scheduler (a real cluster) instead;
  ``client=`` uses a :class:`distributed.Client` you already hold (the clusters and scheduler
  connections are :mod:`flatctl.studies.cluster`'s; Dask is the optional ``flatctl[sweep]``, needed
  only off this process).
- **What travels.** Only the task and the (importable, module-level) ``run`` function are pickled;
  never a CasADi object. Each worker process builds what it needs; to build once per worker and
  problem, cache the builder in ``run``'s module (``functools.lru_cache`` keyed by the scenario
  text): a worker is a long-lived process, so the cache lives as long as it does.
- **Nothing lost.** Each record is one JSON line (:mod:`flatctl.studies.records`), appended with a
  single ``write`` of the full line, then flushed and ``fsync``-ed, so an interrupted sweep keeps
  every record it finished and a crash can at worst leave a partial *last* line. ``resume=True``
  ignores (and truncates) such a line, skips every task whose record is in the file and runs the
  rest: the file then holds the same records as an uninterrupted sweep (order aside; a record's own
  timings, such as a ``wall_s`` field, are measured again for the tasks that run again). A worker
  that dies in a task (killed, out of memory) has the task rescheduled on another worker (the
  scheduler's ``allowed-failures``, set from ``retries`` for a local cluster) and its record is
  written once, by this process, when the task finally finishes. A ``run`` that raises is a record
  too (its error class, message, and whether it is a :class:`~flatctl.errors.FlatctlError`), never
  a lost task.
- **Same answers.** A record depends on its task only (seed a run by its task, never by worker or
  order), so 1, 2 or N workers give the same records.
- **Progress.** A tqdm bar on standard error with the counts by outcome so far (shown when
  standard error is a terminal and tqdm is installed, or with ``progress=True``).

Examples
--------
>>> from flatctl.studies.sweep import sweep
>>> records = sweep([{"x": 1}, {"x": 2}], square, workers=1)   # doctest: +SKIP

with ``def square(task): return {"status": "ok", "y": task["x"] ** 2}`` in an importable module.
"""

from __future__ import annotations

import contextlib
import importlib.util
import itertools
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from ..errors import ConfigurationError
from ..extras import import_extra
from .cluster import available_workers, connect, local_cluster, parse_workers, worker_count
from .records import (
    Record,
    RecordFile,
    default_key,
    error_record,
    iter_records,
    message_of,
    normalized,
)

# The record file's and the cluster's names are re-exported: they were this module's.
__all__ = [
    "RecordFile",
    "available_workers",
    "default_key",
    "error_record",
    "iter_records",
    "measure_overhead",
    "message_of",
    "noop",
    "normalized",
    "parse_workers",
    "sweep",
]


def _execute(run: Callable[[Any], Record], task: Any, key: str) -> Record:
    """What a worker runs: ``run(task)`` with its key first; an exception becomes a record."""
    try:
        record = run(task)
        if not isinstance(record, dict):
            raise ConfigurationError(
                f"sweep: run({task!r}) must return a dict (a JSON-ready record), got "
                f"{type(record).__name__}"
            )
    except Exception as exc:  # a record, never a lost task
        record = error_record(exc)
    return {"key": key, **{k: v for k, v in record.items() if k != "key"}}


def _execute_batch(run: Callable[[Any], Record], items: list[tuple[str, Any]]) -> list[Record]:
    """A worker's batch of tasks: the record of each, in order."""
    return [_execute(run, task, k) for k, task in items]


class _Progress:
    """A tqdm bar with the counts by outcome in its postfix; a no-op when disabled."""

    def __init__(
        self, total: int, initial: Counter[str], enabled: bool | None, description: str
    ) -> None:
        self.counts = Counter(initial)
        self.bar: Any = None
        if enabled is None:  # a terminal's bar where tqdm is installed, no bar otherwise
            enabled = sys.stderr.isatty() and importlib.util.find_spec("tqdm") is not None
        if not enabled:
            return
        tqdm = import_extra("tqdm", "sweep", f"the progress bar of {description}").tqdm
        self.bar = tqdm(
            total=total,
            initial=sum(initial.values()),
            desc=description,
            unit="run",
            file=sys.stderr,
            dynamic_ncols=True,
        )
        self._show()

    def _show(self) -> None:
        self.bar.set_postfix_str(
            ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items())), refresh=False
        )

    def update(self, outcome: str) -> None:
        self.counts[outcome] += 1
        if self.bar is not None:
            self._show()
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _outcome(record: Record) -> str:
    """Default outcome of a record: its error class, else its status."""
    return str(record.get("error") or record.get("status") or "done")


def sweep(
    tasks: Iterable[Any],
    run: Callable[[Any], Record],
    *,
    out: str | Path | None = None,
    resume: bool = False,
    workers: int | None = None,
    scheduler: str | None = None,
    client: Any = None,
    key: Callable[[Any], str] = default_key,
    retries: int = 2,
    outcome: Callable[[Record], str] = _outcome,
    progress: bool | None = None,
    on_record: Callable[[Record], None] | None = None,
    description: str = "sweep",
    timeout: float = 5.0,
    window: int | None = None,
    batch: int = 1,
    quiet: bool = False,
) -> list[Record]:
    """Run ``run(task)`` for every task, on Dask, streaming each record to ``out`` as it finishes.

    Parameters
    ----------
    tasks : iterable
        Small, picklable task descriptions (JSON-like with the default ``key``); one run each.
    run : callable
        ``run(task) -> dict``, a module-level (importable) function: the record of one run,
        JSON-ready. It must depend on the task alone (seed by the task, not by worker or order).
    out : str or Path, optional
        JSON-lines output file, one record a line (with the task's ``"key"`` first). Without it
        the records are only returned.
    resume : bool
        Keep the records already in ``out`` and run only the missing tasks (a partial last line
        from a crash is dropped). Without it, ``out`` must be missing or empty.
    workers : int, optional
        Worker processes of a local cluster; default one per core. ``1`` runs in this process.
        Ignored with ``scheduler`` or ``client``.
    scheduler : str, optional
        Address of a running Dask scheduler (``"tcp://host:8786"``); checked within ``timeout``.
    client : distributed.Client, optional
        A client to submit through (not closed here).
    key : callable
        ``key(task) -> str``, the task's identity in ``out`` (default :func:`default_key`).
    retries : int
        Attempts after a failed one: Dask ``retries`` of each task, and for a local cluster the
        scheduler's ``allowed-failures`` (how often a task may lose its worker).
    outcome : callable
        ``outcome(record) -> str`` for the progress counts (default: error class, else status).
    progress : bool, optional
        Show the progress bar; default when standard error is a terminal.
    on_record : callable, optional
        Called with each new record as it is written (in this process).
    description : str
        Label of the progress bar.
    timeout : float
        Seconds to reach a ``scheduler`` before failing.
    window : int, optional
        Dask tasks submitted ahead of the finished ones (default 8 per worker, at least 32): a
        sweep of 10^6 tasks never holds 10^6 futures.
    batch : int
        Runs per Dask task (default 1). On a large cluster, batches of 10 to 100 short runs cut
        the scheduler's work by as much; the records of a batch are written when it finishes, and
        a batch whose worker dies is run again whole (each record is still written once).
    quiet : bool
        Do not print the local cluster's dashboard address.

    Returns
    -------
    list of dict
        Every task's record (those found in ``out`` on resume included), in task order.

    Raises
    ------
    MissingExtraError
        A local cluster or a scheduler asked for without Dask distributed installed
        (``pip install 'flatctl[sweep]'``), or ``progress=True`` without tqdm.
    ConfigurationError
        Two tasks with one key, ``out`` not resumable (see :class:`RecordFile`), records in ``out``
        of tasks that are not in this sweep, bad ``workers``, or an unreachable ``scheduler``
        (naming the address).
    """
    task_list = list(tasks)
    keys = [key(t) for t in task_list]
    if len(set(keys)) != len(keys):
        seen: set[str] = set()
        dup = next(k for k in keys if k in seen or seen.add(k))  # type: ignore[func-returns-value]
        raise ConfigurationError(f"sweep: two tasks have the key {dup}")
    if workers is not None and (isinstance(workers, bool) or int(workers) < 1):
        raise ConfigurationError(f"sweep: workers must be >= 1, got {workers!r}")
    if isinstance(batch, bool) or int(batch) < 1:
        raise ConfigurationError(f"sweep: batch must be >= 1, got {batch!r}")
    with ExitStack() as stack:
        records: dict[str, Record] = {}
        file: RecordFile | None = None
        if out is not None:
            file = stack.enter_context(RecordFile(out, resume=resume))
            foreign = set(file.records) - set(keys)
            if foreign:
                raise ConfigurationError(
                    f"sweep: {out} holds {len(foreign)} records of tasks not in this sweep (e.g. "
                    f"{sorted(foreign)[0]}): it is the output of another sweep"
                )
            records.update(file.records)
        pending = [(k, t) for k, t in zip(keys, task_list, strict=True) if k not in records]
        bar = _Progress(
            len(task_list),
            Counter(outcome(r) for r in records.values()),
            progress,
            description,
        )
        stack.callback(bar.close)

        def finish(record: Record) -> None:
            record = normalized(record)
            if file is not None:
                file.append(record)
            records[record["key"]] = record
            bar.update(outcome(record))
            if on_record is not None:
                on_record(record)

        if pending:
            if client is None and scheduler is None and (workers or available_workers()) == 1:
                for k, t in pending:
                    finish(_execute(run, t, k))
            else:
                if client is None and scheduler is not None:
                    client = stack.enter_context(connect(scheduler, timeout, description))
                elif client is None:
                    n_workers = int(workers or available_workers())
                    purpose = f"{description} on {n_workers} workers (1 runs in this process)"
                    client = stack.enter_context(
                        local_cluster(n_workers, retries=int(retries), quiet=quiet, purpose=purpose)
                    )
                _run_distributed(client, run, pending, finish, retries, window, int(batch))
    return [records[k] for k in keys]


def _import(module: str) -> None:
    """Import ``module`` (on a worker)."""
    import importlib

    importlib.import_module(module)


def _run_distributed(
    client: Any,
    run: Callable[[Any], Record],
    pending: list[tuple[str, Any]],
    finish: Callable[[Record], None],
    retries: int,
    window: int | None,
    batch: int = 1,
) -> None:
    """Submit ``pending`` through ``client`` a window at a time; ``finish`` each as it completes."""
    from distributed import as_completed

    size = window or max(32, 8 * worker_count(client))
    # Import run's module on every worker now, not inside the first task of each (an
    # optimisation: the tasks import it anyway).
    with contextlib.suppress(Exception):
        client.run(_import, run.__module__)
    batches: Iterator[list[tuple[str, Any]]] = (
        pending[i : i + batch] for i in range(0, len(pending), batch)
    )
    stamp = f"{time.time_ns():x}"
    owner: dict[str, list[tuple[str, Any]]] = {}
    counter = itertools.count()

    def submit(items: list[tuple[str, Any]]) -> Any:
        dask_key = f"flatctl-sweep-{stamp}-{next(counter)}"
        owner[dask_key] = items
        return client.submit(_execute_batch, run, items, key=dask_key, retries=retries, pure=False)

    first = [submit(items) for _, items in zip(range(size), batches, strict=False)]
    futures = as_completed(first, loop=client.loop)
    for future in futures:
        try:
            records = future.result()
        except Exception as exc:  # the batch could not finish (its workers kept dying)
            lost = error_record(exc)
            records = [{"key": k, **lost, "executor": True} for k, _ in owner[future.key]]
        future.release()
        del owner[future.key]
        for record in records:
            finish(record)
        items = next(batches, None)
        if items is not None:
            futures.add(submit(items))


def noop(task: Any) -> Record:
    """A task that does nothing: what :func:`measure_overhead` times (the executor alone)."""
    return {"status": "ok"}


def measure_overhead(
    n: int = 2000, *, client: Any = None, out: str | Path | None = None
) -> dict[str, float]:
    """The executor's own cost per task: ``n`` no-op tasks, timed end to end.

    Parameters
    ----------
    n : int
        Number of no-op tasks.
    client : distributed.Client, optional
        Time the tasks on this cluster; default in this process (``workers=1``).
    out : str or Path, optional
        Also write the records (one ``fsync`` each), to include the file's cost.

    Returns
    -------
    dict
        ``tasks``, ``workers`` (threads of the cluster, 1 in process), ``wall_s`` and
        ``ms_per_task`` (wall time times workers over tasks: the worker time a task costs beyond
        its own run, scheduling, pickling, transfer and writing included).
    """
    workers = 1 if client is None else worker_count(client)
    start = time.perf_counter()
    sweep(
        [{"noop": i} for i in range(int(n))],
        noop,
        out=out,
        workers=1 if client is None else None,
        client=client,
        progress=False,
        key=lambda task: str(task["noop"]),
    )
    wall = time.perf_counter() - start
    return {
        "tasks": int(n),
        "workers": workers,
        "wall_s": wall,
        "ms_per_task": 1e3 * wall * workers / max(int(n), 1),
    }
