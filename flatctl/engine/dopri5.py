"""A compiled Dormand-Prince 5(4) driver: the whole run as one C call (``method="dopri5"``).

The closed loop's steps are set by accuracy, not by stability (``|lambda| h ~ 0.2`` on the WMR
paper scenario), which suits an embedded explicit pair: no Jacobian, no Newton iterations, no
multistep history to rebuild. The driver (``c/dopri5.c``, beside this module) is appended to the
generated C of the loop's functions (:mod:`flatctl.engine.loop_functions`), so it is compiled
once with them, cached on disk under the hash of the whole source, and calls the guarded vector
field ``cl_ode`` directly, without CasADi's call overhead per evaluation. In the shared library
(loops that differ only in numbers, :mod:`flatctl.engine.lifted`) it calls the lifted functions
with the loop's numbers, so a moved wall compiles nothing for dopri5 either. It takes Dormand and
Prince's pair with FSAL, the standard step-size controller (Hairer, Norsett and Wanner, Solving
ODEs I, section II.4) and the fourth-order dense output at every output sample. A stage that is
not finite (the guarded field is NaN outside a strict set, or the state blew up) rejects the step
and shortens it 5x, as CVODES retries; so does an output sample between the step's ends (the
interpolant, which the stages do not see) at which the largest strict guard (``cl_margin``,
:func:`flatctl.engine.loop_functions.margin_function`) is not strictly negative: no sample the
driver returns leaves a strict set. A step below ``16 eps |t|`` is a failure that names the
time, raised by the run as :class:`~flatctl.errors.IntegrationError` (after which the run names
the crossed constraint, as for CVODES).
"""

from __future__ import annotations

import ctypes
from collections.abc import Mapping
from functools import cache
from importlib import resources
from typing import Any

import numpy as np

from .integrator import IntegratorOptions

__all__ = ["DRIVER", "UPDATE", "Dopri5", "driver_source"]

DRIVER = "flatctl_dopri5"  # the driver's C symbol
UPDATE = "flatctl_dopri5_update"  # the sampled-data controller's update in one call
_STATUS = {
    1: "step size underflow (the field is not finite, or too stiff, ahead of this time)",
    2: "too many steps between two output samples (max_num_steps)",
    3: "the vector field is not finite at the start",
    4: "out of memory",
}
_P, _D, _I, _L = ctypes.c_void_p, ctypes.c_double, ctypes.c_int, ctypes.c_longlong
_LIFTED = """#define FC_DP_ODE cl_ode_lifted
#define FC_DP_ODE_WORK cl_ode_lifted_work
#define FC_DP_MARGIN cl_margin_lifted
#define FC_DP_MARGIN_WORK cl_margin_lifted_work
#define FC_DP_OUTPUTS cl_outputs_lifted
#define FC_DP_OUTPUTS_WORK cl_outputs_lifted_work
"""


@cache
def driver_source(lifted: bool = False) -> str:
    """The driver's C source, which calls ``cl_ode``, ``cl_margin`` and ``cl_outputs`` of the
    same file (``lifted``: their lifted versions, ``<name>_lifted``, in the shared library)."""
    source = resources.files("flatctl.engine").joinpath("c/dopri5.c").read_text()
    return (_LIFTED if lifted else "") + source


def _address(a: np.ndarray) -> int:
    return int(a.__array_interface__["data"][0])


def _state(x: Any) -> np.ndarray:
    """``x`` as a C-contiguous float vector (itself when it already is one)."""
    if isinstance(x, np.ndarray) and x.dtype == np.float64 and x.flags.c_contiguous:
        return x
    return np.ascontiguousarray(x, dtype=float)


