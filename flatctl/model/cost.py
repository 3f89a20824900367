"""Costs ``f0(y, t)``, strongly convex in the flat output (theory M1)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import casadi as ca

from ..configurable import Configurable
from .reference import ConstantReference, Reference
from .weights import weight_matrix

__all__ = ["Cost", "Tracking"]


class Cost(Configurable, ABC):
    """A time-varying cost ``f0(y, t)``, strongly convex in ``y``.

    Attributes
    ----------
    smoothness : int or float
        ``f0`` is ``C^smoothness`` in time; a layer of flat order ``k`` needs ``>= k``.
    reference : Reference or None
        The tracked reference, if any (for results and plots).
    weight : float or numpy.ndarray
        The weight of the tracking error ``y - r`` (what a baseline on the same problem, the
        NMPC, weighs it by; default 1).
    """

    smoothness: float = float("inf")
    reference: Reference | None = None
    weight: Any = 1.0

    @abstractmethod
    def f0(self, y: Any, t: Any) -> Any:
        """Cost value (scalar CasADi expression) at flat output ``y`` (shape (m, 1)), time ``t``.

        Parameters
        ----------
        y : CasADi column, shape (m, 1)
            Flat output (symbolic: the layers differentiate the cost by AD).
        t : float or CasADi scalar
            Time (s).

        Returns
        -------
        CasADi scalar
            ``f0(y, t)``.
        """

    def __call__(self, y: Any, t: Any) -> Any:
        return self.f0(y, t)


class Tracking(Cost):
    """Quadratic tracking ``f0 = (y - r(t))^T W (y - r(t))``.

    Parameters
    ----------
    reference : Reference or array_like
        A :class:`~flatctl.model.reference.Reference` (e.g. :class:`SplineReference`) or a constant
        set point, shape ``(m,)``.
    weight : float or array_like, shape (m,) or (m, m)
        Positive weight: a scalar, a diagonal, or a symmetric positive definite matrix.

    Raises
    ------
    ConfigurationError
        If the weight is not symmetric positive definite or not finite.
    """

    def __init__(self, reference: Reference | Any, weight: Any = 1.0) -> None:
        if not isinstance(reference, Reference):
            reference = ConstantReference(reference)
        self.reference = reference
        self.smoothness = reference.smoothness
        self.weight = weight_matrix(weight, reference.dim, "Tracking")

    def f0(self, y: Any, t: Any) -> Any:
        """Tracking cost ``(y - r(t))^T W (y - r(t))``.

        Parameters
        ----------
        y : CasADi column, shape (m, 1)
            Flat output.
        t : float or CasADi scalar
            Time (s).

        Returns
        -------
        CasADi scalar
        """
        e = y - self.reference(t)
        return ca.bilin(ca.DM(self.weight), e, e)

    def __repr__(self) -> str:
        return f"Tracking({self.reference!r})"
