"""A compiled Dormand-Prince 5(4) driver: the whole run as one C call (``method="dopri5"``).

The closed loop's steps are set by accuracy, not by stability (``|lambda| h ~ 0.2`` on the WMR
paper scenario), which suits an embedded explicit pair: no Jacobian, no Newton iterations, no
multistep history to rebuild. The driver (``c/dopri5.c``, beside this module) is appended to the
generated C of the loop's functions (:mod:`flatctl.engine.loop_functions`), so it is compiled
once with them, cached on disk under the hash of the whole source, and calls the guarded vector
field ``cl_ode`` directly, without CasADi's call overhead per evaluation. It takes Dormand and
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
from functools import cache
from importlib import resources
from typing import Any

import numpy as np

from .integrator import IntegratorOptions

__all__ = ["DRIVER", "Dopri5", "driver_source"]

DRIVER = "flatctl_dopri5"  # the driver's C symbol
_STATUS = {
    1: "step size underflow (the field is not finite, or too stiff, ahead of this time)",
    2: "too many steps between two output samples (max_num_steps)",
    3: "the vector field is not finite at the start",
    4: "out of memory",
}
_DOUBLES = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")


@cache
def driver_source() -> str:
    """The driver's C source (calls ``cl_ode`` of the same file)."""
    return resources.files("flatctl.engine").joinpath("c/dopri5.c").read_text()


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
    """

    def __init__(
        self,
        library: Any,
        n_states: int,
        n_steps: int,
        dt: float,
        options: IntegratorOptions,
        guard_dense: bool = True,
    ) -> None:
        f = library.symbol(DRIVER)
        f.argtypes = [
            _DOUBLES,
            ctypes.c_double,
            ctypes.c_double,
            ctypes.c_int,
            ctypes.c_int,
            ctypes.c_double,
            ctypes.c_double,
            ctypes.c_longlong,
            ctypes.c_int,
            _DOUBLES,
            _DOUBLES,
        ]
        f.restype = ctypes.c_int
        self._f, self.n_states, self.n_steps, self.dt = f, int(n_states), int(n_steps), float(dt)
        self.options, self.guard_dense = options, bool(guard_dense)
        self._info = np.zeros(8)

    def __call__(
        self, X0: np.ndarray, p: np.ndarray, out: list[np.ndarray] | None = None
    ) -> list[np.ndarray]:
        """The states, shape (n_steps, n_states) in C order, written into ``out[0]`` if given;
        ``p = (t0, 1)`` as for CVODES. RuntimeError on a failure, naming the time reached."""
        x0 = np.ascontiguousarray(X0, dtype=float).reshape(-1)
        result = np.empty((self.n_steps, self.n_states)) if out is None else out[0]
        t0 = float(np.asarray(p).reshape(-1)[0])
        status = self._f(
            x0,
            t0,
            self.dt,
            self.n_steps,
            self.n_states,
            float(self.options.rtol),
            float(self.options.atol),
            int(self.options.max_num_steps),
            int(self.guard_dense),
            result.reshape(-1),
            self._info,
        )
        if status:
            t, h = self._info[0], self._info[1]
            raise RuntimeError(
                f"dopri5: at t = {t:.9g} s, {_STATUS.get(status, f'status {status}')} "
                f"(last step {h:.3g} s)"
            )
        return [result]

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
