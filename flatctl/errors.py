"""Exceptions and warnings raised by flatctl.

Every error is a subclass of :class:`FlatctlError`, so ``except FlatctlError`` catches everything
the library raises on purpose. Each message names the cause, the time (where one applies) and the
offending value.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "AlgebraicLoopError",
    "ConfigurationError",
    "ConstraintViolation",
    "FlatctlError",
    "FlatctlWarning",
    "FlatnessError",
    "GeometryError",
    "HorizonWarning",
    "InfeasibleQPError",
    "InfeasibleStartError",
    "IntegrationError",
    "MissingExtraError",
    "NonConvexConstraintError",
    "ReferenceSmoothnessError",
    "ScenarioError",
    "SingularityError",
    "UnknownPluginError",
]


class FlatctlError(Exception):
    """Base class of every error flatctl raises.

    Attributes
    ----------
    time : float or None
        The time (s) of the failure, where one applies (errors raised during a run set it).
    """

    time: float | None = None


class ConfigurationError(FlatctlError, ValueError):
    """A parameter, shape or setting is invalid (wrong size, NaN, non-Hurwitz poles, ...)."""


class NonConvexConstraintError(ConfigurationError):
    """A constraint failed the convexity spot check (a Hessian with a negative eigenvalue)."""


class ReferenceSmoothnessError(ConfigurationError):
    """A reference is less smooth in time than the flat order of the system requires."""


class AlgebraicLoopError(ConfigurationError):
    """A cascade's signal graph has a cycle or a signal nobody produces."""


class ScenarioError(ConfigurationError):
    """A scenario file is malformed; the message gives the file, line and field."""


class GeometryError(ConfigurationError):
    """Degenerate geometry of a keep-out or separation constraint: a reference through an
    obstacle's centre, two agents' references crossing (the separating normal is undefined),
    named with the obstacle or pair and the time."""


class UnknownPluginError(ConfigurationError, KeyError):
    """A plug-in name is not registered; the message lists the known ones."""

    def __str__(self) -> str:  # KeyError would print the repr of the message
        return str(self.args[0]) if self.args else ""


class MissingExtraError(FlatctlError, ImportError):
    """A feature needs an optional dependency that is not installed; the message names the extra.

    Parameters
    ----------
    module : str
        The module that could not be imported (``"distributed"``, ``"optuna"``, ...); also kept
        as ``name`` (as :class:`ImportError` does) and ``module``.
    extra : str
        The optional-dependency group that brings it (``"sweep"``, ``"tune"``); also kept as
        ``extra``.
    purpose : str
        What needed it (``"flatctl campaign --workers 2"``, ``"flatctl tune"``).
    """

    def __init__(self, module: str, extra: str, purpose: str) -> None:
        super().__init__(
            f"{purpose} needs the Python package {module!r}, which is not installed: it comes "
            f"with the optional dependencies flatctl[{extra}] (pip install 'flatctl[{extra}]')",
            name=module,
        )
        self.module, self.extra, self.purpose = module, extra, purpose


class FlatnessError(FlatctlError):
    """A system fails a flatness check of :meth:`FlatSystem.verify`."""


class InfeasibleStartError(FlatctlError):
    """The initial state violates an output or input constraint at ``t = t0``, or the
    controller's initial state cannot be computed there (not finite, no input strictly inside,
    an optimal input start that did not converge)."""


class SingularityError(FlatctlError):
    """A state lies where the flatness maps are undefined (WMR speed 0, quadrotor thrust 0)."""


class _RunError(FlatctlError):
    """An error raised during a run; carries the partial :class:`~flatctl.engine.result.Result`."""

    def __init__(self, message: str, *, time: float | None = None, partial: Any = None) -> None:
        super().__init__(message)
        self.time = time
        self.partial = partial


class ConstraintViolation(_RunError):
    """A constraint reached or crossed zero during a run (strict feasibility lost).

    Parameters
    ----------
    message : str
        What failed, naming the constraint, its layer, the time and the value.
    time : float, optional
        Time of the first sample where the constraint was lost (s); also kept as ``time``.
    constraint : str, optional
        Label of the inequality (e.g. ``"Box.upper[1]"``); also kept as ``constraint``.
    value : float, optional
        Its value there (``>= 0``, or past a relaxed barrier's tolerance); also kept as
        ``value``.
    partial : Result, optional
        The run up to and including that sample; also kept as ``partial``.
    """

    def __init__(
        self,
        message: str,
        *,
        time: float | None = None,
        constraint: str | None = None,
        value: float | None = None,
        partial: Any = None,
    ) -> None:
        super().__init__(message, time=time, partial=partial)
        self.constraint = constraint
        self.value = value


class IntegrationError(_RunError):
    """The integrator failed (CVODES flag, non-finite state); carries state and partial result.

    Parameters
    ----------
    message : str
        What failed, naming the method, the time and the integrator's message.
    time : float, optional
        Time at which the integration failed (s); also kept as ``time``.
    state : numpy.ndarray, optional
        The state there (the closed-loop state, plant then layer states, for a cascade; the
        plant state for a baseline); also kept as ``state``.
    partial : Result, optional
        The run up to the last sample integrated; also kept as ``partial``.
    """

    def __init__(
        self, message: str, *, time: float | None = None, state: Any = None, partial: Any = None
    ) -> None:
        super().__init__(message, time=time, partial=partial)
        self.state = state


class InfeasibleQPError(_RunError):
    """A safety filter's quadratic program has no solution at a sample (no slack allowed).

    Parameters
    ----------
    message : str
        What failed, naming the controller, the time, the rows left violated and the state.
    time : float, optional
        The sample time (s); also kept as ``time``.
    rows : list of str, optional
        Labels of the constraint rows the solver's answer violates; also kept as ``rows``.
    state : numpy.ndarray, optional
        The plant state there; also kept as ``state``.
    partial : Result, optional
        The run up to that sample; also kept as ``partial``.
    """

    def __init__(
        self,
        message: str,
        *,
        time: float | None = None,
        rows: list[str] | None = None,
        state: Any = None,
        partial: Any = None,
    ) -> None:
        super().__init__(message, time=time, partial=partial)
        self.rows = list(rows or [])
        self.state = state


class FlatctlWarning(UserWarning):
    """Base class of flatctl's warnings."""


class HorizonWarning(FlatctlWarning):
    """A baseline's prediction horizon runs past the end of its reference.

    A :class:`~flatctl.model.reference.SplineReference` holds its end value after its last knot,
    so a predictive controller whose horizon reaches past it sees the reference stop and brakes
    ahead of the end: its tracking error then measures the reference's end, not the controller.
    Extend the reference past ``t_final`` plus the horizon, or shorten the horizon.
    """
