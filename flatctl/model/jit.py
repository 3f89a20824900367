"""Fast numeric evaluation of CasADi Functions: JIT compilation kept out of the work tree, and
zero-copy evaluation through buffers."""

from __future__ import annotations

import atexit
import contextlib
import shutil
import tempfile
from collections.abc import Iterator

import casadi as ca
import numpy as np

__all__ = ["JIT_OPTIONS", "Buffered", "NumericFunction", "compiling"]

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


class Buffered:
    """Evaluate a casadi.Function through its zero-copy buffer: numpy in, numpy out.

    Inputs are given as arrays whose C order is CasADi's column-major order of the argument
    (e.g. an ``(N, n)`` C array for an ``(n, N)`` argument); outputs come back likewise.
    Converting a large DM result to numpy element by element costs more than evaluating it.
    """

    def __init__(self, f: ca.Function, inputs: tuple[int, ...], outputs: tuple[int, ...]) -> None:
        if not all(f.sparsity_out(i).is_dense() for i in outputs):
            # The buffer holds the nonzeros only: densify, or structural zeros stay garbage.
            args = [ca.MX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
            results = [ca.densify(r) for r in f.call(args)]
            f = ca.Function(f"{f.name()}_dense", args, results, f.name_in(), f.name_out())
        self.f, self.inputs, self.outputs = f, inputs, outputs
        self._buffer, self._eval = f.buffer()
        self._shapes = [(f.size2_out(i), f.size1_out(i)) for i in outputs]

    def __call__(self, *args: np.ndarray, out: list[np.ndarray] | None = None) -> list[np.ndarray]:
        """The outputs for ``args``; ``out``: C-contiguous arrays of the outputs' sizes to write
        them into (no allocation), returned as given."""
        keep = [np.ascontiguousarray(a, dtype=float).reshape(-1) for a in args]
        for i, a in zip(self.inputs, keep, strict=True):
            self._buffer.set_arg(i, memoryview(a))
        results = [np.empty(shape) for shape in self._shapes] if out is None else out
        for i, r in zip(self.outputs, results, strict=True):
            self._buffer.set_res(i, memoryview(r.reshape(-1)))
        self._eval()
        return results

    def stats(self) -> dict:
        """The Function's statistics of the last evaluation through this buffer (e.g. CVODES'
        ``nsteps``, ``nfevals``, ``nlinsetups``)."""
        return dict(self._buffer.stats())


class NumericFunction:
    """Call a casadi.Function on numbers from Python without DM conversions.

    For the small Functions evaluated a few times per run (initialisation), where building and
    converting DMs costs more than the evaluation itself.

    Parameters
    ----------
    f : casadi.Function
        Every input dense.
    """

    def __init__(self, f: ca.Function) -> None:
        self.f = f
        if not all(f.sparsity_in(i).is_dense() for i in range(f.n_in())):
            raise ValueError(f"NumericFunction: every input of {f.name()} must be dense")
        self._buffered = Buffered(f, tuple(range(f.n_in())), tuple(range(f.n_out())))

    def __call__(self, *args: float | np.ndarray) -> list[np.ndarray]:
        """Outputs of ``f(*args)`` as arrays of shape ``(size1, size2)`` of each output."""
        return [r.T for r in self._buffered(*args)]
