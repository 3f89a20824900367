"""A fleet problem: agents swapping places among moving discs, built three ways.

:class:`FleetProblem` holds the data (a :class:`~flatctl.model.fleet.Fleet`, one reference per
agent, a minimum distance, moving discs, per-agent input limits, the layers' tunings) and builds:

- :meth:`FleetProblem.centralized`: one stacked cascade on the fleet; the output layer carries
  every agent's keep-out half-spaces and a :class:`~flatctl.constraints.Separation` per coupled
  pair (``mode="reference"``: exact half-spaces, ``mode="position"``: the true distances with
  :class:`~flatctl.layers.ApproximateOutputTVO`);
- :meth:`FleetProblem.decentralized`: one cascade per agent on its own plant; each separation is
  cut at the references' midpoint (:func:`~flatctl.constraints.split_separation`), so an agent
  reads only known signals and its own state, and the cascades need no wires between them;
- :meth:`FleetProblem.ports`: one cascade per agent wired to its peers' live signals by ports
  (:class:`~flatctl.engine.network.FleetCascade`): each keeps a
  :class:`~flatctl.constraints.LiveSeparation` from each peer it yields to, a half-space whose
  normal follows the peer's actual position, and the peers' flat inputs are read in a priority
  order (exact predictor) or dropped (approximate);
- :meth:`FleetProblem.nmpc`: the NMPC on the stacked problem with the true distances.

Coupled pairs are those whose references come within ``couple_within`` of each other; every
pair is measured (:meth:`FleetProblem.margins`). Constraint plug-ins are reached through the
registry (the core never imports ``constraints/``).
"""

from __future__ import annotations

import copy
import itertools
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ..engine.cascade import Cascade
from ..engine.network import FleetCascade
from ..errors import ConfigurationError
from ..layers import ApproximateOutputTVO, ApproximationWarning, InputTVO, OutputTVO, PeerOutputTVO
from ..model.barrier import LogBarrier
from ..model.cost import Tracking
from ..model.fleet import Fleet
from ..model.reference import BentLineReference, Reference, SplineReference
from ..registry import CONSTRAINTS_GROUP, plugin_class
from .schema import SCHEMA

__all__ = ["WMR_TUNING", "FleetProblem", "circle_swap", "square_swap", "swap_references"]


def swap_references(
    starts: Any, goals: Any, duration: float, bend: float = 0.0, knots: int | None = None
) -> list[Reference]:
    """Straight paths from ``starts`` to ``goals`` at constant speed, each bent by
    ``bend sin(pi s)`` to its right (a roundabout: paths through one point do not cross there).

    Parameters
    ----------
    starts, goals : array_like, shape (N, 2)
        Positions (m).
    duration : float
        Time of the motion (s).
    bend : float
        Largest sideways offset (m), at mid-path.
    knots : int, optional
        None (default): each path as its closed form (:class:`~flatctl.BentLineReference`, a
        few operations per evaluation). A number: a cubic spline through that many samples of
        it instead (``C^2``; a piecewise-constant lookup per coefficient, and a jump of the
        third derivative at every knot).

    Returns
    -------
    list of Reference
        One per path.
    """
    starts, goals = np.asarray(starts, float), np.asarray(goals, float)
    if knots is None:
        return [BentLineReference(a, b, duration, bend) for a, b in zip(starts, goals, strict=True)]
    s = np.linspace(0.0, 1.0, int(knots))
    refs: list[Reference] = []
    for a, b in zip(starts, goals, strict=True):
        d = b - a
        right = np.array([d[1], -d[0]]) / max(np.linalg.norm(d), 1e-12)
        pts = a + s[:, None] * d + bend * np.sin(np.pi * s)[:, None] * right
        refs.append(SplineReference(s * duration, pts, degree=3))
    return refs


