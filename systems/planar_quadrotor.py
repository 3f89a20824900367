"""The planar quadrotor with its thrust extended twice: a 0-flat plant of order 4 (theory §5).

``m xddot = T sin th``, ``m zddot = T cos th - m g``, ``J thddot = tau``. With the thrust ``T`` and
its rate ``Tdot`` as states and ``Tddot`` as an input, the flat output ``y = (x, z)`` has order
``k = 4`` and the 8 states map one to one onto ``z = (y, ydot, yddot, y''')`` where ``T > 0``.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import casadi as ca
import numpy as np

from flatctl.errors import ConfigurationError
from flatctl.system import FlatSystem

__all__ = ["PlanarQuadrotor"]


def _as_casadi(a: Any) -> Any:
    """Pass CasADi values through; turn numbers and arrays into a ``DM`` column."""
    if isinstance(a, (ca.SX, ca.MX, ca.DM)):
        return a
    return ca.DM(np.asarray(a, dtype=float).reshape(-1))


def _positive(name: str, value: Any) -> float:
    """``value`` as a float, or :class:`ConfigurationError` unless it is finite and ``> 0``."""
    if (
        isinstance(value, bool)
        or not isinstance(value, numbers.Real)
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ConfigurationError(
            f"PlanarQuadrotor: {name} must be a positive finite number, got {value!r}"
        )
    return float(value)


class PlanarQuadrotor(FlatSystem):
    """Planar (vertical-plane) quadrotor with thrust and thrust rate as states (theory §5).

    State ``x = (x, z, th, xdot, zdot, thdot, T, Tdot)``, shape ``(8,)``: position (m), pitch
    (rad, from the vertical, positive tilting the thrust towards ``+x``), their rates (m/s, rad/s),
    thrust (N) and thrust rate (N/s). Input ``u = (Tddot, tau)``, shape ``(2,)``: thrust
    acceleration (N/s²) and torque (N m). Flat output ``y = (x, z)`` (m), flat order ``k = 4``.

    Parameters
    ----------
    mass : float
        Mass ``m`` (kg), positive and finite.
    inertia : float
        Moment of inertia ``J`` about the pitch axis (kg m²), positive and finite.
    gravity : float
        Gravitational acceleration ``g`` (m/s²), positive and finite; acts along ``-z``.

    Raises
    ------
    ConfigurationError
        When a parameter is not a positive finite number.

    Notes
    -----
    ``forward`` is ``phi`` and ``psi``: ``y^(i)`` for ``i = 0 ... 4`` are the Lie derivatives of
    ``y`` along :meth:`dynamics`, computed by CasADi AD (``jtimes``), never by hand.
    ``reverse`` uses the closed form of theory §5, with ``fx = xddot``, ``fz = zddot + g``,
    ``rho = sqrt(fx^2 + fz^2)``, ``n = x''' fz - fx z'''``, ``q = fx x''' + fz z'''``:
    ``th = atan2(fx, fz)``, ``T = m rho``, ``thdot = n / rho^2``, ``Tdot = m q / rho``,
    ``tau = J [(x'''' fz - fx z'''') / rho^2 - 2 n q / rho^4]``,
    ``Tddot = m [(x'''^2 + z'''^2 + fx x'''' + fz z'''') / rho - q^2 / rho^3]``.
    The maps are singular at ``T = 0`` (:meth:`regular` is ``T``); ``reverse`` returns ``T > 0``
    and ``th`` in ``(-pi, pi]``, so ``reverse(forward(x, u))`` recovers ``th`` modulo ``2 pi``.

    Examples
    --------
    >>> from flatctl.systems import PlanarQuadrotor
    >>> quad = PlanarQuadrotor(mass=0.5)
    >>> quad.verify()
    """

    states = ("x", "z", "th", "xdot", "zdot", "thdot", "T", "Tdot")
    inputs = ("Tddot", "tau")
    outputs = ("x", "z")
    output_units = ("m", "m")
    input_units = ("N/s^2", "N m")
    planar_position = True
    order = 4

    def __init__(self, mass: float = 1.0, inertia: float = 0.01, gravity: float = 9.81) -> None:
        self.mass = _positive("mass", mass)
        self.inertia = _positive("inertia", inertia)
        self.gravity = _positive("gravity", gravity)
        super().__init__()

    @property
    def regular_margin(self) -> tuple[float, ...]:
        """The input layer's regularity guard keeps the thrust above ``0.05 m g`` (N)."""
        return (0.05 * self.mass * self.gravity,)

    def dynamics(self, x: Any, u: Any) -> Any:
        """Plant vector field: rigid body in the plane, thrust extended twice.

        ``(xdot, zdot, thdot, T sin th / m, T cos th / m - g, tau / J, Tdot, Tddot)``.

        Parameters
        ----------
        x : casadi.SX, casadi.MX or array_like, shape (8,)
            State ``(x, z, th, xdot, zdot, thdot, T, Tdot)`` (m, m, rad, m/s, m/s, rad/s, N, N/s).
        u : casadi.SX, casadi.MX or array_like, shape (2,)
            Input ``(Tddot, tau)`` (N/s², N m).

        Returns
        -------
        casadi expression, shape (8, 1)
            State derivative.
        """
        x, u = _as_casadi(x), _as_casadi(u)
        m, J, g = self.mass, self.inertia, self.gravity
        th, T = x[2], x[6]
        return ca.vertcat(
            x[3],
            x[4],
            x[5],
            T * ca.sin(th) / m,
            T * ca.cos(th) / m - g,
            u[1] / J,
            x[7],
            u[0],
        )

    def forward(self, x: Any, u: Any) -> tuple[Any, Any]:
        """Flat flag ``z = (y, ydot, yddot, y''')``, ``v = y''''`` (theory §0, §5).

        Parameters
        ----------
        x : casadi.SX, casadi.MX or array_like, shape (8,)
            State ``(x, z, th, xdot, zdot, thdot, T, Tdot)``.
        u : casadi.SX, casadi.MX or array_like, shape (2,)
            Input ``(Tddot, tau)`` (N/s², N m).

        Returns
        -------
        z : casadi expression, shape (8, 1)
            Flat state (m, m/s, m/s², m/s³), each block ``(x, z)``.
        v : casadi expression, shape (2, 1)
            Flat input ``y''''`` (m/s⁴).
        """
        return self._flag(_as_casadi(x), _as_casadi(u))

    @property
    def _flag(self) -> ca.Function:
        """``(x, u) -> (z, v)``: repeated Lie derivatives of ``y`` along the dynamics, by AD
        (rebuilt when a parameter such as the mass is reassigned)."""
        cached = self.__dict__.get("_flag_cache")
        if cached is None or cached[0] != self.version:
            self._flag_cache = (self.version, self._build_flag())
        return self._flag_cache[1]

    def _build_flag(self) -> ca.Function:
        x, u = ca.SX.sym("x", 8), ca.SX.sym("u", 2)
        xdot = self.dynamics(x, u)
        derivatives = [x[:2]]
        for _ in range(self.order):
            derivatives.append(ca.jtimes(derivatives[-1], x, xdot))
        return ca.Function(
            "planar_quadrotor_flag",
            [x, u],
            [ca.vertcat(*derivatives[:-1]), derivatives[-1]],
            ["x", "u"],
            ["z", "v"],
        )

    def reverse(self, z: Any, v: Any) -> tuple[Any, Any]:
        """State and input from the flat flag, by the closed form of theory §5.

        Parameters
        ----------
        z : casadi.SX, casadi.MX or array_like, shape (8,)
            Flat state ``(y, ydot, yddot, y''')`` (m, m/s, m/s², m/s³).
        v : casadi.SX, casadi.MX or array_like, shape (2,)
            Flat input ``y''''`` (m/s⁴).

        Returns
        -------
        x : casadi expression, shape (8, 1)
            State ``(x, z, th, xdot, zdot, thdot, T, Tdot)``; ``T >= 0``, ``th`` in ``(-pi, pi]``.
        u : casadi expression, shape (2, 1)
            Input ``(Tddot, tau)`` (N/s², N m); not finite where ``yddot + (0, g) = 0``.
        """
        z, v = _as_casadi(z), _as_casadi(v)
        m, J, g = self.mass, self.inertia, self.gravity
        fx, fz = z[4], z[5] + g
        jx, jz = z[6], z[7]
        sx, sz = v[0], v[1]
        rho2 = fx**2 + fz**2
        rho = ca.sqrt(rho2)
        n = jx * fz - fx * jz
        q = fx * jx + fz * jz
        th = ca.atan2(fx, fz)
        state = ca.vertcat(z[0], z[1], th, z[2], z[3], n / rho2, m * rho, m * q / rho)
        tau = J * ((sx * fz - fx * sz) / rho2 - 2 * n * q / rho2**2)
        tddot = m * ((jx**2 + jz**2 + fx * sx + fz * sz) / rho - q**2 / (rho * rho2))
        return state, ca.vertcat(tddot, tau)

    def regular(self, x: Any) -> Any:
        """The thrust ``T`` (N): the flatness maps are defined where it is ``> 0``.

        Parameters
        ----------
        x : casadi.SX, casadi.MX or array_like, shape (8,)
            State ``(x, z, th, xdot, zdot, thdot, T, Tdot)``.

        Returns
        -------
        casadi expression, shape (1, 1)
        """
        return _as_casadi(x)[6]

    def regular_labels(self) -> tuple[str, ...]:
        """``("thrust T",)``: the name of :meth:`regular`'s entry in error messages."""
        return ("thrust T",)

    def sample_flat(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Draw a regular flat flag for :meth:`verify`, with the specific thrust well positive.

        ``xddot`` and ``zddot`` are uniform in ``[-g/2, g/2]``, so ``fz = zddot + g >= g/2`` and
        ``T >= m g / 2``; positions, velocities, jerks and snaps are normal with unit scale
        (jerk and snap twice that).

        Parameters
        ----------
        rng : numpy.random.Generator
            Source of randomness.

        Returns
        -------
        z : ndarray, shape (8,)
            Flat state (m, m/s, m/s², m/s³).
        v : ndarray, shape (2,)
            Snap ``y''''`` (m/s⁴).
        """
        g = self.gravity
        position, velocity = rng.normal(size=2), rng.normal(size=2)
        acceleration = rng.uniform(-0.5 * g, 0.5 * g, size=2)
        jerk = 2.0 * rng.normal(size=2)
        return np.r_[position, velocity, acceleration, jerk], 2.0 * rng.normal(size=2)

    def thrust_limit(self, T_min: Any, T_max: Any, gain: float) -> Any:
        """Thrust limits ``T_min(t) <= T <= T_max(t)`` as a second-order CBF, bound to this plant.

        Parameters
        ----------
        T_min, T_max : float or callable of t
            Thrust limits (N), ``0 < T_min < T_max``.
        gain : float
            CBF gain (1/s).

        Returns
        -------
        ThrustLimit
            The registered ``thrust_limit`` constraint on ``T``, ``Tdot`` and the input ``Tddot``.
        """
        from flatctl.registry import load_constraint

        limit = load_constraint("thrust_limit", T_min=T_min, T_max=T_max, gain=gain)
        return limit.bind(self)

    @classmethod
    def campaign_draw(cls, rng: np.random.Generator, t_final: float) -> Any:
        """This plug-in's part of a generated campaign scenario (``flatctl campaign``).

        Mass 0.5 to 2 kg, inertia 0.005 to 0.05 kg m², a gentle quintic reference (acceleration
        below 0.4 g, jerk below 3 g/s), a hover start or one on the reference's flat flag, an
        input box (85 %) and a thrust limit (40 %) whose CBF start conditions hold.

        Parameters
        ----------
        rng : numpy.random.Generator
            The run's generator (``default_rng([seed, index])``).
        t_final : float
            Run length (s).

        Returns
        -------
        flatctl.scenario.draws.CampaignDraw
        """
        from flatctl.scenario.draws import CampaignDraw, draw_box, draw_reference, flat_flag

        mass = float(rng.uniform(0.5, 2.0))
        inertia = float(rng.uniform(0.005, 0.05))
        system = cls(mass=mass, inertia=inertia)
        g = system.gravity
        start = rng.normal(size=2)

        def gentle(ref: Any) -> bool:
            grid = np.linspace(0.0, t_final, 200)
            acc = np.abs(ref.ppoly.derivative(2)(grid)).max()
            jerk = np.abs(ref.ppoly.derivative(3)(grid)).max()
            return bool(acc < 0.4 * g and jerk < 3.0 * g)

        ref = draw_reference(rng, 2, start, 5, t_final, (0.0, 1.5), gentle)
        offset = rng.normal(scale=0.1, size=2) if rng.random() < 0.5 else np.zeros(2)
        if rng.random() < 0.5:
            start_kind = "hover"
            r0 = ref.ppoly(0.0)
            x0 = np.array([*(r0 + offset), 0.0, 0.0, 0.0, 0.0, mass * g, 0.0])
        else:
            start_kind = "flat"
            z = flat_flag(ref, 4)
            z[:2] += offset
            x0 = np.asarray(system.state_from_flat(z), float).reshape(-1)
        inputs: list[Any] = []
        desc: dict[str, Any] = {"mass": mass, "inertia": inertia, "start": start_kind}
        box_bounds = None
        if rng.random() < 0.85:
            box, desc["box"] = draw_box(rng, [(5.0 * mass, 80.0 * mass), (inertia, 50.0 * inertia)])
            inputs.append(box)
            box_bounds = (box.lower.numeric(0.0)[0], box.upper.numeric(0.0)[0])
        if rng.random() < 0.4:
            thrust, rate = float(x0[cls.states.index("T")]), float(x0[cls.states.index("Tdot")])
            for _ in range(10):
                gain = float(rng.uniform(2.0, 8.0))
                t_min = thrust * rng.uniform(0.2, 0.7)
                t_max = thrust * rng.uniform(1.5, 3.0)
                # Start conditions of the second-order CBF: psi = hdot + lam h > 0 for both
                # limits, and Tddot admissible for both rows inside the box.
                lo = -2 * gain * rate - gain**2 * (thrust - t_min)
                hi = -2 * gain * rate + gain**2 * (t_max - thrust)
                if box_bounds is not None:
                    lo, hi = max(lo, box_bounds[0]), min(hi, box_bounds[1])
                psi_ok = rate + gain * (thrust - t_min) > 0 and -rate + gain * (t_max - thrust) > 0
                if psi_ok and hi - lo > 0.1 * abs(hi) + 1e-6:
                    inputs.append(system.thrust_limit(T_min=t_min, T_max=t_max, gain=gain))
                    desc["thrust_limit"] = {"T_min": t_min, "T_max": t_max, "gain": gain}
                    break
        return CampaignDraw(system, x0, ref, inputs, desc)

    def infeasibility_certificate(
        self,
        x0: Any,
        t_final: float,
        output_constraints: Any,
        input_constraints: Any,
        dt: float = 1e-3,
    ) -> str | None:
        """Prove, when it is cheap, that the thrust reaches zero whatever the input.

        The thrust is a double integrator of the input ``Tddot`` whatever the rest of the state
        does (``T'' = u_0``). Under input boxes ``lower(t) <= u <= upper(t)`` (constraints whose
        :meth:`~flatctl.constraint.Constraint.bounds` are a box) every admissible run has

        ``T(t) <= T_max(t) = T0 + Tdot0 t + int_0^t int_0^s upper_0(r) dr ds``.

        If ``T_max(t) <= 0`` at some ``t <= t_final``, every admissible input brings the thrust to
        zero: the rotors give no lift there and the flatness maps are singular (:meth:`regular`),
        so no controller keeps this plant regular (a start whose thrust falls faster than the
        box can arrest, e.g. a flat start on a reference with a steep jerk).

        Parameters
        ----------
        x0 : array_like, shape (8,)
            Start (the thrust ``T`` and its rate ``Tdot`` are read, N and N/s).
        t_final : float
            Run length (s).
        output_constraints, input_constraints : sequence of Constraint
            The problem's constraints; only the input boxes are used (a certificate from a subset
            of the constraints holds for all of them).
        dt : float
            Grid of the double integral (s).

        Returns
        -------
        str or None
            The reason (when the thrust reaches zero, by how much), or ``None`` when not proven.
        """
        boxes = [c.bounds() for c in input_constraints if c.bounds() is not None]
        if not boxes:
            return None
        x0 = np.asarray(x0, float).reshape(-1)
        thrust, rate = float(x0[self.states.index("T")]), float(x0[self.states.index("Tdot")])
        t = np.linspace(0.0, t_final, round(t_final / dt) + 1)
        upper = np.min([hi.on_grid(t).T[:, 0] for _, hi in boxes], axis=0)  # (N,) of Tddot
        speed = np.concatenate([[0.0], np.cumsum(0.5 * (upper[1:] + upper[:-1]) * np.diff(t))])
        rise = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t))])
        t_max = thrust + rate * t + rise
        hit = np.flatnonzero(t_max <= 0.0)
        if not hit.size:
            return None
        k = int(hit[0])
        return (
            f"the thrust reaches zero at t = {t[k]:.3f} s under the largest admissible Tddot "
            f"(T <= {t_max[k]:.3g} N whatever the input, from T = {thrust:.4g} N falling at "
            f"{rate:.4g} N/s)"
        )

    def __repr__(self) -> str:
        return (
            f"PlanarQuadrotor(mass={self.mass:g}, inertia={self.inertia:g}, "
            f"gravity={self.gravity:g})"
        )
