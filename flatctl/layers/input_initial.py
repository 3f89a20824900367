"""The input layer's initial state: ``ur(0)`` moved strictly inside the limits (a clip for
boxes, a small projection problem otherwise), then damped Newton on ``sigma = 0``."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from ..errors import InfeasibleStartError
from ..model.jit import NumericFunction
from .base import BuildContext

__all__ = ["InitialState"]


class InitialState:
    """Part of :class:`~flatctl.layers.input_tvo.InputTVO`: ``ub(0)`` (its ``initial`` and
    ``margin`` parameters), with the functions built once per build."""

    def initializer(self, ctx: BuildContext, inputs: dict[str, Any]) -> Any:
        """``ub(0)`` from ``ur(0)``: the projection and Newton functions built once per build
        (a subclass that overrides :meth:`initial_state` gets that instead)."""
        if type(self).initial_state is not InitialState.initial_state:
            return super().initializer(ctx, inputs)
        system = ctx.system
        built: dict[str, Any] = {}

        wired = "barrier_curvature" in inputs

        def initial(values: dict[str, np.ndarray], t0: float) -> np.ndarray:
            if not built:  # on the first run: a build that is never run compiles nothing
                built.update(self.initial_functions(system, wired))
            return self._initial(system, built, values, t0)

        return initial

    def initial_functions(self, system: Any, wired: bool) -> dict[str, Any]:
        """The compiled functions of the initial state, built once per build: ``newton``
        (``(ub, ur, t, x, curvature) -> (L, sigma, Lam, l_max)``), ``values`` (the limits at
        ``ub``) and the projections onto a general input set (SQP, IPOPT). The exported C
        controller generates its initialiser from ``newton``.

        Parameters
        ----------
        system : FlatSystem
            The plant.
        wired : bool
            Whether the ``barrier_curvature`` port is wired (the output weight then enters).

        Returns
        -------
        dict of str to casadi.Function or NumericFunction
        """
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
        boxes = [c.bounds() for c in self.constraints if c.bounds() is not None]
        for lower, upper in boxes:
            lo, hi = lower.numeric(t0), upper.numeric(t0)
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
        functions = self.initial_functions(system, "barrier_curvature" in inputs)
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
