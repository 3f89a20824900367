"""The fixed-step RK4 step of a closed loop that halves itself rather than leave a strict set.

The barrier laws are defined only strictly inside their sets, and their stiffness grows without
bound at a boundary: near an input bound the input layer's state moves on a time scale of about
``1 / (gain c s)`` at a slack ``s``. A fixed RK4 step that is fine elsewhere can then land across
the boundary, and the run is lost to the discretisation, not to the law (measured on generated
problems: 6 of 8 runs lost this way at 1-2 ms steps complete under CVODES, which retries a
shorter step there). :func:`rk4_step` makes RK4 do the same within its fixed grid: a step one of
whose stages or whose end point is past a strict guard (its largest strict guard ``>= 0``) is
replaced by two half steps, recursively, up to ``refine`` halvings (``2**refine`` sub-steps).
Only the steps that need it are refined; the others cost four evaluations of the field and of
the guards (the end point's are the next step's first stage, carried along). A step that still
crosses at the finest level, or that starts outside, is the plain step, so that the run's checks
name the constraint crossed exactly as they do for a plain RK4 run. Non-finite values are not a
reason to refine (a ``NaN`` margin is not ``>= 0``): an RK4 step that blows up is reported as
before, never smoothed over.
"""

from __future__ import annotations

import casadi as ca

__all__ = ["rk4_step"]


def rk4_step(rhs_margin: ca.Function, n_states: int, h: float, refine: int) -> ca.Function:
    """One RK4 step of length ``h`` that halves itself where it would cross a strict guard.

    Parameters
    ----------
    rhs_margin : casadi.Function
        ``(X, t) -> (Xdot, margin)``: the closed-loop field, shape (n_states, 1), and its largest
        strict guard (:func:`flatctl.engine.loop_functions.rhs_margin_function`).
    n_states : int
        Size of the closed-loop state ``X``.
    h : float
        Step (s).
    refine : int
        Most halvings of a step (``>= 0``; 0: every step is the plain RK4 step).

    Returns
    -------
    casadi.Function
        ``Xc -> Xc_next`` on ``Xc = (X, t, k1, margin)``, shape (2 n_states + 2, 1): the state,
        the time (s), and the field and the margin at ``(X, t)``. Start a run with
        ``(X0, t0, *rhs_margin(X0, t0))``.
    """
    n = n_states
    Xc = ca.MX.sym("Xc", 2 * n + 2)
    X, t, k1, m1 = Xc[:n], Xc[n], Xc[n + 1 : 2 * n + 1], Xc[2 * n + 1]

    def level(depth: int) -> ca.Function:
        length = h / 2**depth
        k2, m2 = rhs_margin(X + length / 2 * k1, t + length / 2)
        k3, m3 = rhs_margin(X + length / 2 * k2, t + length / 2)
        k4, m4 = rhs_margin(X + length * k3, t + length)
        X1 = X + length / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        k_end, m_end = rhs_margin(X1, t + length)
        plain = ca.vertcat(X1, t + length, k_end, m_end)
        if depth == refine:
            return ca.Function(f"rk4_step_{depth}", [Xc], [plain])
        half = level(depth + 1)
        # refine a step that starts inside (m1 < 0) and crosses at a stage or at its end
        crossed = ca.logic_and(m1 < 0, ca.mmax(ca.vertcat(m2, m3, m4, m_end)) >= 0)
        step = ca.if_else(crossed, half(half(Xc)), plain, True)
        return ca.Function(f"rk4_step_{depth}", [Xc], [step])

    return level(0)
