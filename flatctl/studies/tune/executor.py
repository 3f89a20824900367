"""Where the tasks of ``flatctl tune`` run: in this process, or on a local Dask cluster through
:func:`flatctl.studies.sweep.sweep`.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable
from typing import Any

from .runs import _digest


class _Executor:
    """``run(tasks, fn) -> records`` in this process (one worker) or on a local Dask cluster
    through :func:`flatctl.studies.sweep.sweep`; a context manager that closes the cluster."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._stack = contextlib.ExitStack()
        self._client: Any = None

    def __enter__(self) -> Callable[[list[dict[str, Any]], Callable], list[dict[str, Any]]]:
        if self.workers > 1:
            from ..cluster import local_cluster

            purpose = f"flatctl tune --workers {self.workers}"
            self._client = self._stack.enter_context(local_cluster(self.workers, purpose=purpose))
        return self.run

    def run(self, tasks: list[dict[str, Any]], fn: Callable) -> list[dict[str, Any]]:
        from ..sweep import sweep

        if not tasks:
            return []
        records = sweep(
            tasks,
            fn,
            workers=1 if self._client is None else None,
            client=self._client,
            key=_task_key,
            progress=False,
            quiet=True,
        )
        # A task that raised is an error record of the sweep's: give it its draw (and trial).
        return [
            {**{k: task[k] for k in ("index", "trial") if k in task}, **record}
            for task, record in zip(tasks, records, strict=True)
        ]

    def __exit__(self, *exc: Any) -> None:
        self._stack.close()


def _task_key(task: dict[str, Any]) -> str:
    """A task's identity for the sweep: its fields, the scenario text by its digest."""
    return json.dumps({**task, "text": _digest(task["text"])}, sort_keys=True)
