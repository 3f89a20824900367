"""Polytope constraint ``A s - b(t) <= 0`` (an intersection of half-spaces)."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from flatctl.constraint import Constraint, affine_kernel
from flatctl.errors import ConfigurationError
from flatctl.timevarying import TimeLike, TimeVarying

__all__ = ["Polytope"]


class Polytope(Constraint):
    """``p`` linear inequalities ``A s <= b(t)`` with a constant matrix and moving faces.

    Parameters
    ----------
    A : array_like, shape (p, m)
        Constant, finite matrix with no zero row (a 1-D array is one row). Its column count fixes
        :attr:`dim`; row ``i`` is the outward normal of face ``i``.
    b : float, array_like of shape (p,), or callable
        Right-hand side ``b(t)`` (units of ``A s``): a constant or a callable of the CasADi time
        symbol returning shape ``(p,)``. A scalar is used for every row.

    Raises
    ------
    ConfigurationError
        If ``A`` is empty, not two-dimensional, not finite or has a zero row; if ``b`` has a size
        other than ``p`` or 1, or is not finite.

    Notes
    -----
    ``f(s, t) = A s - b(t)``, affine in ``s`` (convex). The interior is non-empty only when the
    faces enclose some volume; :meth:`contains` checks a point. Face ``i`` moves at speed
    ``b_i'(t) / ||A_i||`` along its normal.

    Examples
    --------
    >>> square = Polytope(A=[[1, 0], [-1, 0], [0, 1], [0, -1]], b=1.0)
    >>> square.contains([0.5, -0.5], 0.0)
    True
    """

    def __init__(self, A: Any, b: TimeLike | TimeVarying) -> None:
        matrix = np.asarray(A, dtype=float)
        if matrix.ndim == 1:
            matrix = matrix[None, :]
        if matrix.ndim != 2 or matrix.size == 0:
            raise ConfigurationError(
                f"Polytope: A must be a non-empty matrix, shape (p, m); got shape {matrix.shape}"
            )
        if not np.all(np.isfinite(matrix)):
            raise ConfigurationError(f"Polytope: A must be finite, got {matrix.tolist()}")
        zero_rows = np.flatnonzero(~np.any(matrix != 0, axis=1))
        if zero_rows.size:
            raise ConfigurationError(
                f"Polytope: row {int(zero_rows[0])} of A is zero (an inequality that does not "
                "depend on the signal)"
            )
        self.A = matrix
        self.b = self.parameter(b, "Polytope.b")
        p = matrix.shape[0]
        if self.b.size not in (1, p):
            raise ConfigurationError(
                f"Polytope: b must have size {p} (the rows of A) or 1, got size {self.b.size}"
            )
        self.dim = matrix.shape[1]

    @property
    def size(self) -> int:
        """``p`` inequalities, one per row of ``A``."""
        return int(self.A.shape[0])

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        """``A s - b(t)``, shape ``(p, 1)``; see :meth:`Constraint.evaluate`."""
        s = signal
        b = self.b(t)
        if self.b.size != self.size:
            b = ca.repmat(b, self.size, 1)
        return ca.mtimes(ca.DM(self.A), s) - b

    def kernel(self, t: Any) -> tuple[ca.Function, Any]:
        """The affine kernel with ``P[:, i] = (A_i, -b_i(t))``; see :meth:`Constraint.kernel`.

        Parameters
        ----------
        t : casadi.SX
            The time symbol (s).
        """
        b = self.b(t)
        if self.b.size != self.size:
            b = ca.repmat(b, self.size, 1)
        return affine_kernel(self.dim), ca.vertcat(ca.DM(self.A.T), -ca.vec(b).T)

    def check_convex(self, dim: int | None = None, **options: Any) -> None:
        """Affine, hence convex: only the size is checked (see :meth:`Constraint.check_convex`)."""
        self.check_dimension(self.dim if dim is None else dim)

    def contains(self, point: Any, t: float) -> bool:
        """Whether ``point`` (shape (m,)) is strictly inside the polytope at time ``t`` (s).

        Parameters
        ----------
        point : array_like, shape (m,)
            The point (units of the signal; flattened).
        t : float
            Time (s).

        Returns
        -------
        bool
            True when every inequality is strictly negative, ``A point < b(t)``.
        """
        tau = ca.SX.sym("t")
        f = ca.Function("polytope", [tau], [ca.SX(self.evaluate(ca.DM(np.ravel(point)), tau))])
        return bool(np.all(np.asarray(f(float(t)), dtype=float) < 0))

    def labels(self) -> tuple[str, ...]:
        """``Polytope.row[i]`` for each row of ``A``."""
        return tuple(f"Polytope.row[{i}]" for i in range(self.size))

    def __repr__(self) -> str:
        kind = str(self.b.numeric(0.0).tolist()) if self.b.is_constant else "callable"
        return f"Polytope(rows={self.size}, dim={self.dim}, b={kind})"
