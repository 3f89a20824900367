"""A run's arrays assembled into a :class:`~flatctl.engine.result.Result` (signals, guards, box
bounds, the constraint field for figures), and its failure reports: the first sample past a strict
guard or a singularity, and the text of an integrator failure with its likely cause.

The :class:`Assembly` mixin belongs to :class:`~flatctl.engine.simulate.Simulator`, which owns the
state it reads.
"""

from __future__ import annotations

import re
from typing import Any

import casadi as ca
import numpy as np

from ..errors import ConstraintViolation, SingularityError
from ..model.fields import ConstraintField
from ..model.jit import Buffered
from .cascade import Cascade, ClosedLoop
from .loop_functions import is_diagnostic
from .result import Deferred, Result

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


class Assembly:
    """The Result and the failure checks of a :class:`~flatctl.engine.simulate.Simulator`."""

    loop: ClosedLoop
    cascade: Cascade
    method: str
    dt: float
    rtol: float
    atol: float
    jit: bool
    functions: Any
    _maps: dict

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
        grids = self.functions.grids
        if grids is not None:  # compiled: one C loop over the samples (engine/grid.py)
            offsets = self.functions.signals[group][1]
            stacked = grids[group](states, times)
        else:
            f, offsets = self._signals_map(times.size, group)
            (stacked,) = f(states, times)
        return {name: stacked[:, a : a + size] for name, (a, size) in offsets.items()}

    def _result(self, times: np.ndarray, states: np.ndarray, integrate_s: float) -> Result:
        loop, cascade = self.loop, self.cascade
        sig = self._evaluate_signals(times, states)
        n, m = loop.n_plant, cascade.system.n_inputs
        outs = loop.layers_of("output")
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

        # A fleet of cascades (FleetCascade) has one part per agent, each with its own layers:
        # its fields are the agents' stacked in the fleet's order (loop.parts).
        parts = loop.parts
        k = cascade.system.order
        part_outs = [[x for x in part.layers if x.role == "output"] for part in parts]
        part_ins = [[x for x in part.layers if x.role == "input"] for part in parts]

        def agents(layers: list[list], key: str, widths: list[int]) -> list[Any]:
            """``key`` of each part's first layer that reports it; for a part without one, NaN
            of its width (nothing when no part reports it)."""
            found = [
                next(
                    (signals[f"{x.name}.{key}"] for x in group if f"{x.name}.{key}" in signals),
                    None,
                )
                for group in layers
            ]
            if all(v is None for v in found):
                return [np.zeros((times.size, 0))]
            return [
                np.full((times.size, w), np.nan) if v is None else v
                for v, w in zip(found, widths, strict=True)
            ]

        sizes = [part.inputs.stop - part.inputs.start for part in parts]
        eta = _stacked(agents(part_outs, "eta", [k * w for w in sizes]), _stack_eta(k, sizes))
        sigma = _stacked(agents(part_ins, "sigma", sizes), np.hstack)
        notes: dict[str, str] = {}
        c_output = _common(agents(part_outs, "c", [1] * len(parts)), parts, "output", notes)
        c_input = _common(agents(part_ins, "c", [1] * len(parts)), parts, "input", notes)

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
        bounds = [
            self._box_bounds(group, times, size, "bounds", i)
            for i, (group, size) in enumerate(zip(part_ins, sizes, strict=True))
        ]
        lower, upper = (np.hstack([b[j] for b in bounds]) for j in (0, 1))
        bounds = [
            self._box_bounds(group, times, size, "output_bounds", i)
            for i, (group, size) in enumerate(zip(part_outs, sizes, strict=True))
        ]
        out_lower, out_upper = (np.hstack([b[j] for b in bounds]) for j in (0, 1))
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
            c_output=c_output,
            c_input=c_input,
            eta=eta,
            sigma=sigma,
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
                **notes,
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
        self, layers: list, times: np.ndarray, m: int, group: str = "bounds", part: int = 0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Box bounds of the layers' constraints over time (NaN where none), shape (N, m) each;
        ``part``: the loop part (agent) the layers belong to, for the cache."""
        key = (group, part, times.size)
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


def _law_matrices(loop: ClosedLoop, X: np.ndarray, t: float) -> dict[str, tuple[Any, ...]]:
    """For each stateful output layer (a ``law`` or an ``anti_windup``, M11): the matrix its
    law inverts, ``M = d eta_{k-1} / d z_{k-1}``, at ``X``: ``name -> (singular values, v, law,
    k)``, each layer asked about its own plant's state (a fleet's agents')."""
    slices = {owner: where for owner, _, where, _ in loop.initializers}
    found: dict[str, tuple[Any, ...]] = {}
    for part in loop.parts:
        for layer in part.layers:
            if not getattr(layer, "stateful", False) or layer.name not in slices:
                continue
            system = part.system
            law = layer.state_law(system)
            z = np.asarray(system.flat_state(np.asarray(X, float)[part.states]), float)
            outs = law.call({"z": z.reshape(-1), "xi": X[slices[layer.name]], "t": t})
            m = system.n_inputs
            matrix = np.asarray(outs["M"], float).reshape(m, m)
            if not np.all(np.isfinite(matrix)):
                continue
            values = np.linalg.svd(matrix, compute_uv=False)
            v = np.asarray(outs["v"], float).reshape(-1)
            found[layer.name] = (values, v, getattr(layer, "law", None), system.order)
    return found


