"""Property tests of the method's invariants (issue 3, docs/theory.md §2–§3), by hypothesis.

(a) With the nominal input applied (a cascade with only the output layer),
    ``eta(t) = expm((Hhat ⊗ I_m) t) eta(0)`` to 1e-6 relative to ``max |eta(0)|``, for k = 1…4:
    every bundled plant (double integrator, WMR, planar quadrotor with a quintic reference) and
    in-test integrator chains; random Hurwitz poles, feasible constraints and references.
(a') The same with a stateful barrier in the output layer (theory M11): an
    :class:`~flatctl.layers.laws.AnticipatingBarrier` with random parameters and offset removal,
    or a user barrier whose per-constraint sharpness state reads ``ydot``.
(a'') With an anti-windup (theory M14), with or without a stateful barrier: along the nominal loop
    ``S(t) = (1 - (1 - s0) e^{-r t}) I`` and ``eta`` follows the *modified* target system
    ``d eta_{k-1}/dt = -sum_i a_i s(t)^{k-i} eta_i`` (integrated alongside to 1e-12); with a
    saturating input layer, ``S`` stays symmetric with its eigenvalues in ``[min(floor, s0), 1]``
    and contracts.
(a''') With a direction-preserving request (theory M15) whose box is far from every request of the
    run: the law is that of M7 / M11 exactly (``alpha = 1``), and ``eta`` follows the target.
(b) The input layer (``initial="projected"``, so ``sigma(0) != 0``):
    ``sigma(t) = exp(-b t) sigma(0)``.
(c) Strict feasibility: on every generated run that raises no error, every output and input
    constraint stays ``< 0``; a run that stops with ``ConstraintViolation`` was strictly feasible
    before the reported sample.
(d) Transparency: with bounds far away, ``|ub - ur|`` is small after a few ``1/b``.
(e) As ``c_u`` grows, ``ub -> clip(ur)`` (box): ``|ub - clip(ur)| <= 1/sqrt(2 c_u) + |sigma|/2``.
(f) RK4 and CVODES agree on smooth cases.

Starting states are feasible and regular: for the WMR and the quadrotor they are built from the
reference's flat flag at ``t = 0`` (``system.state_from_flat``) with a small position offset.
Runs are short (1–2 s) and stay within the reference's last knot.
"""

from __future__ import annotations

from collections import Counter
from functools import cache
from typing import Any

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla
from closed_forms import chain
from hypothesis import event, example, given, reject, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

import flatctl as fc
from flatctl.constraints import Ball, Box, HalfSpace
from flatctl.errors import ConstraintViolation, IntegrationError, SingularityError
from flatctl.layers import BuildContext, Layer
from flatctl.studies.campaign import CampaignScenario, check_result
from flatctl.system import FlatSystem
from flatctl.systems import DoubleIntegrator, PlanarQuadrotor, WheeledMobileRobot

# CVODES tolerances for the invariants. At rtol = 1e-10 the global error of eta reaches ~2e-6 of
# eta(0) when a barrier is close (eta_{k-1} differentiates the state k-1 times through 1/s^j
# terms); 1e-12 keeps it near 1e-8 and costs little (runs take ~50 ms).
TOL = {"rtol": 1e-12, "atol": 1e-14}


@cache
def plant(name: str) -> FlatSystem:
    """One instance per name (its compiled maps are built once)."""
    return {
        "chain1x2": lambda: chain(1, 2),
        "double_integrator_1": lambda: DoubleIntegrator(1),
        "double_integrator_2": lambda: DoubleIntegrator(2),
        "wmr": WheeledMobileRobot,
        "chain3x1": lambda: chain(3, 1),
        "chain3x2": lambda: chain(3, 2),
        "chain4x2": lambda: chain(4, 2),
        "planar_quadrotor": PlanarQuadrotor,
    }[name]()


PLANTS = [
    "chain1x2",
    "double_integrator_1",
    "double_integrator_2",
    "wmr",
    "chain3x1",
    "chain3x2",
    "chain4x2",
    "planar_quadrotor",
]


def flag(ref: fc.Reference, t: float, k: int) -> np.ndarray:
    """``(r, r', ..., r^(k-1))`` at ``t`` by AD of the symbolic reference, shape (k m,)."""
    tau = ca.SX.sym("t")
    terms = [ref(tau)]
    for _ in range(k - 1):
        terms.append(ca.jacobian(terms[-1], tau))
    return np.asarray(ca.Function("flag", [tau], [ca.vertcat(*terms)])(t), float).reshape(-1)


def hurwitz_poles(k: int, lo: float = -3.0, hi: float = -1.0) -> st.SearchStrategy[list[Any]]:
    @st.composite
    def poles(draw: Any) -> list[Any]:
        out: list[complex] = []
        while len(out) < k:
            re = draw(st.floats(lo, hi))
            if k - len(out) >= 2 and draw(st.booleans()):
                im = draw(st.floats(0.2, 1.5))
                out += [complex(re, im), complex(re, -im)]
            else:
                out.append(complex(re, 0.0))
        return [p.real for p in out] if all(p.imag == 0 for p in out) else out

    return poles()


