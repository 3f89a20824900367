"""An output layer for non-convex constraints (a true distance): M7 with a positive
semi-definite (Gauss-Newton) approximation of the barrier's Hessian.

For a constraint ``f`` that is not convex, the barrier's Hessian
``(1/c) sum [grad f grad f^T / f^2 + hess f / (-f)]`` may be indefinite and M7 may not be
solvable. This layer keeps ``eta = grad F`` and its total derivatives exact, but replaces each
non-convex constraint's curvature term ``hess f / (-f)`` by zero: the Hessian of the barrier of
the constraint *linearised* at the current output (for a keep-out disc or a separation, the
half-space whose normal points to the robot's current position). The result is positive
definite, so ``v = -Hpsd^-1 [sum a_i eta_i + D0 eta_{k-1}]`` is defined, and along the closed
loop ``d/dt eta_{k-1} = -H Hpsd^-1 (...) + D0 eta_{k-1}``: the target-system invariant
``eta(t) = exp((Hhat ⊗ I) t) eta(0)`` holds only approximately, and exactly where no
non-convex constraint is near. The layer says so: :attr:`ApproximateOutputTVO.approximate` is
True and construction warns with :class:`ApproximationWarning`.
"""

from __future__ import annotations

import warnings
from typing import Any

import casadi as ca

from ..constraint import Constraint
from ..errors import FlatctlWarning
from .output_tvo import OutputTVO

__all__ = ["ApproximateOutputTVO", "ApproximationWarning"]


class ApproximationWarning(FlatctlWarning):
    """A layer whose target-system invariant holds only approximately."""


class _Linearised(Constraint):
    """``f(ybar, t) + J_f(ybar, t) (y - ybar)``: a constraint linearised at a symbol ``ybar``."""

    def __init__(self, inner: Constraint, ybar: Any) -> None:
        self.inner, self.ybar = inner, ybar
        self.dim = None

    @property
    def size(self) -> int:
        return self.inner.size

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        at = self.inner(self.ybar, t)
        return at + ca.mtimes(ca.jacobian(at, self.ybar), signal - self.ybar)


def _convex(c: Any) -> bool:
    return bool(getattr(c, "convex", True))


class ApproximateOutputTVO(OutputTVO):
    """:class:`OutputTVO` that accepts non-convex constraints (``convex = False``: a keep-out
    disc or a separation with ``normal="position"``) and solves M7 with the Gauss-Newton Hessian.

    Parameters are those of :class:`OutputTVO`; convex constraints are spot-checked as there.

    Attributes
    ----------
    approximate : bool
        Always True: the invariant ``eta(t) = exp((Hhat ⊗ I) t) eta(0)`` holds only
        approximately (the layer's ``eta`` monitor measures how far it departs).

    Warns
    -----
    ApproximationWarning
        At construction.
    """

    approximate = True

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        check = kwargs.pop("check_convexity", True)
        kwargs["check_convexity"] = False
        super().__init__(*args, **kwargs)
        self.check_convex_ones = check
        warnings.warn(
            f"{self.name}: ApproximateOutputTVO uses a positive semi-definite approximation of "
            "the barrier's Hessian; the target-system invariant holds only approximately",
            ApproximationWarning,
            stacklevel=2,
        )

    def setup(self, system: Any) -> None:
        """:meth:`OutputTVO.setup`, with only the convex constraints spot-checked."""
        super().setup(system)
        if self.check_convex_ones:
            for c in self.constraints:
                if _convex(c):
                    c.check_convex(system.n_inputs)

    def flat_law(self, system: Any) -> ca.Function:
        """M7 with the Gauss-Newton Hessian: ``(z, t) -> (v, eta, F)``.

        Parameters
        ----------
        system : FlatSystem
            The plant.
        """
        k, m = system.order, system.n_inputs
        a = self.target_coefficients(k)
        z, t = ca.SX.sym("z", k * m), ca.SX.sym("t")
        y = z[:m]
        f0 = self.cost.f0(y, t) / self.cost_scale(system)
        surrogate = f0 + self.barrier_term(y, t)
        direction = ca.vertcat(z[m:] if k > 1 else ca.SX(0, 1), ca.DM.zeros(m), 1)
        zt = ca.vertcat(z, t)

        def d0(e: Any) -> Any:
            return ca.jtimes(e, zt, direction)

        eta = [ca.gradient(surrogate, y)]
        for _ in range(1, k):
            eta.append(d0(eta[-1]))
        ybar = ca.SX.sym("ybar", m)
        frozen = [c if _convex(c) else _Linearised(c, ybar) for c in self.constraints]
        model = f0 + self.barrier.of_constraints(frozen, y, t)
        hessian = ca.substitute(ca.hessian(model, y)[0], ybar, y)
        correction = sum(float(a[i]) * eta[i] for i in range(k)) + d0(eta[-1])
        v = -ca.solve(hessian, correction)
        return ca.Function(
            "output_law", [z, t], [v, ca.vertcat(*eta), surrogate], ["z", "t"], ["v", "eta", "F"]
        )

    def __repr__(self) -> str:
        return f"ApproximateOutputTVO(name={self.name!r}, constraints={len(self.constraints)})"
