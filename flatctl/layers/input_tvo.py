"""Input layer: a barrier gradient flow that keeps the applied input inside its limits (M9, M10)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from ..constraint import Constraint
from ..errors import ConfigurationError, InfeasibleStartError
from ..model.barrier import LogBarrier
from ..model.jit import NumericFunction
from ..timevarying import TimeVarying, as_time_function
from .base import BuildContext, Layer, resolve_scale
from .regularity import RegularityGuard

__all__ = ["AUTO_OUTPUT_WEIGHT", "GATE_BAND", "InputTVO"]

#: ``beta`` of ``output_weight="auto"`` where an upstream output layer provides its barrier
#: curvature (docs/saturation.md: the campaign measurements behind it).
AUTO_OUTPUT_WEIGHT = 1.0
#: Band of the saturation gate of ``"auto"``: the weight rises from 0 to its full value while a
#: limit's value at the request goes from ``-GATE_BAND`` (box: times its width) to 0.
GATE_BAND = 0.1


class InputTVO(Layer):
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
        Barrier and schedule ``c_u(t)`` (default ``LogBarrier(c0=20, rate=0.5)``).
    gain : float
        ``b > 0`` (1/s): the rate at which ``sigma`` decays; should be several times the output
        layer's poles (small-gain, theory §6).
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
        ``"auto"`` (default) uses the plug-in's ``input_scale`` (none declared: 1).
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

    def __init__(
        self,
        constraints: Sequence[Constraint] = (),
        barrier: LogBarrier | None = None,
        gain: float = 20.0,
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
    ) -> None:
        super().__init__(name or "input_tvo")
        self.constraints = tuple(constraints)
        for c in self.constraints:
            if not isinstance(c, Constraint):
                raise ConfigurationError(f"InputTVO: {c!r} is not a flatctl Constraint")
        self.barrier = barrier or LogBarrier(c0=20.0, rate=0.5)
        gain = float(gain)
        if not (gain > 0 and np.isfinite(gain)):
            raise ConfigurationError(f"InputTVO: gain b must be positive and finite, got {gain}")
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
        self.scale = scale if scale is None or isinstance(scale, str) else np.asarray(scale, float)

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
            margin = getattr(system, "regular_margin", None)
        if margin is None or not system.regular_labels():
            return ()
        return (RegularityGuard(system, margin, self.regular_gain),)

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
        """``x``, ``u`` and, with an ``output_weight``, ``barrier_curvature``."""
        return ("x", "u", "barrier_curvature") if self.output_weight else ("x", "u")

    @property
    def optional_input_ports(self) -> tuple[str, ...]:
        """Input ports a cascade may leave unwired: ``barrier_curvature`` with ``"auto"``."""
        return ("barrier_curvature",) if self.output_weight == "auto" else ()

    def beta(self, has_curvature: bool) -> float:
        """The output weight in effect: a number as given; ``"auto"``:
        :data:`AUTO_OUTPUT_WEIGHT` with the barrier curvature wired, else 0.

        Parameters
        ----------
        has_curvature : bool
            Whether the ``barrier_curvature`` port is wired.
        """
        if self.output_weight == "auto":
            return AUTO_OUTPUT_WEIGHT if has_curvature else 0.0
        return float(self.output_weight)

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
        w = np.eye(m) if self.cost is None else np.asarray(self.cost, dtype=float)
        if w.ndim == 0:
            w = float(w) * np.eye(m)
        if w.shape != (m, m) or not np.allclose(w, w.T) or np.linalg.eigvalsh(w)[0] <= 0:
            raise ConfigurationError(
                f"{self.name}: cost weight must be symmetric positive definite ({m}x{m}), "
                f"got {w.tolist()}"
            )
        declared = getattr(system, "input_scale", None)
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
        return q + self.barrier(values, t)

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
            widths = [
                ca.mmin(c.upper(t) - c.lower(t))
                for c in self.constraints
                if hasattr(c, "lower") and hasattr(c, "upper")
            ]
            if not widths:
                return None
            return widths[0] if len(widths) == 1 else ca.mmin(ca.vertcat(*widths))
        return float(scale)

    def saturation_gate(self, system: Any, ur: Any, t: Any, x: Any) -> Any:
        """``g(ur, t, x)`` in [0, 1]: 0 while the request is well inside every input limit, 1 once
        it reaches one; the ``"auto"`` output weight is ``g`` :data:`AUTO_OUTPUT_WEIGHT`.

        Each limit's value at the request, ``l_i(ur)`` (divided by the box width for a box), is
        passed through a quintic smooth step from 0 at ``-GATE_BAND`` to 1 at 0 (C^2);
        ``g = 1 - prod_i (1 - step_i)``.

        Parameters
        ----------
        system : FlatSystem
            The plant.
        ur : casadi.SX, shape (m, 1)
            Requested input.
        t : casadi.SX
            Time (s).
        x : casadi.SX, shape (n, 1)
            Plant state.
        """
        rows = []
        for c in self.all_constraints(system):
            value = c(ur, t, x if c.uses_state else None)
            if hasattr(c, "lower") and hasattr(c, "upper"):
                width = c.upper(t) - c.lower(t)
                value = value / ca.vertcat(width, width)
            rows.append(value)
        if not rows:
            return ca.SX(0)
        z = ca.fmin(ca.fmax(1 + ca.vertcat(*rows) / GATE_BAND, 0), 1)
        step = z**3 * (10 - 15 * z + 6 * z**2)
        free = 1
        for i in range(step.numel()):
            free = free * (1 - step[i])
        return 1 - free

    def deviation_weight(
        self, system: Any, ur: Any, x: Any, curvature: Any = None, t: Any = None
    ) -> Any:
        """The weight of ``l0``: ``W``, plus ``beta J^T Bhat J`` with an ``output_weight``.

        Parameters
        ----------
        system : FlatSystem
            The plant.
        ur : casadi.SX, shape (m, 1)
            Requested input (``J = dv/du`` is taken there).
        x : casadi.SX, shape (n, 1)
            Plant state.
        curvature : casadi.SX, shape (m, m), optional
            ``Bhat``, the upstream output layer's barrier curvature (its ``barrier_curvature``
            port, wired to this layer's input port of the same name).
        t : casadi.SX, optional
            Time (s): with ``"auto"``, ``beta`` is gated by :meth:`saturation_gate` (without
            ``t``, ungated).
        """
        weight = ca.DM(self.weight(system))
        beta = self.beta(curvature is not None)
        if not beta:
            return weight
        if curvature is None:
            raise ConfigurationError(
                f"{self.name}: output_weight = {self.output_weight:g} needs the upstream output "
                "layer's barrier curvature on its input port 'barrier_curvature'"
            )
        m = system.n_inputs
        u_sym = ca.SX.sym("u", m)
        _, v = system.forward(x, u_sym)
        jac = ca.substitute(ca.jacobian(v, u_sym), u_sym, ur)
        if self.output_weight == "auto" and t is not None:
            beta = beta * self.saturation_gate(system, ur, t, x)
        return weight + beta * ca.mtimes([jac.T, curvature, jac])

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
            barrier=self.barrier,
            x=x,
            check_convexity=False,
            where=f"the input of {type(ctx.system).__name__}",
        )
        ctx.monitor(self.name, "constraints", values)
        ctx.monitor(self.name, "c", self.barrier.penalty(t))
        ctx.monitor(self.name, "requested", inputs["u"])
        return {"u": ub}

    def state_rate(self, ctx: BuildContext, inputs: dict[str, Any]) -> None:
        """``ubdot = -Lam_u^-1 (dsigma/dt + Lam_r urdot + b sigma)`` by AD (M9)."""
        ub, t, x, ur = ctx.state_of(self.name), ctx.t, inputs["x"], inputs["u"]
        m = ctx.system.n_inputs
        ur_sym = ca.SX.sym("ur", m)
        surrogate = self.surrogate(ctx.system, ub, ur_sym, t, x, inputs.get("barrier_curvature"))
        sigma, lam_u = ca.gradient(surrogate, ub), ca.hessian(surrogate, ub)[0]
        lam_r = ca.jacobian(sigma, ur_sym)
        # dsigma/dt with ub and ur held: through t, the plant state and upstream states (the
        # output weight's curvature) only.
        dsigma_dt = ctx.ddt(sigma, f"sigma of {self.name}", hold=(ub,))
        ur_dot = ctx.ddt(ur, f"the requested input of {self.name}")
        rate = -ca.solve(lam_u, dsigma_dt + ca.mtimes(lam_r, ur_dot) + self.gain * sigma)
        rate = ca.substitute(rate, ur_sym, ur)
        limit = self.rate_limit_of(ctx.system)
        if limit is not None:
            # Smooth, monotone, strictly within |ubdot| < r: w / (1 + (w / r)^4)^(1/4).
            r = limit(t) * ca.DM.ones(m, 1) if limit.size == 1 else limit(t)
            rate = rate / (1 + (rate / r) ** 4) ** 0.25
            ctx.validators.append(_PositiveRate(limit, self.name))
            ctx.monitor(self.name, "rate_limit", r)
        ctx.monitor(self.name, "sigma", ca.substitute(sigma, ur_sym, ur))
        ctx.set_rate(ub, rate)

    # ------------------------------------------------------------ initial state
    def initializer(self, ctx: BuildContext, inputs: dict[str, Any]) -> Any:
        """``ub(0)`` from ``ur(0)``: the projection and Newton functions built once per build
        (a subclass that overrides :meth:`initial_state` gets that instead)."""
        if type(self).initial_state is not InputTVO.initial_state:
            return super().initializer(ctx, inputs)
        system = ctx.system
        built: dict[str, Any] = {}

        wired = "barrier_curvature" in inputs

        def initial(values: dict[str, np.ndarray], t0: float) -> np.ndarray:
            if not built:  # on the first run: a build that is never run compiles nothing
                built.update(self._functions(system, wired))
            return self._initial(system, built, values, t0)

        return initial

    def _functions(self, system: Any, wired: bool) -> dict[str, Any]:
        m, n = system.n_inputs, system.n_states
        ub, ur, t, x = ca.SX.sym("ub", m), ca.SX.sym("ur", m), ca.SX.sym("t"), ca.SX.sym("x", n)
        curvature = ca.SX.sym("curvature", m, m) if self.beta(wired) else None
        surrogate = self.surrogate(system, ub, ur, t, x, curvature)
        sigma, lam = ca.gradient(surrogate, ub), ca.hessian(surrogate, ub)[0]
        values = self.constraint_values(ub, t, x, system)
        extra = [ca.vec(curvature)] if curvature is not None else [ca.SX(0, 1)]
        args, names = [ub, ur, t, x, *extra], ["ub", "ur", "t", "x", "curvature"]
        # The nearest point of a general input set, parametrised by (ur, t, x): built once.
        nlp = {"x": ub, "p": ca.vertcat(ur, t, x), "f": ca.sumsqr(ub - ur), "g": values}
        ipopt = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes"}
        sqp = {
            "print_time": False,
            "print_header": False,
            "print_iteration": False,
            "print_status": False,
            "qpsol": "qrqp",
            "qpsol_options": {
                "print_iter": False,
                "print_header": False,
                "print_info": False,
                "error_on_fail": False,
            },
            "error_on_fail": False,
        }
        newton_f = ca.Function(
            "input_newton",
            args,
            [surrogate, sigma, lam, ca.mmax(values) if values.numel() else -1],
            names,
            ["L", "sigma", "Lam", "l_max"],
        )
        return {
            "newton": NumericFunction(newton_f),
            "values": NumericFunction(
                ca.Function("input_values", [ub, ur, t, x], [values], names[:4], ["l"])
            ),
            "projection": ca.nlpsol("input_projection", "sqpmethod", nlp, sqp),
            "projection_ipopt": ca.nlpsol("input_projection_ipopt", "ipopt", nlp, ipopt),
        }

    def _strictly_inside(
        self, system: Any, functions: dict[str, Any], ur0: np.ndarray, t0: float, x0: np.ndarray
    ) -> np.ndarray:
        values = functions["values"]
        # Boxes: clip into the band a margin inside the bounds, also when ur(0) is strictly
        # inside but hugging a bound (the barrier gradient there would be ~1/(c_u slack)).
        ub = ur0.copy()
        boxes = [c for c in self.constraints if hasattr(c, "lower") and hasattr(c, "upper")]
        for box in boxes:
            lo, hi = box.lower.numeric(t0), box.upper.numeric(t0)
            pad = self.margin * (hi - lo)
            ub = np.clip(ub, lo + pad, hi - pad)
        if np.all(np.asarray(values(ub, ur0, t0, x0)) < 0):
            return ub
        # General sets: the nearest point with every l_i <= -margin (one small NLP at t0 only).
        # SQP with qrqp is fast for the usual (linear) limits; ipopt is the fallback.
        for solver in ("projection", "projection_ipopt"):
            sol = functions[solver](x0=ub, p=np.r_[ur0, t0, x0], ubg=-self.margin)
            candidate = np.asarray(sol["x"]).reshape(-1)
            if np.all(np.asarray(values(candidate, ur0, t0, x0)) < 0):
                break
        ub = candidate
        if not np.all(np.asarray(values(ub, ur0, t0, x0)) < 0):
            lv = np.asarray(values(ub, ur0, t0, x0)).reshape(-1)
            i = int(np.argmax(lv))
            raise InfeasibleStartError(
                f"{self.name}: no input strictly inside the input constraints at t = {t0:g} s: "
                f"{self.constraint_labels(system)[i]} = {lv[i]:.3g} at the nearest point "
                f"{np.round(ub, 6).tolist()} (requested {np.round(ur0, 6).tolist()})"
            )
        return ub

    def initial_state(self, system: Any, inputs: dict[str, np.ndarray], t0: float) -> np.ndarray:
        """``ub(0)``: ``ur(0)`` moved strictly inside, then (``initial="optimal"``) damped Newton
        on ``sigma = 0`` with a feasibility-keeping line search.

        Builds its functions on every call; a closed loop uses :meth:`initializer`, which builds
        them once per build.

        Parameters
        ----------
        system : FlatSystem
            The plant.
        inputs : dict of str to numpy.ndarray
            ``x`` (plant state), ``u`` (requested input) and, with an ``output_weight``,
            ``barrier_curvature`` (flattened), at ``t0``.
        t0 : float
            Initial time (s).

        Returns
        -------
        numpy.ndarray, shape (m,)
        """
        functions = self._functions(system, "barrier_curvature" in inputs)
        return self._initial(system, functions, inputs, t0)

    def _initial(
        self, system: Any, functions: dict[str, Any], inputs: dict[str, np.ndarray], t0: float
    ) -> np.ndarray:
        x0, ur0 = np.asarray(inputs["x"], float), np.asarray(inputs["u"], float)
        curvature = np.asarray(inputs.get("barrier_curvature", np.zeros(0)), float).reshape(-1)
        ub = self._strictly_inside(system, functions, ur0, t0, x0)
        if self.initial == "projected":
            return ub
        newton = functions["newton"]
        L, sigma, lam, _ = (np.asarray(a, float) for a in newton(ub, ur0, t0, x0, curvature))
        for _ in range(100):
            sigma = sigma.reshape(-1)
            if np.linalg.norm(sigma) < 1e-12:
                break
            step = -np.linalg.solve(lam, sigma)
            decrease = 1e-4 * float(sigma @ step)
            s = 1.0
            while s > 1e-12:
                trial = ub + s * step
                L1, sigma1, lam1, l_max = (
                    np.asarray(a, float) for a in newton(trial, ur0, t0, x0, curvature)
                )
                # Armijo on L, or (once L is flat to rounding) a decrease of |sigma|.
                better = L1.item() <= L.item() + s * decrease or np.linalg.norm(sigma1) < (
                    1.0 - 1e-4 * s
                ) * np.linalg.norm(sigma)
                if l_max.item() < 0 and better:
                    break
                s *= 0.5
            else:
                break
            ub, L, sigma, lam = trial, L1, sigma1, lam1
        return ub

    def __repr__(self) -> str:
        return (
            f"InputTVO(name={self.name!r}, constraints={len(self.constraints)}, "
            f"barrier={self.barrier!r}, gain={self.gain:g}"
            + (f", output_weight={self.output_weight!r})" if self.output_weight else ")")
        )


class _PositiveRate:
    """Checks a time-varying rate limit ``r(t) > 0`` over a run's interval before it runs."""

    def __init__(self, limit: TimeVarying, owner: str) -> None:
        self.limit, self.owner = limit, owner

    def validate(self, t_final: float, t0: float = 0.0, samples: int = 2001) -> None:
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
