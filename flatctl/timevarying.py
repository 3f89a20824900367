"""Time-varying parameters: a number, an array, or a callable of the CasADi time symbol.

Every constraint and cost parameter that may vary in time goes through :func:`as_time_function`,
so a plug-in can treat all three kinds alike: ``param(t)`` returns a CasADi column.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

from .errors import ConfigurationError

__all__ = ["VALIDATION_SAMPLES", "TimeLike", "TimeVarying", "as_time_function", "validation_grid"]

#: Equally spaced times, both ends included, at which every time-varying parameter (crossed box
#: bounds, a radius, a barrier schedule, a rate limit) is checked over a run's interval.
VALIDATION_SAMPLES = 2001


def validation_grid(owner: str, t_final: float, t0: float, samples: int) -> np.ndarray:
    """The times of a ``validate`` call: ``samples`` equally spaced times in ``[t0, t_final]``.

    Parameters
    ----------
    owner : str
        Who validates (errors).
    t_final, t0 : float
        The interval (s), ``t0 <= t_final``.
    samples : int
        Number of times, ``>= 2``.

    Raises
    ------
    ConfigurationError
        A non-finite or reversed interval, or fewer than 2 samples.
    """
    if not (np.isfinite(t0) and np.isfinite(t_final) and t_final >= t0) or int(samples) < 2:
        raise ConfigurationError(
            f"{owner}.validate: need finite t0 <= t_final and samples >= 2, got t0 = {t0}, "
            f"t_final = {t_final}, samples = {samples}"
        )
    return np.linspace(float(t0), float(t_final), int(samples))


TimeLike = float | int | np.ndarray | list | tuple | Callable[[Any], Any]


def _to_column(value: Any, name: str) -> Any:
    """Convert a numeric or symbolic value to a CasADi column (DM, SX or MX)."""
    if isinstance(value, (ca.SX, ca.MX, ca.DM)):
        return ca.vec(value)
    if isinstance(value, (list, tuple)) and any(isinstance(v, (ca.SX, ca.MX)) for v in value):
        return ca.vertcat(*value)
    array = np.asarray(value, dtype=float).reshape(-1)
    return ca.DM(array)


class TimeVarying:
    """A parameter that is a constant or a function of time.

    Parameters
    ----------
    value : float, array_like or callable
        A constant (number or array, shape ``(n,)``) or a callable ``value(t)`` of the CasADi
        time symbol returning a number, an array or a CasADi expression, shape ``(n,)``.
    name : str
        Name used in error messages.

    Raises
    ------
    ConfigurationError
        If a constant is not finite, or a callable fails on a symbolic time.
    """

    def __init__(self, value: TimeLike, name: str = "parameter") -> None:
        self.name = name
        self.is_constant = not callable(value)
        self._value = value
        probe = self(ca.SX.sym("t"))
        self.size = int(probe.numel())
        if self.is_constant:
            array = np.asarray(value, dtype=float).reshape(-1)
            if not np.all(np.isfinite(array)):
                raise ConfigurationError(f"{name} must be finite, got {array.tolist()}")
            self._constant = array

    def __call__(self, t: Any) -> Any:
        """Evaluate at time ``t`` (a number or a CasADi symbol): a column, shape ``(n, 1)``."""
        if self.is_constant:
            return _to_column(self._value, self.name)
        try:
            return _to_column(self._value(t), self.name)
        except Exception as exc:  # the user's callable: report which parameter broke
            raise ConfigurationError(
                f"{self.name}: the callable failed on time {t!r}: {exc}"
            ) from exc

    def numeric(self, t: float) -> np.ndarray:
        """Evaluate at a numeric time.

        Parameters
        ----------
        t : float
            Time (s).

        Returns
        -------
        numpy.ndarray, shape (n,)

        Raises
        ------
        ConfigurationError
            The callable fails at ``t``.
        """
        if self.is_constant:
            return self._constant.copy()
        value = self(float(t))
        if isinstance(value, (ca.SX, ca.MX)):
            tsym = ca.SX.sym("t")
            value = ca.Function("p", [tsym], [self(tsym)])(float(t))
        return np.asarray(ca.DM(value), dtype=float).reshape(-1)

    def on_grid(self, times: np.ndarray) -> np.ndarray:
        """Values at many numeric times by one mapped CasADi call, shape ``(n, len(times))``.

        Parameters
        ----------
        times : numpy.ndarray, shape (N,)
            Times (s).
        """
        times = np.asarray(times, dtype=float).reshape(-1)
        if self.is_constant:
            return np.repeat(self._constant.reshape(-1, 1), times.size, axis=1)
        tsym = ca.SX.sym("t")
        f = ca.Function("p", [tsym], [ca.SX(self(tsym))]).map(times.size)
        return np.asarray(f(times.reshape(1, -1)), dtype=float).reshape(self.size, times.size)

    def __repr__(self) -> str:
        kind = "constant" if self.is_constant else "callable"
        return f"TimeVarying({self.name}, {kind}, size={self.size})"


def as_time_function(value: TimeLike | TimeVarying, name: str = "parameter") -> TimeVarying:
    """Wrap a number, an array or a callable of time as a :class:`TimeVarying` (idempotent).

    Parameters
    ----------
    value : float, array_like, callable or TimeVarying
        A constant (shape ``(n,)``) or a callable ``value(t)`` of the CasADi time symbol (time in
        s); a :class:`TimeVarying` is returned unchanged.
    name : str
        Name used in error messages.

    Returns
    -------
    TimeVarying

    Raises
    ------
    ConfigurationError
        If a constant is not finite, or a callable fails on a symbolic time.
    """
    if isinstance(value, TimeVarying):
        return value
    return TimeVarying(value, name)
