"""The defaults of a run and the CVODES options of every adaptive integration, in one place.

:data:`RUN_DEFAULTS` is the one copy of a run's settings (method, output spacing, tolerances, step
budget, RK4 refinement, compilation) that :func:`~flatctl.simulate`, its ``Simulator``, a scenario
file's ``[simulation]`` table, the sampled-data controller, the fleet and the NMPC's plant read;
:class:`IntegratorOptions` turns the tolerances into CVODES options.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ConfigurationError, FlatctlWarning

__all__ = [
    "METHODS",
    "MULTISTEP",
    "RUN_DEFAULTS",
    "IntegratorOptions",
    "MethodFallbackWarning",
    "RunDefaults",
    "resolve_method",
]

MULTISTEP = ("bdf", "adams")  # CVODES' linear multistep families (IntegratorOptions.multistep)
#: A run's integration methods: ``"auto"`` (the default: the compiled Dormand-Prince driver on
#: the compiled path, CVODES on the virtual machine), CVODES, fixed-step RK4, the compiled
#: Dormand-Prince 5(4) driver.
METHODS = ("auto", "cvodes", "rk4", "dopri5")


class MethodFallbackWarning(FlatctlWarning):
    """A run with the default method (``"auto"``) failed under dopri5 and was rerun from the
    start with CVODES, whose result is returned (``result.meta["fallback"]`` holds dopri5's
    error). Near a strict boundary that the trajectory grazes, the explicit pair's solution
    can reach the boundary where CVODES' stays inside; ask for ``method="dopri5"`` to get its
    error instead, or for ``method="cvodes"`` to skip the first attempt."""


def resolve_method(method: str, compiled: bool) -> str:
    """The method a run integrates with: ``"auto"`` is ``"dopri5"`` on the compiled path and
    ``"cvodes"`` on CasADi's virtual machine (``jit=False``, ``FLATCTL_COMPILE=0`` or no C
    compiler, which warns); any other method is itself."""
    if method == "auto":
        return "dopri5" if compiled else "cvodes"
    return method


@dataclass(frozen=True)
class RunDefaults:
    """The default settings of a closed-loop run (read-only; :data:`RUN_DEFAULTS` is the one copy).

    Attributes
    ----------
    method : str
        ``"auto"`` (:func:`resolve_method`: ``"dopri5"`` compiled, ``"cvodes"`` on the virtual
        machine), ``"cvodes"`` (adaptive BDF with AD Jacobians), ``"rk4"`` or ``"dopri5"`` (the
        compiled Dormand-Prince 5(4) driver of :mod:`flatctl.engine.dopri5`).
    dt : float
        Output sample spacing for CVODES, step for RK4 (s): 1 kHz.
    rtol, atol : float
        Relative and absolute tolerances (CVODES and dopri5).
    max_num_steps : int
        Step budget per integrator call (CVODES; dopri5: between two output samples).
    multistep : str
        CVODES' linear multistep family: ``"bdf"`` or ``"adams"``.
    rk4_refine : int
        RK4: the most times a step that would leave a strict set is halved.
    jit : bool or None
        Compiled closed loop: ``None`` where a C compiler exists.
    """

    method: str = "auto"
    dt: float = 1e-3
    rtol: float = 1e-8
    atol: float = 1e-10
    max_num_steps: int = 20000
    multistep: str = "bdf"
    rk4_refine: int = 10
    jit: bool | None = None


#: The one copy of a run's defaults.
RUN_DEFAULTS = RunDefaults()


@dataclass(frozen=True)
class IntegratorOptions:
    """Tolerances, step budget and multistep family of CVODES (with AD Jacobians).

    Used by :func:`~flatctl.engine.simulate.simulate`, the sampled-data controller's prediction and
    the
    bench's batched fleet, so the three integrate the same way.

    Parameters
    ----------
    rtol, atol : float
        Relative and absolute tolerances (> 0; ``atol`` in the units of each state).
    max_num_steps : int
        Step budget per integrator call (> 0).
    multistep : {"bdf", "adams"}
        CVODES' linear multistep family: variable-order BDF (orders 1-5, for stiff problems;
        the default) or Adams-Moulton (orders 1-12), both with Newton iterations on the AD
        Jacobian. On the WMR paper scenario Adams takes about a fifth fewer steps (the steps are
        set by accuracy there, not by stability); near a sharp barrier BDF is the safe choice.

    Raises
    ------
    ConfigurationError
        A tolerance that is not positive and finite, a step budget below 1, another family.
    """

    rtol: float = RUN_DEFAULTS.rtol
    atol: float = RUN_DEFAULTS.atol
    max_num_steps: int = RUN_DEFAULTS.max_num_steps
    multistep: str = RUN_DEFAULTS.multistep

    def __post_init__(self) -> None:
        for name in ("rtol", "atol"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise ConfigurationError(f"{name} must be positive and finite, got {value!r}")
        if not (int(self.max_num_steps) == self.max_num_steps and self.max_num_steps >= 1):
            raise ConfigurationError(
                f"max_num_steps must be a positive integer, got {self.max_num_steps!r}"
            )
        if self.multistep not in MULTISTEP:
            raise ConfigurationError(
                f"multistep must be one of {MULTISTEP}, got {self.multistep!r}"
            )

    def cvodes(self) -> dict[str, Any]:
        """The options dictionary of ``casadi.integrator(..., "cvodes", ...)``."""
        return {
            "abstol": float(self.atol),
            "reltol": float(self.rtol),
            "max_num_steps": int(self.max_num_steps),
            "linear_multistep_method": self.multistep,
            "disable_internal_warnings": True,
            "show_eval_warnings": False,  # the guard's NaN is expected: CVODES retries
        }
