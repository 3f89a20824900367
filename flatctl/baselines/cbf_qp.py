"""Flatness-based tracking with a control-barrier-function QP safety filter: the cheap baseline.

The controller a robotics user would try first on a flat robot, on the same problem objects as
the cascade and the NMPC. At each sample ``t_s`` (zero-order hold, period ``dt``, default 1 kHz)
from the measured state ``x``, with ``z = phi(x)`` the flat state (blocks ``z_0 = y``, ...,
``z_{k-1} = y^(k-1)``):

1. the tracking law in flat coordinates, ``v_nom = r^(k) - sum_{i<k} K_i (z_i - r^(i))`` with
   ``s^k + K_{k-1} s^{k-1} + ... + K_0 = prod (s - p_j)``, and ``u_nom = psi^-1(z, v_nom)``;
2. one QP through CasADi's ``conic`` interface (qpOASES where the wheel has it, else OSQP)::

       min_u  ||u - u_nom||^2_W  (+ rho sum (delta + delta^2) with slack)
       s.t.   lower(t) <= u <= upper(t)                       input boxes, at t_s and t_s + dt
              psi_k(h_i) >= 0  (- delta_i)                     output constraints h_i = -f_i(y, t)
              (d/dt + lam_r)^rho_j (r_j(x) - margin_j) >= 0    the plant's regular quantities
              f(u, t, x) <= 0  (+ delta), linearized in u     other input constraints, at the
              f(u, t + dt, x + dt xdot) <= 0  (+ delta)        sample and at the hold's end

The output rows are high-order CBFs of relative degree ``k`` through the flatness map,
``psi_0 = h``, ``psi_j = psi_{j-1}' + lam_j psi_{j-1}``: the derivatives along the chain
``z_i' = z_{i+1}``, ``z_{k-1}' = v`` are taken by AD, and the last one is affine in
``v = v_0(x) + B(x) u`` (the plant is control-affine), so in ``u``. A state limit
given as an input constraint in CBF form (:class:`~flatctl.constraints.SpeedLimit`) is an affine
row in ``u`` as it stands; the regular quantities (WMR speed, quadrotor thrust) get CBF rows of
their own relative degree, found by AD along the dynamics.

Without slack an infeasible QP ends the run with :class:`~flatctl.errors.InfeasibleQPError`
(the time, the rows left violated, the state and the partial result); with ``slack=True`` each
soft row gets a slack ``delta_i >= 0`` and the run goes on, the samples that needed it counted in
``meta["failures"]``.

The law, the QP, the check of its answer and the plant over one sample are one CasADi function,
run by ``mapaccum`` over 500 samples a call when the output grid is the sample grid (no Python
per sample); another output grid runs sample by sample, with the same numbers.
"""

from __future__ import annotations

import os
import sys
import time as _time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, redirect_stdout
from typing import Any

import casadi as ca
import numpy as np

from ..constraint import Constraint
from ..engine.result import Result, grid_steps
from ..errors import ConfigurationError, InfeasibleQPError, IntegrationError, SingularityError
from ..model.bandwidth import reference_bandwidth
from ..model.cost import Cost
from ..model.weights import weight_matrix
from ..system import FlatSystem
from .nmpc import _is_box, baseline_result

__all__ = [
    "CBFQP",
    "DEFAULT_POLE_RATIO",
    "DEFAULT_RATE_RATIO",
    "DEFAULT_REGULAR_RATIO",
    "default_qp_solver",
]

#: Default closed-loop pole of the tracking law, as a multiple of the reference's bandwidth
#: (:func:`flatctl.model.bandwidth.reference_bandwidth`): every pole at ``-DEFAULT_POLE_RATIO w_r``.
DEFAULT_POLE_RATIO = 3.0
#: Default rate of every stage of the output rows' high-order CBF, as a multiple of the tracking
#: law's slowest pole magnitude: the filter brakes before the tracking law would close on a wall.
DEFAULT_RATE_RATIO = 0.5
#: Default rate of the rows that keep the plant's regular quantities above their margins, as a
#: multiple of the slowest pole magnitude: fast, so that they bind only near the singular point.
DEFAULT_REGULAR_RATIO = 5.0
_OUTPUT_DT = 1e-3
_MAX_PLANTS = 64
_CHUNK = 500  # samples per call of the fused run (progress and an early stop between calls)
_QP_SOLVERS = ("qpoases", "osqp", "qrqp", "hpipm")


def default_qp_solver() -> str:
    """The first of qpOASES, OSQP, qrqp that this CasADi build has (``casadi.has_conic``)."""
    for name in ("qpoases", "osqp", "qrqp"):
        if ca.has_conic(name):
            return name
    raise ConfigurationError("CBFQP: this CasADi build has none of qpoases, osqp, qrqp")


def _qp_options(solver: str) -> dict[str, Any]:
    base: dict[str, Any] = {"error_on_fail": False}
    if solver == "qpoases":
        return {**base, "printLevel": "none", "sparse": False}
    if solver == "osqp":
        return {
            **base,
            "osqp": {
                "verbose": False,
                "eps_abs": 1e-9,
                "eps_rel": 1e-9,
                "max_iter": 20000,
                "polish": True,
            },
        }
    if solver == "qrqp":
        return {**base, "print_iter": False, "print_header": False, "print_info": False}
    return base


