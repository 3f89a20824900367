"""A law that inverts a singular matrix at the start is named before anything is integrated.

The output layer inverts ``M = d eta_{k-1} / d z_{k-1}`` (with a stateful law, M11) or the
surrogate's Hessian (M7). Where ``M`` is singular at the start, ``v`` is not finite there and
CVODES would fail on its first right-hand side with a generic flag; the start check evaluates the
field first and raises :class:`~flatctl.errors.SingularityError` naming the layer, ``M``, the time
and the state, on every method, and on every way a loop starts: :func:`flatctl.simulate`, a
fleet of cascades (the agent's layer named, asked about its own plant's state), the batch (the
robot named) and the sampled-data controller (at its first measurement and at a restart), all
through the one :func:`flatctl.engine.preflight.start_state`.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import flatctl as fc
from flatctl.constraints import HalfSpace
from flatctl.engine.batch import BatchSimulator
from flatctl.layers.laws import StatefulBarrier
from flatctl.model.cost import Cost
from flatctl.systems import DoubleIntegrator

pytestmark = pytest.mark.filterwarnings("ignore::flatctl.FlatctlWarning")


class Cancelling(StatefulBarrier):
    """``Phi = xi y`` with ``xidot = -c ydot`` (flat order 2, one output): ``eta_1 =
    (f0'' / L^2 - c) ydot + ...``, so ``M = f0'' / L^2 - c``, singular for ``c = f0'' / L^2``."""

    def __init__(self, c: float) -> None:
        self.c = c

    def size(self, n_constraints: int, system: Any) -> int:
        return 1

    def terms(self, layer: Any, system: Any, z: Any, xi: Any, t: Any) -> tuple[Any, Any]:
        return xi[0] * z[0], -self.c * z[1]

    def initial(self, layer: Any, system: Any, z: Any, t: Any) -> Any:
        return ca.DM([0.0])


class Quartic(Cost):
    """``f0 = |y - r|^4``: convex, its Hessian zero where ``y = r``."""

    def __init__(self, target: float) -> None:
        self.target = target

    def f0(self, y: Any, t: Any) -> Any:
        return ca.sumsqr(y - self.target) ** 2


def cancelling_cascade(c: float, anti_windup: bool = False) -> fc.Cascade:
    system = DoubleIntegrator(dims=1)
    layer = fc.OutputTVO(
        fc.Tracking(fc.ConstantReference([1.0]), weight=1.0),
        poles=[-2.0, -2.0],
        law=Cancelling(c),
        anti_windup=fc.AntiWindup() if anti_windup else None,
    )
    return fc.Cascade(system, [layer])


@pytest.mark.parametrize("method", ["cvodes", "rk4"])
@pytest.mark.parametrize("anti_windup", [False, True])
def test_a_stateful_law_singular_at_the_start_is_named(method: str, anti_windup: bool) -> None:
    # Tracking's f0 = |y - r|^2: f0'' = 2, L^2 = 1 for a plant without output scales.
    cascade = cancelling_cascade(2.0, anti_windup)
    with pytest.raises(fc.SingularityError) as caught:
        fc.simulate(cascade, [0.0, 0.0], 0.5, method=method, jit=False)
    message = str(caught.value)
    assert caught.value.time == 0.0
    assert "at the start t = 0 s" in message and "output_tvo" in message
    assert "M = d eta_1 / d z_1 is singular" in message and "M = [[0.0]]" in message
    assert "x0 = [0.0, 0.0]" in message
    # the same law with M = 2 - 1 regular runs
    fc.simulate(cancelling_cascade(1.0, anti_windup), [0.0, 0.0], 0.5, method=method, jit=False)


def quartic_cascade(target: float) -> fc.Cascade:
    layer = fc.OutputTVO(Quartic(target), poles=[-2.0, -2.0])
    return fc.Cascade(DoubleIntegrator(dims=1), [layer])


@given(
    target=st.floats(-2.0, 2.0),
    offset=st.one_of(st.just(0.0), st.floats(0.2, 1.0), st.floats(-1.0, -0.2)),
    speed=st.floats(-1.0, 1.0),
    t0=st.floats(0.0, 5.0),
)
def test_the_start_is_refused_by_name_exactly_where_the_hessian_is_singular(
    target: float, offset: float, speed: float, t0: float
) -> None:
    """Without a law ``M`` is the surrogate's Hessian, ``12 (y - r)^2`` here: singular where the
    start is on the target (whatever its speed and time), regular elsewhere."""
    cascade = quartic_cascade(target)
    x0 = [target + offset, speed]
    if offset == 0.0:
        with pytest.raises(fc.SingularityError) as caught:
            fc.simulate(cascade, x0, t0 + 0.02, t0=t0, method="rk4", dt=0.01, jit=False)
        message = str(caught.value)
        assert caught.value.time == t0 and f"at the start t = {t0:g} s" in message
        assert "the surrogate's Hessian in y is singular" in message
        assert f"x0 = {np.round(x0, 6).tolist()}" in message
    else:
        result = fc.simulate(cascade, x0, t0 + 0.02, t0=t0, method="rk4", dt=0.01, jit=False)
        assert np.all(np.isfinite(result.states))


def test_a_layer_without_a_cause_still_gets_a_named_error() -> None:
    """A field that is not finite at the start for a reason no layer names: still a
    SingularityError at the start, with the entries."""

    class Broken(fc.OutputTVO):
        def singular_start(self, *args: Any) -> str | None:
            return None

    layer = Broken(Quartic(0.5), poles=[-2.0, -2.0])
    cascade = fc.Cascade(DoubleIntegrator(dims=1), [layer])
    with pytest.raises(fc.SingularityError, match=r"no layer names a cause.*dv0/dt = "):
        fc.simulate(cascade, [0.5, 0.0], 0.1, method="rk4", jit=False)


# ----------------------------------------------------------------------------- every runner


def two_agents(c: float) -> fc.FleetCascade:
    """Two double integrators tracking 1 as one FleetCascade; agent ``b``'s law is
    ``Cancelling(c)`` (singular at the start for ``c = 2``), agent ``a``'s the plain M7."""
    fleet = fc.Fleet([DoubleIntegrator(dims=1), DoubleIntegrator(dims=1)], names=["a", "b"])
    parts = [
        fc.Cascade(
            agent,
            [
                fc.OutputTVO(
                    fc.Tracking(fc.ConstantReference([1.0]), weight=1.0),
                    poles=[-2.0, -2.0],
                    law=Cancelling(c) if name == "b" else None,
                    name=f"{name}_out",
                )
            ],
        )
        for agent, name in zip(fleet.agents, fleet.names, strict=True)
    ]
    return fc.FleetCascade(fleet, parts)


