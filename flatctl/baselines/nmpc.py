"""Nonlinear MPC baseline by multiple shooting, on the same problem objects as the cascade.

The paper (section V) compares IC-TVO with NMPC on the same plant, cost and constraints. This module
builds that NMPC once — RK4 shooting map, NLP and solver — and runs it in closed loop with a
zero-order hold, the plant integrated by CVODES on the same 1 kHz output grid as
:func:`flatctl.simulate` uses for a cascade, so both results compare sample by sample.

The optimal control problem solved at each sample time ``t_s`` from the measured state ``x_s``::

    min   sum_{k=0}^{N-1} ||y_k - r(t_k)||^2_W + ||u_k||^2_R  +  ||y_N - r(t_N)||^2_{W_N}
    s.t.  x_0 = x_s,   x_{k+1} = F(x_k, u_k)                   (RK4 over one sample period)
          f_out(y_k, t_k) <= 0,  reg(x_k) >= eps               k = 1..N
          f_in(u_k, t_k[, x_k]) <= 0,  lower(t_k) <= u_k <= upper(t_k)         k = 0..N-1
          f_in(u_k, t_{k+1}[, F(x_k, u_k)]) <= 0,  lower(t_{k+1}) <= u_k <= upper(t_{k+1})

with ``t_k = t_s + k dt`` and ``y_k = h(x_k)`` the flat output. The last line (the held input at
the end of its interval) is the default ``hold_constraints="all"``; see :class:`NMPC`.
"""

from __future__ import annotations

import time as _time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import casadi as ca
import numpy as np

from ..constraint import Constraint
from ..engine.integrator import RUN_DEFAULTS
from ..engine.result import Result, grid_steps
from ..errors import ConfigurationError, HorizonWarning, IntegrationError
from ..model.cost import Cost
from ..model.fields import ConstraintField
from ..model.jit import JIT_OPTIONS as _JIT_OPTIONS
from ..model.jit import compiling
from ..model.weights import weight_matrix
from ..system import FlatSystem

__all__ = ["NMPC"]

_SOLVERS = ("ipopt", "fatrop", "sqpmethod")
_OUTPUT_DT = 1e-3
_MAX_PLANTS = 256
_QP_QUIET: dict[str, dict[str, Any]] = {
    "qrqp": {
        "print_iter": False,
        "print_header": False,
        "print_info": False,
        "error_on_fail": False,
    },
    "qpoases": {"printLevel": "none", "error_on_fail": False},
    "osqp": {"osqp": {"verbose": False}, "error_on_fail": False},
    "hpipm": {"error_on_fail": False},
}


def _is_box(c: Constraint, m: int) -> bool:
    """A time-only elementwise bound on the whole input: handled as variable bounds."""
    box = None if c.uses_state else c.bounds()
    return box is not None and box[0].size == m and box[1].size == m


