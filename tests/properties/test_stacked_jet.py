"""Many fixed walls as one Taylor jet give the closed loop of the walls one by one.

``LogBarrier.of_constraints(..., order=k + 3)`` writes a stacked group of fixed affine
inequalities as the Taylor polynomial of their barrier sum about the current output, with
coefficients that AD treats as constants. Its value and every derivative up to that order are the
sum's, so the closed loop's vector field and the integrator's Jacobian must equal those of the
same walls inlined one by one, on random wall sets, states and times, for every barrier kind.
"""

from __future__ import annotations

import contextlib

import casadi as ca
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

import flatctl as fc
import flatctl.layers.output_tvo as output_module
import flatctl.model.barrier as barrier_module
from flatctl.constraints import Box, HalfSpace
from flatctl.engine.loop_functions import dae_function
from flatctl.systems import DoubleIntegrator

BARRIERS = {
    "plain": lambda: fc.LogBarrier(4.0, 0.5, c_max=40.0),
    "reach": lambda: fc.LogBarrier(4.0, 0.5, reach=0.6),
    "relaxed": lambda: fc.RelaxedLogBarrier(4.0, 0.5, delta=0.05, degree=6),
}


@contextlib.contextmanager
def patched(module: object, name: str, value: object):
    before = getattr(module, name)
    setattr(module, name, value)
    try:
        yield
    finally:
        setattr(module, name, before)


def _cascade(angles: list[float], margins: list[float], kind: str) -> fc.Cascade:
    # walls a . y + b <= 0 with y = 0 strictly inside (slack = margin)
    walls = [
        HalfSpace(normal=[np.cos(a), np.sin(a)], offset=-m)
        for a, m in zip(angles, margins, strict=True)
    ]
    output = fc.OutputTVO(
        fc.Tracking(fc.ConstantReference([0.4, -0.3])),
        walls,
        barrier=BARRIERS[kind](),
        poles=[-3.0, -4.0],
    )
    box = Box(lower=[-30.0, -30.0], upper=[30.0, 30.0])
    inputs = fc.InputTVO([box], barrier=fc.LogBarrier(10.0), gain=20.0, output_weight=0.5)
    return fc.Cascade(DoubleIntegrator(dims=2), [output, inputs])


def _field_and_jacobian(cascade: fc.Cascade, X: np.ndarray, t: float) -> list[np.ndarray]:
    loop = cascade.closed_loop
    ode = dae_function(loop)
    jac = ode.jacobian()
    p = [0.0, 1.0]
    field = np.asarray(ode(t, X, [], p, [])[0], float)
    blocks = jac(t, X, [], p, [], field, [], [], [])
    return [field, np.asarray(blocks[0], float), np.asarray(blocks[1], float)]


@given(
    count=st.integers(16, 20),
    seed=st.integers(0, 2**16),
    kind=st.sampled_from(sorted(BARRIERS)),
    t=st.floats(0.0, 3.0),
)
def test_the_jet_gives_the_field_and_jacobian_of_the_walls_one_by_one(
    count: int, seed: int, kind: str, t: float
) -> None:
    rng = np.random.default_rng(seed)
    angles = list(rng.uniform(0.0, 2 * np.pi, count))
    margins = list(rng.uniform(0.3, 2.0, count))
    # a state with the output well inside every wall (|y| < 0.25 < the least margin), any
    # velocity, and an input layer state inside its box
    X = np.r_[rng.uniform(-0.25, 0.25, 2), rng.uniform(-1.0, 1.0, 2), rng.uniform(-5, 5, 2)]
    with patched(output_module, "JET_ORDER_EXTRA", 3):
        stacked = _field_and_jacobian(_cascade(angles, margins, kind), X, t)
        with patched(barrier_module, "STACK_MIN", 10**9):
            inlined = _field_and_jacobian(_cascade(angles, margins, kind), X, t)
    for a, b in zip(stacked, inlined, strict=True):
        scale = 1.0 + np.max(np.abs(b))
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * scale)


def test_the_jet_is_one_call_whatever_the_number_of_walls() -> None:
    # the build is linear: the closed loop's expressions do not grow with the walls
    sizes = []
    for count in (20, 80):
        angles = list(np.linspace(0.0, 2 * np.pi, count, endpoint=False))
        with patched(output_module, "JET_ORDER_EXTRA", 3):
            loop = _cascade(angles, [1.0] * count, "plain").closed_loop
        sizes.append(loop.rhs.n_instructions())
    assert sizes[0] == sizes[1]


def test_a_moving_or_small_group_is_not_a_jet() -> None:
    y, t = ca.SX.sym("y", 2), ca.SX.sym("t")
    barrier = fc.LogBarrier(4.0)
    moving = [
        HalfSpace(normal=[np.cos(a), np.sin(a)], offset=lambda t, a=a: -1.0 - 0.1 * ca.sin(t + a))
        for a in np.linspace(0.0, 6.0, 20)
    ]
    barrier.of_constraints(moving, y, t, order=5)
    assert not any(key[0] == "jet" for key in barrier.__dict__.get("_stacked_sums", {}))
    fixed = [HalfSpace(normal=[np.cos(a), np.sin(a)], offset=-1.0) for a in range(20)]
    barrier.of_constraints(fixed, y, t, order=5)
    assert any(key[0] == "jet" for key in barrier.__dict__["_stacked_sums"])