#: ``|det M|`` at a failure below this fraction of its value at the start, while ``|v|`` grew:
#: the law is approaching a point where ``M`` is singular (``v = -M^-1 [...]`` grows as ``1 /
#: det M`` there and diverges; CVODES gives up just before). The
#: determinant, not the smallest singular value: the direction that collapses need not be the
#: weakest one at the start (measured: eigenvalues -4.9 and 2 at the start, -1.4 and 2 at the
#: failure, the first crossing 0 at the next millisecond).
_M_FALL = 0.5


def _singular_law_cause(
    loop: ClosedLoop, X: np.ndarray, t_good: float, start: tuple[np.ndarray, float] | None
) -> str:
    """The likely cause of a failure if a stateful output layer's ``M`` is losing rank: ``|det
    M|`` fell by more than ``1 / _M_FALL`` from the start to the last good sample and ``|v|``
    grew (a law singular along the run, not only at its start: ``v = -M^-1 [...]`` diverges
    as it gets there and the integrator gives up). Empty otherwise."""
    if start is None:
        return ""
    try:
        before, after = _law_matrices(loop, *start), _law_matrices(loop, X, t_good)
    except Exception:  # a diagnosis only: never hide the integrator's own failure
        return ""
    for name, (values, v, law, k) in after.items():
        if name not in before:
            continue
        first, now = float(np.prod(before[name][0])), float(np.prod(values))  # |det M|
        grown = np.abs(v).max() > np.abs(before[name][1]).max()  # v growing as det M falls
        if not (first > 0 and now < _M_FALL * first and grown):
            continue
        what = f"M = d eta_{k - 1} / d z_{k - 1}" if k > 1 else "M, the surrogate's Hessian"
        with_law = "" if law is None else f" with the law {law!r}"
        return (
            f"{name}: {what} is losing rank along the run{with_law}: |det M| fell from "
            f"{first:.3g} at the start (t = {start[1]:g} s) to {now:.3g} at the last good sample "
            f"(t = {t_good:.4f} s; singular values {np.round(values, 4).tolist()}), where |v| = "
            f"{np.abs(v).max():.3g}; "
            "v = -M^-1 [...] diverges where M is singular, so the law is not defined past it "
            "(a law, cost or target whose M stays invertible along the run is needed)"
        )
    return ""


def _integration_message(
    method: str,
    t: float,
    X: np.ndarray,
    message: str,
    loop: ClosedLoop,
    t_good: float,
    start: tuple[np.ndarray, float] | None = None,
) -> str:
    """The IntegrationError text: CVODES' flag and its likely cause, a flatness singularity, a
    strict constraint the last good sample (``X`` at ``t_good``) is pressed against, or a
    stateful law's ``M`` losing rank since the ``start`` (``(X0, t0)``), and the state."""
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
    cause = _singular_law_cause(loop, np.asarray(X, float), t_good, start) or cause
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


def _stacked(values: list[Any], combine: Any) -> Any:
    """``combine(values)``, the parts' arrays of one field; when first read if any is still a
    :class:`~flatctl.engine.result.Deferred` (a diagnostic). One part: its array as it is."""
    if len(values) == 1:
        return values[0]
    if not any(type(v) is Deferred for v in values):
        return combine(values)

    def value() -> np.ndarray:
        return combine([v.compute() if type(v) is Deferred else v for v in values])

    return Deferred(value, "stacked")


def _stack_eta(k: int, sizes: list[int]) -> Any:
    """The parts' gradient stacks ``(eta_0, ..., eta_{k-1})``, each of shape (N, k m_i), as the
    fleet's: ``eta_j`` of every agent stacked in the fleet's output order, shape (N, k m)."""

    def combine(values: list[np.ndarray]) -> np.ndarray:
        n = values[0].shape[0]
        blocks = [np.asarray(v).reshape(n, k, w) for v, w in zip(values, sizes, strict=True)]
        return np.concatenate(blocks, axis=2).reshape(n, -1)

    return combine


def _common(values: list[Any], parts: Any, role: str, notes: dict[str, str]) -> np.ndarray:
    """The parts' barrier penalties ``c(t)`` as one, shape (N,): the one part's, or the agents'
    when they agree at every sample; NaN when they differ (or none reports one), the reason in
    ``notes["c_<role>"]`` (for the Result's ``meta``)."""
    arrays = [np.asarray(v.compute() if type(v) is Deferred else v, float) for v in values]
    if arrays[0].shape[1] == 0:
        return np.full(arrays[0].shape[0], np.nan)
    arrays = [a.reshape(-1) for a in arrays]
    if len(arrays) == 1 or all(np.array_equal(a, arrays[0], equal_nan=True) for a in arrays):
        return arrays[0]
    names = [part.name for part in parts]
    notes[f"c_{role}"] = (
        f"NaN: the agents' {role} layers have different barrier penalties c(t) "
        f"(agents {names}); each agent's is in result.signals['<its {role} layer>.c']"
    )
    return np.full(arrays[0].size, np.nan)
