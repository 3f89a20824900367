"""JIT compilation of CasADi Functions with the system's C compiler, kept out of the work tree."""

from __future__ import annotations

import atexit
import contextlib
import shutil
import tempfile
from collections.abc import Iterator

__all__ = ["JIT_OPTIONS", "compiling"]

JIT_OPTIONS = {
    "jit": True,
    "compiler": "shell",
    "jit_cleanup": False,  # the whole private folder is removed at exit instead
    "jit_options": {"flags": ["-O1"], "verbose": False, "cleanup": False},
}
_FOLDER: list[str] = []


@contextlib.contextmanager
def compiling(enabled: bool = True) -> Iterator[None]:
    """Build JIT-compiled Functions (and solvers) inside a private temporary folder.

    CasADi's shell compiler writes its C sources and objects into the working folder and does not
    always remove them; they go to a folder of this process's, removed at exit, instead.
    """
    if not enabled:
        yield
        return
    if not _FOLDER:
        _FOLDER.append(tempfile.mkdtemp(prefix="flatctl-jit-"))
        atexit.register(shutil.rmtree, _FOLDER[0], True)
    with contextlib.chdir(_FOLDER[0]):
        yield
