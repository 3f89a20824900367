"""Campaign, step 3: the problems of an error-free run, found without the simulator's guards.

Every output and input constraint, re-evaluated from the constraint objects on the returned
samples, must be strictly negative over the whole run (a relaxed barrier's constraints may be
slightly positive, but :meth:`Result.max_violation` must report it); the flatness maps must stay
regular; the state limits that the input constraints keep (their ``state_limits``) must hold;
every array must be finite and the run must reach ``t_final``. A run that fails any of these
without an error is a *silent violation*.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from ...engine.integrator import RUN_DEFAULTS
from ...engine.result import Result
from .generate import CampaignScenario

__all__ = ["check_result"]


def _mapped(constraint: Any, dim: int, n_states: int | None, n: int) -> ca.Function:
    s, t = ca.SX.sym("s", dim), ca.SX.sym("t")
    x = ca.SX.sym("x", n_states) if n_states is not None else None
    args = [s, t] + ([x] if x is not None else [])
    return ca.Function("check", args, [constraint(s, t, x)]).map(n)


def check_result(scenario: CampaignScenario, result: Result) -> tuple[list[str], float]:
    """Problems of an error-free run, found independently of the simulator's guards.

    Returns
    -------
    problems : list of str
        Empty when the run is strictly feasible, regular, finite and complete.
    relaxed_max : float
        Largest value of a constraint under a relaxed barrier (``-inf`` without one); it may be
        positive, but :meth:`Result.max_violation` must not report less.

    Notes
    -----
    A state limit (speed, thrust) is kept by a CBF input constraint. When the input layer's
    barrier is relaxed and that layer's constraints went positive (reported by
    ``max_violation()``), a breach of the state limit is the consequence of that reported
    violation and is not counted as a problem; with an exact input barrier it is.
    """
    problems: list[str] = []
    system, times = scenario.system, np.asarray(result.times, float)
    n = times.size
    dt = scenario.simulation.get("dt") or RUN_DEFAULTS.dt
    expected = round(scenario.t_final / dt) + 1
    if n != expected or abs(times[-1] - scenario.t_final) > 1e-9 * max(1.0, scenario.t_final):
        problems.append(
            f"incomplete run: {n} samples up to t = {times[-1]:.6g} s, expected {expected} "
            f"up to {scenario.t_final:.6g} s"
        )
    for name in ("states", "u", "y"):
        if not np.all(np.isfinite(getattr(result, name))):
            problems.append(f"non-finite {name}")
    if problems:
        return problems, float("-inf")
    states, u = np.asarray(result.states, float), np.asarray(result.u, float)
    y = np.asarray(system.functions["flat_state"].map(n)(states.T), float).T[:, : system.n_inputs]
    if not np.allclose(y, result.y, atol=1e-9, rtol=1e-9):
        problems.append("Result.y differs from the flat output of Result.states")
    relaxed_max, relaxed_input_max = float("-inf"), float("-inf")
    t_row = times[None, :]
    groups = [
        ("output", scenario.output_constraints, y, scenario.output_relaxed),
        ("input", scenario.input_constraints, u, scenario.input_relaxed),
    ]
    for kind, constraints, signal, relaxed in groups:
        for c in constraints:
            f = _mapped(c, signal.shape[1], system.n_states if c.uses_state else None, n)
            args = [signal.T, t_row] + ([states.T] if c.uses_state else [])
            values = np.asarray(f(*args), float)
            worst = float(np.max(values)) if values.size else float("-inf")
            if relaxed:
                relaxed_max = max(relaxed_max, worst)
                if kind == "input":
                    relaxed_input_max = max(relaxed_input_max, worst)
            elif not worst < 0:
                j = int(np.argmax(np.max(values, axis=0)))
                problems.append(
                    f"{kind} constraint {c!r} = {worst:.4g} >= 0 at t = {times[j]:.4f} s "
                    "without an error"
                )
    if relaxed_max > -np.inf and result.max_violation() < relaxed_max - 1e-9:
        problems.append(
            f"max_violation() = {result.max_violation():.4g} under-reports a relaxed constraint "
            f"value {relaxed_max:.4g}"
        )
    regular = np.asarray(system.functions["regular"].map(n)(states.T), float)
    if regular.size and not np.all(regular > 0):
        j = int(np.argmax(np.min(regular, axis=0) <= 0))
        problems.append(
            f"singular state at t = {times[j]:.4f} s ({system.regular_labels()}) without an error"
        )
    for g, label in scenario.state_limits:
        values = g(states, times)
        if not np.all(values < 0) and not relaxed_input_max >= 0:
            j = int(np.argmax(np.max(values, axis=1) >= 0))
            problems.append(
                f"{label} exceeded by {float(np.max(values)):.4g} at t = {times[j]:.4f} s "
                "without an error"
            )
    return problems, relaxed_max
