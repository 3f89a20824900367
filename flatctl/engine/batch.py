"""A fleet as one ODE: copies of one cascade's closed loop stacked and integrated by one CVODES
call.

``robots`` copies of a closed loop from different starts are stacked into one ODE (a
block-diagonal Jacobian) on the guarded vector field that :func:`flatctl.simulate` integrates
(NaN outside the strict sets, so no accepted step of the batch crosses a strict constraint of any
robot), integrated on the output grid by one CVODES call, and every robot's flat output and guards
are then evaluated by one mapped function. Strict feasibility is checked at every sample, as
``simulate`` checks it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..errors import ConfigurationError, ConstraintViolation, IntegrationError
from ..model.jit import JIT_OPTIONS, compiling
from .integrator import RUN_DEFAULTS, IntegratorOptions
from .preflight import start_functions, start_state
from .result import grid_steps

__all__ = ["BatchRun", "BatchSimulator", "check_batch", "perturbed_starts"]


def perturbed_starts(x0: Any, count: int, seed: int = 0) -> np.ndarray:
    """Starts for a fleet: ``x0`` with its first two entries moved by up to 0.1 each (units of
    those states), uniformly, from ``numpy.random.default_rng(seed)``.

    Parameters
    ----------
    x0 : array_like, shape (n,)
        The nominal start.
    count : int
        Number of starts.
    seed : int
        Seed of the generator.

    Returns
    -------
    ndarray, shape (count, n)
    """
    x0 = np.asarray(x0, dtype=float)
    rng = np.random.default_rng(seed)
    scale = np.zeros(x0.size)
    scale[: min(x0.size, 2)] = 0.1
    return x0 + rng.uniform(-1.0, 1.0, (count, x0.size)) * scale


@dataclass
class BatchRun:
    """One run of a fleet.

    Attributes
    ----------
    times : ndarray, shape (N,)
        Sample times (s).
    y : ndarray, shape (robots, N, m)
        Flat outputs.
    guards : ndarray, shape (n_guards, robots, N)
        Guard values (strict constraints must stay < 0).
    rmse : float
        Tracking error over all robots and samples, ``sqrt(mean ||y - r||^2)`` (units of ``y``).
    max_violation : float
        Largest guard value (``-inf`` without guards).
    """

    times: np.ndarray
    y: np.ndarray
    guards: np.ndarray
    rmse: float
    max_violation: float


class BatchSimulator:
    """``robots`` copies of ``cascade``'s closed loop as one CVODES integration (built once).

    Parameters
    ----------
    cascade : Cascade
        The controller and plant each robot runs.
    robots : int
        Fleet size, >= 1.
    t_final : float
        Run length (s), on the output grid.
    dt : float, optional
        Output spacing (s); default 1e-3.
    rtol, atol : float
        CVODES tolerances.
    jit : bool
        Compile the stacked vector field to C.
    reference : Reference, optional
        What the robots track, for :attr:`BatchRun.rmse` (NaN without one).

    Raises
    ------
    ConfigurationError
        A fleet size below 1 or a ``t_final`` off the output grid.
    """

    def __init__(
        self,
        cascade: Any,
        robots: int,
        t_final: float,
        *,
        dt: float | None = None,
        rtol: float = RUN_DEFAULTS.rtol,
        atol: float = RUN_DEFAULTS.atol,
        jit: bool = False,
        reference: Any = None,
    ) -> None:
        if int(robots) < 1:
            raise ConfigurationError(f"BatchSimulator: robots must be >= 1, got {robots}")
        self.cascade, self.robots = cascade, int(robots)
        loop = cascade.closed_loop
        self.loop = loop
        nX = loop.n_states
        h = float(dt or RUN_DEFAULTS.dt)
        n_out = grid_steps(0.0, float(t_final), h, "BatchSimulator")
        self.times = h * np.arange(n_out + 1)
        X = ca.SX.sym("X", nX * self.robots)
        t = ca.SX.sym("t")
        ode = ca.vertcat(
            *[loop.guarded_rhs(X[i * nX : (i + 1) * nX], t) for i in range(self.robots)]
        )
        # a stacked fleet takes more steps per output interval than one robot
        budget = 10 * RUN_DEFAULTS.max_num_steps
        opts: dict[str, Any] = IntegratorOptions(rtol, atol, budget).cvodes()
        if jit:
            opts.update(JIT_OPTIONS)
        with compiling(jit):
            self._integrator = ca.integrator(
                "batch_cvodes",
                "cvodes",
                {"x": X, "t": t, "ode": ode},
                0.0,
                list(self.times[1:]),
                opts,
            )
        xs, ts = ca.SX.sym("x", nX), ca.SX.sym("t")
        sig = loop.signals.call({"X": xs, "t": ts})
        self._metrics = ca.Function("batch_metrics", [xs, ts], [sig["y"], sig["guards"]]).map(
            self.robots * (n_out + 1)
        )
        self._reference = None if reference is None else reference.numeric(self.times)
        self._t_all = np.tile(self.times, self.robots)[None, :]
        self._start_functions = start_functions(loop)

    def run(self, x0s: Any) -> BatchRun:
        """Run the fleet from the plant starts ``x0s``, shape ``(robots, n)``.

        Raises
        ------
        ConfigurationError
            A start of the wrong size or with a non-finite entry (the robot named).
        InfeasibleStartError
            A robot starts on or outside a constraint (the robot, constraint and value named).
        SingularityError
            A robot starts where its flatness maps are singular, or where the closed loop's law
            is not defined (a layer's ``M`` singular: the robot and the layer named), as
            :func:`flatctl.simulate` refuses it (:func:`flatctl.engine.preflight.start_state`).
        IntegrationError
            CVODES failed (e.g. no step of some robot can stay inside its strict sets).
        ConstraintViolation
            A robot's sample is outside a strict constraint (the robot, time and value named).
        """
        x0s = np.asarray(x0s, dtype=float)
        if x0s.shape[0] != self.robots:
            raise ConfigurationError(
                f"BatchSimulator.run: {x0s.shape[0]} starts for a fleet of {self.robots}"
            )
        nX, N = self.loop.n_states, self.times.size
        loop, system = self.loop, self.cascade.system
        starts = []
        for robot, x in enumerate(x0s):
            who = f"batch robot {robot}: "
            x = system.check_state(x, 0.0, f"{who}initial state")
            starts.append(start_state(self.cascade, loop, x, 0.0, *self._start_functions, who))
        X0 = np.concatenate(starts)
        try:
            out = np.asarray(self._integrator(x0=X0)["xf"])
        except RuntimeError as exc:
            raise IntegrationError(
                f"batch of {self.robots} robots: CVODES failed: {exc}", time=None, state=X0
            ) from exc
        full = np.hstack([X0[:, None], out])
        per_robot = full.reshape(self.robots, nX, N).transpose(1, 0, 2).reshape(nX, -1)
        y, guards = (np.asarray(v) for v in self._metrics(per_robot, self._t_all))
        guards = guards.reshape(guards.shape[0], self.robots, N)
        check_batch(self.loop, guards, self.times)
        y = y.T.reshape(self.robots, N, -1)
        if self._reference is None:
            rmse = math.nan
        else:
            err = y - self._reference[None, :, :]
            rmse = float(np.sqrt(np.mean(np.sum(err**2, axis=2))))
        return BatchRun(
            times=self.times,
            y=y,
            guards=guards,
            rmse=rmse,
            max_violation=float(guards.max()) if guards.size else -math.inf,
        )


def check_batch(loop: Any, guards: np.ndarray, times: np.ndarray) -> None:
    """Raise :class:`ConstraintViolation` at the first sample where a robot of a batch lost a
    strict constraint, as ``simulate`` would.

    Parameters
    ----------
    loop : ClosedLoop
        The robots' closed loop (its strict guard indices and labels).
    guards : ndarray, shape (n_guards, robots, N)
        Guard values.
    times : ndarray, shape (N,)
        Sample times (s).
    """
    strict = loop.strict_indices()
    if not strict:
        return
    lost = ~(guards[strict] < 0)
    if not lost.any():
        return
    i = int(np.argmax(lost.any(axis=(0, 1))))  # the first sample where any robot lost one
    j, robot = (int(k) for k in np.argwhere(lost[:, :, i])[0])
    kind, layer, label = loop.guard_labels()[strict[j]]
    value = float(guards[strict[j], robot, i])
    raise ConstraintViolation(
        f"batch robot {robot} at t = {times[i]:.4f} s: {kind} constraint {label} of {layer} = "
        f"{value:.4g} (must stay < 0)",
        time=float(times[i]),
        constraint=label,
        value=value,
    )
