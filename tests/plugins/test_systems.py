"""Contract tests run on every registered flat system (entry-point group ``flatctl.systems``).

Each plug-in is loaded by name, exactly as a user would; a third-party system that is installed
is tested too. Checks: :meth:`FlatSystem.verify` at fixed and drawn seeds; the round trip
``reverse(forward(x, u)) == (x, u)`` at drawn regular states; the flatness maps' AD Jacobians
against central finite differences, and ``d phi^-1/dz`` as the inverse of ``d phi/dx``.
"""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from flatctl.registry import available_systems, load_system
from flatctl.system import FlatSystem

SYSTEMS = available_systems()
BOX = 3.0  # drawn states and inputs lie in [-BOX, BOX]; inside (-pi, pi) so no angle wraps
MARGIN = 0.05  # drawn states keep every regular(x) entry above this


@cache
def system(name: str) -> FlatSystem:
    """One instance per name for the whole module (its compiled functions are built once)."""
    return load_system(name)


@cache
def jacobians(name: str) -> ca.Function:
    """AD Jacobians of the compiled maps at ``(x, u)`` and at ``(z, v)``."""
    sys_ = system(name)
    f = sys_.functions
    n, m = sys_.n_states, sys_.n_inputs
    x, u, z, v = ca.SX.sym("x", n), ca.SX.sym("u", m), ca.SX.sym("z", n), ca.SX.sym("v", m)
    xu, zv = ca.vertcat(x, u), ca.vertcat(z, v)
    forward = ca.vertcat(f["flat_state"](x), f["flat_input"](x, u))
    reverse = ca.vertcat(f["state_from_flat"](z), f["input_from_flat"](z, v))
    return ca.Function(
        "jacobians",
        [x, u, z, v],
        [ca.jacobian(forward, xu), ca.jacobian(reverse, zv), ca.jacobian(f["dynamics"](x, u), xu)],
        ["x", "u", "z", "v"],
        ["d_forward", "d_reverse", "d_dynamics"],
    )


def finite_difference(fun, point: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central-difference Jacobian of ``fun`` at ``point``, step ``h (1 + |p|)``."""
    columns = []
    for i in range(point.size):
        step = np.zeros_like(point)
        step[i] = h * (1.0 + abs(point[i]))
        columns.append((fun(point + step) - fun(point - step)) / (2.0 * step[i]))
    return np.column_stack(columns)


def column(value) -> np.ndarray:
    return np.asarray(value, dtype=float).reshape(-1)


def test_the_bundled_systems_are_registered() -> None:
    assert {"wmr", "planar_quadrotor", "double_integrator"} <= set(SYSTEMS)


@pytest.mark.parametrize("name", SYSTEMS)
def test_loads_as_a_flat_system(name: str) -> None:
    sys_ = system(name)
    assert isinstance(sys_, FlatSystem)
    assert sys_.n_states == sys_.order * sys_.n_inputs
    assert len(sys_.outputs) == sys_.n_inputs
    assert len(sys_.regular_labels()) == sys_.functions["regular"].size1_out(0)


@pytest.mark.parametrize("name", SYSTEMS)
def test_verify_passes(name: str) -> None:
    system(name).verify()


@pytest.mark.parametrize("name", SYSTEMS)
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(min_value=0, max_value=2**63 - 1))
def test_verify_passes_for_drawn_seeds(name: str, seed: int) -> None:
    system(name).verify(n_samples=5, seed=seed)


@pytest.mark.parametrize("name", SYSTEMS)
@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_round_trip_at_drawn_regular_states(name: str, data: st.DataObject) -> None:
    sys_ = system(name)
    f = sys_.functions
    coordinate = st.floats(min_value=-BOX, max_value=BOX, allow_nan=False)
    x = np.array(data.draw(st.lists(coordinate, min_size=sys_.n_states, max_size=sys_.n_states)))
    u = np.array(data.draw(st.lists(coordinate, min_size=sys_.n_inputs, max_size=sys_.n_inputs)))
    assume(np.all(column(f["regular"](x)) > MARGIN))
    z, v = sys_.forward(x, u)
    xr, ur = sys_.reverse(z, v)
    np.testing.assert_allclose(column(xr), x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(column(ur), u, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(column(f["flat_state"](x)), column(z), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", SYSTEMS)
def test_jacobians_match_finite_differences(name: str) -> None:
    sys_ = system(name)
    f = sys_.functions
    n, m = sys_.n_states, sys_.n_inputs
    rng = np.random.default_rng(1)
    for _ in range(5):
        z0, v0 = sys_.sample_flat(rng)
        x0, u0 = column(f["state_from_flat"](z0)), column(f["input_from_flat"](z0, v0))
        d_forward, d_reverse, d_dynamics = (np.asarray(a) for a in jacobians(name)(x0, u0, z0, v0))

        def forward(xu: np.ndarray) -> np.ndarray:
            return np.r_[column(f["flat_state"](xu[:n])), column(f["flat_input"](xu[:n], xu[n:]))]

        def reverse(zv: np.ndarray) -> np.ndarray:
            return np.r_[
                column(f["state_from_flat"](zv[:n])), column(f["input_from_flat"](zv[:n], zv[n:]))
            ]

        def dynamics(xu: np.ndarray) -> np.ndarray:
            return column(f["dynamics"](xu[:n], xu[n:]))

        for analytic, fun, point in [
            (d_forward, forward, np.r_[x0, u0]),
            (d_reverse, reverse, np.r_[z0, v0]),
            (d_dynamics, dynamics, np.r_[x0, u0]),
        ]:
            numeric = finite_difference(fun, point)
            scale = 1.0 + np.abs(analytic)
            assert np.max(np.abs(numeric - analytic) / scale) < 1e-5
        # phi is a diffeomorphism: d phi^-1/dz is the inverse of d phi/dx (and likewise for
        # (phi, psi) on (x, u)), and the flat state does not depend on u.
        np.testing.assert_allclose(d_forward[:n, n:], 0.0, atol=0.0)
        np.testing.assert_allclose(d_reverse @ d_forward, np.eye(n + m), atol=1e-9)
