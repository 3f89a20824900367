"""The CVODES options of every adaptive integration of a closed loop, in one place."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ConfigurationError

__all__ = ["IntegratorOptions"]


@dataclass(frozen=True)
class IntegratorOptions:
    """Tolerances and step budget of CVODES (adaptive BDF with AD Jacobians).

    Used by :func:`~flatctl.engine.simulate.simulate`, the sampled-data controller's prediction and
    the
    bench's batched fleet, so the three integrate the same way.

    Parameters
    ----------
    rtol, atol : float
        Relative and absolute tolerances (> 0; ``atol`` in the units of each state).
    max_num_steps : int
        Step budget per integrator call (> 0).

    Raises
    ------
    ConfigurationError
        A tolerance that is not positive and finite, a step budget below 1.
    """

    rtol: float = 1e-8
    atol: float = 1e-10
    max_num_steps: int = 20000

    def __post_init__(self) -> None:
        for name in ("rtol", "atol"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise ConfigurationError(f"{name} must be positive and finite, got {value!r}")
        if not (int(self.max_num_steps) == self.max_num_steps and self.max_num_steps >= 1):
            raise ConfigurationError(
                f"max_num_steps must be a positive integer, got {self.max_num_steps!r}"
            )

    def cvodes(self) -> dict[str, Any]:
        """The options dictionary of ``casadi.integrator(..., "cvodes", ...)``."""
        return {
            "abstol": float(self.atol),
            "reltol": float(self.rtol),
            "max_num_steps": int(self.max_num_steps),
            "disable_internal_warnings": True,
            "show_eval_warnings": False,  # the guard's NaN is expected: CVODES retries
        }
