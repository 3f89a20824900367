"""The regularity guard: keep ``regular(x) >= epsilon`` through the input, by a CBF found by AD.

A plug-in's flatness maps are defined where ``regular(x) > 0`` (the WMR's speed, the
quadrotor's thrust). A robot pressed against a constraint may be driven to that boundary (the
WMR braking to rest at a wall), where the maps and the law are singular. The guard makes
``h(x) = regular_j(x) - epsilon_j >= 0`` an input constraint of the input layer, by the same
control-barrier-function mechanism as a speed limit: with ``d`` the relative degree of ``h``
(the first Lie derivative along ``xdot = f(x) + g(x) u`` that depends on ``u``, found by AD),

``c(u, x) = -sum_{j=0}^{d} C(d, j) lam^(d-j) h^(j)(x, u) <= 0``   (an exponential CBF)

with ``h^(j) = L_f^j h`` for ``j < d`` and ``h^(d) = L_f^d h + L_g L_f^(d-1) h u``, affine in
``u`` (so convex). If ``h >= 0`` at the start, it stays so while the input satisfies ``c <= 0``;
where the input limits leave no input with ``c <= 0`` the input layer's barrier cannot hold and
the run raises a named error, as for any lost constraint.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

from ..constraint import Constraint
from ..errors import ConfigurationError

__all__ = ["RegularityGuard"]


class RegularityGuard(Constraint):
    """Input constraints that keep each ``regular_j(x) >= epsilon_j`` (exponential CBF by AD).

    Parameters
    ----------
    system : FlatSystem
        The plant; its :meth:`~flatctl.system.FlatSystem.regular` defines the guarded quantities.
    margin : array_like, shape (r,)
        ``epsilon_j > 0``, in the units of ``regular_j`` (e.g. m/s for the WMR's speed, N for the
        quadrotor's thrust).
    gain : float
        CBF gain ``lam > 0`` (1/s): how fast ``regular_j`` may approach its margin.
    max_degree : int
        Largest relative degree searched (default: the flat order).

    Raises
    ------
    ConfigurationError
        A system without ``regular``, a margin of the wrong size or not positive, a gain not
        positive, or a regular quantity whose relative degree exceeds ``max_degree`` (the input
        never reaches it).
    """

    uses_state = True

    def __init__(
        self, system: Any, margin: Any, gain: float = 5.0, max_degree: int | None = None
    ) -> None:
        labels = tuple(system.regular_labels())
        if not labels:
            raise ConfigurationError(
                f"RegularityGuard: {type(system).__name__} declares no regular(x) to guard"
            )
        margin = np.asarray(margin, dtype=float).reshape(-1)
        if margin.size == 1 and len(labels) > 1:
            margin = np.full(len(labels), margin[0])
        if margin.size != len(labels) or not np.all(np.isfinite(margin) & (margin > 0)):
            raise ConfigurationError(
                f"RegularityGuard: margin must be {len(labels)} positive numbers (one per "
                f"{list(labels)}), got {margin.tolist()}"
            )
        gain = float(gain)
        if not (np.isfinite(gain) and gain > 0):
            raise ConfigurationError(f"RegularityGuard: gain must be positive (1/s), got {gain}")
        self.system, self.margin, self.gain = system, margin, gain
        self.dim = system.n_inputs
        self.max_degree = int(max_degree or system.order)
        self._cbf = self._build()

    def _build(self) -> ca.Function:
        system = self.system
        n, m = system.n_states, system.n_inputs
        x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
        xdot = system.functions["dynamics"](x, u)
        drift = ca.substitute(xdot, u, ca.DM.zeros(m))
        h_all = system.functions["regular"](x) - ca.DM(self.margin)
        rows = []
        for j, label in enumerate(system.regular_labels()):
            h = [h_all[j]]
            degree = 0
            while True:
                rate = ca.jtimes(h[-1], x, xdot)
                degree += 1
                if ca.depends_on(rate, u):
                    h.append(rate)
                    break
                if degree >= self.max_degree:
                    raise ConfigurationError(
                        f"RegularityGuard: {label} of {type(system).__name__} does not depend on "
                        f"the input within {self.max_degree} time derivatives; it cannot be "
                        "guarded through the input"
                    )
                h.append(ca.jtimes(h[-1], x, drift))
            lam = self.gain
            cbf = sum(math.comb(degree, i) * lam ** (degree - i) * h[i] for i in range(degree + 1))
            rows.append(-cbf)
        return ca.Function("regularity_cbf", [u, x], [ca.vertcat(*rows)], ["u", "x"], ["c"])

    @property
    def size(self) -> int:
        """One inequality per regular quantity."""
        return int(self.margin.size)

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        """CBF values, shape ``(r, 1)``: negative where the input keeps the margins."""
        return self._cbf(Constraint.column(signal), Constraint.column(x))

    def state_limits(self, x: Any, t: Any) -> Any:
        """``epsilon_j - regular_j(x)``: the CBF keeps the margins only from where they hold."""
        return ca.DM(self.margin) - self.system.functions["regular"](Constraint.column(x))

    def state_limit_labels(self) -> tuple[str, ...]:
        """``RegularityGuard: <label> >= epsilon`` for each regular quantity."""
        return tuple(
            f"RegularityGuard: {label} >= {eps:g}"
            for label, eps in zip(self.system.regular_labels(), self.margin, strict=True)
        )

    def labels(self) -> tuple[str, ...]:
        """``RegularityGuard[<label>]`` for each regular quantity."""
        return tuple(f"RegularityGuard[{label}]" for label in self.system.regular_labels())

    def check_convex(self, dim: int | None = None, **kwargs: Any) -> None:
        """Affine in the input by construction: nothing to check.

        Parameters
        ----------
        dim : int, optional
            Ignored.
        **kwargs
            Ignored.
        """

    def __repr__(self) -> str:
        return (
            f"RegularityGuard({type(self.system).__name__}, margin={self.margin.tolist()}, "
            f"gain={self.gain:g})"
        )
