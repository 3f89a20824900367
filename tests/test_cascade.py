"""Tests of :class:`flatctl.Cascade` and :class:`flatctl.CascadeBuilder`.

The builder refuses cycles (naming the path), unconnected inputs (naming the port) and unknown
layers or ports; a built cascade prints its wires and draws itself; a built cascade nests inside
another as a layer with the same closed loop; and a user-written stateful layer (a first-order
low-pass) between the two IC-TVO layers works, with the input layer getting ``urdot`` through AD
including the low-pass state, so ``sigma(t) = exp(-b t) sigma(0)`` still holds.
"""

from __future__ import annotations

import re
from itertools import pairwise
from typing import Any

import matplotlib.axes
import matplotlib.pyplot as plt
import numpy as np
import pytest
from closed_forms import chain, m10
from hypothesis import given
from hypothesis import strategies as st

import flatctl as fc
from flatctl.constraints import Box, HalfSpace
from flatctl.errors import AlgebraicLoopError, ConfigurationError
from flatctl.layers import BuildContext, Layer
from flatctl.systems import DoubleIntegrator, WheeledMobileRobot


class Mixer(Layer):
    """Passes ``u`` through; reads (and ignores) a second signal ``w``."""

    input_ports = ("u", "w")
    output_ports = ("u",)

    def outputs(self, ctx: BuildContext, inputs: dict[str, Any]) -> dict[str, Any]:
        return {"u": inputs["u"]}


class LowPass(Layer):
    """First-order low-pass ``wdot = (u - w) / tau`` on the requested input; outputs ``w``."""

    input_ports = ("u",)
    output_ports = ("u",)

    def __init__(self, tau: float, name: str = "low_pass") -> None:
        super().__init__(name)
        self.tau = float(tau)

    def declare(self, ctx: BuildContext) -> None:
        ctx.new_state(self.name, ctx.system.n_inputs)

    def outputs(self, ctx: BuildContext, inputs: dict[str, Any]) -> dict[str, Any]:
        return {"u": ctx.state_of(self.name)}

    def state_rate(self, ctx: BuildContext, inputs: dict[str, Any]) -> None:
        w = ctx.state_of(self.name)
        ctx.set_rate(w, (inputs["u"] - w) / self.tau)

    def initial_state(self, system: Any, inputs: dict[str, np.ndarray], t0: float) -> np.ndarray:
        return np.asarray(inputs["u"], float)


class SelfDifferentiating(LowPass):
    """Asks for the time derivative of its own state: an algebraic loop."""

    def state_rate(self, ctx: BuildContext, inputs: dict[str, Any]) -> None:
        w = ctx.state_of(self.name)
        ctx.set_rate(w, ctx.ddt(w, "its own state"))


class Forgetful(LowPass):
    """Declares a state and never sets its rate."""

    def state_rate(self, ctx: BuildContext, inputs: dict[str, Any]) -> None:
        return None


def output_layer(**kwargs: Any) -> fc.OutputTVO:
    times = np.linspace(0.0, 4.0, 9)
    ref = fc.SplineReference(times, np.c_[np.sin(times), 0.5 * np.cos(times)], degree=5)
    return fc.OutputTVO(
        fc.Tracking(ref),
        [HalfSpace([0.0, 1.0], -2.0)],
        barrier=fc.LogBarrier(3.0, 0.3),
        poles=[-2.0, -3.0],
        **kwargs,
    )


def input_layer(**kwargs: Any) -> fc.InputTVO:
    kwargs.setdefault("gain", 15.0)
    return fc.InputTVO([Box([-6.0, -5.0], [6.0, 5.0])], barrier=fc.LogBarrier(10.0, 0.3), **kwargs)


# ----------------------------------------------------------------------------- refusals


