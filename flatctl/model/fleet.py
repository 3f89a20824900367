"""A fleet of 0-flat plants as one flat system: states, inputs and flat outputs stacked.

``Fleet([robot_0, ..., robot_{N-1}])`` is the product system: ``x = col(x_0, ..., x_{N-1})``,
``u = col(u_0, ...)``, ``y = col(y_0, ...)``, labels prefixed with each agent's name
(``"r0.px"``). Its flat state is ordered by derivative, ``z = col(y, ydot, ..., y^(k-1))`` with
``y`` the stacked outputs, so the bundled layers treat it as any other plant of order ``k``; the
agents must share that order. Per-agent problem data are given agent by agent and stacked here:
:meth:`Fleet.tracking` (one reference and weight per agent), :meth:`Fleet.on` (a constraint on
one agent's output, input or state: its keep-out discs, its input limits).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from ..constraint import Constraint
from ..errors import ConfigurationError
from ..system import FlatSystem
from .cost import Tracking
from .reference import ConstantReference, Reference

__all__ = ["AgentConstraint", "Fleet", "StackedReference"]


def _col(expr: Any) -> Any:
    if isinstance(expr, (list, tuple)):
        return ca.vec(ca.vertcat(*expr))
    return ca.vec(expr)


class Fleet(FlatSystem):
    """The product of 0-flat plants of one flat order ``k``, as one :class:`FlatSystem`.

    Parameters
    ----------
    systems : sequence of FlatSystem
        The agents (at least one), each 0-flat of the same order.
    names : sequence of str, optional
        One unique name per agent, the prefix of its labels (default ``"r0"``, ``"r1"``, ...).

    Raises
    ------
    ConfigurationError
        No agent, an agent that is not a ``FlatSystem``, mixed flat orders (naming each agent's
        order), names that are not unique or of the wrong count.

    Notes
    -----
    Agent ``i`` owns ``x[state_slice(i)]``, ``u[input_slice(i)]`` and ``y[output_slice(i)]``.
    The flat state ``z`` is ``col(y, ydot, ...)`` of the *stacked* output, so agent ``i``'s
    ``z_i`` is gathered from ``k`` blocks of ``z``.

    Examples
    --------
    >>> from flatctl.systems import WheeledMobileRobot
    >>> fleet = Fleet([WheeledMobileRobot(), WheeledMobileRobot()], names=["a", "b"])
    >>> fleet.states[:5], fleet.order
    (('a.px', 'a.py', 'a.th', 'a.s', 'b.px'), 2)
    """

    def __init__(self, systems: Sequence[FlatSystem], names: Sequence[str] | None = None) -> None:
        agents = tuple(systems)
        if not agents:
            raise ConfigurationError("Fleet: needs at least one system")
        for i, s in enumerate(agents):
            if not isinstance(s, FlatSystem):
                raise ConfigurationError(f"Fleet: agent {i} is not a FlatSystem: {s!r}")
        names = tuple(f"r{i}" for i in range(len(agents))) if names is None else tuple(names)
        if len(names) != len(agents) or len(set(names)) != len(names):
            raise ConfigurationError(f"Fleet: need {len(agents)} unique names, got {list(names)}")
        orders = {n: int(s.order) for n, s in zip(names, agents, strict=True)}
        if len(set(orders.values())) > 1:
            raise ConfigurationError(
                f"Fleet: the agents' flat orders differ ({orders}); a fleet stacks flat states "
                "col(y, ydot, ...) and needs one flat order k for all agents"
            )
        self.agents, self.names = agents, names
        self.order = next(iter(orders.values()))
        self.states = tuple(
            f"{n}.{s}" for n, a in zip(names, agents, strict=True) for s in a.states
        )
        self.inputs = tuple(
            f"{n}.{s}" for n, a in zip(names, agents, strict=True) for s in a.inputs
        )
        self.outputs = tuple(
            f"{n}.{s}" for n, a in zip(names, agents, strict=True) for s in a.outputs
        )
        self.output_units = tuple(u for a in agents for u in a.output_units)
        self.input_units = tuple(u for a in agents for u in a.input_units)
        self.planar_position = False
        self.agent_planar = all(a.planar_position for a in agents)
        self.output_scale = self._stacked_scale("output_scale", "n_inputs")
        self.input_scale = self._stacked_scale("input_scale", "n_inputs")
        regs = [(a, a.functions["regular"].size1_out(0)) for a in agents]
        if any(size and a.regular_margin is None for a, size in regs):
            self.regular_margin = None
        else:
            margin = [float(v) for a, size in regs if size for v in a.regular_margin]
            self.regular_margin = tuple(margin) if margin else None
        super().__init__()

    def _stacked_scale(self, what: str, size: str) -> tuple[float, ...] | None:
        values = [getattr(a, what) for a in self.agents]
        if all(v is None for v in values):
            return None
        return tuple(
            float(s)
            for a, v in zip(self.agents, values, strict=True)
            for s in (v if v is not None else (1.0,) * getattr(a, size))
        )

    # ------------------------------------------------------------ indexing
    @property
    def n_agents(self) -> int:
        """Number of agents ``N``."""
        return len(self.agents)

    def index(self, agent: int | str) -> int:
        """The index of an agent given by index or name.

        Parameters
        ----------
        agent : int or str
            Index or name.

        Raises
        ------
        ConfigurationError
            An unknown name or an index out of range.
        """
        if isinstance(agent, str):
            if agent not in self.names:
                raise ConfigurationError(f"Fleet: no agent {agent!r}; agents are {self.names}")
            return self.names.index(agent)
        i = int(agent)
        if not 0 <= i < self.n_agents:
            raise ConfigurationError(f"Fleet: agent index {i} out of range 0..{self.n_agents - 1}")
        return i

    def _slice(self, agent: int | str, size: str) -> slice:
        i = self.index(agent)
        sizes = [getattr(a, size) for a in self.agents]
        start = int(sum(sizes[:i]))
        return slice(start, start + sizes[i])

    def state_slice(self, agent: int | str) -> slice:
        """Entries of agent ``agent``'s state in the fleet state.

        Parameters
        ----------
        agent : int or str
            Index or name.
        """
        return self._slice(agent, "n_states")

    def input_slice(self, agent: int | str) -> slice:
        """Entries of agent ``agent``'s input in the fleet input.

        Parameters
        ----------
        agent : int or str
            Index or name.
        """
        return self._slice(agent, "n_inputs")

    def output_slice(self, agent: int | str) -> slice:
        """Entries of agent ``agent``'s flat output in the fleet flat output.

        Parameters
        ----------
        agent : int or str
            Index or name.
        """
        return self._slice(agent, "n_inputs")

    def _flat_index(self, i: int) -> list[int]:
        """Indices of agent ``i``'s ``z_i = col(y_i, ydot_i, ...)`` in the fleet's ``z``."""
        m, sl = self.n_inputs, self.output_slice(i)
        return [d * m + j for d in range(self.order) for j in range(sl.start, sl.stop)]

    # ------------------------------------------------------------ the maps
    def dynamics(self, x: Any, u: Any) -> Any:
        """Each agent's ``f(x_i) + g(x_i) u_i``, stacked, shape (n, 1)."""
        return ca.vertcat(
            *[
                _col(a.dynamics(x[self.state_slice(i)], u[self.input_slice(i)]))
                for i, a in enumerate(self.agents)
            ]
        )

    def forward(self, x: Any, u: Any) -> tuple[Any, Any]:
        """``(z, v)`` of the fleet: ``z = col(y, ydot, ...)`` of the stacked output."""
        zs, vs = [], []
        for i, a in enumerate(self.agents):
            z, v = a.forward(x[self.state_slice(i)], u[self.input_slice(i)])
            zs.append(_col(z))
            vs.append(_col(v))
        blocks = []
        for d in range(self.order):
            for i, a in enumerate(self.agents):
                m = a.n_inputs
                blocks.append(zs[i][d * m : (d + 1) * m])
        return ca.vertcat(*blocks), ca.vertcat(*vs)

    def reverse(self, z: Any, v: Any) -> tuple[Any, Any]:
        """``(x, u)`` of the fleet from its flat flag, agent by agent."""
        xs, us = [], []
        for i, a in enumerate(self.agents):
            zi = ca.vertcat(*[z[j] for j in self._flat_index(i)])
            xi, ui = a.reverse(zi, v[self.output_slice(i)])
            xs.append(_col(xi))
            us.append(_col(ui))
        return ca.vertcat(*xs), ca.vertcat(*us)

    def regular(self, x: Any) -> Any | None:
        """Every agent's regularity inequalities, stacked (``None`` when no agent has any)."""
        parts = []
        for i, a in enumerate(self.agents):
            r = a.regular(x[self.state_slice(i)])
            if r is not None:
                parts.append(_col(r))
        return ca.vertcat(*parts) if parts else None

    def regular_labels(self) -> tuple[str, ...]:
        """Each agent's regularity labels, prefixed with its name."""
        return tuple(
            f"{n}.{label}"
            for n, a in zip(self.names, self.agents, strict=True)
            for label in a.regular_labels()
        )

    def sample_flat(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Each agent's own draw (:meth:`FlatSystem.sample_flat`), stacked in the fleet's order."""
        z = np.zeros(self.order * self.n_inputs)
        v = np.zeros(self.n_inputs)
        for i, a in enumerate(self.agents):
            zi, vi = a.sample_flat(rng)
            z[self._flat_index(i)] = zi
            v[self.output_slice(i)] = vi
        return z, v

    # ------------------------------------------------------------ per-agent problem data
    def tracking(self, references: Sequence[Any], weights: Any = 1.0) -> Tracking:
        """One tracking cost for the fleet: agent ``i`` tracks ``references[i]``.

        Parameters
        ----------
        references : sequence of Reference or array_like
            One per agent (a set point is made a constant reference), each of the agent's output
            size.
        weights : float or sequence
            One weight for all, or one per agent (scalar, diagonal or matrix, as
            :class:`~flatctl.cost.Tracking`).

        Returns
        -------
        Tracking
            On the :class:`StackedReference`, with a block-diagonal weight.
        """
        ref = self.reference(references)
        if np.ndim(weights) == 0:
            per_agent = [weights] * self.n_agents
        else:
            per_agent = list(weights)
            if len(per_agent) != self.n_agents:
                raise ConfigurationError(
                    f"Fleet.tracking: {len(per_agent)} weights for {self.n_agents} agents"
                )
        blocks = []
        for a, w in zip(self.agents, per_agent, strict=True):
            w = np.asarray(w, float)
            m = a.n_inputs
            blocks.append(w * np.eye(m) if w.ndim == 0 else (np.diag(w) if w.ndim == 1 else w))
        weight = np.zeros((self.n_inputs, self.n_inputs))
        for i, b in enumerate(blocks):
            sl = self.output_slice(i)
            if b.shape != (sl.stop - sl.start,) * 2:
                raise ConfigurationError(
                    f"Fleet.tracking: the weight of {self.names[i]} has shape {b.shape}"
                )
            weight[sl, sl] = b
        return Tracking(ref, weight)

    def reference(self, references: Sequence[Any]) -> StackedReference:
        """The agents' references stacked into the fleet's (see :class:`StackedReference`).

        Parameters
        ----------
        references : sequence of Reference or array_like
            One per agent, each of the agent's output size.
        """
        refs = list(references)
        if len(refs) != self.n_agents:
            raise ConfigurationError(
                f"Fleet.reference: {len(refs)} references for {self.n_agents} agents"
            )
        stacked = StackedReference(refs)
        for i, r in enumerate(stacked.parts):
            sl = self.output_slice(i)
            if r.dim != sl.stop - sl.start:
                raise ConfigurationError(
                    f"Fleet.reference: the reference of {self.names[i]} has {r.dim} entries, its "
                    f"flat output {sl.stop - sl.start}"
                )
        return stacked

    def on(self, agent: int | str, constraint: Constraint, signal: str = "output") -> Constraint:
        """``constraint`` applied to one agent's flat output or input in the fleet's signals.

        Parameters
        ----------
        agent : int or str
            Index or name.
        constraint : Constraint
            Sized for the agent's own signal (a keep-out disc on its position, a box on its
            input); a state-dependent input constraint (a speed limit) reads the agent's state.
        signal : {"output", "input"}
            Which signal: the output layer's ``y`` or the input layer's ``ub``.

        Returns
        -------
        AgentConstraint
        """
        if signal not in ("output", "input"):
            raise ConfigurationError(
                f"Fleet.on: signal must be 'output' or 'input', got {signal!r}"
            )
        i = self.index(agent)
        part = self.output_slice(i) if signal == "output" else self.input_slice(i)
        return AgentConstraint(constraint, self.names[i], part, self.state_slice(i), self.agents[i])

    def positions(self, y: Any) -> np.ndarray:
        """Numeric flat outputs split per agent, shape ``(N_agents, samples, m_i)`` (equal m_i).

        Parameters
        ----------
        y : array_like, shape (samples, m)
        """
        y = np.asarray(y, float)
        return np.stack([y[:, self.output_slice(i)] for i in range(self.n_agents)])

    def __repr__(self) -> str:
        kinds = sorted({type(a).__name__ for a in self.agents})
        return f"Fleet({self.n_agents} agents of {kinds}, order={self.order})"


class StackedReference(Reference):
    """Several references stacked into one: ``r(t) = col(r_0(t), r_1(t), ...)``.

    Parameters
    ----------
    references : sequence of Reference or array_like
        The parts; a set point becomes a :class:`~flatctl.reference.ConstantReference`.

    Notes
    -----
    Its smoothness is the least smooth part's.
    """

    def __init__(self, references: Sequence[Any]) -> None:
        parts = tuple(r if isinstance(r, Reference) else ConstantReference(r) for r in references)
        if not parts:
            raise ConfigurationError("StackedReference: needs at least one reference")
        self.parts = parts
        self.dim = int(sum(r.dim for r in parts))
        smooth = [r.smoothness for r in parts]
        self.smoothness = None if any(s is None for s in smooth) else min(smooth)

    def __call__(self, t: Any) -> Any:
        return ca.vertcat(*[ca.vec(r(t)) for r in self.parts])

    def __repr__(self) -> str:
        return f"StackedReference({len(self.parts)} parts, dim={self.dim})"


class AgentConstraint(Constraint):
    """One agent's constraint in a fleet: it sees ``signal[part]`` (and ``x[states]``).

    Parameters
    ----------
    inner : Constraint
        The agent's own constraint.
    agent : str
        The agent's name (prefix of the labels).
    part : slice
        The agent's entries of the constrained fleet signal.
    states : slice
        The agent's entries of the fleet state (for state-dependent constraints).
    system : FlatSystem
        The agent's plant (an inner constraint that names plant entries is bound to it).
    """

    def __init__(
        self, inner: Constraint, agent: str, part: slice, states: slice, system: Any
    ) -> None:
        if not isinstance(inner, Constraint):
            raise ConfigurationError(f"Fleet.on: {inner!r} is not a flatctl Constraint")
        self.inner = inner.bind(system)
        self.agent, self.part, self.states = agent, part, states
        self.uses_state = self.inner.uses_state
        self.inner.check_dimension(part.stop - part.start, f"the signal of agent {agent}")
        self.dim = None
        self.convex = bool(getattr(self.inner, "convex", True))

    @property
    def size(self) -> int:
        """The inner constraint's size."""
        return self.inner.size

    def _state(self, x: Any) -> Any:
        return None if x is None else Constraint.column(x)[self.states]

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        """The inner constraint on ``signal[part]`` (and ``x[states]``)."""
        return self.inner(signal[self.part], t, self._state(x) if self.uses_state else None)

    def state_limits(self, x: Any, t: Any) -> Any | None:
        """The inner constraint's state limits at the agent's state."""
        return self.inner.state_limits(self._state(x), t)

    def state_limit_labels(self) -> tuple[str, ...]:
        """Prefixed with the agent's name."""
        return tuple(f"{self.agent}.{label}" for label in self.inner.state_limit_labels())

    def check_convex(self, dim: int | None = None, **options: Any) -> None:
        """The inner constraint's check on the agent's part (``n_states`` is the agent's)."""
        if options.get("n_states"):
            options["n_states"] = self.states.stop - self.states.start
        self.inner.check_convex(self.part.stop - self.part.start, **options)

    def validate(self, t_final: float, t0: float = 0.0, **options: Any) -> None:
        """The inner constraint's validation, if it has one.

        Parameters
        ----------
        t_final, t0 : float
            The run's interval (s).
        **options
            Passed on (e.g. a grid size the inner constraint accepts).
        """
        if hasattr(self.inner, "validate"):
            self.inner.validate(t_final, t0=t0, **options)

    def labels(self) -> tuple[str, ...]:
        """The inner labels prefixed with the agent's name (``"r0.KeepOutDisc[disc]"``)."""
        return tuple(f"{self.agent}.{label}" for label in self.inner.labels())

    def __repr__(self) -> str:
        return f"AgentConstraint({self.agent}, {self.inner!r})"
