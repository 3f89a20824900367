"""Tests of the FlatSystem base class and of the bundled systems' own contracts.

The deliberately broken systems below are one-axis double integrators with one thing wrong each;
:meth:`FlatSystem.verify` must name the failing check.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import pytest

import flatctl as fc
from flatctl import systems
from flatctl.errors import ConfigurationError, FlatnessError, SingularityError
from flatctl.system import FlatSystem


class Axis(FlatSystem):
    """A correct one-axis double integrator: ``x = (p, v)``, ``u = a``, ``z = x``, ``v = u``."""

    states = ("p", "v")
    inputs = ("a",)
    order = 2

    def dynamics(self, x: Any, u: Any) -> Any:
        return ca.vertcat(x[1], u[0])

    def forward(self, x: Any, u: Any) -> tuple[Any, Any]:
        return x, u

    def reverse(self, z: Any, v: Any) -> tuple[Any, Any]:
        return z, v


class WrongSignReverse(Axis):
    def reverse(self, z: Any, v: Any) -> tuple[Any, Any]:
        return z, -v


class FlatStateDependsOnInput(Axis):
    def forward(self, x: Any, u: Any) -> tuple[Any, Any]:
        return ca.vertcat(x[0], x[1] + 0.1 * u[0]), u


class NotBrunovsky(Axis):
    def dynamics(self, x: Any, u: Any) -> Any:
        return ca.vertcat(-x[1], u[0])


class NotControlAffine(Axis):
    """Consistent maps (``v = sinh u``) around dynamics that are not affine in ``u``."""

    def dynamics(self, x: Any, u: Any) -> Any:
        return ca.vertcat(x[1], ca.sinh(u[0]))

    def forward(self, x: Any, u: Any) -> tuple[Any, Any]:
        return x, ca.sinh(u[0])

    def reverse(self, z: Any, v: Any) -> tuple[Any, Any]:
        return z, ca.asinh(v[0])


class WrongFlatStateSize(Axis):
    def forward(self, x: Any, u: Any) -> tuple[Any, Any]:
        return ca.vertcat(x, x[0]), u


class NeverRegular(Axis):
    def regular(self, x: Any) -> Any:
        return -1.0 - x[0] ** 2


# ----------------------------------------------------------------- declaration
def test_a_correct_system_verifies() -> None:
    Axis().verify()


def test_missing_abstract_method_fails_at_instantiation() -> None:
    class NoReverse(FlatSystem):
        states = ("p", "v")
        inputs = ("a",)
        order = 2

        def dynamics(self, x: Any, u: Any) -> Any:
            return ca.vertcat(x[1], u[0])

        def forward(self, x: Any, u: Any) -> tuple[Any, Any]:
            return x, u

    with pytest.raises(TypeError, match=r"abstract method.*reverse"):
        NoReverse()  # type: ignore[abstract]


def test_unset_class_attributes_raise() -> None:
    class Unset(Axis):
        states = ()

    with pytest.raises(ConfigurationError, match="must set class attributes"):
        Unset()


def test_zero_order_raises() -> None:
    class ZeroOrder(Axis):
        order = 0

    with pytest.raises(ConfigurationError, match=r"`order` >= 1; got .*order=0"):
        ZeroOrder()


def test_sizes_that_are_not_zero_flat_raise() -> None:
    class ThreeStates(Axis):
        states = ("p", "v", "extra")

    with pytest.raises(ConfigurationError, match=r"not 0-flat as declared: n = 3 states"):
        ThreeStates()


def test_a_map_of_the_wrong_size_raises() -> None:
    with pytest.raises(ConfigurationError, match=r"forward\(x, u\)\[0\] \(z\) has 3 entries"):
        WrongFlatStateSize().verify()


def test_default_output_labels() -> None:
    assert Axis().outputs == ("y0",)


# ------------------------------------------------------- verify catches errors
def test_verify_catches_a_wrong_sign_in_reverse() -> None:
    with pytest.raises(
        FlatnessError, match=r"verify failed: forward\(reverse\(z, v\)\) == \(z, v\)"
    ):
        WrongSignReverse().verify()


def test_a_flatness_error_names_the_block_and_the_labels_that_disagree() -> None:
    with pytest.raises(
        FlatnessError,
        match=r"WrongSignReverse\.verify failed: .*: wrong flat input v at sample 0 "
        r"\(x: p = .*, v = .*; u: a = .*\): y0'' = (\S+), expected ",
    ):
        WrongSignReverse().verify()
    with pytest.raises(FlatnessError, match=r"wrong Brunovsky chain at .*: d\(y0\)/dt = "):
        NotBrunovsky().verify()
    with pytest.raises(FlatnessError, match=r"wrong input gain dxdot/du at .*: d\(v'\)/d\(a\) = "):
        NotControlAffine().verify()


def test_verify_catches_a_flat_state_that_depends_on_the_input() -> None:
    with pytest.raises(FlatnessError, match="flat state z depends on the input u"):
        FlatStateDependsOnInput().verify()


def test_verify_catches_dynamics_that_are_not_the_brunovsky_chain() -> None:
    with pytest.raises(FlatnessError, match="dz/dt along dynamics is the Brunovsky chain"):
        NotBrunovsky().verify()


def test_verify_catches_dynamics_that_are_not_control_affine() -> None:
    with pytest.raises(FlatnessError, match=r"dynamics is control-affine"):
        NotControlAffine().verify()


def test_verify_gives_up_when_no_sample_is_regular() -> None:
    with pytest.raises(FlatnessError, match="only 0 of 3 samples were regular"):
        NeverRegular().verify(n_samples=3)


# ------------------------------------------------------------------ check_state
def test_check_state_returns_a_flat_array() -> None:
    robot = systems.WheeledMobileRobot()
    out = robot.check_state([[0.0, -3.0, 1.1526, 1.0]])
    assert out.shape == (4,)
    np.testing.assert_array_equal(out, [0.0, -3.0, 1.1526, 1.0])


def test_check_state_rejects_the_wrong_size() -> None:
    with pytest.raises(ConfigurationError, match=r"must have 4 entries .* got 3"):
        systems.WheeledMobileRobot().check_state([0.0, 0.0, 1.0])


def test_check_state_rejects_nan() -> None:
    with pytest.raises(ConfigurationError, match=r"t = 1.5 s is not finite in \['th'\]"):
        systems.WheeledMobileRobot().check_state([0.0, 0.0, np.nan, 1.0], t=1.5)


@pytest.mark.parametrize("speed", [0.0, -0.5])
def test_check_state_rejects_the_wmr_at_rest_or_reversing(speed: float) -> None:
    with pytest.raises(SingularityError, match=r"speed s = -?0(\.5)? must be > 0"):
        systems.WheeledMobileRobot().check_state([0.0, 0.0, 0.3, speed])


def test_check_state_rejects_the_quadrotor_without_thrust() -> None:
    x = np.zeros(8)
    with pytest.raises(SingularityError, match="thrust T = 0 must be > 0"):
        systems.PlanarQuadrotor().check_state(x)


def test_check_state_accepts_a_double_integrator_anywhere() -> None:
    systems.DoubleIntegrator().check_state([1e6, -1e6, 0.0, 3.0])


# ------------------------------------------------------------ double integrator
def test_double_integrator_labels_are_per_instance() -> None:
    one, three = systems.DoubleIntegrator(dims=1), systems.DoubleIntegrator(dims=3)
    assert one.states == ("p0", "v0")
    assert three.states == ("p0", "p1", "p2", "v0", "v1", "v2")
    assert three.inputs == ("a0", "a1", "a2")
    assert three.outputs == ("p0", "p1", "p2")
    assert (one.n_states, three.n_states) == (2, 6)
    assert systems.DoubleIntegrator.states == () and FlatSystem.states == ()
    one.verify(n_samples=3)
    three.verify(n_samples=3)


@pytest.mark.parametrize("dims", [0, -1, 1.5, True, "2", None])
def test_double_integrator_rejects_bad_dims(dims: Any) -> None:
    with pytest.raises(ConfigurationError, match="dims must be a positive integer"):
        systems.DoubleIntegrator(dims=dims)


def test_double_integrator_maps_are_identities() -> None:
    plant = systems.DoubleIntegrator(dims=2)
    x, u = np.array([1.0, 2.0, 3.0, 4.0]), np.array([5.0, 6.0])
    z, v = plant.forward(x, u)
    np.testing.assert_array_equal(np.asarray(z).ravel(), x)
    np.testing.assert_array_equal(np.asarray(v).ravel(), u)
    np.testing.assert_array_equal(np.asarray(plant.dynamics(x, u)).ravel(), [3, 4, 5, 6])


# ------------------------------------------------------------------------- WMR
def test_wmr_flat_input_is_the_unicycle_acceleration() -> None:
    robot = systems.WheeledMobileRobot()
    th, s, a, w = 0.7, 1.3, -0.4, 0.9
    z, v = robot.forward([0.5, -1.0, th, s], [a, w])
    e, e_perp = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
    np.testing.assert_allclose(np.asarray(z).ravel(), [0.5, -1.0, *(s * e)], atol=1e-14)
    np.testing.assert_allclose(np.asarray(v).ravel(), a * e + s * w * e_perp, atol=1e-14)


def test_wmr_reverse_wraps_the_heading() -> None:
    robot = systems.WheeledMobileRobot()
    x = np.array([0.0, 0.0, 0.5 + 2 * np.pi, 1.0])
    z, v = robot.forward(x, [0.1, 0.2])
    xr, ur = robot.reverse(z, v)
    np.testing.assert_allclose(np.asarray(xr).ravel(), [0.0, 0.0, 0.5, 1.0], atol=1e-12)
    np.testing.assert_allclose(np.asarray(ur).ravel(), [0.1, 0.2], atol=1e-12)


def test_wmr_reverse_at_rest_is_not_finite() -> None:
    _, u = systems.WheeledMobileRobot().reverse(np.zeros(4), [1.0, 0.0])
    assert not np.all(np.isfinite(np.asarray(u)))


def test_wmr_maps_accept_mx() -> None:
    robot = systems.WheeledMobileRobot()
    x, u = ca.MX.sym("x", 4), ca.MX.sym("u", 2)
    z, v = robot.forward(x, u)
    xr, ur = robot.reverse(z, v)
    f = ca.Function("round_trip", [x, u], [xr, ur])
    xr0, ur0 = f([1.0, 2.0, 0.3, 0.8], [0.2, -0.1])
    np.testing.assert_allclose(np.asarray(xr0).ravel(), [1.0, 2.0, 0.3, 0.8], atol=1e-14)
    np.testing.assert_allclose(np.asarray(ur0).ravel(), [0.2, -0.1], atol=1e-14)


# ------------------------------------------------------------------- quadrotor
@pytest.mark.parametrize("param", ["mass", "inertia", "gravity"])
@pytest.mark.parametrize("value", [0.0, -1.0, np.inf, np.nan, "1.0", None, True])
def test_quadrotor_rejects_bad_parameters(param: str, value: Any) -> None:
    with pytest.raises(ConfigurationError, match=f"{param} must be a positive finite number"):
        systems.PlanarQuadrotor(**{param: value})


def test_quadrotor_bad_parameters_through_the_registry() -> None:
    with pytest.raises(ConfigurationError, match="mass must be a positive finite number"):
        fc.load_system("planar_quadrotor", mass=-1.0)


def test_quadrotor_hover_needs_no_input() -> None:
    quad = systems.PlanarQuadrotor(mass=0.5, inertia=0.02, gravity=9.81)
    hover = np.array([1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.5 * 9.81, 0.0])
    z, v = quad.forward(hover, [0.0, 0.0])
    np.testing.assert_allclose(np.asarray(z).ravel(), [1.0, 2.0, 0, 0, 0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(np.asarray(v).ravel(), [0.0, 0.0], atol=1e-12)
    x, u = quad.reverse(z, v)
    np.testing.assert_allclose(np.asarray(x).ravel(), hover, atol=1e-12)
    np.testing.assert_allclose(np.asarray(u).ravel(), [0.0, 0.0], atol=1e-12)


def test_quadrotor_acceleration_is_thrust_over_mass() -> None:
    quad = systems.PlanarQuadrotor(mass=2.0, gravity=9.0)
    th, thrust = 0.3, 25.0
    z, _ = quad.forward([0, 0, th, 0, 0, 0.4, thrust, 1.0], [0.0, 0.0])
    acc = np.asarray(z).ravel()[4:6]
    np.testing.assert_allclose(acc, [thrust * np.sin(th) / 2.0, thrust * np.cos(th) / 2.0 - 9.0])


def test_quadrotor_parameters_change_the_maps() -> None:
    quad = systems.PlanarQuadrotor(mass=0.3, inertia=2.0, gravity=3.0)
    quad.verify(n_samples=5)
    assert repr(quad) == "PlanarQuadrotor(mass=0.3, inertia=2, gravity=3)"
