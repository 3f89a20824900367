"""Closed-loop simulation: :func:`simulate` and the :class:`Simulator` it keeps per options, which
builds the vector field once and runs it from a start to a final time.

Strict feasibility is checked at every output sample (and every RK4 step): the barrier law stays
finite and flips sign past a boundary (theory §1), so without this check a trajectory could leave
the feasible set silently. The run's jobs live in their own modules: the checks before it starts
(:mod:`flatctl.engine.preflight`), the CVODES and RK4 drivers (:mod:`flatctl.engine.drivers`),
the Result and the failure reports (:mod:`flatctl.engine.assembly`).
"""

from __future__ import annotations

import time as _time
import warnings
from typing import Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from ..errors import ConfigurationError, ConstraintViolation, IntegrationError
from ..model.jit import Buffered
from .assembly import Assembly, _integration_message
from .cascade import Cascade, ClosedLoop
from .checks import check_cascade, warn_findings
from .compiled import use_compiled_for
from .drivers import Drivers
from .integrator import (
    METHODS,
    RUN_DEFAULTS,
    IntegratorOptions,
    MethodFallbackWarning,
    resolve_method,
)
from .loop_functions import loop_functions
from .preflight import StartChecks
from .result import Result, grid_steps

__all__ = ["Simulator", "simulate"]

_VERIFIED: set[type] = set()  # plant classes whose flatness maps were verified in this process


class Simulator(StartChecks, Drivers, Assembly):
    """Integrates a cascade's closed loop; built once per (method, step, tolerances) and reused.

    Parameters
    ----------
    cascade : Cascade
    method : {"auto", "cvodes", "rk4", "dopri5"}
        ``"auto"``: dopri5 on the compiled path, CVODES on the virtual machine.
    dt : float, optional
        RK4 step (s); default 1e-3. For CVODES and dopri5, the output sample spacing (default
        1e-3, 1 kHz).
    rtol, atol : float
        CVODES (and dopri5) tolerances.
    max_num_steps : int
        CVODES step budget per output chunk.
    multistep : {"bdf", "adams"}
        CVODES' multistep family (:class:`~flatctl.engine.integrator.IntegratorOptions`).
    chunk : float
        After a failure the run is repeated in chunks of this length (s), so the partial result
        keeps everything up to the chunk that fails.
    rk4_refine : int
        RK4: the most times a step that would leave a strict set is halved (default 10, i.e.
        down to ``dt / 1024``; 0: plain fixed steps; :func:`flatctl.engine.rk4.rk4_step`).
    jit : bool, optional
        Run the closed loop compiled: its vector field, Jacobian and signal functions generated
        as C, compiled (:data:`~flatctl.engine.compiled.FLAGS`) and cached on disk under a hash
        of the source (:mod:`flatctl.engine.compiled`; a rerun in a new process compiles
        nothing). ``None`` (default): compiled where a C compiler exists, else CasADi's virtual
        machine with a :class:`~flatctl.engine.compiled.CompilerMissingWarning`; ``False``: the
        virtual machine.
    """

    def __init__(
        self,
        cascade: Cascade,
        method: str = RUN_DEFAULTS.method,
        dt: float | None = None,
        rtol: float = RUN_DEFAULTS.rtol,
        atol: float = RUN_DEFAULTS.atol,
        max_num_steps: int = RUN_DEFAULTS.max_num_steps,
        chunk: float = 0.1,
        jit: bool | None = RUN_DEFAULTS.jit,
        rk4_refine: int = RUN_DEFAULTS.rk4_refine,
        multistep: str = RUN_DEFAULTS.multistep,
    ) -> None:
        if method not in METHODS:
            raise ConfigurationError(f"simulate: method must be one of {METHODS}, got {method!r}")
        self.cascade, self.method = cascade, method
        self.dt = RUN_DEFAULTS.dt if dt is None else float(dt)
        if not (self.dt > 0 and np.isfinite(self.dt)):
            raise ConfigurationError(f"simulate: dt must be positive, got {dt}")
        self.options = IntegratorOptions(rtol, atol, max_num_steps, multistep)
        self.rtol, self.atol, self.max_num_steps = float(rtol), float(atol), int(max_num_steps)
        self.chunk_steps = max(1, round(chunk / self.dt))
        if not (isinstance(rk4_refine, int | np.integer) and 0 <= rk4_refine <= 30):
            raise ConfigurationError(
                f"simulate: rk4_refine must be an integer in 0..30, got {rk4_refine!r}"
            )
        self.rk4_refine = int(rk4_refine)
        self.loop: ClosedLoop = cascade.closed_loop
        self.compiled = use_compiled_for(method, jit, "simulate", "the closed loop")
        self.method = method = resolve_method(method, self.compiled)
        self.jit = self.compiled
        # the dopri5 driver is in the shared library (lifted numbers) and in the loop's own
        self.functions = loop_functions(self.loop, self.compiled)
        self._steppers: dict[tuple[int, bool], Buffered] = {}
        self._maps: dict[int, ca.Function] = {}
        self._validated: set[tuple[float, float]] = set()
        self.counts = {"steps": 0, "rhs": 0, "jacobians": 0}  # of the last run

    # ------------------------------------------------------------ run
    def run(self, x0: Any, t_final: float, t0: float = 0.0, progress: Any = None) -> Result:
        """Simulate from plant state ``x0`` at ``t0`` to ``t_final`` (s); see :func:`simulate`."""
        cascade, loop = self.cascade, self.loop
        t0, t_final = float(t0), float(t_final)
        if not (np.isfinite(t_final) and t_final > t0):
            raise ConfigurationError(
                f"simulate: t_final must be finite and > t0 = {t0:g}, got {t_final}"
            )
        n_total = grid_steps(t0, t_final, self.dt, "simulate")
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.size != loop.n_plant or not np.all(np.isfinite(x0)):
            cascade.system.check_state(x0, t0, "initial state")  # names the size or the entries
        self._validate_constraints(t0, t_final)
        # Regularity, the guards and the field at the start (engine/preflight.py), with the
        # layers' initial states: their time is the run's initialisation.
        start = _time.perf_counter()
        X0 = self._start_state(x0, t0)
        init_s = _time.perf_counter() - start
        self.counts = {"steps": 0, "rhs": 0, "jacobians": 0}
        states, failure = self._integrate(X0, t0, n_total, progress)
        times = t0 + self.dt * np.arange(states.shape[0])
        integrate_s = _time.perf_counter() - start
        result = self._result(times, states, integrate_s)
        self._check_run(result)
        result.meta["init_s"] = init_s
        result.meta["integrator"] = dict(self.counts)
        result.meta["total_s"] = _time.perf_counter() - start
        if failure is not None:
            tf, Xf, message, t_good = failure
            raise IntegrationError(
                _integration_message(self.method, tf, Xf, message, loop, t_good, (X0, t0)),
                time=tf,
                state=np.asarray(Xf),
                partial=result,
            )
        return result


