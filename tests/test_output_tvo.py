"""Tests of the output layer :class:`flatctl.OutputTVO` (docs/theory.md §2, M5–M8).

The oracle for the AD law M7 is the closed form of docs/theory.md for k = 1 (the
prediction–correction Newton flow ``ydot = -H^-1 (a_0 g + g_t)``) and k = 2
(``yddot = -H^-1 [a_0 g + a_1 (H ydot + g_t) + D^3F[ydot, ydot] + 2 H_t ydot + g_tt]``), with
every ingredient (``g``, ``H``, their time derivatives, ``D^3 F``) written out by hand in numpy for
a sinusoidal reference, half-spaces with moving offsets and keep-in balls, under a log barrier with
a growing penalty. Nothing of the oracle goes through CasADi AD.

Also: the target matrix ``Hhat`` and the refusals at setup (non-Hurwitz poles, a wrong number of
poles, a reference less smooth than the flat order, a non-convex constraint, a relaxed barrier of
too low degree, size mismatches), each pinned by its message.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import pytest
from closed_forms import chain
from hypothesis import given
from hypothesis import strategies as st

import flatctl as fc
from flatctl.constraint import Constraint
from flatctl.constraints import Ball, HalfSpace
from flatctl.errors import (
    ConfigurationError,
    NonConvexConstraintError,
    ReferenceSmoothnessError,
)
from flatctl.systems import DoubleIntegrator, PlanarQuadrotor, WheeledMobileRobot

# ----------------------------------------------------------------------------- in-test plants


class SineReference(fc.Reference):
    """``r_j(t) = bias_j + amp_j sin(freq_j t + phase_j)``: smooth, with known derivatives."""

    smoothness = float("inf")

    def __init__(self, bias: np.ndarray, amp: np.ndarray, freq: np.ndarray, phase: np.ndarray):
        self.bias, self.amp, self.freq, self.phase = bias, amp, freq, phase
        self.dim = bias.size

    def __call__(self, t: Any) -> Any:
        return ca.vertcat(
            *[
                self.bias[j] + self.amp[j] * ca.sin(self.freq[j] * t + self.phase[j])
                for j in range(self.dim)
            ]
        )

    def derivatives(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        arg = self.freq * t + self.phase
        return (
            self.bias + self.amp * np.sin(arg),
            self.amp * self.freq * np.cos(arg),
            -self.amp * self.freq**2 * np.sin(arg),
        )


class KeepOut(Constraint):
    """``r^2 - ||y - c||^2 <= 0``: stay out of a ball, a concave (non-convex) constraint."""

    def __init__(self, center: Any, radius: float) -> None:
        self.center, self.radius = np.asarray(center, float), float(radius)
        self.dim = self.center.size

    @property
    def size(self) -> int:
        return 1

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        return self.radius**2 - ca.sumsqr(signal - ca.DM(self.center))


# ----------------------------------------------------------------------------- the oracle


class Problem:
    """A random barrier problem, strictly feasible at a drawn point ``(y, t)``."""

    def __init__(self, data: Any, m: int) -> None:
        draw = data.draw
        floats = st.floats(-2.0, 2.0, allow_nan=False)
        vec = st.lists(floats, min_size=m, max_size=m).map(np.array)
        self.m = m
        self.t = draw(st.floats(0.0, 4.0), label="t")
        self.y = draw(vec, label="y")
        self.ydot = draw(vec, label="ydot")
        self.ref = SineReference(
            draw(vec),
            draw(vec),
            draw(st.lists(st.floats(0.2, 3.0), min_size=m, max_size=m).map(np.array)),
            draw(vec),
        )
        lower = draw(st.lists(st.floats(-0.5, 0.5), min_size=m * m, max_size=m * m))
        L = np.tril(np.reshape(lower, (m, m)), -1) + np.diag(
            draw(st.lists(st.floats(0.5, 2.0), min_size=m, max_size=m))
        )
        self.W = L @ L.T
        self.c0 = draw(st.floats(0.5, 20.0), label="c0")
        self.alpha = draw(st.floats(0.0, 1.0), label="rate")
        self.halfspaces = []  # (normal, b0, b1, w): offset b(t) = b0 + b1 sin(w t)
        for _ in range(draw(st.integers(0, 3), label="n_halfspaces")):
            a = draw(vec.filter(lambda v: np.linalg.norm(v) > 0.1))
            b1, w = draw(st.floats(-1.0, 1.0)), draw(st.floats(0.0, 2.0))
            slack = draw(st.floats(0.05, 2.0))
            b0 = -slack - a @ self.y - b1 * np.sin(w * self.t)
            self.halfspaces.append((a, b0, b1, w))
        self.balls = []  # (center, radius), y strictly inside
        for _ in range(draw(st.integers(0, 2), label="n_balls")):
            d = draw(vec)
            self.balls.append((self.y + d, np.linalg.norm(d) + draw(st.floats(0.05, 2.0))))

    def constraints(self) -> list[Constraint]:
        out: list[Constraint] = []
        for a, b0, b1, w in self.halfspaces:
            out.append(HalfSpace(a, lambda t, b0=b0, b1=b1, w=w: b0 + b1 * ca.sin(w * t)))
        for center, radius in self.balls:
            out.append(Ball(center, radius))
        return out

    def layer(self, **kwargs: Any) -> fc.OutputTVO:
        return fc.OutputTVO(
            fc.Tracking(self.ref, weight=self.W),
            self.constraints(),
            barrier=fc.LogBarrier(c0=self.c0, rate=self.alpha),
            **kwargs,
        )

    def ingredients(self) -> dict[str, Any]:
        """``g, H, g_t, H_t, g_tt, D^3F[ydot, ydot]`` and ``F``, by hand (docs/theory.md §2)."""
        y, u, t, m, W = self.y, self.ydot, self.t, self.m, self.W
        q = np.exp(-self.alpha * t) / self.c0  # 1 / c(t)
        q1, q2 = -self.alpha * q, self.alpha**2 * q
        r, r1, r2 = self.ref.derivatives(t)
        F = (y - r) @ W @ (y - r)
        g, H = 2 * W @ (y - r), 2 * W.copy()
        gt, gtt, Ht, D3 = -2 * W @ r1, -2 * W @ r2, np.zeros((m, m)), np.zeros(m)
        for a, b0, b1, w in self.halfspaces:
            s = -(a @ y + b0 + b1 * np.sin(w * t))
            st_, stt = -b1 * w * np.cos(w * t), b1 * w**2 * np.sin(w * t)
            aa = np.outer(a, a)
            F += -q * np.log(s)
            g += q * a / s
            H += q * aa / s**2
            gt += q1 * a / s - q * a * st_ / s**2
            Ht += q1 * aa / s**2 - 2 * q * aa * st_ / s**3
            gtt += (
                q2 * a / s - 2 * q1 * a * st_ / s**2 + q * (-a * stt / s**2 + 2 * a * st_**2 / s**3)
            )
            D3 += 2 * q * a * (a @ u) ** 2 / s**3
        for center, radius in self.balls:
            d = y - center
            s = radius**2 - d @ d
            hess = 2 * np.eye(m) / s + 4 * np.outer(d, d) / s**2
            F += -q * np.log(s)
            g += q * 2 * d / s
            H += q * hess
            gt += q1 * 2 * d / s
            gtt += q2 * 2 * d / s
            Ht += q1 * hess
            D3 += q * (
                8 * u * (d @ u) / s**2 + 4 * d * (u @ u) / s**2 + 16 * d * (d @ u) ** 2 / s**3
            )
        return {"F": F, "g": g, "H": H, "gt": gt, "Ht": Ht, "gtt": gtt, "D3": D3}


def hurwitz_poles(k: int) -> st.SearchStrategy[list[complex]]:
    """``k`` poles with real parts in [-4, -0.3]: reals, or conjugate pairs."""

    @st.composite
    def poles(draw: Any) -> list[complex]:
        out: list[complex] = []
        while len(out) < k:
            re = draw(st.floats(-4.0, -0.3))
            if k - len(out) >= 2 and draw(st.booleans()):
                im = draw(st.floats(0.1, 2.0))
                out += [complex(re, im), complex(re, -im)]
            else:
                out.append(complex(re, 0.0))
        return out

    return poles()


def as_poles(poles: list[complex]) -> Any:
    return [p.real for p in poles] if all(p.imag == 0 for p in poles) else poles


def close(got: np.ndarray, want: np.ndarray, rtol: float = 1e-9) -> bool:
    got, want = np.asarray(got, float).reshape(-1), np.asarray(want, float).reshape(-1)
    return bool(np.all(np.abs(got - want) <= rtol * (1.0 + np.max(np.abs(want), initial=0.0))))


# ----------------------------------------------------------------------------- M7 vs closed forms


@pytest.mark.parametrize("m", [1, 2])  # m = 1 is a 1x1 z: z[m:] must still be empty
@given(data=st.data())
def test_k1_law_is_the_prediction_correction_newton_flow(data: Any, m: int) -> None:
    problem = Problem(data, m)
    poles = data.draw(hurwitz_poles(1), label="poles")
    plant = chain(1, m)
    layer = problem.layer(poles=as_poles(poles))
    fc.Cascade(plant, [layer])  # runs setup
    v, eta, F = (np.asarray(a).reshape(-1) for a in layer.flat_law(plant)(problem.y, problem.t))
    ing = problem.ingredients()
    a0 = -poles[0].real
    want = -np.linalg.solve(ing["H"], a0 * ing["g"] + ing["gt"])
    assert close(F, ing["F"]), (F, ing["F"])
    assert close(eta, ing["g"]), (eta, ing["g"])
    assert close(v, want), (v, want)


@given(
    data=st.data(),
    plant_name=st.sampled_from(["double_integrator_1", "double_integrator_2", "wmr", "chain_2"]),
)
def test_k2_law_matches_the_closed_form(data: Any, plant_name: str) -> None:
    plant = {
        "double_integrator_1": lambda: DoubleIntegrator(1),
        "double_integrator_2": lambda: DoubleIntegrator(2),
        "wmr": WheeledMobileRobot,
        "chain_2": lambda: chain(2, 2),
    }[plant_name]()
    m = plant.n_inputs
    problem = Problem(data, m)
    poles = data.draw(hurwitz_poles(2), label="poles")
    layer = problem.layer(poles=as_poles(poles))
    fc.Cascade(plant, [layer])
    a0, a1 = layer.target_coefficients(plant.order)
    assert np.allclose(np.poly(poles).real[1:], [a1, a0])  # s^2 + a1 s + a0
    z = np.r_[problem.y, problem.ydot]
    v, eta, _ = (np.asarray(a).reshape(-1) for a in layer.flat_law(plant)(z, problem.t))
    ing = problem.ingredients()
    g, H, u = ing["g"], ing["H"], problem.ydot
    eta1 = H @ u + ing["gt"]
    want = -np.linalg.solve(H, a0 * g + a1 * eta1 + ing["D3"] + 2 * ing["Ht"] @ u + ing["gtt"])
    assert close(eta, np.r_[g, eta1]), (eta, np.r_[g, eta1])
    assert close(v, want), (v, want)


@given(data=st.data(), plant_name=st.sampled_from(["double_integrator", "wmr"]))
def test_nominal_input_is_psi_inverse_of_the_closed_form(data: Any, plant_name: str) -> None:
    """M8 in a built cascade: ``u_nominal = psi^-1(phi(x), v)`` with ``v`` the k = 2 closed form."""
    plant = DoubleIntegrator(2) if plant_name == "double_integrator" else WheeledMobileRobot()
    problem = Problem(data, 2)
    layer = problem.layer(poles=[-1.5, -2.5])
    cascade = fc.Cascade(plant, [layer])
    ing = problem.ingredients()
    g, H, ydot = ing["g"], ing["H"], problem.ydot
    a0, a1 = 1.5 * 2.5, 4.0
    v = -np.linalg.solve(
        H, a0 * g + a1 * (H @ ydot + ing["gt"]) + ing["D3"] + 2 * ing["Ht"] @ ydot + ing["gtt"]
    )
    if plant_name == "double_integrator":
        x, want = np.r_[problem.y, ydot], v
    else:
        speed = np.linalg.norm(ydot)
        if speed < 1e-3:
            return
        th = np.arctan2(ydot[1], ydot[0])
        e, e_perp = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
        x, want = np.r_[problem.y, th, speed], np.array([e @ v, e_perp @ v / speed])
    sig = cascade.closed_loop.signals.call({"X": x, "t": problem.t})
    assert close(sig["u_nominal"], want), (sig["u_nominal"], want)
    assert close(sig["u"], want)
    assert close(sig["output_tvo.eta"], np.r_[g, H @ ydot + ing["gt"]])


@given(k=st.integers(1, 4), m=st.integers(1, 2), data=st.data())
def test_target_matrix_is_the_companion_of_the_poles(k: int, m: int, data: Any) -> None:
    poles = data.draw(hurwitz_poles(k), label="poles")
    layer = fc.OutputTVO(fc.Tracking(np.zeros(m)), poles=as_poles(poles))
    fc.Cascade(chain(k, m), [layer])
    hhat = layer.target_matrix(k)
    assert hhat.shape == (k, k)
    assert np.array_equal(hhat[:-1, 1:], np.eye(k - 1)) and not np.any(np.tril(hhat[:-1], 0))
    # characteristic polynomial det(sI - Hhat) = prod (s - p_i): last row is -(a_0, ..., a_{k-1})
    want = np.poly(np.asarray(poles)).real
    assert np.allclose(hhat[-1], -want[1:][::-1], rtol=1e-12, atol=1e-12)
    assert np.allclose(np.poly(hhat), want, rtol=1e-8, atol=1e-8)


def test_default_poles_are_minus_three_and_double_pole_coefficients() -> None:
    layer = fc.OutputTVO(fc.Tracking(np.zeros(2)))
    fc.Cascade(DoubleIntegrator(2), [layer])
    assert np.allclose(layer.target_coefficients(2), [9.0, 6.0])  # (s + 3)^2: a_0 = p^2, a_1 = 2 p
    layer = fc.OutputTVO(fc.Tracking(np.zeros(2)), coefficients=[4.0, 4.0])
    fc.Cascade(DoubleIntegrator(2), [layer])
    assert np.allclose(layer.target_matrix(2), [[0.0, 1.0], [-4.0, -4.0]])


@given(k=st.integers(1, 4), data=st.data())
def test_law_on_chains_reproduces_the_target_system_in_one_step(k: int, data: Any) -> None:
    """Along the chain, ``d/dt eta_{k-1} = H v + D0 eta_{k-1}`` must equal ``-sum a_i eta_i``.

    Checked by AD-independent central differences of ``eta_{k-1}`` along the exact chain flow.
    """
    m = 2
    poles = data.draw(hurwitz_poles(k), label="poles")
    plant = chain(k, m)
    ref = SineReference(np.zeros(m), np.array([0.5, -0.3]), np.array([1.0, 0.7]), np.zeros(m))
    layer = fc.OutputTVO(
        fc.Tracking(ref),
        [Ball([0.0, 0.0], 3.0)],
        barrier=fc.LogBarrier(2.0, 0.3),
        poles=as_poles(poles),
    )
    fc.Cascade(plant, [layer])
    law = layer.flat_law(plant)
    z = np.asarray(data.draw(st.lists(st.floats(-1.0, 1.0), min_size=k * m, max_size=k * m)))
    t = data.draw(st.floats(0.0, 3.0), label="t")
    v, eta, _ = (np.asarray(a).reshape(-1) for a in law(z, t))
    zdot = np.r_[z[m:], v]
    h = 1e-5
    eta_p = np.asarray(law(z + h * zdot, t + h)[1]).reshape(-1)
    eta_m = np.asarray(law(z - h * zdot, t - h)[1]).reshape(-1)
    rate = (eta_p - eta_m) / (2 * h)
    want = np.kron(layer.target_matrix(k), np.eye(m)) @ eta
    # eta_i rates are exact for i < k-1 only through the chain (zdot_i = z_{i+1}); all by FD.
    assert np.allclose(rate, want, rtol=1e-5, atol=1e-5 * (1 + np.abs(eta).max())), (rate, want)


# ----------------------------------------------------------------------------- refusals


@given(k=st.integers(1, 4), data=st.data())
def test_non_hurwitz_poles_are_refused(k: int, data: Any) -> None:
    poles = [p.real for p in data.draw(hurwitz_poles(k))]
    i = data.draw(st.integers(0, k - 1))
    poles[i] = data.draw(st.floats(0.0, 5.0), label="unstable pole")
    layer = fc.OutputTVO(fc.Tracking(np.zeros(2)), poles=poles)
    with pytest.raises(ConfigurationError, match="not Hurwitz"):
        fc.Cascade(chain(k, 2), [layer])


@given(k=st.integers(2, 4), data=st.data())
def test_non_hurwitz_coefficients_are_refused(k: int, data: Any) -> None:
    a = np.poly([p.real for p in data.draw(hurwitz_poles(k))]).real[1:][::-1]
    a[data.draw(st.integers(0, k - 1))] *= -1.0  # a Hurwitz polynomial has all a_i > 0
    layer = fc.OutputTVO(fc.Tracking(np.zeros(1)), coefficients=a)
    with pytest.raises(ConfigurationError, match="not Hurwitz"):
        fc.Cascade(chain(k, 1), [layer])


@given(k=st.integers(1, 4), n=st.integers(1, 6))
def test_wrong_number_of_poles_is_refused(k: int, n: int) -> None:
    if n == k:
        n = k + 1
    layer = fc.OutputTVO(fc.Tracking(np.zeros(2)), poles=[-2.0] * n)
    with pytest.raises(ConfigurationError, match=f"need {k} poles for flat order {k}, got {n}"):
        fc.Cascade(chain(k, 2), [layer])


def test_unpaired_complex_poles_and_both_poles_and_coefficients_are_refused() -> None:
    layer = fc.OutputTVO(fc.Tracking(np.zeros(2)), poles=[-1 + 1j, -2.0])
    with pytest.raises(ConfigurationError, match="conjugate pairs"):
        fc.Cascade(DoubleIntegrator(2), [layer])
    layer = fc.OutputTVO(fc.Tracking(np.zeros(2)), poles=[-1, -2], coefficients=[2, 3])
    with pytest.raises(ConfigurationError, match="exactly one of"):
        fc.Cascade(DoubleIntegrator(2), [layer])


def _spline(degree: int, m: int = 2) -> fc.SplineReference:
    times = np.linspace(0.0, 4.0, 9)
    return fc.SplineReference(times, np.c_[np.sin(times), np.cos(times)][:, :m], degree=degree)


@pytest.mark.parametrize(
    ("plant", "degree", "order"),
    [(PlanarQuadrotor(), 3, 4), (chain(3, 2), 3, 3), (chain(4, 2), 3, 4)],
    ids=["quadrotor-cubic", "triple-integrator-cubic", "quadruple-cubic"],
)
def test_reference_less_smooth_than_the_order_is_refused(
    plant: Any, degree: int, order: int
) -> None:
    layer = fc.OutputTVO(fc.Tracking(_spline(degree)))
    with pytest.raises(ReferenceSmoothnessError, match=rf"C\^{degree - 1} .*needs C\^{order}"):
        fc.Cascade(plant, [layer])


@pytest.mark.parametrize(
    ("plant", "degree"),
    [
        (DoubleIntegrator(2), 3),
        (WheeledMobileRobot(), 3),
        (chain(3, 2), 5),
        (PlanarQuadrotor(), 5),
        (chain(4, 2), 7),
    ],
    ids=["di-cubic", "wmr-cubic", "triple-quintic", "quadrotor-quintic", "quadruple-septic"],
)
def test_smooth_enough_reference_is_accepted(plant: Any, degree: int) -> None:
    layer = fc.OutputTVO(fc.Tracking(_spline(degree)))
    fc.Cascade(plant, [layer])
    assert layer.target_matrix(plant.order).shape == (plant.order, plant.order)


@given(data=st.data())
def test_non_convex_constraint_is_refused(data: Any) -> None:
    center = data.draw(st.lists(st.floats(-2, 2), min_size=2, max_size=2))
    radius = data.draw(st.floats(0.1, 2.0))
    layer = fc.OutputTVO(fc.Tracking(np.zeros(2)), [KeepOut(center, radius)])
    with pytest.raises(NonConvexConstraintError, match="not convex"):
        fc.Cascade(DoubleIntegrator(2), [layer])
    # the spot check can be turned off, and a convex keep-in ball passes
    fc.Cascade(
        DoubleIntegrator(2),
        [fc.OutputTVO(fc.Tracking(np.zeros(2)), [KeepOut(center, radius)], check_convexity=False)],
    )
    fc.Cascade(
        DoubleIntegrator(2), [fc.OutputTVO(fc.Tracking(np.zeros(2)), [Ball(center, radius)])]
    )


@pytest.mark.parametrize(
    ("plant", "degree", "ok"),
    [
        (DoubleIntegrator(2), 2, False),
        (DoubleIntegrator(2), 4, True),
        (chain(1, 2), 2, False),
        (chain(1, 2), 4, True),
        (PlanarQuadrotor(), 4, False),
        (PlanarQuadrotor(), 6, True),
        (chain(3, 1), 4, False),
    ],
)
def test_relaxed_barrier_of_too_low_degree_is_refused(plant: Any, degree: int, ok: bool) -> None:
    ref = _spline(7, plant.n_inputs)
    layer = fc.OutputTVO(
        fc.Tracking(ref),
        [HalfSpace([1.0] * plant.n_inputs, -10.0)],
        barrier=fc.RelaxedLogBarrier(c0=5.0, delta=0.1, degree=degree),
    )
    if ok:
        fc.Cascade(plant, [layer])
    else:
        with pytest.raises(
            ConfigurationError, match=rf"degree={degree}.*needs degree >= {plant.order + 2}"
        ):
            fc.Cascade(plant, [layer])


def test_size_mismatches_and_bad_arguments_are_refused() -> None:
    layer = fc.OutputTVO(fc.Tracking(np.zeros(3)))
    with pytest.raises(ConfigurationError, match="reference has 3 entries"):
        fc.Cascade(DoubleIntegrator(2), [layer])
    layer = fc.OutputTVO(fc.Tracking(np.zeros(2)), [HalfSpace([1.0, 0.0, 0.0], -1.0)])
    with pytest.raises(ConfigurationError, match="size 3"):
        fc.Cascade(DoubleIntegrator(2), [layer])
    with pytest.raises(ConfigurationError, match="must be a flatctl Cost"):
        fc.OutputTVO(np.zeros(2))  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="not a flatctl Constraint"):
        fc.OutputTVO(fc.Tracking(np.zeros(2)), ["wall"])  # type: ignore[list-item]
    with pytest.raises(ConfigurationError, match="Hurwitz"):
        fc.OutputTVO(fc.Tracking(np.zeros(2)), poles=[1.0, -1.0]).target_matrix(2)


# ----------------------------------------------------------------------------- stateful barriers


class ReadsTooHigh(fc.StatefulBarrier):
    """A bad user law: its state's rate reads ``yddot`` (or its barrier reads ``ydot``)."""

    def __init__(self, where: str) -> None:
        self.where = where

    def size(self, n_constraints: int, system: Any) -> int:
        return n_constraints

    def terms(self, layer: Any, system: Any, z: Any, xi: Any, t: Any) -> Any:
        m = system.n_inputs
        f = layer.constraint_values(z[:m], t)
        if self.where == "barrier":
            return ca.sum1(-ca.log(-f)) + ca.sumsqr(z[m : 2 * m]), -xi
        return ca.sum1(-ca.log(-f) * ca.exp(-xi)), z[2 * m : 2 * m + 1] - xi

    def initial(self, layer: Any, system: Any, z: Any, t: Any) -> Any:
        return ca.DM.zeros(1)


