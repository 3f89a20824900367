"""Several cascades, one per agent of a :class:`~flatctl.model.fleet.Fleet`, exchanging signals on
ports, run as one closed loop (one coupled ODE).

Agent ``i``'s cascade is built for its own plant; its input ports other than ``x`` (a nested
cascade's ``"input.<port>"`` signals: a :class:`~flatctl.layers.PeerOutputTVO`'s
``peer_<name>`` and ``peer_<name>_v``) are fed from the other agents: ``"<agent>.z"`` is that
agent's flat state, from its plant state through its flatness map (a state signal: no loop,
whoever reads it), and ``"<agent>.<port>"`` any output port of its cascade (its ``v``: a signal
computed from *its* inputs, so the cascades must be evaluated in order and a cycle of such wires
is an algebraic loop, refused by name). The default wiring follows the port names:
``peer_<name>`` from ``<name>.z``, ``peer_<name>_v`` from ``<name>.v``.

The closed loop is the Fleet's plant (every agent's state) and every agent's layer states; each
agent's layers are built in a context of its own plant and state slice that shares the symbols,
rates, guards and monitors of the whole loop, so every total time derivative a layer takes
(the input layer's ``urdot``) follows the other agents' actual motion. A :class:`FleetCascade`
runs with :func:`flatctl.simulate` like any cascade; its result's ``y`` and ``u`` are the fleet's,
its guards every agent's, its ``reference`` the agents' references stacked (checked against the
fleet's flatness maps before a run), and its signals every agent's layers' (named by their
unique layer names).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import casadi as ca
import networkx as nx

from ..configurable import constructing, stamp
from ..errors import AlgebraicLoopError, ConfigurationError
from ..layers.base import BuildContext, Layer
from ..layers.output_tvo import OutputTVO
from ..model.cost import Tracking
from ..model.fleet import StackedReference
from .cascade import Cascade, ClosedLoop, LoopPart

__all__ = ["FleetCascade"]

#: The source port that is an agent's flat state, from its plant.
FLAT_STATE = "z"


def _agent_context(ctx: BuildContext, system: Any, x: Any) -> BuildContext:
    """A build context for one agent: its plant and state slice, the whole loop's bookkeeping."""
    return BuildContext(
        system,
        t=ctx.t,
        x=x,
        state_owners=ctx.state_owners,
        state_symbols=ctx.state_symbols,
        state_labels=ctx.state_labels,
        rates=ctx.rates,
        monitors=ctx.monitors,
        diagnostics=ctx.diagnostics,
        guards=ctx.guards,
        validators=ctx.validators,
        initializers=ctx.initializers,
        layer_inputs=ctx.layer_inputs,
    )