class Scenario:
    """A random tracking problem for ``system``: reference, feasible constraints, a start."""

    def __init__(
        self, data: Any, system: FlatSystem, t_final: float = 2.0, smoothness: int = 0
    ) -> None:
        draw = data.draw
        k, m = system.order, system.n_inputs
        self.system, self.t_final = system, t_final
        n_knots = 9
        # knots every 0.5 s at least; the run ends before the last knot. Way-points sample a
        # smooth curve c + A sin(w t + phi), so the spline (not-a-knot) stays gentle at its ends.
        times = np.linspace(0.0, max(4.0, 1.5 * t_final), n_knots)
        amp = 0.3 if isinstance(system, PlanarQuadrotor) else 0.6

        def axes(name: str, lo: float, hi: float) -> np.ndarray:
            return np.array(draw(st.lists(st.floats(lo, hi), min_size=m, max_size=m), label=name))

        c, a = axes("centre", -1.0, 1.0), amp * axes("amplitude", -1.0, 1.0)
        w, phi = axes("frequency", 0.3, 1.5), axes("phase", -np.pi, np.pi)
        points = c + a * np.sin(np.outer(times, w) + phi)
        if isinstance(system, WheeledMobileRobot):  # keep moving: speed about 1 m/s
            heading = draw(st.floats(-np.pi, np.pi), label="heading")
            points = 0.3 * (points - c) + np.outer(times, [np.cos(heading), np.sin(heading)])
        degrees = [d for d in ([3, 5] if k <= 2 else [5, 7]) if d - 1 >= smoothness]
        degree = draw(st.sampled_from(degrees), label="degree")
        self.ref = fc.SplineReference(times, points, degree=degree)
        z0 = flag(self.ref, 0.0, k)
        # a WMR far ahead of its reference would stop to wait for it: speed 0 is singular
        reach = 0.1 if isinstance(system, WheeledMobileRobot) else 0.3
        offset = np.array(draw(st.lists(st.floats(-reach, reach), min_size=m, max_size=m)))
        offset[0] += 0.05 * np.sign(offset[0]) if offset[0] else 0.05  # eta(0) != 0
        z0[:m] += offset
        if not isinstance(system, (WheeledMobileRobot, PlanarQuadrotor)) and k > 1:
            z0[m:] += 0.2 * np.array(
                draw(st.lists(st.floats(-1.0, 1.0), min_size=(k - 1) * m, max_size=(k - 1) * m))
            )
        self.x0 = np.asarray(system.state_from_flat(z0), float).reshape(-1)
        self.y0 = z0[:m]
        # constraints at a margin from the start and from every sample of the reference
        samples = np.vstack([self.ref.numeric(np.linspace(0.0, t_final, 41)), self.y0])
        self.constraints: list[Any] = []
        for _ in range(draw(st.integers(0, 2), label="half-spaces")):
            normal = np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=m, max_size=m)))
            if np.linalg.norm(normal) < 0.1:
                continue
            # Components of ~1e-150 (squares below the normal double range) make CVODES itself
            # fail (TOO_MUCH_WORK, NaN trial states) on a plain 2-state linear ODE with such a
            # coupling; numerically they are 0. The run would raise IntegrationError, honestly.
            normal[np.abs(normal) < 1e-9] = 0.0
            normal /= np.linalg.norm(normal)
            margin = draw(st.floats(0.3, 1.5), label="margin")
            speed = draw(st.floats(-0.1, 0.1), label="wall speed")  # |speed| t_final < margin
            b0 = -np.max(samples @ normal) - margin
            self.constraints.append(HalfSpace(normal, lambda t, b0=b0, s=speed: b0 + s * t))
        if draw(st.booleans(), label="ball"):
            center = samples.mean(axis=0)
            radius = np.max(np.linalg.norm(samples - center, axis=1)) + draw(st.floats(0.3, 2.0))
            self.constraints.append(Ball(center, radius))
        self.poles = draw(hurwitz_poles(k), label="poles")
        self.barrier = fc.LogBarrier(
            draw(st.floats(1.0, 10.0), label="c0"), draw(st.floats(0.0, 0.5), label="rate")
        )

    def output_layer(self) -> fc.OutputTVO:
        return fc.OutputTVO(
            fc.Tracking(self.ref), self.constraints, barrier=self.barrier, poles=self.poles
        )


def nominal_at_start(scenario: Scenario) -> np.ndarray:
    cascade = fc.Cascade(scenario.system, [scenario.output_layer()])
    sig = cascade.closed_loop.signals.call({"X": scenario.x0, "t": 0.0})
    return np.asarray(sig["u_nominal"], float).reshape(-1)


def nominal_peak(scenario: Scenario) -> np.ndarray:
    """``max_t |ur(t)|`` per channel along the run with the nominal input applied."""
    cascade = fc.Cascade(scenario.system, [scenario.output_layer()])
    result = fc.simulate(cascade, scenario.x0, scenario.t_final)
    return np.abs(result.u_nominal).max(axis=0)


# ----------------------------------------------------------------------------- (a)


def target_drift(system: FlatSystem, layer: Any, result: fc.Result) -> float:
    """Largest ``|eta(t) - exp((Hhat ⊗ I) t) eta(0)|`` over the run, relative to ``|eta(0)|``.

    ``(Hhat ⊗ I_m) eta`` is ``Hhat E`` for ``E = eta`` as ``(k, m)``: the exact flow is stepped
    from sample to sample (every tenth).
    """
    k, m = system.order, system.n_inputs
    E0 = result.eta[0].reshape(k, m)
    scale = np.abs(E0).max()
    assert scale > 1e-3
    stride = 10
    step = sla.expm(layer.target_matrix(k) * (result.times[stride] - result.times[0]))
    want, worst = E0, 0.0
    for i in range(0, result.times.size, stride):
        worst = max(worst, np.abs(result.eta[i].reshape(k, m) - want).max() / scale)
        want = step @ want
    return worst