@pytest.mark.parametrize(
    ("law", "plant", "message"),
    [
        (ReadsTooHigh("barrier"), DoubleIntegrator(2), "reads the flat state beyond y"),
        (ReadsTooHigh("rate"), chain(3, 1), "eta_1 depends on z_2"),
        ("sharp", DoubleIntegrator(2), "law must be a StatefulBarrier"),
    ],
)
def test_stateful_barriers_that_break_M11_are_refused(law: Any, plant: Any, message: str) -> None:
    m = plant.n_inputs
    wall = HalfSpace(np.eye(m)[0], -1.0)
    with pytest.raises(ConfigurationError, match=message):
        layer = fc.OutputTVO(fc.Tracking(np.zeros(m)), [wall], law=law)
        fc.Cascade(plant, [layer]).closed_loop  # noqa: B018


@pytest.mark.parametrize(
    ("name", "value", "message"),
    [
        ("beta", -1.0, "beta must be >= 0"),
        ("horizon", 0.0, "horizon must be > 0"),
        ("eps", 1.5, r"eps must be in \(0, 1\]"),
        ("offset", "lagrange", "offset must be one of"),
        ("tau", float("nan"), "tau must be > 0"),
        ("input_limits", [1.0, -2.0], "input_limits must be positive"),
    ],
)
def test_anticipating_barrier_checks_each_parameter_on_assignment(
    name: str, value: Any, message: str
) -> None:
    law = fc.AnticipatingBarrier()
    with pytest.raises(ConfigurationError, match=message):
        setattr(law, name, value)
    with pytest.raises(ConfigurationError, match=message):
        fc.AnticipatingBarrier(**{name: value})
    version = law.version
    law.beta = 2.0
    assert law.version == version + 1


