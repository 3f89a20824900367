"""Cascades of layers over a networkx graph, and the closed-loop vector field they define.

A :class:`CascadeBuilder` adds layers, connects named ports (``"layer.port"``; the plant state is
``"plant.x"``, a nested cascade's own inputs are ``"input.<port>"``) and builds a
:class:`Cascade`, checking the whole graph once: missing inputs and cycles are refused with the
path. The evaluation order is stored once (topological sort). A built cascade is itself a
:class:`~flatctl.layers.base.Layer`, so cascades nest.

Every signal a layer needs reaches it through a wired port (the input layer's ``output_weight``
reads the output layer's ``barrier_curvature`` port); nothing travels beside the wiring. The
symbolic closed loop (:class:`ClosedLoop`) is built from a cascade on first use and belongs to
the cascade, not to its layers; when any parameter of the plant, a layer, a constraint or a
barrier is reassigned, the next run rebuilds it (:mod:`flatctl.configurable`).

A cascade's deployment methods (``controller``, ``generate_c``, ``export_c``) call what
:mod:`flatctl.deploy` registers here when it is imported (:func:`register_deployment`): the
engine sits below deployment and never imports it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import networkx as nx
import numpy as np

from ..configurable import constructing, epoch, stamp
from ..errors import AlgebraicLoopError, ConfigurationError
from ..layers.base import BuildContext, Guard, Layer
from ..model.jit import NumericFunction
from ..system import FlatSystem

__all__ = ["Cascade", "CascadeBuilder", "ClosedLoop", "LoopPart", "register_deployment"]

# What runs on a robot (``controller``, ``generate_c``, ``export_c``), filled by flatctl.deploy
# when it is imported (``import flatctl`` imports it): the engine sits below deployment and
# never imports it, yet a cascade keeps its deployment methods.
_DEPLOYMENT: dict[str, Callable[..., Any]] = {}


def register_deployment(
    *,
    controller: Callable[..., Any],
    generate_c: Callable[..., Any],
    export_c: Callable[..., Any],
) -> None:
    """Give :class:`Cascade` its deployment methods (called by :mod:`flatctl.deploy` on import).

    Parameters
    ----------
    controller : callable
        ``controller(cascade, x0, t0, **options)``: the sampled-data controller.
    generate_c : callable
        ``generate_c(cascade, path)``: C source of the closed loop and the controller.
    export_c : callable
        ``export_c(cascade, folder, **options)``: the self-contained C controller library.
    """
    _DEPLOYMENT.update(controller=controller, generate_c=generate_c, export_c=export_c)


def _deployment(name: str) -> Callable[..., Any]:
    try:
        return _DEPLOYMENT[name]
    except KeyError:
        raise ConfigurationError(
            f"Cascade.{name}: no deployment registered; import flatctl (or flatctl.deploy), "
            "which registers it"
        ) from None


PLANT = "plant"
EXTERNAL = "input"  # a nested cascade's own input ports, "input.<port>"


def _split(signal: str) -> tuple[str, str]:
    if signal.count(".") != 1:
        raise ConfigurationError(f"a signal is named 'layer.port', got {signal!r}")
    node, port = signal.split(".")
    return node, port


class CascadeBuilder:
    """Wire layers by named ports, then :meth:`build` a :class:`Cascade`.

    Parameters
    ----------
    system : FlatSystem
        The plant; its state is the signal ``"plant.x"``. A cascade meant to be nested reads its
        own inputs from ``"input.<port>"`` (each becomes an input port of the built cascade).

    Examples
    --------
    >>> import flatctl as fc
    >>> from flatctl.systems import DoubleIntegrator
    >>> from flatctl.constraints import Box
    >>> robot = DoubleIntegrator(dims=1)
    >>> b = fc.CascadeBuilder(robot)
    >>> b.add(fc.OutputTVO(fc.Tracking(fc.ConstantReference([1.0])), poles=[-2.0, -2.0]))
    'output_tvo'
    >>> b.add(fc.InputTVO([Box(lower=[-1.0], upper=[1.0])]))
    'input_tvo'
    >>> cascade = b.connect("output_tvo.u", "input_tvo.u").connect("input_tvo.u", "plant.u").build()
    >>> print(cascade.connection_table())
    from          ->  to
    input_tvo.u   ->  plant.u
    output_tvo.u  ->  input_tvo.u
    plant.x       ->  input_tvo.x
    plant.x       ->  output_tvo.x
    """

    def __init__(self, system: FlatSystem) -> None:
        if not isinstance(system, FlatSystem):
            raise ConfigurationError(f"a cascade needs a FlatSystem, got {system!r}")
        self.system = system
        self.layers: dict[str, Layer] = {}
        self.wires: dict[tuple[str, str], tuple[str, str]] = {}

    def add(self, layer: Layer) -> str:
        """Add a layer; returns its (unique) name.

        Parameters
        ----------
        layer : Layer
            Any layer, a built :class:`Cascade` included.
        """
        if not isinstance(layer, Layer):
            raise ConfigurationError(f"{layer!r} is not a flatctl Layer")
        if layer.name in self.layers or layer.name in (PLANT, EXTERNAL):
            raise ConfigurationError(
                f"a layer named {layer.name!r} is already in the cascade; "
                "pass name=... to make it unique"
            )
        self.layers[layer.name] = layer
        return layer.name

    def connect(self, source: str, destination: str) -> CascadeBuilder:
        """Feed output ``source`` into input ``destination``; returns the builder.

        Parameters
        ----------
        source : str
            ``"layer.port"``, ``"plant.x"``, or ``"input.<port>"`` (an input of the cascade
            itself, for a cascade meant to be nested).
        destination : str
            ``"layer.port"``, or ``"plant.u"`` for the applied input.
        """
        src, dst = _split(source), _split(destination)
        if dst in self.wires:
            raise ConfigurationError(
                f"input {destination!r} is already fed by {'.'.join(self.wires[dst])!r}"
            )
        self.wires[dst] = src
        return self

    def build(self, cascade_name: str = "cascade") -> Cascade:
        """Check the graph and return the built :class:`Cascade`.

        Parameters
        ----------
        cascade_name : str
            The cascade's name when nested in another one.

        Returns
        -------
        Cascade

        Raises
        ------
        AlgebraicLoopError
            An unknown layer or port, an input nobody feeds, no applied input, or a cycle among
            layers (named by its path).
        """
        wires, graph, order = self._graph()
        return Cascade._from_graph(
            self.system, [self.layers[n] for n in order], wires, graph, cascade_name
        )

    def _graph(self) -> tuple[dict, nx.DiGraph, list[str]]:
        """The checked wiring: ``(wires, graph, evaluation order)`` (no layer is set up)."""
        wires = dict(self.wires)
        for name, layer in self.layers.items():
            if "x" in layer.input_ports and (name, "x") not in wires:
                wires[(name, "x")] = (PLANT, "x")
        graph = nx.DiGraph()
        graph.add_node(PLANT)
        if any(src == EXTERNAL for src, _ in wires.values()):
            graph.add_node(EXTERNAL)
        graph.add_nodes_from(self.layers)
        for (dst, dport), (src, sport) in wires.items():
            self._check_port(src, sport, output=True)
            self._check_port(dst, dport, output=False)
            graph.add_edge(src, dst, ports=[(sport, dport)]) if not graph.has_edge(
                src, dst
            ) else graph.edges[src, dst]["ports"].append((sport, dport))
        for name, layer in self.layers.items():
            for port in layer.input_ports:
                if (name, port) not in wires and port not in layer.optional_input_ports:
                    raise AlgebraicLoopError(
                        f"input {name}.{port} is not connected; available signals: "
                        f"{self._available()}"
                    )
        if (PLANT, "u") not in wires:
            raise AlgebraicLoopError(
                "no layer feeds the plant input: connect(..., 'plant.u'); available signals: "
                f"{self._available()}"
            )
        layer_graph = graph.subgraph(self.layers)
        try:
            cycle = nx.find_cycle(layer_graph)
        except nx.NetworkXNoCycle:
            cycle = None
        if cycle:
            path = " -> ".join([cycle[0][0], *[edge[1] for edge in cycle]])
            raise AlgebraicLoopError(
                f"the layers form a cycle {path}: an algebraic loop. Feedback goes through the "
                "plant state ('plant.x'); break the cycle or put a stateful layer's output there"
            )
        order = [n for n in nx.topological_sort(layer_graph)]
        return wires, graph, order

    def _check_port(self, node: str, port: str, output: bool) -> None:
        if node == EXTERNAL:
            if not output:
                raise AlgebraicLoopError(
                    f"'{EXTERNAL}.{port}' is a cascade input: it can only feed a layer"
                )
            return
        if node == PLANT:
            allowed = ("x",) if output else ("u",)
        elif node in self.layers:
            layer = self.layers[node]
            allowed = layer.output_ports if output else layer.input_ports
        else:
            raise AlgebraicLoopError(f"unknown layer {node!r}; layers: {[PLANT, *self.layers]}")
        if port not in allowed:
            kind = "output" if output else "input"
            raise AlgebraicLoopError(
                f"{node} has no {kind} port {port!r}; its {kind}s: {list(allowed)}"
            )

    def _available(self) -> list[str]:
        return ["plant.x"] + [
            f"{n}.{p}" for n, layer in self.layers.items() for p in layer.output_ports
        ]


@dataclass(frozen=True)
class LoopPart:
    """One plant's share of a closed loop: the whole plant for a :class:`Cascade`, one agent's
    for a :class:`~flatctl.engine.network.FleetCascade`.

    Attributes
    ----------
    name : str
        The cascade's name, or the agent's.
    system : FlatSystem
        The plant the part's layers were built for.
    states : slice
        Its plant state in the closed-loop state ``X``.
    inputs : slice
        Its input in the applied ``u``.
    layers : tuple of Layer
        Its layers (nested cascades flattened), in evaluation order.
    """

    name: str
    system: Any
    states: slice
    inputs: slice
    layers: tuple[Layer, ...]


@dataclass
class ClosedLoop:
    """The compiled closed loop of a cascade and its plant (built once per set of parameters).

    Attributes
    ----------
    rhs : casadi.Function
        ``(X, t) -> Xdot``: the closed-loop vector field, ``X`` = plant state then layer states.
    signals : casadi.Function
        ``(X, t) -> named signals``: ``y``, ``u``, ``u_nominal``, ``guards``, ``regular`` and
        every layer's monitors as ``"layer.name"``.
    guards : list of Guard
        Inequalities that must stay strictly negative.
    regular_labels : tuple of str
        Labels of the plant's regularity conditions (``regular(x) > 0``).
    state_labels : tuple of str
        Label of each entry of ``X``.
    n_plant : int
        Size of the plant state (the first entries of ``X``).
    initializers : list
        ``(layer name, input function, slice of X, initializer)`` per stateful layer, in order.
    layers : tuple of Layer
        Every layer of the loop, nested cascades flattened, in evaluation order.
    validators : list
        Time-varying parameters and schedules checked over a run's interval.
    parts : tuple of LoopPart
        Each plant's share of the loop and the layers built for it: one for a cascade, one per
        agent for a :class:`~flatctl.engine.network.FleetCascade` (whose :attr:`layers` hold only
        its stacked reference's stand-in).
    monitor_names : tuple of str
        The ``"layer.name"`` signals, in the order of :attr:`signals`' outputs.
    diagnostic_names : tuple of str
        The signals a result evaluates only when read: ``u_nominal`` and the monitors reported
        as diagnostic.
    cache : dict
        Integrators and mapped functions made from this loop (dropped with it on a rebuild).
    """

    rhs: ca.Function
    signals: ca.Function
    guards: list[Guard]
    regular_labels: tuple[str, ...]
    state_labels: tuple[str, ...]
    n_plant: int
    initializers: list[tuple[str, NumericFunction, slice, Any]]
    layers: tuple[Layer, ...] = ()
    validators: list[Any] = field(default_factory=list)
    parts: tuple[LoopPart, ...] = ()
    monitor_names: tuple[str, ...] = ()
    diagnostic_names: tuple[str, ...] = ()
    has_nominal: bool = False
    cache: dict[Any, Any] = field(default_factory=dict)

    @property
    def n_states(self) -> int:
        """Size of the closed-loop state ``X``."""
        return len(self.state_labels)

    def layers_of(self, role: str | type) -> list[Layer]:
        """The loop's layers of a :attr:`~flatctl.layers.base.Layer.role`, in evaluation order.

        Parameters
        ----------
        role : {"output", "input"} or type
            What the layers do (an output layer, an input layer); or a
            :class:`~flatctl.layers.base.Layer` subclass, for its instances.
        """
        if isinstance(role, type):
            return [layer for layer in self.layers if isinstance(layer, role)]
        return [layer for layer in self.layers if layer.role == role]

    def guard_labels(self) -> list[tuple[str, str, str]]:
        """``(kind, layer, label)`` for each entry of the stacked guard vector."""
        return [(g.kind, g.name, label) for g in self.guards for label in g.labels]

    def entry_guards(self) -> list[Guard]:
        """The :class:`Guard` of each entry of the stacked guard vector."""
        return [g for g in self.guards for _ in g.labels]

    def strict_indices(self) -> list[int]:
        """Indices, in the stacked guard vector, of the strict (not relaxed) guards."""
        return [i for i, g in enumerate(self.entry_guards()) if not g.relaxed]

    def guarded_rhs(self, X: Any, t: Any) -> Any:
        """The closed-loop vector field, NaN wherever a strict guard is not strictly negative.

        Every adaptive integrator of the closed loop (``simulate``'s CVODES, the sampled-data
        controller's prediction, ``flatctl bench``'s batch) integrates this field. The barrier
        laws are defined only strictly inside their sets, but their formulas stay finite past a
        boundary (``1/s`` terms), so an error-controlled step can land across a thin margin and be
        accepted (measured: an input constraint at +0.096 where the law keeps -2.6e-3). A
        non-finite right-hand side is a recoverable error for CVODES: it retries a shorter step,
        so every accepted step stays inside. If no step can (the law has lost authority, e.g.
        under input saturation), CVODES stops; the caller then names the crossed constraint with
        one step of the plain field :attr:`rhs`. Fixed-step RK4 integrates the plain field and
        halves a step that would cross a strict guard instead (:func:`flatctl.engine.rk4.rk4_step`);
        the check at every sample names a crossing that remains.

        Parameters
        ----------
        X : casadi.SX or casadi.MX, shape (n_states, 1)
            Closed-loop state.
        t : casadi.SX or casadi.MX, scalar
            Time (s).

        Returns
        -------
        casadi.SX or casadi.MX, shape (n_states, 1)
        """
        rhs = self.rhs(X, t)
        strict = self.strict_indices()
        if not strict:
            return rhs
        guards = self.signals(X, t)[self.signals.index_out("guards")]
        inside = ca.mmax(guards[strict]) < 0
        return ca.cse(rhs + ca.if_else(inside, 0.0, float("nan")))

    def validate_time_varying(self, t0: float, t_final: float) -> None:
        """Let every constraint with time-varying parameters (crossed bounds, a radius that turns
        negative) and every barrier schedule (``c(t) > 0``) check itself over ``[t0, t_final]``.

        Parameters
        ----------
        t0, t_final : float
            The run's interval (s).

        Raises
        ------
        ConfigurationError
            From the first constraint or schedule that fails, naming the time and the value.
        """
        for item in self.validators:
            item.validate(t_final, t0=t0)


class Cascade(Layer):
    """A built chain or graph of layers driving a flat system; itself a :class:`Layer`.

    Parameters
    ----------
    system : FlatSystem
        The plant.
    layers : sequence of Layer
        A chain: each layer's input ``u`` is the previous layer's output ``u``; every ``x`` input is
        the plant state; any other input port is fed by the nearest layer upstream with an output
        port of that name (the input layer's ``barrier_curvature`` from the output layer); the
        last layer's ``u`` is applied to the plant. Inputs of the first layer that nothing
        upstream provides (other than ``x``) become the cascade's own input ports, so a chain
        such as ``[filter, input_layer]`` nests after an output layer. Use
        :class:`CascadeBuilder` for a general graph.
    name : str
        Name when nested in another cascade.

    Raises
    ------
    ConfigurationError
        Empty chain, or a layer that fails its setup against the plant.
    AlgebraicLoopError
        A layer input that nothing in the chain provides.

    Notes
    -----
    As a layer, a cascade's input ports are ``x`` and its ``"input.<port>"`` signals; its output
    ports are every output port of its layers (for a name several layers produce, the last one
    in evaluation order), with ``u`` the signal applied to the plant. ``u_nominal`` of a result
    is the ``u`` of the first layer that produces a ``u`` without reading one (the output layer
    of the bundled chain).

    The closed loop is built on first use (:attr:`closed_loop`) and rebuilt after any parameter
    of the plant, a layer, a cost, a constraint or a barrier is reassigned.

    Examples
    --------
    The bundled chain: an output layer, then an input layer that keeps ``|a| <= 2``.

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
    >>> [layer.name for layer in cascade.layers]
    ['output_tvo', 'input_tvo']
    >>> sorted(cascade.graph.nodes)
    ['input_tvo', 'output_tvo', 'plant']
    >>> result = fc.simulate(cascade, [0.0, 0.0], 2.0, jit=False)
    >>> bool(result.max_violation() < 0)
    True

    A chain whose first layer reads a request nothing upstream provides takes it as an input of
    its own, so it can be nested after an output layer:

    >>> limits = fc.InputTVO([Box(lower=[-2.0], upper=[2.0])])
    >>> limits_only = fc.Cascade(DoubleIntegrator(dims=1), [limits])
    >>> limits_only.input_ports
    ('x', 'u')
    """

    def __init__(self, system: FlatSystem, layers: Sequence[Layer], name: str = "cascade") -> None:
        layers = list(layers)
        if not layers:
            raise ConfigurationError("a cascade needs at least one layer")
        built = _chain(system, layers).build(name)
        self.__dict__.update(built.__dict__)
        self._chain = True

    @classmethod
    def _from_graph(
        cls, system: FlatSystem, layers: list[Layer], wires: dict, graph: nx.DiGraph, name: str
    ) -> Cascade:
        self = cls.__new__(cls)
        with constructing(self):
            Layer.__init__(self, name)
            self.system, self.layers, self.wires = system, tuple(layers), wires
        self._graph = graph
        _hear_downstream(self.layers)
        for layer in layers:
            layer.setup(system)
        self._setup_stamp = stamp(self.system, self.layers)
        return self

    @property
    def graph(self) -> nx.DiGraph:
        """The wiring as a networkx graph (nodes: ``plant``, ``input`` and the layers)."""
        return self._graph

    # ------------------------------------------------------------ as a Layer
    @property
    def input_ports(self) -> tuple[str, ...]:  # type: ignore[override]
        """``x`` and the cascade's own inputs (``"input.<port>"`` wires)."""
        external = sorted({port for src, port in self.wires.values() if src == EXTERNAL})
        return ("x", *[p for p in external if p != "x"])

    @property
    def output_ports(self) -> tuple[str, ...]:  # type: ignore[override]
        """Every output port of its layers (the last producer of a name wins), ``u`` first."""
        ports = {port for layer in self.layers for port in layer.output_ports}
        return ("u", *sorted(ports - {"u"}))

    def setup(self, system: Any) -> None:
        """Set up every layer against ``system`` (a nested cascade must share the plant).

        Parameters
        ----------
        system : FlatSystem
            The plant.
        """
        if system is not self.system:
            raise ConfigurationError(
                f"the nested cascade {self.name!r} was built for {self.system!r}, not {system!r}"
            )
        for layer in self.layers:
            layer.setup(system)

    def declare(self, ctx: BuildContext) -> None:
        """Declare every layer's state, in evaluation order."""
        for layer in self.layers:
            layer.declare(ctx)

    def outputs(self, ctx: BuildContext, inputs: dict[str, Any]) -> dict[str, Any]:
        """Every layer's outputs, in evaluation order, from the plant state and the cascade's
        own inputs; returns the cascade's output ports."""
        signals: dict[tuple[str, str], Any] = {(PLANT, "x"): inputs["x"]}
        for port, expr in inputs.items():
            signals[(EXTERNAL, port)] = expr
        layer_inputs: dict[str, dict[str, Any]] = {}
        produced: dict[str, Any] = {}
        for layer in self.layers:
            ins = {
                port: signals[self.wires[(layer.name, port)]]
                for port in layer.input_ports
                if (layer.name, port) in self.wires  # an unwired optional port is left out
            }
            layer_inputs[layer.name] = ins
            outs = layer.outputs(ctx, ins)
            missing = set(layer.output_ports) - set(outs)
            if missing:
                raise AlgebraicLoopError(
                    f"layer {layer.name} did not produce outputs {sorted(missing)}"
                )
            for port, expr in outs.items():
                signals[(layer.name, port)] = expr
                produced[port] = expr
            if not isinstance(layer, Cascade):
                ctx.layers.append(layer)
            if ctx.nominal is None and "u" in outs and "u" not in layer.input_ports:
                ctx.nominal = outs["u"]
        ctx.layer_inputs[id(self)] = layer_inputs
        produced["u"] = signals[self.wires[(PLANT, "u")]]
        return produced

    def state_rate(self, ctx: BuildContext, inputs: dict[str, Any]) -> None:
        """Every layer's state rate, in evaluation order."""
        layer_inputs = ctx.layer_inputs[id(self)]
        for layer in self.layers:
            ins = layer_inputs[layer.name]
            before = len(ctx.rates)
            layer.state_rate(ctx, ins)
            owned = [i for i, o in enumerate(ctx.state_owners) if o == layer.name]
            if owned and not all(i in ctx.rates for i in owned) and len(ctx.rates) == before:
                raise AlgebraicLoopError(f"layer {layer.name} declared a state but set no rate")
            if owned and not isinstance(layer, Cascade):
                ctx.initializers[layer.name] = (layer.initializer(ctx, ins), ins)

    # ------------------------------------------------------------ the closed loop
    @property
    def closed_loop(self) -> ClosedLoop:
        """The closed loop with the plant: vector field, signals, guards.

        Built on first use and kept; rebuilt when a parameter of the plant, a layer, a cost, a
        constraint or a barrier has been reassigned since (so a change takes effect on the next
        run, never silently ignored).
        """
        built = self.__dict__.get("_loop")
        now = (epoch(), id(self))  # a copy of the cascade is another object: stamped afresh
        if built is not None and built[2] == now:  # nothing anywhere was reassigned since
            return built[1]
        current = stamp(self.system, self.layers)
        if built is not None and built[0] == current:
            self._loop = (current, built[1], now)
            return built[1]
        if current != self._setup_stamp:
            self._rewire()
            _hear_downstream(self.layers)
            for layer in self.layers:
                layer.setup(self.system)
            self._setup_stamp = current
        loop = self._build()
        self._loop = (current, loop, now)
        return loop

    def _rewire(self) -> None:
        """Wire the layers again for their current ports (a layer's ports may depend on its
        parameters: InputTVO's ``barrier_curvature`` with an ``output_weight``), nested cascades
        first: a chain by the chain rule, a graph's wires checked again."""
        for layer in self.layers:
            if isinstance(layer, Cascade):
                layer._rewire()
        if self.__dict__.get("_chain"):
            builder = _chain(self.system, self.layers)
        else:
            builder = CascadeBuilder(self.system)
            for layer in self.layers:
                builder.add(layer)
            builder.wires = dict(self.wires)
        wires, graph, order = builder._graph()
        # Derived from the layers' parameters, so no version bump: the stamp stays the same.
        object.__setattr__(self, "wires", wires)
        object.__setattr__(self, "layers", tuple(builder.layers[n] for n in order))
        self._graph = graph

    def _build(self) -> ClosedLoop:
        system = self.system
        external = [p for p in self.input_ports if p != "x"]
        if external:
            raise AlgebraicLoopError(
                f"the cascade {self.name!r} reads inputs {external} of its own "
                f"('{EXTERNAL}.<port>'): it can only run nested in another cascade that feeds them"
            )
        ctx = BuildContext(system)
        self.declare(ctx)
        u = self.outputs(ctx, {"x": ctx.x})["u"]
        ctx.set_rate(ctx.x, system.functions["dynamics"](ctx.x, u))
        self.state_rate(ctx, {"x": ctx.x})
        X, t = ctx.state, ctx.t
        regular = system.functions["regular"](ctx.x)
        guards = ctx.guards
        guard_expr = ca.vertcat(*[g.expr for g in guards]) if guards else ca.SX(0, 1)
        has_nominal = ctx.nominal is not None
        nominal = ctx.nominal if has_nominal else ca.SX.nan(system.n_inputs, 1)
        names = ["y", "u", "u_nominal", "guards", "regular", *ctx.monitors]
        exprs = [system.flat_output(ctx.x), u, nominal, guard_expr, regular, *ctx.monitors.values()]
        # Common subexpressions merged once: a third fewer operations in every evaluation.
        signals = ca.Function("signals", [X, t], ca.cse(exprs), ["X", "t"], names)
        rhs = ca.Function("closed_loop", [X, t], [ca.cse(ctx.state_rate)], ["X", "t"], ["Xdot"])
        offsets = np.cumsum([0] + [s.numel() for s in ctx.state_symbols])
        initializers = []
        for owner, (initial, ins) in ctx.initializers.items():
            index = ctx.state_owners.index(owner)
            names_in = list(ins)
            f = ca.Function(
                f"init_{owner}", [X, t], [ins[n] for n in names_in], ["X", "t"], names_in
            )
            where = slice(int(offsets[index]), int(offsets[index + 1]))
            initializers.append((owner, NumericFunction(f), where, initial))
        initializers.sort(key=lambda item: item[2].start)
        labels = tuple(label for group in ctx.state_labels for label in group)
        return ClosedLoop(
            rhs=rhs,
            signals=signals,
            guards=guards,
            regular_labels=system.regular_labels(),
            state_labels=labels,
            n_plant=system.n_states,
            initializers=initializers,
            layers=tuple(ctx.layers),
            validators=ctx.validators,
            parts=self._parts(ctx),
            monitor_names=tuple(ctx.monitors),
            diagnostic_names=("u_nominal", *ctx.diagnostics),
            has_nominal=has_nominal,
        )

    def _parts(self, ctx: BuildContext) -> tuple[LoopPart, ...]:
        """The loop's one part: the whole plant and every layer (see :class:`LoopPart`)."""
        system = self.system
        return (
            LoopPart(
                self.name,
                system,
                slice(0, system.n_states),
                slice(0, system.n_inputs),
                tuple(ctx.layers),
            ),
        )

    def initial_state(self, x0: Any, t0: float = 0.0) -> np.ndarray:  # type: ignore[override]
        """Closed-loop initial state ``X0`` (plant state then layer states) at ``t0``.

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Plant state.
        t0 : float
            Initial time (s).

        Returns
        -------
        numpy.ndarray, shape (n_states,)
        """
        return self._initial_state(self.closed_loop, x0, t0)

    def _initial_state(self, loop: ClosedLoop, x0: Any, t0: float) -> np.ndarray:
        """:meth:`initial_state` of an already built ``loop`` (no second parameter stamp)."""
        X0 = np.zeros(loop.n_states)
        X0[: loop.n_plant] = np.asarray(x0, dtype=float).reshape(-1)
        for _, f, where, initial in loop.initializers:
            ins = {k: v.reshape(-1) for k, v in zip(f.f.name_out(), f(X0, t0), strict=True)}
            X0[where] = initial(ins, t0)
        return X0

    def check(self, x0: Any, t_final: float, t0: float = 0.0, dt: float = 1e-3) -> list[Any]:
        """The reference findings over a run: where the input that exact tracking needs leaves
        the input limits, where the reference leaves an output constraint or passes a singular
        point of the flatness maps, and a run past the reference's last knot.

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Initial plant state (checked for size and finiteness).
        t_final : float
            Final time (s).
        t0 : float
            Initial time (s).
        dt : float
            Grid spacing of the check (s).

        Returns
        -------
        list of Finding
            :class:`flatctl.engine.checks.Finding` records; :func:`flatctl.simulate` warns with the
            same
            (:class:`flatctl.engine.checks.ReferenceWarning`).
        """
        from .checks import check_cascade

        self.system.check_state(x0, t0, "initial state")
        return check_cascade(self, float(t0), float(t_final), dt)

    # ------------------------------------------------------------ deployment
    def controller(self, x0: Any, t0: float = 0.0, **options: Any) -> Any:
        """A sampled-data controller: ``update(x_measured, t)`` and ``input(t)``
        (see :class:`flatctl.deploy.controller.SampledController`).

        Parameters
        ----------
        x0 : array_like, shape (n,)
            First measured plant state.
        t0 : float
            Its time (s).
        **options
            ``rtol``, ``atol`` (CVODES tolerances of the prediction between samples) and
            ``window`` (s), passed on to :class:`~flatctl.deploy.controller.SampledController`.

        Returns
        -------
        flatctl.deploy.controller.SampledController

        Raises
        ------
        ConfigurationError
            A non-positive ``window``, a measured state of the wrong size or not finite, or a
            time-varying parameter that fails its check over ``[t0, t0 + window]``.
        InfeasibleStartError
            ``x0`` is on or outside a constraint.
        SingularityError
            ``x0`` lies where the flatness maps are undefined, or the closed loop's law is not
            defined there (a layer's ``M`` singular: the layer named), as :func:`flatctl.simulate`
            refuses such a start.
        """
        return _deployment("controller")(self, x0, t0, **options)

    def generate_c(self, path: Any) -> Any:
        """Write C source of the closed loop and the controller
        (see :func:`flatctl.deploy.controller.generate_c`).

        Parameters
        ----------
        path : str or pathlib.Path
            The C file to write (its suffix is replaced by ``.c``; a ``.h`` header is written
            beside it; missing parent directories are created).

        Returns
        -------
        pathlib.Path
            The ``.c`` file written.
        """
        return _deployment("generate_c")(self, path)

    def export_c(self, folder: Any, **options: Any) -> Any:
        """Write a self-contained C controller library (header, sources, Makefile, example)
        into ``folder`` (see :func:`flatctl.deploy.export.export_c`).

        Parameters
        ----------
        folder : str or Path
            Output folder (created if missing).
        **options
            ``x0``, ``t_final``, ``name``, ``max_step`` of :func:`flatctl.deploy.export.export_c`.
        """
        return _deployment("export_c")(self, folder, **options)

    # ------------------------------------------------------------ inspection
    def connection_table(self) -> str:
        """A table of every wire: source signal -> destination input.

        Returns
        -------
        str
            One line per wire, ``from -> to``, sorted by source.
        """
        rows = [("from", "to")]
        for (dst, dport), (src, sport) in sorted(self.wires.items(), key=lambda kv: (kv[1], kv[0])):
            rows.append((f"{src}.{sport}", f"{dst}.{dport}"))
        width = max(len(r[0]) for r in rows)
        return "\n".join(f"{a:<{width}}  ->  {b}" for a, b in rows)

    def draw(self, ax: Any = None) -> Any:
        """Draw the block diagram with matplotlib; returns the Axes.

        Parameters
        ----------
        ax : matplotlib.axes.Axes, optional
            Where to draw (default: a new figure).
        """
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(6, 3))
        order = (
            [n for n in (EXTERNAL,) if n in self.graph]
            + [PLANT]
            + [layer.name for layer in self.layers]
        )
        pos = {name: (i, 0.0) for i, name in enumerate(order)}
        nx.draw_networkx_nodes(
            self.graph, pos, ax=ax, node_shape="s", node_size=2500, node_color="#dde6f5"
        )
        nx.draw_networkx_labels(self.graph, pos, ax=ax, font_size=8)
        nx.draw_networkx_edges(
            self.graph, pos, ax=ax, arrows=True, connectionstyle="arc3,rad=0.3", node_size=2500
        )
        labels = {
            (u, v): ", ".join(f"{a}->{b}" for a, b in d["ports"])
            for u, v, d in self.graph.edges(data=True)
        }
        nx.draw_networkx_edge_labels(
            self.graph, pos, edge_labels=labels, ax=ax, font_size=7, connectionstyle="arc3,rad=0.3"
        )
        ax.set_axis_off()
        return ax

    def __repr__(self) -> str:
        names = ", ".join(layer.name for layer in self.layers)
        return f"Cascade({type(self.system).__name__}, [{names}])"


def _hear_downstream(layers: Sequence[Layer]) -> None:
    """Let each layer that listens (``hear_downstream``) read the layers after it: an output
    layer's default tuning reads the input limits downstream (flatctl.layers.defaults)."""
    for i, layer in enumerate(layers):
        hook = getattr(layer, "hear_downstream", None)
        if hook is not None:
            hook(layers[i + 1 :])


def _chain(system: FlatSystem, layers: Sequence[Layer]) -> CascadeBuilder:
    """The wiring of a chain (see :class:`Cascade`), on a builder: ``u`` to ``u``, ``x`` to the
    plant, every other port from the nearest layer upstream that outputs it."""
    layers = list(layers)
    builder = CascadeBuilder(system)
    for layer in layers:
        builder.add(layer)
    for i, layer in enumerate(layers):
        for port in layer.input_ports:
            if port == "x":
                continue
            source = next((p.name for p in reversed(layers[:i]) if port in p.output_ports), None)
            if source is not None:
                builder.connect(f"{source}.{port}", f"{layer.name}.{port}")
            elif port in layer.optional_input_ports:
                continue  # a port the layer does without (InputTVO's "auto" output weight)
            elif i == 0:
                builder.connect(f"{EXTERNAL}.{port}", f"{layer.name}.{port}")
            else:
                offered = sorted({p for q in layers[:i] for p in q.output_ports})
                raise AlgebraicLoopError(
                    f"layer {layer.name} reads {port!r}, which no layer before it in the "
                    f"chain outputs (they output {offered}); put a layer that provides "
                    f"{port!r} upstream, or wire the graph with CascadeBuilder"
                )
    builder.connect(f"{layers[-1].name}.u", "plant.u")
    return builder
