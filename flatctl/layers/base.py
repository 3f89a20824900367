"""The :class:`Layer` abstraction and the symbolic build context shared by a cascade.

A layer is a block with named input and output ports and an optional state. It builds its
symbolic expressions once, in two phases, so that a layer may ask for the time derivative of an
input signal along the closed loop (theory page, eq. M9) without an algebraic loop:

1. :meth:`Layer.outputs`: output expressions from its inputs and its own state (no derivatives);
2. :meth:`Layer.state_rate`: the derivative of its state; may call :meth:`BuildContext.ddt`.

Everything a build produces lives in the :class:`BuildContext` and the closed loop made from it,
never on the layer objects: one layer instance can serve several cascades and plants, and a
parameter changed after a build takes effect on the next run (:mod:`flatctl.configurable`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from ..configurable import Configurable
from ..errors import AlgebraicLoopError, ConfigurationError
from ..model.jit import Buffered

__all__ = [
    "BuildContext",
    "CompilableInitializer",
    "FunctionInitializer",
    "Guard",
    "Layer",
    "resolve_scale",
]

Initializer = Callable[[dict[str, np.ndarray], float], np.ndarray]


@runtime_checkable
class CompilableInitializer(Protocol):
    """An initializer whose numeric work is CasADi Functions that the engine compiles into the
    closed loop's C library (:mod:`flatctl.engine.loop_functions`), so that a run's start is C
    calls; until :meth:`load` is called it evaluates them on CasADi's virtual machine."""

    def __call__(self, values: dict[str, np.ndarray], t0: float) -> np.ndarray:
        """The layer's initial state from its numeric input signals at ``t0`` (s)."""
        ...

    def functions(self) -> list[ca.Function]:
        """The Functions to compile (built on first use; distinct names)."""
        ...

    def load(self, loaded: dict[str, ca.Function]) -> None:
        """Evaluate with the compiled Functions from now on (``name -> Function``)."""
        ...


class FunctionInitializer:
    """A :class:`CompilableInitializer` that is one CasADi Function of the layer's numeric
    inputs at the start and ``t0``: ``f(values[inputs[0]], ..., t0) -> initial state``.

    Parameters
    ----------
    f : casadi.Function
        Dense inputs: one per name of ``inputs``, then the time (s).
    inputs : sequence of str
        The names of the layer's input signals ``f`` takes, in order.
    """

    def __init__(self, f: ca.Function, inputs: Sequence[str]) -> None:
        self.f, self.inputs = f, tuple(inputs)
        self._call: Any = None

    def functions(self) -> list[ca.Function]:
        """``[f]``."""
        return [self.f]

    def load(self, loaded: dict[str, ca.Function]) -> None:
        """Call the compiled ``f`` from now on."""
        self.f, self._call = loaded[self.f.name()], None

    def __call__(self, values: dict[str, np.ndarray], t0: float) -> np.ndarray:
        """The initial state, shape (q,)."""
        if self._call is None:
            self._call = Buffered(self.f, tuple(range(self.f.n_in())), (0,))
        (out,) = self._call(*(values[name] for name in self.inputs), np.array([float(t0)]))
        return out.reshape(-1)


@dataclass
class Guard:
    """Inequalities ``expr < 0`` that must hold strictly along a run.

    Attributes
    ----------
    name : str
        The layer that owns them.
    labels : tuple of str
        One label per entry of ``expr``.
    expr : casadi.SX, shape (p, 1)
        Values that must stay strictly negative.
    kind : {"output", "input", "state", "regular"}
        What a violation means: an output or input constraint lost, a state limit kept through
        the input lost, or a singular region reached.
    relaxed : bool
        True for a relaxed barrier: a slight violation is reported, not raised.
    tolerance : float
        For a relaxed guard, the largest value accepted (units of ``expr``; ``inf`` for no
        limit); past it the run raises. A strict guard ignores it (its limit is 0, exclusive).
    """

    name: str
    labels: tuple[str, ...]
    expr: Any
    kind: str = "output"
    relaxed: bool = False
    tolerance: float = 0.0


