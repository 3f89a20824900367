"""Spline references with exact symbolic time derivatives (theory §2, smoothness)."""

from __future__ import annotations

import itertools
from typing import Any

import casadi as ca
import numpy as np
from scipy.interpolate import BSpline, CubicSpline, PPoly, make_interp_spline

from ..configurable import Configurable, real
from ..errors import ConfigurationError

__all__ = [
    "BentLineReference",
    "CircleReference",
    "ConstantReference",
    "Reference",
    "SplineReference",
]


_OPAQUE = itertools.count(1)  # never 0: x + 0 is simplified to x


class Opaque:
    """Numbers kept out of CasADi's value-dependent simplifications: at a time symbol ``t``,
    number ``i`` is the node ``fmin(v_i, inf + floor(t) + n_i)``, equal to ``v_i`` at every
    finite ``t``, with a zero derivative (``floor``'s).

    CasADi simplifies as it builds: an exact 0, 1 or -1 multiplied in is dropped or turned into
    a negation, and common-subexpression elimination merges equal numbers, so two expressions
    that differ only in their numbers can differ in their operations. These nodes take part in
    no such simplification, and ``n_i`` (a count fixed when the numbers are made, different for
    every number in the process) keeps equal numbers of different owners apart, while one
    owner's calls at the same ``t`` stay alike (merged). Expressions built on them have the same
    operations for any values: what lets closed loops that differ only in these numbers share
    one compiled library (:mod:`flatctl.engine.lifted`).

    Parameters
    ----------
    values : sequence of float
        The numbers.
    """

    def __init__(self, values: Any) -> None:
        self.values = [float(v) for v in values]
        self.ids = [float(next(_OPAQUE)) for _ in self.values]

    def __call__(self, t: Any) -> list[Any]:
        """The numbers at time ``t``: nodes at a CasADi SX time, the values at a number."""
        if not isinstance(t, ca.SX):
            return list(self.values)
        ceiling = ca.inf + ca.floor(t)
        return [ca.fmin(v, ceiling + n) for v, n in zip(self.values, self.ids, strict=True)]


class Reference(Configurable):
    """A reference signal ``r(t)``, shape ``(m, 1)``, with a known smoothness in time.

    Attributes
    ----------
    dim : int
        Size ``m``.
    smoothness : int or float
        ``r`` is ``C^smoothness`` in time (``inf`` for a constant). A subclass must declare it:
        an output layer of flat order ``k`` needs ``C^k`` and refuses a reference that does not
        say (:class:`~flatctl.errors.ReferenceSmoothnessError`).
    """

    dim: int = 0
    smoothness: float | None = None

    def __call__(self, t: Any) -> Any:  # pragma: no cover - interface
        raise NotImplementedError

    @property
    def end_time(self) -> float | None:
        """Time (s) of the last knot, past which the reference is extrapolated; ``None`` (the
        default) for a reference defined at every time."""
        return None

    def numeric(self, times: np.ndarray) -> np.ndarray:
        """Values at numeric times.

        Parameters
        ----------
        times : array_like, shape (N,)
            Times (s).

        Returns
        -------
        numpy.ndarray, shape (N, m)
            ``r(times[k])`` in row ``k``.
        """
        t = ca.SX.sym("t")
        f = ca.Function("reference", [t], [self(t)])
        return np.asarray(f.map(len(times))(np.asarray(times, float).reshape(1, -1))).T


class ConstantReference(Reference):
    """A constant set point, shape ``(m,)``; infinitely smooth.

    Parameters
    ----------
    value : float or array_like, shape (m,)
        The set point (units of the flat output); flattened, so a scalar gives ``m = 1``.

    Raises
    ------
    ConfigurationError
        If an entry is not finite.
    """

    smoothness = float("inf")

    def __init__(self, value: Any) -> None:
        self.value = np.asarray(value, dtype=float).reshape(-1)
        if not np.all(np.isfinite(self.value)):
            raise ConfigurationError(f"ConstantReference: value must be finite, got {self.value}")
        self.dim = self.value.size

    def __call__(self, t: Any) -> Any:
        return ca.DM(self.value)


