"""The wheeled mobile robot (unicycle) with its speed as a state: a 0-flat plant (theory §5).

The bare kinematic unicycle is flat of order 2 with 3 states, so it is not 0-flat; the dynamic
extension (Oriolo, De Luca and Vendittelli, IEEE TCST 2002) makes the speed ``s`` a state and the
acceleration ``a`` an input. Then ``x = (px, py, th, s)``, ``u = (a, w)``, ``y = (px, py)``,
``k = 2``, and the flatness maps are defined where ``s > 0``.
"""

from __future__ import annotations

from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np

from flatctl.layers.laws import softplus
from flatctl.system import FlatSystem

__all__ = ["WheeledMobileRobot"]


def _as_casadi(a: Any) -> Any:
    """Pass CasADi values through; turn numbers and arrays into a ``DM`` column."""
    if isinstance(a, (ca.SX, ca.MX, ca.DM)):
        return a
    return ca.DM(np.asarray(a, dtype=float).reshape(-1))


class WheeledMobileRobot(FlatSystem):
    """Unicycle with acceleration and turn-rate inputs (the dynamic extension, theory §0).

    State ``x = (px, py, th, s)``: position (m), heading (rad), forward speed (m/s), shape
    ``(4,)``. Input ``u = (a, w)``: forward acceleration (m/s²), turn rate (rad/s), shape ``(2,)``.
    Flat output ``y = (px, py)`` (m), flat order ``k = 2``.

    Notes
    -----
    With ``e_th = (cos th, sin th)`` and ``e_th_perp = (-sin th, cos th)`` (theory §5):

    - ``phi``: ``z = (p, s e_th)``; ``v = yddot = a e_th + s w e_th_perp`` (by AD along
      :meth:`dynamics`).
    - ``phi^-1``: ``th = atan2(ydot_2, ydot_1)`` in ``(-pi, pi]``, ``s = ||ydot||``.
    - ``psi^-1``: ``a = e_th . yddot``, ``w = e_th_perp . yddot / s``.

    The maps are singular at ``s = 0`` (:meth:`regular` is ``s``): a start at rest raises
    :class:`~flatctl.errors.SingularityError` in :meth:`~flatctl.system.FlatSystem.check_state`.
    ``reverse`` returns the heading wrapped to ``(-pi, pi]``, so ``reverse(forward(x, u))``
    recovers ``th`` only modulo ``2 pi``, and a state with ``s < 0`` comes back as the same motion
    with ``s > 0`` and the heading turned by ``pi``.

    Examples
    --------
    >>> from flatctl.systems import WheeledMobileRobot
    >>> robot = WheeledMobileRobot()
    >>> robot.check_state([0.0, -3.0, 1.1526, 1.0])
    array([ 0.    , -3.    ,  1.1526,  1.    ])
    """

    states = ("px", "py", "th", "s")
    inputs = ("a", "w")
    outputs = ("px", "py")
    output_units = ("m", "m")
    input_units = ("m/s^2", "rad/s")
    planar_position = True
    order = 2
    #: The input layer's regularity guard keeps the speed at least this far from 0 (m/s).
    regular_margin = (0.02,)

    def dynamics(self, x: Any, u: Any) -> Any:
        """Plant vector field ``(s cos th, s sin th, w, a)``.

        Parameters
        ----------
        x : casadi.SX, casadi.MX or array_like, shape (4,)
            State ``(px, py, th, s)`` (m, m, rad, m/s).
        u : casadi.SX, casadi.MX or array_like, shape (2,)
            Input ``(a, w)`` (m/s², rad/s).

        Returns
        -------
        casadi expression, shape (4, 1)
            ``(pxdot, pydot, thdot, sdot)`` (m/s, m/s, rad/s, m/s²).
        """
        x, u = _as_casadi(x), _as_casadi(u)
        th, s = x[2], x[3]
        return ca.vertcat(s * ca.cos(th), s * ca.sin(th), u[1], u[0])

    def forward(self, x: Any, u: Any) -> tuple[Any, Any]:
        """Flat flag ``z = (p, s e_th)`` and ``v = yddot`` (theory §5).

        Parameters
        ----------
        x : casadi.SX, casadi.MX or array_like, shape (4,)
            State ``(px, py, th, s)`` (m, m, rad, m/s).
        u : casadi.SX, casadi.MX or array_like, shape (2,)
            Input ``(a, w)`` (m/s², rad/s).

        Returns
        -------
        z : casadi expression, shape (4, 1)
            Flat state ``(y, ydot)`` (m, m/s).
        v : casadi expression, shape (2, 1)
            Flat input ``yddot`` (m/s²).
        """
        return self._flag(_as_casadi(x), _as_casadi(u))

    @cached_property
    def _flag(self) -> ca.Function:
        """``(x, u) -> (z, v)``: ``z`` is ``phi``; ``v`` is the derivative of ``ydot`` by AD."""
        x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
        th, s = x[2], x[3]
        ydot = ca.vertcat(s * ca.cos(th), s * ca.sin(th))
        yddot = ca.jtimes(ydot, x, self.dynamics(x, u))
        return ca.Function(
            "wmr_flag", [x, u], [ca.vertcat(x[:2], ydot), yddot], ["x", "u"], ["z", "v"]
        )

    def reverse(self, z: Any, v: Any) -> tuple[Any, Any]:
        """State and input from the flat flag (theory §5).

        ``th = atan2(ydot_2, ydot_1)``, ``s = ||ydot||``, ``a = e_th . yddot``,
        ``w = e_th_perp . yddot / s``.

        Parameters
        ----------
        z : casadi.SX, casadi.MX or array_like, shape (4,)
            Flat state ``(y, ydot)`` (m, m/s).
        v : casadi.SX, casadi.MX or array_like, shape (2,)
            Flat input ``yddot`` (m/s²).

        Returns
        -------
        x : casadi expression, shape (4, 1)
            State ``(px, py, th, s)`` (m, m, rad, m/s); ``th`` in ``(-pi, pi]``.
        u : casadi expression, shape (2, 1)
            Input ``(a, w)`` (m/s², rad/s); undefined (not finite) at ``ydot = 0``.
        """
        z, v = _as_casadi(z), _as_casadi(v)
        ydot = z[2:4]
        s = ca.sqrt(ydot[0] ** 2 + ydot[1] ** 2)
        th = ca.atan2(ydot[1], ydot[0])
        e_th = ydot / s
        a = e_th[0] * v[0] + e_th[1] * v[1]
        w = (e_th[0] * v[1] - e_th[1] * v[0]) / s
        return ca.vertcat(z[0], z[1], th, s), ca.vertcat(a, w)

    def reversal_time(self, z: Any, normal: Any, limits: Any, closing: Any = None) -> Any:
        """Turn-around time (s): the heading turn that stops the approach along ``normal``.

        With ``v_n = n . ydot`` and the tangential speed ``v_t = |n x ydot|``, the velocity makes
        the angle ``alpha = atan2(v_n, v_t)`` with the constraint's tangent; turning it away at
        the turn-rate limit ``w_max = limits[1]`` takes ``alpha+ / w_max`` (the speed guard keeps
        the robot from stopping instead). ``alpha+`` is a softplus of width 0.02 rad.

        ``closing`` (the approach relative to a moving boundary,
        :meth:`~flatctl.system.FlatSystem.reversal_time`) is not read: the angle is the
        heading's own. The bundled WMR scenario's anticipating law was tuned and measured with
        it (docs/tuning.md); the angle of the relative velocity, ``atan2(closing, v_t)``, would
        change those runs and has not been measured on the WMR family.

        Parameters
        ----------
        z : casadi.SX, shape (4, 1)
            Flat state ``(p, ydot)``.
        normal : casadi.SX, shape (2, 1)
            Unit normal of the constraint, pointing out of the feasible set.
        limits : casadi.DM, shape (2, 1)
            ``(|a|max, |w|max)`` (m/s², rad/s).
        closing : casadi.SX scalar, optional
            The closing speed relative to the boundary (m/s); not read (above).

        Returns
        -------
        casadi.SX scalar
        """
        del closing  # the heading's own angle (above)
        ydot = z[2:4]
        vn = normal[0] * ydot[0] + normal[1] * ydot[1]
        cross = normal[0] * ydot[1] - normal[1] * ydot[0]
        alpha = ca.atan2(vn, ca.sqrt(cross**2 + 1e-6))
        return softplus(alpha, 0.02) / limits[1]

    def regular(self, x: Any) -> Any:
        """The speed ``s`` (m/s): the flatness maps are defined where it is ``> 0``.

        Parameters
        ----------
        x : casadi.SX, casadi.MX or array_like, shape (4,)
            State ``(px, py, th, s)``.

        Returns
        -------
        casadi expression, shape (1, 1)
        """
        return _as_casadi(x)[3]

    def regular_labels(self) -> tuple[str, ...]:
        """``("speed s",)``: the name of :meth:`regular`'s entry in error messages."""
        return ("speed s",)

    def speed_limit(self, s_min: Any = None, s_max: Any = None, gain: float = 1.0) -> Any:
        """Speed limits ``s_min(t) <= s <= s_max(t)`` as a CBF input constraint of this robot.

        Parameters
        ----------
        s_min, s_max : float or callable of t, optional
            Speed limits (m/s); at least one.
        gain : float
            CBF gain (1/s).

        Returns
        -------
        SpeedLimit
            The registered ``speed_limit`` constraint on the state ``s`` and the input ``a``.
        """
        from flatctl.registry import load_constraint

        limit = load_constraint("speed_limit", s_min=s_min, s_max=s_max, gain=gain)
        return limit.bind(self)

    @classmethod
    def campaign_draw(cls, rng: np.random.Generator, t_final: float) -> Any:
        """This plug-in's part of a generated campaign scenario (``flatctl campaign``).

        A cubic reference that keeps moving (speed > 0.25 m/s), a start on or near it heading
        along it, an input box (85 %) and a speed limit (40 %, sometimes time-varying, sometimes
        with a lower limit that also keeps the robot regular).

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
        from flatctl.scenario.draws import CampaignDraw, derivatives, draw_box, draw_reference

        system = cls()
        start = rng.normal(size=2)

        def moving(ref: Any) -> bool:
            grid = np.linspace(0.0, t_final, 200)
            return bool(np.min(np.linalg.norm(ref.ppoly.derivative(1)(grid), axis=1)) > 0.25)

        ref = draw_reference(rng, 2, start, 3, t_final, (0.4, 2.0), moving)
        r0, r1 = (d[0] for d in derivatives(ref, 1, np.array([0.0])))
        p0 = r0 + (rng.normal(scale=0.1, size=2) if rng.random() < 0.5 else 0.0)
        heading = float(np.arctan2(r1[1], r1[0]))
        th0 = heading + (float(rng.normal(scale=0.1)) if rng.random() < 0.5 else 0.0)
        s0 = float(np.linalg.norm(r1) * (rng.uniform(0.8, 1.2) if rng.random() < 0.5 else 1.0))
        x0 = np.array([p0[0], p0[1], th0, s0])
        inputs: list[Any] = []
        desc: dict[str, Any] = {}
        if rng.random() < 0.85:
            box, desc["box"] = draw_box(rng, [(0.5, 5.0), (0.5, 4.0)])
            inputs.append(box)
        if rng.random() < 0.4:
            gain = float(rng.uniform(1.0, 10.0))
            s_max0 = s0 * rng.uniform(1.1, 2.0)
            amp = 0.4 * (s_max0 - s0) if rng.random() < 0.3 else 0.0
            omega = float(rng.uniform(0.5, 2.0))
            s_min = s0 * rng.uniform(0.1, 0.6) if rng.random() < 0.5 else None
            s_max: Any = s_max0 if amp == 0.0 else (lambda t: s_max0 + amp * ca.sin(omega * t))
            inputs.append(system.speed_limit(s_min=s_min, s_max=s_max, gain=gain))
            desc["speed_limit"] = {
                "s_min": s_min,
                "s_max": s_max0,
                "s_max_amplitude": amp,
                "omega": omega,
                "gain": gain,
            }
        desc["start"] = {"heading": th0, "speed": s0}
        return CampaignDraw(system, x0, ref, inputs, desc)

    def sample_flat(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Draw a regular flat flag for :meth:`verify`, speed bounded away from zero.

        The velocity is drawn as ``s e_th`` with ``s`` uniform in ``[0.2, 3]`` m/s and ``th``
        uniform in ``(-pi, pi)``, so ``reverse`` returns that very heading.

        Parameters
        ----------
        rng : numpy.random.Generator
            Source of randomness.

        Returns
        -------
        z : ndarray, shape (4,)
            Position (m) and velocity (m/s).
        v : ndarray, shape (2,)
            Acceleration ``yddot`` (m/s²).
        """
        p = rng.normal(size=2)
        s = rng.uniform(0.2, 3.0)
        th = rng.uniform(-np.pi, np.pi)
        return np.r_[p, s * np.cos(th), s * np.sin(th)], rng.normal(size=2)
