"""Input layer: a barrier gradient flow that keeps the applied input inside its limits (M9, M10)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from ..barrier import LogBarrier
from ..constraint import Constraint
from ..errors import ConfigurationError, InfeasibleStartError
from ..jit import NumericFunction
from .base import BuildContext, Guard, Layer

__all__ = ["InputTVO"]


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
        layer's poles (small-gain, MATH.md §3).
    cost : array_like, shape (m, m), optional
        Weight ``W`` of ``l0 = (ub - ur)^T W (ub - ur)``; default the identity.
    output_weight : float
        ``beta >= 0`` (default 0): also measure the deviation by its effect on the upstream output
        layer's barrier, ``l0 = e^T (W + beta J^T Bhat J) e`` with ``e = ub - ur``,
        ``J = dv/du`` (the flat input's Jacobian in the input, from the flatness map, at ``ur``)
        and ``Bhat`` the Hessian in ``y`` of that layer's barrier term
        ``(1/c(t)) sum_i B(-f_i(y, t))`` (positive semi-definite for convex constraints, so ``l0``
        stays strongly convex). Far from every output constraint ``Bhat ~ 0`` and the layer is
        the plain one; near one, an input limit that binds is made up where it keeps the plant off
        that constraint (a saturated turn rate heading into a wall: less acceleration into it).
    initial : {"optimal", "projected"}
        ``ub(0)``: ``"projected"`` puts ``ur(0)`` strictly inside the set (clip with a margin for
        boxes, a small projection problem otherwise); ``"optimal"`` (default) then runs damped
        Newton on ``sigma = 0`` from there, so ``sigma(0) = 0`` and ``ub`` is the barrier optimum
        along the whole run.
    margin : float
        Relative margin for the projection (fraction of the box width, default 1e-3).
    name : str, optional
        Layer name (default ``"input_tvo"``).

    Notes
    -----
    Ports: inputs ``x`` (plant state), ``u`` (requested input ``ur``); output ``u`` (applied
    ``ub``). Monitors: ``sigma``, ``c`` and the input constraint values.
    """

    input_ports = ("x", "u")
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
        output_weight: float = 0.0,
    ) -> None:
        super().__init__(name or "input_tvo")
        self.constraints = list(constraints)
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
        output_weight = float(output_weight)
        if not (output_weight >= 0 and np.isfinite(output_weight)):
            raise ConfigurationError(
                f"InputTVO: output_weight must be >= 0 and finite, got {output_weight}"
            )
        self.output_weight = output_weight
        self._output_layer: Any = None  # the upstream output layer (set when the loop is built)
        self._system: Any = None
        self._cost = cost
        self.weight: np.ndarray | None = None
        self.check_convexity = check_convexity
        self._init_functions: dict[str, Any] | None = None

    def setup(self, system: Any) -> None:
        m, n = system.n_inputs, system.n_states
        w = np.eye(m) if self._cost is None else np.asarray(self._cost, dtype=float)
        if w.ndim == 0:
            w = float(w) * np.eye(m)
        if w.shape != (m, m) or not np.allclose(w, w.T) or np.linalg.eigvalsh(w)[0] <= 0:
            raise ConfigurationError(
                f"{self.name}: cost weight must be symmetric positive definite ({m}x{m}), "
                f"got {w.tolist()}"
            )
        self.weight = w
        self._system = system
        for c in self.constraints:
            c.check_dimension(m, f"the input of {type(system).__name__}")
            if self.check_convexity:
                c.check_convex(m, n_states=n if c.uses_state else None)
        self._init_functions = None

    def constraint_values(self, ub: Any, t: Any, x: Any) -> Any:
        """All input constraint values stacked, shape (p, 1)."""
        if not self.constraints:
            return ca.SX(0, 1)
        return ca.vertcat(*[c(ub, t, x if c.uses_state else None) for c in self.constraints])

    def constraint_labels(self) -> tuple[str, ...]:
        """Labels of :meth:`constraint_values`."""
        return tuple(label for c in self.constraints for label in c.labels())

    def surrogate(self, ub: Any, ur: Any, t: Any, x: Any) -> Any:
        """``L(ub, ur, t, x)`` (M2)."""
        e = ub - ur
        return ca.bilin(self.deviation_weight(ur, t, x), e, e) + self.barrier(
            self.constraint_values(ub, t, x), t
        )

    def deviation_weight(self, ur: Any, t: Any, x: Any) -> Any:
        """The weight of ``l0``: ``W``, plus ``beta J^T Bhat J`` with an ``output_weight``."""
        weight = ca.DM(self.weight)
        if not self.output_weight:
            return weight
        if self._output_layer is None:
            raise ConfigurationError(
                f"{self.name}: output_weight needs the cascade built first (it finds the "
                "upstream output layer then)"
            )
        system, out = self._system, self._output_layer
        m = system.n_inputs
        y_sym, u_sym = ca.SX.sym("y", m), ca.SX.sym("u", m)
        curvature = ca.hessian(out.barrier_term(y_sym, t), y_sym)[0]
        curvature = ca.substitute(curvature, y_sym, system.flat_output(x))
        _, v = system.forward(x, u_sym)
        jac = ca.substitute(ca.jacobian(v, u_sym), u_sym, ur)
        return weight + self.output_weight * ca.mtimes([jac.T, curvature, jac])

    def declare(self, ctx: BuildContext) -> None:
        m = ctx.system.n_inputs
        labels = tuple(f"{self.name}.ub[{u}]" for u in ctx.system.inputs)
        ctx.new_state(self.name, m, labels)

    def outputs(self, ctx: BuildContext, inputs: dict[str, Any]) -> dict[str, Any]:
        ub, t, x = ctx.state_of(self.name), ctx.t, inputs["x"]
        if self.output_weight:
            upstream = ctx.info.get("output_layers", [])
            if not upstream:
                raise ConfigurationError(
                    f"{self.name}: output_weight = {self.output_weight:g} needs an output layer "
                    "upstream (its barrier weighs the input deviation); none is in the cascade"
                )
            if upstream[-1] is not self._output_layer:
                self._output_layer, self._init_functions = upstream[-1], None
        values = self.constraint_values(ub, t, x)
        ctx.monitors[f"{self.name}.constraints"] = values
        ctx.monitors[f"{self.name}.c"] = self.barrier.penalty(t)
        ctx.monitors[f"{self.name}.requested"] = inputs["u"]
        if values.numel():
            ctx.guards.append(
                Guard(
                    self.name,
                    self.constraint_labels(),
                    values,
                    "input",
                    self.barrier.relaxed,
                    getattr(self.barrier, "tolerance", 0.0),
                )
            )
        limits = [(c.state_limits(x, t), c.state_limit_labels()) for c in self.constraints]
        limits = [(v, labels) for v, labels in limits if v is not None and v.numel()]
        if limits:
            labels = tuple(label for _, group in limits for label in group)
            ctx.guards.append(
                Guard(self.name, labels, ca.vertcat(*[v for v, _ in limits]), "state")
            )
        ctx.info.setdefault("input_layers", []).append(self)
        return {"u": ub}

    def state_rate(self, ctx: BuildContext, inputs: dict[str, Any]) -> None:
        ub, t, x, ur = ctx.state_of(self.name), ctx.t, inputs["x"], inputs["u"]
        m = ctx.system.n_inputs
        ur_sym = ca.SX.sym("ur", m)
        surrogate = self.surrogate(ub, ur_sym, t, x)
        sigma, lam_u = ca.gradient(surrogate, ub), ca.hessian(surrogate, ub)[0]
        lam_r = ca.jacobian(sigma, ur_sym)
        # dsigma/dt with ub and ur held: through t and the plant state only.
        dsigma_dt = ctx.ddt(sigma, f"sigma of {self.name}", hold=(ub,))
        ur_dot = ctx.ddt(ur, f"the requested input of {self.name}")
        rate = -ca.solve(lam_u, dsigma_dt + ca.mtimes(lam_r, ur_dot) + self.gain * sigma)
        rate = ca.substitute(rate, ur_sym, ur)
        ctx.monitors[f"{self.name}.sigma"] = ca.substitute(sigma, ur_sym, ur)
        ctx.set_rate(ub, rate)

    # ------------------------------------------------------------ initial state
    def _functions(self, system: Any) -> dict[str, Any]:
        if self._init_functions is None:
            m, n = system.n_inputs, system.n_states
            ub, ur, t, x = ca.SX.sym("ub", m), ca.SX.sym("ur", m), ca.SX.sym("t"), ca.SX.sym("x", n)
            surrogate = self.surrogate(ub, ur, t, x)
            sigma, lam = ca.gradient(surrogate, ub), ca.hessian(surrogate, ub)[0]
            values = self.constraint_values(ub, t, x)
            args, names = [ub, ur, t, x], ["ub", "ur", "t", "x"]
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
            self._init_functions = {
                "newton": NumericFunction(
                    ca.Function(
                        "input_newton",
                        args,
                        [surrogate, sigma, lam, ca.mmax(values) if values.numel() else -1],
                        names,
                        ["L", "sigma", "Lam", "l_max"],
                    )
                ),
                "values": NumericFunction(
                    ca.Function("input_values", args, [values], names, ["l"])
                ),
                "projection": ca.nlpsol("input_projection", "sqpmethod", nlp, sqp),
                "projection_ipopt": ca.nlpsol("input_projection_ipopt", "ipopt", nlp, ipopt),
            }
        return self._init_functions

    def _strictly_inside(
        self, system: Any, ur0: np.ndarray, t0: float, x0: np.ndarray
    ) -> np.ndarray:
        values = self._functions(system)["values"]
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
            sol = self._functions(system)[solver](x0=ub, p=np.r_[ur0, t0, x0], ubg=-self.margin)
            candidate = np.asarray(sol["x"]).reshape(-1)
            if np.all(np.asarray(values(candidate, ur0, t0, x0)) < 0):
                break
        ub = candidate
        if not np.all(np.asarray(values(ub, ur0, t0, x0)) < 0):
            lv = np.asarray(values(ub, ur0, t0, x0)).reshape(-1)
            i = int(np.argmax(lv))
            raise InfeasibleStartError(
                f"{self.name}: no input strictly inside the input constraints at t = {t0:g} s: "
                f"{self.constraint_labels()[i]} = {lv[i]:.3g} at the nearest point "
                f"{np.round(ub, 6).tolist()} (requested {np.round(ur0, 6).tolist()})"
            )
        return ub

    def initial_state(self, system: Any, inputs: dict[str, np.ndarray], t0: float) -> np.ndarray:
        """``ub(0)``: ``ur(0)`` moved strictly inside, then (``initial="optimal"``) damped Newton
        on ``sigma = 0`` with a feasibility-keeping line search."""
        x0, ur0 = np.asarray(inputs["x"], float), np.asarray(inputs["u"], float)
        ub = self._strictly_inside(system, ur0, t0, x0)
        if self.initial == "projected":
            return ub
        newton = self._functions(system)["newton"]
        L, sigma, lam, _ = (np.asarray(a, float) for a in newton(ub, ur0, t0, x0))
        for _ in range(100):
            sigma = sigma.reshape(-1)
            if np.linalg.norm(sigma) < 1e-12:
                break
            step = -np.linalg.solve(lam, sigma)
            decrease = 1e-4 * float(sigma @ step)
            s = 1.0
            while s > 1e-12:
                trial = ub + s * step
                L1, sigma1, lam1, l_max = (np.asarray(a, float) for a in newton(trial, ur0, t0, x0))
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
            + (f", output_weight={self.output_weight:g})" if self.output_weight else ")")
        )
