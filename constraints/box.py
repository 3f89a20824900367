"""Box constraint ``lower(t) <= s <= upper(t)``, elementwise (time-varying actuator limits)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import casadi as ca
import numpy as np

from flatctl.constraint import Constraint
from flatctl.errors import ConfigurationError
from flatctl.timevarying import VALIDATION_SAMPLES, TimeLike, TimeVarying, validation_grid

__all__ = ["Box"]


def _broadcast(param: TimeVarying, size: int) -> TimeVarying:
    """A size-1 parameter repeated to ``size`` entries (constant stays constant)."""
    if param.size == size:
        return param
    if param.is_constant:
        return TimeVarying(np.full(size, param.numeric(0.0)[0]), param.name)
    return TimeVarying(lambda t: ca.repmat(param(t), size, 1), param.name)


class Box(Constraint):
    """Elementwise bounds ``lower(t) < s < upper(t)`` as ``2 m`` inequalities.

    Parameters
    ----------
    lower, upper : float, array_like of shape (m,), or callable
        Bounds (units of the signal): constants or callables of the CasADi time symbol returning
        shape ``(m,)``. A scalar (or a callable returning one) is used for every component.
        Their common size fixes :attr:`dim`.

    Attributes
    ----------
    lower, upper : TimeVarying
        The bounds, each of size ``m``; the input layer uses them for the closed form (theory
        M10) and plots draw them.

    Raises
    ------
    ConfigurationError
        If the sizes differ (other than a scalar against a vector), a constant is not finite, or
        constant bounds are crossed (``lower[i] >= upper[i]``; the message names ``i``, the time
        and both values). Time-varying bounds are checked by :meth:`validate`.

    Notes
    -----
    ``f(s, t) = [lower(t) - s; s - upper(t)]``, affine in ``s`` (convex). In the log barrier (M2)
    the two rows give the slacks ``s- = s - lower`` and ``s+ = upper - s`` of theory M10.
    Strict interior needs ``lower(t) < upper(t)`` at every time of a run.

    Examples
    --------
    >>> limits = Box(lower=lambda t: [-1.5, -2.0], upper=lambda t: [1.5, 2.0])
    >>> limits.validate(5.0)
    >>> limits.labels()
    ('Box.lower[0]', 'Box.lower[1]', 'Box.upper[0]', 'Box.upper[1]')
    """

    def __init__(self, lower: TimeLike | TimeVarying, upper: TimeLike | TimeVarying) -> None:
        lo = self.parameter(lower, "Box.lower")
        hi = self.parameter(upper, "Box.upper")
        if lo.size == 0 or hi.size == 0:
            raise ConfigurationError("Box: lower and upper must not be empty")
        if lo.size != hi.size and 1 not in (lo.size, hi.size):
            raise ConfigurationError(
                f"Box: lower and upper must have the same size (or one be a scalar); got "
                f"{lo.size} and {hi.size}"
            )
        m = max(lo.size, hi.size)
        self.lower = _broadcast(lo, m)
        self.upper = _broadcast(hi, m)
        self.dim = m
        if self.lower.is_constant and self.upper.is_constant:
            self.check_bounds([0.0])

    @property
    def size(self) -> int:
        """``2 m`` inequalities: the lower bounds, then the upper bounds."""
        return 2 * int(self.dim or 0)

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        """``[lower(t) - s; s - upper(t)]``, shape ``(2 m, 1)``; see :meth:`Constraint.evaluate`."""
        s = signal
        return ca.vertcat(self.lower(t) - s, s - self.upper(t))

    def check_bounds(self, times: Iterable[float]) -> None:
        """Check ``lower(t) < upper(t)`` elementwise at the given times.

        Parameters
        ----------
        times : iterable of float
            Times (s).

        Raises
        ------
        ConfigurationError
            At the first time and component where ``lower >= upper``, naming both values.
        """
        grid = np.asarray(list(times), dtype=float).reshape(-1)
        if grid.size == 0:
            return
        if not np.all(np.isfinite(grid)):
            raise ConfigurationError(f"Box.check_bounds: times must be finite, got {grid}")
        lo, hi = self._numeric(grid)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            j = int(np.argmax(~(np.isfinite(lo).all(axis=0) & np.isfinite(hi).all(axis=0))))
            raise ConfigurationError(
                f"Box: bounds are not finite at t = {grid[j]:.6g} s: lower = "
                f"{lo[:, j].tolist()}, upper = {hi[:, j].tolist()}"
            )
        crossed = lo >= hi
        if np.any(crossed):
            j = int(np.argmax(crossed.any(axis=0)))
            i = int(np.argmax(crossed[:, j]))
            constant = self.lower.is_constant and self.upper.is_constant
            raise ConfigurationError(
                f"Box: crossed bounds in component {i} at t = {grid[j]:.6g} s: lower[{i}] = "
                f"{lo[i, j]:.6g} >= upper[{i}] = {hi[i, j]:.6g} (need lower < upper"
                + ("; the bounds are constant, so at every t)" if constant else ")")
            )

    def bounds(self) -> tuple[TimeVarying, TimeVarying]:
        """``(lower, upper)``: a box (see :meth:`Constraint.bounds`)."""
        return self.lower, self.upper

    def validate(self, t_final: float, t0: float = 0.0, samples: int = VALIDATION_SAMPLES) -> None:
        """Check ``lower(t) < upper(t)`` on ``samples`` equally spaced times in ``[t0, t_final]``.

        Parameters
        ----------
        t_final : float
            End of the interval (s), ``>= t0``.
        t0 : float
            Start of the interval (s).
        samples : int
            Number of grid points, ``>= 2``.

        Raises
        ------
        ConfigurationError
            "crossed bounds ... at t = ..." at the first grid time where a component crosses; or
            for a bad interval.
        """
        self.check_bounds(validation_grid("Box", t_final, t0, samples))

    def _numeric(self, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on a grid, each shape ``(m, len(grid))``; one CasADi map, not a Python loop."""
        tau = ca.SX.sym("t")
        f = ca.Function(
            "box_bounds",
            [tau],
            [ca.SX(self.lower(tau)), ca.SX(self.upper(tau))],
            ["t"],
            ["lower", "upper"],
        )
        lo, hi = f.map(grid.size)(grid.reshape(1, -1))
        return np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)

    def labels(self) -> tuple[str, ...]:
        """``Box.lower[i]`` for each component, then ``Box.upper[i]``."""
        m = int(self.dim or 0)
        return tuple(f"Box.lower[{i}]" for i in range(m)) + tuple(
            f"Box.upper[{i}]" for i in range(m)
        )

    def describe(self, signal_labels: Sequence[str], t: float = 0.0) -> tuple[str, ...]:
        """``"a >= -2"`` for each lower bound, then ``"a <= 2"`` for each upper one, at ``t``.

        Parameters
        ----------
        signal_labels : sequence of str
            The labels of the signal's ``m`` entries (e.g. the plant's inputs).
        t : float
            Time (s) of a time-varying bound.

        Returns
        -------
        tuple of str
        """
        m = int(self.dim or 0)
        names = list(signal_labels) if len(signal_labels) == m else [f"s[{i}]" for i in range(m)]
        lo, hi = self.lower.numeric(float(t)), self.upper.numeric(float(t))
        at = "" if self.lower.is_constant and self.upper.is_constant else f" at t = {t:.3f} s"
        return tuple(f"{names[i]} >= {lo[i]:.4g}{at}" for i in range(m)) + tuple(
            f"{names[i]} <= {hi[i]:.4g}{at}" for i in range(m)
        )

    def __repr__(self) -> str:
        def kind(p: TimeVarying) -> str:
            return str(p.numeric(0.0).tolist()) if p.is_constant else "callable"

        return f"Box(lower={kind(self.lower)}, upper={kind(self.upper)})"