class CircleReference(Reference):
    """``r(t) = c + R (cos(w t + phi), sin(w t + phi))``: exact in ``t`` at any run length.

    A spline through way-points over a long run needs many knots, and its symbolic form grows
    with them (``pw_const`` is linear in the knot count); a circle stays one expression, so a run
    of 500 s costs per second what a run of 5 s does.

    Parameters
    ----------
    center : array_like, shape (2,)
        Centre ``c`` (units of the flat output, e.g. m).
    radius : float
        Radius ``R`` (units of the flat output), > 0.
    rate : float
        Angular rate ``w`` (rad/s); the speed along the circle is ``R |w|``.
    phase : float
        Angle ``phi`` at ``t = 0`` (rad).

    Raises
    ------
    ConfigurationError
        A non-finite parameter or a radius that is not positive.

    Examples
    --------
    >>> import flatctl as fc
    >>> ref = fc.CircleReference((0.0, 0.0), 2.0, 0.5, 0.0)
    >>> ref.numeric([0.0]).round(6).tolist()
    [[2.0, 0.0]]
    """

    smoothness = float("inf")

    def __init__(self, center: Any, radius: float, rate: float, phase: float = 0.0) -> None:
        self.center = np.asarray(center, dtype=float).reshape(-1)
        self.radius, self.rate, self.phase = float(radius), float(rate), float(phase)
        values = [*self.center, self.radius, self.rate, self.phase]
        if self.center.size != 2 or not np.all(np.isfinite(values)) or not self.radius > 0:
            raise ConfigurationError(
                "CircleReference: needs a centre of 2 finite entries, a finite radius > 0 and a "
                f"finite rate and phase; got center={self.center.tolist()}, radius={radius}, "
                f"rate={rate}, phase={phase}"
            )
        self.dim = 2

    def __call__(self, t: Any) -> Any:
        a = self.rate * t + self.phase
        return ca.vertcat(
            self.center[0] + self.radius * ca.cos(a), self.center[1] + self.radius * ca.sin(a)
        )


def _planar_point(name: str, value: Any) -> np.ndarray:
    """A :class:`BentLineReference`'s end point as a finite array of shape (2,), or a
    :class:`~flatctl.errors.ConfigurationError` naming the parameter and the value."""
    try:
        point = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        point = None
    if point is None or point.size != 2 or not np.all(np.isfinite(point)):
        raise ConfigurationError(
            f"BentLineReference: {name} must be 2 finite numbers (a planar point), got {value!r}"
        )
    return point


class BentLineReference(Reference):
    """From ``start`` to ``goal`` in ``duration`` at constant progress, bent sideways:
    ``r(t) = a + s (b - a) + bend sin(pi s) e``, ``s = min(t / duration, 1)``, ``e`` the unit
    vector to the right of ``b - a``; held at ``b`` after ``duration`` (before 0 the same formula
    goes on, so that ``t = 0``, where runs start, is no kink).

    One closed-form expression: a few operations per evaluation and per time derivative, where a
    spline through its samples costs a piecewise-constant lookup per coefficient (linear in the
    knot count) and a jump of its third derivative at every knot (where CVODES restarts its
    order). Infinitely smooth on ``[0, duration]``; at the ends the hold is only ``C^0`` (as a
    :class:`SplineReference`'s past its last knot), so a run should end by ``duration``.

    Parameters
    ----------
    start, goal : array_like, shape (2,)
        End points ``a``, ``b`` (units of the flat output, e.g. m), distinct.
    duration : float
        Time of the motion (s), > 0.
    bend : float
        Largest sideways offset at mid-path (units of the flat output); positive to the right
        of the direction of travel.

    Raises
    ------
    ConfigurationError
        On construction or assignment: a non-numeric or non-finite value, a non-positive
        duration, a non-planar end point or equal end points (naming the parameter and the
        value).

    Examples
    --------
    >>> import flatctl as fc
    >>> ref = fc.BentLineReference([0.0, 0.0], [2.0, 0.0], 4.0, bend=0.5)
    >>> (ref.numeric([0.0, 2.0, 4.0, 9.0]).round(6) + 0.0).tolist()
    [[0.0, 0.0], [1.0, -0.5], [2.0, 0.0], [2.0, 0.0]]
    """

    smoothness = float("inf")

    def __init__(self, start: Any, goal: Any, duration: float, bend: float = 0.0) -> None:
        a, b = _planar_point("start", start), _planar_point("goal", goal)
        duration = real("BentLineReference", "duration", duration)
        bend = real("BentLineReference", "bend", bend)
        if not (np.isfinite(duration) and duration > 0):
            raise ConfigurationError(
                f"BentLineReference: duration must be > 0 and finite (s), got {duration}"
            )
        if not np.isfinite(bend):
            raise ConfigurationError(f"BentLineReference: bend must be finite, got {bend}")
        length = float(np.linalg.norm(b - a))
        if not length > 0:
            raise ConfigurationError(
                f"BentLineReference: goal must differ from start, both are {a.tolist()}"
            )
        self.start, self.goal = a, b
        self.duration, self.bend = duration, bend
        d = b - a
        self.right = np.array([d[1], -d[0]]) / length
        self.dim = 2
        self._numbers = Opaque([*a, *(b - a), *(self.bend * self.right)])

    @property
    def end_time(self) -> float:
        """``duration`` (s): past it the reference holds ``goal``."""
        return self.duration

    def __call__(self, t: Any) -> Any:
        """Value ``r(t)``, shape ``(2, 1)`` (numbers or CasADi symbols); exact under AD.

        Its numbers enter as :class:`Opaque` nodes, so the expression's operations are the same
        for every start, goal and bend (a path along an axis has exact zeros and ones, which
        CasADi would otherwise simplify away): the closed loops of robots that differ only in
        their paths then share one compiled library (:mod:`flatctl.engine.lifted`).
        """
        # the duration stays a plain number: references of one duration share their progress s
        a0, a1, d0, d1, w0, w1 = self._numbers(t)
        # no clip at 0: a run starts at t = 0, where a kink would spoil the derivatives
        s = ca.fmin(t / self.duration, 1.0)
        side = ca.sin(np.pi * s)
        return ca.vertcat(a0 + s * d0 + side * w0, a1 + s * d1 + side * w1)

    def __repr__(self) -> str:
        return (
            f"BentLineReference(start={self.start.tolist()}, goal={self.goal.tolist()}, "
            f"duration={self.duration:g}, bend={self.bend:g})"
        )


