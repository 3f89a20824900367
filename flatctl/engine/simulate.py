"""Closed-loop simulation: the vector field built once, integrated by CVODES or fixed-step RK4.

Strict feasibility is checked at every output sample (and every RK4 step): the barrier law stays
finite and flips sign past a boundary (theory §1), so without this check a trajectory could leave
the feasible set silently.
"""

from __future__ import annotations

import atexit
import os
import re
import sys
import tempfile
import time as _time
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from ..errors import (
    ConfigurationError,
    ConstraintViolation,
    InfeasibleStartError,
    IntegrationError,
    SingularityError,
)
from ..model.fields import ConstraintField
from ..model.jit import Buffered
from .cascade import Cascade, ClosedLoop
from .checks import check_cascade, warn_findings
from .compiled import use_compiled
from .integrator import RUN_DEFAULTS, IntegratorOptions
from .loop_functions import dae_function, is_diagnostic, loop_functions
from .result import Deferred, Result, grid_steps
from .rk4 import rk4_step

__all__ = ["Simulator", "simulate"]

_VERIFIED: set[type] = set()  # plant classes whose flatness maps were verified in this process

_CVODES_CAUSES = {
    "CV_TOO_MUCH_WORK": "too many internal steps: the closed loop is very stiff here; typically a "
    "barrier that is already sharp (large c) as the trajectory first meets a constraint drives the "
    "nominal input to 1e4-1e6 and the input layer loses authority. Lower c0 or rate, cap c with "
    "c_max, raise the input gain, or use RelaxedLogBarrier",
    "CV_CONV_FAILURE": "Newton iteration failures: the vector field is nearly singular (close to a "
    "flatness singularity or a constraint boundary)",
    "CV_ERR_FAILURE": "repeated error-test failures: the solution varies too fast (a boundary or a "
    "singularity is being approached)",
    "CV_TOO_CLOSE": "the output interval is too short",
    "CV_RHSFUNC_FAIL": "the right-hand side failed (a NaN: a state left the domain of the maps)",
    "CV_REPTD_RHSFUNC_ERR": "the right-hand side repeatedly returned NaN or Inf",
}


@dataclass
class _Grid:
    times: np.ndarray
    chunk: int


