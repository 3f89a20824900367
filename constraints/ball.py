"""Ball (keep-in) constraint ``||s - c(t)||^2 - r(t)^2 <= 0``."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from flatctl.constraint import Constraint
from flatctl.errors import ConfigurationError
from flatctl.timevarying import VALIDATION_SAMPLES, TimeLike, TimeVarying, validation_grid

__all__ = ["Ball"]


class Ball(Constraint):
    """Stay inside a (possibly moving, growing or shrinking) ball.

    Parameters
    ----------
    center : array_like of shape (m,), or callable
        Centre ``c(t)`` (units of the signal): a constant or a callable of the CasADi time symbol
        returning shape ``(m,)``. Its size fixes :attr:`dim`.
    radius : float or callable
        Radius ``r(t) > 0`` (units of the signal): a positive number or a callable returning a
        scalar. A callable is checked by :meth:`validate`.

    Raises
    ------
    ConfigurationError
        If ``center`` is empty or not finite, ``radius`` is not a scalar, or a constant radius is
        not positive and finite.

    Notes
    -----
    ``f(s, t) = ||s - c(t)||^2 - r(t)^2``; its Hessian in ``s`` is ``2 I``, so it is convex. This
    is a keep-in region: a keep-out ball (an obstacle) would be ``r^2 - ||s - c||^2``, which is
    concave and is refused by :meth:`~flatctl.constraint.Constraint.check_convex`. The squared
    form is smooth everywhere (a plain norm is not differentiable at the centre).

    Examples
    --------
    >>> arena = Ball(center=[0.0, 0.0], radius=lambda t: 2.0 + 0.1 * t)
    >>> float(arena([1.0, 0.0], 0.0))
    -3.0
    """

    def __init__(self, center: TimeLike | TimeVarying, radius: TimeLike | TimeVarying) -> None:
        name = type(self).__name__
        self.center = self.parameter(center, f"{name}.center")
        if self.center.size == 0:
            raise ConfigurationError(f"{name}: center must not be empty")
        self.radius = self.parameter(radius, f"{name}.radius")
        if self.radius.size != 1:
            raise ConfigurationError(
                f"{name}: radius must be a scalar (or a callable returning one), got size "
                f"{self.radius.size}"
            )
        if self.radius.is_constant and not self.radius.numeric(0.0)[0] > 0:
            raise ConfigurationError(
                f"{name}: radius must be positive, got {self.radius.numeric(0.0)[0]:g}"
            )
        self.dim = self.center.size

    @property
    def size(self) -> int:
        """One inequality."""
        return 1

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        """``||s - c(t)||^2 - r(t)^2``, shape ``(1, 1)``; see :meth:`Constraint.evaluate`."""
        s = signal
        return ca.sumsqr(s - self.center(t)) - self.radius(t) ** 2

    def validate(self, t_final: float, t0: float = 0.0, samples: int = VALIDATION_SAMPLES) -> None:
        """Check ``r(t) > 0`` and a finite centre on ``samples`` times in ``[t0, t_final]`` (s).

        Parameters
        ----------
        t_final : float
            End of the checked interval (s).
        t0 : float
            Start of the checked interval (s, default 0).
        samples : int
            Number of equally spaced grid times, both ends included (``>= 2``).

        Raises
        ------
        ConfigurationError
            Naming the first grid time (s) where the radius is not positive or a value not finite;
            also for a non-finite or reversed interval or ``samples < 2``.
        """
        name = type(self).__name__
        grid = validation_grid(name, t_final, t0, samples)
        tau = ca.SX.sym("t")
        f = ca.Function(
            "ball_parameters", [tau], [ca.SX(self.center(tau)), ca.SX(self.radius(tau))]
        )
        c, r = (np.asarray(v, dtype=float) for v in f.map(grid.size)(grid.reshape(1, -1)))
        bad = ~(np.isfinite(c).all(axis=0) & np.isfinite(r[0]) & (r[0] > 0))
        if np.any(bad):
            j = int(np.argmax(bad))
            raise ConfigurationError(
                f"{name}: radius must be positive and the centre finite; at t = {grid[j]:.6g} s "
                f"radius = {r[0, j]:.6g}, center = {c[:, j].tolist()}"
            )

    def labels(self) -> tuple[str, ...]:
        """The class name: ``("Ball",)``."""
        return (type(self).__name__,)

    def __repr__(self) -> str:
        def kind(p: TimeVarying) -> str:
            return str(p.numeric(0.0).tolist()) if p.is_constant else "callable"

        return f"{type(self).__name__}(center={kind(self.center)}, radius={kind(self.radius)})"