@pytest.mark.parametrize("method", ["cvodes", "rk4"])
def test_a_fleet_names_the_agent_layer_whose_law_is_singular(method: str) -> None:
    with pytest.raises(fc.SingularityError) as caught:
        fc.simulate(two_agents(2.0), [0.0] * 4, 0.2, method=method, jit=False)
    message = str(caught.value)
    assert caught.value.time == 0.0 and "at the start t = 0 s" in message
    # b's layer, asked about b's own state (its M from its plant, 1 x 1), not the fleet's
    assert "b_out: M = d eta_1 / d z_1 is singular" in message and "M = [[0.0]]" in message
    assert "a_out" not in message and "no layer names a cause" not in message
    fc.simulate(two_agents(1.0), [0.0] * 4, 0.2, method=method, jit=False)


def test_the_batch_refuses_a_singular_start_by_robot() -> None:
    starts = np.array([[0.5, 0.0], [0.0, 0.0]])
    batch = BatchSimulator(cancelling_cascade(2.0), 2, 0.05)
    with pytest.raises(fc.SingularityError) as caught:
        batch.run(starts)
    message = str(caught.value)
    # M = f0'' / L^2 - c does not depend on the state: robot 0 is the first one refused
    assert message.startswith("batch robot 0: the closed loop's law is not defined at the start")
    assert "M = d eta_1 / d z_1 is singular" in message and caught.value.time == 0.0
    run = BatchSimulator(cancelling_cascade(1.0), 2, 0.05).run(starts)
    assert np.all(np.isfinite(run.y))


def test_the_batch_refuses_a_start_outside_a_constraint_by_robot() -> None:
    wall = HalfSpace(normal=[1.0], offset=-0.8)  # y <= 0.8
    layer = fc.OutputTVO(fc.Tracking(fc.ConstantReference([0.5])), [wall], poles=[-2.0, -2.0])
    batch = BatchSimulator(fc.Cascade(DoubleIntegrator(dims=1), [layer]), 2, 0.05)
    with pytest.raises(fc.InfeasibleStartError, match=r"^batch robot 1: the start is outside"):
        batch.run(np.array([[0.0, 0.0], [0.9, 0.0]]))


@pytest.mark.parametrize("method", ["auto", "cvodes", "rk4"])
def test_the_controller_refuses_a_singular_start(method: str) -> None:
    with pytest.raises(fc.SingularityError) as caught:
        cancelling_cascade(2.0).controller([0.0, 0.0], t0=0.3, method=method, jit=False)
    message = str(caught.value)
    assert message.startswith("controller: the closed loop's law is not defined at the start")
    assert caught.value.time == 0.3 and "M = d eta_1 / d z_1 is singular" in message