@given(data=st.data())
@pytest.mark.parametrize("name", PLANTS)
def test_a_eta_follows_the_target_system(name: str, data: Any) -> None:
    system = plant(name)
    scenario = Scenario(data, system, t_final=2.0)
    layer = scenario.output_layer()
    result = fc.simulate(fc.Cascade(system, [layer]), scenario.x0, scenario.t_final, **TOL)
    assert target_drift(system, layer, result) <= 1e-6
    assert result.max_violation() < 0


class ClosingSharpness(fc.StatefulBarrier):
    """A user law: per-constraint log-sharpness ``rho_i`` relaxing towards ``gamma`` times the
    constraint's closing rate (reads ``ydot``), the barrier of constraint ``i`` divided by
    ``e^{rho_i}``."""

    def __init__(self, gamma: float, rate: float) -> None:
        self.gamma, self.rate = gamma, rate

    def size(self, n_constraints: int, system: Any) -> int:
        return n_constraints

    def terms(self, layer: Any, system: Any, z: Any, xi: Any, t: Any) -> Any:
        m = system.n_inputs
        y = z[:m]
        f = layer.constraint_values(y, t)
        fdot = (
            ca.jtimes(f, ca.vertcat(y, t), ca.vertcat(z[m : 2 * m], 1)) if system.order > 1 else 0
        )
        phi = ca.sum1(layer.barrier.slack_barrier(-f) * ca.exp(-xi)) / layer.barrier.penalty(t)
        return phi, self.rate * (ca.tanh(self.gamma * fdot) - xi)

    def initial(self, layer: Any, system: Any, z: Any, t: Any) -> Any:
        return ca.DM.zeros(len(layer.constraint_labels()))


def stateful_law(data: Any, system: FlatSystem) -> fc.StatefulBarrier:
    draw = data.draw
    if system.order < 2 or draw(st.booleans(), label="user law"):
        return ClosingSharpness(draw(st.floats(-2.0, 2.0)), draw(st.floats(0.5, 5.0)))
    limits = draw(
        st.lists(st.floats(0.5, 5.0), min_size=system.n_inputs, max_size=system.n_inputs),
        label="input limits",
    )
    return fc.AnticipatingBarrier(
        beta=draw(st.floats(0.0, 3.0), label="beta"),
        horizon=draw(st.floats(0.3, 3.0), label="horizon"),
        offset=draw(st.sampled_from([None, "dual", "sharpness"]), label="offset"),
        eps=draw(st.floats(0.05, 1.0), label="eps"),
        gain=draw(st.floats(0.5, 5.0), label="gain"),
        tau=draw(st.floats(0.03, 0.3), label="tau"),
        input_limits=limits,
    )


class Replay:
    """A recorded draw of a test that draws with ``st.data()`` (which ``@example`` cannot
    give): ``draw`` returns the recorded values in order, for the plant they were drawn for."""

    def __init__(self, plant: str, *values: Any) -> None:
        self.plant, self.values = plant, values

    def start(self, name: str) -> Replay | None:
        """A fresh replay for a run on plant ``name``; None on another plant."""
        return Replay(self.plant, *self.values) if name == self.plant else None

    def draw(self, strategy: Any, label: str | None = None) -> Any:
        value, self.values = self.values[0], self.values[1:]
        return value


#: The draw that hit CV_TOO_MUCH_WORK with ``@seed(276340874196939808817820372252698729577)``
#: (not derandomized), shrunk: the user law ClosingSharpness(1.357, 2.659) makes ``M = d eta_1 /
#: d z_1 = H - alpha rate gamma sech^2(.) grad f grad f^T`` indefinite (eigenvalues 2 and -0.61
#: at the start) and its negative eigenvalue reaches 0 at t = 0.112 s, where ``v`` diverges: a
#: law singular along the run, which the run's error names.
SINGULAR_ALONG_THE_RUN = Replay(
    "double_integrator_2",
    [0.0, 0.0], [0.0, 0.0], [1.0, 1.0], [0.0, 0.0], 3,  # the reference: y_r = 0
    [0.0, 0.0], [0.0, 0.0],  # the start: y(0) = (0.05, 0), at rest
    1, [0.0, -0.2], 1.0, 0.0, False,  # one wall, y_1 >= -1, and no ball
    [-1.0, -1.0], 1.0, 0.0,  # poles, c0, rate
    True, True, 1.3567656143359397, 2.658743206423429,  # the user law: gamma, rate
    0.542310095518653, 4.676471360711935, 0.5, 1.0, "shortfall",  # the anti-windup
)  # fmt: skip

#: The same seed's first failing draw with ``HYPOTHESIS_PROFILE=heavy``, unshrunk: two walls on
#: ``y_0``, ClosingSharpness(1.518, 3.887); M's eigenvalues -4.9 and 2 at the start, the first
#: reaching 0 at t = 0.49 s.
SINGULAR_ALONG_THE_RUN_HEAVY = Replay(
    "double_integrator_2",
    [4.350826722840433e-288, 6.103515625e-05], [0.7837552417915528, 1e-08],
    [0.9746193678859989, 1.0097066162449302], [-2.225073858507203e-309, -2.700698570263029], 3,
    [0.11177276389011648, 0.3], [0.0, 0.0],
    2, [-0.34033098671724493, 0.0], 0.3748595717941542, 0.0, [-0.442554394549885, 0.0], 0.3, 0.0,
    False, [-3.0, -3.0], 1.0, 0.0,
    True, True, 1.5180054264672203, 3.887326182879805,
    0.5261752807428285, 4.289121079841685, 0.5630422920994584, 0.13874634676632028, "shortfall",
)  # fmt: skip


