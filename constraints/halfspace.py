"""Half-space constraint ``a^T y + b(t) <= 0`` (a moving wall)."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from flatctl.constraint import Constraint, affine_kernel
from flatctl.errors import ConfigurationError
from flatctl.timevarying import TimeLike, TimeVarying

__all__ = ["HalfSpace"]


class HalfSpace(Constraint):
    """One linear inequality ``normal^T s + offset(t) <= 0``.

    Parameters
    ----------
    normal : array_like, shape (m,)
        Outward normal ``a`` of the boundary (constant, finite, nonzero; units of
        ``1 / signal`` times those of ``offset``). Its length fixes :attr:`dim`.
    offset : float or callable
        Offset ``b(t)``: a number or a callable of the CasADi time symbol returning a scalar
        (units of ``normal . s``). Default 0.

    Raises
    ------
    ConfigurationError
        If ``normal`` is empty, not one-dimensional, not finite or zero; if ``offset`` is not a
        scalar or not finite.

    Notes
    -----
    ``f(s, t) = a^T s + b(t)`` is affine in ``s``, hence convex (its Hessian is zero). The set is
    the half-space on the side opposite to ``a``; its boundary moves with ``b(t)``, at speed
    ``-b'(t) / ||a||`` along ``a``. The WMR experiment's wall (theory §5) is
    ``HalfSpace(normal=[1, 2], offset=lambda t: 0.2 * t - 0.1)``.

    Examples
    --------
    >>> wall = HalfSpace(normal=[1, 2], offset=lambda t: 0.2 * t - 0.1)
    >>> float(wall([0.0, 0.0], 1.0))
    0.1
    """

    def __init__(self, normal: Any, offset: TimeLike | TimeVarying = 0.0) -> None:
        a = np.asarray(normal, dtype=float)
        if a.ndim == 2 and 1 in a.shape:
            a = a.reshape(-1)
        if a.ndim != 1 or a.size == 0:
            raise ConfigurationError(
                f"HalfSpace: normal must be a non-empty vector, shape (m,); got shape {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ConfigurationError(f"HalfSpace: normal must be finite, got {a.tolist()}")
        if not np.any(a != 0):
            raise ConfigurationError(f"HalfSpace: normal must be nonzero, got {a.tolist()}")
        self.normal = a
        self.offset = self.parameter(offset, "HalfSpace.offset")
        if self.offset.size != 1:
            raise ConfigurationError(
                f"HalfSpace: offset must be a scalar (or a callable returning one), got size "
                f"{self.offset.size}"
            )
        self.dim = a.size

    @property
    def size(self) -> int:
        """One inequality."""
        return 1

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        """``normal^T s + offset(t)``, shape ``(1, 1)``; see :meth:`Constraint.evaluate`."""
        s = signal
        return ca.mtimes(ca.DM(self.normal).T, s) + self.offset(t)

    def kernel(self, t: Any) -> tuple[ca.Function, Any]:
        """The affine kernel with ``P = (normal, offset(t))``; see :meth:`Constraint.kernel`.

        Parameters
        ----------
        t : casadi.SX
            The time symbol (s).
        """
        return affine_kernel(self.dim), ca.vertcat(ca.DM(self.normal), self.offset(t))

    def check_convex(self, dim: int | None = None, **options: Any) -> None:
        """Affine, hence convex: only the size is checked (see :meth:`Constraint.check_convex`)."""
        self.check_dimension(self.dim if dim is None else dim)

    def labels(self) -> tuple[str, ...]:
        """``("HalfSpace",)``."""
        return ("HalfSpace",)

    def __repr__(self) -> str:
        kind = "constant" if self.offset.is_constant else "callable"
        return f"HalfSpace(normal={self.normal.tolist()}, offset={kind})"