def circle_swap(robots: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """``robots`` positions equally spaced on a circle and their antipodes, shape (N, 2) each."""
    a = 2 * np.pi * np.arange(int(robots)) / int(robots)
    starts = radius * np.c_[np.cos(a), np.sin(a)]
    return starts, -starts


def square_swap(side: float) -> tuple[np.ndarray, np.ndarray]:
    """Four corners of a square of ``side`` (m) centred at 0, and the diagonally opposite ones."""
    h = 0.5 * side
    starts = np.array([[h, h], [-h, h], [-h, -h], [h, -h]])
    return starts, -starts


#: The bundled single-robot WMR scenario's tunings (scenarios/wmr_paper.toml): what the fleet
#: scenarios used before they took the layers' own defaults (docs/fleets.md, "Tuning"); give them
#: as ``output`` / ``input`` (``[fleet.output_layer]`` / ``[fleet.input_layer]``) to run so.
WMR_TUNING: dict[str, dict[str, Any]] = {
    "output": {
        "c0": 3.704,
        "rate": 0.1202,
        "c_max": 17.48,
        "reach": 0.413,
        "coefficients": [121.2, 30.72],
    },
    "input": {"c0": 1.832, "rate": 0.1096, "gain": 33.63},
}
_OUTPUT_KEYS = {"c0", "rate", "c_max", "reach", "coefficients", "poles"}
_INPUT_KEYS = {"c0", "rate", "c_max", "gain"}


def _make(kind: str, **params: Any) -> Any:
    """The registered constraint plug-in ``kind`` made with ``params``."""
    return plugin_class(CONSTRAINTS_GROUP, kind)(**params)


@dataclass
class FleetProblem:
    """Agents tracking references among moving discs, keeping a distance from each other.

    Attributes
    ----------
    agents : sequence of FlatSystem
        Planar robots of one flat order (e.g. wheeled mobile robots).
    references : sequence of Reference
        One per agent (m).
    distance : float
        Minimum distance between any two agents (m).
    t_final : float
        Run length (s).
    obstacles : list of dict
        Moving discs: ``center`` (array or callable of t, m), ``radius`` (m), ``name``.
    input_lower, input_upper : array_like, shape (m_i,)
        Each agent's input box (its units; the WMR's ``(a, w)`` in m/s^2, rad/s).
    speed_max : float or None
        Each agent's speed limit (m/s), a speed-limit constraint on its state, or None.
    couple_within : float or None
        Pairs whose references come closer than this (m) get a separation constraint (default
        ``3 distance``); ``inf``: every pair.
    output, input : dict
        Tunings: ``c0``, ``rate``, ``c_max``, ``reach``, ``coefficients`` (or ``poles``) of the
        output layer; ``c0``, ``rate``, ``c_max``, ``gain`` of the input layer. What is not given
        is the layer's own default (:mod:`flatctl.layers.defaults`, derived from each problem's
        scales); :data:`WMR_TUNING` is the single-robot WMR scenario's.
    starts : array_like, shape (N, 2), optional
        Start positions (default the references' starts).
    names : sequence of str, optional
        Agent names.
    """

    agents: Sequence[Any]
    references: Sequence[Reference]
    distance: float
    t_final: float
    obstacles: list[dict[str, Any]] = field(default_factory=list)
    input_lower: Any = (-3.0, -2.0)
    input_upper: Any = (3.0, 2.0)
    speed_max: float | None = None
    couple_within: float | None = None
    output: dict[str, Any] = field(default_factory=dict)
    input: dict[str, Any] = field(default_factory=dict)
    starts: Any = None
    names: Sequence[str] | None = None

    def __post_init__(self) -> None:
        self.fleet = Fleet(self.agents, self.names)
        if len(self.references) != self.fleet.n_agents:
            raise ConfigurationError(
                f"FleetProblem: {len(self.references)} references for {self.fleet.n_agents} agents"
            )
        if not (np.isfinite(self.distance) and self.distance > 0):
            raise ConfigurationError(
                f"FleetProblem: distance must be positive, got {self.distance}"
            )

    # ------------------------------------------------------------ geometry
    def _ref_samples(self, n: int = 401) -> tuple[np.ndarray, np.ndarray]:
        times = np.linspace(0.0, self.t_final, n)
        return times, np.stack([r.numeric(times) for r in self.references])

    @property
    def pairs(self) -> list[tuple[int, int]]:
        """The coupled pairs ``(i, j)``, ``i < j``: references closer than ``couple_within``."""
        within = 3.0 * self.distance if self.couple_within is None else self.couple_within
        _, r = self._ref_samples()
        out = []
        for i, j in itertools.combinations(range(len(r)), 2):
            if np.min(np.linalg.norm(r[i] - r[j], axis=1)) < within:
                out.append((i, j))
        return out

    def initial_state(self, jitter: Any = None) -> np.ndarray:
        """The fleet's start: each agent at its start (default the reference's), moving along
        its reference's velocity; ``jitter`` (shape (N, 2), m) moves the positions."""
        t = ca.SX.sym("t")
        z0 = np.zeros(self.fleet.order * self.fleet.n_inputs)
        for i, r in enumerate(self.references):
            f = ca.Function("jet", [t], [r(t), ca.jacobian(r(t), t)])
            p, v = (np.asarray(a, float).ravel() for a in f(0.0))
            if self.starts is not None:
                p = np.asarray(self.starts, float)[i]
            if jitter is not None:
                p = p + np.asarray(jitter, float)[i]
            sl = self.fleet.output_slice(i)
            m = self.fleet.n_inputs
            z0[sl] = p
            z0[m + sl.start : m + sl.stop] = v
        return np.asarray(self.fleet.state_from_flat(z0), float).ravel()

    # ------------------------------------------------------------ constraints
    def _discs(self, i: int, normal: str) -> list[Any]:
        cache = self.__dict__.setdefault("_disc_cache", {})
        if (i, normal) not in cache:
            cache[(i, normal)] = self._make_discs(i, normal)
        return cache[(i, normal)]

    def _make_discs(self, i: int, normal: str) -> list[Any]:
        return [
            _make(
                "keep_out_disc",
                center=o["center"],
                radius=o["radius"],
                towards=self.references[i] if normal == "reference" else None,
                normal=normal,
                name=o.get("name", f"disc{k}"),
            )
            for k, o in enumerate(self.obstacles)
        ]

    def _inputs(self, agent: Any) -> list[Any]:
        out = [_make("box", lower=self.input_lower, upper=self.input_upper)]
        if self.speed_max is not None:
            out.append(_make("speed_limit", s_max=self.speed_max, gain=20.0).bind(agent))
        return out

    def _layer_args(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """Keyword arguments of the output and input layers: the tunings given, the layers' own
        defaults (:mod:`flatctl.layers.defaults`) for what is not given."""
        for table, known, which in (
            (self.output, _OUTPUT_KEYS, "output"),
            (self.input, _INPUT_KEYS, "input"),
        ):
            unknown = set(table) - known
            if unknown:
                raise ConfigurationError(
                    f"FleetProblem: unknown {which}-layer tuning keys {sorted(unknown)}; known: "
                    f"{sorted(known)}"
                )
            if "c0" not in table and set(table) & {"rate", "c_max", "reach"}:
                raise ConfigurationError(
                    f"FleetProblem: the {which}-layer barrier keys need c0, got {sorted(table)}"
                )
        o, i = dict(self.output), dict(self.input)
        out: dict[str, Any] = {k: o[k] for k in ("coefficients", "poles") if k in o}
        if "c0" in o:
            out["barrier"] = LogBarrier(
                c0=o["c0"], rate=o.get("rate", 0.0), c_max=o.get("c_max"), reach=o.get("reach")
            )
        inp: dict[str, Any] = {"gain": float(i["gain"])} if "gain" in i else {}
        if "c0" in i:
            inp["barrier"] = LogBarrier(c0=i["c0"], rate=i.get("rate", 0.0), c_max=i.get("c_max"))
        return out, inp

    def output_constraints(self, normal: str = "reference") -> list[Any]:
        """The fleet's output constraints: every agent's discs and every coupled pair's
        separation (``normal="position"``: the true distances)."""
        fleet = self.fleet
        cons = [fleet.on(i, d) for i in range(fleet.n_agents) for d in self._discs(i, normal)]
        for i, j in self.pairs:
            refs = (self.references[i], self.references[j]) if normal == "reference" else None
            cons.append(
                _make(
                    "separation",
                    fleet=fleet,
                    i=i,
                    j=j,
                    distance=self.distance,
                    references=refs,
                    normal=normal,
                )
            )
        return cons

    def input_constraints(self) -> list[Any]:
        """Every agent's input box (and speed limit), on the fleet's input."""
        fleet = self.fleet
        return [
            fleet.on(i, c, "input") for i, a in enumerate(fleet.agents) for c in self._inputs(a)
        ]

    # ------------------------------------------------------------ controllers
    def centralized(self, mode: str = "reference") -> Cascade:
        """One cascade on the whole fleet (``mode``: ``"reference"`` exact, ``"position"``
        approximate with the true distances)."""
        if mode not in ("reference", "position"):
            raise ConfigurationError(f"FleetProblem: mode must be reference or position: {mode!r}")
        out_args, in_args = self._layer_args()
        layer = OutputTVO if mode == "reference" else ApproximateOutputTVO
        cost = self.fleet.tracking(self.references)
        return Cascade(
            self.fleet,
            [
                layer(cost, self.output_constraints(mode), **out_args),
                InputTVO(self.input_constraints(), **in_args),
            ],
        )

    def decentralized(self) -> list[Cascade]:
        """One cascade per agent on its own plant, each separation split at the references'
        midpoint (no wires between the cascades)."""
        out_args, in_args = self._layer_args()
        shares: dict[int, list[Any]] = {i: [] for i in range(self.fleet.n_agents)}
        names = self.fleet.names
        for i, j in self.pairs:
            ri, rj = self.references[i], self.references[j]
            for own, other, pair in ((ri, rj, (i, j)), (rj, ri, (j, i))):
                shares[pair[0]].append(
                    _make(
                        "separation_share",
                        own=own,
                        other=other,
                        distance=self.distance,
                        pair=(names[pair[0]], names[pair[1]]),
                        min_distance=1e-3,
                    )
                )
        cascades = []
        for i, agent in enumerate(self.fleet.agents):
            cons = self._discs(i, "reference") + shares[i]
            cascades.append(
                Cascade(
                    agent,
                    [
                        OutputTVO(Tracking(self.references[i]), cons, **out_args),
                        InputTVO(self._inputs(agent), **in_args),
                    ],
                    name=f"cascade_{names[i]}",
                )
            )
        return cascades

    def ports(self, peer_inputs: str = "priority") -> FleetCascade:
        """One cascade per agent wired to its peers' live positions by ports, one closed loop.

        Agent ``i``'s output layer (:class:`~flatctl.layers.PeerOutputTVO`) reads each coupled
        peer's flat state on a port and keeps a :class:`~flatctl.constraints.LiveSeparation`
        from it: ``d - n·(y_i - p_j) <= 0`` with ``n`` from the peer's actual position ``p_j``
        towards ``i``'s reference, exact on its own (``||y_i - p_j|| > d`` wherever it holds).

        Parameters
        ----------
        peer_inputs : {"priority", "drop"}
            How the algebraic loop between two agents' flat inputs is broken. ``"priority"``
            (default): of each coupled pair, the agent of larger index yields: it keeps the
            half-space and reads the other's flat input ``v`` on a port (exact predictor,
            acyclic wiring), the other ignores the pair. ``"drop"``: both keep the half-space
            and the predictor drops the peer's flat input (the invariant holds only
            approximately; each layer reports ``peer_residual``).

        Returns
        -------
        FleetCascade
        """
        if peer_inputs not in ("priority", "drop"):
            raise ConfigurationError(
                f"FleetProblem.ports: peer_inputs must be 'priority' or 'drop', got {peer_inputs!r}"
            )
        out_b, law, in_b, gain = self._barriers()
        names = self.fleet.names
        peers: dict[int, list[int]] = {i: [] for i in range(self.fleet.n_agents)}
        for i, j in self.pairs:
            peers[j].append(i)
            if peer_inputs == "drop":
                peers[i].append(j)
        parts = []
        for i, agent in enumerate(self.fleet.agents):
            seps = [
                _make(
                    "live_separation",
                    own=self.references[i],
                    peer=names[j],
                    distance=self.distance,
                    agent=names[i],
                )
                for j in sorted(peers[i])
            ]
            exact = [names[j] for j in peers[i]] if peer_inputs == "priority" else []
            with warnings.catch_warnings():
                # FleetCascade reports the departure; the mode's doc says it is approximate
                warnings.simplefilter("ignore", ApproximationWarning)
                layer = PeerOutputTVO(
                    Tracking(self.references[i]),
                    self._discs(i, "reference") + seps,
                    barrier=out_b,
                    name=f"{names[i]}_output",
                    exact_peers=exact,
                    **law,
                )
            parts.append(
                Cascade(
                    agent,
                    [
                        layer,
                        InputTVO(
                            self._inputs(agent), barrier=in_b, gain=gain, name=f"{names[i]}_input"
                        ),
                    ],
                    name=f"cascade_{names[i]}",
                )
            )
        return FleetCascade(self.fleet, parts, name=f"ports_{peer_inputs}")

    def nmpc(self, **options: Any) -> Any:
        """The NMPC on the stacked problem with the true distances and clearances."""
        from ..baselines import NMPC

        return NMPC(
            self.fleet,
            self.fleet.tracking(self.references),
            self.output_constraints("position"),
            self.input_constraints(),
            **options,
        )

    # ------------------------------------------------------------ measurement
    def margins(self, times: Any, y: Any) -> dict[str, np.ndarray]:
        """Smallest pairwise distance and obstacle clearance over time, against their limits.

        Parameters
        ----------
        times : array_like, shape (S,)
            Sample times (s).
        y : array_like, shape (S, m)
            Stacked flat outputs (m).

        Returns
        -------
        dict
            ``separation`` (S,): smallest distance over all pairs minus ``distance`` (m);
            ``clearance`` (S,): smallest distance to a disc's boundary over agents and discs (m;
            ``inf`` without discs).
        """
        times = np.asarray(times, float)
        p = self.fleet.positions(y)  # (N, S, 2)
        sep = np.full(times.size, np.inf)
        for i, j in itertools.combinations(range(p.shape[0]), 2):
            sep = np.minimum(sep, np.linalg.norm(p[i] - p[j], axis=1))
        clear = np.full(times.size, np.inf)
        for i in range(p.shape[0]):
            for disc in self._discs(i, "position"):
                clear = np.minimum(clear, disc.clearance(p[i], times))
        return {"separation": sep - self.distance, "clearance": clear}

    def rmse(self, times: Any, y: Any) -> float:
        """Tracking error over agents and samples, ``sqrt(mean ||y_i - r_i||^2)`` (m)."""
        r = self.fleet.reference(self.references).numeric(np.asarray(times, float))
        p, q = self.fleet.positions(y), self.fleet.positions(r)
        return float(np.sqrt(np.mean(np.sum((p - q) ** 2, axis=2))))


#: Fields of a scenario's ``[fleet]`` table, from its declaration in
#: :data:`flatctl.scenario.schema.SCHEMA` (name -> meaning).
FLEET_KEYS = {key.name: key.doc for key in SCHEMA["fleet"].keys}


def fleet_problem(
    table: dict[str, Any], t_final: float, path: str = "<scenario>", reader: Any = None
) -> FleetProblem:
    """A :class:`FleetProblem` from a scenario's ``[fleet]`` table, every key read through its
    declaration in :data:`flatctl.scenario.schema.SCHEMA` (type, default, check).

    ``reader``: the scenario reader of the file (it names the line in messages); default a new
    one without the text.

    Raises
    ------
    ScenarioError
        An unknown field or a bad value, naming the file and the field.
    """
    from ..errors import FlatctlError
    from ..registry import load_system
    from .builder import _Reader
    from .expressions import parse_time_parameter

    reader = _Reader("", path) if reader is None else reader

    def get(key: str) -> Any:
        return reader.get(table, "fleet", key)

    for key in table:
        if key not in SCHEMA["fleet"]:
            raise reader.fail("fleet", key, f"unknown field; known: {sorted(FLEET_KEYS)}")
    layout, robots, size, bend = get("layout"), get("robots"), get("size"), get("bend")
    distance, spacing = get("distance"), get("spacing")
    if spacing is not None:
        if layout != "circle":
            raise reader.fail("fleet", "spacing", "only for the circle layout")
        bend = max(spacing * distance * robots / (2 * np.pi), get("min_bend"))
        size = max(size, 2.0 * bend)
    else:
        get("min_bend")
    if layout == "square":
        starts, goals = square_swap(size)
    else:
        if robots < 2:
            raise reader.fail("fleet", "robots", f"need at least 2, got {robots}")
        starts, goals = circle_swap(robots, size)
    obstacles = []
    for entry, item in enumerate(get("obstacles")):
        if not isinstance(item, dict) or item.get("type", "keep_out_disc") != "keep_out_disc":
            raise reader.fail(
                "fleet", "obstacles", f"only type = 'keep_out_disc' here, got {item!r}", entry
            )
        try:
            obstacles.append(
                {
                    "center": parse_time_parameter(item["center"]),
                    "radius": parse_time_parameter(item["radius"]),
                    "name": str(item.get("name", f"disc{len(obstacles)}")),
                }
            )
        except (KeyError, FlatctlError) as exc:
            raise reader.fail("fleet", "obstacles", f"disc {entry}: {exc}", entry) from exc
    system = get("system")
    try:
        agents = [load_system(system) for _ in range(len(starts))]
        refs = swap_references(starts, goals, t_final, bend=bend)
        return FleetProblem(
            agents,
            refs,
            distance,
            t_final,
            obstacles=obstacles,
            input_lower=get("input_lower"),
            input_upper=get("input_upper"),
            speed_max=get("speed_max"),
            couple_within=get("couple_within"),
            output=dict(get("output_layer") or {}),
            input=dict(get("input_layer") or {}),
        )
    except FlatctlError as exc:
        raise reader.fail("fleet", "system", str(exc)) from exc


def build_fleet_scenario(
    data: dict[str, Any], path: str = "<scenario>", text: str = "", reader: Any = None
) -> Any:
    """A :class:`~flatctl.scenario.builder.Scenario` for a fleet file: the centralized cascade
    (``mode = "ports"``: the per-robot cascades wired by ports, a
    :class:`~flatctl.engine.network.FleetCascade`), the fleet's start, and for the NMPC the
    true distances and clearances.

    Sections: ``name``, ``description``, ``[simulation]`` (as any scenario), ``[fleet]``
    (:data:`FLEET_KEYS`), ``[nmpc]``; each key read through
    :data:`flatctl.scenario.schema.SCHEMA`. ``text``: the TOML text, to name lines in messages;
    ``reader``: the builder's reader to read through (a new one by default).
    """
    from .builder import Scenario, _Reader, _simulation

    reader = _Reader(text, path) if reader is None else reader
    allowed = {"name", "description", "simulation", "fleet", "nmpc"}
    for key in data:
        if key not in allowed:
            raise reader.fail(None, key, f"unknown section in a fleet scenario; known: {allowed}")
    name = str(reader.get(data, "", "name") or Path(path).stem)
    description = reader.get(data, "", "description")
    t_final, sim = _simulation(reader, data)
    table = reader.table(data, "fleet")
    problem = fleet_problem(table, t_final, path, reader)
    mode = reader.get(table, "fleet", "mode")
    peer_inputs = reader.get(table, "fleet", "peer_inputs")
    if "peer_inputs" in table and mode != "ports":
        raise reader.fail("fleet", "peer_inputs", 'only with mode = "ports"')
    cascade = problem.ports(peer_inputs) if mode == "ports" else problem.centralized(mode)
    scenario = Scenario(
        name=name,
        description=description,
        system=problem.fleet,
        cascade=cascade,
        x0=problem.initial_state(),
        t_final=t_final,
        simulation=sim,
        cost=problem.fleet.tracking(problem.references),
        output_constraints=problem.output_constraints("position"),
        input_constraints=problem.input_constraints(),
        nmpc=dict(reader.table(data, "nmpc")),
        path=path,
        data=copy.deepcopy(data),
    )
    scenario.fleet = problem
    return scenario
