"""Keep-out of moving obstacles: a disc or an ellipse with a known centre path, kept out through a
separating half-space whose normal comes from a known signal.

The set "outside a disc" is not convex, so the constraint the output layer sees is a half-space
tangent to (or beyond) the obstacle, turned towards a known signal ``p(t)`` (by default the robot's
reference): with the unit normal ``n(t) = (p(t) - o(t)) / ||p(t) - o(t)||``,

    ``f(y, t) = h(n(t)) - n(t)·(y - o(t)) <= 0``,

where ``h(n)`` is the obstacle's support function in direction ``n`` (``radius`` for a disc,
``||Q^T n||`` for an ellipse ``{o + Q w : ||w|| <= 1}``). ``f`` is affine in ``y`` at each ``t``
(convex, zero Hessian) and *exact*: every ``y`` with ``f < 0`` has
``n·(y - o) > h(n) >= n·(q - o)`` for every point ``q`` of the obstacle, so it lies outside.
The normal is undefined where ``p(t) = o(t)``: :meth:`validate` refuses a run on which the signal
comes within ``min_distance`` of the centre (:class:`~flatctl.errors.GeometryError` naming the
obstacle and the time).

``normal="position"`` is the other known signal, the robot's own position: then the half-space
is the tangent one at the robot's bearing, and its value at the robot is the true clearance
``radius - ||y - o(t)||`` (a disc; for an ellipse its scaled gauge), which is what this mode
returns. That function is not convex in ``y``; the exact output layer refuses it
(:class:`~flatctl.errors.NonConvexConstraintError`), and
:class:`~flatctl.layers.approximate.ApproximateOutputTVO` uses it with the frozen-normal
(Gauss-Newton, positive semi-definite) curvature, with which the target-system invariant holds
only approximately.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from flatctl.constraint import Constraint
from flatctl.errors import ConfigurationError, GeometryError, NonConvexConstraintError
from flatctl.timevarying import TimeLike, TimeVarying

__all__ = ["KeepOutDisc", "KeepOutEllipse"]

_MODES = ("reference", "position")


def _grid(name: str, t0: float, t_final: float, n: int) -> np.ndarray:
    if not (np.isfinite(t0) and np.isfinite(t_final) and t_final >= t0) or int(n) < 2:
        raise ConfigurationError(
            f"{name}.validate: need finite t0 <= t_final and n >= 2, got t0 = {t0}, "
            f"t_final = {t_final}, n = {n}"
        )
    return np.linspace(t0, t_final, int(n))


def closest_approach(grid: np.ndarray, gap: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest ``||gap||`` on each grid interval, ``gap`` linear in between (so a crossing between
    samples is found), and the time where it is reached.

    Parameters
    ----------
    grid : ndarray, shape (S,)
        Times (s).
    gap : ndarray, shape (2, S)
        A planar difference at those times (m).

    Returns
    -------
    (ndarray, ndarray), shapes (S - 1,)
        Distances (m) and times (s).
    """
    a, b = gap[:, :-1], gap[:, 1:]
    d = b - a
    dd = np.sum(d * d, axis=0)
    s = np.clip(-np.sum(a * d, axis=0) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    closest = a + s * d
    return np.linalg.norm(closest, axis=0), grid[:-1] + s * np.diff(grid)


class _KeepOut(Constraint):
    """Shared machinery: centre path, the known signal the normal points to, validation."""

    kind = "obstacle"

    def _init_common(
        self, center: Any, towards: Any, normal: str, name: str, min_distance: float
    ) -> None:
        cls = type(self).__name__
        self.center = self.parameter(center, f"{cls}.center")
        if self.center.size != 2:
            raise ConfigurationError(
                f"{cls} {name!r}: center must be a planar point (2 entries), got size "
                f"{self.center.size}"
            )
        if normal not in _MODES:
            raise ConfigurationError(
                f"{cls} {name!r}: normal must be one of {_MODES}, got {normal!r}"
            )
        self.normal = normal
        if normal == "reference":
            if towards is None:
                raise ConfigurationError(
                    f"{cls} {name!r}: normal='reference' needs the signal the normal points to "
                    "(towards=the robot's reference, or a callable of t)"
                )
            self.towards = self.parameter(towards, f"{cls}.towards")
            if self.towards.size != 2:
                raise ConfigurationError(
                    f"{cls} {name!r}: towards must give 2 entries, got {self.towards.size}"
                )
        else:
            self.towards = None
        if not (np.isfinite(min_distance) and min_distance > 0):
            raise ConfigurationError(
                f"{cls} {name!r}: min_distance must be positive, got {min_distance}"
            )
        self.min_distance = float(min_distance)
        self.name = str(name)
        self.dim = 2

    # -------------------------------------------------------------- geometry
    @property
    def convex(self) -> bool:
        """True for the half-space (``normal="reference"``); the position mode is not convex."""
        return self.normal == "reference"

    @property
    def size(self) -> int:
        """One inequality."""
        return 1

    def unit_normal(self, t: Any) -> Any:
        """``n(t) = (p(t) - o(t)) / ||p(t) - o(t)||``, shape (2, 1) (reference mode)."""
        d = self.towards(t) - self.center(t)
        return d / ca.sqrt(ca.sumsqr(d))

    def support(self, n: Any, t: Any) -> Any:  # pragma: no cover - interface
        raise NotImplementedError

    def gauge_clearance(self, y: Any, t: Any) -> Any:  # pragma: no cover - interface
        raise NotImplementedError

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        """``h(n(t)) - n(t)·(y - o(t))`` (reference mode) or the true clearance's negative
        (position mode), shape ``(1, 1)`` (m); see :meth:`Constraint.evaluate`."""
        if self.normal == "position":
            return -self.gauge_clearance(signal, t)
        n = self.unit_normal(t)
        return self.support(n, t) - ca.dot(n, signal - self.center(t))

    def clearance(self, y: Any, times: Any) -> np.ndarray:
        """Distance from the obstacle's boundary, positive outside (m), at numeric samples.

        Parameters
        ----------
        y : array_like, shape (N, 2)
            Positions (m).
        times : array_like, shape (N,)
            Times (s).

        Returns
        -------
        numpy.ndarray, shape (N,)
            For a disc the exact ``||y - o|| - radius``; for an ellipse the clearance of its
            gauge scaled by its smaller semi-axis (zero on the boundary, positive outside).
        """
        ys, ts = ca.SX.sym("y", 2), ca.SX.sym("t")
        f = ca.Function("clearance", [ys, ts], [self.gauge_clearance(ys, ts)])
        y = np.asarray(y, float).reshape(-1, 2)
        return np.asarray(f.map(y.shape[0])(y.T, np.asarray(times, float)[None, :])).reshape(-1)

    def check_convex(self, dim: int | None = None, **options: Any) -> None:
        """The half-space is affine (only the size is checked); the position mode is refused.

        Raises
        ------
        NonConvexConstraintError
            ``normal="position"``: the true clearance is not convex in ``y``.
        """
        self.check_dimension(self.dim if dim is None else dim)
        if self.normal == "position":
            raise NonConvexConstraintError(
                f"{self.labels()[0]} with normal='position' is the true clearance, not convex in "
                "y; use normal='reference' (an exact half-space) or the approximate output layer "
                "flatctl.layers.ApproximateOutputTVO"
            )

    def validate(self, t_final: float, n: int = 201, t0: float = 0.0) -> None:
        """Check the geometry on ``n`` times in ``[t0, t_final]`` (s): finite parameters and, in
        reference mode, the signal at least ``min_distance`` from the centre.

        Parameters
        ----------
        t_final : float
            End of the checked interval (s).
        n : int
            Number of grid times (the closest approach between them is found too).
        t0 : float
            Start of the checked interval (s).

        Raises
        ------
        GeometryError
            Naming the obstacle, the first bad time and the distance.
        """
        grid = _grid(type(self).__name__, t0, t_final, n)
        tau = ca.SX.sym("t")
        towards = self.towards(tau) if self.towards is not None else self.center(tau)
        f = ca.Function("keep_out_parameters", [tau], [ca.SX(self.center(tau)), ca.SX(towards)])
        c, p = (np.asarray(v, float) for v in f.map(grid.size)(grid.reshape(1, -1)))
        self._validate_shape(grid)
        if not (np.isfinite(c).all() and np.isfinite(p).all()):
            j = int(np.argmax(~(np.isfinite(c).all(axis=0) & np.isfinite(p).all(axis=0))))
            raise GeometryError(
                f"{self.labels()[0]}: the centre or the normal's signal is not finite at "
                f"t = {grid[j]:.6g} s"
            )
        if self.normal != "reference":
            return
        dist, when = closest_approach(grid, p - c)
        if np.any(dist < self.min_distance):
            j = int(np.argmax(dist < self.min_distance))
            raise GeometryError(
                f"{self.labels()[0]}: the reference passes {dist[j]:.3g} m from the obstacle's "
                f"centre at t = {when[j]:.4g} s (the separating normal is undefined below "
                f"min_distance = {self.min_distance:g} m); move the reference off the centre"
            )

    def _validate_shape(self, grid: np.ndarray) -> None:
        """Subclass checks of the shape parameters over ``grid``."""

    def labels(self) -> tuple[str, ...]:
        """``("<Class>[<name>]",)``: the obstacle named in results and errors."""
        return (f"{type(self).__name__}[{self.name}]",)


class KeepOutDisc(_KeepOut):
    """Keep a planar flat output out of a moving disc of centre ``o(t)`` and radius ``r(t)``.

    Parameters
    ----------
    center : array_like or callable
        Centre path ``o(t)`` (m), shape ``(2,)``: constant or a callable of the CasADi time
        symbol (it must be as smooth in time as the flat order needs).
    radius : float or callable
        Radius ``r(t) > 0`` (m).
    towards : Reference, array_like or callable, optional
        The known signal ``p(t)`` the normal points to (m), shape ``(2,)``: normally the robot's
        reference. Needed for ``normal="reference"``.
    normal : {"reference", "position"}
        ``"reference"`` (default): the exact half-space ``r - n(t)·(y - o) <= 0``,
        ``n = (p - o)/||p - o||``. ``"position"``: the normal towards the robot's own position,
        i.e. the true clearance ``r - ||y - o|| <= 0`` (not convex: approximate layer only).
    name : str
        The obstacle's name in labels and errors.
    min_distance : float
        Smallest accepted ``||p(t) - o(t)||`` (m), default 1e-3.

    Raises
    ------
    ConfigurationError
        A centre that is not planar, a non-positive radius, an unknown mode, a missing ``towards``.

    Examples
    --------
    >>> disc = KeepOutDisc(center=lambda t: [t - 1.0, 0.0], radius=0.5, towards=[0.0, 2.0])
    >>> round(float(disc([0.0, 1.0], 1.0)), 6)
    -0.5
    """

    def __init__(
        self,
        center: TimeLike | TimeVarying,
        radius: TimeLike | TimeVarying,
        towards: Any = None,
        *,
        normal: str = "reference",
        name: str = "disc",
        min_distance: float = 1e-3,
    ) -> None:
        self._init_common(center, towards, normal, name, min_distance)
        self.radius = self.parameter(radius, "KeepOutDisc.radius")
        if self.radius.size != 1:
            raise ConfigurationError(
                f"KeepOutDisc {name!r}: radius must be a scalar, got size {self.radius.size}"
            )
        if self.radius.is_constant and not self.radius.numeric(0.0)[0] > 0:
            raise ConfigurationError(
                f"KeepOutDisc {name!r}: radius must be positive, got "
                f"{self.radius.numeric(0.0)[0]:g}"
            )

    def support(self, n: Any, t: Any) -> Any:
        """The disc's support function: its radius (m).

        Parameters
        ----------
        n : casadi.SX, shape (2, 1)
            Unit normal.
        t : casadi.SX
            Time (s).
        """
        return self.radius(t)

    def gauge_clearance(self, y: Any, t: Any) -> Any:
        """``||y - o(t)|| - r(t)`` (m).

        Parameters
        ----------
        y : casadi.SX, shape (2, 1)
            Position (m).
        t : casadi.SX
            Time (s).
        """
        return ca.sqrt(ca.sumsqr(y - self.center(t))) - self.radius(t)

    def _validate_shape(self, grid: np.ndarray) -> None:
        tau = ca.SX.sym("t")
        f = ca.Function("radius", [tau], [ca.SX(self.radius(tau))])
        r = np.asarray(f.map(grid.size)(grid.reshape(1, -1)), float).reshape(-1)
        if not np.all(np.isfinite(r) & (r > 0)):
            j = int(np.argmax(~(np.isfinite(r) & (r > 0))))
            raise GeometryError(
                f"{self.labels()[0]}: radius {r[j]:.6g} m at t = {grid[j]:.6g} s must be positive"
            )

    def __repr__(self) -> str:
        return f"KeepOutDisc(name={self.name!r}, normal={self.normal!r})"


class KeepOutEllipse(_KeepOut):
    """Keep a planar flat output out of a moving ellipse ``{o(t) + Q w : ||w|| <= 1}``,
    ``Q = R(angle) diag(a, b)``.

    Parameters
    ----------
    center : array_like or callable
        Centre path ``o(t)`` (m), shape ``(2,)``.
    semi_axes : (float, float)
        Semi-axes ``(a, b) > 0`` (m), along the ellipse's own x and y.
    angle : float
        Orientation of the ellipse's x axis (rad), constant.
    towards, normal, name, min_distance
        As :class:`KeepOutDisc`; the half-space is ``||Q^T n|| - n·(y - o) <= 0``.

    Examples
    --------
    >>> e = KeepOutEllipse(center=[0.0, 0.0], semi_axes=(2.0, 1.0), towards=[0.0, 3.0])
    >>> round(float(e([0.0, 3.0], 0.0)), 6)
    -2.0
    """

    def __init__(
        self,
        center: TimeLike | TimeVarying,
        semi_axes: Any,
        angle: float = 0.0,
        towards: Any = None,
        *,
        normal: str = "reference",
        name: str = "ellipse",
        min_distance: float = 1e-3,
    ) -> None:
        self._init_common(center, towards, normal, name, min_distance)
        axes = np.asarray(semi_axes, float).reshape(-1)
        if axes.size != 2 or not np.all(np.isfinite(axes) & (axes > 0)):
            raise ConfigurationError(
                f"KeepOutEllipse {name!r}: semi_axes must be two positive numbers, got "
                f"{axes.tolist()}"
            )
        if not np.isfinite(angle):
            raise ConfigurationError(f"KeepOutEllipse {name!r}: angle must be finite")
        self.semi_axes, self.angle = axes, float(angle)

    def _shape(self) -> np.ndarray:
        c, s = np.cos(self.angle), np.sin(self.angle)
        return np.array([[c, -s], [s, c]]) @ np.diag(self.semi_axes)

    def support(self, n: Any, t: Any) -> Any:
        """``||Q^T n||`` (m).

        Parameters
        ----------
        n : casadi.SX, shape (2, 1)
            Unit normal.
        t : casadi.SX
            Time (s).
        """
        return ca.sqrt(ca.sumsqr(ca.mtimes(ca.DM(self._shape().T), n)))

    def gauge_clearance(self, y: Any, t: Any) -> Any:
        """``min(a, b) (||Q^-1 (y - o)|| - 1)`` (m): zero on the boundary, positive outside.

        Parameters
        ----------
        y : casadi.SX, shape (2, 1)
            Position (m).
        t : casadi.SX
            Time (s).
        """
        w = ca.mtimes(ca.DM(np.linalg.inv(self._shape())), y - self.center(t))
        return float(self.semi_axes.min()) * (ca.sqrt(ca.sumsqr(w)) - 1.0)

    def __repr__(self) -> str:
        return f"KeepOutEllipse(name={self.name!r}, semi_axes={self.semi_axes.tolist()})"