def test_a_controller_restart_on_a_singular_law_is_refused_and_leaves_it_as_it_was() -> None:
    cascade = cancelling_cascade(1.0)
    ctrl = cascade.controller([0.0, 0.0], jit=False)
    ctrl.update([0.001, 0.02], 0.01)
    before = (ctrl.time, ctrl.state, ctrl.input(0.01))
    cascade.layers[0].law = Cancelling(2.0)  # takes effect at the next update: a restart
    with pytest.raises(fc.SingularityError, match="M = d eta_1 / d z_1 is singular"):
        ctrl.update([0.002, 0.04], 0.02)
    assert ctrl.time == before[0]
    np.testing.assert_array_equal(ctrl.state, before[1])
    np.testing.assert_array_equal(ctrl.input(0.01), before[2])
    cascade.layers[0].law = Cancelling(1.0)
    ctrl.update([0.002, 0.04], 0.02)
    assert ctrl.time == 0.02 and np.all(np.isfinite(ctrl.input(0.02)))


@settings(max_examples=6)
@given(
    target=st.floats(-1.0, 1.0),
    offset=st.sampled_from([0.0, 0.5, -0.5]),
    speed=st.floats(-1.0, 1.0),
)
def test_every_runner_refuses_exactly_where_simulate_does(
    target: float, offset: float, speed: float
) -> None:
    """The quartic cost's Hessian ``12 (y - r)^2`` is singular on the target: simulate, the
    batch and the controller refuse the same starts with the same cause, and start the rest."""
    cascade = quartic_cascade(target)
    x0 = [target + offset, speed]
    runs = {
        "simulate": lambda: fc.simulate(cascade, x0, 0.02, method="rk4", dt=0.01, jit=False),
        "batch": lambda: BatchSimulator(cascade, 1, 0.02, dt=0.01).run(np.array([x0])),
        "controller": lambda: cascade.controller(x0, method="rk4", jit=False).input(0.01),
    }
    for name, run in runs.items():
        if offset == 0.0:
            with pytest.raises(fc.SingularityError) as caught:
                run()
            assert "the surrogate's Hessian in y is singular" in str(caught.value), name
            assert caught.value.time == 0.0, name
        else:
            run()


class Folding(StatefulBarrier):
    """``Phi = xi y`` with ``xidot = -c y ydot`` (flat order 2, one output): ``eta_0 = 2 (y - r) -
    c y^2 / 2`` and ``M = 2 - c y``, regular at the start ``y = 0`` and singular at ``y = 2 / c``,
    where ``eta_0`` peaks below 0 for ``r = 1, c = 3``: the target ``eta_0 -> 0`` drives the run
    into the singularity."""

    def __init__(self, c: float) -> None:
        self.c = c

    def size(self, n_constraints: int, system: Any) -> int:
        return 1

    def terms(self, layer: Any, system: Any, z: Any, xi: Any, t: Any) -> tuple[Any, Any]:
        return xi[0] * z[0], -self.c * z[0] * z[1]

    def initial(self, layer: Any, system: Any, z: Any, t: Any) -> Any:
        return ca.DM([0.0])


@pytest.mark.parametrize("anti_windup", [False, True])
def test_a_law_that_becomes_singular_along_the_run_is_named(anti_windup: bool) -> None:
    layer = fc.OutputTVO(
        fc.Tracking(fc.ConstantReference([1.0]), weight=1.0),
        poles=[-2.0, -2.0],
        law=Folding(3.0),
        anti_windup=fc.AntiWindup() if anti_windup else None,
    )
    cascade = fc.Cascade(DoubleIntegrator(dims=1), [layer])
    with pytest.raises(fc.IntegrationError) as caught:
        fc.simulate(cascade, [0.0, 0.0], 5.0, method="cvodes", jit=False)
    message = str(caught.value)
    assert "output_tvo: M = d eta_1 / d z_1 is losing rank along the run" in message
    assert "from 2 at the start (t = 0 s)" in message
    # it fails where y nears 2 / c, M = 2 - c y = 0
    y = caught.value.partial.y[-1, 0]
    assert abs(2.0 - 3.0 * y) < 0.5 * 2.0
    # a law whose M stays regular on the way runs: c = 1/2, eta_0 = 0 at y = 4 - 2 sqrt(2),
    # where M = 2 - y / 2 = 1.41
    layer.law = Folding(0.5)
    result = fc.simulate(cascade, [0.0, 0.0], 5.0, method="cvodes", jit=False)
    assert abs(result.y[-1, 0] - (4.0 - 2.0 * np.sqrt(2.0))) < 1e-2