@contextmanager
def _quiet_c_stdout() -> Iterator[None]:
    """Silence the QP solvers' printing (qpOASES' banner and messages, OSQP's): CasADi routes
    its plug-ins' output through Python's ``sys.stdout``, a library may write to descriptor 1
    itself; both go to the null device meanwhile."""
    try:
        fd = sys.stdout.fileno() if hasattr(sys.stdout, "fileno") else 1
    except (OSError, ValueError):  # a captured stream without a descriptor
        fd = 1
    sys.stdout.flush()
    saved = os.dup(fd)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, fd)
        with open(os.devnull, "w") as sink, redirect_stdout(sink):
            yield
    finally:
        os.dup2(saved, fd)
        os.close(null)
        os.close(saved)


def _positive(value: Any, name: str) -> float:
    value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise ConfigurationError(f"CBFQP: {name} must be positive and finite, got {value!r}")
    return value


class _Run:
    """What a run collects, sample by sample (both the fused and the step-by-step path)."""

    def __init__(self, times: np.ndarray, states: np.ndarray, n_samples: int) -> None:
        self.times, self.states, self.n_samples = times, states, n_samples
        self.next_output = 1
        self.sample_times: list[float] = []
        self.sample_states: list[np.ndarray] = []
        self.inputs: list[np.ndarray] = []
        self.nominal: list[np.ndarray] = []
        self.step_ms: list[float] = []
        self.failure_times: list[float] = []
        self.max_slack = 0.0
        self.active = 0

    def add(
        self,
        t: float,
        x: np.ndarray,
        u: np.ndarray,
        u_nominal: np.ndarray,
        ms: float,
        slack: float,
        changed: bool,
    ) -> None:
        self.sample_times.append(float(t))
        self.sample_states.append(np.array(x, dtype=float))
        self.inputs.append(np.array(u, dtype=float))
        self.nominal.append(np.array(u_nominal, dtype=float))
        self.step_ms.append(ms)
        self.max_slack = max(self.max_slack, float(slack))
        self.active += bool(changed)


