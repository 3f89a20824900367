"""Norm bound ``||s - center||^2 - radius(t)^2 <= 0`` (e.g. a bound on the input magnitude)."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from flatctl.constraint import Constraint
from flatctl.errors import ConfigurationError
from flatctl.timevarying import TimeLike, TimeVarying

__all__ = ["NormBound"]


class NormBound(Constraint):
    """Euclidean norm bound ``||s - center|| <= radius(t)``, written smoothly as a squared norm.

    Parameters
    ----------
    radius : float or callable
        Bound ``r(t) > 0`` (units of the signal): a positive number or a callable of the CasADi
        time symbol returning a scalar. A callable is checked by :meth:`validate`.
    center : float, array_like of shape (m,), or callable
        Centre (units of the signal), default 0. A scalar is used for every component and leaves
        the signal size free (:attr:`dim` ``None``); a vector fixes :attr:`dim`. May vary in time.

    Raises
    ------
    ConfigurationError
        If ``radius`` is not a scalar or a constant radius is not positive and finite, or
        ``center`` is empty or not finite.

    Notes
    -----
    ``f(s, t) = ||s - center(t)||^2 - r(t)^2``, Hessian ``2 I`` in ``s`` (convex). Unlike
    :class:`~flatctl.constraints.Ball` it applies to a signal of any size by default, which suits a
    bound on the magnitude of an input vector (``NormBound(radius=u_max)`` for ``||u|| <= u_max``).

    Examples
    --------
    >>> bound = NormBound(radius=2.0)
    >>> float(bound([1.0, 1.0, 1.0], 0.0))
    -1.0
    """

    def __init__(
        self, radius: TimeLike | TimeVarying, center: TimeLike | TimeVarying = 0.0
    ) -> None:
        self.radius = self.parameter(radius, "NormBound.radius")
        if self.radius.size != 1:
            raise ConfigurationError(
                f"NormBound: radius must be a scalar (or a callable returning one), got size "
                f"{self.radius.size}"
            )
        if self.radius.is_constant and not self.radius.numeric(0.0)[0] > 0:
            raise ConfigurationError(
                f"NormBound: radius must be positive, got {self.radius.numeric(0.0)[0]:g}"
            )
        self.center = self.parameter(center, "NormBound.center")
        if self.center.size == 0:
            raise ConfigurationError("NormBound: center must not be empty")
        self.dim = None if self.center.size == 1 else self.center.size

    @property
    def size(self) -> int:
        """One inequality."""
        return 1

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        """``||s - center(t)||^2 - r(t)^2``, shape ``(1, 1)``.

        Parameters
        ----------
        signal : CasADi column or array_like, shape (m,)
            The bounded signal ``s``.
        t : float or CasADi scalar
            Time (s).
        x : ignored
            The constraint does not depend on the plant state.
        """
        s = Constraint.column(signal)
        self.check_dimension(s.numel(), "the signal")
        return ca.sumsqr(s - self.center(t)) - self.radius(t) ** 2

    def validate(self, t_final: float, n: int = 201, t0: float = 0.0) -> None:
        """Check ``r(t) > 0`` on a uniform grid of ``n`` times in ``[t0, t_final]`` (s).

        Raises
        ------
        ConfigurationError
            Naming the first grid time where the radius is not positive and finite.
        """
        if not (np.isfinite(t0) and np.isfinite(t_final) and t_final >= t0) or int(n) < 2:
            raise ConfigurationError(
                f"NormBound.validate: need finite t0 <= t_final and n >= 2, got t0 = {t0}, "
                f"t_final = {t_final}, n = {n}"
            )
        grid = np.linspace(t0, t_final, int(n))
        tau = ca.SX.sym("t")
        f = ca.Function("norm_bound_radius", [tau], [ca.SX(self.radius(tau))])
        r = np.asarray(f.map(grid.size)(grid.reshape(1, -1)), dtype=float).reshape(-1)
        bad = ~(np.isfinite(r) & (r > 0))
        if np.any(bad):
            j = int(np.argmax(bad))
            raise ConfigurationError(
                f"NormBound: radius must be positive; at t = {grid[j]:.6g} s it is {r[j]:.6g}"
            )

    def labels(self) -> tuple[str, ...]:
        """``("NormBound",)``."""
        return ("NormBound",)

    def __repr__(self) -> str:
        def kind(p: TimeVarying) -> str:
            return str(p.numeric(0.0).tolist()) if p.is_constant else "callable"

        return f"NormBound(radius={kind(self.radius)}, center={kind(self.center)})"
