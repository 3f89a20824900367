"""The layers' default tunings, derived from the problem's own scales (docs/tuning.md, "Defaults").

Every number a layer built without tuning arguments uses comes from here, by the formulas below;
nothing is fitted to one scenario. Three time scales are kept apart by one factor
:data:`SEPARATION` (``rho``):

- the reference's bandwidth ``omega_r`` (1/s, :func:`reference_bandwidth`): the largest ratio
  ``rms |r^(j+1)| / rms |r^(j)|``, ``j = 1..k``, of its derivatives over its span;
- the output layer's target system, ``k`` poles at ``-lambda``, ``lambda = rho omega_r``
  (:func:`target_poles`): faster than the reference;
- the input layer's gain ``b = rho lambda`` (:func:`input_gain`): faster than the target.

The barrier's sharpness is set by a length, its *standoff* ``l`` (units of the output): with
``f0`` divided by ``L^2`` (the output scale), the slack the barrier keeps when the reference runs
on a constraint's boundary is ``L / sqrt(2 c)``, so ``c = L^2 / (2 l^2)`` (dimensionless, the
same in any units; :func:`output_barrier`). ``l`` is the largest of three distances
(:func:`boundary_speed` measures the two speeds):

- ``rms |r^(k)| / lambda^k``: what the reference's ``k``-th derivative moves the output within
  one target time constant;
- ``v_c / b``: what a constraint's boundary moves towards the reference within one time constant
  of the input layer (``v_c`` its fastest normal speed while the reference is within
  ``rms |rdot| / lambda`` of it): the plant corrects no faster than its input follows;
- ``v_e / lambda``: the target system's stopping distance from ``v_e``, the reference's fastest
  normal speed where it enters a constraint (a reference that runs into a wall).

The penalty starts at ``c / rho`` and rises at ``lambda`` to ``c`` (a smooth cap), so a start off
the reference is not met by the full sharpness.

The input layer measures each input in units of its box half-width (:func:`input_scale`, where
the plug-in declares no ``input_scale``) and keeps a standoff :data:`INPUT_STANDOFF` of it:
``c_u = 1 / (2 INPUT_STANDOFF^2)``, constant.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from ..model.barrier import LogBarrier

__all__ = [
    "FALLBACK_RATE",
    "INPUT_STANDOFF",
    "SEPARATION",
    "WINDOW",
    "boundary_speed",
    "input_barrier",
    "input_gain",
    "input_scale",
    "output_barrier",
    "reference_bandwidth",
    "target_poles",
]

#: ``rho``: the ratio between consecutive time scales (reference, target system, input layer).
SEPARATION = 4.0
#: The target rate ``lambda`` (1/s) for a reference that does not move (a set point), and the
#: input layer's time scale when nothing upstream gives one.
FALLBACK_RATE = 3.0
#: The input barrier's standoff as a fraction of the input's scale (its box half-width).
INPUT_STANDOFF = 0.05
#: Span (s) over which a reference without knots (a circle, a user's) is measured.
WINDOW = 10.0
_SAMPLES = 2001


def _span(reference: Any) -> tuple[float, float]:
    """The interval a reference is measured over: its knots' span, else ``[0, WINDOW]``."""
    times = getattr(reference, "times", None)
    if times is not None and len(times) > 1:
        return float(times[0]), float(times[-1])
    return 0.0, WINDOW


def _derivatives(reference: Any, count: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """Sample times and ``r, rdot, ..., r^(count)`` there, each of shape (m, N), by AD."""
    t = ca.SX.sym("t")
    exprs = [reference(t)]
    for _ in range(count):
        exprs.append(ca.jacobian(exprs[-1], t))
    times = np.linspace(*_span(reference), _SAMPLES)
    f = ca.Function("reference_derivatives", [t], exprs).map(_SAMPLES)
    values = f(times.reshape(1, -1))
    values = values if isinstance(values, (list, tuple)) else [values]
    return times, [np.asarray(v, float) for v in values]


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(values**2, axis=0))))


def reference_bandwidth(reference: Any, order: int) -> float:
    """``omega_r = max_j rms |r^(j+1)| / rms |r^(j)|`` over ``j = 1..k`` (1/s), 0 for a set point.

    A sinusoid ``A sin(w t)`` gives ``w`` for every ``j``; a lane change of duration ``T`` about
    ``5 / T``. Measured over the reference's knots (:data:`WINDOW` for one without).

    Parameters
    ----------
    reference : Reference or None
        The cost's reference (None: 0).
    order : int
        The flat order ``k``.

    Returns
    -------
    float
    """
    if reference is None:
        return 0.0
    _, values = _derivatives(reference, order + 1)
    rms = [_rms(v) for v in values]
    ratios = [
        rms[j + 1] / rms[j]
        for j in range(1, order + 1)
        if rms[j] > 1e-12 * max(1.0, rms[0]) and np.isfinite(rms[j + 1])
    ]
    return max(ratios, default=0.0)


def target_poles(order: int, bandwidth: float) -> np.ndarray:
    """``k`` poles at ``-lambda``, ``lambda = SEPARATION * omega_r`` (1/s; a set point:
    :data:`FALLBACK_RATE`).

    Parameters
    ----------
    order : int
        The flat order ``k``.
    bandwidth : float
        ``omega_r`` (1/s).

    Returns
    -------
    numpy.ndarray, shape (k,)
    """
    rate = SEPARATION * bandwidth if bandwidth > 0 else FALLBACK_RATE
    return np.full(order, -rate)