@pytest.mark.parametrize(
    ("name", "value", "message"),
    [
        ("floor", 1.0, "floor must be in"),
        ("floor", 0.0, "floor must be in"),
        ("recovery", -1.0, "recovery must be"),
        ("tolerance", float("inf"), "tolerance must be"),
        ("start", 1.5, "start must be in"),
    ],
)
def test_anti_windup_checks_each_parameter_on_assignment(
    name: str, value: Any, message: str
) -> None:
    aw = fc.AntiWindup()
    with pytest.raises(ConfigurationError, match=message):
        setattr(aw, name, value)
    with pytest.raises(ConfigurationError, match=message):
        fc.AntiWindup(**{name: value})
    layer = fc.OutputTVO(fc.Tracking(np.zeros(2)))
    with pytest.raises(ConfigurationError, match="anti_windup must be an AntiWindup"):
        layer.anti_windup = 0.5


def test_anti_windup_is_read_from_a_scenario_and_its_keys_need_it() -> None:
    import tomllib
    from pathlib import Path

    from flatctl.errors import ScenarioError
    from flatctl.scenario.builder import build_scenario

    root = Path(__file__).resolve().parents[1]
    data = tomllib.loads((root / "scenarios" / "double_integrator.toml").read_text())
    data["output_layer"].update(anti_windup=True, windup_floor=0.4, windup_recovery=3.0)
    layer = build_scenario(data, "di").cascade.layers[0]
    assert (layer.anti_windup.floor, layer.anti_windup.recovery) == (0.4, 3.0)
    del data["output_layer"]["anti_windup"]
    with pytest.raises(ScenarioError, match="needs anti_windup = true"):
        build_scenario(data, "di")
    data["output_layer"].update(anti_windup=True, windup_floor=2.0)
    with pytest.raises(ScenarioError, match="floor must be in"):
        build_scenario(data, "di")


def test_anticipating_barrier_needs_input_limits_and_flat_order_two() -> None:
    wall = HalfSpace([1.0, 0.0], -1.0)
    layer = fc.OutputTVO(fc.Tracking(np.zeros(2)), [wall], law=fc.AnticipatingBarrier())
    with pytest.raises(ConfigurationError, match="no input limits"):
        fc.Cascade(DoubleIntegrator(2), [layer]).closed_loop  # noqa: B018
    layer.law.input_limits = [1.0, 1.0]
    with pytest.raises(ConfigurationError, match="flat order >= 2"):
        fc.Cascade(chain(1, 2), [layer]).closed_loop  # noqa: B018