class Simulator:
    """Integrates a cascade's closed loop; built once per (method, step, tolerances) and reused.

    Parameters
    ----------
    cascade : Cascade
    method : {"cvodes", "rk4"}
    dt : float, optional
        RK4 step (s); default 1e-3. For CVODES, the output sample spacing (default 1e-3, 1 kHz).
    rtol, atol : float
        CVODES tolerances.
    max_num_steps : int
        CVODES step budget per output chunk.
    multistep : {"bdf", "adams"}
        CVODES' multistep family (:class:`~flatctl.engine.integrator.IntegratorOptions`).
    chunk : float
        After a failure the run is repeated in chunks of this length (s), so the partial result
        keeps everything up to the chunk that fails.
    rk4_refine : int
        RK4: the most times a step that would leave a strict set is halved (default 10, i.e.
        down to ``dt / 1024``; 0: plain fixed steps; :func:`flatctl.engine.rk4.rk4_step`).
    jit : bool, optional
        Run the closed loop compiled: its vector field, Jacobian and signal functions generated
        as C, compiled at ``-O3`` and cached on disk under a hash of the source
        (:mod:`flatctl.engine.compiled`; a rerun in a new process compiles nothing). ``None``
        (default): compiled where a C compiler exists, else CasADi's virtual machine with a
        :class:`~flatctl.engine.compiled.CompilerMissingWarning`; ``False``: the virtual machine.
    """

    def __init__(
        self,
        cascade: Cascade,
        method: str = RUN_DEFAULTS.method,
        dt: float | None = None,
        rtol: float = RUN_DEFAULTS.rtol,
        atol: float = RUN_DEFAULTS.atol,
        max_num_steps: int = RUN_DEFAULTS.max_num_steps,
        chunk: float = 0.1,
        jit: bool | None = RUN_DEFAULTS.jit,
        rk4_refine: int = RUN_DEFAULTS.rk4_refine,
        multistep: str = RUN_DEFAULTS.multistep,
    ) -> None:
        if method not in ("cvodes", "rk4"):
            raise ConfigurationError(f"simulate: method must be 'cvodes' or 'rk4', got {method!r}")
        self.cascade, self.method = cascade, method
        self.dt = RUN_DEFAULTS.dt if dt is None else float(dt)
        if not (self.dt > 0 and np.isfinite(self.dt)):
            raise ConfigurationError(f"simulate: dt must be positive, got {dt}")
        self.options = IntegratorOptions(rtol, atol, max_num_steps, multistep)
        self.rtol, self.atol, self.max_num_steps = float(rtol), float(atol), int(max_num_steps)
        self.chunk_steps = max(1, round(chunk / self.dt))
        if not (isinstance(rk4_refine, int | np.integer) and 0 <= rk4_refine <= 30):
            raise ConfigurationError(
                f"simulate: rk4_refine must be an integer in 0..30, got {rk4_refine!r}"
            )
        self.rk4_refine = int(rk4_refine)
        self.loop: ClosedLoop = cascade.closed_loop
        self.compiled = use_compiled(jit)
        self.jit = self.compiled
        self.functions = loop_functions(self.loop, self.compiled)
        self._steppers: dict[tuple[int, bool], Buffered] = {}
        self._maps: dict[int, ca.Function] = {}
        self._validated: set[tuple[float, float]] = set()
        self.counts = {"steps": 0, "rhs": 0, "jacobians": 0}  # of the last run

    # ------------------------------------------------------------ integrators
    def _stepper(self, n_steps: int, guarded: bool = True) -> Buffered:
        """States at ``t0 + dt, ..., t0 + n dt`` from ``(X0, t0)``: a buffered call
        ``(X0, p) -> xf``, ``xf`` of shape (nX, n) (``p = (t0, 1)`` for CVODES, ``t0`` for RK4).

        CVODES integrates the guarded vector field (:meth:`ClosedLoop.guarded_rhs`) unless
        ``guarded`` is False (used only to name the constraint a failed run would cross), in one
        call over the whole output grid; compiled, the field and its Jacobian are the cached C
        library's (:mod:`flatctl.engine.loop_functions`)."""
        if (n_steps, guarded) in self._steppers:
            return self._steppers[(n_steps, guarded)]
        nX, h = self.loop.n_states, self.dt
        if self.method == "cvodes":
            grid = [h * (i + 1) for i in range(n_steps)]
            # The guarded field and its Jacobian come from the loop's functions (compiled or
            # not); the plain one, used only after a failure, always from the virtual machine.
            dae = self.functions.ode if guarded else dae_function(self.loop, guarded=False)
            flow = ca.integrator(
                "closed_loop_cvodes", "cvodes", dae, 0.0, grid, self.options.cvodes()
            )
            stepper = Buffered(
                flow, (flow.index_in("x0"), flow.index_in("p")), (flow.index_out("xf"),)
            )
        else:
            functions = self.functions
            step = rk4_step(functions.rhs_margin, nX, h, self.rk4_refine)
            roll = step.mapaccum("rk4_roll", n_steps)
            x0, p = ca.MX.sym("x0", nX), ca.MX.sym("p")
            start = ca.vertcat(x0, p, *functions.rhs_margin(x0, p))
            f = ca.Function("closed_loop_rk4", [x0, p], [roll(start)[:nX, :]])
            stepper = Buffered(f, (0, 1), (0,))
        self._steppers[(n_steps, guarded)] = stepper
        return stepper

    def _advance(
        self,
        X0: np.ndarray,
        t0: float,
        n_steps: int,
        guarded: bool = True,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """States at ``t0 + dt, ..., t0 + n dt``, shape (nX, n); RuntimeError on a failure.

        ``out``: a C-contiguous array of shape (n, nX) the states are written into (the result
        is its transpose). The integrator's counts are added to :attr:`counts`. SUNDIALS prints
        its own failure text on the C stderr; it is captured and put into the RuntimeError's
        message instead (with times shifted from the chunk's clock to the run's).
        """
        stepper = self._stepper(n_steps, guarded)
        p = np.array([t0, 1.0]) if self.method == "cvodes" else np.array([t0])
        with _CapturedStderr() as captured:
            try:
                (result,) = stepper(X0, p, out=None if out is None else [out])
            except RuntimeError as exc:
                said = captured.text()
                self._count(stepper, n_steps)
                raise RuntimeError(
                    f"{exc}\nCVODES: {_shift_times(said, t0)}" if said else str(exc)
                ) from exc
        self._count(stepper, n_steps)
        return result.T

    def _count(self, stepper: Buffered, n_steps: int) -> None:
        """Add one integrator call's steps, field and Jacobian evaluations to :attr:`counts`."""
        if self.method == "cvodes":
            stats = stepper.stats()
            done = (stats.get("nsteps", 0), stats.get("nfevals", 0), stats.get("nlinsetups", 0))
        else:  # RK4: fixed steps (refined halvings not counted), 4 stages each
            done = (n_steps, 4 * n_steps, 0)
        for key, value in zip(("steps", "rhs", "jacobians"), done, strict=True):
            self.counts[key] += int(value)

    # ------------------------------------------------------------ run
    def run(self, x0: Any, t_final: float, t0: float = 0.0, progress: Any = None) -> Result:
        """Simulate from plant state ``x0`` at ``t0`` to ``t_final`` (s); see :func:`simulate`."""
        cascade, loop = self.cascade, self.loop
        t0, t_final = float(t0), float(t_final)
        if not (np.isfinite(t_final) and t_final > t0):
            raise ConfigurationError(
                f"simulate: t_final must be finite and > t0 = {t0:g}, got {t_final}"
            )
        n_total = grid_steps(t0, t_final, self.dt, "simulate")
        x0 = cascade.system.check_state(x0, t0, "initial state")
        self._validate_constraints(t0, t_final)
        # Output constraints and regularity first: they depend on the plant state alone, and the
        # input layer's initial state is undefined on an output boundary.
        self._check_start(
            np.r_[x0, np.zeros(loop.n_states - loop.n_plant)], t0, kinds=("output", "state")
        )
        start = _time.perf_counter()
        X0 = cascade._initial_state(loop, x0, t0)
        init_s = _time.perf_counter() - start
        if not np.all(np.isfinite(X0)):
            raise InfeasibleStartError(
                f"the controller's initial state at t = {t0:g} s is not finite: {X0.tolist()}"
            )
        self._check_start(X0, t0)
        self.counts = {"steps": 0, "rhs": 0, "jacobians": 0}
        states, failure = self._integrate(X0, t0, n_total, progress)
        times = t0 + self.dt * np.arange(states.shape[0])
        integrate_s = _time.perf_counter() - start
        result = self._result(times, states, integrate_s)
        self._check_run(result)
        result.meta["init_s"] = init_s
        result.meta["integrator"] = dict(self.counts)
        result.meta["total_s"] = _time.perf_counter() - start
        if failure is not None:
            tf, Xf, message, t_good = failure
            raise IntegrationError(
                _integration_message(self.method, tf, Xf, message, loop, t_good),
                time=tf,
                state=np.asarray(Xf),
                partial=result,
            )
        return result

    def _integrate(
        self, X0: np.ndarray, t0: float, n_total: int, progress: Any
    ) -> tuple[np.ndarray, Any]:
        """The states at every sample, shape (N, nX), and the failure (or None): all samples in
        one integrator call, written in place; after a failure, again in chunks up to it."""
        if progress is None:
            states = np.empty((n_total + 1, self.loop.n_states))
            states[0] = X0
            try:
                self._advance(X0, t0, n_total, out=states[1:])
                if np.isfinite(states).all():
                    return states, None
            except RuntimeError:
                pass
        blocks = [np.asarray(X0)[:, None]]
        done, X, failure = 0, X0, None
        while done < n_total:
            n = min(self.chunk_steps, n_total - done)
            tc = t0 + done * self.dt
            try:
                chunk = self._advance(X, tc, n)
            except RuntimeError as exc:
                # Keep every sample up to the failing one; if one step of the unguarded vector
                # field from there crosses a strict guard, no step could stay inside (the law has
                # lost authority): that sample is kept, and the run's check names the constraint.
                good, X, tc = self._sample_by_sample(X, tc, n)
                blocks.extend(good)
                crossing = self._unguarded_step(X, tc) if self.method == "cvodes" else None
                if crossing is not None:
                    blocks.append(crossing)
                said = re.search(r"CVODES: at t = ([-+0-9.eE]+) s", str(exc))
                failure = (float(said.group(1)) if said else tc, X, str(exc), tc)
                break
            finite = np.all(np.isfinite(chunk), axis=0)
            if not np.all(finite):
                bad = int(np.argmin(finite))
                blocks.append(chunk[:, :bad])
                last_good = chunk[:, bad - 1] if bad else X
                failure = (
                    tc + (bad + 1) * self.dt,
                    last_good,
                    "the state became NaN or Inf",
                    tc + bad * self.dt,
                )
                break
            blocks.append(chunk)
            X = chunk[:, -1]
            done += n
            if progress is not None:
                progress(done / n_total)
        return np.hstack(blocks).T, failure

    def _unguarded_step(self, X: np.ndarray, t: float) -> np.ndarray | None:
        """The state one sample after ``(X, t)`` under the plain (unguarded) vector field, shape
        (nX, 1), if that step succeeds and leaves a strict guard; else None."""
        try:
            after = self._advance(X, t, 1, guarded=False)
        except RuntimeError:
            return None
        guards = np.asarray(
            self.loop.signals.call({"X": after[:, -1], "t": t + self.dt})["guards"], float
        ).reshape(-1)
        strict = self.loop.strict_indices()
        return after if strict and not np.all(guards[strict] < 0) else None

    def _sample_by_sample(
        self, X: np.ndarray, tc: float, n: int
    ) -> tuple[list[np.ndarray], np.ndarray, float]:
        """Advance one sample at a time from ``(X, tc)`` until a step fails (at most ``n``): the
        samples that succeeded, the last good state and its time."""
        good = []
        for _ in range(n):
            try:
                step = self._advance(X, tc, 1)
            except RuntimeError:
                break
            good.append(step)
            X, tc = step[:, -1], tc + self.dt
        return good, X, tc

    def _validate_constraints(self, t0: float, t_final: float) -> None:
        """Let constraints with time-varying parameters check themselves over the run (crossed
        bounds, a radius that turns negative) before anything is integrated."""
        if (t0, t_final) in self._validated:  # constraints are immutable: once per interval
            return
        self.loop.validate_time_varying(t0, t_final)
        self._validated.add((t0, t_final))

    def _signals_map(self, n: int, group: str) -> tuple[Buffered, dict[str, tuple[int, int]]]:
        """One ``group`` of signals stacked in one output and mapped over ``n`` samples (cached
        per ``n``), with each signal's (offset, size) in the stack.

        ``"checks"``: what the feasibility checks and the tracking metrics need, evaluated for
        every run. ``"diagnostics"``: the nominal input and the layers' gradient stacks, evaluated
        when a Result first reads them (they cost as much again).
        """
        key = ("signals", group, n)
        if key not in self._maps:
            f, offsets = self.functions.signals[group]
            self._maps[key] = (Buffered(f.map(n), (0, 1), (0,)), offsets)
        return self._maps[key]

    def _evaluate_signals(
        self, times: np.ndarray, states: np.ndarray, group: str = "checks"
    ) -> dict[str, np.ndarray]:
        f, offsets = self._signals_map(times.size, group)
        (stacked,) = f(states, times)
        return {name: stacked[:, a : a + size] for name, (a, size) in offsets.items()}

    def _check_start(
        self, X0: np.ndarray, t0: float, kinds: tuple[str, ...] = ("output", "input", "state")
    ) -> None:
        if not self.loop.guards:
            return
        # The compiled (or virtual-machine) outputs function, through its buffer: one C call.
        if "outputs" not in self._maps:
            self._maps["outputs"] = Buffered(self.functions.outputs, (0, 1), (1,))
        (g,) = self._maps["outputs"](np.asarray(X0, float), np.array([t0]))
        g = g.reshape(-1)
        if np.all(g < 0):
            return
        labels = self.loop.guard_labels()
        for i, value in enumerate(g):
            if labels[i][0] in kinds and not value < 0:
                kind, layer, label = labels[i]
                raise InfeasibleStartError(
                    f"the start is outside the {kind} constraint {label} of {layer} at "
                    f"t = {t0:g} s: value {value:.6g} must be < 0 "
                    f"(x0 = {np.round(X0[: self.loop.n_plant], 6).tolist()})"
                )

    def _result(self, times: np.ndarray, states: np.ndarray, integrate_s: float) -> Result:
        loop, cascade = self.loop, self.cascade
        sig = self._evaluate_signals(times, states)
        n, m = loop.n_plant, cascade.system.n_inputs
        outs, ins = loop.layers_of("output"), loop.layers_of("input")
        diagnostics: dict[str, np.ndarray] = {}

        def later(name: str) -> Deferred:
            """The diagnostics group evaluated once, when the Result first reads ``name``."""

            def value() -> np.ndarray:
                if not diagnostics:
                    diagnostics.update(self._evaluate_signals(times, states, "diagnostics"))
                return diagnostics[name]

            return Deferred(value, name)

        signals = {
            name: later(name) if is_diagnostic(loop, name) else sig[name]
            for name in loop.monitor_names
        }

        def first(layers: list, key: str, width: int) -> Any:
            """``key`` of the first of ``layers`` that reports it, else NaN of ``width``."""
            for layer in layers:
                if f"{layer.name}.{key}" in signals:
                    return signals[f"{layer.name}.{key}"]
            return np.full((times.size, width), np.nan) if width else np.zeros((times.size, 0))

        def guard_values(kind: str) -> tuple[np.ndarray, list[str]]:
            """Values and labels of every layer's guards of ``kind`` (user layers included)."""
            rows, labels, offset = [], [], 0
            for g in loop.guards:
                size = len(g.labels)
                if g.kind == kind:
                    rows.append(sig["guards"][:, offset : offset + size])
                    labels.extend(g.labels)
                offset += size
            values = np.hstack(rows) if rows else np.zeros((times.size, 0))
            return values, labels

        output_values, output_labels = guard_values("output")
        input_values, input_labels = guard_values("input")
        lower, upper = self._box_bounds(ins, times, m)
        out_lower, out_upper = self._box_bounds(outs, times, m, "output_bounds")
        result = Result(
            times=times,
            states=states[:, :n],
            controller_states=states[:, n:],
            y=sig["y"],
            reference=first(outs, "reference", m),
            u=sig["u"],
            u_nominal=later("u_nominal") if loop.has_nominal else np.full((times.size, m), np.nan),
            output_constraints=output_values,
            input_constraints=input_values,
            c_output=np.asarray(first(outs, "c", 1)).reshape(-1),
            c_input=np.asarray(first(ins, "c", 1)).reshape(-1),
            eta=first(outs, "eta", 0),
            sigma=first(ins, "sigma", 0),
            input_lower=lower,
            input_upper=upper,
            output_lower=out_lower,
            output_upper=out_upper,
            output_labels=output_labels,
            input_labels=input_labels,
            state_labels=list(loop.state_labels),
            **cascade.system.signal_labels(),
            meta={
                "system": type(cascade.system).__name__,
                "controller": "IC-TVO",
                "method": self.method,
                "dt": self.dt,
                "rtol": self.rtol,
                "atol": self.atol,
                "jit": self.jit,
                "wall_s": integrate_s,
            },
            signals=signals,
        )
        sampler = self._constraint_field(outs)
        if sampler is not None:
            result.set_field_source(lambda: sampler(result.y, result.times))
        result._regular = sig["regular"]  # type: ignore[attr-defined]
        result._guards = sig["guards"]  # type: ignore[attr-defined]
        return result

    def _box_bounds(
        self, layers: list, times: np.ndarray, m: int, group: str = "bounds"
    ) -> tuple[np.ndarray, np.ndarray]:
        """Box bounds of the layers' constraints over time (NaN where none), shape (N, m) each."""
        key = (group, times.size)
        if key not in self._maps:
            f = _box_bounds_function(layers, m, {})
            self._maps[key] = (
                Buffered(f.map(times.size), (0,), (0,)) if isinstance(f, ca.Function) else f
            )
        f = self._maps[key]
        if f is None:
            nan = np.full((times.size, m), np.nan)
            return nan, nan.copy()
        (both,) = f(times) if isinstance(f, Buffered) else (np.tile(f, (times.size, 1)),)
        return both[:, :m], both[:, m:]

    def _constraint_field(self, output_layers: list) -> ConstraintField | None:
        """The sampler of the output constraints on a plane, for figures (built once)."""
        if "field" not in self._maps:
            constraints = [c for layer in output_layers for c in layer.constraints]
            m = self.cascade.system.n_inputs
            self._maps["field"] = ConstraintField(constraints) if constraints and m == 2 else None
        return self._maps["field"]

    def _check_run(self, result: Result) -> None:
        """Raise at the first sample where a strict guard or regularity is lost."""
        loop = self.loop
        guards, regular = result._guards, result._regular  # type: ignore[attr-defined]
        entries = loop.entry_guards()
        strict = np.array([not g.relaxed for g in entries], dtype=bool)
        # Strict guards must stay < 0; relaxed ones within their barrier's tolerance.
        limit = np.array([g.tolerance if g.relaxed else 0.0 for g in entries])
        bad_g = ~(guards < limit) if guards.size else np.zeros((guards.shape[0], 0), bool)
        bad_r = ~(regular > 0) if regular.size else np.zeros((guards.shape[0], 0), bool)
        first_g = int(np.argmax(bad_g.any(axis=1))) if bad_g.size and bad_g.any() else None
        first_r = int(np.argmax(bad_r.any(axis=1))) if bad_r.size and bad_r.any() else None
        if first_r is not None and (first_g is None or first_r <= first_g):
            j = int(np.argmax(bad_r[first_r]))
            t = float(result.times[first_r])
            raise (
                SingularityError(
                    f"the trajectory reached a singular region at t = {t:.4f} s: "
                    f"{loop.regular_labels[j]} = {regular[first_r, j]:.4g} must be > 0 "
                    f"(state {np.round(result.states[first_r], 5).tolist()})"
                )
                if first_r == 0
                else _singular(loop, result, first_r, j)
            )
        if first_g is not None:
            j = int(np.argmax(bad_g[first_g]))
            kind, layer, label = loop.guard_labels()[j]
            t = float(result.times[first_g])
            value = float(guards[first_g, j])
            message = (
                f"strict feasibility lost at t = {t:.4f} s: {kind} constraint {label} of {layer} = "
                f"{value:.4g} (must stay < 0); the barrier law stays finite past a boundary, so "
                "the run is stopped here. Partial result attached."
                if strict[j]
                else f"relaxed {kind} constraint {label} of {layer} = {value:.4g} at t = {t:.4f} s "
                f"is past the relaxed barrier's tolerance {limit[j]:.4g}: not a slight violation "
                "any more, so the run is stopped here. Partial result attached."
            )
            raise ConstraintViolation(
                message,
                time=t,
                constraint=label,
                value=value,
                partial=result.truncated(first_g + 1),
            )


def _singular(loop: ClosedLoop, result: Result, i: int, j: int) -> SingularityError:
    t = float(result.times[i])
    err = SingularityError(
        f"the trajectory reached a singular region at t = {t:.4f} s: {loop.regular_labels[j]} = "
        f"{result._regular[i, j]:.4g} must be > 0 "  # type: ignore[attr-defined]
        f"(state {np.round(result.states[i], 5).tolist()}). "
        "Partial result attached."
    )
    err.time, err.partial = t, result.truncated(i)  # type: ignore[attr-defined]
    return err


_PRESSED = 1e-6  # a strict constraint value above -_PRESSED at a failure: pressed against it


def _integration_message(
    method: str, t: float, X: np.ndarray, message: str, loop: ClosedLoop, t_good: float
) -> str:
    """The IntegrationError text: CVODES' flag and its likely cause, a flatness singularity or a
    strict constraint the last good sample (``X`` at ``t_good``) is pressed against, the state."""
    flag = next((f for f in _CVODES_CAUSES if f in message), None)
    cause = _CVODES_CAUSES.get(flag, "") if flag else ""
    x = np.asarray(X, float)[: loop.n_plant]
    signals = loop.signals.call({"X": X, "t": t_good})
    guards = np.asarray(signals["guards"], float).reshape(-1)
    strict = loop.strict_indices()
    nearest = max(strict, key=lambda j: guards[j]) if strict else None
    if nearest is not None and -_PRESSED < guards[nearest] < 0:
        kind, layer, label = loop.guard_labels()[nearest]
        cause = (
            f"the last good sample (t = {t_good:.4f} s) is pressed against {kind} constraint "
            f"{label} of {layer} (value {guards[nearest]:.3g}): the law is losing its hold on it, "
            "typically because an input limit binds while a sharp barrier holds the plant at the "
            "boundary; soften the barrier there (a lower c) or relax the input limit"
        )
    regular = np.asarray(signals["regular"], float).reshape(-1)
    if regular.size and np.all(np.isfinite(x)) and np.min(regular) < 1e-3:
        j = int(np.argmin(regular))
        cause = (
            f"the state is next to a singularity of the flatness maps: "
            f"{loop.regular_labels[j]} = {regular[j]:.3g} (the maps divide by it; e.g. a reference "
            "that brings the robot to rest)"
        )
    head = f"{method} failed at t = {t:.4f} s"
    detail = (
        f" ({flag}): {cause}"
        if flag
        else f": {cause or (message.strip().splitlines()[-1] if message.strip() else message)}"
    )
    said = re.search(r"CVODES: (.*)", message)
    solver = f" CVODES said: {said.group(1)}." if said else ""
    state = ", ".join(f"{name} = {v:.6g}" for name, v in zip(loop.state_labels, x, strict=False))
    return (
        f"{head}{detail}.{solver} Plant state at the last good sample: {state}. "
        "Partial result attached."
    )


_STDERR_FILES: list[Any] = []  # one temporary file per process, emptied for each call


class _CapturedStderr:
    """Redirect the process's C-level stderr (fd 2) to a temporary file for one call."""

    def __enter__(self) -> _CapturedStderr:
        if not _STDERR_FILES:
            _STDERR_FILES.append(tempfile.TemporaryFile(mode="w+b"))
            atexit.register(_STDERR_FILES[0].close)
        self._file = _STDERR_FILES[0]
        if self._file.tell() or os.fstat(self._file.fileno()).st_size:
            self._file.seek(0)
            self._file.truncate()
        sys.stderr.flush()
        self._saved = os.dup(2)
        os.dup2(self._file.fileno(), 2)
        return self

    def __exit__(self, *exc: Any) -> None:
        os.dup2(self._saved, 2)
        os.close(self._saved)

    def text(self) -> str:
        """What was written, stripped."""
        self._file.seek(0)
        return self._file.read().decode(errors="replace").strip()


def _shift_times(text: str, t0: float) -> str:
    """``At t = 0.08, ...`` on a chunk's clock -> the run's clock (first line only)."""
    line = text.splitlines()[0] if text else ""
    match = re.match(r"At t = ([-+0-9.eE]+)(.*)", line)
    if match:
        return f"at t = {t0 + float(match.group(1)):.6g} s{match.group(2)}"
    return line


def _box_bounds_function(input_layers: list, m: int, opts: dict) -> ca.Function | np.ndarray | None:
    """Lower and upper box input bounds stacked, a Function of time, or their values (shape
    (2 m,)) when they do not depend on time; ``None`` without a box."""
    t = ca.SX.sym("t")
    los, his = [], []
    for layer in input_layers:
        for c in layer.constraints:
            box = None if c.uses_state else c.bounds()
            if box is not None:
                los.append(box[0](t))
                his.append(box[1](t))
    if not los:
        return None
    lower, upper = los[0], his[0]
    for lo, hi in zip(los[1:], his[1:], strict=True):
        lower, upper = ca.fmax(lower, lo), ca.fmin(upper, hi)
    both = ca.vertcat(lower, upper)
    if not ca.depends_on(both, t):  # constant bounds: evaluated once, repeated over the grid
        return np.asarray(ca.evalf(both), dtype=float).reshape(-1)
    return ca.Function("input_bounds", [t], [both], opts)


@runtime_checkable
class Baseline(Protocol):
    """A controller that runs its own closed loop (:class:`flatctl.baselines.NMPC`): what
    :func:`simulate` accepts besides a :class:`~flatctl.engine.cascade.Cascade`."""

    def simulate(self, x0: Any, t_final: float, **options: Any) -> Result:
        """Run from ``x0`` to ``t_final`` (s) and return the :class:`Result`."""
        ...


def simulate(
    controller: Any,
    x0: Any,
    t_final: float,
    *,
    t0: float = 0.0,
    method: str = RUN_DEFAULTS.method,
    dt: float | None = None,
    rtol: float = RUN_DEFAULTS.rtol,
    atol: float = RUN_DEFAULTS.atol,
    max_num_steps: int = RUN_DEFAULTS.max_num_steps,
    rk4_refine: int = RUN_DEFAULTS.rk4_refine,
    jit: bool | None = RUN_DEFAULTS.jit,
    progress: Any = None,
    check: bool = True,
    verify: bool = True,
    multistep: str = RUN_DEFAULTS.multistep,
) -> Result:
    """Simulate a controller in closed loop with its plant.

    Parameters
    ----------
    controller : Cascade or baseline
        A :class:`~flatctl.engine.cascade.Cascade`, or any object with a ``simulate(x0, t_final,
        ...)``
        method returning a :class:`Result` (e.g. :class:`flatctl.baselines.NMPC`).
    x0 : array_like, shape (n,)
        Initial plant state.
    t_final : float
        Final time (s).
    t0 : float
        Initial time (s).
    method : {"cvodes", "rk4"}
        CVODES (adaptive BDF with AD Jacobians) or fixed-step RK4.
    dt : float, optional
        Output sample spacing for CVODES, step for RK4 (s); default 1e-3 (1 kHz).
    rtol, atol : float
        CVODES tolerances.
    max_num_steps : int
        CVODES step budget per integrator call.
    multistep : {"bdf", "adams"}
        CVODES' linear multistep family: BDF (default) or Adams
        (:class:`~flatctl.engine.integrator.IntegratorOptions`; scenario key
        ``simulation.multistep``).
    rk4_refine : int
        RK4: a step whose stages or end point would leave a strict set is halved, up to this
        many times (default 10: down to ``dt / 1024``), as CVODES retries a shorter step there;
        0 gives plain fixed steps. See :func:`flatctl.engine.rk4.rk4_step`.
    jit : bool, optional
        Compiled closed loop (default where a C compiler exists; see :class:`Simulator`).
    progress : callable, optional
        Called with the completed fraction in [0, 1].
    check : bool
        Before the first run of an interval, compare the reference with the limits
        (:meth:`Cascade.check`) and warn with each finding
        (:class:`~flatctl.engine.checks.ReferenceWarning`); default True.
    verify : bool
        Check the plant's flatness maps numerically (:meth:`FlatSystem.verify`) once per plant
        class in a process, before its first run, so that a wrong ``reverse()`` fails at once
        with the map named; default True.

    Returns
    -------
    Result

    Raises
    ------
    ConfigurationError
        Wrong sizes, non-finite values, bad options.
    InfeasibleStartError
        The start violates an output or input constraint.
    SingularityError
        The start or the trajectory reaches a singular region of the flatness maps.
    ConstraintViolation
        A strict constraint reached 0 (``.time``, ``.constraint``, ``.value``, ``.partial``).
    IntegrationError
        The integrator failed (``.time``, ``.state``, ``.partial``).

    Examples
    --------
    >>> import flatctl as fc
    >>> from flatctl.constraints import Box
    >>> from flatctl.systems import DoubleIntegrator
    >>> cascade = fc.Cascade(
    ...     DoubleIntegrator(dims=1),
    ...     [
    ...         fc.OutputTVO(fc.Tracking(fc.ConstantReference([1.0])), poles=[-2.0, -2.0]),
    ...         fc.InputTVO([Box(lower=[-2.0], upper=[2.0])]),
    ...     ],
    ... )
    >>> result = fc.simulate(cascade, [0.0, 0.0], 3.0, jit=False)  # CVODES, 1 kHz output
    >>> print(f"position at 3 s: {result.y[-1, 0]:.1f} m")
    position at 3 s: 1.0 m
    >>> coarse = fc.simulate(cascade, [0.0, 0.0], 3.0, method="rk4", dt=0.01, jit=False)
    >>> coarse.times.size
    301

    A state of the wrong size is refused before anything runs, naming the sizes:

    >>> fc.simulate(cascade, [0.0, 0.0, 0.0], 3.0)
    Traceback (most recent call last):
    ...
    flatctl.errors.ConfigurationError: ...
    """
    if not isinstance(controller, Cascade):
        if not isinstance(controller, Baseline):
            raise ConfigurationError(
                f"simulate: {controller!r} is neither a Cascade nor a baseline"
            )
        ignored = {
            name: value
            for name, value in (
                ("method", method),
                ("rtol", rtol),
                ("atol", atol),
                ("max_num_steps", max_num_steps),
                ("rk4_refine", rk4_refine),
                ("multistep", multistep),
                ("jit", jit),
            )
            if value != getattr(RUN_DEFAULTS, name)
        }
        if ignored:
            raise ConfigurationError(
                f"simulate: {type(controller).__name__} integrates with its own settings and "
                f"would ignore {ignored}; set them on the baseline itself (its constructor)"
            )
        return controller.simulate(x0, t_final, t0=t0, dt=dt, progress=progress)
    if verify and type(controller.system) not in _VERIFIED:
        controller.system.verify()
        _VERIFIED.add(type(controller.system))
    loop = controller.closed_loop  # rebuilt here if a parameter changed since the last run
    cache = loop.cache.setdefault("simulators", {})
    key = (method, dt, rtol, atol, max_num_steps, jit, rk4_refine, multistep)
    if key not in cache:  # validates the options
        cache[key] = Simulator(
            controller,
            method,
            dt,
            rtol,
            atol,
            max_num_steps,
            jit=jit,
            rk4_refine=rk4_refine,
            multistep=multistep,
        )
    checked = loop.cache.setdefault("checked", set())
    if check and (t0, t_final) not in checked and np.isfinite(t_final) and t_final > t0:
        checked.add((t0, t_final))
        warn_findings(check_cascade(controller, float(t0), float(t_final)))
    return cache[key].run(x0, t_final, t0, progress)