def input_gain(target_rate: float | None) -> float:
    """``b = SEPARATION * lambda`` (1/s), ``lambda`` the fastest target pole's magnitude
    (:data:`FALLBACK_RATE` when no output layer upstream says).

    Parameters
    ----------
    target_rate : float or None
        ``lambda`` (1/s).
    """
    rate = FALLBACK_RATE if target_rate is None or not target_rate > 0 else float(target_rate)
    return SEPARATION * rate


def boundary_speed(
    constraints: Any, reference: Any, order: int, near: float
) -> tuple[float, float]:
    """``(v_c, v_e)``: how fast constraints close on the reference (units of the output per s).

    ``v_c``: the fastest speed at which a boundary moves towards the reference,
    ``max(0, (df/dt) / |grad_y f|)`` at ``y = r(t)`` with ``y`` held, over the times the reference
    is within ``near`` of it (``f(r, t) > -near |grad_y f|``). ``v_e``: the fastest normal speed
    of the reference into a constraint, ``d/dt f(r(t), t) / |grad_y f|``, at the samples where
    its signed distance ``f / |grad_y f|`` crosses 0 upwards (0 if it never enters one).

    Parameters
    ----------
    constraints : sequence of Constraint
        Output constraints ``f(y, t) <= 0``.
    reference : Reference or None
    order : int
        The flat order (unused beyond the reference's size).
    near : float
        The distance (units of the output) within which the boundary's motion counts.

    Returns
    -------
    tuple of float
    """
    if reference is None or not constraints:
        return 0.0, 0.0
    t = ca.SX.sym("t")
    y = ca.SX.sym("y", reference.dim)
    speeds = []
    for c in constraints:
        if c.dim is not None and c.dim != reference.dim:
            continue  # the layer's setup names the mismatch
        values = c(y, t)
        for i in range(values.numel()):
            f = values[i]
            grad = ca.norm_2(ca.gradient(f, y))
            along = ca.substitute(ca.vertcat(f, grad), y, reference(t))
            rows = [ca.substitute(ca.jacobian(f, t) / grad, y, reference(t)), along[0] / along[1]]
            rows.append(ca.jacobian(along[0], t) / along[1])
            speeds.append(ca.vertcat(*rows))
    fn = ca.Function("boundary_speed", [t], [ca.horzcat(*speeds)]).map(_SAMPLES)
    times = np.linspace(*_span(reference), _SAMPLES)
    table = np.asarray(fn(times.reshape(1, -1)), float).reshape(3, len(speeds), _SAMPLES)
    speed, distance, entry = table[0], table[1], table[2]
    close = np.isfinite(speed) & (distance > -near)
    own = float(np.max(np.where(close, np.maximum(speed, 0.0), 0.0), initial=0.0))
    # the reference's normal speed where it enters a constraint (its signed distance crosses 0)
    crossing = (distance[:, :-1] <= 0) & (distance[:, 1:] > 0) & np.isfinite(entry[:, 1:])
    enters = float(np.max(np.where(crossing, np.maximum(entry[:, 1:], 0.0), 0.0), initial=0.0))
    return own, enters


def output_barrier(
    reference: Any, constraints: Any, order: int, output_scale: float, rate: float
) -> LogBarrier:
    """The output layer's barrier: ``c = L^2 / (2 l^2)``, from ``c / SEPARATION`` at rate
    ``lambda`` to the cap ``c`` (module docstring).

    Parameters
    ----------
    reference : Reference or None
        The cost's reference.
    constraints : sequence of Constraint
        Output constraints.
    order : int
        Flat order ``k``.
    output_scale : float
        ``L`` (units of the output; the layer's :meth:`~flatctl.layers.OutputTVO.cost_scale`
        is ``L^2``).
    rate : float
        ``lambda`` (1/s), the target system's rate.

    Returns
    -------
    LogBarrier
    """
    lag = 0.0
    speed = 0.0
    if reference is not None:
        _, values = _derivatives(reference, order)
        lag = _rms(values[order]) / rate**order
        near = _rms(values[1]) / rate
        speed, enters = boundary_speed(constraints, reference, order, near)
    standoff = max(lag, speed / input_gain(rate), enters / rate)
    if not standoff > 0:  # a set point and fixed constraints: the output's own scale
        standoff = output_scale / SEPARATION
    c = output_scale**2 / (2.0 * standoff**2)
    return LogBarrier(c / SEPARATION, rate=rate, c_max=c)


def input_barrier() -> LogBarrier:
    """``c_u = 1 / (2 INPUT_STANDOFF^2)`` (dimensionless, constant): the standoff is
    :data:`INPUT_STANDOFF` of the input's scale."""
    return LogBarrier(1.0 / (2.0 * INPUT_STANDOFF**2))


def input_scale(constraints: Any, size: int) -> np.ndarray | None:
    """Each input's box half-width at ``t = 0`` (units of the input), or None without a box.

    Parameters
    ----------
    constraints : sequence of Constraint
        The input layer's constraints (a box declares :meth:`~flatctl.Constraint.bounds`).
    size : int
        ``m``.
    """
    for c in constraints:
        box = c.bounds()
        if box is None:
            continue
        lower, upper = box
        half = 0.5 * (np.asarray(upper.numeric(0.0), float) - np.asarray(lower.numeric(0.0), float))
        half = half.reshape(-1)
        if half.size not in (1, size):  # a box of the wrong size: setup names it
            return None
        half = np.broadcast_to(half, (size,))
        if np.all(np.isfinite(half) & (half > 0)):
            return np.array(half)
    return None
