"""Tests of the input layer :class:`flatctl.InputTVO` (docs/theory.md §3, M9–M10).

The oracle is the box closed form M10, written out in numpy: with ``s- = ub - lo``,
``s+ = hi - ub``, ``beta = -(1/c_u)(1/s- - 1/s+)``, ``sigma = 2 W (ub - ur) + beta``,
``Lam = 2 W + (1/c_u) diag(1/s-^2 + 1/s+^2)``,
``dsigma/dt = -alpha beta - (1/c_u)(lodot/s-^2 + hidot/s+^2)``,
``ubdot = Lam^-1 (2 W urdot - dsigma/dt - b sigma)`` (``W = I`` is M10 as printed).

The layer's AD rate is read from a built cascade's ``closed_loop.rhs`` on the ``ub`` entries. The
requested input comes either from an in-test layer that outputs a known function of time (so
``urdot`` is known exactly: agreement to 1e-12) or from an :class:`OutputTVO` (``urdot`` by central
differences along the plant driven by ``ub``). For state-dependent limits (:class:`SpeedLimit`) the
general law M9 is checked against central differences of ``sigma``.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import pytest
from closed_forms import m10
from hypothesis import given
from hypothesis import strategies as st

import flatctl as fc
from flatctl.constraints import Ball, Box, HalfSpace, SpeedLimit
from flatctl.errors import AlgebraicLoopError, ConfigurationError, InfeasibleStartError
from flatctl.layers import BuildContext, Layer
from flatctl.systems import DoubleIntegrator, WheeledMobileRobot


class TimeSignal(Layer):
    """Requests ``ur(t) = bias + amp sin(freq t + phase)``: a known function of time only."""

    input_ports = ()
    output_ports = ("u",)

    def __init__(self, bias: Any, amp: Any, freq: Any, phase: Any) -> None:
        super().__init__("time_signal")
        self.bias, self.amp = np.asarray(bias, float), np.asarray(amp, float)
        self.freq, self.phase = np.asarray(freq, float), np.asarray(phase, float)

    def outputs(self, ctx: BuildContext, inputs: dict[str, Any]) -> dict[str, Any]:
        t = ctx.t
        terms = [
            self.bias[j] + self.amp[j] * ca.sin(self.freq[j] * t + self.phase[j])
            for j in range(self.bias.size)
        ]
        return {"u": ca.vertcat(*terms)}

    def value(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        arg = self.freq * t + self.phase
        return self.bias + self.amp * np.sin(arg), self.amp * self.freq * np.cos(arg)


class MovingBox:
    """``lo(t) = lo0 + lo1 sin(w t)``, ``hi(t) = hi0 + hi1 cos(w t)``, never crossed."""

    def __init__(self, data: Any, m: int) -> None:
        draw = data.draw
        self.lo0 = np.array(draw(st.lists(st.floats(-3.0, 1.0), min_size=m, max_size=m)))
        width = np.array(draw(st.lists(st.floats(0.5, 4.0), min_size=m, max_size=m)))
        self.lo1 = np.array(draw(st.lists(st.floats(-0.2, 0.2), min_size=m, max_size=m)))
        self.hi1 = np.array(draw(st.lists(st.floats(-0.2, 0.2), min_size=m, max_size=m)))
        self.hi0 = self.lo0 + width
        self.w = draw(st.floats(0.0, 2.0), label="bound frequency")

    def constraint(self) -> Box:
        return Box(
            lower=lambda t: ca.DM(self.lo0) + ca.DM(self.lo1) * ca.sin(self.w * t),
            upper=lambda t: ca.DM(self.hi0) + ca.DM(self.hi1) * ca.cos(self.w * t),
        )

    def at(self, t: float) -> tuple[np.ndarray, ...]:
        lo = self.lo0 + self.lo1 * np.sin(self.w * t)
        hi = self.hi0 + self.hi1 * np.cos(self.w * t)
        lodot = self.lo1 * self.w * np.cos(self.w * t)
        hidot = -self.hi1 * self.w * np.sin(self.w * t)
        return lo, hi, lodot, hidot


def spd(data: Any, m: int, diagonal: bool) -> np.ndarray:
    d = np.array(data.draw(st.lists(st.floats(0.3, 3.0), min_size=m, max_size=m)))
    if diagonal:
        return np.diag(d)
    off = data.draw(st.lists(st.floats(-1.0, 1.0), min_size=m * m, max_size=m * m))
    L = np.tril(np.reshape(off, (m, m)), -1) + np.diag(np.sqrt(d))
    return L @ L.T


def inside(data: Any, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    frac = np.array(data.draw(st.lists(st.floats(0.01, 0.99), min_size=lo.size, max_size=lo.size)))
    return lo + frac * (hi - lo)


def rel_close(got: Any, want: Any, rtol: float) -> bool:
    got, want = np.asarray(got, float).reshape(-1), np.asarray(want, float).reshape(-1)
    return bool(np.all(np.abs(got - want) <= rtol * (1.0 + np.abs(want))))


# ----------------------------------------------------------------------------- the rate M10


@given(data=st.data(), m=st.integers(1, 3), diagonal=st.booleans())
def test_box_rate_is_the_closed_form_with_a_known_request(
    data: Any, m: int, diagonal: bool
) -> None:
    box = MovingBox(data, m)
    vec = st.lists(st.floats(-3.0, 3.0), min_size=m, max_size=m)
    signal = TimeSignal(data.draw(vec), data.draw(vec), np.abs(data.draw(vec)), data.draw(vec))
    c0, alpha = data.draw(st.floats(0.5, 100.0), label="c0"), data.draw(st.floats(0.0, 1.5))
    b = data.draw(st.floats(0.5, 50.0), label="gain")
    W = spd(data, m, diagonal)
    layer = fc.InputTVO([box.constraint()], barrier=fc.LogBarrier(c0, alpha), gain=b, cost=W)
    cascade = fc.Cascade(DoubleIntegrator(m), [signal, layer])
    loop = cascade.closed_loop
    assert loop.state_labels[2 * m :] == tuple(f"input_tvo.ub[a{j}]" for j in range(m))
    t = data.draw(st.floats(0.0, 5.0), label="t")
    lo, hi, lodot, hidot = box.at(t)
    ub = inside(data, lo, hi)
    x = np.array(data.draw(st.lists(st.floats(-5, 5), min_size=2 * m, max_size=2 * m)))
    X = np.r_[x, ub]
    ur, urdot = signal.value(t)
    want, sigma = m10(ub, ur, urdot, lo, hi, c0 * np.exp(alpha * t), alpha, b, lodot, hidot, W)
    Xdot = np.asarray(loop.rhs(X, t)).reshape(-1)
    assert rel_close(Xdot[2 * m :], want, 1e-12), (Xdot[2 * m :], want)
    assert rel_close(Xdot[: 2 * m], np.r_[x[m:], ub], 1e-15)  # the plant is driven by ub
    sig = loop.signals.call({"X": X, "t": t})
    assert rel_close(sig["input_tvo.sigma"], sigma, 1e-12)
    assert rel_close(sig["u"], ub, 0.0)
    assert rel_close(sig["input_tvo.requested"], ur, 1e-14)
    assert np.all(np.asarray(sig["input_tvo.constraints"]) < 0)


@given(data=st.data(), m=st.integers(1, 3))
def test_without_bounds_the_rate_is_tracking_with_gain_b(data: Any, m: int) -> None:
    vec = st.lists(st.floats(-3.0, 3.0), min_size=m, max_size=m)
    signal = TimeSignal(data.draw(vec), data.draw(vec), np.abs(data.draw(vec)), data.draw(vec))
    b = data.draw(st.floats(0.5, 50.0), label="gain")
    cascade = fc.Cascade(DoubleIntegrator(m), [signal, fc.InputTVO([], gain=b)])
    t, ub = data.draw(st.floats(0, 5)), np.array(data.draw(vec))
    ur, urdot = signal.value(t)
    Xdot = np.asarray(cascade.closed_loop.rhs(np.r_[np.zeros(2 * m), ub], t)).reshape(-1)
    assert rel_close(Xdot[2 * m :], urdot - b * (ub - ur), 1e-13)


@given(data=st.data(), plant_name=st.sampled_from(["double_integrator", "wmr"]))
def test_box_rate_with_the_output_layer_upstream(data: Any, plant_name: str) -> None:
    """``urdot`` is the total derivative of ``ur(x, t)`` along the plant driven by ``ub``."""
    plant = DoubleIntegrator(2) if plant_name == "double_integrator" else WheeledMobileRobot()
    times = np.linspace(0.0, 6.0, 7)
    pts = np.array(
        data.draw(
            st.lists(st.lists(st.floats(-2, 2), min_size=2, max_size=2), min_size=7, max_size=7)
        )
    )
    out = fc.OutputTVO(
        fc.Tracking(fc.SplineReference(times, pts, degree=5)),
        [Ball([0.0, 0.0], 10.0)],
        barrier=fc.LogBarrier(3.0, 0.4),
        poles=[-2, -3],
    )
    box = MovingBox(data, 2)
    c0, alpha, b = data.draw(st.floats(1.0, 50.0)), data.draw(st.floats(0.0, 1.0)), 15.0
    # the closed form is the box's alone (M10 as printed): no regularity guard, no output weight
    layer = fc.InputTVO(
        [box.constraint()],
        barrier=fc.LogBarrier(c0, alpha),
        gain=b,
        regular_margin=None,
        output_weight=0.0,
    )
    cascade = fc.Cascade(plant, [out, layer])
    loop = cascade.closed_loop
    t = data.draw(st.floats(0.5, 5.0), label="t")
    lo, hi, lodot, hidot = box.at(t)
    ub = inside(data, lo, hi)
    if plant_name == "wmr":
        th, s = data.draw(st.floats(-3.0, 3.0)), data.draw(st.floats(0.3, 2.0))
        x = np.r_[data.draw(st.floats(-2, 2)), data.draw(st.floats(-2, 2)), th, s]
        xdot = np.array([s * np.cos(th), s * np.sin(th), ub[1], ub[0]])
    else:
        x = np.array(data.draw(st.lists(st.floats(-2, 2), min_size=4, max_size=4)))
        xdot = np.r_[x[2:], ub]

    def ur_at(xx: np.ndarray, tt: float) -> np.ndarray:
        return np.asarray(loop.signals.call({"X": np.r_[xx, ub], "t": tt})["u_nominal"]).reshape(-1)

    h = 1e-6
    ur = ur_at(x, t)
    urdot = (ur_at(x + h * xdot, t + h) - ur_at(x - h * xdot, t - h)) / (2 * h)
    want, _ = m10(ub, ur, urdot, lo, hi, c0 * np.exp(alpha * t), alpha, b, lodot, hidot)
    got = np.asarray(loop.rhs(np.r_[x, ub], t)).reshape(-1)[plant.n_states :]
    scale = 1.0 + np.abs(want).max() + np.abs(urdot).max()
    assert np.allclose(got, want, rtol=1e-6, atol=1e-6 * scale), (got, want)


def _draw_near_the_wall(data: st.DataObject) -> tuple[float, np.ndarray, np.ndarray]:
    """A time, a WMR state within 0.05-0.5 of the wall of :func:`_wall_cascade`, and an ``ub``."""
    t = data.draw(st.floats(0.0, 3.0), label="t")
    th, s = data.draw(st.floats(-3.0, 3.0)), data.draw(st.floats(0.5, 1.5))
    px = data.draw(st.floats(-1.0, 0.5))
    py = (1.0 - px) / 2.0 - data.draw(st.floats(0.05, 0.5), label="slack")  # near the wall
    x = np.r_[px, py, th, s]
    ub = np.r_[data.draw(st.floats(-2.5, 2.5)), data.draw(st.floats(-1.8, 1.8))]
    return t, x, ub


def _assert_rate_is_the_general_law(
    loop: Any, x: np.ndarray, ub: np.ndarray, t: float, b: float
) -> None:
    """The WMR input layer's AD rate against M9 by central differences: ``d sigma / dt`` along
    ``(x, t)`` at fixed ``ub`` (plant driven by ``ub``; the request moves with ``x`` and ``t``),
    ``Lam = d sigma / d ub``, ``ubdot = -Lam^-1 (d sigma / dt + b sigma)``; every input
    constraint strictly inside at every evaluation."""

    def sigma(xx: np.ndarray, uu: np.ndarray, tt: float) -> np.ndarray:
        sig = loop.signals.call({"X": np.r_[xx, uu], "t": tt})
        assert np.all(np.asarray(sig["input_tvo.constraints"]) < 0)
        return np.asarray(sig["input_tvo.sigma"]).reshape(-1)

    h = 1e-6
    th, s = x[2], x[3]
    xdot = np.array([s * np.cos(th), s * np.sin(th), ub[1], ub[0]])
    d_sigma = (sigma(x + h * xdot, ub, t + h) - sigma(x - h * xdot, ub, t - h)) / (2 * h)
    lam = np.column_stack(
        [(sigma(x, ub + h * e, t) - sigma(x, ub - h * e, t)) / (2 * h) for e in np.eye(2)]
    )
    want = -np.linalg.solve(lam, d_sigma + b * sigma(x, ub, t))
    got = np.asarray(loop.rhs(np.r_[x, ub], t)).reshape(-1)[4:]
    assert np.allclose(got, want, rtol=1e-5, atol=1e-5 * (1 + np.abs(want).max())), (got, want)


@given(data=st.data())
def test_state_dependent_limits_follow_the_general_law(data: Any) -> None:
    """M9 with a speed limit (depends on the plant state) and a box, against central differences:
    ``ubdot = -Lam^-1 (D sigma + b sigma)``, ``D sigma`` the derivative along ``(x, t)`` at fixed
    ``ub`` (the request moves with ``t``), ``Lam = d sigma / d ub``."""
    signal = TimeSignal([0.2, 0.1], [0.5, 0.4], [1.3, 0.7], [0.0, 1.0])
    s_max = data.draw(st.floats(1.5, 3.0), label="s_max")
    lam_cbf = data.draw(st.floats(0.5, 3.0), label="cbf gain")
    limits = [
        SpeedLimit(s_min=0.2, s_max=lambda t: s_max + 0.2 * ca.sin(t), gain=lam_cbf),
        Box([-3.0, -2.0], [3.0, 2.0]),
    ]
    b = data.draw(st.floats(1.0, 30.0), label="gain")
    layer = fc.InputTVO(limits, barrier=fc.LogBarrier(data.draw(st.floats(1.0, 30.0)), 0.5), gain=b)
    loop = fc.Cascade(WheeledMobileRobot(), [signal, layer]).closed_loop
    t = data.draw(st.floats(0.0, 4.0), label="t")
    th, s = data.draw(st.floats(-3.0, 3.0)), data.draw(st.floats(0.5, 1.4))
    x = np.r_[data.draw(st.floats(-2, 2)), data.draw(st.floats(-2, 2)), th, s]
    # a strictly inside both CBF rows, -lam (s - s_min) < a - s_min' and
    # a < s_max' + lam (s_max(t) - s) (s_min = 0.2 is constant), and inside the box |a| < 3
    a_lo = max(-lam_cbf * (s - 0.2), -3.0)
    a_hi = min(0.2 * np.cos(t) + lam_cbf * (s_max + 0.2 * np.sin(t) - s), 3.0)
    frac = data.draw(st.floats(0.05, 0.95), label="a in its interval")
    ub = np.r_[a_lo + frac * (a_hi - a_lo), data.draw(st.floats(-1.5, 1.5))]

    _assert_rate_is_the_general_law(loop, x, ub, t, b)


# ----------------------------------------------------------------------------- output_weight


def _wall_cascade(
    beta: float, reach: float | None, receding_band: float | None = None
) -> tuple[fc.Cascade, fc.InputTVO]:
    """WMR: tracking a constant point beyond the wall ``(1, 2) . p - 1 <= 0``; a box; ``beta``
    (released while receding with a ``receding_band``)."""
    out = fc.OutputTVO(
        fc.Tracking(fc.ConstantReference([2.0, 1.0])),
        [HalfSpace([1.0, 2.0], -1.0)],
        barrier=fc.LogBarrier(4.0, 0.3, reach=reach),
        poles=[-3, -4],
    )
    # the drawn inputs fill the box: without the regularity guard, whose CBF a braking ub can
    # violate at the drawn low speeds
    layer = fc.InputTVO(
        [Box([-3.0, -2.0], [3.0, 2.0])],
        barrier=fc.LogBarrier(20.0, 0.5),
        gain=20.0,
        output_weight=beta,
        regular_margin=None,
        receding_band=receding_band,
    )
    return fc.Cascade(WheeledMobileRobot(), [out, layer]), layer


@given(
    beta=st.floats(0.01, 1.0),
    px=st.floats(-2.0, 0.9),
    frac=st.floats(0.01, 0.99),
    th=st.floats(-3.0, 3.0),
    s=st.floats(0.3, 2.0),
    t=st.floats(0.0, 3.0),
    reach=st.sampled_from([None, 0.3]),
)
def test_output_weight_is_the_barrier_curvature_seen_through_the_flatness_map(
    beta: float, px: float, frac: float, th: float, s: float, t: float, reach: float | None
) -> None:
    # Closed form for one half-space a . y + b <= 0 with slack d = -(a . y + b):
    # Bhat = a a^T B''(d) / c(t), B'' = 1/d^2 (log) or e^(-d/l) / (l (1 - e^(-d/l)))^2 (reach l);
    # the WMR's v = a e_th + s w e_perp, so J = [e_th, s e_perp].
    cascade, layer = _wall_cascade(beta, reach)
    # the curvature reaches the input layer through a wired port, nothing beside the wiring
    assert cascade.wires[("input_tvo", "barrier_curvature")] == ("output_tvo", "barrier_curvature")
    out = cascade.layers[0]
    py = frac * (1.0 - px) / 2.0 + (1.0 - frac) * (-3.0)  # inside: px + 2 py < 1
    x = np.array([px, py, th, s])
    a = np.array([1.0, 2.0])
    d = -(a @ x[:2] - 1.0)
    assert d > 0
    c = 4.0 * np.exp(0.3 * t)
    if reach is None:
        b2 = 1.0 / d**2
    else:
        b2 = np.exp(-d / reach) / (reach * (1.0 - np.exp(-d / reach))) ** 2
    jac = np.column_stack([[np.cos(th), np.sin(th)], [-s * np.sin(th), s * np.cos(th)]])
    want = np.eye(2) + beta * jac.T @ np.outer(a, a) @ jac * b2 / c
    y_sym, t_sym = ca.SX.sym("y", 2), ca.SX.sym("t")
    curvature = ca.Function(
        "bhat", [y_sym, t_sym], [ca.hessian(out.barrier_term(y_sym, t_sym), y_sym)[0]]
    )(x[:2], t)
    weight = layer.deviation_weight(cascade.system, ca.DM([0.3, -0.2]), ca.DM(x), curvature)
    got = np.asarray(ca.DM(weight))
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


@given(data=st.data())
def test_output_weight_keeps_the_general_law(data: Any) -> None:
    """M9 with the state-dependent deviation weight, against central differences: ``sigma`` at
    fixed ``ub`` along ``(x, t)`` (the request ``ur(x, t)`` moving with the plant driven by
    ``ub``) gives ``d sigma / dt``, and ``ubdot = -Lam^-1 (d sigma / dt + b sigma)``."""
    beta = data.draw(st.floats(0.01, 1.0), label="beta")
    cascade, _ = _wall_cascade(beta, data.draw(st.sampled_from([None, 0.3]), label="reach"))
    loop = cascade.closed_loop
    b = 20.0
    t, x, ub = _draw_near_the_wall(data)

    _assert_rate_is_the_general_law(loop, x, ub, t, b)


@given(
    kappa=st.floats(1e-6, 1e3),
    rho=st.floats(-50.0, 50.0),
    drho=st.floats(0.0, 10.0),
    band=st.floats(0.1, 10.0),
)
def test_receding_gate_is_one_while_closing_and_zero_while_receding_fast(
    kappa: float, rho: float, drho: float, band: float
) -> None:
    """``g(rho)`` in [0, 1], non-decreasing in the relative rate ``rho = kappadot / kappa``, 1 for
    ``rho >= 0``, 0 for ``rho <= -band``; a zero curvature (nothing near) leaves the weight."""
    from flatctl.layers.output_weight import receding_gate

    def gate(r: float) -> float:
        curvature = ca.DM(np.diag([0.25 * kappa, 0.75 * kappa]))  # trace kappa
        return float(receding_gate(curvature, curvature * r, band))

    g, g_up = gate(rho), gate(rho + drho)
    assert 0.0 <= g <= g_up <= 1.0
    if rho >= 0:
        assert g == 1.0
    if rho <= -band:
        assert g == 0.0
    assert float(receding_gate(ca.DM.zeros(2, 2), ca.DM.zeros(2, 2), band)) == 1.0


@given(data=st.data())
def test_receding_band_keeps_the_general_law(data: Any) -> None:
    """M9 with the released output weight, against central differences: the gate moves with the
    plant (the curvature's rate is read along its velocity), so ``d sigma / dt`` at fixed ``ub``
    carries it, and ``ubdot = -Lam^-1 (d sigma / dt + b sigma)`` still holds."""
    beta = data.draw(st.floats(0.01, 1.0), label="beta")
    band = data.draw(st.floats(0.2, 5.0), label="band")
    reach = data.draw(st.sampled_from([None, 0.3]), label="reach")
    cascade, _ = _wall_cascade(beta, reach, band)
    t, x, ub = _draw_near_the_wall(data)

    _assert_rate_is_the_general_law(cascade.closed_loop, x, ub, t, 20.0)


@given(
    beta=st.floats(0.05, 1.0),
    slack=st.floats(0.05, 0.5),
    s=st.floats(0.5, 1.5),
    closing=st.booleans(),
    ub=st.tuples(st.floats(-2.5, 2.5), st.floats(-1.8, 1.8)),
)
def test_released_weight_is_the_full_one_closing_and_the_plain_one_receding(
    beta: float, slack: float, s: float, closing: bool, ub: tuple[float, float]
) -> None:
    """Heading into the wall (the curvature grows) the released layer's rate is that of the full
    output weight; heading away from it fast (the curvature falls at a relative rate beyond the
    band) it is that of the plain layer (``beta = 0``), to rounding."""
    # The wall's value f = px + 2 py - 1 = -slack at px = 0.4; the robot heads along (1, 2) or
    # against it, so fdot = +-sqrt(5) s and the curvature's relative rate (log barrier: 1 / f^2,
    # over c = 4 e^(0.3 t)) is rho = +-2 sqrt(5) s / slack - 0.3: >= 4.2 closing, <= -4.8 away.
    th = float(np.arctan2(2.0, 1.0) + (0.0 if closing else np.pi))
    x = np.r_[0.4, (0.6 - slack) / 2.0, th, s]
    band = 0.5
    released, _ = _wall_cascade(beta, None, band)
    other, _ = _wall_cascade(beta if closing else 0.0, None)
    X = np.r_[x, ub]
    got = np.asarray(released.closed_loop.rhs(X, 1.0)).reshape(-1)
    want = np.asarray(other.closed_loop.rhs(X, 1.0)).reshape(-1)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * (1 + np.abs(want).max()))


def test_receding_band_must_be_positive() -> None:
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(ConfigurationError, match="receding_band"):
            fc.InputTVO([Box([-1.0], [1.0])], receding_band=bad)


def test_output_weight_needs_an_output_layer_and_a_non_negative_value() -> None:
    with pytest.raises(ConfigurationError, match="output_weight must be >= 0"):
        fc.InputTVO([Box([-1.0], [1.0])], output_weight=-0.1)
    signal = TimeSignal([0.2, 0.1], [0.5, 0.4], [1.3, 0.7], [0.0, 1.0])
    layer = fc.InputTVO([Box([-3.0, -2.0], [3.0, 2.0])], output_weight=0.1)
    with pytest.raises(AlgebraicLoopError, match="reads 'barrier_curvature', which no layer"):
        fc.Cascade(WheeledMobileRobot(), [signal, layer])


# ----------------------------------------------------------------------------- ub(0)


@given(data=st.data(), m=st.integers(1, 3), initial=st.sampled_from(["optimal", "projected"]))
def test_initial_ub_is_strictly_inside_the_box(data: Any, m: int, initial: str) -> None:
    box = MovingBox(data, m)
    vec = st.lists(st.floats(-8.0, 8.0), min_size=m, max_size=m)
    signal = TimeSignal(data.draw(vec), np.zeros(m), np.ones(m), np.zeros(m))  # ur = bias
    margin = data.draw(st.sampled_from([1e-3, 1e-2, 0.1]))
    c0 = data.draw(st.floats(1.0, 1e4), label="c0")
    layer = fc.InputTVO(
        [box.constraint()],
        barrier=fc.LogBarrier(c0, 0.5),
        gain=10.0,
        initial=initial,
        margin=margin,
    )
    cascade = fc.Cascade(DoubleIntegrator(m), [signal, layer])
    t0 = data.draw(st.floats(0.0, 3.0), label="t0")
    lo, hi, _, _ = box.at(t0)
    ur0, pad = signal.bias, margin * (hi - lo)
    X0 = cascade.initial_state(np.zeros(2 * m), t0)
    ub0 = X0[2 * m :]
    assert np.all(ub0 > lo) and np.all(ub0 < hi), (lo, ub0, hi)
    sig = cascade.closed_loop.signals.call({"X": X0, "t": t0})
    sigma0 = np.asarray(sig["input_tvo.sigma"]).reshape(-1)
    if initial == "projected":  # ur(0) clipped into the band a margin inside the box
        want = np.clip(ur0, lo + pad, hi - pad)
        assert np.allclose(ub0, want, rtol=0, atol=1e-12), (ub0, want)
    else:
        # sigma(0) = 0 up to rounding of sigma itself, which is Lam * eps * |ub| near a bound
        c = c0 * np.exp(0.5 * t0)
        lam = 2.0 + (1.0 / c) * (1.0 / (ub0 - lo) ** 2 + 1.0 / (hi - ub0) ** 2)
        rounding = 1e-12 + 1e-13 * lam * (1.0 + np.abs(ub0) + np.abs(ur0))
        assert np.all(np.abs(sigma0) <= rounding), (sigma0, rounding)
        # the barrier optimum of a box is within 1/sqrt(2 c) of clip(ur) in every channel
        assert np.all(np.abs(ub0 - np.clip(ur0, lo, hi)) <= 1.0 / np.sqrt(2.0 * c) + 1e-12)


@given(data=st.data(), initial=st.sampled_from(["optimal", "projected"]))
def test_initial_ub_inside_a_general_set_and_optimal_sigma_is_zero(data: Any, initial: str) -> None:
    """A ball and a half-space (no box): the projection is a small NLP, then Newton."""
    ur0 = np.array(data.draw(st.lists(st.floats(-5.0, 5.0), min_size=2, max_size=2)))
    center = np.array(data.draw(st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2)))
    radius = data.draw(st.floats(0.5, 2.0))
    limits = [Ball(center, radius), HalfSpace([1.0, 1.0], -(center.sum()) - 0.25 * radius)]
    layer = fc.InputTVO(limits, barrier=fc.LogBarrier(20.0, 0.0), gain=10.0, initial=initial)
    cascade = fc.Cascade(DoubleIntegrator(2), [TimeSignal(ur0, [0, 0], [1, 1], [0, 0]), layer])
    X0 = cascade.initial_state(np.zeros(4), 0.0)
    sig = cascade.closed_loop.signals.call({"X": X0, "t": 0.0})
    assert np.all(np.asarray(sig["input_tvo.constraints"]) < 0)
    if initial == "optimal":
        # Newton stops when its Armijo test on L reaches rounding, |sigma| ~ 1e-9 at worst
        assert np.max(np.abs(np.asarray(sig["input_tvo.sigma"]))) < 1e-8 * (1 + np.abs(ur0).max())


def test_optimal_initial_ub_reaches_the_newton_tolerance() -> None:
    box = Box([0.0, 0.25], [0.5, 1.25])
    layer = fc.InputTVO([box], barrier=fc.LogBarrier(1.0, 0.5), gain=10.0, initial="optimal")
    cascade = fc.Cascade(
        DoubleIntegrator(2), [TimeSignal([0.0, 0.0], [0, 0], [1, 1], [0, 0]), layer]
    )
    X0 = cascade.initial_state(np.zeros(4), 0.0)
    sigma0 = np.asarray(cascade.closed_loop.signals.call({"X": X0, "t": 0.0})["input_tvo.sigma"])
    assert np.max(np.abs(sigma0)) < 1e-10, sigma0


def hugging(ur0: float, initial: str, margin: float = 1e-3) -> tuple[fc.Cascade, float, float]:
    """A request ``ur0`` strictly inside the box [0, 1] but closer to a bound than the margin."""
    layer = fc.InputTVO(
        [Box([0.0], [1.0])],
        barrier=fc.LogBarrier(1.0, 0.0),
        gain=10.0,
        initial=initial,
        margin=margin,
    )
    cascade = fc.Cascade(DoubleIntegrator(1), [TimeSignal([ur0], [0.0], [1.0], [0.0]), layer])
    ub0 = cascade.initial_state(np.zeros(2), 0.0)[2]
    sig = cascade.closed_loop.signals.call({"X": [0.0, 0.0, ub0], "t": 0.0})
    return cascade, float(ub0), float(sig["input_tvo.sigma"])


@pytest.mark.parametrize("ur0", [1e-30, 1e-12, 1e-6, 1.0 - 1e-15])
def test_projected_request_hugging_a_bound_starts_a_margin_inside(ur0: float) -> None:
    cascade, ub0, _ = hugging(ur0, "projected")
    assert 1e-3 - 1e-15 <= ub0 <= 1.0 - 1e-3 + 1e-15, ub0
    result = fc.simulate(cascade, np.zeros(2), 0.5)
    assert np.all(result.input_constraints < 0)


@pytest.mark.parametrize(
    "ur0",
    [1e-30, 1e-12, 1e-6, 1.0 - 1e-15],
)
def test_optimal_request_hugging_a_bound_reaches_sigma_zero(ur0: float) -> None:
    cascade, ub0, sigma0 = hugging(ur0, "optimal")
    assert abs(sigma0) < 1e-9, sigma0
    assert 0.0 < ub0 < 1.0
    result = fc.simulate(cascade, np.zeros(2), 0.5)
    assert np.all(result.input_constraints < 0)


def test_empty_input_set_is_an_infeasible_start() -> None:
    limits = [HalfSpace([1.0], 1.0), HalfSpace([-1.0], 1.0)]  # u <= -1 and u >= 1
    layer = fc.InputTVO(limits, gain=10.0, check_convexity=False)
    cascade = fc.Cascade(DoubleIntegrator(1), [TimeSignal([0.0], [0.0], [1.0], [0.0]), layer])
    with pytest.raises(InfeasibleStartError, match="no input strictly inside"):
        cascade.initial_state(np.zeros(2), 0.0)


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ConfigurationError, match="gain b must be positive"):
        fc.InputTVO([], gain=0.0)
    with pytest.raises(ConfigurationError, match="gain b must be positive"):
        fc.InputTVO([], gain=float("nan"))
    with pytest.raises(ConfigurationError, match="initial must be 'optimal' or 'projected'"):
        fc.InputTVO([], initial="clip")
    with pytest.raises(ConfigurationError, match="not a flatctl Constraint"):
        fc.InputTVO(["box"])  # type: ignore[list-item]
    layer = fc.InputTVO([], cost=[[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(ConfigurationError, match="symmetric positive definite"):
        fc.Cascade(DoubleIntegrator(2), [TimeSignal([0, 0], [0, 0], [1, 1], [0, 0]), layer])
    layer = fc.InputTVO([Box([-1.0] * 3, [1.0] * 3)])
    with pytest.raises(ConfigurationError, match="size 3"):
        fc.Cascade(DoubleIntegrator(2), [TimeSignal([0, 0], [0, 0], [1, 1], [0, 0]), layer])