@given(n=st.integers(1, 5), data=st.data())
def test_a_cycle_is_refused_with_its_path(n: int, data: Any) -> None:
    """A chain l0 -> ... -> l{n-1} -> plant with one back edge l_j.u -> l_i.w (j >= i)."""
    i = data.draw(st.integers(0, n - 1), label="i")
    j = data.draw(st.integers(i, n - 1), label="j")
    builder = fc.CascadeBuilder(DoubleIntegrator(1))
    builder.add(fc.OutputTVO(fc.Tracking(np.zeros(1))))
    names = [builder.add(Mixer(name=f"l{q}")) for q in range(n)]
    builder.connect("output_tvo.u", "l0.u")
    for q in range(n - 1):
        builder.connect(f"l{q}.u", f"l{q + 1}.u")
    for q in range(n):
        builder.connect(f"l{j}.u" if q == i else "plant.x", f"l{q}.w")
    builder.connect(f"l{n - 1}.u", "plant.u")
    with pytest.raises(AlgebraicLoopError, match="form a cycle") as info:
        builder.build()
    path = re.search(r"cycle (\S+(?: -> \S+)+):", str(info.value))
    assert path, str(info.value)
    nodes = path.group(1).split(" -> ")
    assert nodes[0] == nodes[-1]
    assert set(nodes) == set(names[i : j + 1])
    for a, b in pairwise(nodes):  # every step is a wire of the cycle
        ia, ib = int(a[1:]), int(b[1:])
        assert ib == ia + 1 or (ia == j and ib == i)


def test_missing_input_is_refused_naming_the_port() -> None:
    builder = fc.CascadeBuilder(DoubleIntegrator(2))
    builder.add(output_layer())
    builder.add(input_layer())
    builder.connect("input_tvo.u", "plant.u")
    with pytest.raises(AlgebraicLoopError, match=r"input input_tvo\.u is not connected"):
        builder.build()
    builder = fc.CascadeBuilder(DoubleIntegrator(2))
    builder.add(output_layer())
    with pytest.raises(AlgebraicLoopError, match="no layer feeds the plant input"):
        builder.build()


def test_unknown_layers_and_ports_are_refused() -> None:
    def build(source: str, destination: str) -> None:
        builder = fc.CascadeBuilder(DoubleIntegrator(2))
        builder.add(output_layer())
        builder.connect(source, destination)
        if destination != "plant.u":
            builder.connect("output_tvo.u", "plant.u")
        builder.build()

    with pytest.raises(AlgebraicLoopError, match="output_tvo has no output port 'w'"):
        build("output_tvo.w", "plant.u")
    with pytest.raises(AlgebraicLoopError, match="unknown layer 'nope'"):
        build("nope.u", "plant.u")
    with pytest.raises(AlgebraicLoopError, match="output_tvo has no input port 'u'"):
        build("plant.x", "output_tvo.u")
    with pytest.raises(AlgebraicLoopError, match="plant has no output port 'u'"):
        build("plant.u", "plant.u")
    with pytest.raises(ConfigurationError, match=r"a signal is named 'layer\.port'"):
        build("output_tvo", "plant.u")
    builder = fc.CascadeBuilder(DoubleIntegrator(2))
    builder.add(output_layer())
    builder.connect("output_tvo.u", "plant.u")
    with pytest.raises(ConfigurationError, match=r"already fed by 'output_tvo\.u'"):
        builder.connect("output_tvo.v", "plant.u")
    with pytest.raises(ConfigurationError, match="already in the cascade"):
        builder.add(output_layer())
    with pytest.raises(ConfigurationError, match="not a flatctl Layer"):
        builder.add("layer")  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="needs a FlatSystem"):
        fc.CascadeBuilder("plant")  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="at least one layer"):
        fc.Cascade(DoubleIntegrator(2), [])


def test_algebraic_loop_through_a_layer_state_is_refused() -> None:
    cascade = fc.Cascade(DoubleIntegrator(2), [output_layer(), SelfDifferentiating(0.1)])
    with pytest.raises(AlgebraicLoopError, match=r"algebraic loop.*'low_pass'"):
        _ = cascade.closed_loop
    cascade = fc.Cascade(DoubleIntegrator(2), [output_layer(), Forgetful(0.1)])
    with pytest.raises(AlgebraicLoopError, match="low_pass"):
        _ = cascade.closed_loop


# ----------------------------------------------------------------------------- inspection


