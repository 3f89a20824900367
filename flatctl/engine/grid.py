"""A loop function evaluated over a run's output grid in one C call: a loop over the samples,
appended to the generated C of the loop library, that calls the generated function directly.

CasADi's ``map`` over an external function pays its call overhead at every sample (and, for a
function bound to its lifted numbers, a virtual-machine evaluation and a copy of the numbers);
the signal stacks a :class:`~flatctl.engine.result.Result` is assembled from are evaluated at
every 1 kHz output sample, so that overhead was most of their cost. The driver evaluates the
same generated function on the same values, so its results are the map's to the last bit.
"""

from __future__ import annotations

import ctypes
from typing import Any

import casadi as ca
import numpy as np

from .compiled import Library

__all__ = ["Grid", "grid_source", "grid_symbol"]

_DOUBLES = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")


def grid_symbol(name: str) -> str:
    """The C symbol of the grid driver of the generated function ``name``."""
    return f"flatctl_grid_{name}"


def grid_source(f: ca.Function, lifted: bool) -> str:
    """C of the grid driver of ``f`` (``(X, t) -> stack``, or ``(X, t, c) -> stack`` when
    ``lifted``), to append to the generated source that defines ``f``.

    The driver ``int flatctl_grid_<name>(X, t, c, out, n)`` evaluates ``f`` at ``n`` samples:
    ``X`` is ``n x nX`` and ``out`` ``n x n_out`` (C order, one sample a row), ``t`` the ``n``
    times, ``c`` the lifted numbers (ignored unless ``lifted``). It returns 0, the generated
    function's nonzero flag, or -1 when the work arrays cannot be allocated.
    """
    name = f.name()
    n_x, n_out = f.nnz_in(0), f.nnz_out(0)
    if not f.sparsity_out(0).is_dense():
        raise ValueError(f"grid_source: the output of {name} must be dense")
    bind_c = "arg[2] = c;" if lifted else "(void)c;"
    return f"""
/* flatctl: {name} over a grid of samples in one call (flatctl/engine/grid.py) */
CASADI_SYMBOL_EXPORT int {grid_symbol(name)}(const casadi_real* X, const casadi_real* t,
    const casadi_real* c, casadi_real* out, long long n) {{
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
  long long k;
  int flag = 0;
  {name}_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = (const casadi_real**)malloc(sizeof(*arg) * (sz_arg + 1));
  res = (casadi_real**)malloc(sizeof(*res) * (sz_res + 1));
  iw = (casadi_int*)malloc(sizeof(*iw) * (sz_iw + 1));
  w = (casadi_real*)malloc(sizeof(*w) * (sz_w + 1));
  if (!arg || !res || !iw || !w) flag = -1;
  for (k = 0; k < n && !flag; ++k) {{
    arg[0] = X + k * {n_x};
    arg[1] = t + k;
    {bind_c}
    res[0] = out + k * {n_out};
    flag = {name}(arg, res, iw, w, 0);
  }}
  free(arg);
  free(res);
  free(iw);
  free(w);
  return flag;
}}
"""


GRID_HEADER = "#include <stdlib.h>\n"


class Grid:
    """A signal stack of the loop library over a run's output grid, in one C call.

    Parameters
    ----------
    library : Library
        The loop library, compiled with :func:`grid_source` of the function.
    name : str
        The generated function's name.
    n_x, n_out : int
        Sizes of its state input and of its (dense) output.
    constants : numpy.ndarray, optional
        The lifted numbers of this loop (a shared library), else None.
    """

    def __init__(
        self,
        library: Library,
        name: str,
        n_x: int,
        n_out: int,
        constants: np.ndarray | None = None,
    ) -> None:
        f = library.symbol(grid_symbol(name))
        f.argtypes = [_DOUBLES, _DOUBLES, _DOUBLES, _DOUBLES, ctypes.c_longlong]
        f.restype = ctypes.c_int
        self._f, self.name, self.n_x, self.n_out = f, name, int(n_x), int(n_out)
        numbers = np.zeros(1) if constants is None else np.asarray(constants, dtype=float)
        self._c = np.ascontiguousarray(numbers)

    def __call__(self, states: Any, times: Any) -> np.ndarray:
        """The stack at every sample, shape ``(n, n_out)``, from ``states`` of shape
        ``(n, n_x)`` and ``times`` of shape ``(n,)``."""
        X = np.ascontiguousarray(states, dtype=float)
        t = np.ascontiguousarray(times, dtype=float).reshape(-1)
        if X.shape != (t.size, self.n_x):
            raise ValueError(
                f"Grid {self.name}: states of shape {X.shape} for {t.size} times of "
                f"{self.n_x} states"
            )
        out = np.empty((t.size, self.n_out))
        flag = self._f(X, t, self._c, out, t.size)
        if flag:
            raise RuntimeError(f"Grid {self.name}: the generated function returned {flag}")
        return out
