"""Deployment: a sampled-data controller with a continuous-time input, and C code generation.

Between samples the controller predicts the plant with its model: at each measurement the plant
part of the closed-loop state is reset to the measured state and the layer states (the input
layer's ``ub``, ...) are carried over, so the applied input is a continuous-time signal.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from .errors import ConfigurationError, ConstraintViolation, IntegrationError

if TYPE_CHECKING:
    from .cascade import Cascade

__all__ = ["SampledController", "generate_c"]


class SampledController:
    """A cascade run as a sampled-data controller.

    Parameters
    ----------
    cascade : Cascade
    x0 : array_like, shape (n,)
        First measured plant state.
    t0 : float
        Its time (s).
    rtol, atol : float
        CVODES tolerances of the prediction between samples.
    window : float
        Time-varying constraint parameters and barrier schedules are checked ahead over windows
        of this length (s, default 1): on creation over ``[t0, t0 + window]``, then whenever a
        prediction or update reaches past the checked horizon, over the next window. A failure
        raises :class:`~flatctl.errors.ConfigurationError` naming the time and value, up to one
        window before the controller would reach that time (each check costs a few ms, so it is
        not repeated at every sample).

    Examples
    --------
    >>> import flatctl as fc
    >>> sc = fc.load_scenario(fc.bundled_scenario("double_integrator"))
    >>> ctrl = sc.cascade.controller(sc.x0, t0=0.0)
    >>> u = ctrl.input(0.01)  # the applied input at any time after the last update
    >>> ctrl.update(sc.x0 + 1e-3, 0.01)  # a new measurement at the sample time
    >>> u.shape
    (2,)
    """

    def __init__(
        self,
        cascade: Cascade,
        x0: Any,
        t0: float = 0.0,
        rtol: float = 1e-8,
        atol: float = 1e-10,
        window: float = 1.0,
    ) -> None:
        if not (window > 0 and np.isfinite(window)):
            raise ConfigurationError(f"controller: window must be positive, got {window!r}")
        self.cascade = cascade
        loop = cascade.closed_loop
        self._loop = loop
        self._strict = loop.strict_indices()  # guard entries that must stay < 0
        self._window = float(window)
        self._checked_until = float(t0)
        self._check_ahead(float(t0) + self._window)
        x0 = cascade.system.check_state(x0, t0, "measured state")
        self._X = cascade.initial_state(x0, t0)
        self._t = float(t0)
        nX = loop.n_states
        # One integrator for any interval [t_last, t]: CVODES' time tau runs over [0, 1] and the
        # start and length are parameters (time is not a state: see Simulator._stepper). It
        # integrates the guarded vector field (ClosedLoop.guarded_rhs), so no accepted step
        # crosses a strict constraint; the plain one only names the crossing after a failure.
        Xs, tau, start, h = (
            ca.SX.sym(name, size) for name, size in (("X", nX), ("tau", 1), ("t0", 1), ("h", 1))
        )
        opts = {
            "abstol": atol,
            "reltol": rtol,
            "max_num_steps": 20000,
            "disable_internal_warnings": True,
            "show_eval_warnings": False,  # the guard's NaN is expected: CVODES retries
        }
        self._flow, self._plain_flow = (
            ca.integrator(
                f"controller_prediction{suffix}",
                "cvodes",
                {"x": Xs, "t": tau, "p": ca.vertcat(start, h), "ode": h * ode(Xs, start + h * tau)},
                0.0,
                1.0,
                opts,
            )
            for suffix, ode in (("", loop.guarded_rhs), ("_plain", loop.rhs))
        )
        X, t = ca.SX.sym("X", nX), ca.SX.sym("t")
        sig = loop.signals(X, t)
        names = loop.signals.name_out()
        self._outputs = ca.Function(
            "controller_outputs",
            [X, t],
            [sig[names.index("u")], sig[names.index("guards")]],
            ["X", "t"],
            ["u", "guards"],
        )

    @property
    def time(self) -> float:
        """Time of the last update (s)."""
        return self._t

    @property
    def state(self) -> np.ndarray:
        """Controller (layer) states at the last update, shape (q,)."""
        return self._X[self._loop.n_plant :].copy()

    def _check_ahead(self, t: float) -> None:
        """Validate the time-varying parameters from the checked horizon to past ``t``."""
        if t <= self._checked_until:
            return
        end = max(t, self._checked_until + self._window)
        self._loop.validate_time_varying(self._checked_until, end)
        self._checked_until = end

    def _predict(self, t: float) -> np.ndarray:
        if t < self._t - 1e-12:
            raise ConfigurationError(
                f"controller: time {t:g} s is before the last update at {self._t:g} s"
            )
        self._check_ahead(t)
        if t - self._t <= 0:
            return self._X.copy()
        try:
            out = self._flow(x0=self._X, p=[self._t, t - self._t])["xf"]
        except RuntimeError as exc:
            # No step could stay inside: if the plain vector field crosses a strict constraint
            # over the same interval, that is the failure to report, at t.
            self._check_crossing(t)
            raise IntegrationError(
                f"controller prediction from t = {self._t:g} s to {t:g} s failed: {exc}",
                time=self._t,
                state=self._X,
            ) from exc
        return np.asarray(out).reshape(-1)

    def _check_crossing(self, t: float) -> None:
        """Raise :class:`ConstraintViolation` if the unguarded prediction to ``t`` succeeds and
        leaves a strict constraint there."""
        try:
            out = self._plain_flow(x0=self._X, p=[self._t, t - self._t])["xf"]
        except RuntimeError:
            return
        guards = np.asarray(self._outputs(out, t)[1]).reshape(-1)
        self._check(guards, t)

    def input(self, t: float) -> np.ndarray:
        """Applied input at time ``t >= time`` (continuous in ``t``), shape (m,)."""
        X = self._predict(float(t))
        u, guards = (np.asarray(a).reshape(-1) for a in self._outputs(X, float(t)))
        self._check(guards, float(t))
        return u

    def update(self, x_measured: Any, t: float) -> None:
        """Integrate the controller state to ``t`` and take the new measurement."""
        t = float(t)
        X = self._predict(t)
        x = self.cascade.system.check_state(x_measured, t, "measured state")
        X[: self._loop.n_plant] = x
        guards = np.asarray(self._outputs(X, t)[1]).reshape(-1)
        self._check(guards, t)
        self._X, self._t = X, t

    def _check(self, guards: np.ndarray, t: float) -> None:
        for j in self._strict:
            value = guards[j]
            if not value < 0:
                kind, layer, label = self._loop.guard_labels()[j]
                raise ConstraintViolation(
                    f"controller at t = {t:.4f} s: {kind} constraint {label} of {layer} = "
                    f"{value:.4g} (must stay < 0)",
                    time=t,
                    constraint=label,
                    value=float(value),
                )


def generate_c(cascade: Cascade, path: str | Path) -> Path:
    """Write C source of the closed-loop right-hand side and of the controller (no solver inside).

    The file defines ``closed_loop(X, t) -> Xdot`` (plant and layer states),
    ``controller_rate(X, t)`` (the layer states' rates only), ``controller_input(X, t) -> u``
    and ``constraint_values(X, t)`` (values that must stay strictly negative), in CasADi's
    self-contained C with a header.

    Returns
    -------
    Path
        The ``.c`` file written (a ``.h`` beside it).
    """
    path = Path(path)
    if path.suffix != ".c":
        path = path.with_suffix(".c")
    loop = cascade.closed_loop
    nX, n = loop.n_states, loop.n_plant
    X, t = ca.SX.sym("X", nX), ca.SX.sym("t")
    sig = loop.signals(X, t)
    names = loop.signals.name_out()
    rhs = loop.rhs(X, t)
    functions = [
        ca.Function("closed_loop", [X, t], [rhs], ["X", "t"], ["Xdot"]),
        ca.Function("controller_rate", [X, t], [rhs[n:]], ["X", "t"], ["rate"]),
        ca.Function("controller_input", [X, t], [sig[names.index("u")]], ["X", "t"], ["u"]),
        ca.Function(
            "constraint_values", [X, t], [sig[names.index("guards")]], ["X", "t"], ["values"]
        ),
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    gen = ca.CodeGenerator(path.name, {"with_header": True})
    for f in functions:
        gen.add(f)
    gen.generate(str(path.parent) + "/")
    return path