@dataclass
class BuildContext:
    """Symbols and bookkeeping for one symbolic build of a closed loop.

    Attributes
    ----------
    system : FlatSystem
        The plant.
    t : casadi.SX
        Time symbol (s).
    x : casadi.SX, shape (n, 1)
        Plant state symbol.
    state_owners : list of str
        Owner of each registered state, in registration order: ``"plant"`` first, then each
        stateful layer's name (:meth:`add_state`).
    state_symbols : list of casadi.SX
        The state symbols, in the same order; each of shape (q_i, 1).
    state_labels : list of tuple of str
        A label per entry of each state symbol, in the same order.
    rates : dict of int to casadi.SX
        ``index -> d state_symbols[index] / dt``, shape (q_i, 1), for every state whose rate is
        known so far (:meth:`set_rate`); :meth:`ddt` differentiates along these.
    monitors : dict of str to casadi.SX
        ``"layer.name" -> expression``: every signal a layer reports (:meth:`monitor`); each
        becomes ``Result.signals["layer.name"]``.
    diagnostics : list of str
        The monitors reported as diagnostic (evaluated when first read).
    guards : list of Guard
        Strict inequalities checked along a run (:meth:`constrain`).
    validators : list
        Objects with a ``validate(t_final, t0=...)`` method (time-varying constraint parameters,
        penalty schedules), checked over a run's interval before it is integrated.
    initializers : dict of str to callable
        ``layer -> initializer(inputs, t0)`` for every stateful layer (:meth:`Layer.initializer`).
    layer_inputs : dict of int to dict
        ``id(cascade) -> {layer name -> {port -> expression}}``: the input expressions each layer
        of a cascade received in the outputs phase, passed again to its :meth:`Layer.state_rate`.
    layers : list of Layer
        Every layer that is not a cascade, nested cascades' layers included, in evaluation
        order.
    nominal : casadi.SX or None
        The nominal input: the ``u`` of the first layer that produces one without reading one.
    """

    system: Any
    t: Any = None
    x: Any = None
    state_owners: list[str] = field(default_factory=list)
    state_symbols: list[Any] = field(default_factory=list)
    state_labels: list[tuple[str, ...]] = field(default_factory=list)
    rates: dict[int, Any] = field(default_factory=dict)
    monitors: dict[str, Any] = field(default_factory=dict)
    diagnostics: list[str] = field(default_factory=list)
    guards: list[Guard] = field(default_factory=list)
    validators: list[Any] = field(default_factory=list)
    initializers: dict[str, tuple[Initializer, dict[str, Any]]] = field(default_factory=dict)
    layer_inputs: dict[int, dict[str, dict[str, Any]]] = field(default_factory=dict)
    layers: list[Any] = field(default_factory=list)
    nominal: Any = None

    def __post_init__(self) -> None:
        if self.t is None:
            self.t = ca.SX.sym("t")
        if self.x is None:
            self.x = ca.SX.sym("x", self.system.n_states)
            self.add_state("plant", self.x, tuple(self.system.states))

    # ------------------------------------------------------------ states
    def add_state(self, owner: str, symbol: Any, labels: tuple[str, ...] | None = None) -> Any:
        """Register a state symbol (shape (q, 1)) owned by ``owner``; returns the symbol.

        Parameters
        ----------
        owner : str
            The owning layer's name (one state per owner in a closed loop).
        symbol : casadi.SX, shape (q, 1)
            The state symbol.
        labels : tuple of str, optional
            One label per entry (default ``"owner[i]"``).

        Returns
        -------
        casadi.SX
            ``symbol``.

        Raises
        ------
        ConfigurationError
            ``owner`` already registered a state (two stateful layers with one name).
        """
        if owner in self.state_owners:
            raise ConfigurationError(
                f"two stateful layers are named {owner!r}: layer names must be unique in one "
                "closed loop, nested cascades included; pass name=... to one of them"
            )
        self.state_owners.append(owner)
        self.state_symbols.append(symbol)
        labels = labels or tuple(f"{owner}[{i}]" for i in range(symbol.numel()))
        self.state_labels.append(labels)
        return symbol

    def new_state(self, owner: str, size: int, labels: tuple[str, ...] | None = None) -> Any:
        """Create and register a state of ``size`` entries for layer ``owner``.

        Parameters
        ----------
        owner : str
            The owning layer's name.
        size : int
            Number of entries ``q``.
        labels : tuple of str, optional
            One label per entry (default ``"owner[i]"``).

        Returns
        -------
        casadi.SX, shape (q, 1)
            The new symbol (see :meth:`add_state`).
        """
        return self.add_state(owner, ca.SX.sym(owner.replace(".", "_"), size), labels)

    def state_of(self, owner: str) -> Any:
        """The state symbol registered by layer ``owner``.

        Parameters
        ----------
        owner : str
            A layer name (or ``"plant"``).

        Returns
        -------
        casadi.SX, shape (q, 1)

        Raises
        ------
        ValueError
            ``owner`` registered no state.
        """
        return self.state_symbols[self.state_owners.index(owner)]

    def set_rate(self, symbol: Any, rate: Any) -> None:
        """Record ``d symbol / dt = rate`` (shapes must agree).

        Parameters
        ----------
        symbol : casadi.SX, shape (q, 1)
            A registered state symbol (the same object :meth:`add_state` returned).
        rate : casadi.SX
            Its time derivative, ``q`` entries (stored flattened); units of the state per second.

        Raises
        ------
        AlgebraicLoopError
            ``symbol`` is not a registered state, or ``rate`` has a different number of entries.
        """
        for i, s in enumerate(self.state_symbols):
            if s is symbol:
                if rate.numel() != s.numel():
                    raise AlgebraicLoopError(
                        f"state of {self.state_owners[i]} has {s.numel()} entries but its rate "
                        f"has {rate.numel()}"
                    )
                self.rates[i] = ca.vec(rate)
                return
        raise AlgebraicLoopError("set_rate: the symbol is not a registered state")

    def ddt(self, expr: Any, what: str = "signal", hold: tuple[Any, ...] = ()) -> Any:
        """Total time derivative of ``expr(states, t)`` along the closed-loop vector field.

        Uses every state whose rate is already known (the plant and the layers upstream); the
        states in ``hold`` are held fixed (a partial derivative in them is not taken).

        Parameters
        ----------
        expr : casadi.SX
            Any expression of the closed-loop states and ``t``.
        what : str
            What ``expr`` is, for the error message.
        hold : tuple of casadi.SX
            State symbols held fixed.

        Returns
        -------
        casadi.SX, the shape of ``expr``

        Raises
        ------
        AlgebraicLoopError
            When ``expr`` depends on a state whose rate is not known yet (the asking layer's own
            state, or a downstream one): that would be an algebraic loop.
        """
        held = {id(h) for h in hold}
        unknown = [
            (self.state_owners[i], s)
            for i, s in enumerate(self.state_symbols)
            if i not in self.rates and id(s) not in held
        ]
        for owner, s in unknown:
            if ca.depends_on(expr, s):
                raise AlgebraicLoopError(
                    f"the time derivative of {what} needs the rate of the state of {owner!r}, "
                    "which is not known yet (it is that layer's own state or a downstream one): "
                    "an algebraic loop. Move the layer downstream, or feed it a signal that does "
                    f"not depend on {owner!r}'s state."
                )
        known = [i for i in sorted(self.rates) if id(self.state_symbols[i]) not in held]
        args = ca.vertcat(self.t, *[self.state_symbols[i] for i in known])
        seeds = ca.vertcat(1, *[self.rates[i] for i in known])
        return ca.jtimes(expr, args, seeds)

    @property
    def state(self) -> Any:
        """All states stacked, plant first, shape (N, 1)."""
        return ca.vertcat(*self.state_symbols)

    @property
    def state_rate(self) -> Any:
        """All state rates stacked, in the order of :attr:`state`."""
        missing = [
            self.state_owners[i] for i in range(len(self.state_symbols)) if i not in self.rates
        ]
        if missing:
            raise AlgebraicLoopError(f"no state rate was given for {missing}")
        return ca.vertcat(*[self.rates[i] for i in range(len(self.state_symbols))])

    # ------------------------------------------------------------ signals and guards
    def monitor(self, owner: str, name: str, expr: Any, *, diagnostic: bool = False) -> None:
        """Report ``expr`` as the signal ``"owner.name"`` (``Result.signals``; one row per sample).

        Parameters
        ----------
        owner : str
            The reporting layer's name.
        name : str
            The signal's name within the layer.
        expr : casadi.SX
            Any expression of the closed-loop states and ``t``; stored flattened (column-major).
        diagnostic : bool
            A signal no check of a run needs (a gradient stack, the upstream request): a result
            evaluates it only when it is first read (default False: with every run).
        """
        key = f"{owner}.{name}"
        if key in self.monitors:
            raise ConfigurationError(f"the signal {key!r} is reported twice")
        self.monitors[key] = ca.vec(ca.SX(expr))
        if diagnostic:
            self.diagnostics.append(key)

    def constrain(
        self,
        owner: str,
        constraints: Sequence[Any],
        signal: Any,
        *,
        kind: str,
        barrier: Any = None,
        x: Any = None,
        check_convexity: bool = True,
        where: str = "the signal",
    ) -> Any:
        """Validate ``constraints`` against ``signal`` and guard them along every run.

        Every constraint is checked for its size and (spot check) its convexity in ``signal``,
        its time-varying parameters and the ``barrier``'s schedule are checked over each run's
        interval before integrating, and its values become a strict :class:`Guard` (relaxed, with
        the barrier's tolerance, for a relaxed barrier).

        Parameters
        ----------
        owner : str
            The layer's name (labels and errors).
        constraints : sequence of Constraint
            ``f_i(signal, t[, x]) <= 0``.
        signal : casadi.SX, shape (p, 1)
            The constrained signal.
        kind : {"output", "input"}
            What the constraints act on (``Result.output_constraints`` / ``input_constraints``).
        barrier : LogBarrier, optional
            The barrier the layer puts on them (its schedule is validated too).
        x : casadi.SX, optional
            The plant state, for state-dependent constraints.
        check_convexity : bool
            Run the convexity spot check (default True).
        where : str
            What ``signal`` is, for error messages.

        Returns
        -------
        casadi.SX, shape (sum of sizes, 1)
            The stacked constraint values.
        """
        constraints = list(constraints)
        dim = int(signal.numel())
        n_states = self.system.n_states
        for c in constraints:
            c.check_dimension(dim, where)
            if c.uses_state and x is None:
                raise ConfigurationError(
                    f"{owner}: {c!r} depends on the plant state, but {where} is constrained on "
                    "its own (no plant state here)"
                )
            if check_convexity:
                c.check_convex(dim, n_states=n_states if c.uses_state else None)
        self.validators.extend(constraints)
        if barrier is not None:
            self.validators.append(barrier)
        if not constraints:
            return ca.SX(0, 1)
        values = ca.vertcat(*[c(signal, self.t, x if c.uses_state else None) for c in constraints])
        labels = tuple(label for c in constraints for label in c.labels())
        relaxed = barrier is not None and barrier.relaxed
        tolerance = barrier.tolerance if barrier is not None else 0.0
        self.guards.append(Guard(owner, labels, values, kind, relaxed, tolerance))
        limits = [(c.state_limits(x, self.t), c.state_limit_labels()) for c in constraints]
        limits = [(v, lab) for v, lab in limits if v is not None and v.numel()]
        if limits:
            state_labels = tuple(label for _, group in limits for label in group)
            self.guards.append(
                Guard(owner, state_labels, ca.vertcat(*[v for v, _ in limits]), "state")
            )
        return values


