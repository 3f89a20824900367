"""Norm bound ``||s - center||^2 - radius(t)^2 <= 0`` (e.g. a bound on the input magnitude)."""

from __future__ import annotations

from flatctl.timevarying import TimeLike, TimeVarying

from .ball import Ball

__all__ = ["NormBound"]


class NormBound(Ball):
    """Norm bound ``||s - center|| <= radius(t)``: a :class:`Ball` about a default centre 0.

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
        super().__init__(center, radius)
        if self.center.size == 1:  # a scalar centre serves a signal of any size
            self.dim = None
