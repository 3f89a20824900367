"""Stateful barrier laws of the output layer: a layer state per constraint (theory M11–M13).

A :class:`StatefulBarrier` gives the output layer's surrogate a state ``xi`` with a rate
``xidot = g(z, xi, t)``: ``F(y, xi, t) = f0/L^2 + Phi(y, xi, t)``. The layer puts ``g`` into its
predictor, ``D0 e = de/dt + sum_{i<k-1} (de/dz_i) z_{i+1} + (de/dxi) g`` (M11), and inverts
``M = d eta_{k-1} / d z_{k-1}`` (by AD) instead of the Hessian, so that ``eta`` follows the
target system exactly along the nominal loop whatever the state does. Every law here keeps the
log barrier on each slack ``s_i = -f_i``: a finite ``F`` is strict feasibility.

:class:`AnticipatingBarrier` is the bundled law (M12, M13): an anticipation term, a convex
function of the distance the constraint closes while the plant reverses its approach (the
plug-in's :meth:`~flatctl.system.FlatSystem.reversal_time`) over the slack, and optionally an
offset removal after the meeting (a lagged dual pull, or a per-constraint sharpness).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from ..configurable import Configurable, real
from ..errors import ConfigurationError

__all__ = ["AnticipatingBarrier", "StatefulBarrier", "softplus"]


def softplus(x: Any, width: float) -> Any:
    """Smooth ``max(x, 0)``: ``width log(1 + e^{x / width})`` (C-infinity), elementwise.

    Written ``max(x, 0) + width log(1 + e^{-|x| / width})``, which never overflows.

    Parameters
    ----------
    x : casadi.SX
        Any expression.
    width : float
        Width of the rounded corner (units of ``x``), ``> 0``.
    """
    return ca.fmax(x, 0) + width * ca.log1p(ca.exp(-ca.fabs(x) / width))


def relaxed_neglog1m(x: Any, x0: float) -> Any:
    """``h(x) = -log(1 - x)`` for ``x <= x0 < 1``, its degree-4 Taylor polynomial at ``x0`` beyond.

    Convex and increasing, ``h(0) = 0``, ``C^4`` at ``x0`` and finite for every ``x``.
    """
    d = 1.0 - x0
    w = x - x0
    poly = -np.log(d) + sum(w**j / (j * d**j) for j in range(1, 5))
    return ca.if_else(x <= x0, -ca.log(1 - ca.fmin(x, x0)), poly)


class StatefulBarrier(Configurable):
    """A barrier with a layer state: the interface :class:`~flatctl.OutputTVO` builds on (M11).

    A subclass implements :meth:`size`, :meth:`terms` and :meth:`initial`. The layer checks at
    build that ``eta_0 .. eta_{k-2}`` do not depend on ``z_{k-1}`` (so: ``Phi`` reads ``y``,
    ``xi`` and ``t`` only, and ``g`` reads at most ``y`` and ``ydot``), raising
    :class:`~flatctl.errors.ConfigurationError` otherwise.
    """

    def size(self, n_constraints: int, system: Any) -> int:
        """Number of state entries for ``n_constraints`` stacked inequalities.

        Parameters
        ----------
        n_constraints : int
            ``p``, the number of output inequalities.
        system : FlatSystem
            The plant.
        """
        raise NotImplementedError

    def terms(self, layer: Any, system: Any, z: Any, xi: Any, t: Any) -> tuple[Any, Any]:
        """``(Phi, g)``: the barrier part of the surrogate and the state's rate.

        Parameters
        ----------
        layer : OutputTVO
            The layer (its constraints and barrier schedule).
        system : FlatSystem
            The plant.
        z : casadi.SX, shape (k m, 1)
            Flat state.
        xi : casadi.SX, shape (q, 1)
            The law's state.
        t : casadi.SX
            Time (s).

        Returns
        -------
        Phi : casadi.SX scalar
            Depends on ``y = z[:m]``, ``xi`` and ``t`` only.
        g : casadi.SX, shape (q, 1)
            ``xidot`` (units of the state per second).
        """
        raise NotImplementedError

    def initial(self, layer: Any, system: Any, z: Any, t: Any) -> Any:
        """Initial state as an expression of the flat state and time, shape (q, 1).

        Parameters
        ----------
        layer : OutputTVO
            The layer.
        system : FlatSystem
            The plant.
        z : casadi.SX, shape (k m, 1)
            Flat state at the start.
        t : casadi.SX
            Start time (s).
        """
        raise NotImplementedError

    def labels(self, n_constraints: int) -> tuple[str, ...] | None:
        """One label per state entry (default: the layer's ``name[i]``).

        Parameters
        ----------
        n_constraints : int
            ``p``, the number of output inequalities.
        """
        return None


def _positive(owner: str, name: str, value: Any, *, allow_zero: bool = False) -> float:
    value = real(owner, name, value)
    ok = value >= 0 if allow_zero else value > 0
    if not (ok and np.isfinite(value)):
        bound = ">= 0" if allow_zero else "> 0"
        raise ConfigurationError(f"{owner}: {name} must be {bound} and finite, got {value}")
    return value


def _limits(owner: str, value: Any) -> np.ndarray:
    """``input_limits`` as a flat float array, or a :class:`ConfigurationError` naming it."""
    try:
        limits = None if isinstance(value, (str, bytes)) else np.asarray(value, float).reshape(-1)
    except (TypeError, ValueError):
        limits = None
    if limits is None:
        raise ConfigurationError(f"{owner}: input_limits must be real numbers, got {value!r}")
    return limits


def _reversal_times(system: Any, z: Any, normals: Any, limits: Any, closing: Any) -> Any:
    """The plug-in's :meth:`~flatctl.system.FlatSystem.reversal_time` per inequality (p x 1):
    along each unit normal (row of ``normals``), on the closing speed relative to the boundary
    (``closing[i] = fdot_i / |grad f_i|``, which counts the boundary's own motion)."""
    p = int(normals.size1())
    return ca.vertcat(
        *[system.reversal_time(z, normals[i, :].T, limits, closing=closing[i]) for i in range(p)]
    )


class AnticipatingBarrier(StatefulBarrier):
    """Log barrier, anticipation of the plant's reversal time, and offset removal (M12, M13).

    Per output inequality ``f_i <= 0`` (slack ``s_i = -f_i``) the law keeps a filtered closing
    rate ``r_i`` (``rdot_i = (fdot_i - r_i) / tau``, ``fdot_i = grad f_i . ydot + df_i/dt``) and a
    filtered reversal time ``T_i`` (second order, critically damped at ``1/tau``, following the
    plug-in's :meth:`~flatctl.system.FlatSystem.reversal_time` along the unit normal
    ``n_i = grad f_i / |grad f_i|``, on the closing speed relative to the boundary
    ``fdot_i / |grad f_i|``). The distance the constraint closes while the plant reverses
    its approach is ``d_i = horizon T_i (r_i+ + (df_i/dt)+) / 2`` (``r+`` a softplus), and

        Phi = (1/c(t)) sum_i [ B(s_i) + beta h(d_i / s_i) + lambda_i s_i ]

    with ``h(x) = -log(1 - x)`` (relaxed beyond ``x = 0.9``: convex, finite, 0 at rest). The
    anticipation term makes a sharp barrier safe through the meeting; ``offset`` removes the
    offset after it:

    - ``"dual"``: ``lambda_i`` follows ``(1 - eps)`` of the barrier's own push
      ``-(d/ds)[B + beta h]`` while the slack is not closing (gate ``1 - chi_i``,
      ``chi_i = k^2 / (1 + k^2)``, ``k = horizon T_i r_i+ / (2 s_i)``), at ``gain`` (1/s), and
      drops ten times faster while it closes: at rest the net push is ``eps`` of the barrier's;
    - ``"sharpness"``: no ``lambda``; a per-constraint log-sharpness ``rho_i`` relaxes at ``gain``
      towards ``-log(eps) (1 - chi_i)``, and every term of constraint ``i`` is divided by
      ``e^{rho_i}`` (a barrier up to ``1/eps`` times sharper once it rides the constraint);
    - ``None``: the anticipation term alone.

    Parameters
    ----------
    beta : float
        Weight of the anticipation term (dimensionless, ``>= 0``; 0: none).
    horizon : float
        Multiplier of the reversal time (dimensionless, ``> 0``).
    offset : {None, "dual", "sharpness"}
        The offset removal after the meeting.
    eps : float
        Residual fraction of the barrier's push at rest, ``0 < eps <= 1``.
    gain : float
        Rate (1/s) at which the offset state follows its target while the slack is not closing.
    tau : float
        Time constant (s) of the closing-rate and reversal-time filters.
    input_limits : array_like, shape (m,), optional
        ``|u_j|`` the plant can apply, per input (its units); default the system's
        ``input_scale`` (``flatctl.scenario`` passes the input layer's box). Read by
        :meth:`~flatctl.system.FlatSystem.reversal_time`.

    Raises
    ------
    ConfigurationError
        On construction or assignment, for a parameter that is not a real number (or, for
        ``input_limits``, real numbers) or out of its range, naming the parameter and the value;
        at build, without input limits.
    """

    OFFSETS = (None, "dual", "sharpness")
    X0 = 0.9

    def __init__(
        self,
        beta: float = 1.0,
        horizon: float = 1.0,
        offset: str | None = None,
        eps: float = 0.1,
        gain: float = 2.0,
        tau: float = 0.05,
        input_limits: Any = None,
    ) -> None:
        self.beta, self.horizon, self.offset = beta, horizon, offset
        self.eps, self.gain, self.tau = eps, gain, tau
        self.input_limits = input_limits

    def __setattr__(self, name: str, value: Any) -> None:
        owner = "AnticipatingBarrier"
        if name == "beta":
            value = _positive(owner, name, value, allow_zero=True)
        elif name in ("horizon", "gain", "tau"):
            value = _positive(owner, name, value)
        elif name == "eps":
            value = _positive(owner, name, value)
            if value > 1:
                raise ConfigurationError(f"{owner}: eps must be in (0, 1], got {value}")
        elif name == "offset" and value not in self.OFFSETS:
            raise ConfigurationError(
                f"{owner}: offset must be one of {self.OFFSETS}, got {value!r}"
            )
        elif name == "input_limits" and value is not None:
            value = _limits(owner, value)
            if not (value.size and np.all(np.isfinite(value) & (value > 0))):
                raise ConfigurationError(
                    f"{owner}: input_limits must be positive and finite, got {value.tolist()}"
                )
        super().__setattr__(name, value)

    # ------------------------------------------------------------------ layout of the state
    def blocks(self) -> int:
        """State entries per inequality: ``r``, ``T``, ``Tdot`` and, with an offset, one more."""
        return 3 if self.offset is None else 4

    def size(self, n_constraints: int, system: Any) -> int:
        """``blocks() * p``."""
        return self.blocks() * int(n_constraints)

    def labels(self, n_constraints: int) -> tuple[str, ...]:
        """``r[i]``, ``T[i]``, ``Tdot[i]`` and ``lambda[i]`` or ``rho[i]`` per inequality.

        Parameters
        ----------
        n_constraints : int
            ``p``, the number of output inequalities.
        """
        names = ["r", "T", "Tdot"] + ([] if self.offset is None else [self._offset_name()])
        return tuple(f"{n}[{i}]" for n in names for i in range(n_constraints))

    def _offset_name(self) -> str:
        return "lambda" if self.offset == "dual" else "rho"

    def limits(self, system: Any) -> np.ndarray:
        """The input limits ``|u|`` read by the reversal time, shape (m,).

        Parameters
        ----------
        system : FlatSystem
            The plant (its ``input_scale`` when ``input_limits`` is not given).
        """
        values = self.input_limits
        if values is None:
            values = getattr(system, "input_scale", None)
        if values is None:
            raise ConfigurationError(
                f"AnticipatingBarrier: no input limits for {type(system).__name__}: give "
                "input_limits=[...] (|u| per input) or declare the plug-in's input_scale"
            )
        values = np.asarray(values, float).reshape(-1)
        if values.size not in (1, system.n_inputs):
            raise ConfigurationError(
                f"AnticipatingBarrier: input_limits must have 1 or {system.n_inputs} entries "
                f"(one per input of {type(system).__name__}), got {values.tolist()}"
            )
        return np.array(np.broadcast_to(values, (system.n_inputs,)))

    # ------------------------------------------------------------------ the law
    def _geometry(self, layer: Any, y: Any, t: Any) -> tuple[Any, Any, Any, Any]:
        f = layer.constraint_values(y, t)
        grad = ca.jacobian(f, y)  # p x m
        gnorm = ca.sqrt(ca.sum2(grad**2) + 1e-12)
        ft = ca.jacobian(f, t)
        return f, grad, gnorm, ft

    def terms(self, layer: Any, system: Any, z: Any, xi: Any, t: Any) -> tuple[Any, Any]:
        """``(Phi, g)`` of M12–M13 (see the class).

        Raises
        ------
        ConfigurationError
            For flat order 1 (no velocity in the flat state: the closing rate is the input).
        """
        if system.order < 2:
            raise ConfigurationError(
                f"AnticipatingBarrier needs flat order >= 2 (the closing rate reads ydot); "
                f"{type(system).__name__} has order {system.order}"
            )
        m = system.n_inputs
        y, ydot = z[:m], z[m : 2 * m]
        f, grad, gnorm, ft = self._geometry(layer, y, t)
        p = int(f.numel())
        s = -f
        barrier_of = layer.barrier_for(system) if hasattr(layer, "barrier_for") else layer.barrier
        r, T, Td = xi[:p], xi[p : 2 * p], xi[2 * p : 3 * p]
        width = 0.05 * (1.0 if barrier_of.reach is None else barrier_of.reach)
        rp = softplus(r, width)
        Tp = softplus(T, 1e-3)
        d = 0.5 * self.horizon * Tp * (rp + softplus(ft, width))
        barrier = barrier_of.slack_barrier(s)
        anticipation = self.beta * relaxed_neglog1m(d / s, self.X0)
        kappa = 0.5 * self.horizon * Tp * rp / s
        closing = kappa**2 / (1 + kappa**2)
        # the rates
        fdot = ca.mtimes(grad, ydot) + ft
        normals = grad / ca.repmat(gnorm, 1, m)
        limits = ca.DM(self.limits(system))
        target = _reversal_times(system, z, normals, limits, fdot / gnorm)
        w = 1.0 / self.tau
        rates = [(fdot - r) / self.tau, Td, w**2 * (target - T) - 2 * w * Td]
        terms = barrier + anticipation
        if self.offset == "dual":
            lam = xi[3 * p :]
            ssym, dsym = ca.SX.sym("s", p), ca.SX.sym("d", p)
            both = barrier_of.slack_barrier(ssym) + self.beta * relaxed_neglog1m(
                dsym / ssym, self.X0
            )
            push = -ca.gradient(ca.sum1(both), ssym)
            push = ca.substitute([push], [ssym, dsym], [s, d])[0]
            want = (1 - self.eps) * push * (1 - closing)
            speed = self.gain * (1 + 9 * closing)
            rates.append(speed * (want - lam))
            terms = terms + lam * s
        elif self.offset == "sharpness":
            rho = xi[3 * p :]
            want = -np.log(self.eps) * (1 - closing)
            speed = self.gain * (1 + 9 * closing)
            rates.append(speed * (want - rho))
            terms = terms * ca.exp(-rho)
        phi = ca.sum1(terms) / barrier_of.penalty(t)
        return phi, ca.vertcat(*rates)

    def initial(self, layer: Any, system: Any, z: Any, t: Any) -> Any:
        """``r = fdot``, ``T`` the reversal time, ``Tdot = 0`` and the offset state 0.

        Parameters
        ----------
        layer : OutputTVO
            The layer.
        system : FlatSystem
            The plant.
        z : casadi.SX, shape (k m, 1)
            Flat state at the start.
        t : casadi.SX
            Start time (s).
        """
        m = system.n_inputs
        y, ydot = z[:m], z[m : 2 * m]
        f, grad, gnorm, ft = self._geometry(layer, y, t)
        p = int(f.numel())
        normals = grad / ca.repmat(gnorm, 1, m)
        limits = ca.DM(self.limits(system))
        fdot = ca.mtimes(grad, ydot) + ft
        T0 = _reversal_times(system, z, normals, limits, fdot / gnorm)
        parts = [fdot, T0, ca.DM.zeros(p)]
        if self.offset is not None:
            parts.append(ca.DM.zeros(p))
        return ca.vertcat(*parts)

    def __repr__(self) -> str:
        return (
            f"AnticipatingBarrier(beta={self.beta:g}, horizon={self.horizon:g}, "
            f"offset={self.offset!r}, eps={self.eps:g}, gain={self.gain:g}, tau={self.tau:g})"
        )
