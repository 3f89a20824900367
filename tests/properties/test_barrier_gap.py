"""docs/theory.md M4: the log-barrier minimiser is within ``n_f / c`` of the constrained optimum.

On random convex problems (tracking a random point in R^2 or R^3 under random half-spaces and
keep-in balls that share a known strictly feasible point), the minimiser ``yhat*`` of
``F = f0 + (1/c) sum_i -log(-f_i)`` and the solution ``y*`` of ``min f0 s.t. f_i <= 0`` satisfy
``0 <= f0(yhat*) - f0(y*) <= n_f / c``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from flatctl.constraint import Constraint
from flatctl.constraints import Ball, HalfSpace
from flatctl.model.barrier import LogBarrier, ScheduledLogBarrier
from flatctl.model.cost import Tracking

# bound_relax_factor 0: ipopt otherwise relaxes `g <= 0` to `g <= 1e-8`, which on a small ball
# lowers f0(y*) by more than the bound's slack
IPOPT = {
    "ipopt.print_level": 0,
    "print_time": False,
    "ipopt.sb": "yes",
    "ipopt.tol": 1e-12,
    "ipopt.bound_relax_factor": 0.0,
}
TOL = 1e-6  # solver accuracy on f0


@dataclass
class Problem:
    cost: Tracking
    constraints: list[Constraint]
    barrier: LogBarrier
    t: float
    feasible: np.ndarray  # a strictly feasible point, the barrier solver's start
    dim: int


@st.composite
def problems(draw: st.DrawFn) -> Problem:
    dim = draw(st.sampled_from([2, 3]))
    coords = st.floats(-2.0, 2.0, allow_nan=False)
    vector = st.lists(coords, min_size=dim, max_size=dim).map(np.array)
    feasible = draw(vector)
    target = 2.5 * draw(vector)
    weight = draw(st.lists(st.floats(0.5, 5.0), min_size=dim, max_size=dim))
    margins = st.floats(0.05, 2.0)
    constraints: list[Constraint] = []
    for _ in range(draw(st.integers(0, 3))):
        normal = draw(vector.filter(lambda a: np.linalg.norm(a) > 0.1))
        offset = -float(normal @ feasible) - draw(margins)
        constraints.append(HalfSpace(normal, offset))
    for _ in range(draw(st.integers(0 if constraints else 1, 2))):
        center = feasible + 0.5 * draw(vector)
        radius = float(np.linalg.norm(feasible - center)) + draw(margins)
        constraints.append(Ball(center, radius))
    # with a reach l the barrier fades beyond l, and each constraint adds s |B'(s)| / c <= 1 / c
    reach = draw(st.one_of(st.none(), st.floats(0.05, 5.0)))
    if draw(st.booleans()):
        barrier = LogBarrier(
            c0=draw(st.floats(0.5, 1000.0)), rate=draw(st.floats(0.0, 1.0)), reach=reach
        )
    else:  # any positive schedule c(t): the bound is n_f / c(t) at the current time
        low, swing, freq = (
            draw(st.floats(0.5, 100.0)),
            draw(st.floats(0.0, 500.0)),
            draw(st.floats(0.1, 5.0)),
        )
        barrier = ScheduledLogBarrier(lambda t: low + swing * (1 + ca.sin(freq * t)), reach=reach)
    return Problem(
        cost=Tracking(target, weight=weight),
        constraints=constraints,
        barrier=barrier,
        t=draw(st.floats(0.0, 3.0)),
        feasible=feasible,
        dim=dim,
    )


def _solve(problem: Problem) -> tuple[float, float, np.ndarray, float]:
    """``f0(yhat*)``, ``f0(y*)``, the constraint values at ``yhat*``, and ``c(t)``."""
    y, t = ca.SX.sym("y", problem.dim), problem.t
    values = ca.vertcat(*[c(y, t) for c in problem.constraints])
    f0 = problem.cost(y, t)
    f0_fn = ca.Function("f0", [y], [f0])
    constrained = ca.nlpsol("constrained", "ipopt", {"x": y, "f": f0, "g": values}, IPOPT)
    star = constrained(x0=problem.feasible, lbg=-ca.inf, ubg=0)
    assert constrained.stats()["success"], constrained.stats()["return_status"]
    # The barrier problem with slacks, f_i(y) + s_i = 0, s >= 0: ipopt keeps bounds strictly
    # feasible but not constraints, so the logs only ever see s > 0. Eliminating s gives back
    # min F(y, t) (M1), the same minimiser.
    n_f = values.numel()
    slack = ca.SX.sym("s", n_f)
    surrogate = f0 + problem.barrier(-slack, t)
    barrier = ca.nlpsol(
        "barrier",
        "ipopt",
        {"x": ca.vertcat(y, slack), "f": surrogate, "g": values + slack},
        IPOPT,
    )
    g_start = np.asarray(ca.Function("g", [y], [values])(problem.feasible)).reshape(-1)
    hat = barrier(
        x0=np.r_[problem.feasible, -g_start],
        lbx=np.r_[np.full(problem.dim, -np.inf), np.zeros(n_f)],
        lbg=0,
        ubg=0,
    )
    assert barrier.stats()["success"], barrier.stats()["return_status"]
    y_hat = hat["x"][: problem.dim]
    g_hat = np.asarray(ca.Function("g", [y], [values])(y_hat), dtype=float).reshape(-1)
    c = float(ca.DM(problem.barrier.penalty(t)))
    return float(f0_fn(y_hat)), float(f0_fn(star["x"])), g_hat, c


@settings(deadline=None)
@given(problem=problems())
def test_log_barrier_optimality_gap(problem: Problem) -> None:
    f_hat, f_star, g_hat, c = _solve(problem)
    n_f = sum(con.size for con in problem.constraints)
    assert np.all(g_hat < 0), f"barrier minimiser not strictly feasible: {g_hat}"
    gap = f_hat - f_star
    assert -TOL <= gap <= n_f / c + TOL, f"gap {gap:.3g}, bound n_f / c = {n_f / c:.3g}"
