"""The :class:`Layer` abstraction and the symbolic build context shared by a cascade.

A layer is a block with named input and output ports and an optional state. It builds its
symbolic expressions once, in two phases, so that a layer may ask for the time derivative of an
input signal along the closed loop (MATH.md M9) without an algebraic loop:

1. :meth:`Layer.outputs`: output expressions from its inputs and its own state (no derivatives);
2. :meth:`Layer.state_rate`: the derivative of its state; may call :meth:`BuildContext.ddt`.

Numeric state lives outside the layer objects, so one layer can serve many simulations.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from ..errors import AlgebraicLoopError, ConfigurationError

__all__ = ["BuildContext", "Guard", "Layer"]


@dataclass
class Guard:
    """Inequalities ``expr < 0`` that must hold strictly along a run.

    Attributes
    ----------
    name : str
        Group name (e.g. ``"output"``, ``"input"``).
    labels : tuple of str
        One label per entry of ``expr``.
    expr : casadi.SX, shape (p, 1)
        Values that must stay strictly negative.
    kind : {"output", "input", "regular"}
        What a violation means: a constraint lost, or a singular region reached.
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
    """

    system: Any
    t: Any = None
    x: Any = None
    state_owners: list[str] = field(default_factory=list)
    state_symbols: list[Any] = field(default_factory=list)
    state_labels: list[tuple[str, ...]] = field(default_factory=list)
    rates: dict[int, Any] = field(default_factory=dict)
    monitors: dict[str, Any] = field(default_factory=dict)
    guards: list[Guard] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)
    stateful: list[tuple[Any, dict[str, Any], int]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.t is None:
            self.t = ca.SX.sym("t")
        if self.x is None:
            self.x = ca.SX.sym("x", self.system.n_states)
            self.add_state("plant", self.x, tuple(self.system.states))

    def add_state(self, owner: str, symbol: Any, labels: tuple[str, ...] | None = None) -> Any:
        """Register a state symbol (shape (q, 1)) owned by ``owner``; returns the symbol."""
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
        """Create and register a state of ``size`` entries for layer ``owner``."""
        return self.add_state(owner, ca.SX.sym(owner.replace(".", "_"), size), labels)

    def state_of(self, owner: str) -> Any:
        """The state symbol registered by layer ``owner``."""
        return self.state_symbols[self.state_owners.index(owner)]

    def set_rate(self, symbol: Any, rate: Any) -> None:
        """Record ``d symbol / dt = rate`` (shapes must agree)."""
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


class Layer(ABC):
    """A block of a cascade: named input and output ports, an optional state.

    Subclasses set :attr:`input_ports` and :attr:`output_ports` and implement :meth:`outputs`;
    a layer with a state overrides :meth:`declare`, :meth:`state_rate` and
    :meth:`initial_state`.

    Attributes
    ----------
    input_ports : tuple of str
        Names of the signals it reads; ``"x"`` (the plant state) is wired to the plant by default.
    output_ports : tuple of str
        Names of the signals it writes; ``"u"`` is the input it commands.
    name : str
        Unique name in a cascade (default: the class name in snake case).
    """

    input_ports: tuple[str, ...] = ("x",)
    output_ports: tuple[str, ...] = ("u",)

    def __init__(self, name: str | None = None) -> None:
        self.name = name or _snake(type(self).__name__)

    def setup(self, system: Any) -> None:  # noqa: B027 - optional hook
        """Validate the layer against the plant (sizes, smoothness, convexity) before a build."""

    def declare(self, ctx: BuildContext) -> None:  # noqa: B027 - optional hook
        """Create the layer's state with :meth:`BuildContext.new_state` (default: none)."""

    @abstractmethod
    def outputs(self, ctx: BuildContext, inputs: dict[str, Any]) -> dict[str, Any]:
        """Output expressions, one per output port, from the input signals and the own state."""

    def state_rate(self, ctx: BuildContext, inputs: dict[str, Any]) -> None:  # noqa: B027
        """Set the rate of the layer's state with :meth:`BuildContext.set_rate` (default: none)."""

    def initial_state(
        self, system: Any, inputs: dict[str, np.ndarray], t0: float
    ) -> np.ndarray | None:
        """Numeric initial state from numeric input signals at ``t0`` (default: no state)."""
        return None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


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
