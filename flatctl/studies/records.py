"""The JSON-lines record file of a sweep: one task's record a line, appended whole, read back.

A record is a JSON-ready dict with the task's ``"key"`` first (:func:`default_key`); a run that
raised is a record too (:func:`error_record`). :class:`RecordFile` appends each record with one
``write`` of the full line, then ``fsync``, so an interrupted sweep keeps every record it finished
and a crash can leave at worst a partial *last* line, which resuming drops; :func:`iter_records`
reads the complete ones. The executor that fills the file is :mod:`flatctl.studies.sweep`.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ..errors import ConfigurationError, FlatctlError
from ..jsonfile import json_default

__all__ = [
    "Record",
    "RecordFile",
    "default_key",
    "error_record",
    "iter_records",
    "message_of",
    "normalized",
]

Record = dict[str, Any]


def default_key(task: Any) -> str:
    """A task's identity in the output file: its canonical JSON, hashed when long.

    Two tasks with the same key are the same run. A key longer than 200 characters (a scenario's
    whole text) is replaced by ``"sha256:"`` and the first 24 hex digits of its digest.
    """
    try:
        text = json.dumps(task, sort_keys=True, separators=(",", ":"), default=str)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(
            f"sweep: task {task!r} is not JSON-like; pass key= to name tasks"
        ) from exc
    if len(text) <= 200:
        return text
    return "sha256:" + hashlib.sha256(text.encode()).hexdigest()[:24]


_ADDRESS = re.compile(r"\s*\(0x[0-9a-fA-F]+\)|\bat 0x[0-9a-fA-F]+")


def message_of(exc: BaseException, limit: int = 300) -> str:
    """The first line of an exception's message, without memory addresses, at most ``limit``.

    Addresses (``Function f (0x55d0...)``, ``<... at 0x7f...>``) differ between processes; a
    record must not, so they are removed.
    """
    text = _ADDRESS.sub("", str(exc)).strip()
    return text.splitlines()[0][:limit] if text else ""


def error_record(exc: BaseException) -> Record:
    """The record of a run that raised: ``status``, ``error`` (class), ``flatctl``, ``message``."""
    return {
        "status": "error",
        "error": type(exc).__name__,
        "flatctl": isinstance(exc, FlatctlError),
        "message": message_of(exc),
    }


def normalized(record: Record) -> Record:
    """``record`` as it reads back from a JSON line (tuples as lists, numpy scalars as numbers).

    Non-finite floats are kept (as ``Infinity``/``NaN``, which Python's json reads back), so a
    record from the file and one just computed compare equal.
    """
    return json.loads(json.dumps(record, default=json_default))


class RecordFile:
    """A JSON-lines file of records, appended one whole line at a time (write, flush, fsync).

    Parameters
    ----------
    path : str or Path
        The file; created (with its folder) if missing.
    resume : bool
        Keep the records already there; otherwise the file must be missing or empty.

    Raises
    ------
    ConfigurationError
        A non-empty file without ``resume``, or a complete line that is not a JSON record with a
        ``"key"`` (naming the file and line).
    """

    def __init__(self, path: str | Path, *, resume: bool) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.records: dict[str, Record] = {}
        self.dropped_partial = False
        if self.path.exists() and self.path.stat().st_size:
            if not resume:
                raise ConfigurationError(
                    f"sweep: {self.path} already holds records; resume the sweep (--resume / "
                    "resume=True) or remove the file"
                )
            self._load()
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)

    def _load(self) -> None:
        data = self.path.read_bytes()
        complete = data.rfind(b"\n") + 1  # everything after the last newline is a partial line
        if complete < len(data):
            self.dropped_partial = True
            with open(self.path, "r+b") as handle:
                handle.truncate(complete)
                handle.flush()
                os.fsync(handle.fileno())
        for number, line in enumerate(data[:complete].splitlines(), start=1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError as exc:
                raise ConfigurationError(
                    f"sweep: {self.path}:{number} is not a JSON record ({exc.msg}); the file is "
                    "not a sweep's output"
                ) from None
            if not isinstance(record, dict) or "key" not in record:
                raise ConfigurationError(f"sweep: {self.path}:{number} has no task key")
            if record["key"] in self.records:
                raise ConfigurationError(
                    f"sweep: {self.path}:{number} repeats the record of task {record['key']}"
                )
            self.records[record["key"]] = record

    def append(self, record: Record) -> None:
        """Write ``record`` as one line: a single ``os.write`` of the whole line, then fsync."""
        line = json.dumps(record, default=json_default) + "\n"
        data = line.encode()
        written = os.write(self._fd, data)
        while written < len(data):  # a short write on a regular file is rare; finish it
            written += os.write(self._fd, data[written:])
        os.fsync(self._fd)
        self.records[record["key"]] = record

    def close(self) -> None:
        """Close the file descriptor."""
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> RecordFile:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def iter_records(path: str | Path) -> Iterator[Record]:
    """The complete records of a sweep's JSON-lines file (a partial last line is skipped)."""
    data = Path(path).read_bytes()
    for line in data[: data.rfind(b"\n") + 1].splitlines():
        if line.strip():
            yield json.loads(line)