@runtime_checkable
class Baseline(Protocol):
    """A controller that runs its own closed loop (:class:`flatctl.baselines.NMPC`): what
    :func:`simulate` accepts besides a :class:`~flatctl.engine.cascade.Cascade`."""

    def simulate(self, x0: Any, t_final: float, **options: Any) -> Result:
        """Run from ``x0`` to ``t_final`` (s) and return the :class:`Result`."""
        ...


def simulate(
    controller: Any,
    x0: Any,
    t_final: float,
    *,
    t0: float = 0.0,
    method: str = RUN_DEFAULTS.method,
    dt: float | None = None,
    rtol: float = RUN_DEFAULTS.rtol,
    atol: float = RUN_DEFAULTS.atol,
    max_num_steps: int = RUN_DEFAULTS.max_num_steps,
    rk4_refine: int = RUN_DEFAULTS.rk4_refine,
    jit: bool | None = RUN_DEFAULTS.jit,
    progress: Any = None,
    check: bool = True,
    verify: bool = True,
    multistep: str = RUN_DEFAULTS.multistep,
) -> Result:
    """Simulate a controller in closed loop with its plant.

    Parameters
    ----------
    controller : Cascade or baseline
        A :class:`~flatctl.engine.cascade.Cascade`, or any object with a ``simulate(x0, t_final,
        ...)``
        method returning a :class:`Result` (e.g. :class:`flatctl.baselines.NMPC`).
    x0 : array_like, shape (n,)
        Initial plant state.
    t_final : float
        Final time (s).
    t0 : float
        Initial time (s).
    method : {"auto", "cvodes", "rk4", "dopri5"}
        ``"auto"`` (default): the compiled Dormand-Prince 5(4) pair on the compiled path,
        CVODES on CasADi's virtual machine (``jit=False``, ``FLATCTL_COMPILE=0``, no C
        compiler); ``result.meta["method"]`` says which ran. ``"cvodes"``: adaptive BDF with
        AD Jacobians; ``"rk4"``: fixed-step RK4; ``"dopri5"``: the compiled adaptive
        Dormand-Prince 5(4) pair (:mod:`flatctl.engine.dopri5`: the whole run one C call, its
        output samples guarded like its stages; needs a C compiler).
    dt : float, optional
        Output sample spacing for CVODES and dopri5, step for RK4 (s); default 1e-3 (1 kHz).
    rtol, atol : float
        CVODES (and dopri5) tolerances.
    max_num_steps : int
        CVODES step budget per integrator call.
    multistep : {"bdf", "adams"}
        CVODES' linear multistep family: BDF (default) or Adams
        (:class:`~flatctl.engine.integrator.IntegratorOptions`; scenario key
        ``simulation.multistep``).
    rk4_refine : int
        RK4: a step whose stages or end point would leave a strict set is halved, up to this
        many times (default 10: down to ``dt / 1024``), as CVODES retries a shorter step there;
        0 gives plain fixed steps. See :func:`flatctl.engine.rk4.rk4_step`.
    jit : bool, optional
        Compiled closed loop (default where a C compiler exists; see :class:`Simulator`).
    progress : callable, optional
        Called with the completed fraction in [0, 1].
    check : bool
        Before the first run of an interval, compare the reference with the limits
        (:meth:`Cascade.check`) and warn with each finding
        (:class:`~flatctl.engine.checks.ReferenceWarning`); default True.
    verify : bool
        Check the plant's flatness maps numerically (:meth:`FlatSystem.verify`) once per plant
        class in a process, before its first run, so that a wrong ``reverse()`` fails at once
        with the map named; default True.

    Returns
    -------
    Result

    Raises
    ------
    ConfigurationError
        Wrong sizes, non-finite values, bad options.
    InfeasibleStartError
        The start violates an output or input constraint.
    SingularityError
        The start or the trajectory reaches a singular region of the flatness maps, or the
        closed loop's law is not defined at the start (a layer's matrix ``M`` singular there).
    ConstraintViolation
        A strict constraint reached 0 (``.time``, ``.constraint``, ``.value``, ``.partial``).
    IntegrationError
        The integrator failed (``.time``, ``.state``, ``.partial``).

    Examples
    --------
    >>> import flatctl as fc
    >>> from flatctl.constraints import Box
    >>> from flatctl.systems import DoubleIntegrator
    >>> cascade = fc.Cascade(
    ...     DoubleIntegrator(dims=1),
    ...     [
    ...         fc.OutputTVO(fc.Tracking(fc.ConstantReference([1.0])), poles=[-2.0, -2.0]),
    ...         fc.InputTVO([Box(lower=[-2.0], upper=[2.0])]),
    ...     ],
    ... )
    >>> result = fc.simulate(cascade, [0.0, 0.0], 3.0, jit=False)  # CVODES, 1 kHz output
    >>> print(f"position at 3 s: {result.y[-1, 0]:.1f} m")
    position at 3 s: 1.0 m
    >>> coarse = fc.simulate(cascade, [0.0, 0.0], 3.0, method="rk4", dt=0.01, jit=False)
    >>> coarse.times.size
    301

    A state of the wrong size is refused before anything runs, naming the sizes:

    >>> fc.simulate(cascade, [0.0, 0.0, 0.0], 3.0)
    Traceback (most recent call last):
    ...
    flatctl.errors.ConfigurationError: ...
    """
    if not isinstance(controller, Cascade):
        if not isinstance(controller, Baseline):
            raise ConfigurationError(
                f"simulate: {controller!r} is neither a Cascade nor a baseline"
            )
        ignored = {
            name: value
            for name, value in (
                ("method", method),
                ("rtol", rtol),
                ("atol", atol),
                ("max_num_steps", max_num_steps),
                ("rk4_refine", rk4_refine),
                ("multistep", multistep),
                ("jit", jit),
            )
            if value != getattr(RUN_DEFAULTS, name)
        }
        if ignored:
            raise ConfigurationError(
                f"simulate: {type(controller).__name__} integrates with its own settings and "
                f"would ignore {ignored}; set them on the baseline itself (its constructor)"
            )
        return controller.simulate(x0, t_final, t0=t0, dt=dt, progress=progress)
    if verify and type(controller.system) not in _VERIFIED:
        controller.system.verify()
        _VERIFIED.add(type(controller.system))
    loop = controller.closed_loop  # rebuilt here if a parameter changed since the last run
    cache = loop.cache.setdefault("simulators", {})

    def simulator(method: str) -> Simulator:
        key = (method, dt, rtol, atol, max_num_steps, jit, rk4_refine, multistep)
        if key not in cache:  # validates the options
            cache[key] = Simulator(
                controller,
                method,
                dt,
                rtol,
                atol,
                max_num_steps,
                jit=jit,
                rk4_refine=rk4_refine,
                multistep=multistep,
            )
        return cache[key]

    first = simulator(method)
    checked = loop.cache.setdefault("checked", set())
    if check and (t0, t_final) not in checked and np.isfinite(t_final) and t_final > t0:
        checked.add((t0, t_final))
        warn_findings(check_cascade(controller, float(t0), float(t_final)))
    try:
        return first.run(x0, t_final, t0, progress)
    except (IntegrationError, ConstraintViolation) as exc:
        # The default ("auto") ran dopri5 and it failed after the start: CVODES from the start
        # (a run the default never made less robust than CVODES); its error if it fails too.
        if method != "auto" or first.method != "dopri5" or not (exc.time or t0) > t0:
            raise
        said = str(exc).splitlines()[0]
        warnings.warn(
            f"simulate: dopri5 (the default method, compiled) failed at t = {exc.time:.4f} s "
            f"({said}); rerun from the start with CVODES",
            MethodFallbackWarning,
            stacklevel=2,
        )
        result = simulator("cvodes").run(x0, t_final, t0, progress)
        result.meta["fallback"] = said
        return result
