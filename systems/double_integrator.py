"""The double integrator in ``m`` axes: the simplest 0-flat plant (theory §5).

Per axis ``pddot = u``; the flat output is the position, the flat order is ``k = 2``, and both
flatness maps are identities: ``z = x = (p, pdot)``, ``v = u``.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from flatctl.errors import ConfigurationError
from flatctl.system import FlatSystem

__all__ = ["DoubleIntegrator"]


def _as_casadi(a: Any) -> Any:
    """Pass CasADi values through; turn numbers and arrays into a ``DM`` column."""
    if isinstance(a, (ca.SX, ca.MX, ca.DM)):
        return a
    return ca.DM(np.asarray(a, dtype=float).reshape(-1))


class DoubleIntegrator(FlatSystem):
    """A point mass in ``dims`` axes driven by its acceleration.

    State ``x = (p_0, ..., p_{m-1}, v_0, ..., v_{m-1})`` (m, m/s), shape ``(2 m,)``, input
    ``u = (a_0, ..., a_{m-1})`` (m/s²), shape ``(m,)``, flat output ``y = p`` (m), ``k = 2``.

    Parameters
    ----------
    dims : int
        Number of axes ``m >= 1`` (default 2, a point in the plane).

    Raises
    ------
    ConfigurationError
        When ``dims`` is not a positive integer.

    Notes
    -----
    The state is ordered all positions first, then all velocities, so that ``z = phi(x) = x``
    literally and ``v = psi(x, u) = u`` (theory §0, §5). The maps are defined everywhere:
    :meth:`regular` is ``None``.

    Examples
    --------
    >>> from flatctl.systems import DoubleIntegrator
    >>> plant = DoubleIntegrator(dims=3)
    >>> plant.states
    ('p0', 'p1', 'p2', 'v0', 'v1', 'v2')
    >>> plant.verify()
    """

    order = 2

    def __init__(self, dims: int = 2) -> None:
        if isinstance(dims, bool) or not isinstance(dims, (int, np.integer)) or dims < 1:
            raise ConfigurationError(
                f"DoubleIntegrator: dims must be a positive integer, got {dims!r}"
            )
        self.dims = int(dims)
        # Instance attributes shadow FlatSystem's class attributes, which __init__ then checks.
        self.states = tuple(f"p{i}" for i in range(self.dims)) + tuple(
            f"v{i}" for i in range(self.dims)
        )
        self.inputs = tuple(f"a{i}" for i in range(self.dims))
        self.outputs = tuple(f"p{i}" for i in range(self.dims))
        super().__init__()

    def dynamics(self, x: Any, u: Any) -> Any:
        """Plant vector field ``xdot = (v, u)``.

        Parameters
        ----------
        x : casadi.SX, casadi.MX or array_like, shape (2 m,)
            State ``(p, v)`` (m, m/s).
        u : casadi.SX, casadi.MX or array_like, shape (m,)
            Acceleration (m/s²).

        Returns
        -------
        casadi expression, shape (2 m, 1)
            ``(pdot, vdot)`` (m/s, m/s²).
        """
        x, u = _as_casadi(x), _as_casadi(u)
        return ca.vertcat(x[self.dims :], u)

    def forward(self, x: Any, u: Any) -> tuple[Any, Any]:
        """Flat flag ``z = phi(x) = x``, ``v = u`` (theory §5).

        Parameters
        ----------
        x : casadi.SX, casadi.MX or array_like, shape (2 m,)
            State ``(p, v)`` (m, m/s).
        u : casadi.SX, casadi.MX or array_like, shape (m,)
            Acceleration (m/s²).

        Returns
        -------
        z : casadi expression, shape (2 m, 1)
            Flat state ``(y, ydot)`` (m, m/s).
        v : casadi expression, shape (m, 1)
            Flat input ``yddot`` (m/s²).
        """
        return _as_casadi(x), _as_casadi(u)

    def reverse(self, z: Any, v: Any) -> tuple[Any, Any]:
        """State and input from the flat flag: ``x = phi^-1(z) = z``, ``u = psi^-1(z, v) = v``.

        Parameters
        ----------
        z : casadi.SX, casadi.MX or array_like, shape (2 m,)
            Flat state ``(y, ydot)`` (m, m/s).
        v : casadi.SX, casadi.MX or array_like, shape (m,)
            Flat input ``yddot`` (m/s²).

        Returns
        -------
        x : casadi expression, shape (2 m, 1)
            State ``(p, v)`` (m, m/s).
        u : casadi expression, shape (m, 1)
            Acceleration (m/s²).
        """
        return _as_casadi(z), _as_casadi(v)

    def sample_flat(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Draw a flat flag for :meth:`verify`: standard normal entries (every flag is regular).

        Parameters
        ----------
        rng : numpy.random.Generator
            Source of randomness.

        Returns
        -------
        z : ndarray, shape (2 m,)
            Positions (m) and velocities (m/s).
        v : ndarray, shape (m,)
            Accelerations (m/s²).
        """
        return rng.normal(size=2 * self.dims), rng.normal(size=self.dims)

    def __repr__(self) -> str:
        return f"DoubleIntegrator(dims={self.dims})"