class Dopri5:
    """The states at ``t0 + dt, ..., t0 + n dt`` from ``(X0, t0)`` in one driver call, with the
    interface of :class:`~flatctl.model.jit.Buffered` that the run's drivers use.

    Parameters
    ----------
    library : Library
        The loop's compiled library (:class:`~flatctl.engine.compiled.Library`) holding the
        driver.
    n_states : int
        Size of the closed-loop state.
    n_steps : int
        Output samples after the start.
    dt : float
        Output spacing (s).
    options : IntegratorOptions
        ``rtol``, ``atol`` (the error test on ``atol + rtol max(|y|, |y_new|)``, RMS over the
        states) and ``max_num_steps`` (steps between two output samples).
    guard_dense : bool
        Check every output sample strictly inside a step against the strict guards (default
        True). False returns the unguarded interpolant, which can leave a strict set between
        the step's guarded stages: only for a test that shows the guard is needed.
    constants : mapping, optional
        The loop's numbers for the shared library's lifted functions, ``"ode"``, ``"margin"``
        and ``"outputs"`` (:attr:`flatctl.engine.loop_functions.LoopFunctions.constants`);
        None for the loop's own library.
    """

    def __init__(
        self,
        library: Any,
        n_states: int,
        n_steps: int,
        dt: float,
        options: IntegratorOptions,
        guard_dense: bool = True,
        constants: Mapping[str, np.ndarray] | None = None,
    ) -> None:
        f = library.symbol(DRIVER)
        f.argtypes = [_P, _D, _D, _I, _I, _D, _D, _L, _I, _P, _I, _P, _P, _P]
        f.restype = ctypes.c_int
        self._f, self.n_states, self.n_steps, self.dt = f, int(n_states), int(n_steps), float(dt)
        self._library = library
        self.options, self.guard_dense = options, bool(guard_dense)
        self._info = np.zeros(8)
        constants = constants or {}
        # kept alive here: the C side reads them through their addresses
        self._c = {
            k: np.ascontiguousarray(constants.get(k, ()), dtype=float)
            for k in ("ode", "margin", "outputs")
        }
        self._ode_c = _address(self._c["ode"]) if self._c["ode"].size else None
        self._margin_c = _address(self._c["margin"]) if self._c["margin"].size else None
        self._outputs_c = _address(self._c["outputs"]) if self._c["outputs"].size else None
        self._info_p = _address(self._info)
        self._tol = (float(options.rtol), float(options.atol), int(options.max_num_steps))
        self._update: Any = None  # the update's symbol and workspace, bound on first use
        self._ws = np.zeros(0)
        self._views: dict[str, np.ndarray] = {}
        self._args: list[Any] = []
        self._x_address = 0

    def __call__(
        self, X0: np.ndarray, p: np.ndarray, out: list[np.ndarray] | None = None
    ) -> list[np.ndarray]:
        """The states, shape (n_steps, n_states) in C order, written into ``out[0]`` if given;
        ``p = (t0, 1)`` as for CVODES. RuntimeError on a failure, naming the time reached."""
        x0 = _state(X0)
        if x0.size != self.n_states:
            raise ValueError(f"dopri5: the state has {x0.size} entries, not {self.n_states}")
        result = np.empty((self.n_steps, self.n_states)) if out is None else out[0]
        if not (result.flags.c_contiguous and result.size == self.n_steps * self.n_states):
            raise ValueError("dopri5: out must be C-contiguous of shape (n_steps, n_states)")
        rtol, atol, budget = self._tol
        status = self._f(
            _address(x0),
            float(p[0]),
            self.dt,
            self.n_steps,
            self.n_states,
            rtol,
            atol,
            budget,
            int(self.guard_dense),
            self._ode_c,
            self._c["ode"].size,
            self._margin_c,
            _address(result),
            self._info_p,
        )
        if status:
            self._raise(status)
        return [result]

    def update(
        self, X0: np.ndarray, t0: float, dt: float, x: np.ndarray | None, sizes: tuple[int, ...]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
        """One sampled-data update in one C call: the state from ``(X0, t0)`` over ``dt`` (s),
        its plant part replaced by the measurement ``x`` (if given), and the loop's outputs
        there (``cl_outputs`` and the strict margin, at ``t0 + dt``).

        Parameters
        ----------
        X0 : numpy.ndarray, shape (n_states,)
        t0, dt : float
            Start (s) and length (s, > 0) of the interval.
        x : numpy.ndarray or None, shape (n_plant,)
            The measured plant state; None: the prediction alone.
        sizes : tuple of int
            ``(n_plant, n_u, n_guards, n_regular)``, the same at every call.

        Returns
        -------
        tuple
            ``(X, u, guards, regular, ok)``: views into a workspace that the next call
            overwrites (copy what is kept); ``ok`` is True when ``X`` is finite, every
            regularity value > 0 and every strict guard < 0.

        Raises
        ------
        RuntimeError
            The integration failed (the message names the time reached).
        """
        if self._update is None:
            self._bind_update(sizes)
        n = self.n_states
        views, ws = self._views, self._ws
        ws[:n] = X0
        if x is not None:
            views["x"][:] = x
        args = self._args
        args[1], args[2] = t0, dt
        args[11] = None if x is None else self._x_address
        status = self._update(*args)
        if status:
            self._raise(status)
        return views["X"], views["u"], views["guards"], views["regular"], ws[-1] > 0

    def _bind_update(self, sizes: tuple[int, ...]) -> None:
        """The update's C symbol and its workspace ``(X0, x, X, u, guards, regular, ok)``, one
        array whose parts' addresses are passed at every call."""
        g = self._library.symbol(UPDATE)
        g.argtypes = [_P, _D, _D, _I, _D, _D, _L, _P, _I, _P, _P, _P, _I, _P, _P, _P, _P, _I]
        g.argtypes += [_P, _P]
        g.restype = ctypes.c_int
        n_plant, n_u, n_g, n_r = (int(k) for k in sizes)
        n = self.n_states
        parts = {"X0": n, "x": n_plant, "X": n, "u": n_u, "guards": n_g, "regular": n_r, "ok": 1}
        self._ws = np.zeros(sum(parts.values()))
        base, offset, self._views = _address(self._ws), 0, {}
        addresses = {}
        for name, size in parts.items():
            self._views[name] = self._ws[offset : offset + size]
            addresses[name] = base + 8 * offset
            offset += size
        self._x_address = addresses["x"]
        rtol, atol, budget = self._tol
        self._args = [
            addresses["X0"],
            0.0,
            0.0,
            n,
            rtol,
            atol,
            budget,
            self._ode_c,
            self._c["ode"].size,
            self._margin_c,
            self._outputs_c,
            None,
            n_plant,
            addresses["X"],
            addresses["u"],
            addresses["guards"],
            addresses["regular"],
            n_r,
            addresses["ok"],
            self._info_p,
        ]
        self._update = g

    def _raise(self, status: int) -> None:
        t, h = self._info[0], self._info[1]
        raise RuntimeError(
            f"dopri5: at t = {t:.9g} s, {_STATUS.get(status, f'status {status}')} "
            f"(last step {h:.3g} s)"
        )

    def stats(self) -> dict[str, int]:
        """The last call's ``nsteps`` (accepted), ``nfevals``, ``nrejected`` (every rejected
        step), ``nlinsetups`` (0: no Jacobian), ``nguards`` (guard evaluations at output
        samples between step ends) and ``ndense_rejected`` (steps rejected because one of
        those samples left a strict set)."""
        info = self._info
        return {
            "nsteps": int(info[2]),
            "nfevals": int(info[3]),
            "nrejected": int(info[4]),
            "nlinsetups": 0,
            "nguards": int(info[6]),
            "ndense_rejected": int(info[7]),
        }