def _merge(base: dict[str, Any], extra: dict[str, Any] | None) -> dict[str, Any]:
    """``base`` updated by a copy of ``extra``; nested dicts (``"ipopt"``, ...) merged one level."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    for key, value in (extra or {}).items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = {**out[key], **value}
        else:
            out[key] = dict(value) if isinstance(value, dict) else value
    return out


class NMPC:
    """Nonlinear model predictive control by multiple shooting (the paper's baseline).

    Built once at construction: the RK4 shooting map, the NLP with the node times as a function of
    a time parameter, the solver, and the signal functions for results. Each sample solves one NLP,
    warm-started by shifting the previous solution (primal and, for every solver, the multipliers
    ``lam_x``/``lam_g``); the first input is held over the sample period (zero-order hold).

    Parameters
    ----------
    system : FlatSystem
        The plant; its :meth:`~flatctl.system.FlatSystem.dynamics` is the prediction model.
    cost : Cost
        The tracking cost; with a reference (:class:`~flatctl.model.cost.Tracking`) the stage cost
        is
        ``||y - r(t)||^2_W``, otherwise ``cost.f0(y, t)`` scaled by ``weight``.
    output_constraints : sequence of Constraint
        Constraints ``f(y, t) <= 0`` on the flat output, imposed at nodes ``k = 1..N``.
    input_constraints : sequence of Constraint
        Constraints ``f(u, t[, x]) <= 0`` on the input, imposed at nodes ``k = 0..N-1``; a
        state-dependent one (``uses_state``) is evaluated at ``(u_k, t_k, x_k)``. A time-only
        :class:`Box` on the whole input becomes variable bounds ``lower(t_k) <= u_k <= upper(t_k)``.
    horizon : int
        Number of shooting intervals ``N``.
    dt : float
        Sample period and shooting interval (s).
    solver : {"ipopt", "fatrop", "sqpmethod"}
        CasADi NLP solver; ``"sqpmethod"`` uses the ``qrqp`` QP solver with a regularized exact
        Hessian, ``"fatrop"`` the automatic OCP structure detection.
    weight : float or array_like, shape (m,) or (m, m), optional
        Output weight ``W``; default: the cost's own weight (``Tracking.weight``, else 1).
    input_weight : float or array_like, shape (m,) or (m, m)
        Input weight ``R`` (positive semidefinite).
    terminal_weight : float or array_like, shape (m,) or (m, m), optional
        Terminal output weight ``W_N``; default ``W``.
    integrator_steps : int
        RK4 steps per shooting interval.
    max_iter : int
        Iteration limit of each solve; a solve that reaches it counts as a failure.
    regular_margin : float
        ``system.regular(x_k) >= regular_margin`` at nodes ``k = 1..N`` (WMR: speed ``s > 0``).
    solver_options : dict, optional
        Extra CasADi ``nlpsol`` options, merged over the defaults (nested dicts such as
        ``{"ipopt": {...}}`` merged one level); copied, never shared.
    output_dt : float
        Spacing of the result's output grid (s); default 1e-3 (1 kHz), as for a cascade.
    plant_rtol, plant_atol : float
        CVODES tolerances of the plant simulation.
    hold_constraints : {"all", "bounds", "none"} or bool
        Where the held input must satisfy the input constraints. ``"all"`` (or ``True``, the
        default): at both ends of each hold interval — box bounds at ``t_k`` and ``t_{k+1}``,
        other input constraints at ``(u_k, t_k, x_k)`` and ``(u_k, t_{k+1}, F(x_k, u_k))`` — so
        bounds that move monotonically over one interval, and constraints monotone along it, hold
        over the whole interval, not only at the samples. ``"bounds"``: box bounds at both ends,
        other constraints at the samples only. ``"none"`` (or ``False``): the textbook node-only
        form. The two ends of a state-dependent limit are nearly parallel constraints when the
        limit is ridden at steady state; interior-point solvers take that in stride, the
        active-set QP of ``sqpmethod`` (``qrqp``) may stall on it (use ``"bounds"`` or
        ``solver_options={"qpsol": "hpipm"}`` there).
    jit : bool
        Compile the NLP's functions to C with the system compiler, as ``simulate(..., jit=True)``
        does for a cascade; costs seconds at construction. The plant's right-hand side is tiny
        next to CVODES' own work and is not compiled.

    Raises
    ------
    ConfigurationError
        Bad sizes, weights or settings; a constraint that does not fit its signal.

    Notes
    -----
    Solves that do not converge (``stats()["success"]`` false) are counted, never hidden: the
    result's ``meta`` holds ``failures``, ``solves``, ``failure_times`` and ``statuses``. The input
    applied after a failed solve is the solver's last iterate if finite, else the shifted previous
    plan, in both cases clipped to the input bounds.

    Examples
    --------
    >>> import flatctl as fc
    >>> from flatctl.baselines import NMPC
    >>> sc = fc.load_scenario(fc.bundled_scenario("wmr_paper"))
    >>> nmpc = NMPC.from_scenario(sc, jit=False)
    >>> result = fc.simulate(nmpc, sc.x0, 0.5)
    >>> result.meta["controller"], result.meta["failures"]
    ('NMPC', 0)
    """

    def __init__(
        self,
        system: FlatSystem,
        cost: Cost,
        output_constraints: Sequence[Constraint] = (),
        input_constraints: Sequence[Constraint] = (),
        horizon: int = 30,
        dt: float = 1.0 / 30.0,
        solver: str = "ipopt",
        weight: Any = None,
        input_weight: Any = 0.01,
        terminal_weight: Any = None,
        integrator_steps: int = 4,
        max_iter: int = 100,
        regular_margin: float = 1e-3,
        solver_options: dict[str, Any] | None = None,
        output_dt: float = _OUTPUT_DT,
        plant_rtol: float = RUN_DEFAULTS.rtol,
        plant_atol: float = RUN_DEFAULTS.atol,
        jit: bool = False,
        hold_constraints: str | bool = "all",
    ) -> None:
        if solver not in _SOLVERS:
            raise ConfigurationError(f"NMPC: solver must be one of {_SOLVERS}, got {solver!r}")
        if isinstance(horizon, bool) or int(horizon) != horizon or int(horizon) < 1:
            raise ConfigurationError(f"NMPC: horizon must be a positive integer, got {horizon!r}")
        for name, value in (
            ("dt", dt),
            ("output_dt", output_dt),
            ("plant_rtol", plant_rtol),
            ("plant_atol", plant_atol),
        ):
            if not (np.isfinite(value) and value > 0):
                raise ConfigurationError(f"NMPC: {name} must be positive and finite, got {value!r}")
        if int(integrator_steps) < 1 or int(max_iter) < 1:
            raise ConfigurationError(
                "NMPC: integrator_steps and max_iter must be >= 1, got "
                f"{integrator_steps}, {max_iter}"
            )
        if not (np.isfinite(regular_margin) and regular_margin >= 0):
            raise ConfigurationError(f"NMPC: regular_margin must be >= 0, got {regular_margin!r}")
        self.system, self.cost = system, cost
        self.output_constraints = [c.bind(system) for c in output_constraints]
        self.input_constraints = [c.bind(system) for c in input_constraints]
        self.horizon, self.dt, self.solver_name = int(horizon), float(dt), solver
        self.integrator_steps, self.max_iter = int(integrator_steps), int(max_iter)
        self.regular_margin = float(regular_margin)
        self.output_dt = float(output_dt)
        self.plant_rtol, self.plant_atol = float(plant_rtol), float(plant_atol)
        self.jit = bool(jit)
        modes = {True: "all", False: "none", "all": "all", "bounds": "bounds", "none": "none"}
        if not isinstance(hold_constraints, (bool, str)) or hold_constraints not in modes:
            raise ConfigurationError(
                "NMPC: hold_constraints must be 'all', 'bounds', 'none' (or a bool), got "
                f"{hold_constraints!r}"
            )
        self.hold_constraints = modes[hold_constraints]
        n, m = system.n_states, system.n_inputs
        self._n, self._m = n, m
        for c in self.output_constraints:
            c.check_dimension(m, "the flat output")
        for c in self.input_constraints:
            c.check_dimension(m, "the input")
        self._reference = cost.reference
        default_w = cost.weight if weight is None else weight
        self.weight = weight_matrix(default_w, m, "NMPC", "weight", definite=False)
        self.terminal_weight = (
            self.weight.copy()
            if terminal_weight is None
            else weight_matrix(terminal_weight, m, "NMPC", "terminal_weight", definite=False)
        )
        self.input_weight = weight_matrix(input_weight, m, "NMPC", "input_weight", definite=False)
        self._boxes = [c for c in self.input_constraints if _is_box(c, m)]
        self._general_inputs = [c for c in self.input_constraints if not _is_box(c, m)]
        self._build_functions()
        self._build_nlp()
        with compiling(self.jit):
            self._solver = ca.nlpsol("nmpc", solver, self._nlp, self._options(solver_options))
        self._plants: dict[tuple[float, ...], ca.Function] = {}
        self._maps: dict[int, ca.Function] = {}

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_scenario(cls, scenario: Any, **overrides: Any) -> NMPC:
        """An NMPC on a :class:`~flatctl.scenario.builder.Scenario`'s problem, with its ``[nmpc]``
        settings.

        Parameters
        ----------
        scenario : Scenario
            Supplies the system, cost, constraints, the ``[nmpc]`` table (``horizon``, ``dt``,
            ``solver``, ``weight``, ``input_weight``, ``terminal_weight``, ``max_iter``) and the
            plant tolerances, output spacing and ``jit`` flag of its ``[simulation]`` table.
        **overrides
            Any :class:`NMPC` keyword (also ``cost`` or the constraint lists), replacing the
            scenario's value.

        Returns
        -------
        NMPC
        """
        settings: dict[str, Any] = dict(scenario.nmpc or {})
        sim = dict(scenario.simulation or {})
        if sim.get("rtol") is not None:
            settings.setdefault("plant_rtol", sim["rtol"])
        if sim.get("atol") is not None:
            settings.setdefault("plant_atol", sim["atol"])
        if sim.get("dt") is not None:
            settings.setdefault("output_dt", sim["dt"])
        if sim.get("jit") is not None:
            settings.setdefault("jit", sim["jit"])
        problem = {
            "system": scenario.system,
            "cost": scenario.cost,
            "output_constraints": scenario.output_constraints,
            "input_constraints": scenario.input_constraints,
        }
        return cls(**{**problem, **settings, **overrides})

    def _build_functions(self) -> None:
        """Shooting map, constraint, bound and signal functions (SX, named)."""
        n, m = self._n, self._m
        x, u, t = ca.SX.sym("x", n), ca.SX.sym("u", m), ca.SX.sym("t")
        dyn = self.system.functions["dynamics"]
        h = self.dt / self.integrator_steps
        xk = x
        for _ in range(self.integrator_steps):
            k1 = dyn(xk, u)
            k2 = dyn(xk + h / 2 * k1, u)
            k3 = dyn(xk + h / 2 * k2, u)
            k4 = dyn(xk + h * k3, u)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self._shoot = ca.Function("nmpc_shoot", [x, u], [xk], ["x", "u"], ["x_next"])
        self._rollout = self._shoot.mapaccum("nmpc_rollout", self.horizon)
        y = self.system.flat_output(x)
        out = [ca.SX(c(y, t)) for c in self.output_constraints]
        self._out = ca.Function(
            "output_constraints", [x, t], [ca.vertcat(ca.SX(0, 1), *out)], ["x", "t"], ["f"]
        )
        reg = self.system.functions["regular"](x)
        self._reg = ca.Function("regular", [x], [reg], ["x"], ["r"])
        gin = [ca.SX(c(u, t, x if c.uses_state else None)) for c in self._general_inputs]
        self._in = ca.Function(
            "input_constraints", [u, t, x], [ca.vertcat(ca.SX(0, 1), *gin)], ["u", "t", "x"], ["f"]
        )
        lower, upper = ca.SX(-np.inf * np.ones(m)), ca.SX(np.inf * np.ones(m))
        for lo, hi in (c.bounds() for c in self._boxes):
            lower, upper = ca.fmax(lower, ca.SX(lo(t))), ca.fmin(upper, ca.SX(hi(t)))
        self._bounds = ca.Function("input_bounds", [t], [lower, upper], ["t"], ["lower", "upper"])
        ts = ca.SX.sym("t_s")
        nodes = ts + self.dt * ca.DM(np.arange(self.horizon + 1)).T
        lo_n, hi_n = self._bounds.map(self.horizon + 1)(nodes)
        if self.hold_constraints != "none":
            lo_h = ca.fmax(lo_n[:, :-1], lo_n[:, 1:])
            hi_h = ca.fmin(hi_n[:, :-1], hi_n[:, 1:])
        else:
            lo_h, hi_h = lo_n[:, :-1], hi_n[:, :-1]
        self._bounds_horizon = ca.Function(
            "input_bounds_horizon", [ts], [lo_h, hi_h], ["t_s"], ["lower", "upper"]
        )
        if self._reference is not None:
            ref = ca.SX(self._reference(t))
            error = y - ref
        else:
            ref = ca.SX(np.full(m, np.nan))
            error = None

        def output_cost(weight: np.ndarray) -> ca.SX:
            if error is not None:
                return ca.bilin(ca.DM(weight), error, error)
            return float(weight[0, 0]) * ca.SX(self.cost.f0(y, t))

        effort = ca.bilin(ca.DM(self.input_weight), u, u)
        self._stage = ca.Function(
            "stage_cost", [x, u, t], [output_cost(self.weight) + effort], ["x", "u", "t"], ["l"]
        )
        self._terminal = ca.Function(
            "terminal_cost", [x, t], [output_cost(self.terminal_weight)], ["x", "t"], ["l"]
        )
        all_in = [ca.SX(c(u, t, x if c.uses_state else None)) for c in self.input_constraints]
        self._signals = ca.Function(
            "nmpc_signals",
            [x, u, t],
            [y, ref, ca.vertcat(ca.SX(0, 1), *out), ca.vertcat(ca.SX(0, 1), *all_in), lower, upper],
            ["x", "u", "t"],
            ["y", "reference", "f_out", "f_in", "lower", "upper"],
        )

    def _build_nlp(self) -> None:
        """Decision vector ``(x_0, u_0, x_1, ..., u_{N-1}, x_N)``, constraints stage by stage.

        Each stage ``k`` lists its gap-closing constraint ``x_{k+1} - F(x_k, u_k)`` first, then its
        path constraints: the order fatrop's structure detection reads, harmless for the others.
        """
        n, m, N = self._n, self._m, self.horizon
        X = [ca.SX.sym(f"x_{k}", n) for k in range(N + 1)]
        U = [ca.SX.sym(f"u_{k}", m) for k in range(N)]
        p = ca.SX.sym("p", n + 1)
        x_meas, t_s = p[:n], p[n]
        parts: list[Any] = []
        for k in range(N):
            parts += [X[k], U[k]]
        parts.append(X[N])
        w = ca.vertcat(*parts)
        stride = n + m
        self._ix = [np.arange(k * stride, k * stride + n) for k in range(N + 1)]
        self._iu = [np.arange(k * stride + n, (k + 1) * stride) for k in range(N)]
        g: list[Any] = []
        lbg: list[np.ndarray] = []
        ubg: list[np.ndarray] = []
        equality: list[bool] = []
        stages: list[dict[str, tuple[int, int]]] = []
        offset = 0

        def add(
            stage: dict[str, tuple[int, int]], kind: str, expr: Any, lo: float, hi: float
        ) -> None:
            nonlocal offset
            size = int(expr.numel())
            if size == 0:
                return
            g.append(expr)
            lbg.append(np.full(size, lo))
            ubg.append(np.full(size, hi))
            equality.extend([lo == hi] * size)
            stage[kind] = (offset, size)
            offset += size

        J = 0
        eps = self.regular_margin
        for k in range(N + 1):
            tk = t_s + k * self.dt
            stage: dict[str, tuple[int, int]] = {}
            if k < N:
                add(stage, "gap", X[k + 1] - self._shoot(X[k], U[k]), 0.0, 0.0)
            if k == 0:
                add(stage, "init", X[0] - x_meas, 0.0, 0.0)
            else:
                add(stage, "out", self._out(X[k], tk), -np.inf, 0.0)
                add(stage, "reg", self._reg(X[k]), eps, np.inf)
            if k < N:
                add(stage, "in", self._in(U[k], tk, X[k]), -np.inf, 0.0)
                if self.hold_constraints == "all":
                    # Through F(x_k, u_k), not x_{k+1}, so each stage's rows use its own variables.
                    end = self._in(U[k], tk + self.dt, self._shoot(X[k], U[k]))
                    add(stage, "in_end", end, -np.inf, 0.0)
                J += self._stage(X[k], U[k], tk)
            else:
                J += self._terminal(X[k], tk)
            stages.append(stage)
        self._nlp = {"x": w, "p": p, "f": J, "g": ca.vertcat(*g)}
        self._lbg = np.concatenate(lbg) if lbg else np.zeros(0)
        self._ubg = np.concatenate(ubg) if ubg else np.zeros(0)
        self._equality = equality
        nw, ng = int(w.numel()), int(offset)
        self._nw, self._ng = nw, ng
        shift_w = np.arange(nw)
        for k in range(N):
            shift_w[self._ix[k]] = self._ix[k + 1]
        for k in range(N - 1):
            shift_w[self._iu[k]] = self._iu[k + 1]
        shift_g = np.arange(ng)
        for k in range(N):
            for kind, (start, size) in stages[k].items():
                nxt = stages[k + 1].get(kind)
                if nxt is not None and nxt[1] == size:
                    shift_g[start : start + size] = np.arange(nxt[0], nxt[0] + size)
        self._shift_w, self._shift_g = shift_w, shift_g
        self._u_columns = np.concatenate(self._iu)

    def _options(self, extra: dict[str, Any] | None) -> dict[str, Any]:
        """Quiet defaults for each solver, overridden by the user's (copied) options."""
        common: dict[str, Any] = {"print_time": False, "error_on_fail": False, "calc_lam_p": False}
        if self.jit:
            common.update(_merge(_JIT_OPTIONS, None))
        if self.solver_name == "ipopt":
            base = {
                **common,
                "ipopt": {
                    "print_level": 0,
                    "sb": "yes",
                    "max_iter": self.max_iter,
                    "warm_start_init_point": "yes",
                    "warm_start_bound_push": 1e-6,
                    "warm_start_mult_bound_push": 1e-6,
                    "mu_init": 1e-3,
                    "mu_strategy": "adaptive",
                },
            }
        elif self.solver_name == "fatrop":
            base = {
                **common,
                "structure_detection": "auto",
                "equality": list(self._equality),
                "fatrop": {"print_level": 0, "max_iter": self.max_iter},
            }
        else:
            qpsol = str((extra or {}).get("qpsol", "qrqp"))
            base = {
                **common,
                "qpsol": qpsol,
                "max_iter": self.max_iter,
                "print_header": False,
                "print_iteration": False,
                "print_status": False,
                "convexify_strategy": "eigen-clip",
                "qpsol_options": dict(_QP_QUIET.get(qpsol, {})),
            }
        return _merge(base, extra)

    # ------------------------------------------------------------------ plant
    def _plant(self, grid: tuple[float, ...]) -> ca.Function:
        """CVODES over one hold interval with output times ``grid`` (s after the sample), cached.

        The 1 kHz output points fall at a few distinct offsets after each sample (three for
        ``dt = 1/30``); one integrator per offset pattern is built the first time it is needed.
        """
        plant = self._plants.get(grid)
        if plant is None:
            x, u = ca.SX.sym("x", self._n), ca.SX.sym("u", self._m)
            dae = {"x": x, "p": u, "ode": self.system.functions["dynamics"](x, u)}
            opts = {
                "abstol": self.plant_atol,
                "reltol": self.plant_rtol,
                "max_num_steps": RUN_DEFAULTS.max_num_steps,
            }
            with compiling(self.jit):
                plant = ca.integrator("nmpc_plant", "cvodes", dae, 0.0, list(grid), opts)
            if len(self._plants) < _MAX_PLANTS:
                self._plants[grid] = plant
        return plant

    def _hold_grid(self, offsets: np.ndarray, length: float) -> tuple[float, ...]:
        """Output offsets within one hold interval, plus its end when that is not an output."""
        quantum = self.output_dt * 1e-6
        grid = [round(o / quantum) * quantum for o in offsets]
        if not grid or length - grid[-1] > quantum:
            grid.append(round(length / quantum) * quantum)
        return tuple(grid)

    # ------------------------------------------------------------------ run
    def simulate(
        self,
        x0: Any,
        t_final: float,
        t0: float = 0.0,
        dt: float | None = None,
        progress: Callable[[float], Any] | None = None,
    ) -> Result:
        """Closed-loop run: one NLP per sample, the first input held, the plant by CVODES.

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Initial plant state.
        t_final : float
            Final time (s).
        t0 : float
            Initial time (s).
        dt : float, optional
            Output grid spacing (s); default :attr:`output_dt` (1 kHz).
        progress : callable, optional
            Called with the completed fraction in [0, 1] after each sample.

        Returns
        -------
        Result
            ``u_nominal``, ``c_output`` and ``c_input`` are NaN, ``eta`` and ``sigma`` empty
            ``(N, 0)``; ``meta`` holds ``controller = "NMPC"``, ``solver``, ``failures``,
            ``solves``, ``per_step_ms`` (median wall time of one solve), ``wall_s`` (whole run),
            ``max_node_violation`` (largest constraint violation of the solutions at their nodes)
            and the sample times, states and inputs.

        Raises
        ------
        ConfigurationError
            Wrong size or non-finite start, or ``t_final <= t0``.
        SingularityError
            The start lies where the flatness maps are undefined.

        Warns
        -----
        HorizonWarning
            A sample's horizon ends past the reference's last knot (a
            :class:`~flatctl.model.reference.SplineReference` holds its end value there).
        """
        start = _time.perf_counter()
        n, N = self._n, self.horizon
        t0, t_final = float(t0), float(t_final)
        if not (np.isfinite(t_final) and t_final > t0):
            raise ConfigurationError(
                f"NMPC.simulate: t_final must be finite and > t0 = {t0:g}, got {t_final}"
            )
        h = self.output_dt if dt is None else float(dt)
        if not (np.isfinite(h) and h > 0):
            raise ConfigurationError(f"NMPC.simulate: dt must be positive, got {dt}")
        x = self.system.check_state(x0, t0, "initial state")
        n_out = grid_steps(t0, t_final, h, "NMPC.simulate")
        times = t0 + h * np.arange(n_out + 1)
        n_samples = int(np.ceil((times[-1] - t0) / self.dt - 1e-9))
        self._warn_horizon(t0 + (n_samples - 1) * self.dt, t_final)
        states = np.empty((n_out + 1, n))
        states[0] = x
        tol = 1e-9 * h
        lbg, ubg = self._lbg, self._ubg
        w = self._initial_guess(x, t0)
        lam_x, lam_g = np.zeros(self._nw), np.zeros(self._ng)
        solve_ms: list[float] = []
        failure_times: list[float] = []
        statuses: dict[str, int] = {}
        node_violation = -np.inf
        iterations = 0
        sample_times, sample_states, sample_inputs = [], [], []
        j_next = 1
        for k in range(n_samples):
            tk = t0 + k * self.dt
            lb, ub = (np.asarray(b, dtype=float) for b in self._bounds_horizon(tk))
            lbx = np.full(self._nw, -np.inf)
            ubx = np.full(self._nw, np.inf)
            lbx[self._u_columns] = lb.T.reshape(-1)
            ubx[self._u_columns] = ub.T.reshape(-1)
            w[self._ix[0]] = x
            tic = _time.perf_counter()
            sol = self._solver(
                x0=w, p=np.r_[x, tk], lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, lam_x0=lam_x, lam_g0=lam_g
            )
            solve_ms.append(1e3 * (_time.perf_counter() - tic))
            stats = self._solver.stats()
            iterations += int(stats.get("iter_count", 0) or 0)
            w_sol = np.asarray(sol["x"], dtype=float).reshape(-1)
            finite = bool(np.all(np.isfinite(w_sol)))
            if not stats.get("success", False):
                failure_times.append(tk)
                status = str(stats.get("return_status", "unknown"))
                statuses[status] = statuses.get(status, 0) + 1
            elif finite:
                g_sol = np.asarray(sol["g"], dtype=float).reshape(-1)
                with np.errstate(invalid="ignore"):
                    parts = [lbg - g_sol, g_sol - ubg, lbx - w_sol, w_sol - ubx]
                    worst = [np.nanmax(v) for v in parts if v.size]
                    node_violation = max([node_violation, *worst])
            plan = w_sol if finite else w
            u = np.clip(plan[self._iu[0]], lb[:, 0], ub[:, 0])
            sample_times.append(tk)
            sample_states.append(x.copy())
            sample_inputs.append(u.copy())
            if finite:
                w = w_sol[self._shift_w]
                lam_x = np.asarray(sol["lam_x"], dtype=float).reshape(-1)[self._shift_w]
                lam_g = np.asarray(sol["lam_g"], dtype=float).reshape(-1)[self._shift_g]
            else:
                w = w[self._shift_w]
            # Plant over [tk, t_end] with the input held; outputs at the grid points inside.
            t_end = min(t0 + (k + 1) * self.dt, times[-1])
            j_hi = j_next
            while j_hi <= n_out and times[j_hi] <= t_end + tol:
                j_hi += 1
            grid = self._hold_grid(times[j_next:j_hi] - tk, t_end - tk)
            try:
                xs = np.asarray(self._plant(grid)(x0=x, p=u)["xf"], dtype=float)
            except RuntimeError as exc:
                raise IntegrationError(
                    f"NMPC: the plant integration (CVODES) failed on [{tk:.4f}, {t_end:.4f}] s "
                    f"with the held input {np.round(u, 6).tolist()} from state "
                    f"{np.round(x, 6).tolist()}: {str(exc).strip().splitlines()[-1]}",
                    time=tk,
                    state=x.copy(),
                ) from exc
            states[j_next:j_hi] = xs[:, : j_hi - j_next].T
            x = xs[:, -1]
            j_next = j_hi
            if progress is not None:
                progress((k + 1) / n_samples)
        inputs = np.asarray(sample_inputs)
        which = np.minimum(np.floor((times - t0) / self.dt + 1e-9).astype(int), n_samples - 1)
        u_out = inputs[which]
        meta = {
            "system": type(self.system).__name__,
            "controller": "NMPC",
            "solver": self.solver_name,
            "horizon": N,
            "dt": self.dt,
            "output_dt": h,
            "integrator_steps": self.integrator_steps,
            "hold_constraints": self.hold_constraints,
            "solves": len(solve_ms),
            "failures": len(failure_times),
            "failure_times": failure_times,
            "statuses": statuses,
            "iterations": iterations,
            "per_step_ms": float(np.median(solve_ms)),
            "solve_s": float(np.sum(solve_ms)) / 1e3,
            "max_node_violation": float(node_violation),
            "sample_times": np.asarray(sample_times),
            "sample_states": np.asarray(sample_states),
            "sample_inputs": inputs,
            "output_names": list(self.system.outputs),
        }
        result = self._result(times, states, u_out, meta)
        result.meta["wall_s"] = _time.perf_counter() - start
        return result

    def _warn_horizon(self, t_last: float, t_final: float) -> None:
        """Warn (:class:`~flatctl.errors.HorizonWarning`) when a horizon reaches past the last knot.

        ``t_last`` is the last sample time (s); its horizon ends at ``t_last + horizon dt``.
        """
        end = getattr(self._reference, "hold_time", None)
        if end is None:
            knots = getattr(self._reference, "times", None)
            if knots is None or np.size(knots) == 0:
                return
            end = float(np.asarray(knots, dtype=float).reshape(-1)[-1])
        span = self.horizon * self.dt
        if t_last + span <= end + 1e-9 * max(1.0, abs(end)):
            return
        warnings.warn(
            f"NMPC: the horizon ({self.horizon} x {self.dt:.4g} s = {span:.4g} s) runs past the "
            f"reference's last knot at t = {end:.4g} s from t = {max(end - span, 0.0):.4g} s on "
            f"(run to {t_final:.4g} s, last horizon ends at {t_last + span:.4g} s): the reference "
            "holds its end value there, so the NMPC brakes ahead of the end; extend the reference "
            f"to t >= {t_last + span:.4g} s or shorten the horizon for a fair comparison",
            HorizonWarning,
            stacklevel=3,
        )

    def _initial_guess(self, x: np.ndarray, t: float) -> np.ndarray:
        """The model's rollout under the input closest to zero within the bounds at ``t``."""
        lo, hi = (np.asarray(b, dtype=float)[:, 0] for b in self._bounds_horizon(t))
        u = np.clip(0.0, lo, hi)
        U = np.tile(u[:, None], (1, self.horizon))
        X = np.asarray(self._rollout(x, U), dtype=float)
        w = np.empty(self._nw)
        w[self._ix[0]] = x
        for k in range(self.horizon):
            w[self._iu[k]] = u
            w[self._ix[k + 1]] = X[:, k]
        return w

    def _result(
        self, times: np.ndarray, states: np.ndarray, u: np.ndarray, meta: dict[str, Any]
    ) -> Result:
        size = times.size
        f = self._maps.get(size)
        if f is None:
            f = self._maps[size] = self._signals.map(size)
        y, ref, f_out, f_in, lower, upper = (
            np.asarray(v, dtype=float).T for v in f(states.T, u.T, times[None, :])
        )
        m = self._m
        nan_m = np.full((size, m), np.nan)
        if not self._boxes:
            lower, upper = nan_m.copy(), nan_m.copy()
        return baseline_result(
            self, times, states, y, ref, u, nan_m, f_out, f_in, lower, upper, meta
        )

    def __repr__(self) -> str:
        return (
            f"NMPC({type(self.system).__name__}, horizon={self.horizon}, dt={self.dt:g}, "
            f"solver={self.solver_name!r})"
        )


def baseline_result(
    baseline: Any,
    times: np.ndarray,
    states: np.ndarray,
    y: np.ndarray,
    reference: np.ndarray,
    u: np.ndarray,
    u_nominal: np.ndarray,
    f_out: np.ndarray,
    f_in: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    meta: dict[str, Any],
) -> Result:
    """A baseline's run as a :class:`~flatctl.Result` (no controller state, no barrier), with
    the constraint field of a planar output for the figures.

    Parameters
    ----------
    baseline : NMPC or CBFQP
        Its ``system``, ``output_constraints`` and ``input_constraints`` name the signals.
    times : numpy.ndarray, shape (N,)
        Sample times (s).
    states, y, reference, u, u_nominal : numpy.ndarray, shape (N, .)
        Plant state, flat output, reference, applied and nominal input per sample.
    f_out, f_in : numpy.ndarray
        Output and input constraint values per sample.
    lower, upper : numpy.ndarray, shape (N, m)
        The input box per sample (NaN where there is none).
    meta : dict
        The run's metadata.
    """
    size = times.size
    result = Result(
        times=times,
        states=states,
        controller_states=np.zeros((size, 0)),
        y=y,
        reference=reference,
        u=u,
        u_nominal=u_nominal,
        output_constraints=f_out.reshape(size, -1),
        input_constraints=f_in.reshape(size, -1),
        c_output=np.full(size, np.nan),
        c_input=np.full(size, np.nan),
        eta=np.zeros((size, 0)),
        sigma=np.zeros((size, 0)),
        input_lower=lower,
        input_upper=upper,
        output_labels=[lab for c in baseline.output_constraints for lab in c.labels()],
        input_labels=[lab for c in baseline.input_constraints for lab in c.labels()],
        state_labels=list(baseline.system.states),
        **baseline.system.signal_labels(),
        meta=meta,
    )
    if baseline.output_constraints and baseline.system.n_inputs == 2:
        sampler = ConstraintField(baseline.output_constraints)
        result.set_field_source(lambda: sampler(result.y, result.times))
    return result