def run_or_reject_a_singular_law(
    system: FlatSystem, layer: fc.OutputTVO, scenario: Scenario
) -> fc.Result:
    """The run of ``layer`` alone; a drawn law singular at the start or along the run (``M``
    losing rank: ``v`` diverges) is refused by name and rejected, after checking that the same
    law without its anti-windup fails the same way (the anti-windup changes the target only,
    not ``M``)."""
    try:
        return fc.simulate(fc.Cascade(system, [layer]), scenario.x0, scenario.t_final, **TOL)
    except SingularityError as exc:
        # Some drawn user laws make M = d eta_{k-1}/d z_{k-1} singular at the start (v = -inf
        # there): refused by name before the integrator starts.
        assert exc.time == 0.0
        assert "is singular" in str(exc), exc
        said, error = "is singular", SingularityError
    except IntegrationError as exc:
        # ... or along the run: the integrator gives up where M reaches singular, and its
        # error names M losing rank as the cause.
        assert "is losing rank along the run" in str(exc), exc
        said, error = "is losing rank along the run", IntegrationError
    event(f"rejected: M {said}")
    if layer.anti_windup is not None:
        layer.anti_windup = None
        with pytest.raises(error, match=said):
            fc.simulate(fc.Cascade(system, [layer]), scenario.x0, scenario.t_final, **TOL)
    reject()


#: A draw of the stateful-barrier property (derandomized, shrunk) whose user law
#: ClosingSharpness(1.5, 3.0) takes M's second eigenvalue from 0.29 up to 1.64 and then to 0 at
#: t = 0.437 s: a law singular along the run.
STATEFUL_SINGULAR_ALONG_THE_RUN = Replay(
    "double_integrator_2",
    [0.0, 0.0], [0.0, 0.206075915120967], [0.9010279395746024, 1.3963233062534837], [0.0, 0.0], 3,
    [0.0, 0.0], [0.0, 0.0],
    1, [0.0, -0.2860036456530262], 0.7829020962610526, 0.0, True, 1.5819908968018292,
    [-3.0, -3.0], 1.7840636069059186, 0.0,
    True, 1.5, 3.0,
)  # fmt: skip


@pytest.mark.parametrize("name", ["double_integrator_2", "wmr", "chain3x1", "chain1x2"])
@given(data=st.data())
@example(data=STATEFUL_SINGULAR_ALONG_THE_RUN)
def test_a_eta_follows_the_target_system_with_a_stateful_barrier(name: str, data: Any) -> None:
    if isinstance(data, Replay):
        data = data.start(name)
        if data is None:
            return
    system = plant(name)
    scenario = Scenario(data, system, t_final=1.5)
    layer = scenario.output_layer()
    layer.law = stateful_law(data, system)
    result = run_or_reject_a_singular_law(system, layer, scenario)
    assert target_drift(system, layer, result) <= 1e-6
    assert result.max_violation() < 0


def scaled_target_flow(
    coefficients: np.ndarray, scale: Any, E0: np.ndarray, times: np.ndarray
) -> np.ndarray:
    """``eta`` of the target whose poles are scaled by ``scale(t)``, shape (len(times), k, m)."""
    k, m = E0.shape

    def field(t: float, e: np.ndarray) -> np.ndarray:
        E = e.reshape(k, m)
        s = scale(t)
        out = np.empty_like(E)
        out[:-1] = E[1:]
        out[-1] = -sum(coefficients[i] * s ** (k - i) * E[i] for i in range(k))
        return out.reshape(-1)

    sol = solve_ivp(
        field,
        (times[0], times[-1]),
        E0.reshape(-1),
        method="DOP853",
        t_eval=times,
        rtol=1e-12,
        atol=1e-14,
    )
    assert sol.success, sol.message
    return sol.y.T.reshape(-1, k, m)


@pytest.mark.parametrize("name", ["double_integrator_2", "wmr", "chain3x1", "chain1x2"])
@given(data=st.data())
@example(data=SINGULAR_ALONG_THE_RUN)
@example(data=SINGULAR_ALONG_THE_RUN_HEAVY)
def test_a_eta_follows_the_slowed_target_with_an_anti_windup(name: str, data: Any) -> None:
    if isinstance(data, Replay):
        data = data.start(name)
        if data is None:
            return
    system = plant(name)
    scenario = Scenario(data, system, t_final=1.5)
    layer = scenario.output_layer()
    if data.draw(st.booleans(), label="stateful barrier"):
        layer.law = stateful_law(data, system)
    start = data.draw(st.floats(0.3, 1.0), label="start")
    recovery = data.draw(st.floats(0.5, 5.0), label="recovery")
    layer.anti_windup = fc.AntiWindup(
        floor=data.draw(st.floats(0.1, 0.9), label="floor"),
        recovery=recovery,
        tolerance=data.draw(st.floats(0.05, 1.0), label="tolerance"),
        start=start,
        directions=data.draw(st.sampled_from(fc.AntiWindup.DIRECTIONS), label="directions"),
    )
    result = run_or_reject_a_singular_law(system, layer, scenario)
    k, m = system.order, system.n_inputs
    times = result.times
    s_of_t = lambda t: 1.0 - (1.0 - start) * np.exp(-recovery * (t - times[0]))  # noqa: E731
    S = result.signals["output_tvo.target_scale"].reshape(-1, m, m)
    want_S = s_of_t(times)[:, None, None] * np.eye(m)
    assert np.abs(S - want_S).max() <= 1e-8
    E = result.eta.reshape(-1, k, m)
    scale = np.abs(E[0]).max()
    assert scale > 1e-3
    want = scaled_target_flow(layer.target_coefficients(k), s_of_t, E[0], times)
    worst = np.abs(E - want).max() / scale
    assert worst <= 1e-6, worst
    assert result.max_violation() < 0