class Layer(Configurable, ABC):
    """A block of a cascade: named input and output ports, an optional state.

    Subclasses set :attr:`input_ports` and :attr:`output_ports` (class attributes, or properties
    when they depend on the layer's parameters) and implement :meth:`outputs`; a layer with a
    state overrides :meth:`declare`, :meth:`state_rate` and :meth:`initial_state` (or
    :meth:`initializer`). Signals a layer reports with :meth:`BuildContext.monitor` appear in
    ``Result.signals``; constraints it puts on a signal with :meth:`BuildContext.constrain` are
    validated and guarded like the bundled layers' ones.

    Parameters
    ----------
    name : str, optional
        Unique name in a cascade (default: the class name in snake case).

    Attributes
    ----------
    input_ports : tuple of str
        Names of the signals it reads; ``"x"`` (the plant state) is wired to the plant by default.
    optional_input_ports : tuple of str
        The input ports a cascade may leave unwired (the layer then does without them; default
        none); an unwired one is left out of the ``inputs`` its methods receive.
    output_ports : tuple of str
        Names of the signals it writes; ``"u"`` is the input it commands.
    role : {"output", "input"} or None
        What the layer is to a result and the checks before a run: ``"output"`` tracks a
        reference under output constraints (``cost.reference``, :attr:`constraints` on the flat
        output, monitors ``reference``, ``c``, ``eta``; :class:`~flatctl.layers.OutputTVO`),
        ``"input"`` keeps the input inside limits (:attr:`constraints` on the input,
        :meth:`all_constraints`, monitors ``c``, ``sigma``; :class:`~flatctl.layers.InputTVO`);
        ``None`` (default) anything else.
    constraints : tuple of Constraint
        The constraints the layer keeps on its signal (default none).
    name : str
        Unique name in a cascade.
    """

    input_ports: tuple[str, ...] = ("x",)
    optional_input_ports: tuple[str, ...] = ()
    output_ports: tuple[str, ...] = ("u",)
    role: str | None = None
    constraints: tuple[Any, ...] = ()

    def __init__(self, name: str | None = None) -> None:
        self.name = name or _snake(type(self).__name__)

    def all_constraints(self, system: Any) -> tuple[Any, ...]:
        """Every constraint the layer keeps, bound to ``system``: :attr:`constraints` (a layer
        that adds its own, such as InputTVO's regularity guard, includes them).

        Parameters
        ----------
        system : FlatSystem
            The plant.
        """
        return tuple(c.bind(system) for c in self.constraints)

    def setup(self, system: Any) -> None:
        """Validate the layer against the plant (sizes, smoothness) before a build.

        It must not store anything on the layer: a build's results live in the closed loop.

        Parameters
        ----------
        system : FlatSystem
            The plant.
        """

    def declare(self, ctx: BuildContext) -> None:
        """Create the layer's state with :meth:`BuildContext.new_state` (default: none).

        Parameters
        ----------
        ctx : BuildContext
            The build in progress.
        """

    @abstractmethod
    def outputs(self, ctx: BuildContext, inputs: dict[str, Any]) -> dict[str, Any]:
        """Output expressions, one per output port, from the input signals and the own state.

        Parameters
        ----------
        ctx : BuildContext
            The build in progress.
        inputs : dict of str to casadi.SX
            One expression per input port.

        Returns
        -------
        dict of str to casadi.SX
            One expression per output port.
        """

    def state_rate(self, ctx: BuildContext, inputs: dict[str, Any]) -> None:
        """Set the rate of the layer's state with :meth:`BuildContext.set_rate` (default: none).

        Parameters
        ----------
        ctx : BuildContext
            The build in progress.
        inputs : dict of str to casadi.SX
            One expression per input port (as given to :meth:`outputs`).
        """

    def initializer(self, ctx: BuildContext, inputs: dict[str, Any]) -> Initializer:
        """The function that gives the layer's numeric initial state, made once per build.

        The default calls :meth:`initial_state`; a layer that needs compiled functions for its
        initial state (a projection, a Newton iteration) builds them here, so they belong to
        the build and not to the layer object.

        Parameters
        ----------
        ctx : BuildContext
            The build in progress.
        inputs : dict of str to casadi.SX
            The layer's input signals.

        Returns
        -------
        callable
            ``(numeric inputs, t0) -> initial state``, shape (q,).
        """
        system = ctx.system
        return lambda values, t0: self.initial_state(system, values, t0)

    def initial_state(
        self, system: Any, inputs: dict[str, np.ndarray], t0: float
    ) -> np.ndarray | None:
        """Numeric initial state from numeric input signals at ``t0`` (default: no state).

        Parameters
        ----------
        system : FlatSystem
            The plant.
        inputs : dict of str to numpy.ndarray
            The layer's input signals at ``t0``, flattened.
        t0 : float
            Initial time (s).

        Returns
        -------
        numpy.ndarray of shape (q,), or None for a layer without state
        """
        return None

    def singular_start(self, system: Any, x: np.ndarray, state: np.ndarray, t: float) -> str | None:
        """Why this layer's law is undefined at the start, or None if it is not its doing.

        The simulator asks every layer when the closed loop's vector field is not finite at the
        start (a singular matrix the law inverts there), before anything is integrated, and
        raises :class:`~flatctl.errors.SingularityError` with the answer, the time and the
        state. The default has nothing to say.

        Parameters
        ----------
        system : FlatSystem
            The plant.
        x : numpy.ndarray, shape (n,)
            The plant's initial state.
        state : numpy.ndarray, shape (q,)
            The layer's initial state (empty for a layer without state).
        t : float
            Initial time (s).

        Returns
        -------
        str or None
            The cause, naming the layer, the quantity and its value.
        """
        return None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


