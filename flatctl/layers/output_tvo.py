"""Output layer: time-varying optimization of the flat output (MATH.md M5–M8, paper eq. 4)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from ..barrier import LogBarrier
from ..constraint import Constraint
from ..cost import Cost
from ..errors import ConfigurationError, ReferenceSmoothnessError
from .base import BuildContext, Guard, Layer
from .hurwitz import companion, hurwitz_coefficients

__all__ = ["OutputTVO"]


class OutputTVO(Layer):
    """Drive ``grad_y F`` and its first ``k-1`` total derivatives along a Hurwitz target system.

    With ``F(y, t) = f0(y, t) - (1/c(t)) sum_i log(-f_i(y, t))`` (M1) and ``eta_0 = grad_y F``,
    ``eta_i = D0 eta_{i-1}`` (M5, M6), the flat input is
    ``v = -H^-1 [sum_i a_i eta_i + D0 eta_{k-1}]`` (M7) and the nominal input
    ``u = psi^-1(phi(x), v)`` (M8). Along the closed loop with ``u`` applied,
    ``eta(t) = exp((Hhat ⊗ I) t) eta(0)``.

    Parameters
    ----------
    cost : Cost
        ``f0(y, t)``, strongly convex in ``y``; a reference inside must be ``C^k`` in time.
    constraints : sequence of Constraint
        Output constraints ``f_i(y, t) <= 0``, convex in ``y``.
    barrier : LogBarrier, optional
        Barrier and schedule ``c(t)`` (default ``LogBarrier(c0=5, rate=0.5)``).
    poles : array_like, shape (k,), optional
        Target-system poles (1/s); default ``-3`` repeated ``k`` times.
    coefficients : array_like, shape (k,), optional
        ``(a_0, ..., a_{k-1})`` instead of poles.
    name : str, optional
        Layer name (default ``"output_tvo"``).
    check_convexity : bool
        Spot-check every constraint's convexity at setup (default True).

    Notes
    -----
    Ports: input ``x`` (plant state); outputs ``u`` (nominal input ``ur``, shape (m,)), ``v``
    (flat input), ``y`` (flat output). Monitors: ``eta`` (k m), ``c`` and the output constraint
    values.

    Raises
    ------
    ConfigurationError
        At setup: non-Hurwitz poles, a constraint of the wrong size or failing the convexity spot
        check (:class:`~flatctl.errors.NonConvexConstraintError`), a reference less smooth than
        the flat order (:class:`~flatctl.errors.ReferenceSmoothnessError`).
    """

    input_ports = ("x",)
    output_ports = ("u", "v", "y")

    def __init__(
        self,
        cost: Cost,
        constraints: Sequence[Constraint] = (),
        barrier: LogBarrier | None = None,
        poles: Any = None,
        coefficients: Any = None,
        name: str | None = None,
        check_convexity: bool = True,
    ) -> None:
        super().__init__(name or "output_tvo")
        if not isinstance(cost, Cost):
            raise ConfigurationError(f"OutputTVO: cost must be a flatctl Cost, got {cost!r}")
        self.cost = cost
        self.constraints = list(constraints)
        for c in self.constraints:
            if not isinstance(c, Constraint):
                raise ConfigurationError(f"OutputTVO: {c!r} is not a flatctl Constraint")
            if c.uses_state:
                raise ConfigurationError(
                    f"OutputTVO: {c!r} depends on the plant state; "
                    "output constraints act on y and t only"
                )
        self.barrier = barrier or LogBarrier(c0=5.0, rate=0.5)
        self._poles, self._coefficients = poles, coefficients
        self.check_convexity = check_convexity
        self.a: np.ndarray | None = None

    def setup(self, system: Any) -> None:
        k, m = system.order, system.n_inputs
        self.a = self._target_coefficients(k)
        if self.cost.smoothness < k:
            raise ReferenceSmoothnessError(
                f"{self.name}: the cost's reference is C^{self.cost.smoothness} in time, but flat "
                f"order {k} of {type(system).__name__} needs C^{k} (M7 uses d^k r/dt^k); use "
                f"SplineReference(..., degree={k + 1 if k % 2 == 0 else k + 2}) or smoother"
            )
        if self.barrier.relaxed and self.barrier.smoothness < k + 2:
            raise ConfigurationError(
                f"{self.name}: RelaxedLogBarrier(degree={self.barrier.smoothness}) is only "
                f"C^{self.barrier.smoothness} at delta; flat order {k} needs degree >= {k + 2} "
                "(MATH.md §4), or the command jumps when a constraint crosses delta"
            )
        for c in self.constraints:
            c.check_dimension(m, f"the flat output of {type(system).__name__}")
            if self.check_convexity:
                c.check_convex(m)
        if self.cost.reference is not None and self.cost.reference.dim != m:
            raise ConfigurationError(
                f"{self.name}: the reference has {self.cost.reference.dim} entries, the flat "
                f"output of {type(system).__name__} has {m}"
            )

    def _target_coefficients(self, order: int) -> np.ndarray:
        """``(a_0, ..., a_{k-1})`` for flat order ``k`` (default poles: -3 repeated)."""
        poles = self._poles
        if poles is None and self._coefficients is None:
            poles = [-3.0] * order
        return hurwitz_coefficients(order, poles, self._coefficients)

    @property
    def target_matrix(self) -> np.ndarray:
        """Companion matrix ``Hhat``, shape (k, k) (M6)."""
        if self.a is None:
            raise ConfigurationError(f"{self.name} has not been set up with a system yet")
        return companion(self.a)

    def constraint_values(self, y: Any, t: Any) -> Any:
        """All output constraint values stacked, shape (p, 1)."""
        return ca.vertcat(*[c(y, t) for c in self.constraints]) if self.constraints else ca.SX(0, 1)

    def constraint_labels(self) -> tuple[str, ...]:
        """Labels of :meth:`constraint_values`."""
        return tuple(label for c in self.constraints for label in c.labels())

    def barrier_term(self, y: Any, t: Any) -> Any:
        """The barrier part of the surrogate, ``(1/c(t)) sum_i B(-f_i(y, t))`` (M3)."""
        return self.barrier.of_constraints(self.constraints, y, t)

    def flat_law(self, system: Any) -> ca.Function:
        """The law M7 in flat coordinates: ``(z, t) -> (v, eta, F)`` (built by AD)."""
        k, m = system.order, system.n_inputs
        a = self._target_coefficients(k)
        z, t = ca.SX.sym("z", k * m), ca.SX.sym("t")
        y = z[:m]
        surrogate = self.cost.f0(y, t) + self.barrier_term(y, t)
        # D0 e = de/dt + sum_i (de/dz_i) z_{i+1}: the chain without the input (M5).
        direction = ca.vertcat(z[m:] if k > 1 else ca.SX(0, 1), ca.DM.zeros(m), 1)
        zt = ca.vertcat(z, t)

        def d0(e: Any) -> Any:
            return ca.jtimes(e, zt, direction)

        eta = [ca.gradient(surrogate, y)]
        for _ in range(1, k):
            eta.append(d0(eta[-1]))
        hessian = ca.hessian(surrogate, y)[0]
        correction = sum(float(a[i]) * eta[i] for i in range(k)) + d0(eta[-1])
        v = -ca.solve(hessian, correction)
        return ca.Function(
            "output_law", [z, t], [v, ca.vertcat(*eta), surrogate], ["z", "t"], ["v", "eta", "F"]
        )

    def outputs(self, ctx: BuildContext, inputs: dict[str, Any]) -> dict[str, Any]:
        system, t = ctx.system, ctx.t
        x = inputs["x"]
        z = system.flat_state(x)
        v, eta, _ = self.flat_law(system)(z, t)
        u = system.input_from_flat(z, v)
        y = z[: system.n_inputs]
        values = self.constraint_values(y, t)
        ctx.monitors[f"{self.name}.eta"] = eta
        ctx.monitors[f"{self.name}.c"] = self.barrier.penalty(t)
        ctx.monitors[f"{self.name}.constraints"] = values
        if self.cost.reference is not None:
            ctx.monitors[f"{self.name}.reference"] = self.cost.reference(t)
        if values.numel():
            ctx.guards.append(
                Guard(
                    self.name,
                    self.constraint_labels(),
                    values,
                    "output",
                    self.barrier.relaxed,
                    getattr(self.barrier, "tolerance", 0.0),
                )
            )
        ctx.info.setdefault("output_layers", []).append(self)
        ctx.info.setdefault("nominal", u)
        return {"u": u, "v": v, "y": y}

    def __repr__(self) -> str:
        return (
            f"OutputTVO(name={self.name!r}, cost={self.cost!r}, "
            f"constraints={len(self.constraints)}, barrier={self.barrier!r})"
        )
