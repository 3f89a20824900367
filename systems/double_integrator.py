"""The double integrator in ``m`` axes: the simplest 0-flat plant (theory §5).

Per axis ``pddot = u``; the flat output is the position, the flat order is ``k = 2``, and both
flatness maps are identities: ``z = x = (p, pdot)``, ``v = u``.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from flatctl.constraints.halfspace import HalfSpace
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
        self.output_units = ("m",) * self.dims
        self.input_units = ("m/s^2",) * self.dims
        self.planar_position = self.dims == 2  # a point in the plane; otherwise time series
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

    @classmethod
    def campaign_draw(cls, rng: np.random.Generator, t_final: float) -> Any:
        """This plug-in's part of a generated campaign scenario (``flatctl campaign``).

        ``1..3`` axes, a cubic (80 %) or quintic reference, a start on the reference or near it,
        and (85 %) an input box of 0.5 to 8 m/s² per axis.

        Parameters
        ----------
        rng : numpy.random.Generator
            The run's generator (``default_rng([seed, index])``).
        t_final : float
            Run length (s).

        Returns
        -------
        flatctl.scenario.draws.CampaignDraw
        """
        from flatctl.scenario.draws import CampaignDraw, derivatives, draw_box, draw_reference

        dims = int(rng.integers(1, 4))
        system = cls(dims=dims)
        start = rng.normal(size=dims)
        degree = 3 if rng.random() < 0.8 else 5
        ref = draw_reference(rng, dims, start, degree, t_final, (0.2, 1.5))
        r0, r1 = (d[0] for d in derivatives(ref, 1, np.array([0.0])))
        p0 = r0 + (rng.normal(scale=0.1, size=dims) if rng.random() < 0.5 else 0.0)
        v0 = r1 + (rng.normal(scale=0.2, size=dims) if rng.random() < 0.5 else 0.0)
        inputs, desc = [], {"dims": dims, "degree": degree}
        if rng.random() < 0.85:
            box, desc["box"] = draw_box(rng, [(0.5, 8.0)] * dims)
            inputs.append(box)
        return CampaignDraw(system, np.r_[p0, v0], ref, inputs, desc)

    def infeasibility_certificate(
        self,
        x0: Any,
        t_final: float,
        output_constraints: Any,
        input_constraints: Any,
        dt: float = 1e-3,
    ) -> str | None:
        """Prove, when it is cheap, that no admissible input keeps a half-space: full braking.

        For a half-space ``g = n . p + b(t) <= 0`` (a :class:`~flatctl.constraints.HalfSpace`)
        and input boxes ``lower(t) <= u <= upper(t)`` (constraints whose
        :meth:`~flatctl.constraint.Constraint.bounds` are a box), every admissible run has
        ``n . u(t) >= a(t) = sum_i min(n_i lower_i, n_i upper_i)``, hence

        ``g(t) >= g_min(t) = n . (p0 + v0 t) + b(t) + int_0^t int_0^s a(r) dr ds``.

        If ``g_min(t) >= 0`` at some ``t <= t_final`` the wall is reached whatever the input: the
        problem is infeasible (for a strict barrier method and for any other controller).

        Parameters
        ----------
        x0 : array_like, shape (2 m,)
            Start ``(p, v)`` (m, m/s).
        t_final : float
            Run length (s).
        output_constraints, input_constraints : sequence of Constraint
            The problem's constraints; others than half-spaces and boxes are ignored (a
            certificate from a subset of the constraints holds for all of them).
        dt : float
            Grid of the double integral (s).

        Returns
        -------
        str or None
            The reason (which half-space, when, by how much), or ``None`` when not proven.
        """
        boxes = [c.bounds() for c in input_constraints if c.bounds() is not None]
        walls = [c for c in output_constraints if isinstance(c, HalfSpace)]
        if not boxes or not walls:
            return None
        m = self.dims
        x0 = np.asarray(x0, float).reshape(-1)
        p0, v0 = x0[:m], x0[m:]
        t = np.linspace(0.0, t_final, round(t_final / dt) + 1)
        lower = np.max([lo.on_grid(t).T for lo, _ in boxes], axis=0)  # (N, m)
        upper = np.min([hi.on_grid(t).T for _, hi in boxes], axis=0)
        for j, wall in enumerate(walls):
            n = np.asarray(wall.normal, float).reshape(-1)
            a = np.sum(np.minimum(n * lower, n * upper), axis=1)
            velocity = np.concatenate([[0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * np.diff(t))])
            drift = np.concatenate(
                [[0.0], np.cumsum(0.5 * (velocity[1:] + velocity[:-1]) * np.diff(t))]
            )
            offset = wall.offset.on_grid(t)[0]
            g_min = n @ p0 + (n @ v0) * t + offset + drift
            hit = np.flatnonzero(g_min >= 1e-9)
            if hit.size:
                k = int(hit[0])
                return (
                    f"output constraint {j} ({wall!r}) is reached at t = {t[k]:.3f} s under full "
                    f"braking (g >= {g_min[k]:.3g} whatever the input)"
                )
        return None

    def __repr__(self) -> str:
        return f"DoubleIntegrator(dims={self.dims})"
