"""A law that inverts a singular matrix at the start is named before anything is integrated.

The output layer inverts ``M = d eta_{k-1} / d z_{k-1}`` (with a stateful law, M11) or the
surrogate's Hessian (M7). Where ``M`` is singular at the start, ``v`` is not finite there and
CVODES would fail on its first right-hand side with a generic flag; the start check evaluates the
field first and raises :class:`~flatctl.errors.SingularityError` naming the layer, ``M``, the time
and the state, on every method.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import flatctl as fc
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