def test_connection_table_lists_every_wire() -> None:
    cascade = fc.Cascade(DoubleIntegrator(2), [output_layer(), LowPass(0.2), input_layer()])
    rows = [
        tuple(part.strip() for part in line.split("->"))
        for line in cascade.connection_table().splitlines()
    ]
    assert rows[0] == ("from", "to")
    assert set(rows[1:]) == {
        ("plant.x", "output_tvo.x"),
        ("plant.x", "input_tvo.x"),
        ("output_tvo.u", "low_pass.u"),
        ("low_pass.u", "input_tvo.u"),
        ("input_tvo.u", "plant.u"),
    }
    assert len(rows) == 6


def test_draw_returns_an_axes() -> None:
    cascade = fc.Cascade(DoubleIntegrator(2), [output_layer(), input_layer()])
    ax = cascade.draw()
    assert isinstance(ax, matplotlib.axes.Axes)
    labels = {text.get_text() for text in ax.texts}
    assert {"plant", "output_tvo", "input_tvo"} <= labels
    _, given_ax = plt.subplots()
    assert cascade.draw(ax=given_ax) is given_ax
    plt.close("all")


# ----------------------------------------------------------------------------- nesting


@given(data=st.data())
def test_a_nested_cascade_gives_the_same_closed_loop(data: Any) -> None:
    plant = DoubleIntegrator(2)
    flat = fc.Cascade(plant, [output_layer(), LowPass(0.3), input_layer()])
    whole = fc.Cascade(
        plant, [fc.Cascade(plant, [output_layer(), LowPass(0.3), input_layer()], name="inner")]
    )
    head = fc.Cascade(
        plant, [fc.Cascade(plant, [output_layer(), LowPass(0.3)], name="head"), input_layer()]
    )
    X = np.array(data.draw(st.lists(st.floats(-1.5, 1.5), min_size=8, max_size=8)))
    t = data.draw(st.floats(0.0, 3.0))
    want = np.asarray(flat.closed_loop.rhs(X, t)).reshape(-1)
    for nested in (whole, head):
        assert nested.closed_loop.state_labels == flat.closed_loop.state_labels
        got = np.asarray(nested.closed_loop.rhs(X, t)).reshape(-1)
        assert np.allclose(got, want, rtol=1e-13, atol=1e-13), (got, want)
        for key in ("u", "u_nominal", "guards", "input_tvo.sigma", "output_tvo.eta"):
            a = np.asarray(nested.closed_loop.signals.call({"X": X, "t": t})[key])
            b = np.asarray(flat.closed_loop.signals.call({"X": X, "t": t})[key])
            assert np.allclose(a, b, rtol=1e-13, atol=1e-13), key


def test_a_nested_cascade_simulates_like_the_flat_one() -> None:
    plant = DoubleIntegrator(2)
    flat = fc.Cascade(plant, [output_layer(), input_layer()])
    nested = fc.Cascade(plant, [fc.Cascade(plant, [output_layer(), input_layer()], name="inner")])
    x0 = np.array([0.3, -0.2, 0.5, 0.1])
    a = fc.simulate(flat, x0, 1.0, rtol=1e-10, atol=1e-12)
    b = fc.simulate(nested, x0, 1.0, rtol=1e-10, atol=1e-12)
    assert np.allclose(a.states, b.states, rtol=1e-9, atol=1e-11)
    assert np.allclose(a.u, b.u, rtol=1e-9, atol=1e-10)
    assert np.allclose(a.sigma, b.sigma, rtol=1e-9, atol=1e-11)


def test_duplicate_layer_names_across_nesting_are_refused_clearly() -> None:
    plant = DoubleIntegrator(2)
    outer = fc.Cascade(plant, [fc.Cascade(plant, [output_layer(), input_layer()]), input_layer()])
    with pytest.raises(ConfigurationError, match=r"two stateful layers are named 'input_tvo'"):
        _ = outer.closed_loop


def test_a_layer_reused_in_two_cascades_keeps_each_law() -> None:
    layer = fc.OutputTVO(fc.Tracking(np.zeros(2)))  # default poles: -3 repeated k times
    first = fc.Cascade(DoubleIntegrator(2), [layer])
    fc.Cascade(chain(3, 2), [layer])
    xdot = np.asarray(first.closed_loop.rhs(np.array([1.0, 1.0, 0.0, 0.0]), 0.0)).reshape(-1)
    # (s + 3)^2: yddot = -a_0 (y - r) with a_0 = 9 when H = 2 I and ydot = 0
    assert np.allclose(xdot[2:], [-9.0, -9.0])