@settings(max_examples=15)
@given(
    floor=st.floats(0.1, 0.9),
    recovery=st.floats(0.5, 5.0),
    tolerance=st.floats(0.05, 0.5),
    start=st.floats(0.2, 1.0),
    limit=st.floats(0.2, 0.6),
    directions=st.sampled_from(fc.AntiWindup.DIRECTIONS),
)
def test_a_anti_windup_contracts_within_its_bounds_under_saturation(
    floor: float, recovery: float, tolerance: float, start: float, limit: float, directions: str
) -> None:
    system = plant("double_integrator_2")
    out = fc.OutputTVO(
        fc.Tracking(fc.ConstantReference([1.0, -0.5])),
        poles=[-3.0, -3.0],
        anti_windup=fc.AntiWindup(floor, recovery, tolerance, start, directions),
    )
    box = fc.InputTVO([Box(lower=[-limit, -limit], upper=[limit, limit])], gain=30.0)
    result = fc.simulate(fc.Cascade(system, [out, box]), [0.0, 0.0, 0.0, 0.0], 2.0, **TOL)
    assert result.max_violation() < 0
    m = 2
    S = result.signals["output_tvo.target_scale"].reshape(-1, m, m)
    assert np.abs(S - np.transpose(S, (0, 2, 1))).max() <= 1e-9
    eig = np.linalg.eigvalsh(0.5 * (S + np.transpose(S, (0, 2, 1))))
    assert eig.min() >= min(floor, start) - 1e-7
    assert eig.max() <= 1.0 + 1e-9
    # the request (|u| ~ 9 at the start) is far outside the box: along the undelivered direction
    # S falls below the scale of the nominal loop, 1 - (1 - s0) e^{-r t}
    free = 1.0 - (1.0 - start) * np.exp(-recovery * result.times)
    assert np.min(eig[:, 0] - free) < -0.01


@pytest.mark.parametrize("name", ["double_integrator_2", "wmr", "chain3x1", "chain1x2"])
@given(data=st.data())
def test_a_eta_follows_the_target_with_a_far_direction_preserving_box(name: str, data: Any) -> None:
    system = plant(name)
    scenario = Scenario(data, system, t_final=1.5)
    layer = scenario.output_layer()
    if data.draw(st.booleans(), label="stateful barrier"):
        layer.law = stateful_law(data, system)
    # a box 100 times every nominal input of the run (the plain layer's, the same run when
    # alpha = 1): rho stays below the onset and nothing is scaled
    try:
        plain = fc.simulate(fc.Cascade(system, [layer]), scenario.x0, scenario.t_final, **TOL)
    except SingularityError:
        reject()
    peak = np.abs(plain.u_nominal).max(axis=0)
    layer.preserve = fc.DirectionPreserving(
        limits=100.0 * (peak + 1.0),
        onset=data.draw(st.floats(0.2, 0.9), label="onset"),
        width=0.2,
    )
    result = fc.simulate(fc.Cascade(system, [layer]), scenario.x0, scenario.t_final, **TOL)
    assert target_drift(system, layer, result) <= 1e-6
    assert np.abs(result.u_nominal - plain.u_nominal).max() <= 1e-6 * (1.0 + peak.max())


# ----------------------------------------------------------------------------- (b)


#: The looser tolerances of the convergence check: every CVODES tolerance 1000 times ``TOL``'s.
LOOSE = {name: 1e3 * value for name, value in TOL.items()}


def sigma_excess(result: fc.Result, b: float, rel: float = 1e-6) -> float:
    """Largest ``|sigma(t) - exp(-b t) sigma(0)|`` beyond what integration error allows.

    Allowed: ``rel`` of ``sigma(0)`` (1e-6), plus 1e-8 of the sensitivity of ``sigma`` to the
    state: ``d sigma / d ub = Lam = 2 + (1/c_u)(1/s-^2 + 1/s+^2)`` (box) is huge when ``ub``
    saturates (CVODES' global error of ``ub``, ~1e-9 relative at rtol 1e-12 on a saturated run,
    then shows in ``sigma``), ``d sigma / d ur = -2``. A run past this allowance is checked by
    :func:`assert_sigma_converges` instead.
    """
    m = result.u.shape[1]
    s_minus, s_plus = -result.input_constraints[:, :m], -result.input_constraints[:, m:]
    lam = 2.0 + (1.0 / result.c_input[:, None]) * (1.0 / s_minus**2 + 1.0 / s_plus**2)
    allowed = rel * np.abs(result.sigma[0]).max() + 1e-8 * (
        lam * (1.0 + np.abs(result.u)) + 2.0 * (1.0 + np.abs(result.u_nominal))
    )
    err = np.abs(result.sigma - np.exp(-b * result.times)[:, None] * result.sigma[0])
    return float(np.max(err - allowed))


