"""The layers' default tunings, derived from what the robot declares (docs/tuning.md, "Defaults").

Every number a layer built without tuning arguments uses comes from here, by the formulas below;
nothing is fitted to one scenario. Three time scales are kept apart by one factor
:data:`SEPARATION` (``rho``):

- the reference's bandwidth ``omega_r`` (1/s, :func:`reference_bandwidth`): the largest ratio
  ``rms |r^(j+1)| / rms |r^(j)|``, ``j = 1..k``, of its derivatives over its span;
- the output layer's target system, ``k`` poles at ``-lambda`` (:func:`output_defaults`):
  ``lambda = rho omega_r``, capped by what the input limits deliver (below);
- the input layer's gain ``b = rho lambda`` (:func:`input_gain`): faster than the target.

The barrier's sharpness is set by a length, its *standoff* ``l`` (units of the output): with
``f0`` divided by ``L^2`` (the output scale), the slack the barrier keeps when the reference runs
on a constraint's boundary is ``L / sqrt(2 c)``, so ``c = L^2 / (2 l^2)`` (dimensionless, the
same in any units). ``l`` is the largest of four distances (:func:`boundary_speed` measures the
two speeds, :func:`approach_table` the entries):

- ``rms |r^(k)| / lambda^k``: what the reference's ``k``-th derivative moves the output within
  one target time constant;
- ``v_c / b``: what a constraint's boundary moves towards the reference within one time constant
  of the input layer (``v_c`` its fastest normal speed while the reference is within
  ``rms |rdot| / lambda`` of it): the plant corrects no faster than its input follows;
- ``kappa_k v_e / lambda``: the target system's stopping distance from ``v_e``, the reference's
  fastest normal speed where it enters a constraint (a reference that runs into a wall): the
  peak of ``(d/dt + lambda)^k eta = 0`` from ``eta = 0``, ``eta' = v_e``
  (:func:`stopping_factor`: ``kappa_2 = 1/e``, ``kappa_4 = 1.37``; 0 for ``k = 1``);
- ``v^2 / (4 min(a, v / T))`` where the reference crosses a boundary closing at ``v``
  (:func:`entry_deceleration_standoff`, with a box downstream): the barrier's optimum then
  decelerates at ``v^2 / (4 l)`` relative to the boundary, which must stay within the flat
  input ``a`` the limits spare and the plant's mean deceleration ``v / T`` over its reversal
  time ``T`` (the plug-in's :meth:`~flatctl.system.FlatSystem.reversal_time` on the closing
  speed ``v``, at the plant's own speed: for a unicycle its turn-around); at most the output
  scale ``L`` (no spare input at an entry: no standoff is enough). An option
  (``boundary_motion``) also counts half the boundary's own closing acceleration ``w``,
  ``v^2 / (4 (min(a, v / T) - w / 2))``.

The barrier acts within its standoff: its reach (:class:`~flatctl.model.barrier.LogBarrier`) is
``l``, so a constraint farther than a few standoffs no longer drags the output off the reference.
The penalty starts at ``c / rho`` and rises at ``lambda`` to ``c`` (a smooth cap), so a start off
the reference is not met by the full sharpness.

**The input limits** (:func:`input_limits`: ``|u_j|max``, read from the input layer's box
downstream, :meth:`~flatctl.layers.OutputTVO.hear_downstream`) cap the target rate. Along the
reference, for each output inequality with unit normal ``n`` (:func:`approach_table`): its
distance ``d`` and closing speed ``v``, the plug-in's
:meth:`~flatctl.system.FlatSystem.reversal_time` ``T`` to stop that approach at the limits, and
the flat input the limits spare for pushing away from the boundary,
``a = sum_j |u_j|max |n . dv/du_j| + (n . dv/du) u_r`` (units of the output per s^k, ``u_r`` the
reference's own input). The barrier *engages* where the reference comes within ``0.19 v T`` of a
boundary (:func:`engaged`: there the barrier's optimum would ask a deceleration beyond the mean
``v / T`` of the plant's reversal for some standoff). Correcting the standoff through the target
system asks about ``lambda^k l`` of flat input, so

``lambda = clip((a_min / l)^(1/k), omega_r, rho omega_r)``,

``a_min`` the smallest spare flat input where the barrier engages and ``l`` the standoff at
``rho omega_r``; the standoff is then taken again at the capped ``lambda``. With no box
downstream, or a reference that never engages a constraint, ``lambda = rho omega_r``.

Units: rates scale as 1/time, the standoff and the reach as the output, ``c`` is dimensionless,
and ``a`` scales as output / time^k as the limits mapped through the flatness map do, so a robot
described in other units of length and time gets the same defaults in those units
(tests/test_defaults.py).

The input layer measures each input in units of its box half-width (:func:`input_scale`, where
the plug-in declares no ``input_scale``) and keeps a standoff :data:`INPUT_STANDOFF` of it:
``c_u = 1 / (2 INPUT_STANDOFF^2)``, constant.
"""