def resolve_scale(owner: str, scale: Any, declared: Any, size: int, what: str) -> np.ndarray | None:
    """The characteristic sizes of a signal: ``scale`` as given, or (``"auto"``) the plug-in's.

    Parameters
    ----------
    owner : str
        The layer's name (errors).
    scale : "auto", None or array_like
        The layer's ``scale`` parameter.
    declared : array_like or None
        The plug-in's own (``output_scale`` / ``input_scale``), used for ``"auto"``.
    size : int
        Size of the signal.
    what : str
        The signal, for errors (``"output"``, ``"input"``).

    Returns
    -------
    numpy.ndarray of shape (size,), or None for no scaling

    Raises
    ------
    ConfigurationError
        An unknown string, or sizes that are not positive and finite.
    """
    if isinstance(scale, str):
        if scale != "auto":
            raise ConfigurationError(
                f"{owner}: scale must be 'auto', None or numbers, got {scale!r}"
            )
        scale = declared
    if scale is None:
        return None
    values = np.broadcast_to(np.asarray(scale, float).reshape(-1), (size,))
    if not np.all(np.isfinite(values) & (values > 0)):
        raise ConfigurationError(
            f"{owner}: the {what} scale must be positive, got {values.tolist()}"
        )
    return values


def _snake(name: str) -> str:
    out = []
    for i, ch in enumerate(name):
        if (
            ch.isupper()
            and i
            and (not name[i - 1].isupper() or (i + 1 < len(name) and name[i + 1].islower()))
        ):
            out.append("_")
        out.append(ch.lower())
    return "".join(out)
