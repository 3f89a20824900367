"""Output layer: time-varying optimization of the flat output (theory M5–M8, paper eq. 4)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from ..configurable import stamp
from ..constraint import Constraint
from ..errors import ConfigurationError, ReferenceSmoothnessError
from ..model.barrier import LogBarrier
from ..model.cost import Cost
from . import defaults
from .anti_windup import AntiWindup
from .base import BuildContext, FunctionInitializer, Layer, resolve_scale
from .direction import DirectionPreserving
from .hurwitz import companion, hurwitz_coefficients
from .laws import StatefulBarrier

__all__ = ["JET_ORDER_EXTRA", "OutputTVO"]

#: Derivative orders of the barrier term beyond the flat order ``k`` that the closed loop takes
#: (the law reads ``D0^k grad B``, order ``k + 1``; the input layer differentiates the request
#: once more along the loop, ``k + 2``; the integrator's Jacobian once more, ``k + 3``): with 3,
#: many fixed walls are one Taylor jet exact to that order
#: (:meth:`~flatctl.model.barrier.LogBarrier.of_constraints`). ``None`` (the default): the
#: stacked sum's call node. The jet's closed loop equals the walls' one by one
#: (tests/properties/test_stacked_jet.py) but, on CasADi 3.8.2, its Jacobian compiles slower
#: than the call node's (docs/speed.md, "Constraints by the hundred").
JET_ORDER_EXTRA: int | None = None


class OutputTVO(Layer):
    """Drive ``grad_y F`` and its first ``k-1`` total derivatives along a Hurwitz target system.

    With ``F(y, t) = f0(y, t) - (1/c(t)) sum_i log(-f_i(y, t))`` (M1) and ``eta_0 = grad_y F``,
    ``eta_i = D0 eta_{i-1}`` (M5, M6), the flat input is
    ``v = -H^-1 [sum_i a_i eta_i + D0 eta_{k-1}]`` (M7) and the nominal input
    ``u = psi^-1(phi(x), v)`` (M8). Along the closed loop with ``u`` applied,
    ``eta(t) = exp((Hhat ⊗ I) t) eta(0)``.

    Parameters
    ----------
    cost : Cost
        ``f0(y, t)``, strongly convex in ``y``; a reference inside must be ``C^k`` in time.
    constraints : sequence of Constraint
        Output constraints ``f_i(y, t) <= 0``, convex in ``y``.
    barrier : LogBarrier, optional
        Barrier and schedule ``c(t)``. Default (None): derived at setup from the reference, the
        constraints, the output scale and the input limits downstream
        (:func:`~flatctl.layers.defaults.output_defaults`: ``c = L^2 / (2 l^2)`` for a standoff
        ``l``, rising from ``c / rho`` at the target rate, reach ``l``).
    poles : array_like, shape (k,), optional
        Target-system poles (1/s). Default (neither poles nor coefficients): ``k`` poles at
        ``-lambda``, ``lambda = rho omega_r`` (``omega_r`` the reference's bandwidth) capped by
        the flat input the input limits downstream spare where the barrier engages
        (:func:`~flatctl.layers.defaults.output_defaults`; docs/tuning.md, "Defaults"). A
        cascade hands the limits to the layer (:meth:`hear_downstream`); built alone it knows
        none and the rate is ``rho omega_r``.
    coefficients : array_like, shape (k,), optional
        ``(a_0, ..., a_{k-1})`` instead of poles.
    name : str, optional
        Layer name (default ``"output_tvo"``).
    check_convexity : bool
        Spot-check every constraint's convexity at setup (default True).
    law : StatefulBarrier, optional
        A barrier with a layer state per constraint (theory M11), e.g.
        :class:`~flatctl.layers.laws.AnticipatingBarrier`: its rate enters the predictor ``D0``
        and the law inverts ``M = d eta_{k-1} / d z_{k-1}`` (by AD), so ``eta`` still follows the
        target system exactly. Default ``None``: the time-only barrier of M1 (no state).
    anti_windup : AntiWindup, optional
        Slow the target system along the flat-input directions the plant is not given (M14):
        a state ``S`` (``m x m``) that contracts while the applied flat input falls short of the
        nominal one, read through the closed loop's vector field, and scales the target's poles
        in the corrector, ``v = -M^-1 [sum_i a_i S^{k-i} eta_i + D0 eta_{k-1}]``. With the
        nominal input applied, ``eta`` follows that modified target. Default ``None``: the fixed
        target system.
    preserve : DirectionPreserving, optional
        Scale the tracking part of the request (the cost's share of the law) by one factor so
        that the nominal input stays near the input box, the barrier's part whole (M15): the
        input layer then cuts no input alone and the request keeps its direction. Inside half
        the box (by default) nothing is scaled and the law is that of M7 / M11 / M14. Default
        ``None``.
    scale : "auto", None or array_like, shape (m,)
        Characteristic size of each output (its units, e.g. m or rad): ``f0`` is divided by
        ``L^2`` (:meth:`cost_scale`), so the barrier penalties and poles that suit one problem
        suit the same problem in other units. ``"auto"`` (default) uses the plug-in's
        ``output_scale`` (none declared: 1); ``None``: 1.

    Notes
    -----
    Ports: input ``x`` (plant state); outputs ``u`` (nominal input ``ur``, shape (m,)), ``v``
    (flat input), ``y`` (flat output), ``barrier_curvature`` (``Bhat``, shape (m, m): the
    Hessian in ``y`` of the barrier term at ``y = h(x)``, which an input layer's
    ``output_weight`` reads) and ``target_rate`` (``lambda``, 1/s, the fastest target pole's
    magnitude, from which an input layer's default gain is derived). Monitors
    (``Result.signals["output_tvo.<name>"]``): ``eta`` (k m), ``c``, ``constraints``, with a
    reference ``reference``, with a ``law`` its state ``xi`` and with an ``anti_windup`` its
    scale ``S`` (``target_scale``, m m entries, column by column).

    Raises
    ------
    ConfigurationError
        At setup: non-Hurwitz poles, a constraint of the wrong size or failing the convexity spot
        check (:class:`~flatctl.errors.NonConvexConstraintError`), a reference less smooth than
        the flat order (:class:`~flatctl.errors.ReferenceSmoothnessError`).

    Examples
    --------
    A cart (flat order 2) sent to 1 m with a wall at 0.8 m in the way: the output settles just
    inside the wall, about ``1 / c(t)`` from it (M4).

    >>> import flatctl as fc
    >>> from flatctl.constraints import Box, HalfSpace
    >>> from flatctl.systems import DoubleIntegrator
    >>> layer = fc.OutputTVO(
    ...     fc.Tracking(fc.ConstantReference([1.0])),
    ...     [HalfSpace(normal=[1.0], offset=-0.8)],  # p - 0.8 <= 0
    ...     barrier=fc.LogBarrier(10.0, 1.0, c_max=100.0),
    ...     poles=[-3.0, -3.0],
    ... )
    >>> result = fc.simulate(fc.Cascade(DoubleIntegrator(dims=1), [layer]), [0.0, 0.0], 6.0,
    ...                      jit=False)
    >>> bool(0.7 < result.y[-1, 0] < 0.8), bool(result.max_violation() < 0)
    (True, True)
    """

    input_ports = ("x",)
    output_ports = ("u", "v", "y", "barrier_curvature", "target_rate")
    role = "output"

    def __init__(
        self,
        cost: Cost,
        constraints: Sequence[Constraint] = (),
        barrier: LogBarrier | None = None,
        poles: Any = None,
        coefficients: Any = None,
        name: str | None = None,
        check_convexity: bool = True,
        scale: Any = "auto",
        law: StatefulBarrier | None = None,
        anti_windup: AntiWindup | None = None,
        preserve: DirectionPreserving | None = None,
    ) -> None:
        super().__init__(name or "output_tvo")
        if not isinstance(cost, Cost):
            raise ConfigurationError(f"OutputTVO: cost must be a flatctl Cost, got {cost!r}")
        self.cost = cost
        self.constraints = tuple(constraints)
        for c in self.constraints:
            if not isinstance(c, Constraint):
                raise ConfigurationError(f"OutputTVO: {c!r} is not a flatctl Constraint")
            if c.uses_state:
                raise ConfigurationError(
                    f"OutputTVO: {c!r} depends on the plant state; "
                    "output constraints act on y and t only"
                )
        self.barrier = barrier
        self.poles, self.coefficients = poles, coefficients
        self.check_convexity = check_convexity
        self.scale = scale if scale is None or isinstance(scale, str) else np.asarray(scale, float)
        self.law = law
        self.anti_windup = anti_windup
        self.preserve = preserve

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "law" and value is not None and not isinstance(value, StatefulBarrier):
            raise ConfigurationError(
                f"OutputTVO: law must be a StatefulBarrier (e.g. AnticipatingBarrier()) or None, "
                f"got {value!r}"
            )
        if name == "anti_windup" and value is not None and not isinstance(value, AntiWindup):
            raise ConfigurationError(
                f"OutputTVO: anti_windup must be an AntiWindup or None, got {value!r}"
            )
        if name == "preserve" and value is not None and not isinstance(value, DirectionPreserving):
            raise ConfigurationError(
                f"OutputTVO: preserve must be a DirectionPreserving or None, got {value!r}"
            )
        super().__setattr__(name, value)

    @property
    def stateful(self) -> bool:
        """Whether the layer has a state (a ``law`` or an ``anti_windup``)."""
        return self.law is not None or self.anti_windup is not None

    def cost_scale(self, system: Any) -> float:
        """``L^2``, the square of the outputs' characteristic size, that divides ``f0``.

        The law is invariant under a change of units of ``y`` except for the balance between
        ``f0`` and the barrier: with ``f0`` divided by ``L^2`` (``L`` the geometric mean of the
        per-output scales), the same ``c(t)`` and poles give the same behaviour in metres,
        centimetres or radians, relative to the problem's size.

        Parameters
        ----------
        system : FlatSystem
            The plant; ``scale="auto"`` reads its ``output_scale`` (none declared: 1).

        Returns
        -------
        float
        """
        declared = system.output_scale
        values = resolve_scale(self.name, self.scale, declared, system.n_inputs, "output")
        if values is None:
            return 1.0
        return float(np.exp(2.0 * np.mean(np.log(values))))

    def barrier_for(self, system: Any) -> LogBarrier:
        """The barrier in effect: the one given, or the default derived for ``system``.

        Parameters
        ----------
        system : FlatSystem
            The plant (its flat order and output scale).

        Returns
        -------
        LogBarrier
        """
        if self.barrier is not None:
            return self.barrier
        return self._derived(system)[1]

    def hear_downstream(self, layers: Sequence[Layer]) -> None:
        """Read the input limits of the input layers after this one (a cascade calls it before
        :meth:`setup`): the default target rate and barrier are derived from them
        (:func:`~flatctl.layers.defaults.output_defaults`).

        Parameters
        ----------
        layers : sequence of Layer
            The layers downstream, in evaluation order.
        """
        found = None
        for layer in layers:
            if getattr(layer, "role", None) == "input":
                found = tuple(getattr(layer, "constraints", ()))
                break
        self.__dict__["_downstream"] = found

    def _derived(self, system: Any) -> tuple[float, LogBarrier]:
        """``(lambda, barrier)`` of :func:`~flatctl.layers.defaults.output_defaults`, kept until
        a parameter of the layer or the plant changes."""
        downstream = self.__dict__.get("_downstream")
        reference = self.cost.reference
        limits = None
        if downstream is not None:
            limits = defaults.input_limits(downstream, system.n_inputs, reference)
        key = (stamp(self, system, downstream), None if limits is None else tuple(limits))
        cached = self.__dict__.get("_derived_cache")
        if cached is None or cached[0] != key:
            given = None
            if self.poles is not None or self.coefficients is not None:
                roots = np.roots(np.r_[1.0, self.target_coefficients(system.order)[::-1]])
                given = float(np.max(np.abs(roots)))
            rate, barrier = defaults.output_defaults(
                system,
                reference,
                self.constraints,
                float(np.sqrt(self.cost_scale(system))),
                limits,
                given,
            )
            cached = (key, system.order, rate, barrier)
            self.__dict__["_derived_cache"] = cached
        return cached[2], cached[3]

    def target_rate(self, order: int) -> float:
        """``lambda``: the magnitude of the fastest target pole (1/s).

        Parameters
        ----------
        order : int
            The flat order ``k``.
        """
        roots = np.roots(np.r_[1.0, self.target_coefficients(order)[::-1]])
        return float(np.max(np.abs(roots)))

    def setup(self, system: Any) -> None:
        """Check the target system, the reference's smoothness and the constraints against the
        plant's flat order and output size.

        Parameters
        ----------
        system : FlatSystem
            The plant.
        """
        k, m = system.order, system.n_inputs
        if (self.poles is None and self.coefficients is None) or self.barrier is None:
            self._derived(system)
        self.target_coefficients(k)
        if self.cost.smoothness is None:
            raise ReferenceSmoothnessError(
                f"{self.name}: the cost's reference {self.cost.reference!r} does not declare its "
                f"smoothness in time; set the class attribute `smoothness` (flat order {k} of "
                f"{type(system).__name__} needs C^{k})"
            )
        if self.cost.smoothness < k:
            raise ReferenceSmoothnessError(
                f"{self.name}: the cost's reference is C^{self.cost.smoothness} in time, but flat "
                f"order {k} of {type(system).__name__} needs C^{k} (M7 uses d^k r/dt^k); use "
                f"SplineReference(..., degree={k + 1 if k % 2 == 0 else k + 2}) or smoother"
            )
        barrier = self.barrier_for(system)
        if barrier.relaxed and barrier.smoothness < k + 2:
            raise ConfigurationError(
                f"{self.name}: RelaxedLogBarrier(degree={barrier.smoothness}) is only "
                f"C^{barrier.smoothness} at delta; flat order {k} needs degree >= {k + 2} "
                "(theory §4), or the command jumps when a constraint crosses delta"
            )
        for c in self.constraints:
            c.check_dimension(m, f"the flat output of {type(system).__name__}")
            if self.check_convexity:
                c.check_convex(m)
        if self.cost.reference is not None and self.cost.reference.dim != m:
            raise ConfigurationError(
                f"{self.name}: the reference has {self.cost.reference.dim} entries, the flat "
                f"output of {type(system).__name__} has {m}"
            )

    def target_coefficients(self, order: int) -> np.ndarray:
        """``(a_0, ..., a_{k-1})`` of the target system for flat order ``k`` (M6).

        Parameters
        ----------
        order : int
            The flat order ``k``.

        Returns
        -------
        numpy.ndarray, shape (k,)
            Default poles: those of :func:`~flatctl.layers.defaults.output_defaults`, derived at
            setup; before any setup, :func:`~flatctl.layers.defaults.target_poles` of the
            reference's bandwidth.
        """
        poles = self.poles
        if poles is None and self.coefficients is None:
            cached = self.__dict__.get("_derived_cache")
            if cached is not None and cached[1] == order:  # derived at setup for the plant
                poles = np.full(order, -cached[2])
            else:
                bandwidth = defaults.reference_bandwidth(self.cost.reference, order)
                poles = defaults.target_poles(order, bandwidth)
        return hurwitz_coefficients(order, poles, self.coefficients)

    def target_matrix(self, order: int) -> np.ndarray:
        """Companion matrix ``Hhat`` of the target system, shape (k, k) (M6).

        Parameters
        ----------
        order : int
            The flat order ``k``.
        """
        return companion(self.target_coefficients(order))

    def constraint_values(self, y: Any, t: Any) -> Any:
        """All output constraint values stacked, shape (p, 1).

        Parameters
        ----------
        y : casadi.SX or array_like, shape (m,)
            Flat output.
        t : float or casadi.SX
            Time (s).
        """
        return ca.vertcat(*[c(y, t) for c in self.constraints]) if self.constraints else ca.SX(0, 1)

    def constraint_labels(self) -> tuple[str, ...]:
        """Labels of :meth:`constraint_values`."""
        return tuple(label for c in self.constraints for label in c.labels())

    def barrier_term(self, y: Any, t: Any, system: Any = None) -> Any:
        """The barrier part of the surrogate, ``(1/c(t)) sum_i B(-f_i(y, t))`` (M1).

        Parameters
        ----------
        y : casadi.SX, shape (m, 1)
            Flat output.
        t : casadi.SX
            Time (s).
        system : FlatSystem, optional
            The plant, for the default barrier (:meth:`barrier_for`); needed when none was given.
            With it, many fixed affine constraints are one Taylor polynomial exact to
            :data:`JET_ORDER_EXTRA` orders above the flat order (see
            :meth:`~flatctl.model.barrier.LogBarrier.of_constraints`); without, a call node exact
            at every order.
        """
        if system is None or JET_ORDER_EXTRA is None:
            barrier = self.barrier if system is None else self.barrier_for(system)
            return barrier.of_constraints(self.constraints, y, t)
        order = system.order + JET_ORDER_EXTRA
        return self.barrier_for(system).of_constraints(self.constraints, y, t, order=order)

    def _surrogate(self, y: Any, t: Any, system: Any) -> Any:
        """``F = f0 / L^2 + Phi``: the cost over its scale and the time-only barrier (M7)."""
        return self.cost.f0(y, t) / self.cost_scale(system) + self.barrier_term(y, t, system)

    def flat_law(self, system: Any) -> ca.Function:
        """The law M7 in flat coordinates: ``(z, t) -> (v, eta, F)`` (built by AD).

        With a ``law`` (a stateful barrier) or an ``anti_windup`` the function is
        ``(z, xi, t) -> (v, eta, F, xidot, curvature, M)`` (M11, M14); see :meth:`state_law`.

        Parameters
        ----------
        system : FlatSystem
            The plant (its flat order ``k`` and output size ``m``).
        """
        if self.stateful:
            return self.state_law(system)
        k, m = system.order, system.n_inputs
        a = self.target_coefficients(k)
        z, t = ca.SX.sym("z", k * m), ca.SX.sym("t")
        y = z[:m]
        surrogate = self._surrogate(y, t, system)
        # D0 e = de/dt + sum_i (de/dz_i) z_{i+1}: the chain without the input (M5).
        direction = ca.vertcat(z[m:] if k > 1 else ca.SX(0, 1), ca.DM.zeros(m), 1)
        zt = ca.vertcat(z, t)

        def d0(e: Any) -> Any:
            return ca.jtimes(e, zt, direction)

        eta = [ca.gradient(surrogate, y)]
        for _ in range(1, k):
            eta.append(d0(eta[-1]))
        hessian = ca.hessian(surrogate, y)[0]
        if self.preserve is None:
            correction = sum(float(a[i]) * eta[i] for i in range(k)) + d0(eta[-1])
            v = -ca.solve(hessian, correction)
        else:
            v = self._preserved(
                system,
                z,
                t,
                y,
                hessian,
                d0,
                lambda parts: sum(float(a[i]) * parts[i] for i in range(k)),
                self.barrier_term(y, t, system),
            )
        return ca.Function(
            "output_law", [z, t], [v, ca.vertcat(*eta), surrogate], ["z", "t"], ["v", "eta", "F"]
        )

    def law_size(self, system: Any) -> int:
        """Entries of the ``law``'s state (0 without one).

        Parameters
        ----------
        system : FlatSystem
            The plant.
        """
        if self.law is None:
            return 0
        return int(self.law.size(len(self.constraint_labels()), system))

    def state_size(self, system: Any) -> int:
        """Entries of the layer's state: the ``law``'s, then the ``anti_windup``'s ``S``.

        Parameters
        ----------
        system : FlatSystem
            The plant.
        """
        extra = 0 if self.anti_windup is None else self.anti_windup.size(system)
        return self.law_size(system) + extra

    def flat_input_floor(self, system: Any) -> float:
        """``V0`` of the anti-windup: ``1e-3 L lambda^k`` (units of the flat input).

        Parameters
        ----------
        system : FlatSystem
            The plant.
        """
        k = system.order
        return 1e-3 * float(np.sqrt(self.cost_scale(system))) * self.target_rate(k) ** k

    def state_law(self, system: Any) -> ca.Function:
        """The law with a layer state (M11, M14): ``(z, xi, t) -> (v, eta, F, xidot, curv., M)``.

        ``F = f0 / L^2 + Phi(y, xi, t)`` with ``xidot = g(z, xi, t)`` from the ``law`` (without
        one, ``Phi`` is the time-only barrier and ``g`` empty); the predictor is
        ``D0 e = de/dt + sum_{i<k-1} (de/dz_i) z_{i+1} + (de/dxi) g`` and
        ``v = -M^-1 [sum_i a_i eta_i + D0 eta_{k-1}]`` with ``M = d eta_{k-1} / d z_{k-1}``
        (for ``k = 1``, the Hessian); with an ``anti_windup`` the sum is
        ``sum_i a_i S^{k-i} eta_i``, ``S`` the last ``m m`` entries of ``xi``. ``xidot`` is the
        ``law``'s rate only (``S``'s reads the applied input: :meth:`state_rate`).
        ``curvature`` is the Hessian of ``Phi`` in ``y``.

        Parameters
        ----------
        system : FlatSystem
            The plant.

        Raises
        ------
        ConfigurationError
            ``Phi`` or ``g`` make ``eta_0 .. eta_{k-2}`` depend on ``z_{k-1}`` (then no input
            would set ``d eta_{k-1} / dt`` alone), or the rate has the wrong size.
        """
        k, m = system.order, system.n_inputs
        a = self.target_coefficients(k)
        q = self.law_size(system)
        z, t = ca.SX.sym("z", k * m), ca.SX.sym("t")
        xi_all = ca.SX.sym("xi", self.state_size(system))
        xi = xi_all[:q] if q else ca.SX(0, 1)
        y = z[:m]
        if self.law is None:
            phi, rate = self.barrier_term(y, t, system), ca.SX(0, 1)
        else:
            phi, rate = self.law.terms(self, system, z, xi, t)
        rate = ca.vec(ca.SX(rate))
        if rate.numel() != q:
            raise ConfigurationError(
                f"{self.name}: {self.law!r} gives a rate of {rate.numel()} entries for a state "
                f"of {q}"
            )
        if ca.depends_on(phi, z[m:]) if k > 1 else False:
            raise ConfigurationError(
                f"{self.name}: the barrier of {self.law!r} reads the flat state beyond y; "
                "it must depend on y, its state and t only (put the rest into its state)"
            )
        surrogate = self.cost.f0(y, t) / self.cost_scale(system) + phi
        # S enters the corrector only: the predictor holds it (no term for its rate)
        args = ca.vertcat(z, xi, t)
        chain = z[m:] if k > 1 else ca.SX(0, 1)
        direction = ca.vertcat(chain, ca.DM.zeros(m), rate, 1)

        def d0(e: Any) -> Any:
            return ca.jtimes(e, args, direction)

        eta = [ca.gradient(surrogate, y)]
        for _ in range(1, k):
            eta.append(d0(eta[-1]))
        last = z[(k - 1) * m :]
        for i in range(k - 1):
            if ca.depends_on(eta[i], last):
                raise ConfigurationError(
                    f"{self.name}: with {self.law!r}, eta_{i} depends on z_{k - 1} (the state's "
                    f"rate reads too high a derivative of y for flat order {k}: it may read y "
                    "and ydot only)"
                )
        jac = ca.jacobian(eta[-1], last) if k > 1 else ca.hessian(surrogate, y)[0]
        if self.anti_windup is None:
            target = sum(float(a[i]) * eta[i] for i in range(k))
        else:
            scale = self.anti_windup.matrix(xi_all[q:], system)
            target = self.anti_windup.correction(a, eta, scale)
        if self.preserve is None:
            v = -ca.solve(jac, target + d0(eta[-1]))
        elif self.anti_windup is None:
            v = self._preserved(
                system,
                z,
                t,
                y,
                jac,
                d0,
                lambda parts: sum(float(a[i]) * parts[i] for i in range(k)),
                phi,
            )
        else:
            v = self._preserved(
                system,
                z,
                t,
                y,
                jac,
                d0,
                lambda parts: self.anti_windup.correction(a, parts, scale),
                phi,
            )
        curvature = ca.hessian(phi, y)[0]
        return ca.Function(
            "output_state_law",
            [z, xi_all, t],
            [v, ca.vertcat(*eta), surrogate, rate, curvature, jac],
            ["z", "xi", "t"],
            ["v", "eta", "F", "xidot", "curvature", "M"],
        )

    def preserve_limits(self, system: Any) -> np.ndarray:
        """The input box's ``|u_j|`` that :class:`DirectionPreserving` scales into, shape (m,).

        Parameters
        ----------
        system : FlatSystem
            The plant.

        Raises
        ------
        ConfigurationError
            No ``preserve``, or no limits given and no input box downstream.
        """
        if self.preserve is None:
            raise ConfigurationError(f"{self.name}: no preserve (DirectionPreserving) is set")
        downstream = self.__dict__.get("_downstream")
        found = None
        if downstream is not None:
            found = defaults.input_limits(downstream, system.n_inputs, self.cost.reference)
        return self.preserve.limits_for(self, system, found)

    def _preserved(
        self, system: Any, z: Any, t: Any, y: Any, matrix: Any, d0: Any, target: Any, phi: Any
    ) -> Any:
        """``v = v_B + alpha v_T`` (M15): the law's two parts, the cost's (``T``) and the
        barrier's (``B``), from their own gradient stacks (the law is linear in them)."""
        k = system.order

        def part(term: Any) -> Any:
            eta = [ca.gradient(term, y)]
            for _ in range(1, k):
                eta.append(d0(eta[-1]))
            return -ca.solve(matrix, target(eta) + d0(eta[-1]))

        v_track = part(self.cost.f0(y, t) / self.cost_scale(system))
        v_barrier = part(phi)
        limits = self.preserve_limits(system)
        alpha = self.preserve.alpha(system, z, v_barrier, v_track, limits)
        return v_barrier + alpha * v_track

    def singular_start(self, system: Any, x: np.ndarray, state: np.ndarray, t: float) -> str | None:
        """The matrix the law inverts, if it is singular at the start (or ``v`` not finite).

        ``M = d eta_{k-1} / d z_{k-1}`` with a ``law`` or an ``anti_windup`` (M11), the
        surrogate's Hessian in ``y`` without (M7): singular when it is not finite or its smallest
        singular value is at most ``1e-12`` of its largest, and then ``v = -M^-1 [...]`` is not
        defined. A subclass with its own :meth:`flat_law` (and no state) is not diagnosed here.

        Parameters
        ----------
        system : FlatSystem
            The plant (its flat order ``k`` and output size ``m``: ``M`` is ``m x m``).
        x : numpy.ndarray, shape (n,)
            Plant state at the start, mapped to the flat state ``z``.
        state : numpy.ndarray, shape (q,)
            The law's state, then the anti-windup's ``S`` (empty without either).
        t : float
            Start time (s).

        Returns
        -------
        str or None
            The cause (the layer, ``M``, its singular values and ``v``), or None when ``M`` is
            regular and ``v`` finite there.
        """
        k, m = system.order, system.n_inputs
        z = np.asarray(system.flat_state(np.asarray(x, float)), float).reshape(-1)
        if self.stateful:
            out = self.state_law(system)(z, np.asarray(state, float), t)
            v, matrix = out[0], out[5]
            what = f"M = d eta_{k - 1} / d z_{k - 1}" if k > 1 else "M, the surrogate's Hessian"
        elif type(self).flat_law is not OutputTVO.flat_law:
            return None  # a subclass's own law (its own matrix): not known here
        else:
            y = ca.SX.sym("y", m)
            hessian = ca.Function("hessian", [y], [ca.hessian(self._surrogate(y, t, system), y)[0]])
            v, matrix = self.flat_law(system)(z, t)[0], hessian(z[:m])
            what = "M, the surrogate's Hessian in y"
        v = np.asarray(v, float).reshape(-1)
        matrix = np.asarray(matrix, float).reshape(m, m)
        finite = bool(np.all(np.isfinite(matrix)))
        values = np.linalg.svd(matrix, compute_uv=False) if finite else np.full(m, np.nan)
        if finite and values[-1] > 1e-12 * values[0]:
            if np.all(np.isfinite(v)):
                return None
            return (
                f"{self.name}: the flat input v is not finite ({v.tolist()}) although {what} "
                f"is regular (singular values {np.round(values, 6).tolist()}): the gradients "
                "eta or their predictor are not finite there"
            )
        law = "" if self.law is None else f" with the law {self.law!r}"
        return (
            f"{self.name}: {what} is singular{law} (M = {np.round(matrix, 6).tolist()}, "
            f"singular values {np.round(values, 6).tolist()}), so v = -M^-1 [...] is not "
            f"defined (v = {v.tolist()}); a law, cost or start where M is invertible is needed"
        )

    def declare(self, ctx: BuildContext) -> None:
        """With a ``law``: its state (one block per output inequality); with an ``anti_windup``,
        ``S`` after it.

        Parameters
        ----------
        ctx : BuildContext
            The build in progress.
        """
        if not self.stateful:
            return
        system = ctx.system
        q = self.law_size(system)
        labels: tuple[str, ...] = ()
        if self.law is not None:
            named = self.law.labels(len(self.constraint_labels()))
            labels = (
                tuple(f"{self.name}.{x}" for x in named)
                if named
                else tuple(f"{self.name}[{i}]" for i in range(q))
            )
        if self.anti_windup is not None:
            labels = labels + self.anti_windup.labels(self.name, system)
        ctx.new_state(self.name, self.state_size(system), labels)

    def state_rate(self, ctx: BuildContext, inputs: dict[str, Any]) -> None:
        """With a ``law``: ``xidot = g(z, xi, t)`` (M11); with an ``anti_windup``, ``Sdot`` from
        the nominal flat input and the applied one, ``d z_{k-1} / dt`` along the closed loop
        (M14; the plant's rate is known before the layers').

        Parameters
        ----------
        ctx : BuildContext
            The build in progress.
        inputs : dict
            ``{"x": plant state}``.
        """
        if not self.stateful:
            return
        system = ctx.system
        xi = ctx.state_of(self.name)
        z = system.flat_state(inputs["x"])
        out = self.state_law(system)(z, xi, ctx.t)
        rate = out[3]
        if self.anti_windup is not None:
            k, m = system.order, system.n_inputs
            applied = ctx.ddt(z[(k - 1) * m :], "the applied flat input")
            scale = self.anti_windup.rate(
                xi[self.law_size(system) :], out[0], applied, self.flat_input_floor(system), system
            )
            rate = ca.vertcat(rate, scale)
        ctx.set_rate(xi, rate)

    def initializer(self, ctx: BuildContext, inputs: dict[str, Any]) -> Any:
        """With a ``law``: its initial state from the plant state at ``t0`` (compiled once).

        Parameters
        ----------
        ctx : BuildContext
            The build in progress.
        inputs : dict
            The layer's input signals.
        """
        if not self.stateful:
            return super().initializer(ctx, inputs)
        system = ctx.system
        x, t = ca.SX.sym("x", system.n_states), ca.SX.sym("t")
        z = system.flat_state(x)
        start = ca.Function("law_initial", [x, t], [self.initial_expression(system, z, t)])
        return FunctionInitializer(start, ["x"])  # compiled with the loop's library

    def initial_expression(self, system: Any, z: Any, t: Any) -> Any:
        """The layer's initial state from the flat state and time, shape (q, 1).

        Parameters
        ----------
        system : FlatSystem
            The plant.
        z : casadi.SX, shape (k m, 1)
            Flat state at the start.
        t : casadi.SX
            Start time (s).
        """
        parts = []
        if self.law is not None:
            parts.append(ca.vec(ca.SX(self.law.initial(self, system, z, t))))
        if self.anti_windup is not None:
            parts.append(ca.SX(self.anti_windup.initial(system)))
        return ca.vertcat(*parts)

    def outputs(self, ctx: BuildContext, inputs: dict[str, Any]) -> dict[str, Any]:
        """``u``, ``v``, ``y`` and ``barrier_curvature`` from the plant state (M7, M8).

        Parameters
        ----------
        ctx : BuildContext
            The build in progress.
        inputs : dict
            ``{"x": plant state}``.
        """
        system, t = ctx.system, ctx.t
        x = inputs["x"]
        z = system.flat_state(x)
        if not self.stateful:
            v, eta, _ = self.flat_law(system)(z, t)
        else:
            xi = ctx.state_of(self.name)
            v, eta, _, _, curvature, _ = self.state_law(system)(z, xi, t)
            q = self.law_size(system)
            if self.law is not None:
                ctx.monitor(self.name, "xi", xi[:q])
            if self.anti_windup is not None:
                ctx.monitor(self.name, "target_scale", xi[q:])
        u = system.input_from_flat(z, v)
        m = system.n_inputs
        y = z[:m]
        # Output constraints are checked for size and convexity at setup.
        barrier = self.barrier_for(system)
        values = ctx.constrain(
            self.name,
            self.constraints,
            y,
            kind="output",
            barrier=barrier,
            check_convexity=False,
            where=f"the flat output of {type(system).__name__}",
        )
        if not self.stateful:
            y_sym = ca.SX.sym("y", m)
            curvature = ca.hessian(self.barrier_term(y_sym, t, system), y_sym)[0]
            curvature = ca.substitute(curvature, y_sym, y)
        ctx.monitor(self.name, "eta", eta, diagnostic=True)
        ctx.monitor(self.name, "c", barrier.penalty(t))
        ctx.monitor(self.name, "constraints", values)
        if self.cost.reference is not None:
            ctx.monitor(self.name, "reference", self.cost.reference(t))
        rate = ca.SX(self.target_rate(system.order))
        return {"u": u, "v": v, "y": y, "barrier_curvature": curvature, "target_rate": rate}

    def __repr__(self) -> str:
        return (
            f"OutputTVO(name={self.name!r}, cost={self.cost!r}, "
            f"constraints={len(self.constraints)}, "
            f"barrier={'default' if self.barrier is None else repr(self.barrier)}"
            + ("" if self.law is None else f", law={self.law!r}")
            + ("" if self.anti_windup is None else f", anti_windup={self.anti_windup!r}")
            + ("" if self.preserve is None else f", preserve={self.preserve!r}")
            + ")"
        )