from __future__ import annotations

import functools
from typing import Any

import casadi as ca
import numpy as np

from ..model.barrier import LogBarrier

__all__ = [
    "FALLBACK_RATE",
    "INPUT_STANDOFF",
    "SEPARATION",
    "WINDOW",
    "approach_table",
    "boundary_speed",
    "engaged",
    "entry_deceleration_standoff",
    "input_barrier",
    "input_gain",
    "input_limits",
    "input_scale",
    "output_defaults",
    "reference_bandwidth",
    "stopping_factor",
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


def _known_values(c: Any, y: Any, t: Any) -> Any:
    """``c(y, t)``, or None when it reads a signal beyond ``y`` and ``t`` (a peer's live
    position on a port, say): its motion is not known before the run, so it shapes no default."""
    values = c(y, t)
    known = {str(s) for s in ca.symvar(ca.vertcat(y, t))}
    return None if any(str(s) not in known for s in ca.symvar(values)) else values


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
        values = _known_values(c, y, t)
        if values is None:
            continue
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


def input_limits(constraints: Any, size: int, reference: Any = None) -> np.ndarray | None:
    """The largest ``|u_j|`` the input box allows on both sides over the reference's span
    (units of each input), shape (m,), or None without a box (or one that excludes 0).

    ``min(|lower_j(t)|, |upper_j(t)|)``, the smallest over 21 times of the span (the
    reference's knots, else ``[0, WINDOW]``): the authority the plant has in either direction.

    Parameters
    ----------
    constraints : sequence of Constraint
        The input layer's constraints (a box declares :meth:`~flatctl.Constraint.bounds`).
    size : int
        ``m``.
    reference : Reference, optional
        Gives the span.
    """
    times = np.linspace(*_span(reference), 21)
    for c in constraints:
        box = c.bounds()
        if box is None:
            continue
        lower, upper = box
        try:
            lo = np.vstack([np.reshape(lower.numeric(t), -1) for t in times])
            hi = np.vstack([np.reshape(upper.numeric(t), -1) for t in times])
        except (TypeError, ValueError, RuntimeError):
            return None
        if lo.shape[1] not in (1, size) or hi.shape[1] not in (1, size):
            return None
        if np.any(lo >= 0) or np.any(hi <= 0):  # 0 outside the box: no symmetric authority
            return None
        limits = np.broadcast_to(np.min(np.minimum(-lo, hi), axis=0), (size,))
        if np.all(np.isfinite(limits) & (limits > 0)):
            return np.array(limits)
    return None


def approach_table(
    system: Any, reference: Any, constraints: Any, limits: np.ndarray
) -> tuple[np.ndarray, ...]:
    """How the reference approaches each output inequality, sampled over its span.

    For each inequality ``f(y, t) <= 0`` with unit normal ``n = grad_y f / |grad_y f|`` at
    ``y = r(t)``, at :data:`_SAMPLES` times: its signed distance ``d = -f / |grad_y f|`` (output
    units; negative where the reference is inside the constraint), the closing speed
    ``v = (d/dt) f(r(t), t) / |grad_y f|`` (output units per s; positive while closing), the
    plug-in's :meth:`~flatctl.system.FlatSystem.reversal_time` ``T`` (s) to stop that relative
    approach at the input limits (its flat state the reference's flag, so the plant's own speed,
    and ``closing = v``), the spare authority ``a = sum_j |u_j|max |n . dv/du_j| + (n . dv/du)
    u_r`` (output units per s^k): the flat input the limits deliver along ``n`` beyond what the
    reference's own input ``u_r`` uses, and the boundary's own closing acceleration
    ``w = ((d/dt)^2 f(r(t), t) - grad_y f . rddot) / |grad_y f|`` (output units per s^2): what
    the boundary's motion adds to the reference's closing acceleration (0 for a fixed affine
    wall; for a half-space turning away from the reference, negative, minus the centripetal
    ``|w_t|^2 / rho`` of their relative motion).

    Parameters
    ----------
    system : FlatSystem
        The plant (flat order ``k``, its flatness maps).
    reference : Reference
    constraints : sequence of Constraint
        Output constraints.
    limits : numpy.ndarray, shape (m,)
        :func:`input_limits`.

    Returns
    -------
    d, v, T, a, w : numpy.ndarray, each shape (p, N)
    """
    k, m = system.order, system.n_inputs
    t = ca.SX.sym("t")
    y = ca.SX.sym("y", m)
    flag = [ca.SX(reference(t))]
    for _ in range(k):
        flag.append(ca.jacobian(flag[-1], t))
    z, v_ref = ca.vertcat(*flag[:k]), flag[k]
    x = system.state_from_flat(z)
    u = ca.SX.sym("u", m)
    _, v_of_u = system.forward(x, u)
    u_ref = system.input_from_flat(z, v_ref)
    gain = ca.substitute(ca.jacobian(ca.vec(v_of_u), u), u, u_ref)
    lim = ca.DM(np.reshape(limits, (m, 1)))
    rows = []
    for c in constraints:
        if c.dim is not None and c.dim != m:
            continue  # the layer's setup names the mismatch
        values = _known_values(c, y, t)
        if values is None:
            continue
        for i in range(values.numel()):
            f = values[i]
            grad = ca.gradient(f, y)
            along = ca.substitute(ca.vertcat(f, grad), y, flag[0])
            norm = ca.norm_2(along[1:]) + 1e-300
            n = along[1:] / norm
            fdot = ca.jacobian(along[0], t)
            closing = fdot / norm
            rev = system.reversal_time(z, n, lim, closing=closing) if k > 1 else ca.SX(0)
            b = ca.mtimes(n.T, gain)  # 1 x m: d(n . v)/du at the reference's input
            spare = ca.mtimes(ca.fabs(b), lim) + ca.mtimes(b, u_ref)
            # the boundary's own closing acceleration: (d/dt)^2 f(r(t), t) without the
            # reference's own acceleration, grad_y f . rddot
            rdd = ca.jacobian(flag[1], t)
            own = (ca.jacobian(fdot, t) - ca.dot(along[1:], rdd)) / norm
            rows.append(ca.vertcat(-along[0] / norm, closing, rev, spare, own))
    if not rows:
        empty = np.zeros((0, _SAMPLES))
        return empty, empty, empty, empty, empty
    fn = ca.Function("approach", [t], [ca.horzcat(*rows)]).map(_SAMPLES)
    times = np.linspace(*_span(reference), _SAMPLES)
    table = np.asarray(fn(times.reshape(1, -1)), float).reshape(5, len(rows), _SAMPLES)
    return table[0], table[1], table[2], table[3], table[4]


def engaged(distance: np.ndarray, closing: np.ndarray, reversal: np.ndarray) -> np.ndarray:
    """Where the barrier engages: the reference within ``v T / 3^{3/2}`` (about ``0.19 v T``) of
    a boundary while closing on it, shape of ``distance``.

    With ``f0 = |y - r|^2 / L^2`` and ``c = L^2 / (2 l^2)``, the barrier's optimum ``y*`` of a
    reference at distance ``d`` from a boundary keeps the slack ``s = (d + sqrt(d^2 + 4 l^2)) / 2``;
    as the reference closes at ``v`` it decelerates along the normal at
    ``v^2 2 l^2 / (d^2 + 4 l^2)^{3/2}``, at most ``0.19 v^2 / |d|`` over ``l``. Where that exceeds
    the plant's mean reversal deceleration ``v / T``, i.e. ``|d| < v T / 3^{3/2}``, some standoff
    asks more than the plant can do: the target system must fit in what the limits spare there.

    Parameters
    ----------
    distance, closing, reversal : numpy.ndarray
        ``d``, ``v`` and ``T`` of :func:`approach_table`.

    Returns
    -------
    numpy.ndarray of bool
    """
    q = np.maximum(np.nan_to_num(closing * reversal, nan=0.0, posinf=0.0), 0.0)
    d = np.abs(np.nan_to_num(distance, nan=np.inf))
    return q / 3.0**1.5 > d


def entry_deceleration_standoff(
    distance: np.ndarray,
    closing: np.ndarray,
    spare: np.ndarray,
    reversal: Any = None,
    acceleration: Any = None,
) -> float:
    """``max v^2 / (4 (min(a, v / T) - w / 2))`` over the samples where the reference enters a
    constraint (output units).

    The barrier's optimum ``y*`` of a reference closing at ``v`` on a boundary keeps the slack
    ``s* = (d + sqrt(d^2 + 4 l^2)) / 2`` and decelerates relative to the boundary at
    ``v^2 2 l^2 / (d^2 + 4 l^2)^{3/2}`` (:func:`engaged`), ``v^2 / (4 l)`` where the reference
    crosses it (``d = 0``); there ``ds*/dd = 1/2``, so of the boundary's own closing
    acceleration ``w`` (:func:`approach_table`; negative for a boundary turning away) the
    optimum takes half. For that to stay within the flat input ``a`` the limits spare there and
    the plant's mean deceleration ``v / T`` over its reversal time,
    ``l >= v^2 / (4 (min(a, v / T) - w / 2))``. 0 where the reference enters no constraint;
    ``inf`` where it enters one closing with nothing left (:func:`output_defaults` then takes
    the output's scale ``L``).

    Parameters
    ----------
    distance, closing, spare : numpy.ndarray, shape (p, N)
        ``d``, ``v`` and ``a`` of :func:`approach_table`.
    reversal : numpy.ndarray, shape (p, N), optional
        ``T`` (None: no ``v / T`` term).
    acceleration : numpy.ndarray, shape (p, N), optional
        ``w`` (None: a fixed boundary, 0).
    """
    crossing = (distance[:, :-1] >= 0) & (distance[:, 1:] < 0)
    v = np.maximum(np.nan_to_num(closing[:, 1:], nan=0.0), 0.0)
    a = np.nan_to_num(spare[:, 1:], nan=0.0)
    if reversal is not None:  # the plant's mean deceleration over its reversal, v / T
        t_rev = np.nan_to_num(reversal[:, 1:], nan=np.inf)
        a = np.minimum(a, np.where(t_rev > 0, v / np.where(t_rev > 0, t_rev, 1.0), np.inf))
    if acceleration is not None:  # the optimum takes half the boundary's own acceleration
        a = a - 0.5 * np.nan_to_num(acceleration[:, 1:], nan=0.0)
    need = np.where(crossing & (a > 0), v**2 / (4.0 * np.where(a > 0, a, 1.0)), 0.0)
    need = np.where(crossing & (a <= 0) & (v > 0), np.inf, need)
    return float(np.max(need, initial=0.0))


@functools.cache
def stopping_factor(order: int) -> float:
    """``kappa_k``: the largest excursion of the target system, ``k`` poles at ``-lambda``, from
    ``eta = 0`` with a unit velocity ``eta' = 1`` (its higher derivatives 0), times ``lambda``.

    It is the distance ``kappa_k v / lambda`` the output runs past its optimum when the optimum
    stops at once from the normal speed ``v`` (a reference entering a wall): the homogeneous
    target ``(d/dt + lambda)^k eta = 0`` from ``(0, v, 0, ..., 0)``. ``kappa_1 = 0`` (a first-order
    target has no velocity state: the output stops with its optimum), ``kappa_2 = 1/e``,
    ``kappa_3 = 0.840``, ``kappa_4 = 1.371``. Dimensionless.

    Parameters
    ----------
    order : int
        The flat order ``k``.
    """
    if order < 2:
        return 0.0
    # eta = v e^{-lambda t} p(lambda t), p a polynomial of degree k - 1: its peak on a fine grid
    # of the response (the matrix exponential of the companion matrix at lambda = 1).
    from math import comb

    from scipy.linalg import expm

    a = np.array([comb(order, i) for i in range(order)], float)
    companion = np.zeros((order, order))
    companion[:-1, 1:] = np.eye(order - 1)
    companion[-1] = -a
    step = expm(companion * 0.01)
    x = np.zeros(order)
    x[1] = 1.0
    peak = 0.0
    for _ in range(4000):  # 40 time constants: past the peak for any k this layer meets
        x = step @ x
        peak = max(peak, x[0])
    return float(peak)


def output_defaults(
    system: Any,
    reference: Any,
    constraints: Any,
    output_scale: float,
    limits: np.ndarray | None = None,
    rate: float | None = None,
    boundary_motion: bool = False,
) -> tuple[float, LogBarrier]:
    """The output layer's target rate ``lambda`` (1/s) and barrier, by the module's formulas:
    ``lambda = rho omega_r`` capped by the spare flat input where the barrier engages, the
    standoff ``l`` the largest of the four distances at that ``lambda``, and
    ``LogBarrier(c / rho, rate=lambda, c_max=c, reach=l)`` with ``c = L^2 / (2 l^2)``.

    Parameters
    ----------
    system : FlatSystem
        The plant (its flat order and flatness maps).
    reference : Reference or None
        The cost's reference.
    constraints : sequence of Constraint
        Output constraints.
    output_scale : float
        ``L`` (units of the output).
    limits : numpy.ndarray, shape (m,), optional
        :func:`input_limits` of the input layer downstream (None: not known, the rate is not
        capped).
    rate : float, optional
        ``lambda`` (1/s) of target poles the user gave: the barrier is derived for it, and
        returned with it (no cap).
    boundary_motion : bool
        An option (default False, docs/tuning.md "Defaults, third pass"): the braking standoff
        counts half the boundary's own closing acceleration ``w``
        (:func:`entry_deceleration_standoff`): a softer barrier where the boundary turns towards
        the reference or curves round it (a keep-in ball), a sharper one where it turns away.

    Returns
    -------
    rate : float
    barrier : LogBarrier
    """
    order = system.order
    bandwidth = reference_bandwidth(reference, order)
    fast = SEPARATION * bandwidth if bandwidth > 0 else FALLBACK_RATE
    constraints = tuple(constraints)
    if reference is None:  # a cost without a reference: the output's own scale
        c = SEPARATION**2 / 2.0
        rate = float(rate) if rate is not None and rate > 0 else fast
        return rate, LogBarrier(c / SEPARATION, rate=rate, c_max=c)
    _, values = _derivatives(reference, order)
    kappa = stopping_factor(order)
    rms_k, rms_1 = _rms(values[order]), _rms(values[1])

    table = None
    braking = 0.0
    if limits is not None and constraints:
        table = approach_table(system, reference, constraints, limits)
        # no spare flat input at an entry (inf): no standoff is enough; the output's own scale
        braking = min(
            entry_deceleration_standoff(
                table[0], table[1], table[3], table[2], table[4] if boundary_motion else None
            ),
            output_scale,
        )

    def standoff_at(rate: float) -> float:
        own, enters = boundary_speed(constraints, reference, order, rms_1 / rate)
        return max(rms_k / rate**order, own / input_gain(rate), kappa * enters / rate, braking)

    given = rate is not None and rate > 0
    rate = float(rate) if given else fast
    standoff = standoff_at(rate)
    if not given and table is not None and standoff > 0:
        distance, closing, reversal, spare = table[:4]
        where = engaged(distance, closing, reversal) & np.isfinite(spare)
        if np.any(where):
            capped = (max(float(np.min(spare[where])), 0.0) / standoff) ** (1.0 / order)
            rate = float(np.clip(capped, fast / SEPARATION, fast))
            standoff = standoff_at(rate)
    if not standoff > 0:  # a set point and fixed constraints: the output's own scale
        standoff = output_scale / SEPARATION
    c = output_scale**2 / (2.0 * standoff**2)
    return rate, LogBarrier(c / SEPARATION, rate=rate, c_max=c, reach=standoff)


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