def sigma_departure(result: fc.Result, b: float) -> float:
    """``max_t |sigma(t) - exp(-b t) sigma(0)|`` relative to ``max |sigma(0)|``."""
    err = np.abs(result.sigma - np.exp(-b * result.times)[:, None] * result.sigma[0])
    return float(err.max() / np.abs(result.sigma[0]).max())


def assert_sigma_converges(
    tight: fc.Result, cascade: fc.Cascade, x0: Any, t_final: float, b: float
) -> None:
    """``sigma`` follows ``exp(-b t) sigma(0)`` up to integration error, shown by convergence.

    ``tight`` is the run of ``cascade`` from ``x0`` at :data:`TOL`. A departure past
    :func:`sigma_excess`'s allowance (a stiff channel, such as the quadrotor's torque on
    J = 0.01 kg m^2, makes CVODES' global error a larger multiple of its tolerance) must be
    integration error: the same case run at :data:`LOOSE` (1000 times the tolerances) must
    depart at least 10 times more. A wrong law departs by the same amount at every tolerance
    and fails here.
    """
    if sigma_excess(tight, b) <= 0:
        return
    loose = fc.simulate(cascade, x0, t_final, **LOOSE)
    d_tight, d_loose = sigma_departure(tight, b), sigma_departure(loose, b)
    assert d_tight <= 0.1 * d_loose, (
        f"sigma departs {d_tight:.3g} of sigma(0) at rtol {TOL['rtol']:g} and {d_loose:.3g} at "
        f"rtol {LOOSE['rtol']:g}: the departure does not shrink with the tolerance"
    )


@pytest.mark.parametrize("name", ["double_integrator_2", "wmr", "chain3x2", "planar_quadrotor"])
@given(data=st.data())
def test_b_sigma_decays_exponentially(name: str, data: Any) -> None:
    system = plant(name)
    scenario = Scenario(data, system, t_final=1.0)
    scenario.constraints = []  # a clipped nominal could push y out; sigma's law is the same
    ur0 = nominal_at_start(scenario)
    m = system.n_inputs
    scale = 1.0 + nominal_peak(scenario)  # wide enough that ub rarely saturates
    below = np.array(data.draw(st.lists(st.floats(2.0, 5.0), min_size=m, max_size=m))) * scale
    ratio = np.array(
        data.draw(
            st.lists(st.sampled_from([0.5, 0.7, 1.5, 2.0]), min_size=m, max_size=m),
            label="asymmetry",
        )
    )
    # the barrier's bias ub* - ur ~ 1/(c_u width) must stay small for the plant (the quadrotor's
    # torque acts on J = 0.01 kg m^2): a weak barrier on a narrow box would flip it
    c_u0 = data.draw(st.floats(10.0, 100.0), label="c_u0")
    b = data.draw(st.floats(5.0, 40.0), label="gain")
    layer = fc.InputTVO(
        [Box(ur0 - below, ur0 + ratio * below)],
        initial="projected",
        gain=b,
        barrier=fc.LogBarrier(c_u0, data.draw(st.floats(0.0, 1.0), label="rate")),
        regular_margin=None,  # the closed form of sigma(0) below is the box's alone
    )
    cascade = fc.Cascade(system, [scenario.output_layer(), layer])
    result = fc.simulate(cascade, scenario.x0, scenario.t_final, **TOL)
    sigma0 = result.sigma[0]
    # ub(0) = ur(0) inside an asymmetric box: sigma(0) = beta(0) = -(1/c)(1/s- - 1/s+) != 0
    assert np.allclose(result.u[0], ur0, rtol=1e-12, atol=1e-12)
    beta0 = -(1.0 / c_u0) * (1.0 / below - 1.0 / (ratio * below))
    assert np.allclose(sigma0, beta0, rtol=1e-9, atol=0.0)
    assert_sigma_converges(result, cascade, scenario.x0, scenario.t_final, b)


@given(data=st.data())
def test_b_sigma_decays_from_a_saturated_start(data: Any) -> None:
    """``ur(0)`` outside the box: ``ub(0)`` is projected to the margin, ``sigma(0)`` is large."""
    system = plant("double_integrator_2")
    scenario = Scenario(data, system, t_final=1.0)
    scenario.constraints = []
    ur0 = nominal_at_start(scenario)
    gap = np.array(data.draw(st.lists(st.floats(0.1, 2.0), min_size=2, max_size=2)))
    width = np.array(data.draw(st.lists(st.floats(1.0, 5.0), min_size=2, max_size=2)))
    hi = ur0 - gap  # ur(0) above the box in both channels
    b = data.draw(st.floats(5.0, 40.0), label="gain")
    layer = fc.InputTVO(
        [Box(hi - width, hi)],
        initial="projected",
        gain=b,
        barrier=fc.LogBarrier(data.draw(st.floats(1.0, 50.0), label="c_u0"), 0.3),
    )
    result = fc.simulate(
        fc.Cascade(system, [scenario.output_layer(), layer]), scenario.x0, scenario.t_final, **TOL
    )
    sigma0 = result.sigma[0]
    assert np.all(sigma0 > 0.1)  # ub(0) at the upper margin, below ur(0)
    assert sigma_excess(result, b) <= 0, (sigma_excess(result, b), sigma0)
    assert np.all(result.input_constraints < 0)


