"""Campaign, the sweep bench: one campaign timed on one worker and on a local Dask cluster."""

from __future__ import annotations

import time as _time
from pathlib import Path
from typing import Any

import numpy as np

from .run import run_campaign

__all__ = ["measure_sweep"]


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
    import os
    import tempfile

    from ..cluster import available_workers, local_cluster
    from ..records import iter_records
    from ..sweep import measure_overhead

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
        with local_cluster(
            workers, purpose="the sweep bench (flatctl campaign --measure)"
        ) as client:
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
