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

With ``braking = kappa`` and the input boxes, a quantity of relative degree 2 is guarded by its
distance to stop instead: with ``hddot = a(x) + b^T u`` (``b`` constant) and ``A(x, t) = kappa (a
+ sum_j max(b_j lo_j, b_j hi_j))`` the largest recovery the box gives, a share ``kappa`` of it,

``h_b = h - p(-hdot)^2 / (2 A)``, ``p(w) = (w + sqrt(w^2 + delta^2)) / 2 >= max(w, 0)``,

and ``c = -(hdot_b + lam h_b) <= 0`` (relative degree 1 in ``u``). Where ``h_b >= 0`` the box
holds an input with ``c <= 0`` (the full recovery ``hddot = A / kappa``), so the guard and the box
never leave the input layer an empty set while the quantity can still be stopped, where the
exponential CBF lets ``h`` fall faster than the box can arrest (the quadrotor's thrust falling at
10-13 N/s near its margin: docs/tuning.md).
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
    braking : float, optional
        ``kappa`` in (0, 1]: guard the quantities of relative degree 2 by their distance to stop
        under the input boxes (module docstring); default None: the exponential CBF.
    boxes : sequence of (TimeVarying, TimeVarying)
        The input boxes' ``(lower, upper)`` (their :meth:`~flatctl.constraint.Constraint.bounds`),
        needed with ``braking``.
    smoothing : float, optional
        ``delta`` of the smooth positive part (units of ``hdot``). Default (None): a tenth of
        ``sqrt(2 A epsilon)``, the rate whose distance to stop is the margin (0.34 N/s for the
        bundled quadrotor); much smaller makes the closed loop all but kinked where ``hdot``
        crosses 0, and an explicit integrator's error no longer falls with its tolerance.

    Raises
    ------
    ConfigurationError
        A system without ``regular``, a margin of the wrong size or not positive, a gain not
        positive, or a regular quantity whose relative degree exceeds ``max_degree`` (the input
        never reaches it); with ``braking``: ``kappa`` outside (0, 1], no box, or a quantity of
        relative degree 2 whose input gain ``b`` depends on the state.
    """

    uses_state = True

    def __init__(
        self,
        system: Any,
        margin: Any,
        gain: float = 5.0,
        max_degree: int | None = None,
        braking: float | None = None,
        boxes: Any = (),
        smoothing: float | None = None,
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
        if braking is not None:
            braking = float(braking)
            if not (0 < braking <= 1):
                raise ConfigurationError(
                    f"RegularityGuard: braking must be in (0, 1] (a share of the box's recovery), "
                    f"got {braking}"
                )
            if not boxes:
                raise ConfigurationError(
                    "RegularityGuard: braking needs the input boxes (no Box among the input "
                    "constraints)"
                )
        self.braking, self.boxes = braking, tuple(boxes)
        self.smoothing = None if smoothing is None else float(smoothing)
        self.dim = system.n_inputs
        self.max_degree = int(max_degree or system.order)
        self._cbf = self._build()

    def _build(self) -> ca.Function:
        system = self.system
        n, m = system.n_states, system.n_inputs
        x, u, t = ca.SX.sym("x", n), ca.SX.sym("u", m), ca.SX.sym("t")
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
            if self.braking is not None and degree == 2:
                rows.append(-self._braking_cbf(h, x, u, t, xdot, label, self.margin[j]))
                continue
            cbf = sum(math.comb(degree, i) * lam ** (degree - i) * h[i] for i in range(degree + 1))
            rows.append(-cbf)
        return ca.Function("regularity_cbf", [u, x, t], [ca.vertcat(*rows)], ["u", "x", "t"], ["c"])

    def _braking_cbf(
        self, h: list, x: Any, u: Any, t: Any, xdot: Any, label: str, margin: float
    ) -> Any:
        """``hdot_b + lam h_b`` of the distance to stop under the boxes (module docstring)."""
        m = self.system.n_inputs
        hddot = h[2]
        b = ca.jacobian(hddot, u).T  # (m, 1)
        if ca.depends_on(b, ca.vertcat(x, t)):
            raise ConfigurationError(
                f"RegularityGuard: braking needs {label}'s second derivative to have an input gain "
                f"independent of the state; {type(self.system).__name__}'s does not"
            )
        a = ca.substitute(hddot, u, ca.DM.zeros(m))
        gains = np.asarray(ca.evalf(b), float).reshape(-1)
        recovery = a
        for j in range(m):
            if gains[j] == 0:
                continue
            ends = (
                [upper(t)[j] for _, upper in self.boxes]
                if gains[j] > 0
                else [lower(t)[j] for lower, _ in self.boxes]
            )
            best = ends[0]
            for e in ends[1:]:  # the tightest box
                best = ca.fmin(best, e) if gains[j] > 0 else ca.fmax(best, e)
            recovery = recovery + gains[j] * best
        A = self.braking * recovery
        w = -h[1]
        delta = self.smoothing
        if delta is None:
            delta = 0.1 * ca.sqrt(2 * ca.fmax(A, 0) * margin)
        p = (w + ca.sqrt(w**2 + delta**2)) / 2
        h_b = h[0] - p**2 / (2 * A)
        # hdot_b along xdot = f + g u and t: affine in u (h_b has relative degree 1 in u).
        hdot_b = ca.jtimes(h_b, ca.vertcat(x, t), ca.vertcat(xdot, 1))
        return hdot_b + self.gain * h_b

    @property
    def size(self) -> int:
        """One inequality per regular quantity."""
        return int(self.margin.size)

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        """CBF values, shape ``(r, 1)``: negative where the input keeps the margins."""
        return self._cbf(Constraint.column(signal), Constraint.column(x), t)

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
        braking = "" if self.braking is None else f", braking={self.braking:g}"
        return (
            f"RegularityGuard({type(self.system).__name__}, margin={self.margin.tolist()}, "
            f"gain={self.gain:g}{braking})"
        )
