"""Deployment: a sampled-data controller with a continuous-time input, and C code generation.

Between samples the controller predicts the plant with its model: at each measurement the plant
part of the closed-loop state is reset to the measured state and the layer states (the input
layer's ``ub``, ...) are carried over, so the applied input is a continuous-time signal.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ..engine.compiled import compile_functions, use_compiled_for
from ..engine.dopri5 import Dopri5
from ..engine.integrator import (
    METHODS,
    RUN_DEFAULTS,
    IntegratorOptions,
    MethodFallbackWarning,
    resolve_method,
)
from ..engine.loop_functions import (
    dae_function,
    loop_functions,
    outputs_function,
    rhs_function,
)
from ..engine.preflight import start_state
from ..errors import ConfigurationError, ConstraintViolation, IntegrationError
from ..model.jit import Buffered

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
        Tolerances of the adaptive prediction between samples (CVODES, dopri5).
    window : float
        Time-varying constraint parameters and barrier schedules are checked ahead over windows
        of this length (s, default 1): on creation over ``[t0, t0 + window]``, then whenever a
        prediction or update reaches past the checked horizon, over the next window. A failure
        raises :class:`~flatctl.errors.ConfigurationError` naming the time and value, up to one
        window before the controller would reach that time (each check costs a few ms, so it is
        not repeated at every sample).
    jit : bool, optional
        The prediction's vector field, Jacobian and outputs from the compiled library of the
        closed loop (:mod:`flatctl.engine.compiled`); default where a C compiler exists. Either way
        one
        integrator call per prediction, no Python per integration step.
    method : {"auto", "cvodes", "rk4", "dopri5"}
        The prediction: ``"auto"`` (default) is dopri5 on the compiled path (an interval it
        fails on is predicted by CVODES, with a
        :class:`~flatctl.engine.integrator.MethodFallbackWarning`) and CVODES on the virtual
        machine; CVODES (adaptive, guarded), fixed-step RK4 with steps of at
        most ``max_step``, the algorithm of the exported C controller
        (:mod:`flatctl.deploy.export`), with which it agrees to rounding (a fixed step must be
        short enough for the barrier laws: see the exported header), or the compiled
        Dormand-Prince 5(4) driver (:mod:`flatctl.engine.dopri5`: adaptive, guarded, ``rtol``
        and ``atol``; needs a C compiler).
    max_step : float
        Largest RK4 step (s), with ``method="rk4"``.

    Raises
    ------
    InfeasibleStartError
        The first measured state is on or outside a constraint.
    SingularityError
        The flatness maps are singular at the first measured state, or the closed loop's law is
        not defined there (a layer's ``M`` singular), as :func:`flatctl.simulate` refuses such a
        start (:func:`flatctl.engine.preflight.start_state`, with the cause named).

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
        cascade: Any,
        x0: Any,
        t0: float = 0.0,
        rtol: float = RUN_DEFAULTS.rtol,
        atol: float = RUN_DEFAULTS.atol,
        window: float = 1.0,
        jit: bool | None = RUN_DEFAULTS.jit,
        method: str = RUN_DEFAULTS.method,
        max_step: float = 5e-4,
    ) -> None:
        if method not in METHODS:
            raise ConfigurationError(f"controller: method must be one of {METHODS}, got {method!r}")
        if not (max_step > 0 and np.isfinite(max_step)):
            raise ConfigurationError(f"controller: max_step must be positive, got {max_step!r}")
        self.method, self.max_step = method, float(max_step)
        if not (window > 0 and np.isfinite(window)):
            raise ConfigurationError(f"controller: window must be positive, got {window!r}")
        t0 = float(t0)
        if not np.isfinite(t0):
            raise ConfigurationError(f"controller: t0 must be finite, got {t0!r}")
        self.cascade = cascade
        self._window = float(window)
        self._tolerances = IntegratorOptions(rtol, atol)
        self._options = self._tolerances.cvodes()
        self.compiled = use_compiled_for(method, jit, "controller", "the controller's prediction")
        self.method = resolve_method(method, self.compiled)
        self._auto = method == "auto"  # a failed dopri5 prediction is then redone by CVODES
        self._start(x0, t0)

    def _start(self, x0: Any, t0: float) -> None:
        """Build the prediction from the cascade's current closed loop and start at ``(x0, t0)``
        as a new controller would."""
        cascade = self.cascade
        loop = cascade.closed_loop
        loop.validate_time_varying(t0, t0 + self._window)  # the first window, checked ahead
        x0 = cascade.system.check_state(x0, t0, "measured state")
        # before the start: it compiles it too (the dopri5 driver is in the library)
        functions = loop_functions(loop, self.compiled)
        outputs = Buffered(functions.outputs, (0, 1), (0, 1, 2))
        # the start checked as simulate checks it (inside every guard, the law defined), before
        # anything of the controller is replaced: a refused restart leaves it as it was
        X0 = start_state(
            cascade,
            loop,
            x0,
            t0,
            lambda X, t: outputs(X, t)[1:],
            Buffered(functions.rhs, (0, 1), (0,)),
            "controller: ",
        )
        self._loop = loop
        self._strict = np.asarray(loop.strict_indices(), dtype=int)  # must stay < 0
        self._checked_until = t0 + self._window
        self._X, self._t, self._outputs = X0, t0, outputs
        options = self._options
        # One integrator for any interval [t_last, t]: CVODES' time tau runs over [0, 1] and the
        # start and length are parameters (loop_functions.dae_function). It integrates the
        # guarded vector field, so no accepted step crosses a strict constraint; the plain one
        # only names the crossing after a failure.
        flow = ca.integrator("controller_prediction", "cvodes", functions.ode, 0.0, 1.0, options)
        plain = ca.integrator(
            "controller_prediction_plain", "cvodes", dae_function(loop, False), 0.0, 1.0, options
        )
        self._flow, self._plain_flow = (
            Buffered(f, (f.index_in("x0"), f.index_in("p")), (f.index_out("xf"),))
            for f in (flow, plain)
        )
        # dopri5: the loop library's driver over [t_last, t] as one output interval, and the
        # whole update (prediction, measurement, outputs and their checks) as one C call.
        self._dopri5 = (
            Dopri5(
                functions.library,
                loop.n_states,
                1,
                1.0,
                self._tolerances,
                constants=functions.constants,
            )
            if self.method == "dopri5"
            else None
        )
        sizes = [functions.outputs.numel_out(i) for i in range(3)]
        self._sizes = (loop.n_plant, *sizes)
        self._rhs = functions.rhs
        self._rolls: dict[int, tuple[Buffered, Buffered]] = {}
        self._n = loop.n_plant
        self._system = cascade.system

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
        if not self._ahead(t):
            return self._X.copy()
        if self.method == "rk4":
            return self._rk4(t)
        if self.method == "dopri5":
            return self._adaptive(t)
        return self._cvodes(t)

    def _adaptive(self, t: float) -> np.ndarray:
        """dopri5 from the last update to ``t`` (see :meth:`_dopri5_call`)."""
        return self._dopri5_call(t, None)[0].copy()

    def _dopri5_call(self, t: float, x: np.ndarray | None) -> list[Any]:
        """dopri5 from the last update to ``t`` on the guarded field, restarted at every sample
        (its first step estimated afresh, two field evaluations), and the outputs after it, in
        one C call (:meth:`flatctl.engine.dopri5.Dopri5.update`); with a measurement ``x``,
        the update's outputs. ``[X, u, guards, regular, ok]``, views into the driver's
        workspace (the next call overwrites them)."""
        stepper = self._dopri5
        assert stepper is not None
        try:
            return list(stepper.update(self._X, self._t, t - self._t, x, self._sizes))
        except RuntimeError as exc:
            if self._auto:  # the default method: this interval by CVODES (its errors if any)
                warnings.warn(
                    f"controller: dopri5 (the default method, compiled) failed from t = "
                    f"{self._t:g} s to {t:g} s ({exc}); this interval is predicted by CVODES",
                    MethodFallbackWarning,
                    stacklevel=3,
                )
                X = self._cvodes(t)
                if x is not None:
                    X[: self._n] = x
                u, guards, regular = self._outputs(X, np.array([t]))
                return [X, u.reshape(-1), guards.reshape(-1), regular.reshape(-1), False]
            self._check_crossing(t)
            raise IntegrationError(
                f"controller prediction from t = {self._t:g} s to {t:g} s failed: {exc}",
                time=self._t,
                state=self._X,
            ) from exc

    def _ahead(self, t: float) -> bool:
        """Check a prediction's end time ``t`` (and the parameters up to it); False when it is
        the last update's time (nothing to integrate)."""
        if not np.isfinite(t):
            raise ConfigurationError(f"controller: time must be finite, got {t!r}")
        if t < self._t - 1e-12:
            raise ConfigurationError(
                f"controller: time {t:g} s is before the last update at {self._t:g} s"
            )
        if t > self._checked_until:
            self._check_ahead(t)
        return t - self._t > 0

    def _cvodes(self, t: float) -> np.ndarray:
        """CVODES from the last update to ``t``: one integrator call, restarted at every sample.

        A restart is required, not an overhead to remove: each update replaces the plant part
        of the state by the measurement, a jump that invalidates the multistep history (the
        Nordsieck array of past derivatives) a continued BDF or Adams solve would carry on with.
        """
        try:
            (out,) = self._flow(self._X, np.array([self._t, t - self._t]))
        except RuntimeError as exc:
            # No step could stay inside: if the plain vector field crosses a strict constraint
            # over the same interval, that is the failure to report, at t.
            self._check_crossing(t)
            raise IntegrationError(
                f"controller prediction from t = {self._t:g} s to {t:g} s failed: {exc}",
                time=self._t,
                state=self._X,
            ) from exc
        return out.reshape(-1)

    def _rk4_functions(self, n: int) -> tuple[Buffered, Buffered]:
        """The RK4 prediction over ``n`` equal steps and the whole update, each one call:
        ``(X, p) -> (X_pred, u, guards, regular, ok)`` at the predicted state and
        ``(X, p, x) -> (X_new, u, guards, regular, ok)`` with the plant part replaced by the
        measurement ``x``; ``p = (t_last, h)``; ``ok`` is 1 when the new state is finite, the
        flatness maps regular and every strict guard < 0 (else Python names what failed).
        Compiled (with ``jit``) into one C library per ``n`` (cached on disk,
        :mod:`flatctl.engine.compiled`): the steps are a C loop."""
        if n in self._rolls:
            return self._rolls[n]
        loop, nX, n_plant = self._loop, self._loop.n_states, self._loop.n_plant
        rhs = rhs_function(loop) if self.compiled else self._rhs
        outputs = outputs_function(loop) if self.compiled else self._outputs.f
        Xt, h = ca.MX.sym("Xt", nX + 1), ca.MX.sym("h")
        X, tk = Xt[:nX], Xt[nX]
        k1 = rhs(X, tk)
        k2 = rhs(X + h / 2 * k1, tk + h / 2)
        k3 = rhs(X + h / 2 * k2, tk + h / 2)
        k4 = rhs(X + h * k3, tk + h)
        step = ca.Function(
            "rk4_step", [Xt, h], [ca.vertcat(X + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), tk + h)]
        )
        x0, p, x = ca.MX.sym("x0", nX), ca.MX.sym("p", 2), ca.MX.sym("x", n_plant)
        roll = step.mapaccum(f"rk4_prediction_{n}", n, [0], [0])
        ends = roll(ca.vertcat(x0, p[0]), p[1])[:, -1]
        predicted, t_end = ends[:nX], ends[nX]
        measured = ca.vertcat(x, predicted[n_plant:])
        names = ["u", "guards", "regular", "ok"]
        strict = loop.strict_indices()

        def signals(X: ca.MX) -> list[ca.MX]:
            """The outputs at ``X`` and ``ok``: 1 when ``X`` is finite, the flatness maps
            regular and every strict guard < 0 (the common case: one flag for Python to read)."""
            u, guards, regular = outputs(X, t_end)
            checks = [ca.fabs(X) < ca.inf, regular > 0]
            if strict:
                checks.append(guards[strict] < 0)
            ok = ca.mmin(ca.vertcat(*[ca.vec(c) for c in checks]))
            return [u, guards, regular, ok]

        predict = ca.Function(
            f"controller_rk4_predict_{n}",
            [x0, p],
            [predicted, *signals(predicted)],
            ["X", "p"],
            ["X_next", *names],
        )
        update = ca.Function(
            f"controller_rk4_update_{n}",
            [x0, p, x],
            [measured, *signals(measured)],
            ["X", "p", "x"],
            ["X_next", *names],
        )
        if self.compiled:
            library = compile_functions([predict, update], "flatctl_controller")
            predict, update = library[predict.name()], library[update.name()]
        self._rolls[n] = (
            Buffered(predict, (0, 1), (0, 1, 2, 3, 4)),
            Buffered(update, (0, 1, 2), (0, 1, 2, 3, 4)),
        )
        return self._rolls[n]

    def _rk4_call(self, t: float, x: np.ndarray | None) -> list[np.ndarray]:
        """RK4 from the last update to ``t``: ``n = ceil(span / max_step)`` equal steps, as the
        exported C controller takes them, and the outputs after it (one buffered call, no
        Python per step); with a measurement ``x``, the update's outputs."""
        span = t - self._t
        n = max(1, int(np.ceil(span / self.max_step - 1e-9)))
        predict, update = self._rk4_functions(n)
        p = np.array([self._t, span / n])
        outs = predict(self._X, p) if x is None else update(self._X, p, x)
        X = outs[0].reshape(-1)
        if outs[4].item() > 0:  # finite, regular and strictly inside: nothing more to check
            return [X, *outs[1:]]
        if not np.all(np.isfinite(X)):
            raise IntegrationError(
                f"controller RK4 prediction from t = {self._t:g} s to {t:g} s is not finite",
                time=self._t,
                state=self._X,
            )
        return [X, *outs[1:]]

    def _rk4(self, t: float) -> np.ndarray:
        """The RK4 prediction to ``t`` (see :meth:`_rk4_call`)."""
        return self._rk4_call(t, None)[0]

    def _check_crossing(self, t: float) -> None:
        """Raise :class:`ConstraintViolation` if the unguarded prediction to ``t`` succeeds and
        leaves a strict constraint there."""
        try:
            (out,) = self._plain_flow(self._X, np.array([self._t, t - self._t]))
        except RuntimeError:
            return
        _, guards, _ = self._outputs(out.reshape(-1), np.array([t]))
        self._check(guards.reshape(-1), t)

    def input(self, t: float) -> np.ndarray:
        """Applied input at time ``t >= time`` (continuous in ``t``), shape (m,).

        Raises
        ------
        ConfigurationError
            ``t`` before the last update or not finite.
        ConstraintViolation
            A strict constraint is not strictly negative at ``t``.
        """
        t = float(t)
        if self.method == "rk4" and self._ahead(t):
            _, u, guards, _, ok = self._rk4_call(t, None)
            if ok.item() > 0:
                return u.reshape(-1)
        elif self.method == "dopri5" and self._ahead(t):
            _, u, guards, _, good = self._dopri5_call(t, None)
            if good:
                return u.copy()
        else:
            X = self._predict(t)
            u, guards, _ = self._outputs(X, np.array([t]))
        self._check(guards.reshape(-1), t)
        return u.reshape(-1)

    def update(self, x_measured: Any, t: float) -> None:
        """Integrate the controller state to ``t`` and take the new measurement.

        A parameter of the cascade (plant, layers, constraints, ...) reassigned since the last
        update takes effect here: the prediction up to ``t`` uses the old parameters, then the
        controller restarts on the rebuilt closed loop as ``cascade.controller(x_measured, t)``
        would (its layer states initialised afresh from the measurement).

        Raises
        ------
        ConfigurationError
            ``t`` before the last update or not finite; a measurement of the wrong size or with
            a non-finite entry (the controller state is left as it was).
        ConstraintViolation
            The measured state violates a strict constraint.
        InfeasibleStartError, SingularityError
            At a restart (a parameter reassigned), the measurement is refused as a new
            controller's first one would be; the controller is left as it was.
        """
        t = float(t)
        x = np.asarray(x_measured, dtype=float).reshape(-1)
        if x.size != self._n or not np.all(np.isfinite(x)):
            # The full check names the wrong size or the non-finite entries.
            self._system.check_state(x, t, "measured state")
        if self.cascade.closed_loop is not self._loop:
            # A parameter was reassigned: predict with the old parameters (the time checks),
            # then restart on the rebuilt loop, as a new controller made at this measurement
            # would (its layer states initialised afresh).
            self._predict(t)
            self._start(x, t)
            return
        if self.method == "rk4" and self._ahead(t):  # prediction and outputs in one call
            X, _, guards, regular, ok = self._rk4_call(t, x)
            if ok.item() > 0:  # the common case: the C call checked everything
                self._X, self._t = X, t
                return
        elif self.method == "dopri5" and self._ahead(t):  # the same, one C call
            X, _, guards, regular, good = self._dopri5_call(t, x)
            X = X.copy()  # the rest are views into the driver's workspace, read at once
            if good:
                self._X, self._t = X, t
                return
        else:
            X = self._predict(t)
            X[: self._n] = x
            _, guards, regular = self._outputs(X, np.array([t]))
        if regular.size and not np.all(regular > 0):
            self._system.check_state(x, t, "measured state")  # raises SingularityError
        self._check(guards.reshape(-1), t)
        self._X, self._t = X, t

    def _check(self, guards: np.ndarray, t: float) -> None:
        if not self._strict.size:
            return
        values = guards[self._strict]
        if np.all(values < 0):
            return
        j = int(self._strict[int(np.argmax(~(values < 0)))])
        value = guards[j]
        kind, layer, label = self._loop.guard_labels()[j]
        raise ConstraintViolation(
            f"controller at t = {t:.4f} s: {kind} constraint {label} of {layer} = "
            f"{value:.4g} (must stay < 0)",
            time=t,
            constraint=label,
            value=float(value),
        )


def generate_c(cascade: Any, path: str | Path) -> Path:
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
