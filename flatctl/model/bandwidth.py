"""A reference's bandwidth, measured from its time derivatives (rad/s).

Gains and search boxes that scale with how fast a reference moves, not with how its way-points
are spaced: a spline through knots 0.25 s apart and one through knots 1.25 s apart that trace the
same path at the same speed have the same bandwidth. For ``r(t) = A sin(w t)`` on every axis the
measure is exactly ``w``.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from ..errors import ConfigurationError

__all__ = ["DEFAULT_BANDWIDTH", "reference_bandwidth", "reference_span"]

#: The bandwidth (rad/s) returned for a reference that does not move over the span.
DEFAULT_BANDWIDTH = 1.0


def reference_span(
    reference: Any, default: tuple[float, float] = (0.0, 10.0)
) -> tuple[float, float]:
    """The time span a reference is defined on: its first to last knot, else ``default`` (s)."""
    knots = getattr(reference, "times", None)
    if knots is not None and np.size(knots) >= 2:
        knots = np.asarray(knots, dtype=float).reshape(-1)
        return float(knots[0]), float(knots[-1])
    return float(default[0]), float(default[1])


def reference_bandwidth(
    reference: Any,
    t0: float | None = None,
    t1: float | None = None,
    *,
    samples: int = 2001,
) -> float:
    """``w_r = max(rms(r'') / rms(r'), 2 pi / (t1 - t0))``: the reference's bandwidth (rad/s).

    The ratio of the root-mean-square norms of the second and first time derivatives, taken by
    AD of the symbolic reference on ``samples`` evenly spaced times. It is ``w`` for a sinusoid
    ``A sin(w t + phase)`` (any amplitude and phase on each axis), independent of the units and
    the size of the output, and of the spacing of a spline's knots. It is floored at the span's
    fundamental ``2 pi / (t1 - t0)``, so that a straight run at constant speed (``r'' = 0``) or
    a reference standing still gets a finite, positive bandwidth; one whose derivatives are not
    finite gets :data:`DEFAULT_BANDWIDTH`.

    Parameters
    ----------
    reference : Reference
        A :class:`~flatctl.model.reference.Reference`: ``reference(t)`` accepts a CasADi symbol.
    t0, t1 : float, optional
        The span (s); default the reference's knots (:func:`reference_span`).
    samples : int
        Number of evaluation times (>= 3).

    Returns
    -------
    float
        The bandwidth (rad/s), positive and finite.

    Raises
    ------
    ConfigurationError
        ``t1 <= t0``, or fewer than 3 samples.
    """
    lo, hi = reference_span(reference)
    t0 = lo if t0 is None else float(t0)
    t1 = hi if t1 is None else float(t1)
    if not (np.isfinite(t0) and np.isfinite(t1) and t1 > t0):
        raise ConfigurationError(f"reference_bandwidth: need t1 > t0, got [{t0}, {t1}] s")
    if int(samples) < 3:
        raise ConfigurationError(f"reference_bandwidth: samples must be >= 3, got {samples}")
    t = ca.SX.sym("t")
    r = ca.SX(reference(t))
    r1 = ca.jacobian(r, t)
    r2 = ca.jacobian(r1, t)
    f = ca.Function("reference_rates", [t], [r1, r2]).map(int(samples))
    times = np.linspace(t0, t1, int(samples))
    d1, d2 = (np.asarray(v, dtype=float) for v in f(times.reshape(1, -1)))
    rms1 = float(np.sqrt(np.mean(np.sum(d1**2, axis=0))))
    rms2 = float(np.sqrt(np.mean(np.sum(d2**2, axis=0))))
    floor = 2.0 * np.pi / (t1 - t0)
    if not (np.isfinite(rms1) and np.isfinite(rms2)):
        return DEFAULT_BANDWIDTH
    if rms1 <= 1e-12:
        return floor
    return max(rms2 / rms1, floor)
