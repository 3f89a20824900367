"""JSON files the library writes (reports, metrics, caches): numpy values as numbers, and written
atomically, so that an interrupted write never leaves half a file behind."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["json_default", "write_json"]


def json_default(value: Any) -> Any:
    """``json``'s fallback for values it cannot write: arrays as lists, numpy scalars as numbers,
    anything else as its ``str``."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


def write_json(path: str | Path, payload: Any, *, indent: int = 2, allow_nan: bool = True) -> None:
    """Write ``payload`` as JSON to ``path``: a temporary file in the same folder, then a rename.

    Parameters
    ----------
    path : str or Path
        The file; its folder is created if missing.
    payload : object
        Anything ``json`` writes, with numpy values (:func:`json_default`).
    indent : int
        Indentation of the file.
    allow_nan : bool
        False: a non-finite float raises ``ValueError`` instead of writing ``NaN``/``Infinity``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as handle:
            json.dump(payload, handle, indent=indent, allow_nan=allow_nan, default=json_default)
            handle.write("\n")
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; a report is an ordinary file
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
