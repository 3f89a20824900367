"""The run's setup checks, before anything is integrated: the time-varying constraints validate
themselves over the run's interval, the start must be a regular state of the flatness maps and
lie strictly inside every guard, and the closed loop's vector field must be finite there (a law
that inverts a singular matrix at the start is named, not left to the integrator's first step).

:func:`start_state` is the one sequence of start checks, shared by every way a closed loop
starts: :func:`flatctl.simulate` (a :class:`~flatctl.engine.simulate.Simulator`, through
:class:`StartChecks`), a fleet of cascades (:class:`~flatctl.engine.network.FleetCascade`, whose
agents' layers are asked about their own plant's state), the batch
(:class:`~flatctl.engine.batch.BatchSimulator`, robot by robot) and the sampled-data controller
(:class:`~flatctl.deploy.controller.SampledController`, at its first measurement and at every
restart).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..errors import InfeasibleStartError, SingularityError
from ..model.jit import Buffered
from .cascade import ClosedLoop

__all__ = ["StartChecks", "check_field", "check_start", "start_functions", "start_state"]

#: ``(X, t) -> (guards, regular)``: the stacked guards and the flatness maps' regularity values.
Outputs = Callable[[np.ndarray, np.ndarray], Sequence[np.ndarray]]
#: ``(X, t) -> (Xdot,)``: the closed loop's plain vector field.
Field = Callable[[np.ndarray, np.ndarray], Sequence[np.ndarray]]


def start_functions(loop: ClosedLoop) -> tuple[Outputs, Field]:
    """The two functions the start checks evaluate, on CasADi's virtual machine, for a caller
    without compiled ones (the batch): ``(X, t) -> (guards, regular)`` and ``(X, t) ->
    (Xdot,)``.

    Parameters
    ----------
    loop : ClosedLoop
        The closed loop.
    """
    signals = loop.signals
    outputs = Buffered(signals, (0, 1), (signals.index_out("guards"), signals.index_out("regular")))
    return outputs, Buffered(loop.rhs, (0, 1), (0,))


def check_start(
    loop: ClosedLoop,
    system: Any,
    outputs: Outputs,
    X0: np.ndarray,
    t0: float,
    kinds: tuple[str, ...] = ("output", "input", "state"),
    who: str = "",
) -> None:
    """The start regular and strictly inside every guard of ``kinds``.

    Parameters
    ----------
    loop : ClosedLoop
        The closed loop (its guards and their labels).
    system : FlatSystem
        The loop's plant (a singular state is named by its own check, before any constraint).
    outputs : callable
        ``(X, t) -> (guards, regular)`` (compiled or not).
    X0 : numpy.ndarray, shape (n_states,)
        The closed-loop start.
    t0 : float
        Its time (s).
    kinds : tuple of str
        The guards checked.
    who : str
        What starts, put before the message (``"batch robot 2: "``).

    Raises
    ------
    SingularityError
        The plant's flatness maps are singular at the start.
    InfeasibleStartError
        The start is on or outside a guard of ``kinds``, named with its value.
    """
    X0 = np.asarray(X0, float)
    g, regular = outputs(X0, np.array([t0]))
    if regular.size and not np.all(regular > 0):
        what = f"{who}initial state" if who else "initial state"
        system.check_state(X0[: loop.n_plant], t0, what)
    if not loop.guards:
        return
    g = np.asarray(g).reshape(-1)
    if np.all(g < 0):
        return
    labels = loop.guard_labels()
    for i, value in enumerate(g):
        if labels[i][0] in kinds and not value < 0:
            kind, layer, label = labels[i]
            raise InfeasibleStartError(
                f"{who}the start is outside the {kind} constraint {label} of {layer} at "
                f"t = {t0:g} s: value {value:.6g} must be < 0 "
                f"(x0 = {np.round(X0[: loop.n_plant], 6).tolist()})"
            )


def check_field(loop: ClosedLoop, rhs: Field, X0: np.ndarray, t0: float, who: str = "") -> None:
    """The closed loop's vector field at the start, finite; else a
    :class:`~flatctl.errors.SingularityError` naming the cause (each layer's answer to
    :meth:`~flatctl.layers.base.Layer.singular_start`, asked about its own plant's state: an
    agent's layers about their agent's), the time and the entries.

    Parameters
    ----------
    loop : ClosedLoop
        The closed loop (its parts, layer state slices and state labels).
    rhs : callable
        ``(X, t) -> (Xdot,)``, the plain field (compiled or not).
    X0 : numpy.ndarray, shape (n_states,)
        The closed-loop start, layer states initialised.
    t0 : float
        Its time (s).
    who : str
        What starts, put before the message.

    Raises
    ------
    SingularityError
        The field is not finite at the start (``.time`` is ``t0``).
    """
    X0 = np.asarray(X0, float)
    (field,) = rhs(X0, np.array([t0]))
    field = np.asarray(field).reshape(-1)
    if np.all(np.isfinite(field)):
        return
    n = loop.n_plant
    slices = {owner: where for owner, _, where, _ in loop.initializers}
    causes = []
    for part in loop.parts:
        x = X0[part.states]
        for layer in part.layers:
            where = slices.get(layer.name)
            state = X0[where] if where is not None else np.zeros(0)
            cause = layer.singular_start(part.system, x, state, t0)
            if cause:
                causes.append(cause)
    bad = [f"d{loop.state_labels[i]}/dt = {field[i]}" for i in np.flatnonzero(~np.isfinite(field))]
    shown = ", ".join(bad[:6]) + (f" and {len(bad) - 6} more" if len(bad) > 6 else "")
    cause = "; ".join(causes) if causes else "no layer names a cause"
    err = SingularityError(
        f"{who}the closed loop's law is not defined at the start t = {t0:g} s: {cause}. Its "
        f"vector field there is not finite ({shown}; x0 = {np.round(X0[:n], 6).tolist()})"
    )
    err.time = t0
    raise err


def start_state(
    cascade: Any,
    loop: ClosedLoop,
    x0: np.ndarray,
    t0: float,
    outputs: Outputs,
    rhs: Field,
    who: str = "",
) -> np.ndarray:
    """The closed-loop start ``X0`` from the plant state ``x0``, checked as every run starts.

    In order: the output constraints and regularity on the plant state alone (the input layer's
    initial state is undefined on an output boundary), the layers' initial states (finite), every
    guard, and the vector field (:func:`check_start`, :func:`check_field`).

    Parameters
    ----------
    cascade : Cascade
        The controller (its plant and layer initialisers).
    loop : ClosedLoop
        Its closed loop, already built.
    x0 : numpy.ndarray, shape (n,)
        Plant state, of the right size and finite.
    t0 : float
        Start time (s).
    outputs, rhs : callable
        See :func:`check_start` and :func:`check_field`.
    who : str
        What starts, put before every message (``"batch robot 2: "``, ``"controller: "``).

    Returns
    -------
    numpy.ndarray, shape (n_states,)

    Raises
    ------
    InfeasibleStartError, SingularityError
        See :func:`check_start` and :func:`check_field`.
    """
    system = cascade.system
    plant_only = np.r_[x0, np.zeros(loop.n_states - loop.n_plant)]
    check_start(loop, system, outputs, plant_only, t0, ("output", "state"), who)
    X0 = cascade._initial_state(loop, x0, t0)
    if not np.all(np.isfinite(X0)):
        raise InfeasibleStartError(
            f"{who}the controller's initial state at t = {t0:g} s is not finite: {X0.tolist()}"
        )
    check_start(loop, system, outputs, X0, t0, who=who)
    check_field(loop, rhs, X0, t0, who)
    return X0


class StartChecks:
    """Checks a :class:`~flatctl.engine.simulate.Simulator` runs before it integrates."""

    loop: ClosedLoop
    cascade: Any
    functions: Any
    _maps: dict
    _validated: set[tuple[float, float]]

    def _validate_constraints(self, t0: float, t_final: float) -> None:
        """Let constraints with time-varying parameters check themselves over the run (crossed
        bounds, a radius that turns negative) before anything is integrated."""
        if (t0, t_final) in self._validated:  # constraints are immutable: once per interval
            return
        self.loop.validate_time_varying(t0, t_final)
        self._validated.add((t0, t_final))

    def _start_state(self, x0: np.ndarray, t0: float) -> np.ndarray:
        """:func:`start_state` through the run's (compiled or virtual-machine) functions and
        their buffers: one call each for the guards and regularity, and for the field."""
        if "outputs" not in self._maps:
            self._maps["outputs"] = Buffered(self.functions.outputs, (0, 1), (1, 2))
            self._maps["rhs"] = Buffered(self.functions.rhs, (0, 1), (0,))
        return start_state(
            self.cascade, self.loop, x0, t0, self._maps["outputs"], self._maps["rhs"]
        )