# ----------------------------------------------------------------------------- (c)


def test_c_runs_are_strictly_feasible_or_fail_by_name() -> None:
    """Tight, moving limits: every run that completes is strictly feasible at every sample; a
    run that cannot keep its constraints raises a named error whose partial result is strictly
    feasible up to the failure. A quarter of the runs must complete, so that the property is not
    met by runs that all fail."""
    outcomes: Counter[str] = Counter()

    @given(
        data=st.data(),
        name=st.sampled_from(["double_integrator_2", "wmr"]),
        method=st.sampled_from(["cvodes", "rk4"]),
    )
    def run(data: Any, name: str, method: str) -> None:
        system = plant(name)
        scenario = Scenario(data, system, t_final=1.5)
        # tighten: a wall through the start's neighbourhood, moving at random, and a random box
        normal = np.array(data.draw(st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2)))
        normal = (
            normal / np.linalg.norm(normal) if np.linalg.norm(normal) > 0.1 else np.array([1, 0.0])
        )
        slack = data.draw(st.floats(0.02, 1.0), label="wall slack")
        speed = data.draw(st.floats(-2.0, 2.0), label="wall speed")
        b0 = -normal @ scenario.y0 - slack
        wall = HalfSpace(normal, lambda t: b0 + speed * t)
        out = fc.OutputTVO(
            fc.Tracking(scenario.ref),
            [*scenario.constraints, wall],
            barrier=scenario.barrier,
            poles=scenario.poles,
        )
        ur0 = nominal_at_start(scenario)
        half = np.array(data.draw(st.lists(st.floats(0.2, 20.0), min_size=2, max_size=2)))
        shift = np.array(data.draw(st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2)))
        center = ur0 + shift * half
        inp = fc.InputTVO(
            [Box(center - half, center + half)],
            gain=data.draw(st.floats(5.0, 40.0)),
            barrier=fc.LogBarrier(data.draw(st.floats(1.0, 50.0)), 0.5),
        )
        try:
            result = fc.simulate(
                fc.Cascade(system, [out, inp]), scenario.x0, scenario.t_final, method=method
            )
        except ConstraintViolation as exc:
            kind = "output" if exc.constraint in exc.partial.output_labels else "input"
            event(f"ConstraintViolation ({kind})")
            outcomes["violation"] += 1
            partial = exc.partial
            assert exc.value >= 0 and exc.time == partial.times[-1]
            assert np.all(partial.output_constraints[:-1] < 0)
            assert np.all(partial.input_constraints[:-1] < 0)
            return
        except (IntegrationError, SingularityError) as exc:
            event(type(exc).__name__)
            outcomes["error"] += 1
            assert exc.time is not None and np.isfinite(exc.time), "the error names its time"
            partial = exc.partial
            assert partial is not None, "a failed run keeps what it integrated"
            assert np.all(partial.output_constraints < 0)
            assert np.all(partial.input_constraints < 0)
            return
        event("completed")
        outcomes["completed"] += 1
        # checked independently of the simulator's guard: the campaign's check evaluates every
        # constraint afresh on the returned states and inputs (and the run's length, finiteness,
        # regularity), not the guard's own constraint arrays
        independent = CampaignScenario(
            index=0,
            system_name=name,
            system=system,
            cascade=fc.Cascade(system, [out, inp]),
            x0=scenario.x0,
            t_final=scenario.t_final,
            simulation={},
            output_constraints=[*scenario.constraints, wall],
            input_constraints=list(inp.constraints),
            output_relaxed=False,
            input_relaxed=False,
        )
        problems, _ = check_result(independent, result)
        assert problems == [], problems
        assert result.max_violation() < 0
        assert result.output_constraints.shape[1] == len(scenario.constraints) + 1

    run()
    total = sum(outcomes.values())
    assert outcomes["completed"] >= total / 4, dict(outcomes)


# ----------------------------------------------------------------------------- (d)