# ----------------------------------------------------------------------------- a user layer


@given(data=st.data(), plant_name=st.sampled_from(["double_integrator", "wmr"]))
def test_input_layer_differentiates_through_a_user_low_pass(data: Any, plant_name: str) -> None:
    """``urdot`` of the input layer is the low-pass rate ``(ur_out - w) / tau`` (its state)."""
    plant = DoubleIntegrator(2) if plant_name == "double_integrator" else WheeledMobileRobot()
    tau = data.draw(st.floats(0.05, 1.0), label="tau")
    b = data.draw(st.floats(1.0, 40.0), label="gain")
    # the closed form below is the box's alone: no regularity guard
    cascade = fc.Cascade(
        plant, [output_layer(), LowPass(tau), input_layer(gain=b, regular_margin=None)]
    )
    loop = cascade.closed_loop
    n = plant.n_states
    assert loop.state_labels[n : n + 2] == ("low_pass[0]", "low_pass[1]")
    x = np.array(data.draw(st.lists(st.floats(-1.5, 1.5), min_size=n, max_size=n)))
    if plant_name == "wmr":
        x[3] = abs(x[3]) + 0.2
    w = np.array(data.draw(st.lists(st.floats(-4.0, 4.0), min_size=2, max_size=2)))
    ub = np.array([data.draw(st.floats(-5.9, 5.9)), data.draw(st.floats(-4.9, 4.9))])
    t = data.draw(st.floats(0.0, 3.0), label="t")
    X = np.r_[x, w, ub]
    ur_out = np.asarray(loop.signals.call({"X": X, "t": t})["u_nominal"]).reshape(-1)
    Xdot = np.asarray(loop.rhs(X, t)).reshape(-1)
    assert np.allclose(Xdot[n : n + 2], (ur_out - w) / tau, rtol=1e-13, atol=1e-13)
    want, _ = m10(
        ub,
        w,
        (ur_out - w) / tau,
        np.array([-6.0, -5.0]),
        np.array([6.0, 5.0]),
        10.0 * np.exp(0.3 * t),
        0.3,
        b,
    )
    assert np.allclose(Xdot[n + 2 :], want, rtol=1e-12, atol=1e-12 * (1 + np.abs(want).max()))


def w_of(result: fc.Result) -> np.ndarray:
    """The low-pass state: what the input layer is asked to track."""
    return result.controller_states[:, :2]


@given(data=st.data())
def test_sigma_decays_exactly_through_a_user_low_pass(data: Any) -> None:
    tau = data.draw(st.floats(0.1, 1.0), label="tau")
    b = data.draw(st.floats(5.0, 30.0), label="gain")
    cascade = fc.Cascade(
        DoubleIntegrator(2),
        [output_layer(), LowPass(tau), input_layer(gain=b, initial="projected")],
    )
    x0 = np.array(data.draw(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4)))
    result = fc.simulate(cascade, x0, 1.0, rtol=1e-12, atol=1e-14)
    sigma0 = result.sigma[0]
    assert np.abs(sigma0).max() > 0
    want = np.exp(-b * result.times)[:, None] * sigma0
    # 1e-6 of sigma(0), plus integration error: sigma = 2 (ub - ur) + beta is sensitive to ub by
    # Lam = 2 + (1/c_u)(1/s-^2 + 1/s+^2), huge when ub saturates (see the invariants' test (b))
    s_minus, s_plus = -result.input_constraints[:, :2], -result.input_constraints[:, 2:]
    lam = 2.0 + (1.0 / result.c_input[:, None]) * (1.0 / s_minus**2 + 1.0 / s_plus**2)
    allowed = 1e-6 * np.abs(sigma0).max() + 1e-8 * (
        lam * (1.0 + np.abs(result.u)) + 2.0 * (1.0 + np.abs(w_of(result)))
    )
    excess = np.max(np.abs(result.sigma - want) - allowed)
    assert excess <= 0, excess
    # the low-pass output is what the input layer tracks: w(0) = ur(0), then it lags
    assert np.allclose(w_of(result)[0], result.u_nominal[0], rtol=1e-12, atol=1e-12)
    assert np.all(result.input_constraints < 0)
