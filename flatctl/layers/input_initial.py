"""The input layer's initial state: ``ur(0)`` moved strictly inside the limits (a clip for
boxes, a small projection problem otherwise), then damped Newton on ``sigma = 0``.

A run's start is one call of ``input_start`` (:meth:`InitialState.initial_functions`): the box
clip, the limits there and the damped Newton iteration with its feasibility-keeping line search,
as one CasADi Function (the iterations and the line search's trials are folds whose finished
steps are skipped by short-circuit conditionals), compiled into a cached C library where a
compiler exists (:mod:`flatctl.engine.compiled`). Only when the clip is not strictly inside a
general input set does Python step in, for the projection problem and its error.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from ..errors import InfeasibleStartError
from ..model.jit import Buffered, NumericFunction
from .base import BuildContext

__all__ = [
    "LINE_SEARCH_TRIALS",
    "NEWTON_ITERATIONS",
    "START_STEP_TOL",
    "InitialState",
    "StartSolver",
    "newton_solver",
]

NEWTON_ITERATIONS = 100  # the most damped Newton steps of the start
LINE_SEARCH_TRIALS = 40  # step lengths 1, 1/2, ..., 2**-39 (> 1e-12) tried per Newton step
_NEWTON_TOL = 1e-12  # |sigma| below which the start is optimal
#: The Newton step left at the end, ``|Lam^-1 sigma|``, relative to ``1 + |ub|``, above which the
#: optimal start has not converged (and is refused by name, not returned). Where ``|sigma|``
#: cannot reach 1e-12 in double precision (|ur| ~ 1e5, c_u ~ 1e6) the iteration stops with a
#: step at rounding of ``ub`` (measured at most 1.2e-12 over 300 random boxes, penalties 1e-2 to
#: 1e7 and requests up to 1e5, pseudo-Huber or not).
START_STEP_TOL = 1e-8


def newton_solver(newton: ca.Function, m: int) -> ca.Function:
    """Damped Newton on ``sigma = 0`` from a strictly feasible ``ub0`` as one Function.

    Each step solves ``Lam d = -sigma`` and tries the lengths ``s = 1, 1/2, ..., 2**-39``:
    the first that keeps every limit strictly negative and decreases ``L`` by Armijo's rule
    (``L(ub + s d) <= L + 1e-4 s sigma.d``), or once ``L`` is flat to rounding decreases
    ``|sigma|`` by ``1 - 1e-4 s``, is taken. The iteration stops at ``|sigma| < 1e-12``, after
    :data:`NEWTON_ITERATIONS` steps, or when no length is accepted (``ub`` kept).

    Parameters
    ----------
    newton : casadi.Function
        ``(ub, ur, t, x, curvature) -> (L, sigma, Lam, l_max)`` (``input_newton``).
    m : int
        Input size.

    Returns
    -------
    casadi.Function
        ``(ub0, ur, t, x, curvature) -> ub``, shape (m, 1).
    """
    args = [ca.MX.sym(newton.name_in(i), newton.sparsity_in(i)) for i in range(5)]
    ub0, ur, t, x, curvature = args
    params = ca.vertcat(ur, t, x, curvature)
    n_ur, n_x = ur.numel(), x.numel()

    def unpack(par: ca.MX) -> list[ca.MX]:
        at = np.cumsum([0, n_ur, 1, n_x])
        return [par[at[0] : at[1]], par[at[1]], par[at[2] : at[3]], par[at[3] :]]

    def evaluate(ub: ca.MX, par: ca.MX) -> list[ca.MX]:
        return newton.call([ub, *unpack(par)])

    # One trial of the line search on (found, s, ub, L, sigma, vec(Lam)).
    width = 2 + m + 1 + m + m * m
    trial_state, trial_par = ca.MX.sym("trial", width), ca.MX.sym("par", 2 * m + 3 + params.numel())
    ub, step = trial_par[:m], trial_par[m : 2 * m]
    L, norm, decrease = trial_par[2 * m], trial_par[2 * m + 1], trial_par[2 * m + 2]
    s = trial_state[1]
    trial = ub + s * step
    L1, sigma1, lam1, l_max = evaluate(trial, trial_par[2 * m + 3 :])
    better = ca.logic_or(L + s * decrease >= L1, ca.norm_2(sigma1) < (1.0 - 1e-4 * s) * norm)
    accepted = ca.logic_and(l_max < 0, better)
    taken = ca.vertcat(1, s, trial, L1, sigma1, ca.vec(lam1))
    halved = ca.vertcat(0, 0.5 * s, trial_state[2:])
    tried = ca.Function(
        "input_start_trial", [trial_state, trial_par], [ca.if_else(accepted, taken, halved)]
    )
    skip = ca.Function("input_start_trial_done", [trial_state, trial_par], [trial_state])
    one = ca.Function(
        "input_start_line_search_step",
        [trial_state, trial_par],
        [
            ca.Function.if_else("input_start_trial_if", skip, tried)(
                trial_state[0], trial_state, trial_par
            )
        ],
    )
    search = one.mapaccum("input_start_line_search", LINE_SEARCH_TRIALS, [0], [0])

    # One Newton step on (done, ub, L, sigma, vec(Lam)); a finished iteration is carried over.
    size = 1 + m + 1 + m + m * m
    state, par = ca.MX.sym("state", size), ca.MX.sym("par", params.numel())
    ub, L = state[1 : 1 + m], state[1 + m]
    sigma = state[2 + m : 2 + 2 * m]
    lam = ca.reshape(state[2 + 2 * m :], m, m)
    direction = -ca.solve(lam, sigma)
    norm = ca.norm_2(sigma)
    start = ca.vertcat(0, 1.0, ub, L, sigma, ca.vec(lam))
    searched = search(
        start, ca.vertcat(ub, direction, L, norm, 1e-4 * ca.dot(sigma, direction), par)
    )
    last = searched[:, -1]
    found = last[0]
    moved = ca.vertcat(0, last[2:])
    work = ca.Function(
        "input_start_newton_work",
        [state, par],
        [ca.if_else(found, moved, ca.vertcat(1, state[1:]))],
    )
    stop = ca.Function("input_start_newton_stop", [state, par], [ca.vertcat(1, state[1:])])
    finished = ca.logic_or(state[0], norm < _NEWTON_TOL)
    iterate = ca.Function(
        "input_start_newton_step",
        [state, par],
        [ca.Function.if_else("input_start_newton_if", stop, work)(finished, state, par)],
    )
    steps = iterate.mapaccum("input_start_newton", NEWTON_ITERATIONS, [0], [0])
    L0, sigma0, lam0, _ = newton.call(args)
    first = ca.vertcat(0, ub0, L0, sigma0, ca.vec(lam0))
    final = steps(first, params)[:, -1]
    return ca.Function(
        "input_start_solve", args, [final[1 : 1 + m]], newton.name_in(), ["ub_start"]
    )


class InitialState:
    """Part of :class:`~flatctl.layers.input_tvo.InputTVO`: ``ub(0)`` (its ``initial`` and
    ``margin`` parameters), with the functions built once per build."""

    def initializer(self, ctx: BuildContext, inputs: dict[str, Any]) -> Any:
        """``ub(0)`` from ``ur(0)``: a :class:`StartSolver`, whose functions are built on its
        first use (a build that is never run compiles nothing) and compiled with the closed
        loop's library (a subclass that overrides :meth:`initial_state` gets that instead)."""
        if type(self).initial_state is not InitialState.initial_state:
            return super().initializer(ctx, inputs)
        return StartSolver(self, ctx.system, "barrier_curvature" in inputs)

    def initial_functions(self, system: Any, wired: bool) -> dict[str, Any]:
        """The functions of the initial state: ``newton`` (``(ub, ur, t, x, curvature) -> (L,
        sigma, Lam, l_max)``), ``values`` (the limits at ``ub``), ``start`` (``(ur, t, x,
        curvature) -> (ub, inside, clip)``: the box clip, and from it the damped Newton iteration
        with ``initial="optimal"``; ``inside`` is 1 when the clip is strictly inside every
        limit), ``solve`` (:func:`newton_solver`) and the projections onto a general input set
        (SQP, IPOPT). The exported C controller generates its initialiser from ``newton``.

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
        return {**self._start_functions(system, wired), **self._projections(system)}

    def _symbols(self, system: Any, wired: bool) -> tuple[list[ca.SX], ca.SX, ca.SX, ca.SX]:
        """The arguments ``(ub, ur, t, x, curvature)``, the surrogate ``L``, its gradient
        ``sigma`` and the limits ``l`` at ``ub``."""
        m, n = system.n_inputs, system.n_states
        ub, ur, t, x = ca.SX.sym("ub", m), ca.SX.sym("ur", m), ca.SX.sym("t"), ca.SX.sym("x", n)
        curvature = ca.SX.sym("curvature", m, m) if self.beta(wired) else None
        surrogate = self.surrogate(system, ub, ur, t, x, curvature)
        values = self.constraint_values(ub, t, x, system)
        extra = ca.vec(curvature) if curvature is not None else ca.SX(0, 1)
        return [ub, ur, t, x, extra], surrogate, ca.gradient(surrogate, ub), values

    def _start_functions(self, system: Any, wired: bool) -> dict[str, Any]:
        """``newton``, ``values``, ``start`` and ``solve`` (see :meth:`initial_functions`;
        ``start`` also returns the clip, from which a general set is projected)."""
        args, surrogate, sigma, values = self._symbols(system, wired)
        ub, ur, t, x, extra = args
        names = ["ub", "ur", "t", "x", "curvature"]
        lam = ca.hessian(surrogate, ub)[0]
        newton_f = ca.Function(
            "input_newton",
            args,
            [surrogate, sigma, lam, ca.mmax(values) if values.numel() else -1],
            names,
            ["L", "sigma", "Lam", "l_max"],
        )
        values_f = ca.Function("input_values", [ub, ur, t, x], [values], names[:4], ["l"])
        solve = newton_solver(newton_f, system.n_inputs)
        # The box clip into the band a margin inside the bounds (also when ur is strictly inside
        # but hugging a bound: the barrier gradient there would be ~1/(c_u slack)).
        clip = ur
        for lower, upper in (c.bounds() for c in self.constraints if c.bounds() is not None):
            lo, hi = lower(t), upper(t)
            pad = self.margin * (hi - lo)
            clip = ca.fmin(ca.fmax(clip, lo + pad), hi - pad)
        clip_f = ca.Function("input_clip", [ur, t, x], [clip])
        ur_m, t_m, x_m, extra_m = (
            ca.MX.sym(name, a.sparsity())
            for name, a in zip(("ur", "t", "x", "curvature"), (ur, t, x, extra), strict=True)
        )
        ub0 = clip_f(ur_m, t_m, x_m)
        l0 = values_f(ub0, ur_m, t_m, x_m)
        inside = ca.mmax(l0) < 0 if l0.numel() else ca.MX(1)
        first = solve(ub0, ur_m, t_m, x_m, extra_m) if self.initial == "optimal" else ub0
        start = ca.Function(
            "input_start",
            [ur_m, t_m, x_m, extra_m],
            [first, inside, ub0],
            ["ur", "t", "x", "curvature"],
            ["ub", "inside", "clip"],
        )
        return {
            "newton": NumericFunction(newton_f),
            "values": NumericFunction(values_f),
            "start": start,
            "solve": solve,
        }

    def _projections(self, system: Any) -> dict[str, Any]:
        """The nearest point of a general input set, parametrised by ``(ur, t, x)``: SQP with
        ``qrqp`` (fast for the usual linear limits) and IPOPT, its fallback."""
        args, _, _, values = self._symbols(system, False)
        ub, ur, t, x, _ = args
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
        return {
            "projection": ca.nlpsol("input_projection", "sqpmethod", nlp, sqp),
            "projection_ipopt": ca.nlpsol("input_projection_ipopt", "ipopt", nlp, ipopt),
        }

    def _strictly_inside(
        self,
        system: Any,
        functions: dict[str, Any],
        ub: np.ndarray,
        ur0: np.ndarray,
        t0: float,
        x0: np.ndarray,
    ) -> np.ndarray:
        """The nearest point to ``ur0`` with every limit ``<= -margin`` (one small NLP at ``t0``
        only), from the box clip ``ub`` that is not strictly inside a general set.

        Raises
        ------
        InfeasibleStartError
            No point strictly inside: names the limit, its value at the nearest point and
            ``t0``.
        """
        values = functions["values"]
        if "projection" not in functions:
            functions.update(self._projections(system))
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
        if "start_call" not in functions:
            functions["start_call"] = Buffered(functions["start"], (0, 1, 2, 3), (0, 1, 2))
            functions["solve_call"] = Buffered(functions["solve"], (0, 1, 2, 3, 4), (0,))
        ub, inside, clip = functions["start_call"](ur0, np.array([t0]), x0, curvature)
        if inside.item() > 0:  # the clip is strictly inside: one call did everything
            solved = ub.reshape(-1)
        else:
            ub = self._strictly_inside(system, functions, clip.reshape(-1), ur0, t0, x0)
            if self.initial == "projected":
                return ub
            (solved,) = functions["solve_call"](ub, ur0, np.array([t0]), x0, curvature)
            solved = solved.reshape(-1)
        # A relaxed barrier's surrogate is finite past the limits, so its minimiser may lie
        # outside the strict set the start keeps: the start is then the best point inside (on
        # the way to the limit), not a failure to converge.
        relaxed = getattr(getattr(self, "barrier_in_effect", None), "relaxed", False)
        if self.initial == "optimal" and not relaxed:
            self._check_converged(functions, solved, ur0, t0, x0, curvature)
        return solved

    def _check_converged(
        self,
        functions: dict[str, Any],
        ub: np.ndarray,
        ur0: np.ndarray,
        t0: float,
        x0: np.ndarray,
        curvature: np.ndarray,
    ) -> None:
        """Refuse an optimal start the damped Newton iteration did not converge to: the step
        ``|Lam^-1 sigma|`` left at ``ub`` above :data:`START_STEP_TOL` ``(1 + |ub|)`` (with a
        strict barrier, whose minimiser is strictly inside the limits).

        Raises
        ------
        InfeasibleStartError
            Naming the layer, ``t0``, the residual ``|sigma|``, the step and the iteration cap.
        """
        _, sigma, lam, _ = functions["newton"](ub, ur0, t0, x0, curvature)
        sigma = np.asarray(sigma, float).reshape(-1)
        lam = np.asarray(lam, float).reshape(sigma.size, sigma.size)
        try:
            step = float(np.linalg.norm(np.linalg.solve(lam, sigma)))
        except np.linalg.LinAlgError:
            step = np.inf
        if step <= START_STEP_TOL * (1.0 + float(np.linalg.norm(ub))):  # also False for NaN
            return
        raise InfeasibleStartError(
            f"{self.name}: the optimal start ub(0) did not converge at t = {t0:g} s: after at "
            f"most {NEWTON_ITERATIONS} damped Newton steps on sigma = 0 the residual is "
            f"|sigma| = {np.linalg.norm(sigma):.3g} and the Newton step |Lam^-1 sigma| = "
            f"{step:.3g} (must be <= {START_STEP_TOL:g} (1 + |ub|)) at ub = "
            f"{np.round(ub, 6).tolist()} (requested {np.round(ur0, 6).tolist()}); "
            'initial="projected" starts from the projection instead'
        )


class StartSolver:
    """The initializer of an :class:`~flatctl.layers.input_tvo.InputTVO` in a closed loop:
    ``(inputs, t0) -> ub(0)`` with its functions built on the first call or the first
    :meth:`functions` (a :class:`~flatctl.layers.base.CompilableInitializer`).

    Parameters
    ----------
    layer : InputTVO
    system : FlatSystem
    wired : bool
        Whether the ``barrier_curvature`` port is wired.
    """

    def __init__(self, layer: Any, system: Any, wired: bool) -> None:
        self.layer, self.system, self.wired = layer, system, wired
        self._built: dict[str, Any] = {}

    def _build(self) -> dict[str, Any]:
        if not self._built:
            self._built.update(self.layer._start_functions(self.system, self.wired))
        return self._built

    def functions(self) -> list[ca.Function]:
        """``input_start`` and ``input_start_solve``, to compile with the loop's library."""
        built = self._build()
        return [built["start"], built["solve"]]

    def load(self, loaded: dict[str, ca.Function]) -> None:
        """Use the compiled ``input_start`` and ``input_start_solve`` from now on."""
        built = self._build()
        built["start"], built["solve"] = loaded["input_start"], loaded["input_start_solve"]
        built.pop("start_call", None)
        built.pop("solve_call", None)

    def __call__(self, values: dict[str, np.ndarray], t0: float) -> np.ndarray:
        """``ub(0)`` from the layer's numeric inputs (``x``, ``u``, ``barrier_curvature``)."""
        return self.layer._initial(self.system, self._build(), values, t0)
