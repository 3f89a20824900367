"""The run's setup checks, before anything is integrated: the time-varying constraints validate
themselves over the run's interval, the start must be a regular state of the flatness maps and
lie strictly inside every guard, and the closed loop's vector field must be finite there (a law
that inverts a singular matrix at the start is named, not left to the integrator's first step).

A mixin of :class:`~flatctl.engine.simulate.Simulator`, which owns the state it reads.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InfeasibleStartError, SingularityError
from ..layers.base import Layer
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

    def _check_field(self, X0: np.ndarray, t0: float) -> None:
        """The closed loop's vector field at the start, finite; else a
        :class:`~flatctl.errors.SingularityError` naming the cause (a layer's answer to
        :meth:`~flatctl.layers.base.Layer.singular_start`), the time and the entries."""
        if "rhs" not in self._maps:
            self._maps["rhs"] = Buffered(self.functions.rhs, (0, 1), (0,))
        (field,) = self._maps["rhs"](np.asarray(X0, float), np.array([t0]))
        field = field.reshape(-1)
        if np.all(np.isfinite(field)):
            return
        loop = self.loop
        n = loop.n_plant
        slices = {owner: where for owner, _, where, _ in loop.initializers}
        causes = []
        for layer in getattr(self.cascade, "layers", ()):
            if isinstance(layer, Layer):
                where = slices.get(layer.name)
                state = X0[where] if where is not None else np.zeros(0)
                cause = layer.singular_start(self.cascade.system, X0[:n], state, t0)
                if cause:
                    causes.append(cause)
        bad = [
            f"d{loop.state_labels[i]}/dt = {field[i]}" for i in np.flatnonzero(~np.isfinite(field))
        ]
        shown = ", ".join(bad[:6]) + (f" and {len(bad) - 6} more" if len(bad) > 6 else "")
        cause = "; ".join(causes) if causes else "no layer names a cause"
        err = SingularityError(
            f"the closed loop's law is not defined at the start t = {t0:g} s: {cause}. Its "
            f"vector field there is not finite ({shown}; x0 = {np.round(X0[:n], 6).tolist()})"
        )
        err.time = t0
        raise err