class SplineReference(Reference):
    """Interpolating spline through way-points, as an exact symbolic piecewise polynomial of ``t``.

    The spline is built by scipy (``CubicSpline``, not-a-knot, for degree 3;
    ``make_interp_spline`` for degrees 5 and 7, not-a-knot as well unless ``bc_type`` is given) and
    converted to a :class:`scipy.interpolate.PPoly`. Its symbolic form uses ``casadi.pw_const`` for
    the piecewise-constant coefficients, so every time derivative by AD is the exact polynomial
    derivative. Outside ``[times[0], times[-1]]`` the reference holds the end value (its
    derivatives are then zero, so the hold is only ``C^0``; a run should end by the last knot or
    tolerate that jump).

    Parameters
    ----------
    times : array_like, shape (N,)
        Strictly increasing knot times (s), ``N >= degree + 1``.
    points : array_like, shape (N, m) or (N,)
        Way-points (units of the flat output).
    degree : {3, 5, 7}
        Polynomial degree; the spline is ``C^(degree - 1)``.
    bc_type : optional
        Boundary conditions passed to scipy.

    Raises
    ------
    ConfigurationError
        Non-increasing or non-finite times, wrong shapes, too few points.
    """

    def __init__(self, times: Any, points: Any, degree: int = 3, bc_type: Any = None) -> None:
        times = np.asarray(times, dtype=float).reshape(-1)
        points = np.asarray(points, dtype=float)
        if points.ndim == 1:
            points = points[:, None]
        if degree not in (3, 5, 7):
            raise ConfigurationError(f"SplineReference: degree must be 3, 5 or 7, got {degree}")
        if points.ndim != 2 or points.shape[0] != times.size:
            raise ConfigurationError(
                f"SplineReference: points must have shape ({times.size}, m), got {points.shape}"
            )
        if times.size < degree + 1:
            raise ConfigurationError(
                f"SplineReference: degree {degree} needs at least {degree + 1} points, "
                f"got {times.size}"
            )
        if not (np.all(np.isfinite(times)) and np.all(np.isfinite(points))):
            raise ConfigurationError("SplineReference: times and points must be finite")
        if np.any(np.diff(times) <= 0):
            i = int(np.argmax(np.diff(times) <= 0))
            raise ConfigurationError(
                f"SplineReference: times must be strictly increasing; times[{i}] = {times[i]} "
                f">= times[{i + 1}] = {times[i + 1]}"
            )
        self.times, self.points, self.degree = times, points, int(degree)
        self.dim = points.shape[1]
        self.smoothness = self.degree - 1
        if degree == 3:
            spline = CubicSpline(
                times, points, bc_type="not-a-knot" if bc_type is None else bc_type
            )
            self.scipy_spline: Any = spline
            self.ppoly = PPoly(spline.c, spline.x)
        else:
            spline = make_interp_spline(times, points, k=degree, bc_type=bc_type)
            self.scipy_spline = spline
            columns = [
                PPoly.from_spline(BSpline(spline.t, spline.c[:, j], spline.k))
                for j in range(self.dim)
            ]
            self.ppoly = PPoly(np.stack([p.c for p in columns], axis=-1), columns[0].x)
        self._numeric: ca.Function | None = None
        self._continue_until: float | None = None
        self._build_pieces()

    @property
    def end_time(self) -> float:
        """The last knot time (s)."""
        return float(self.times[-1])

    @property
    def hold_time(self) -> float:
        """The time (s) from which the reference holds its value: the last knot, or later when
        :meth:`continued`."""
        end = self.end_time
        return end if self._continue_until is None else self._continue_until

    def continued(self, until: float) -> SplineReference:
        """This reference, continued past its last knot at its final velocity up to ``until``.

        On ``[times[0], times[-1]]`` the copy is this spline exactly; on ``(times[-1], until]``
        it is ``r(T) + r'(T) (t - T)`` (``T`` the last knot: ``C^1`` there, not ``C^(degree-1)``);
        after ``until`` it holds. It is for a baseline that reads positions over a horizon
        reaching past the run's end (the NMPC: held, the reference would make it brake ahead of
        the end), never for an IC-TVO run, which must end by the last knot.

        Parameters
        ----------
        until : float
            End of the continuation (s), ``> times[-1]``.

        Returns
        -------
        SplineReference

        Raises
        ------
        ConfigurationError
            ``until`` not finite or not after the last knot.
        """
        until = float(until)
        if not np.isfinite(until) or until <= self.end_time:
            raise ConfigurationError(
                f"SplineReference.continued: until must be a finite time after the last knot "
                f"t = {self.end_time:g} s, got {until!r}"
            )
        copy = SplineReference.__new__(SplineReference)
        copy.__dict__.update(self.__dict__)
        copy._numeric = None
        copy._continue_until = until
        return copy

    def _build_pieces(self) -> None:
        breaks = self.ppoly.x
        coeffs = self.ppoly.c  # (degree+1, n_intervals, m), highest power first
        keep = np.diff(breaks) > 0  # PPoly.from_spline pads zero-length end intervals
        starts = breaks[:-1][keep]
        coeffs = coeffs[:, keep, :]
        n_pieces = starts.size
        end_value = self.points[-1]
        start_value = self.points[0]
        # pw_const(t, tval, val): val[0] before tval[0], val[i] on [tval[i-1], tval[i]), ...
        self._knots = np.r_[
            starts, np.nextafter(self.times[-1], np.inf)
        ]  # t_end is in the last piece
        self._origins = np.r_[starts[0], starts, self.times[-1]]
        self._coeffs = np.zeros((coeffs.shape[0], n_pieces + 2, self.dim))
        self._coeffs[:, 1:-1, :] = coeffs
        self._coeffs[-1, 0, :] = start_value
        self._coeffs[-1, -1, :] = end_value

    def __call__(self, t: Any) -> Any:
        """Symbolic (or numeric) value ``r(t)``, shape ``(m, 1)``; exact under AD in ``t``."""
        if not isinstance(t, (ca.SX, ca.MX)):
            if self._numeric is None:
                tsym = ca.SX.sym("t")
                self._numeric = ca.Function("reference", [tsym], [self(tsym)], ["t"], ["r"])
            return self._numeric(float(t))
        knots = ca.DM(self._knots)
        tau = t - ca.pw_const(t, knots, ca.DM(self._origins))
        rows = []
        for j in range(self.dim):
            value = 0
            for c in self._coeffs[:, :, j]:
                value = value * tau + ca.pw_const(t, knots, ca.DM(c))
            # Outside the knots the value is held exactly (pw_const's summed steps leave ~1e-16
            # in the zero coefficients, which tau^degree would amplify far from the end).
            after = self.points[-1, j]
            if self._continue_until is not None:
                end = self.end_time
                slope = float(self.ppoly.derivative(1)(end)[j])
                after = after + slope * (ca.fmin(t, self._continue_until) - end)
            value = ca.if_else(
                t < self.times[0],
                self.points[0, j],
                ca.if_else(t > self._knots[-1], after, value),
            )
            rows.append(value)
        return ca.vertcat(*rows)

    def __repr__(self) -> str:
        return (
            f"SplineReference(degree={self.degree}, knots={self.times.size}, dim={self.dim}, "
            f"t=[{self.times[0]:g}, {self.times[-1]:g}] s)"
        )
