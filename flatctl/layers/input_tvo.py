"""Input layer: a barrier gradient flow that keeps the applied input inside its limits (M9, M10)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from ..constraint import Constraint
from ..errors import ConfigurationError
from ..model.barrier import LogBarrier
from ..model.weights import weight_matrix
from ..timevarying import VALIDATION_SAMPLES, TimeVarying, as_time_function
from . import defaults
from .base import BuildContext, Layer, resolve_scale
from .input_initial import InitialState
from .output_weight import AUTO_OUTPUT_WEIGHT, GATE_BAND, OutputWeight, receding_gate
from .regularity import RegularityGuard

__all__ = ["AUTO_OUTPUT_WEIGHT", "GATE_BAND", "InputTVO"]


class InputTVO(InitialState, OutputWeight, Layer):
    """Track a requested input ``ur`` with a state ``ub`` kept strictly inside ``l_i(ub, x, t)<0``.

    With ``L(ub, ur, t) = l0(ub, ur) - (1/c_u(t)) sum_i log(-l_i(ub, x, t))`` (M2),
    ``sigma = grad_ub L``, ``Lam_u = d2L/dub2``, ``Lam_r = d2L/(dub dur)``, the state follows
    ``ubdot = -Lam_u^-1 (dsigma/dt + Lam_r urdot + b sigma)`` (M9), so ``sigma(t) = exp(-b t)
    sigma(0)``. ``dsigma/dt`` is the total derivative with ``ub`` and ``ur`` held (through ``t``
    and, for state-dependent limits, the plant state); ``urdot`` is the total derivative of the
    upstream signal along the closed loop, plant driven by ``ub``; both by AD.

    Parameters
    ----------
    constraints : sequence of Constraint
        Input constraints ``l_i(ub, t[, x]) <= 0``, convex in ``ub``.
    barrier : LogBarrier, optional
        Barrier and schedule ``c_u(t)``. Default (None):
        :func:`~flatctl.layers.defaults.input_barrier`, ``c_u = 1 / (2 eps^2)`` constant, a
        standoff ``eps`` = :data:`~flatctl.layers.defaults.INPUT_STANDOFF` of each input's scale.
    gain : float, optional
        ``b > 0`` (1/s): the rate at which ``sigma`` decays; should be several times the output
        layer's poles (small-gain, theory §6). Default (None): ``rho lambda``
        (:func:`~flatctl.layers.defaults.input_gain`), ``lambda`` read on the ``target_rate``
        port from the output layer upstream (nothing upstream: ``rho`` times
        :data:`~flatctl.layers.defaults.FALLBACK_RATE`).
    cost : array_like, shape (m, m), optional
        Weight ``W`` of ``l0 = (ub - ur)^T W (ub - ur)``; default the identity.
    output_weight : float or "auto"
        ``beta >= 0``: also measure the deviation by its effect on the upstream output
        layer's barrier, ``l0 = e^T (W + beta J^T Bhat J) e`` with ``e = ub - ur``,
        ``J = dv/du`` (the flat input's Jacobian in the input, from the flatness map, at ``ur``)
        and ``Bhat`` the Hessian in ``y`` of that layer's barrier term
        ``(1/c(t)) sum_i B(-f_i(y, t))`` (positive semi-definite for convex constraints, so ``l0``
        stays strongly convex). Far from every output constraint ``Bhat ~ 0`` and the layer is
        the plain one; near one, an input limit that binds is made up where it keeps the plant off
        that constraint (a saturated turn rate heading into a wall: less acceleration into it).
        ``"auto"`` (default): ``beta =`` :data:`AUTO_OUTPUT_WEIGHT` where the port
        ``barrier_curvature`` is wired (a chain :class:`~flatctl.engine.cascade.Cascade` wires it
        from
        an :class:`OutputTVO` upstream), the plain layer (``beta = 0``) where nothing provides
        it (in a nested cascade, only its own layers count). A number > 0 requires the port.
        What it guarantees and what it does not: docs/saturation.md.
    regular_margin : "auto", None or array_like, shape (r,)
        The regularity guard (:class:`~flatctl.layers.regularity.RegularityGuard`): keep each of the
        plant's ``regular(x)`` quantities at least this far from the singular value 0 (their
        units: m/s for the WMR's speed, N for the quadrotor's thrust) by an exponential CBF on
        the input, so that a robot pressed against a constraint slows to a crawl and turns
        instead of reaching a singular flatness map. ``"auto"`` (default) uses the plug-in's
        ``regular_margin`` attribute (none: no guard); ``None`` turns it off. A start below the
        margin is refused (:class:`~flatctl.errors.InfeasibleStartError`).
    regular_gain : float
        CBF gain of the regularity guard (1/s, default 5).
    regular_braking : None or float
        ``kappa`` in (0, 1]: guard the regular quantities of relative degree 2 (the quadrotor's
        thrust) by their distance to stop under a share ``kappa`` of the input boxes' recovery
        (:class:`~flatctl.layers.regularity.RegularityGuard`'s ``braking``), so the guard and
        the box never leave an empty set while the quantity can still be stopped. Default None:
        the exponential CBF.
    rate_limit : None, float, array_like of shape (m,) or callable of t
        ``r(t) > 0`` (input units per second, per channel; a number applies to every channel):
        keep ``|d ub_j/dt| < r_j(t)`` by the smooth limiter
        ``ubdot_j = w_j / (1 + (w_j / r_j)^4)^(1/4)`` of the M9 rate ``w`` (default None: no
        limit, the plain M9 flow, bit for bit). See *Rate limit* below for what it guarantees.
    deviation_scale : None, float or "box"
        ``delta`` of a pseudo-Huber deviation ``l0 = 2 delta^2 (sqrt(1 + q / delta^2) - 1)``,
        ``q = e^T W e`` (default None: ``l0 = q``). It equals ``q`` to first order near
        ``e = 0`` and grows linearly beyond ``delta``, so a runaway request ``ur`` pulls ``ub``
        with a bounded force and the barrier keeps a slack of order ``1 / (c_u delta)``;
        ``"box"``: ``delta(t)`` the narrowest width of the box limits. Opt-in: measured in
        docs/saturation.md.
    scale : "auto", None or array_like, shape (m,)
        Characteristic size of each input (its units): the deviation weight is
        ``W / (L_i L_j)``, so one barrier penalty ``c_u`` suits the same problem in any units.
        ``"auto"`` (default) uses the plug-in's ``input_scale``; none declared, the input box's
        half-widths when the barrier is the default one (its ``c_u`` is set in those units,
        :func:`~flatctl.layers.defaults.input_scale`), else 1.
    receding_band : None or float
        ``> 0`` (1/s): release the output weight while the plant recedes from the output
        constraints. The curvature ``Bhat`` read on the port is multiplied by
        :func:`~flatctl.layers.output_weight.receding_gate` of it and of its total time
        derivative along the closed loop (by AD; the plant driven by the request ``ur``, so the
        gate does not depend on ``ub`` and ``l0`` stays a convex quadratic in ``ub``): the full
        weight while the curvature holds or grows, none once it falls at a relative rate of
        ``receding_band`` or faster. A deficit of the applied flat input while the plant moves
        away from a constraint is then not made up through the other inputs (the quadrotor
        climbing off its floor with the thrust's second derivative saturated, which the full
        weight makes up with a torque that tilts it away from its reference: docs/tuning.md).
        Default None: the weight as given, bit for bit.
    initial : {"optimal", "projected"}
        ``ub(0)``: ``"projected"`` puts ``ur(0)`` strictly inside the set (clip with a margin for
        boxes, a small projection problem otherwise); ``"optimal"`` (default) then runs damped
        Newton on ``sigma = 0`` from there, so ``sigma(0) = 0`` and ``ub`` is the barrier optimum
        along the whole run.
    margin : float
        Relative margin for the projection (fraction of the box width, default 1e-3).
    name : str, optional
        Layer name (default ``"input_tvo"``).
    check_convexity : bool
        Spot-check every input constraint's convexity in the input at setup (default True;
        :class:`~flatctl.errors.NonConvexConstraintError` names the inequality and the point).

    Notes
    -----
    Ports: inputs ``x`` (plant state), ``u`` (requested input ``ur``); output ``u`` (applied
    ``ub``). Monitors: ``sigma``, ``c``, the input constraint values, ``requested`` and, with a
    ``rate_limit``, ``rate_limit`` (``r(t)``, shape (m,)).

    **Rate limit.** With ``rate_limit`` the state follows ``ubdot = w / (1 + (w / r)^4)^(1/4)``
    (per channel), ``w`` the M9 rate: smooth, increasing in ``w``, of the sign of ``w``. What it
    guarantees: ``|ubdot_j| < r_j(t)`` at every instant (strictly, by construction), so the
    applied input is Lipschitz in time with constant ``r``; where ``|w_j| < r_j / 2`` the flow is
    M9 within 0.8 % (relative error about ``(w_j / r_j)^4 / 4``). Each channel moves in the
    direction M9 asks, never faster, so against a fixed box the limited flow approaches a bound
    no faster than M9 does. What it does not
    guarantee: while a channel is limited ``sigma`` no longer decays as ``exp(-b t)`` (the M9
    invariant holds only where the limit is inactive), ``ub`` lags the barrier optimum, and a
    limit that moves towards ``ub`` faster than ``r`` (a time-varying box, or a state-dependent
    limit such as a speed CBF) can reach it: the run then raises
    :class:`~flatctl.errors.ConstraintViolation` naming the limit, never a silent violation.

    Examples
    --------
    After an output layer whose request leaves the box ``|a| <= 1``: the applied input stays
    strictly inside it while the request does not.

    >>> import flatctl as fc
    >>> from flatctl.constraints import Box
    >>> from flatctl.systems import DoubleIntegrator
    >>> output = fc.OutputTVO(fc.Tracking(fc.ConstantReference([1.0])), poles=[-4.0, -4.0])
    >>> limits = fc.InputTVO([Box(lower=[-1.0], upper=[1.0])], gain=40.0)
    >>> cascade = fc.Cascade(DoubleIntegrator(dims=1), [output, limits])
    >>> result = fc.simulate(cascade, [0.0, 0.0], 3.0, jit=False, check=False)
    >>> bool(abs(result.u_nominal).max() > 1.0), bool(abs(result.u).max() < 1.0)
    (True, True)
    """

    output_ports = ("u",)
    role = "input"

    def __init__(
        self,
        constraints: Sequence[Constraint] = (),
        barrier: LogBarrier | None = None,
        gain: float | None = None,
        cost: Any = None,
        initial: str = "optimal",
        margin: float = 1e-3,
        name: str | None = None,
        check_convexity: bool = True,
        output_weight: float | str = "auto",
        regular_margin: Any = "auto",
        regular_gain: float = 5.0,
        rate_limit: Any = None,
        deviation_scale: Any = None,
        scale: Any = "auto",
        receding_band: float | None = None,
        regular_braking: float | None = None,
    ) -> None:
        super().__init__(name or "input_tvo")
        self.constraints = tuple(constraints)
        for c in self.constraints:
            if not isinstance(c, Constraint):
                raise ConfigurationError(f"InputTVO: {c!r} is not a flatctl Constraint")
        self.barrier = barrier
        if gain is not None:
            gain = float(gain)
            if not (gain > 0 and np.isfinite(gain)):
                raise ConfigurationError(
                    f"InputTVO: gain b must be positive and finite, got {gain}"
                )
        self.gain = gain
        if initial not in ("optimal", "projected"):
            raise ConfigurationError(
                f"InputTVO: initial must be 'optimal' or 'projected', got {initial!r}"
            )
        self.initial, self.margin = initial, float(margin)
        if isinstance(output_weight, str):
            if output_weight != "auto":
                raise ConfigurationError(
                    f"InputTVO: output_weight must be 'auto' or a number >= 0, got "
                    f"{output_weight!r}"
                )
        else:
            output_weight = float(output_weight)
            if not (output_weight >= 0 and np.isfinite(output_weight)):
                raise ConfigurationError(
                    f"InputTVO: output_weight must be >= 0 and finite, got {output_weight}"
                )
        self.output_weight = output_weight
        self.cost = None if cost is None else np.asarray(cost, dtype=float)
        self.check_convexity = check_convexity
        if not (regular_margin is None or isinstance(regular_margin, str)):
            regular_margin = np.asarray(regular_margin, dtype=float)
        elif isinstance(regular_margin, str) and regular_margin != "auto":
            raise ConfigurationError(
                f"InputTVO: regular_margin must be 'auto', None or numbers, got {regular_margin!r}"
            )
        self.regular_margin = regular_margin
        self.regular_gain = float(regular_gain)
        self.regular_braking = None if regular_braking is None else float(regular_braking)
        self.rate_limit = rate_limit
        if not (
            deviation_scale is None
            or deviation_scale == "box"
            or (not isinstance(deviation_scale, str) and float(deviation_scale) > 0)
        ):
            raise ConfigurationError(
                f"InputTVO: deviation_scale must be None, 'box' or a number > 0, got "
                f"{deviation_scale!r}"
            )
        self.deviation_scale = deviation_scale
        if receding_band is not None:
            receding_band = float(receding_band)
            if not (receding_band > 0 and np.isfinite(receding_band)):
                raise ConfigurationError(
                    f"InputTVO: receding_band must be None or positive and finite (1/s), got "
                    f"{receding_band}"
                )
        self.receding_band = receding_band
        self.scale = scale if scale is None or isinstance(scale, str) else np.asarray(scale, float)

    @property
    def barrier_in_effect(self) -> LogBarrier:
        """The barrier given, or (None) :func:`~flatctl.layers.defaults.input_barrier`."""
        return defaults.input_barrier() if self.barrier is None else self.barrier

    def rate_limit_of(self, system: Any) -> TimeVarying | None:
        """``r(t)`` as a :class:`~flatctl.timevarying.TimeVarying` of 1 or ``m`` entries, or None.

        Parameters
        ----------
        system : FlatSystem
            The plant (its input size ``m``).

        Raises
        ------
        ConfigurationError
            A constant limit that is not positive, or a limit of the wrong size.
        """
        if self.rate_limit is None:
            return None
        limit = as_time_function(self.rate_limit, f"{self.name}: rate_limit")
        if limit.size not in (1, system.n_inputs):
            raise ConfigurationError(
                f"{self.name}: rate_limit has {limit.size} entries, the input of "
                f"{type(system).__name__} has {system.n_inputs} (or give one number)"
            )
        if limit.is_constant and not np.all(limit.numeric(0.0) > 0):
            raise ConfigurationError(
                f"{self.name}: rate_limit must be positive (input units per second), got "
                f"{limit.numeric(0.0).tolist()}"
            )
        return limit

    def validate_rate_limit(self, system: Any, t_final: float, t0: float = 0.0) -> None:
        """Check ``r(t) > 0`` and finite over ``[t0, t_final]`` (a run does it before it starts).

        Parameters
        ----------
        system : FlatSystem
            The plant (its input size).
        t_final, t0 : float
            The interval (s).

        Raises
        ------
        ConfigurationError
            Naming the first time and value where it is not.
        """
        limit = self.rate_limit_of(system)
        if limit is not None:
            _PositiveRate(limit, self.name).validate(t_final, t0)

    def guards(self, system: Any) -> tuple[Constraint, ...]:
        """The constraints the layer adds on its own: the regularity guard (default on where the
        plant declares a ``regular_margin``), keeping ``regular(x) >= epsilon``.

        Parameters
        ----------
        system : FlatSystem
            The plant.

        Returns
        -------
        tuple of Constraint
            Empty, or one :class:`~flatctl.layers.regularity.RegularityGuard`.
        """
        margin = self.regular_margin
        if isinstance(margin, str):  # "auto": the plug-in's own margin, if it declares one
            margin = system.regular_margin
        if margin is None or not system.regular_labels():
            return ()
        if self.regular_braking is None:
            return (RegularityGuard(system, margin, self.regular_gain),)
        boxes = [c.bind(system).bounds() for c in self.constraints]
        return (
            RegularityGuard(
                system,
                margin,
                self.regular_gain,
                braking=self.regular_braking,
                boxes=[b for b in boxes if b is not None],
            ),
        )

    def all_constraints(self, system: Any) -> tuple[Constraint, ...]:
        """The user's input constraints, then :meth:`guards`.

        Parameters
        ----------
        system : FlatSystem
            The plant.
        """
        return tuple(c.bind(system) for c in self.constraints) + self.guards(system)

    @property
    def input_ports(self) -> tuple[str, ...]:  # type: ignore[override]
        """``x``, ``u``, with an ``output_weight`` ``barrier_curvature``, with the default gain
        ``target_rate``."""
        ports = ("x", "u", "barrier_curvature") if self.output_weight else ("x", "u")
        return ports + (("target_rate",) if self.gain is None else ())

    @property
    def optional_input_ports(self) -> tuple[str, ...]:  # type: ignore[override]
        """Input ports a cascade may leave unwired: ``barrier_curvature`` with ``"auto"``,
        ``target_rate`` with the default gain."""
        ports = ("barrier_curvature",) if self.output_weight == "auto" else ()
        return ports + (("target_rate",) if self.gain is None else ())

    def gain_of(self, target_rate: Any = None) -> Any:
        """``b`` (1/s): as given, or :func:`~flatctl.layers.defaults.input_gain` of the
        upstream target rate ``lambda`` (a number or a constant CasADi expression).

        Parameters
        ----------
        target_rate : float or casadi.SX, optional
            ``lambda`` (1/s) read on the ``target_rate`` port.
        """
        if self.gain is not None:
            return self.gain
        rate = None if target_rate is None else float(ca.evalf(target_rate))
        return defaults.input_gain(rate)

    def weight(self, system: Any) -> np.ndarray:
        """The base weight ``W`` of ``l0``, shape (m, m) (the identity by default).

        Parameters
        ----------
        system : FlatSystem
            The plant (its input size ``m``).

        Raises
        ------
        ConfigurationError
            ``W`` not symmetric positive definite of the input's size.
        """
        m = system.n_inputs
        w = weight_matrix(1.0 if self.cost is None else self.cost, m, self.name, "cost weight")
        declared = system.input_scale
        if declared is None and self.barrier is None:
            declared = defaults.input_scale(self.constraints, m)
        values = resolve_scale(self.name, self.scale, declared, m, "input")
        return w if values is None else w / np.outer(values, values)

    def setup(self, system: Any) -> None:
        """Check the cost weight and the input constraints against the plant's input.

        Parameters
        ----------
        system : FlatSystem
            The plant.
        """
        m, n = system.n_inputs, system.n_states
        self.weight(system)
        self.rate_limit_of(system)
        for c in self.constraints:
            c = c.bind(system)
            c.check_dimension(m, f"the input of {type(system).__name__}")
            if self.check_convexity:
                c.check_convex(m, n_states=n if c.uses_state else None)

    def constraint_values(self, ub: Any, t: Any, x: Any, system: Any = None) -> Any:
        """All input constraint values stacked, shape (p, 1).

        Parameters
        ----------
        ub : casadi.SX or array_like, shape (m,)
            Applied input.
        t : float or casadi.SX
            Time (s).
        x : casadi.SX or array_like, shape (n,)
            Plant state (for state-dependent limits).
        system : FlatSystem, optional
            The plant: with it, the layer's own :meth:`guards` are included.
        """
        constraints = self.constraints if system is None else self.all_constraints(system)
        if not constraints:
            return ca.SX(0, 1)
        return ca.vertcat(*[c(ub, t, x if c.uses_state else None) for c in constraints])

    def constraint_labels(self, system: Any = None) -> tuple[str, ...]:
        """Labels of :meth:`constraint_values`.

        Parameters
        ----------
        system : FlatSystem, optional
            The plant: with it, the labels of the layer's own :meth:`guards` are included.
        """
        constraints = self.constraints if system is None else self.all_constraints(system)
        return tuple(label for c in constraints for label in c.labels())

    def surrogate(
        self, system: Any, ub: Any, ur: Any, t: Any, x: Any, curvature: Any = None
    ) -> Any:
        """``L(ub, ur, t, x) = l0 - (1/c_u) sum_i log(-l_i)`` (M2).

        Parameters
        ----------
        system : FlatSystem
            The plant.
        ub, ur : casadi.SX, shape (m, 1)
            Applied and requested input.
        t : casadi.SX
            Time (s).
        x : casadi.SX, shape (n, 1)
            Plant state.
        curvature : casadi.SX, shape (m, m), optional
            The upstream output layer's barrier curvature (needed with an ``output_weight``).
        """
        e = ub - ur
        weight = self.deviation_weight(system, ur, x, curvature, t=t)
        values = self.constraint_values(ub, t, x, system)
        q = ca.bilin(weight, e, e)
        scale = self.deviation_scale_at(t)
        if scale is not None:  # pseudo-Huber: q near e = 0, linear growth beyond the scale
            q = 2 * scale**2 * (ca.sqrt(1 + q / scale**2) - 1)
        return q + self.barrier_in_effect(values, t)

    def deviation_scale_at(self, t: Any) -> Any:
        """``delta(t)`` of the pseudo-Huber deviation, or None for the quadratic one.

        Parameters
        ----------
        t : casadi.SX
            Time (s).
        """
        scale = self.deviation_scale
        if scale is None:
            return None
        if isinstance(scale, str):  # "box": the narrowest width of the box limits
            boxes = [c.bounds() for c in self.constraints if c.bounds() is not None]
            widths = [ca.mmin(upper(t) - lower(t)) for lower, upper in boxes]
            if not widths:
                return None
            return widths[0] if len(widths) == 1 else ca.mmin(ca.vertcat(*widths))
        return float(scale)

    def declare(self, ctx: BuildContext) -> None:
        """The state ``ub``, one entry per plant input."""
        m = ctx.system.n_inputs
        labels = tuple(f"{self.name}.ub[{u}]" for u in ctx.system.inputs)
        ctx.new_state(self.name, m, labels)

    def outputs(self, ctx: BuildContext, inputs: dict[str, Any]) -> dict[str, Any]:
        """The applied input ``ub`` (the layer's state), guarded strictly inside the limits."""
        ub, t, x = ctx.state_of(self.name), ctx.t, inputs["x"]
        # Input constraints are checked for size and convexity at setup.
        values = ctx.constrain(
            self.name,
            self.all_constraints(ctx.system),
            ub,
            kind="input",
            barrier=self.barrier_in_effect,
            x=x,
            check_convexity=False,
            where=f"the input of {type(ctx.system).__name__}",
        )
        ctx.monitor(self.name, "constraints", values)
        ctx.monitor(self.name, "c", self.barrier_in_effect.penalty(t))
        ctx.monitor(self.name, "requested", inputs["u"], diagnostic=True)
        return {"u": ub}

    def state_rate(self, ctx: BuildContext, inputs: dict[str, Any]) -> None:
        """``ubdot = -Lam_u^-1 (dsigma/dt + Lam_r urdot + b sigma)`` by AD (M9)."""
        ub, t, x, ur = ctx.state_of(self.name), ctx.t, inputs["x"], inputs["u"]
        m = ctx.system.n_inputs
        if self.receding_band is not None and inputs.get("barrier_curvature") is not None:
            # The gated curvature replaces the port's on this layer's inputs, so that the start
            # (damped Newton at t0) and the exported controller use the same weight.
            inputs["barrier_curvature"] = self.released_curvature(ctx, inputs)
        ur_sym = ca.SX.sym("ur", m)
        surrogate = self.surrogate(ctx.system, ub, ur_sym, t, x, inputs.get("barrier_curvature"))
        sigma, lam_u = ca.gradient(surrogate, ub), ca.hessian(surrogate, ub)[0]
        lam_r = ca.jacobian(sigma, ur_sym)
        # dsigma/dt with ub and ur held: through t, the plant state and upstream states (the
        # output weight's curvature) only.
        dsigma_dt = ctx.ddt(sigma, f"sigma of {self.name}", hold=(ub,))
        ur_dot = ctx.ddt(ur, f"the requested input of {self.name}")
        gain = self.gain_of(inputs.get("target_rate"))
        rate = -ca.solve(lam_u, dsigma_dt + ca.mtimes(lam_r, ur_dot) + gain * sigma)
        rate = ca.substitute(rate, ur_sym, ur)
        limit = self.rate_limit_of(ctx.system)
        if limit is not None:
            # Smooth, monotone, strictly within |ubdot| < r: w / (1 + (w / r)^4)^(1/4).
            r = limit(t) * ca.DM.ones(m, 1) if limit.size == 1 else limit(t)
            rate = rate / (1 + (rate / r) ** 4) ** 0.25
            ctx.validators.append(_PositiveRate(limit, self.name))
            ctx.monitor(self.name, "rate_limit", r)
        ctx.monitor(self.name, "sigma", ca.substitute(sigma, ur_sym, ur), diagnostic=True)
        ctx.set_rate(ub, rate)

    def released_curvature(self, ctx: BuildContext, inputs: dict[str, Any]) -> Any:
        """The port's curvature times :func:`~flatctl.layers.output_weight.receding_gate`.

        The curvature's rate is its total time derivative along the closed loop with the plant
        driven by the request ``ur`` in place of ``ub`` (the gate is a function of the plant
        state, time and the upstream states, never of this layer's own state).

        Parameters
        ----------
        ctx : BuildContext
            The build in progress (the plant's and the upstream layers' rates known).
        inputs : dict
            This layer's inputs: ``x``, ``u`` and ``barrier_curvature``.

        Returns
        -------
        casadi.SX, shape (m, m)
        """
        curvature = inputs["barrier_curvature"]
        rate = ctx.ddt(curvature, f"the barrier curvature read by {self.name}")
        rate = ca.substitute(rate, ctx.state_of(self.name), inputs["u"])
        gate = receding_gate(curvature, rate, self.receding_band)
        ctx.monitor(self.name, "receding_gate", gate, diagnostic=True)
        return gate * curvature

    def __repr__(self) -> str:
        return (
            f"InputTVO(name={self.name!r}, constraints={len(self.constraints)}, "
            f"barrier={self.barrier_in_effect!r}, "
            f"gain={'default' if self.gain is None else self.gain}"
            + (f", output_weight={self.output_weight!r})" if self.output_weight else ")")
        )


class _PositiveRate:
    """Checks a time-varying rate limit ``r(t) > 0`` over a run's interval before it runs."""

    def __init__(self, limit: TimeVarying, owner: str) -> None:
        self.limit, self.owner = limit, owner

    def validate(self, t_final: float, t0: float = 0.0, samples: int = VALIDATION_SAMPLES) -> None:
        """Raise :class:`~flatctl.errors.ConfigurationError` at the first time ``r(t) <= 0``.

        Parameters
        ----------
        t_final, t0 : float
            The run's interval (s).
        samples : int
            Equally spaced times checked, both ends included.
        """
        tsym = ca.SX.sym("t")
        f = ca.Function("rate_limit", [tsym], [self.limit(tsym)]).map(samples)
        times = np.linspace(t0, t_final, samples)
        values = np.asarray(f(times), float)
        bad = ~(np.isfinite(values) & (values > 0))
        if bad.any():
            j = int(np.argmax(bad.any(axis=0)))
            i = int(np.argmax(bad[:, j]))
            raise ConfigurationError(
                f"{self.owner}: rate_limit must stay positive and finite, got "
                f"{values[i, j]:.6g} at t = {times[j]:.4g} s"
            )