class FleetCascade(Cascade):
    """One cascade per agent of a fleet, wired to each other by ports, as one closed loop.

    Parameters
    ----------
    fleet : Fleet
        The agents' product system (the plant of the closed loop).
    cascades : sequence of Cascade
        One per agent, in the fleet's order, each built for that agent's plant; layer names must
        be unique across the agents (each layer's state and signals are named by it).
    connections : mapping of str to str, optional
        ``"<agent>.<input port>" -> "<agent>.<source>"``, the source ``z`` (the agent's flat
        state) or an output port of its cascade. Default: by port name (``peer_<name>`` from
        ``<name>.z``, ``peer_<name>_v`` from ``<name>.v``); given ones override.
    name : str
        The cascade's name.

    Raises
    ------
    ConfigurationError
        A cascade count or plant that does not match the fleet.
    AlgebraicLoopError
        An input port nobody feeds, an unknown agent or port, or a cycle of wires from cascade
        outputs (an algebraic loop), named by its path.

    Examples
    --------
    >>> import flatctl as fc
    >>> from flatctl.systems import DoubleIntegrator
    >>> fleet = fc.Fleet([DoubleIntegrator(dims=1), DoubleIntegrator(dims=1)], names=["a", "b"])
    >>> parts = [fc.Cascade(agent, [fc.OutputTVO(fc.Tracking(fc.ConstantReference([float(i)])),
    ...          poles=[-2.0, -2.0], name=f"{n}_out")]) for i, (agent, n)
    ...          in enumerate(zip(fleet.agents, fleet.names))]
    >>> net = fc.FleetCascade(fleet, parts)
    >>> result = fc.simulate(net, [0.0, 0.0, 0.0, 0.0], 3.0, jit=False)
    >>> [round(float(v), 2) for v in result.y[-1]]
    [0.0, 0.98]
    """

    def __init__(
        self,
        fleet: Any,
        cascades: Sequence[Cascade],
        connections: Mapping[str, str] | None = None,
        name: str = "fleet",
    ) -> None:
        parts = list(cascades)
        agents = getattr(fleet, "agents", None)
        if agents is None or len(parts) != len(agents):
            raise ConfigurationError(
                f"FleetCascade: need one cascade per agent of a Fleet, got {len(parts)} for "
                f"{fleet!r}"
            )
        for i, (part, agent) in enumerate(zip(parts, agents, strict=True)):
            if not isinstance(part, Cascade) or part.system is not agent:
                raise ConfigurationError(
                    f"FleetCascade: cascade {i} must be a Cascade built for agent "
                    f"{fleet.names[i]}'s plant {agent!r}, got {part!r}"
                )
        with constructing(self):
            Layer.__init__(self, name)
            self.system, self.layers = fleet, tuple(parts)
            self.connections = dict(connections or {})
        wires, graph, order = self._wiring()
        object.__setattr__(self, "wires", wires)
        self._graph, self._order = graph, order
        self._setup_stamp = stamp(self.system, self.layers)

    # ------------------------------------------------------------ wiring
    def _wiring(self) -> tuple[dict, nx.DiGraph, list[int]]:
        fleet, parts = self.system, self.layers
        names = list(fleet.names)
        given: dict[tuple[str, str], tuple[str, str]] = {}
        for dst, src in self.connections.items():
            given[_pair(dst)] = _pair(src)
        wires: dict[tuple[str, str], tuple[str, str]] = {}
        graph = nx.DiGraph()
        graph.add_nodes_from(names)
        for i, part in enumerate(parts):
            for port in part.input_ports:
                if port == "x":
                    continue
                key = (names[i], port)
                source = given.pop(key, None) or _by_name(port)
                if source is None:
                    raise AlgebraicLoopError(
                        f"input {names[i]}.{port} is not connected: give connections="
                        f"{{'{names[i]}.{port}': '<agent>.z' or '<agent>.<output port>'}}"
                    )
                wires[key] = source
        for (agent, port), _ in given.items():
            raise AlgebraicLoopError(
                f"{agent}.{port} is not an input port of agent {agent}'s cascade (or no such "
                f"agent); agents: {names}"
            )
        for (agent, port), (src, sport) in wires.items():
            if src not in names:
                raise AlgebraicLoopError(
                    f"{agent}.{port} reads {src}.{sport}: no agent {src!r}; agents: {names}"
                )
            if src == agent:
                raise AlgebraicLoopError(f"{agent}.{port} reads its own agent's {sport!r}")
            if sport == FLAT_STATE:
                continue  # a state signal: it feeds through nothing
            outs = parts[names.index(src)].output_ports
            if sport not in outs:
                raise AlgebraicLoopError(
                    f"{agent}.{port} reads {src}.{sport}, which {src}'s cascade does not output; "
                    f"its outputs: {list(outs)} and '{FLAT_STATE}' (its flat state)"
                )
            if graph.has_edge(src, agent):
                graph.edges[src, agent]["ports"].append((sport, port))
            else:
                graph.add_edge(src, agent, ports=[(sport, port)])
        try:
            cycle = nx.find_cycle(graph)
        except nx.NetworkXNoCycle:
            cycle = None
        if cycle:
            hops = []
            for a, b, *_ in cycle:
                sport, dport = graph.edges[a, b]["ports"][0]
                hops.append(f"{b}.{dport} reads {a}.{sport}")
            path = " -> ".join([cycle[0][0], *[edge[1] for edge in cycle]])
            raise AlgebraicLoopError(
                f"the agents' cascades form an algebraic loop {path} ({'; '.join(hops)}): a "
                "cascade's output such as its flat input v is computed from the signals it "
                "reads, so agents that read each other's outputs define them by an equation, not "
                f"a formula. Read a peer's flat state ('<agent>.{FLAT_STATE}', from its plant: "
                "no loop), and let only one agent of each pair read the other's v (a priority "
                "order), or none (the predictor then drops it: PeerOutputTVO's approximate mode)"
            )
        order = [names.index(n) for n in nx.topological_sort(graph)]
        return wires, graph, order

    @property
    def parts(self) -> tuple[Cascade, ...]:
        """The agents' cascades, in the fleet's order."""
        return tuple(self.layers)

    @property
    def input_ports(self) -> tuple[str, ...]:  # type: ignore[override]
        """``x`` only: every agent's input is fed inside the fleet."""
        return ("x",)

    @property
    def output_ports(self) -> tuple[str, ...]:  # type: ignore[override]
        """``u``, the stacked applied input."""
        return ("u",)

    def setup(self, system: Any) -> None:
        """Refused: a fleet cascade is not nested in another cascade.

        Parameters
        ----------
        system : FlatSystem
            Must be the fleet.
        """
        if system is not self.system:
            raise ConfigurationError(f"the fleet cascade {self.name!r} runs only on its fleet")

    # ------------------------------------------------------------ the closed loop
    @property
    def closed_loop(self) -> ClosedLoop:
        """The closed loop of the whole fleet (built on first use, rebuilt after a change)."""
        current = stamp(self.system, self.layers)
        built = self.__dict__.get("_loop")
        if built is not None and built[0] == current:
            return built[1]
        if current != self._setup_stamp:
            for part in self.layers:
                part._rewire()
                for layer in part.layers:
                    layer.setup(part.system)
            wires, graph, order = self._wiring()
            object.__setattr__(self, "wires", wires)
            self._graph, self._order = graph, order
            self._setup_stamp = current
        loop = self._build()
        self._loop = (current, loop)
        return loop

    def declare(self, ctx: BuildContext) -> None:
        """Every agent's layer states, each in its agent's context.

        Parameters
        ----------
        ctx : BuildContext
            The build in progress.
        """
        fleet = self.system
        ctx._agents = [  # type: ignore[attr-defined]
            _agent_context(ctx, agent, ctx.x[fleet.state_slice(i)])
            for i, agent in enumerate(fleet.agents)
        ]
        for part, sub in zip(self.layers, ctx._agents, strict=True):  # type: ignore[attr-defined]
            part.declare(sub)

    def outputs(self, ctx: BuildContext, inputs: dict[str, Any]) -> dict[str, Any]:
        """Every agent's cascade, in the wiring's order; returns the stacked applied ``u``.

        Parameters
        ----------
        ctx : BuildContext
            The build in progress.
        inputs : dict
            ``{"x": the fleet's state}``.
        """
        fleet, x = self.system, inputs["x"]
        names, subs = list(fleet.names), ctx._agents  # type: ignore[attr-defined]
        states = [x[fleet.state_slice(i)] for i in range(fleet.n_agents)]
        outs: dict[int, dict[str, Any]] = {}
        ins_of: dict[int, dict[str, Any]] = {}
        for i in self._order:
            part = self.layers[i]
            ins = {"x": states[i]}
            for port in part.input_ports:
                if port == "x":
                    continue
                src, sport = self.wires[(names[i], port)]
                j = names.index(src)
                if sport == FLAT_STATE:
                    ins[port] = fleet.agents[j].flat_state(states[j])
                else:
                    ins[port] = outs[j][sport]
            ins_of[i] = ins
            outs[i] = part.outputs(subs[i], ins)
        ctx._agent_inputs = ins_of  # type: ignore[attr-defined]
        u = ca.vertcat(*[ca.vec(outs[i]["u"]) for i in range(fleet.n_agents)])
        nominals = [sub.nominal for sub in subs]
        if all(n is not None for n in nominals):
            ctx.nominal = ca.vertcat(*[ca.vec(n) for n in nominals])
        self._report_residuals(ctx, states, outs, u)
        self._report_reference(ctx, subs)
        return {"u": u}

    def _report_reference(self, ctx: BuildContext, subs: list[BuildContext]) -> None:
        """The agents' references stacked, as the fleet's tracking (a result's ``reference``,
        the reference checks before a run): an output-role stand-in without constraints."""
        refs = []
        for sub in subs:
            outs = [layer for layer in sub.layers if layer.role == "output"]
            ref = outs[0].cost.reference if outs else None
            if ref is None:
                return
            refs.append(ref)
        stand_in = OutputTVO(Tracking(StackedReference(refs)), name=self.name)
        ctx.layers.append(stand_in)
        ctx.monitor(self.name, "reference", stand_in.cost.reference(ctx.t))

    def _report_residuals(
        self, ctx: BuildContext, states: list[Any], outs: dict[int, dict[str, Any]], u: Any
    ) -> None:
        """``<layer>.peer_residual = G p^(k)``: what a layer's dropped peers' flat inputs add to
        ``d/dt eta_{k-1}`` beyond the target system, with every peer's actual flat input (its
        plant's, under its applied input)."""
        fleet, names = self.system, list(self.system.names)
        actual = [
            ca.vec(a.forward(states[j], u[fleet.input_slice(j)])[1])
            for j, a in enumerate(fleet.agents)
        ]
        for i, sub in enumerate(ctx._agents):  # type: ignore[attr-defined]
            for layer in sub.layers:
                dropped = getattr(layer, "dropped_peers", ())
                gain = outs[i].get("peer_gain")
                if dropped and gain is not None and gain.numel():
                    a = ca.vertcat(*[actual[names.index(p)] for p in dropped])
                    ctx.monitor(layer.name, "peer_residual", ca.mtimes(gain, a))

    def state_rate(self, ctx: BuildContext, inputs: dict[str, Any]) -> None:
        """Every agent's layer state rates, in the wiring's order (the plant's rate is known).

        Parameters
        ----------
        ctx : BuildContext
            The build in progress.
        inputs : dict
            ``{"x": the fleet's state}``.
        """
        subs, ins_of = ctx._agents, ctx._agent_inputs  # type: ignore[attr-defined]
        for i in self._order:
            self.layers[i].state_rate(subs[i], ins_of[i])

    def _parts(self, ctx: BuildContext) -> tuple[LoopPart, ...]:
        """One part per agent: its plant's slices of the fleet's state and input, and the
        layers built in its context (:class:`~flatctl.engine.cascade.LoopPart`)."""
        fleet = self.system
        return tuple(
            LoopPart(
                fleet.names[i],
                agent,
                fleet.state_slice(i),
                fleet.input_slice(i),
                tuple(sub.layers),
            )
            for i, (agent, sub) in enumerate(
                zip(fleet.agents, ctx._agents, strict=True)  # type: ignore[attr-defined]
            )
        )

    def agent_layers(self) -> list[Layer]:
        """Every agent's layers, in the fleet's order (nested cascades flattened)."""
        out: list[Layer] = []
        for part in self.layers:
            out.extend(layer for layer in part.layers if not isinstance(layer, Cascade))
        return out

    def __repr__(self) -> str:
        return f"FleetCascade({self.system!r}, {len(self.layers)} cascades)"


def _pair(signal: str) -> tuple[str, str]:
    if signal.count(".") != 1:
        raise ConfigurationError(f"a fleet signal is named 'agent.port', got {signal!r}")
    agent, port = signal.split(".")
    return agent, port


def _by_name(port: str) -> tuple[str, str] | None:
    """The default source of a peer port: ``peer_<a>`` from ``<a>.z``, ``peer_<a>_v`` from
    ``<a>.v``."""
    if not port.startswith("peer_"):
        return None
    rest = port[len("peer_") :]
    if rest.endswith("_v"):
        return rest[: -len("_v")], "v"
    return rest, FLAT_STATE
