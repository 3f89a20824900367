"""Where a sweep's runs execute: the one local Dask cluster, a scheduler address, the core count.

Every local cluster of flatctl (the sweep executor's, the sweep bench's, the tuner's) is started
by :func:`local_cluster`: worker processes of one thread each, the dashboard on a free port, Dask's
logs silenced. Dask distributed is an optional dependency (``flatctl[sweep]``), imported here only
when a cluster is asked for, so a missing one is a :class:`~flatctl.errors.MissingExtraError`.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import sys
from collections.abc import Iterator
from typing import Any
from urllib.parse import urlsplit

from ..errors import ConfigurationError
from ..extras import import_extra

__all__ = ["available_workers", "connect", "local_cluster", "parse_workers", "worker_count"]


def available_workers() -> int:
    """The number of cores this process may run on (the default number of local workers)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


@contextlib.contextmanager
def local_cluster(
    workers: int, *, retries: int | None = None, quiet: bool = True, purpose: str = "a sweep"
) -> Iterator[Any]:
    """A local Dask cluster of ``workers`` processes and a client on it, closed on exit.

    Parameters
    ----------
    workers : int
        Worker processes (one thread each).
    retries : int, optional
        The scheduler's ``allowed-failures`` (how often a task may lose its worker); default
        Dask's own.
    quiet : bool
        Do not print the dashboard address on standard error.
    purpose : str
        What the cluster is for, named by the error when Dask is missing.

    Yields
    ------
    distributed.Client
        A client of the cluster (not the default client).

    Raises
    ------
    MissingExtraError
        Dask distributed is not installed (``pip install 'flatctl[sweep]'``).
    """
    dask = import_extra("dask", "sweep", purpose)
    distributed = import_extra("distributed", "sweep", purpose)
    config = {} if retries is None else {"distributed.scheduler.allowed-failures": max(retries, 0)}
    with dask.config.set(config):
        cluster = distributed.LocalCluster(
            n_workers=int(workers),
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=logging.ERROR,
        )
    with cluster, distributed.Client(cluster, set_as_default=False) as client:
        if not quiet:
            print(
                f"dask: local cluster of {workers} worker processes, dashboard "
                f"{client.dashboard_link}",
                file=sys.stderr,
                flush=True,
            )
        yield client


def _check_reachable(address: str, timeout: float) -> None:
    """Fail at once, naming the address, if nothing listens at a TCP scheduler address."""
    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    if parts.scheme not in ("tcp", "tls", "ws", "wss", "inproc", "ucx"):
        raise ConfigurationError(
            f"sweep: {address!r} is not a Dask scheduler address (expected tcp://host:port)"
        )
    if parts.scheme == "inproc":
        return
    try:
        host, port = parts.hostname, parts.port
    except ValueError:
        host, port = None, None
    if not host or port is None:
        raise ConfigurationError(
            f"sweep: {address!r} is not a Dask scheduler address (expected tcp://host:port)"
        )
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as exc:
        raise ConfigurationError(
            f"sweep: no Dask scheduler reachable at {address} within {timeout:g} s "
            f"({exc.strerror or exc}); start one (dask scheduler) or check the address"
        ) from None


def connect(address: str, timeout: float, purpose: str = "a sweep") -> Any:
    """A client of the running Dask scheduler at ``address``, reached within ``timeout`` (s)."""
    distributed = import_extra("distributed", "sweep", purpose)

    _check_reachable(address, timeout)
    try:
        return distributed.Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise ConfigurationError(
            f"sweep: could not connect to the Dask scheduler at {address} within {timeout:g} s: "
            f"{exc}"
        ) from None


def worker_count(client: Any) -> int:
    """Threads of the cluster behind ``client`` (1 when it cannot say)."""
    try:
        info = client.scheduler_info()
        return max(sum(w.get("nthreads", 1) for w in info["workers"].values()), 1)
    except Exception:  # a count for the window size only
        return 1


def parse_workers(value: str | int | None) -> int | None:
    """``--workers`` as given on a command line: a positive integer, or ``None`` (per core)."""
    if value is None:
        return None
    try:
        n = int(value)
    except (TypeError, ValueError):
        raise ConfigurationError(f"--workers must be a positive integer, got {value!r}") from None
    if n < 1:
        raise ConfigurationError(f"--workers must be a positive integer, got {value!r}")
    return n
