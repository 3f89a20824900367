"""The run's setup checks, before anything is integrated: the time-varying constraints validate
themselves over the run's interval, and the start must be a regular state of the flatness maps
and lie strictly inside every guard.

A mixin of :class:`~flatctl.engine.simulate.Simulator`, which owns the state it reads.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InfeasibleStartError
from ..model.jit import Buffered
from .cascade import ClosedLoop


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

    def _check_start(
        self, X0: np.ndarray, t0: float, kinds: tuple[str, ...] = ("output", "input", "state")
    ) -> None:
        # The compiled (or virtual-machine) outputs function, through its buffer: one C call
        # for the guards and the regularity values of the flatness maps (a singular plant state
        # is named by the plant's own check, before any constraint).
        if "outputs" not in self._maps:
            self._maps["outputs"] = Buffered(self.functions.outputs, (0, 1), (1, 2))
        g, regular = self._maps["outputs"](np.asarray(X0, float), np.array([t0]))
        if regular.size and not np.all(regular > 0):
            self.cascade.system.check_state(X0[: self.loop.n_plant], t0, "initial state")
        if not self.loop.guards:
            return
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