class CBFQP:
    """Flatness-based tracking law with a CBF-QP safety filter, sampled with a zero-order hold.

    Built once at construction: the law, the QP data (every Lie derivative by AD) as one
    :class:`casadi.Function`, the ``conic`` solver, and the signal functions for results. Runs
    through :func:`flatctl.simulate` like :class:`~flatctl.baselines.NMPC` and returns the same
    :class:`~flatctl.engine.result.Result`, so RMSE and failures compare run by run.

    Parameters
    ----------
    system : FlatSystem
        The plant (control-affine, 0-flat).
    cost : Cost
        A :class:`~flatctl.model.cost.Tracking` cost: its reference is tracked.
    output_constraints : sequence of Constraint
        ``f(y, t) <= 0`` on the flat output: one CBF row of relative degree ``k`` each.
    input_constraints : sequence of Constraint
        ``f(u, t[, x]) <= 0``; a time-only :class:`Box` on the whole input becomes the QP's
        bounds, the others rows at the sample and at the end of the hold (``t + dt`` and the
        Euler prediction ``x + dt f(x, u)``, as the NMPC's ``hold_constraints="all"``), affine
        in ``u`` for a CBF-form state limit, linearized at the nominal input otherwise.
    dt : float
        Sample period of the filter (s); default 1e-3 (1 kHz).
    poles : sequence of float, optional
        ``k`` closed-loop poles of the tracking law (1/s, real parts < 0); default every pole at
        ``-pole_ratio * w_r``, ``w_r`` the reference's bandwidth
        (:func:`flatctl.model.bandwidth.reference_bandwidth` over its knots).
    pole_ratio : float
        Default pole as a multiple of ``w_r`` (default :data:`DEFAULT_POLE_RATIO`).
    cbf_rate : float or sequence of float, optional
        The rates ``lam_1 .. lam_k`` of the output rows' high-order CBF
        ``psi_0 = h``, ``psi_j = psi_{j-1}' + lam_j psi_{j-1}``, ``psi_k >= 0`` (1/s; one number:
        the same at every stage, ``(d/dt + lam)^k h >= 0``); default
        ``DEFAULT_RATE_RATIO`` times the tracking law's slowest pole magnitude, at every stage.
        As for any high-order CBF, the guarantee needs ``psi_j >= 0`` at the start.
    regular_rate : float, optional
        ``lam_r`` of the rows keeping each regular quantity above its margin (1/s); default
        ``DEFAULT_REGULAR_RATIO`` times the slowest pole magnitude.
    regular_margin : sequence of float, optional
        Margins of the regular quantities (their units); default the plug-in's
        ``regular_margin``, else 0.
    input_weight : float or array_like, shape (m,) or (m, m), optional
        ``W`` of the QP's cost (positive definite); default ``diag(1 / input_scale^2)`` from the
        plug-in, else the identity.
    slack : bool
        Soften every row but the input bounds with a slack ``delta >= 0`` of cost
        ``slack_weight (delta + delta^2)``; default False (an infeasible QP ends the run).
    slack_weight : float
        ``rho`` (default 1e4).
    qp_solver : {"qpoases", "osqp", "qrqp", "hpipm"}, optional
        CasADi ``conic`` plug-in; default :func:`default_qp_solver`.
    feasibility_tol : float
        Largest row or bound residual of an accepted QP answer (the rows' units).
    output_dt : float
        Spacing of the result's output grid (s); default 1e-3.
    plant_rtol, plant_atol : float
        CVODES tolerances of the plant simulation.

    Raises
    ------
    ConfigurationError
        Bad sizes or settings, no reference, a QP plug-in this CasADi build lacks.

    Examples
    --------
    >>> import flatctl as fc
    >>> from flatctl.baselines import CBFQP
    >>> sc = fc.load_scenario(fc.bundled_scenario("wmr_paper"))
    >>> filt = CBFQP.from_scenario(sc)
    >>> result = fc.simulate(filt, sc.x0, 0.5)
    >>> result.meta["controller"], result.meta["failures"]
    ('CBF-QP', 0)
    """

    def __init__(
        self,
        system: FlatSystem,
        cost: Cost,
        output_constraints: Sequence[Constraint] = (),
        input_constraints: Sequence[Constraint] = (),
        dt: float = 1e-3,
        poles: Sequence[float] | None = None,
        pole_ratio: float = DEFAULT_POLE_RATIO,
        cbf_rate: float | None = None,
        regular_rate: float | None = None,
        regular_margin: Sequence[float] | None = None,
        input_weight: Any = None,
        slack: bool = False,
        slack_weight: float = 1e4,
        qp_solver: str | None = None,
        feasibility_tol: float = 1e-6,
        output_dt: float = _OUTPUT_DT,
        plant_rtol: float = 1e-8,
        plant_atol: float = 1e-10,
    ) -> None:
        self.system, self.cost = system, cost
        self._reference = cost.reference
        if self._reference is None:
            raise ConfigurationError(
                f"CBFQP: the cost must track a reference (fc.Tracking), got {cost!r}"
            )
        self.dt = _positive(dt, "dt")
        self.output_dt = _positive(output_dt, "output_dt")
        self.plant_rtol = _positive(plant_rtol, "plant_rtol")
        self.plant_atol = _positive(plant_atol, "plant_atol")
        self.slack_weight = _positive(slack_weight, "slack_weight")
        self.feasibility_tol = _positive(feasibility_tol, "feasibility_tol")
        self.slack = bool(slack)
        n, m, k = system.n_states, system.n_inputs, system.order
        self._n, self._m, self._k = n, m, k
        self.output_constraints = [c.bind(system) for c in output_constraints]
        self.input_constraints = [c.bind(system) for c in input_constraints]
        for c in self.output_constraints:
            c.check_dimension(m, "the flat output")
        for c in self.input_constraints:
            c.check_dimension(m, "the input")
        if poles is None:
            ratio = _positive(pole_ratio, "pole_ratio")
            self.bandwidth = reference_bandwidth(self._reference)
            poles = [-ratio * self.bandwidth] * k
        else:
            self.bandwidth = float("nan")
        p = np.asarray(poles, dtype=complex).reshape(-1)
        if p.size != k or not np.all(np.isfinite(p)) or np.any(p.real >= 0):
            raise ConfigurationError(
                f"CBFQP: poles must be {k} finite values with negative real parts (1/s), got "
                f"{np.asarray(poles).tolist()}"
            )
        coeffs = np.real_if_close(np.poly(p))
        if np.iscomplexobj(coeffs):
            raise ConfigurationError(f"CBFQP: complex poles must come in conjugate pairs: {poles}")
        self.poles = p.real.tolist() if np.all(p.imag == 0) else p.tolist()
        self.gains = np.asarray(coeffs[1:][::-1], dtype=float)  # K_0 .. K_{k-1}
        slowest = float(np.min(np.abs(p)))
        rates = (
            np.full(k, DEFAULT_RATE_RATIO * slowest)
            if cbf_rate is None
            else np.asarray(cbf_rate, dtype=float)
        )
        rates = np.full(k, float(rates)) if rates.ndim == 0 else rates.reshape(-1)
        if rates.size != k or not np.all(np.isfinite(rates)) or np.any(rates <= 0):
            raise ConfigurationError(
                f"CBFQP: cbf_rate must be a positive number or {k} of them (1/s), got "
                f"{np.asarray(cbf_rate).tolist()}"
            )
        self.cbf_rate = rates.tolist()
        self.regular_rate = (
            DEFAULT_REGULAR_RATIO * slowest
            if regular_rate is None
            else _positive(regular_rate, "regular_rate")
        )
        n_reg = int(system.functions["regular"].size1_out(0))
        margin = regular_margin if regular_margin is not None else system.regular_margin
        margin = np.zeros(n_reg) if margin is None else np.asarray(margin, dtype=float)
        if margin.shape != (n_reg,) or not np.all(np.isfinite(margin)):
            raise ConfigurationError(
                f"CBFQP: regular_margin must be {n_reg} finite values, got {margin.tolist()}"
            )
        self.regular_margin = margin
        if input_weight is None:
            scale = system.input_scale
            input_weight = np.ones(m) if scale is None else 1.0 / np.asarray(scale, float) ** 2
        self.input_weight = weight_matrix(input_weight, m, "CBFQP", "input_weight", definite=True)
        self.qp_solver = default_qp_solver() if qp_solver is None else str(qp_solver)
        if self.qp_solver not in _QP_SOLVERS or not ca.has_conic(self.qp_solver):
            raise ConfigurationError(
                f"CBFQP: qp_solver {self.qp_solver!r} is not available; this CasADi build has "
                f"{[s for s in _QP_SOLVERS if ca.has_conic(s)]}"
            )
        self._boxes = [c for c in self.input_constraints if _is_box(c, m)]
        self._general = [c for c in self.input_constraints if not _is_box(c, m)]
        self._build()
        self._plants: dict[tuple[float, ...], ca.Function] = {}
        self._maps: dict[int, ca.Function] = {}
        self._chunks: dict[int, ca.Function] = {}

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_scenario(cls, scenario: Any, **overrides: Any) -> CBFQP:
        """A CBF-QP filter on a :class:`~flatctl.scenario.builder.Scenario`'s problem.

        Parameters
        ----------
        scenario : Scenario
            Supplies the system, cost, constraints and the plant tolerances and output spacing
            of its ``[simulation]`` table.
        **overrides
            Any :class:`CBFQP` keyword, replacing the scenario's value.

        Returns
        -------
        CBFQP
        """
        settings: dict[str, Any] = {}
        sim = dict(getattr(scenario, "simulation", {}) or {})
        for key, name in (("rtol", "plant_rtol"), ("atol", "plant_atol"), ("dt", "output_dt")):
            if sim.get(key) is not None:
                settings[name] = sim[key]
        problem = {
            "system": scenario.system,
            "cost": scenario.cost,
            "output_constraints": scenario.output_constraints,
            "input_constraints": scenario.input_constraints,
        }
        return cls(**{**problem, **settings, **overrides})

    def _output_rows(self, x: ca.SX, u: ca.SX, t: ca.SX) -> tuple[ca.SX, ca.SX, list[str]]:
        """Rows ``a u >= lo`` of the output constraints' high-order CBFs, through the flatness map.

        ``psi_0 = -f(z_0, t)``, ``psi_j = D psi_{j-1} + lam psi_{j-1}``, ``D`` the total time
        derivative along the chain of integrators; the last ``D psi_{k-1}`` is affine in ``v``.
        """
        m, k, rates = self._m, self._k, self.cbf_rate
        Z = ca.SX.sym("z", k * m)
        blocks = [Z[i * m : (i + 1) * m] for i in range(k)]
        rows = [ca.SX(c(blocks[0], t)) for c in self.output_constraints]
        labels = [f"CBF {lab}" for c in self.output_constraints for lab in c.labels()]
        if not rows:
            return ca.SX(0, m), ca.SX(0, 1), []
        psi = -ca.vertcat(*rows)

        def drift(e: ca.SX) -> ca.SX:
            out = ca.jacobian(e, t)
            for i in range(k - 1):
                out += ca.mtimes(ca.jacobian(e, blocks[i]), blocks[i + 1])
            return out

        for j in range(k - 1):
            psi = drift(psi) + rates[j] * psi
        a = ca.jacobian(psi, blocks[k - 1])  # d psi_{k-1} / d z_{k-1}: the row's v coefficient
        rest = drift(psi) + rates[k - 1] * psi
        z = self.system.flat_state(x)
        v = self.system.functions["flat_input"](x, u)
        B = ca.jacobian(v, u)
        v0 = ca.substitute(v, u, ca.SX.zeros(self._m))
        a_x = ca.substitute(a, Z, z)
        rest_x = ca.substitute(rest, Z, z)
        return ca.mtimes(a_x, B), -(ca.mtimes(a_x, v0) + rest_x), labels

    def _regular_rows(self, x: ca.SX, u: ca.SX, t: ca.SX) -> tuple[ca.SX, ca.SX, list[str]]:
        """CBF rows keeping each regular quantity above its margin, at its relative degree."""
        reg = self.system.functions["regular"](x)
        if reg.numel() == 0:
            return ca.SX(0, self._m), ca.SX(0, 1), []
        f = self.system.functions["dynamics"](x, u)
        f0 = ca.substitute(f, u, ca.SX.zeros(self._m))
        names = self.system.regular_labels()
        A_rows, lo_rows, labels = [], [], []
        for j in range(reg.numel()):
            psi = reg[j] - float(self.regular_margin[j])
            for _ in range(self._n):
                d = ca.mtimes(ca.jacobian(psi, x), f)
                if ca.depends_on(d, u):
                    a = ca.jacobian(d, u)
                    rest = ca.mtimes(ca.jacobian(psi, x), f0) + self.regular_rate * psi
                    A_rows.append(a)
                    lo_rows.append(-rest)
                    labels.append(f"CBF regular {names[j]}")
                    break
                psi = d + self.regular_rate * psi
        if not A_rows:
            return ca.SX(0, self._m), ca.SX(0, 1), []
        return ca.vertcat(*A_rows), ca.vertcat(*lo_rows), labels

    def _build(self) -> None:
        """The law, the QP data function, the solver and the result's signal function."""
        n, m, k = self._n, self._m, self._k
        x, u, t = ca.SX.sym("x", n), ca.SX.sym("u", m), ca.SX.sym("t")
        z = self.system.flat_state(x)
        derivs = [ca.SX(self._reference(t))]
        for _ in range(k):
            derivs.append(ca.jacobian(derivs[-1], t))
        v_nom = derivs[k]
        for i in range(k):
            v_nom = v_nom - self.gains[i] * (z[i * m : (i + 1) * m] - derivs[i])
        u_nom = self.system.input_from_flat(z, v_nom)
        lower, upper = ca.SX(-np.inf * np.ones(m)), ca.SX(np.inf * np.ones(m))
        for c in self._boxes:
            lower, upper = ca.fmax(lower, ca.SX(c.lower(t))), ca.fmin(upper, ca.SX(c.upper(t)))
        bounds = ca.Function("cbf_bounds", [t], [lower, upper])
        lo_end, hi_end = bounds(t + self.dt)
        lbu, ubu = ca.fmax(lower, lo_end), ca.fmin(upper, hi_end)
        A_out, lo_out, lab_out = self._output_rows(x, u, t)
        A_reg, lo_reg, lab_reg = self._regular_rows(x, u, t)
        # Other input constraints f(u, t, x) <= 0, linearized at the nominal input (in bounds).
        u_lin = ca.fmin(ca.fmax(u_nom, lbu), ubu)
        gin = [ca.SX(c(u, t, x if c.uses_state else None)) for c in self._general]
        lab_in = [lab for c in self._general for lab in c.labels()]
        if self._general:
            # ... and at the end of the hold, at (u, t + dt, x + dt f(x, u)), as the NMPC's
            # hold_constraints="all": a state limit ridden at the sample is kept over the hold.
            x_end = x + self.dt * self.system.functions["dynamics"](x, u)
            t_end = t + self.dt
            gin += [ca.SX(c(u, t_end, x_end if c.uses_state else None)) for c in self._general]
            lab_in += [f"{lab} (hold end)" for c in self._general for lab in c.labels()]
        g_in = ca.vertcat(ca.SX(0, 1), *gin)
        J_in = ca.jacobian(g_in, u)
        J_lin = ca.substitute(J_in, u, u_lin)
        hi_in = ca.substitute(ca.mtimes(J_in, u) - g_in, u, u_lin)
        n_ge = int(A_out.size1() + A_reg.size1())
        n_le = int(J_in.size1())
        n_rows = n_ge + n_le
        n_slack = n_rows if self.slack else 0
        A = ca.vertcat(A_out, A_reg, J_lin)
        if n_slack:
            A = ca.horzcat(A, ca.diag(ca.vertcat(np.ones(n_ge), -np.ones(n_le))))
        inf = ca.SX(np.inf * np.ones(n_le)) if n_le else ca.SX(0, 1)
        lba = ca.vertcat(lo_out, lo_reg, -inf)
        uba = ca.vertcat(ca.SX(np.inf * np.ones(n_ge)) if n_ge else ca.SX(0, 1), hi_in)
        W = self.input_weight
        g_qp = ca.vertcat(-ca.mtimes(ca.DM(W), u_nom), ca.DM(np.full(n_slack, self.slack_weight)))
        lbx = ca.vertcat(lbu, ca.DM.zeros(n_slack))
        ubx = ca.vertcat(ubu, ca.DM(np.full(n_slack, np.inf)))
        n_w = m + n_slack
        H = np.zeros((n_w, n_w))
        H[:m, :m] = W
        H[m:, m:] = 2.0 * self.slack_weight * np.eye(n_slack)
        self._H = ca.DM(H)
        self._n_rows, self._n_slack, self._n_w = n_rows, n_slack, n_w
        self._row_labels = lab_out + lab_reg + lab_in
        self._qp_data = ca.Function(
            "cbf_qp_data",
            [x, t],
            [u_nom, g_qp, ca.densify(A), lba, uba, lbx, ubx],
            ["x", "t"],
            ["u_nom", "g", "a", "lba", "uba", "lbx", "ubx"],
        )
        spec = {"h": self._H.sparsity(), "a": ca.Sparsity.dense(n_rows, n_w)}
        with _quiet_c_stdout():
            self._solver = ca.conic("cbf_qp", self.qp_solver, spec, _qp_options(self.qp_solver))
        y = self.system.flat_output(x)
        out = [ca.SX(c(y, t)) for c in self.output_constraints]
        all_in = [ca.SX(c(u, t, x if c.uses_state else None)) for c in self.input_constraints]
        self._signals = ca.Function(
            "cbf_qp_signals",
            [x, u, t],
            [
                y,
                derivs[0],
                ca.vertcat(ca.SX(0, 1), *out),
                ca.vertcat(ca.SX(0, 1), *all_in),
                lower,
                upper,
            ],
            ["x", "u", "t"],
            ["y", "reference", "f_out", "f_in", "lower", "upper"],
        )

    # ------------------------------------------------------------------ plant
    def _plant(self, grid: tuple[float, ...]) -> ca.Function:
        """CVODES over one hold interval with output times ``grid`` (s after the sample), cached."""
        plant = self._plants.get(grid)
        if plant is None:
            x, u = ca.SX.sym("x", self._n), ca.SX.sym("u", self._m)
            dae = {"x": x, "p": u, "ode": self.system.functions["dynamics"](x, u)}
            opts = {"abstol": self.plant_atol, "reltol": self.plant_rtol, "max_num_steps": 20000}
            plant = ca.integrator("cbf_qp_plant", "cvodes", dae, 0.0, list(grid), opts)
            if len(self._plants) < _MAX_PLANTS:
                self._plants[grid] = plant
        return plant

    def _hold_grid(self, offsets: np.ndarray, length: float) -> tuple[float, ...]:
        quantum = self.output_dt * 1e-6
        grid = [round(o / quantum) * quantum for o in offsets]
        if not grid or length - grid[-1] > quantum:
            grid.append(round(length / quantum) * quantum)
        return tuple(grid)

    def _chunk(self, size: int) -> ca.Function:
        """``size`` samples in one call: law, QP, checks and plant, ``mapaccum`` over the state.

        One sample is one MX function of ``(x, t)``: the QP data, the ``conic`` solve, the answer
        clipped to the bounds (the nominal input if it is not finite), the largest scaled excess
        of the rows without their slack (``> feasibility_tol``: the QP had no answer), the
        largest slack, the largest change the filter made to the nominal input, and the plant
        over one period by CVODES. Cached per size.
        """
        chunk = self._chunks.get(size)
        if chunk is not None:
            return chunk
        m, n_s = self._m, self._n_slack
        x, t = ca.MX.sym("x", self._n), ca.MX.sym("t")
        u_nom, g, a, lba, uba, lbx, ubx = self._qp_data(x, t)
        sol = self._solver(h=ca.MX(self._H), g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
        w = sol["x"]
        finite = ca.mmin((w - w) == 0)  # 0 where any entry is NaN or infinite
        w = ca.if_else(finite, w, ca.vertcat(u_nom, ca.MX.zeros(n_s)))
        w = ca.fmin(ca.fmax(w, lbx), ubx)
        u = w[:m]
        if self._n_rows:
            hard = ca.mtimes(a[:, :m], u)
            big = 1e300
            scale = (
                1.0
                + ca.if_else(ca.fabs(lba) < big, ca.fabs(lba), 0.0)
                + ca.if_else(ca.fabs(uba) < big, ca.fabs(uba), 0.0)
            )
            excess = ca.mmax(ca.fmax(lba - hard, hard - uba) / scale)
        else:
            excess = ca.MX(0.0)
        slack = ca.mmax(w[m:]) if n_s else ca.MX(0.0)
        change = ca.mmax(ca.fabs(u - u_nom))
        x_next = self._plant((self.dt,))(x0=x, p=u)["xf"]
        step = ca.Function(
            "cbf_qp_step",
            [x, t],
            [x_next, u, u_nom, excess, slack, change],
            ["x", "t"],
            ["x_next", "u", "u_nom", "excess", "slack", "change"],
        )
        chunk = step.mapaccum("cbf_qp_run", size)
        if len(self._chunks) < 8:
            self._chunks[size] = chunk
        return chunk

    # ------------------------------------------------------------------ one sample
    def filter(self, x: Any, t: float) -> dict[str, Any]:
        """The law and one QP at state ``x`` and time ``t``: the filtered input and diagnostics.

        Parameters
        ----------
        x : array_like, shape (n,)
            Plant state.
        t : float
            Time (s).

        Returns
        -------
        dict
            ``u`` (shape (m,), the QP's answer clipped to the bounds), ``u_nominal`` (the
            tracking law's input), ``feasible`` (bool: the answer meets every row and bound
            within ``feasibility_tol``, slack excluded), ``slack`` (largest slack, 0 without),
            ``residual`` (largest row violation of the answer, slack included), ``violated``
            (labels of the rows it violates), ``status`` (the solver's return status).
        """
        x = np.asarray(x, dtype=float).reshape(-1)
        data = self._qp_data(x, t)
        u_nom, g, lba, uba, lbx, ubx = (
            np.asarray(data[i], dtype=float).reshape(-1) for i in (0, 1, 3, 4, 5, 6)
        )
        A = np.asarray(data[2], dtype=float).reshape(self._n_rows, self._n_w)
        with _quiet_c_stdout():
            sol = self._solver(h=self._H, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
        stats = self._solver.stats()
        w = np.asarray(sol["x"], dtype=float).reshape(-1)
        if not np.all(np.isfinite(w)):
            w = np.r_[u_nom, np.zeros(self._n_slack)]
        w = np.clip(w, lbx, ubx)
        rows = A @ w if self._n_rows else np.zeros(0)
        with np.errstate(invalid="ignore"):
            excess = np.maximum(lba - rows, rows - uba) if rows.size else np.zeros(0)
        scale = (
            1.0
            + np.abs(np.where(np.isfinite(lba), lba, 0.0))
            + np.abs(np.where(np.isfinite(uba), uba, 0.0))
        )
        bad = excess > self.feasibility_tol * scale
        slack = float(np.max(w[self._m :])) if self._n_slack else 0.0
        if self._n_slack:
            # Rows met only thanks to their slack: the QP without slack had no answer there.
            hard = A[:, : self._m] @ w[: self._m]
            with np.errstate(invalid="ignore"):
                hard_excess = np.maximum(lba - hard, hard - uba)
            softened = hard_excess > self.feasibility_tol * scale
        else:
            softened = bad
        return {
            "u": w[: self._m],
            "u_nominal": u_nom,
            "feasible": not bool(np.any(softened)),
            "slack": slack,
            "residual": float(np.max(excess)) if excess.size else 0.0,
            "violated": [self._row_labels[i] for i in np.flatnonzero(softened)],
            "status": str(stats.get("return_status", "")),
        }

    # ------------------------------------------------------------------ run
    def simulate(
        self,
        x0: Any,
        t_final: float,
        t0: float = 0.0,
        dt: float | None = None,
        progress: Callable[[float], Any] | None = None,
    ) -> Result:
        """Closed-loop run: one QP per sample, its input held, the plant by CVODES.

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
            ``u_nominal`` is the tracking law's input (held like ``u``), ``c_output`` and
            ``c_input`` are NaN, ``eta`` and ``sigma`` empty ``(N, 0)``; ``meta`` holds
            ``controller = "CBF-QP"``, ``qp_solver``, ``poles``, ``cbf_rate``, ``slack``,
            ``solves``, ``failures`` (samples whose QP had no answer without its slack),
            ``failure_times``, ``max_slack``, ``active_fraction`` (samples where the filter
            changed the nominal input), ``per_step_ms`` (median wall time of one sample's law
            and QP), ``wall_s`` and the sample times, states and inputs.

        Raises
        ------
        ConfigurationError
            Wrong size or non-finite start, or ``t_final <= t0``.
        SingularityError
            The start, or a state reached, lies where the flatness maps are undefined.
        InfeasibleQPError
            Without slack: the QP of a sample has no answer (time, rows, state, partial result).
        IntegrationError
            CVODES failed over a hold interval.
        """
        start = _time.perf_counter()
        n = self._n
        t0, t_final = float(t0), float(t_final)
        if not (np.isfinite(t_final) and t_final > t0):
            raise ConfigurationError(
                f"CBFQP.simulate: t_final must be finite and > t0 = {t0:g}, got {t_final}"
            )
        h = self.output_dt if dt is None else float(dt)
        if not (np.isfinite(h) and h > 0):
            raise ConfigurationError(f"CBFQP.simulate: dt must be positive, got {dt}")
        x = self.system.check_state(x0, t0, "initial state")
        n_out = grid_steps(t0, t_final, h, "CBFQP.simulate")
        times = t0 + h * np.arange(n_out + 1)
        n_samples = int(np.ceil((times[-1] - t0) / self.dt - 1e-9))
        states = np.empty((n_out + 1, n))
        states[0] = x
        run = _Run(times, states, n_samples)
        fused = abs(h - self.dt) <= 1e-9 * self.dt and n_out == n_samples
        k = 0
        while k < n_samples:
            if fused:
                try:
                    x, k = self._run_fused(run, x, k, t0, min(n_samples, k + _CHUNK))
                except RuntimeError:  # CVODES failed in the chunk: redo it one sample at a time
                    fused = False
                    continue
            else:
                x, k = self._run_loop(run, x, k, t0, min(n_samples, k + _CHUNK))
            if progress is not None:
                progress(k / n_samples)
        sample_inputs, nominal, step_ms = run.inputs, run.nominal, run.step_ms
        failure_times, max_slack, active = run.failure_times, run.max_slack, run.active
        sample_times, sample_states = run.sample_times, run.sample_states
        inputs = np.asarray(sample_inputs)
        which = np.minimum(np.floor((times - t0) / self.dt + 1e-9).astype(int), n_samples - 1)
        meta = self._meta(h, step_ms, failure_times, max_slack, active, n_samples)
        meta.update(
            sample_times=np.asarray(sample_times),
            sample_states=np.asarray(sample_states),
            sample_inputs=inputs,
        )
        result = self._result(times, states, inputs[which], np.asarray(nominal)[which], meta)
        result.meta["wall_s"] = _time.perf_counter() - start
        return result

    def _infeasible(self, run: _Run, x: np.ndarray, k: int, tk: float) -> InfeasibleQPError:
        """The error of sample ``k`` (time ``tk``, state ``x``) whose QP has no answer."""
        out = self.filter(x, tk)
        j = run.next_output
        partial = self._partial(run.times[:j], run.states[:j], run.inputs, k)
        return InfeasibleQPError(
            f"CBFQP: the safety filter's QP ({self.qp_solver}) is infeasible at "
            f"t = {tk:.4f} s: rows {out['violated']} cannot hold together with the "
            f"input bounds (residual {out['residual']:.3g}, status "
            f"{out['status']!r}) at state {np.round(x, 6).tolist()}; pass "
            "slack=True to soften them",
            time=tk,
            rows=out["violated"],
            state=x.copy(),
            partial=partial,
        )

    def _run_fused(
        self, run: _Run, x: np.ndarray, k0: int, t0: float, k1: int
    ) -> tuple[np.ndarray, int]:
        """Samples ``k0 .. k1-1`` in one call of :meth:`_chunk` (one output per sample)."""
        size = k1 - k0
        tk = t0 + self.dt * np.arange(k0, k1)
        tic = _time.perf_counter()
        with _quiet_c_stdout():
            out = self._chunk(size)(x, tk[None, :])
        per = 1e3 * (_time.perf_counter() - tic) / size
        X, U, UN, excess, slack, change = (np.asarray(v, dtype=float) for v in out)
        excess, slack, change = excess.reshape(-1), slack.reshape(-1), change.reshape(-1)
        starts = np.column_stack([x, X[:, :-1]]).T  # the state at each sample
        singular = ~np.all(np.isfinite(UN), axis=0)
        bad = (excess > self.feasibility_tol) | ~np.isfinite(excess)
        stop = size
        if np.any(singular):
            stop = int(np.argmax(singular))
        if not self.slack and np.any(bad[:stop]):
            stop = int(np.argmax(bad))
        for j in range(stop):
            run.add(tk[j], starts[j], U[:, j], UN[:, j], per, slack[j], change[j] > 1e-9)
            if bad[j]:
                run.failure_times.append(float(tk[j]))
            run.states[run.next_output] = X[:, j]
            run.next_output += 1
        if stop < size:
            xj = starts[stop]
            if singular[stop]:
                raise SingularityError(
                    f"CBFQP: the tracking law's input is not finite at t = {tk[stop]:.4f} s from "
                    f"state {np.round(xj, 6).tolist()} (a singular point of the flatness maps)"
                )
            raise self._infeasible(run, xj, k0 + stop, float(tk[stop]))
        return X[:, -1].copy(), k1

    def _run_loop(
        self, run: _Run, x: np.ndarray, k0: int, t0: float, k1: int
    ) -> tuple[np.ndarray, int]:
        """Samples ``k0 .. k1-1`` one at a time: the law and QP by :meth:`filter`, the plant by
        CVODES over the hold interval with the output times inside it."""
        times, n_out, tol = run.times, run.times.size - 1, 1e-9 * self.output_dt
        for k in range(k0, k1):
            tk = t0 + k * self.dt
            tic = _time.perf_counter()
            out = self.filter(x, tk)
            per = 1e3 * (_time.perf_counter() - tic)
            u = out["u"]
            if not np.all(np.isfinite(out["u_nominal"])):
                raise SingularityError(
                    f"CBFQP: the tracking law's input is not finite at t = {tk:.4f} s from state "
                    f"{np.round(x, 6).tolist()} (a singular point of the flatness maps)"
                )
            if not out["feasible"]:
                if not self.slack:
                    raise self._infeasible(run, x, k, tk)
                run.failure_times.append(tk)
            change = bool(np.max(np.abs(u - out["u_nominal"])) > 1e-9)
            run.add(tk, x, u, out["u_nominal"], per, out["slack"], change)
            j_next = run.next_output
            t_end = min(t0 + (k + 1) * self.dt, times[-1])
            j_hi = j_next
            while j_hi <= n_out and times[j_hi] <= t_end + tol:
                j_hi += 1
            grid = self._hold_grid(times[j_next:j_hi] - tk, t_end - tk)
            try:
                xs = np.asarray(self._plant(grid)(x0=x, p=u)["xf"], dtype=float)
            except RuntimeError as exc:
                raise IntegrationError(
                    f"CBFQP: the plant integration (CVODES) failed on [{tk:.4f}, {t_end:.4f}] s "
                    f"with the held input {np.round(u, 6).tolist()} from state "
                    f"{np.round(x, 6).tolist()}: {str(exc).strip().splitlines()[-1]}",
                    time=tk,
                    state=x.copy(),
                ) from exc
            run.states[j_next:j_hi] = xs[:, : j_hi - j_next].T
            x = xs[:, -1]
            run.next_output = j_hi
        return x, k1

    def _meta(
        self,
        h: float,
        step_ms: list[float],
        failure_times: list[float],
        max_slack: float,
        active: int,
        n_samples: int,
    ) -> dict[str, Any]:
        return {
            "system": type(self.system).__name__,
            "controller": "CBF-QP",
            "qp_solver": self.qp_solver,
            "dt": self.dt,
            "output_dt": h,
            "poles": list(self.poles),
            "bandwidth": self.bandwidth,
            "cbf_rate": self.cbf_rate,
            "slack": self.slack,
            "solves": len(step_ms),
            "failures": len(failure_times),
            "failure_times": failure_times,
            "max_slack": float(max_slack),
            "active_fraction": active / max(1, n_samples),
            "per_step_ms": float(np.median(step_ms)) if step_ms else float("nan"),
            "solve_s": float(np.sum(step_ms)) / 1e3,
            "output_names": list(self.system.outputs),
        }

    def _partial(
        self, times: np.ndarray, states: np.ndarray, inputs: list[np.ndarray], k: int
    ) -> Result | None:
        """The run up to the last output before the failing sample (``None`` before the first)."""
        if not inputs or times.size == 0:
            return None
        u = np.asarray(inputs)
        which = np.minimum(
            np.floor((times - times[0]) / self.dt + 1e-9).astype(int), len(inputs) - 1
        )
        meta = self._meta(self.output_dt, [], [times[-1]], 0.0, 0, k)
        return self._result(times, states, u[which], np.full_like(u[which], np.nan), meta)

    def _result(
        self,
        times: np.ndarray,
        states: np.ndarray,
        u: np.ndarray,
        u_nominal: np.ndarray,
        meta: dict[str, Any],
    ) -> Result:
        size = times.size
        f = self._maps.get(size)
        if f is None:
            f = self._signals.map(size)
            if len(self._maps) < 8:
                self._maps[size] = f
        y, ref, f_out, f_in, lower, upper = (
            np.asarray(v, dtype=float).T for v in f(states.T, u.T, times[None, :])
        )
        m = self._m
        if not self._boxes:
            lower, upper = np.full((size, m), np.nan), np.full((size, m), np.nan)
        return baseline_result(
            self, times, states, y, ref, u, u_nominal, f_out, f_in, lower, upper, meta
        )

    def __repr__(self) -> str:
        poles = ", ".join(f"{p:.3g}" for p in np.real(self.poles))
        return (
            f"CBFQP({type(self.system).__name__}, dt={self.dt:g}, poles=[{poles}], "
            f"cbf_rate={np.round(self.cbf_rate, 3).tolist()}, qp_solver={self.qp_solver!r}, "
            f"slack={self.slack})"
        )
