"""Reference implementations shared by several test modules (imported as plain modules: the
``tests`` folder is on ``pythonpath``, see ``pyproject.toml``).

- :func:`chain`: the integrator chain of order ``k`` in ``m`` axes, the simplest 0-flat plant.
- :func:`m10`: the input layer's box closed form (docs/theory.md M10), written out by hand in
  numpy so the AD-built law can be checked against it.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from flatctl.system import FlatSystem

__all__ = ["chain", "m10"]


def chain(k: int, m: int) -> FlatSystem:
    """The integrator chain of order ``k`` in ``m`` axes: ``z = x``, ``v = u`` (k = 1: xdot = u)."""

    class Chain(FlatSystem):
        states = tuple(f"q{i}_{j}" for i in range(k) for j in range(m))
        inputs = tuple(f"u{j}" for j in range(m))
        order = k

        def dynamics(self, x: Any, u: Any) -> Any:
            # x[m:] of a 1x1 symbol is 1x0 in CasADi, so k = 1 is spelled out
            return ca.vertcat(x[m:], u) if k > 1 else u

        def forward(self, x: Any, u: Any) -> tuple[Any, Any]:
            return x, u

        def reverse(self, z: Any, v: Any) -> tuple[Any, Any]:
            return z, v

    Chain.__name__ = f"Chain{k}x{m}"
    return Chain()


def m10(
    ub: np.ndarray,
    ur: np.ndarray,
    urdot: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    c: float,
    alpha: float,
    b: float,
    lodot: np.ndarray | None = None,
    hidot: np.ndarray | None = None,
    W: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The box closed form (docs/theory.md M10) with cost ``(ub - ur)^T W (ub - ur)``.

    Parameters
    ----------
    ub, ur, urdot : ndarray, shape (m,)
        Applied input, requested input and its total time derivative.
    lo, hi : ndarray, shape (m,)
        Box bounds at this time; ``lodot``, ``hidot`` their rates (default 0).
    c, alpha : float
        Barrier penalty ``c_u(t)`` and its exponential rate.
    b : float
        Input layer gain (1/s).
    W : ndarray, shape (m, m), optional
        Cost weight (default identity).

    Returns
    -------
    ubdot, sigma : ndarray, shape (m,)
    """
    W = np.eye(ub.size) if W is None else W
    lodot = np.zeros_like(ub) if lodot is None else lodot
    hidot = np.zeros_like(ub) if hidot is None else hidot
    sm, sp = ub - lo, hi - ub
    beta = -(1.0 / c) * (1.0 / sm - 1.0 / sp)
    sigma = 2.0 * W @ (ub - ur) + beta
    lam = 2.0 * W + np.diag((1.0 / c) * (1.0 / sm**2 + 1.0 / sp**2))
    dsigma = -alpha * beta - (1.0 / c) * (lodot / sm**2 + hidot / sp**2)
    return np.linalg.solve(lam, 2.0 * W @ urdot - dsigma - b * sigma), sigma


class TwoJointArm(FlatSystem):
    """Two uncoupled joints driven by torques through inertias, outputs in rad, inputs in N m."""

    states = ("q1", "q2", "q1d", "q2d")
    inputs = ("tau1", "tau2")
    outputs = ("q1", "q2")
    output_units = ("rad", "rad")
    input_units = ("N m", "N m")
    order = 2
    inertia = (0.5, 0.2)

    def dynamics(self, x: Any, u: Any) -> Any:
        return ca.vertcat(x[2], x[3], u[0] / self.inertia[0], u[1] / self.inertia[1])

    def forward(self, x: Any, u: Any) -> tuple[Any, Any]:
        return ca.vertcat(x[0], x[1], x[2], x[3]), ca.vertcat(
            u[0] / self.inertia[0], u[1] / self.inertia[1]
        )

    def reverse(self, z: Any, v: Any) -> tuple[Any, Any]:
        return z, ca.vertcat(self.inertia[0] * v[0], self.inertia[1] * v[1])