class OffsetStart(fc.InputTVO):
    """Starts ``ub`` at ``ur(0) + delta`` (a user's choice of initial state)."""

    def __init__(self, delta: np.ndarray, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.delta = np.asarray(delta, float)

    def initial_state(self, system: Any, inputs: dict[str, np.ndarray], t0: float) -> np.ndarray:
        return np.asarray(inputs["u"], float) + self.delta


@given(data=st.data(), name=st.sampled_from(["double_integrator_2", "wmr", "chain3x2"]))
def test_d_far_bounds_are_transparent(data: Any, name: str) -> None:
    system = plant(name)
    scenario = Scenario(data, system, t_final=1.0)
    m = system.n_inputs
    delta = np.array(data.draw(st.lists(st.floats(-0.5, 0.5), min_size=m, max_size=m)))
    delta[0] = 0.5 if abs(delta[0]) < 0.05 else delta[0]
    b = data.draw(st.floats(10.0, 40.0), label="gain")
    far = 1e3
    layer = OffsetStart(
        delta,
        constraints=[Box([-far] * m, [far] * m)],
        gain=b,
        barrier=fc.LogBarrier(data.draw(st.floats(1.0, 50.0), label="c_u0"), 0.5),
        # the regularity guard is a limit too, and near whenever the drawn reference brings the
        # WMR to rest: this property is about far bounds only
        regular_margin=None,
    )
    result = fc.simulate(
        fc.Cascade(system, [scenario.output_layer(), layer]), scenario.x0, scenario.t_final, **TOL
    )
    gap = np.abs(result.u - result.u_nominal).max(axis=1)
    assert gap[0] == pytest.approx(np.abs(delta).max(), rel=1e-9)
    late = result.times >= 5.0 / b
    assert late.any()
    # ub - ur = (sigma - beta) / 2 with |beta| <= 2 |ub| / (c far^2) tiny: exp(-5) |delta| at most
    assert gap[late].max() <= np.exp(-5.0) * np.abs(delta).max() * 1.01 + 1e-5, gap[late].max()
    assert np.all(np.diff(gap[late]) <= 1e-7)  # and it keeps shrinking


# ----------------------------------------------------------------------------- (e)


class TimeSignal(Layer):
    """Requests ``ur(t) = bias + amp sin(freq t)``: it crosses the box back and forth."""

    input_ports = ()
    output_ports = ("u",)

    def __init__(self, bias: float, amp: float, freq: float) -> None:
        super().__init__("time_signal")
        self.bias, self.amp, self.freq = bias, amp, freq

    def outputs(self, ctx: BuildContext, inputs: dict[str, Any]) -> dict[str, Any]:
        return {"u": self.bias + self.amp * ca.sin(self.freq * ctx.t)}


@given(data=st.data(), closed_loop=st.booleans())
def test_e_large_penalty_clips_the_request(data: Any, closed_loop: bool) -> None:
    lo, width = data.draw(st.floats(-2.0, 0.0), label="lo"), data.draw(st.floats(0.5, 3.0))
    hi = lo + width
    c0 = 10 ** data.draw(st.floats(0.0, 3.0), label="log10 c_u0")
    b = data.draw(st.floats(10.0, 40.0), label="gain")
    if closed_loop:  # the output layer asks for more than the box allows
        times = np.linspace(0.0, 3.0, 7)
        pts = np.array(data.draw(st.lists(st.floats(-3.0, 3.0), min_size=7, max_size=7)))
        upstream: Layer = fc.OutputTVO(
            fc.Tracking(fc.SplineReference(times, pts, degree=5)), poles=[-4.0, -4.0]
        )
        system, x0 = plant("double_integrator_1"), np.array([pts[0] + 1.0, 0.0])
    else:
        upstream = TimeSignal(
            (lo + hi) / 2,
            data.draw(st.floats(1.0, 3.0)) * width,
            data.draw(st.floats(1.0, 5.0), label="freq"),
        )
        system, x0 = plant("double_integrator_1"), np.zeros(2)
    worst = []
    for c in (c0, 100.0 * c0):
        layer = fc.InputTVO([Box([lo], [hi])], barrier=fc.LogBarrier(c, 0.0), gain=b)
        result = fc.simulate(fc.Cascade(system, [upstream, layer]), x0, 1.5, **TOL)
        if closed_loop:
            ur = result.u_nominal[:, 0]
        else:
            ur = upstream.bias + upstream.amp * np.sin(upstream.freq * result.times)
        err = np.abs(result.u[:, 0] - np.clip(ur, lo, hi))
        bound = 1.0 / np.sqrt(2.0 * c) + np.abs(result.sigma[:, 0]) / 2 + 1e-9
        assert np.all(err <= bound), np.max(err - bound)
        assert np.any(ur > hi) or np.any(ur < lo) or closed_loop
        worst.append(err.max())
    # A sharper barrier clips closer; the 1/sqrt(c) rate itself is the per-sample bound above
    # (the error alone need not fall by 10: while ub catches up with a far request, the |sigma|
    # transient dominates it).
    assert worst[1] <= worst[0] + 1e-9


# ----------------------------------------------------------------------------- (f)


@given(
    data=st.data(),
    name=st.sampled_from(["double_integrator_2", "wmr", "chain3x2", "planar_quadrotor"]),
)
def test_f_rk4_and_cvodes_agree(data: Any, name: str) -> None:
    """Smooth: the reference is C^(k+1), so the input layer's urdot (it contains r^(k+1)) is
    continuous; with a cubic for k = 2, a fixed RK4 step ending on a knot is off by O(dt)."""
    system = plant(name)
    scenario = Scenario(data, system, t_final=1.0, smoothness=system.order + 1)
    ur0 = nominal_at_start(scenario)
    m = system.n_inputs
    half = 3.0 * (1.0 + nominal_peak(scenario))
    inp = fc.InputTVO([Box(ur0 - half, ur0 + half)], gain=20.0, barrier=fc.LogBarrier(10.0, 0.3))
    cascade = fc.Cascade(system, [scenario.output_layer(), inp])
    a = fc.simulate(cascade, scenario.x0, scenario.t_final, **TOL)
    b = fc.simulate(cascade, scenario.x0, scenario.t_final, method="rk4", dt=1e-3)
    assert a.times.shape == b.times.shape and np.allclose(a.times, b.times, rtol=0, atol=1e-12)
    for name_, x, y in (
        ("states", a.states, b.states),
        ("controller_states", a.controller_states, b.controller_states),
        ("u", a.u, b.u),
    ):
        scale = 1.0 + np.abs(x).max(axis=0)
        assert np.all(np.abs(x - y) <= 1e-6 * scale), (name_, np.max(np.abs(x - y) / scale))
    assert a.u.shape == (a.times.size, m)
