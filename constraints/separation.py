"""A minimum distance ``d`` between two agents of a fleet, through separating half-spaces.

``||y_i - y_j|| >= d`` is not convex in ``(y_i, y_j)``. With a unit normal ``n(t)`` from known
signals, the references ``n = (r_i - r_j) / ||r_i - r_j||``,

    ``f(y, t) = d - n(t)·(y_i - y_j) <= 0``

is affine in the stacked flat output (convex) and exact: ``||y_i - y_j|| >= n·(y_i - y_j) > d``
wherever ``f < 0``. :func:`split_separation` cuts it at the references' midpoint
``m = (r_i + r_j)/2`` into one half-space per agent, ``d/2 - n·(y_i - m) <= 0`` and
``d/2 + n·(y_j - m) <= 0``, each on one agent's own output and known signals only, so each agent
can run its own cascade with no wire to the others (their sum is ``f``). ``normal="position"``
is the true distance ``d - ||y_i - y_j||`` (the normal towards the other agent's current
position), for the approximate output layer only. Crossing references (``r_i = r_j``: the normal is
undefined) are refused by :meth:`Separation.validate` with the pair and the time.

:class:`LiveSeparation` is one agent's keep-away from a peer's *live* position ``p(t)``, read on
an input port of its output layer (:class:`~flatctl.layers.PeerOutputTVO`): with
``n = (r(t) - p) / ||r(t) - p||`` (from the peer towards the agent's own reference),
``f(y, t) = d - n·(y - p) <= 0``, affine in the agent's ``y`` and exact on its own:
``||y - p|| >= n·(y - p) > d`` wherever ``f < 0``, whatever ``n`` (no split is needed; the peer
need not keep anything).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from flatctl.constraint import Constraint
from flatctl.errors import ConfigurationError, GeometryError, NonConvexConstraintError

from .keep_out import closest_approach

__all__ = ["LiveSeparation", "Separation", "SeparationShare", "split_separation"]


def _check_crossing(label: str, ri: Any, rj: Any, t0: float, t_final: float, n: int, eps: float):
    grid = np.linspace(t0, t_final, max(int(n), 2))
    tau = ca.SX.sym("t")
    f = ca.Function("gap", [tau], [ca.SX(ri(tau) - rj(tau))])
    diff = np.asarray(f.map(grid.size)(grid.reshape(1, -1)), float)
    if not np.all(np.isfinite(diff)):
        raise GeometryError(f"{label}: a reference is not finite on [{t0:g}, {t_final:g}] s")
    gap, when = closest_approach(grid, diff)
    bad = gap < eps
    if np.any(bad):
        j = int(np.argmax(bad))
        raise GeometryError(
            f"{label}: the references cross at t = {when[j]:.4g} s (they are {gap[j]:.3g} m "
            f"apart; the separating normal needs at least {eps:g} m); offset one agent's path"
        )


class Separation(Constraint):
    """``||y_i - y_j|| >= distance`` between agents ``i`` and ``j`` of a fleet.

    Parameters
    ----------
    fleet : Fleet
        The fleet whose stacked flat output this constraint reads.
    i, j : int or str
        The two agents (indices or names), distinct, with planar outputs.
    distance : float
        The minimum distance ``d > 0`` (m).
    references : (Reference, Reference), optional
        The two agents' references (known signals); needed for ``normal="reference"``.
    normal : {"reference", "position"}
        ``"reference"`` (default): the exact half-space from the references' directions.
        ``"position"``: the true distance (not convex; approximate output layer only).
    min_distance : float
        Smallest accepted distance between the references (m), default 1e-3.

    Raises
    ------
    ConfigurationError
        The same agent twice, a non-positive distance, an unknown mode or missing references.
    """

    def __init__(
        self,
        fleet: Any,
        i: int | str,
        j: int | str,
        distance: float,
        *,
        references: Any = None,
        normal: str = "reference",
        min_distance: float = 1e-3,
    ) -> None:
        a, b = fleet.index(i), fleet.index(j)
        if a == b:
            raise ConfigurationError(f"Separation: agents i and j must differ, got {i!r} twice")
        if not (np.isfinite(distance) and distance > 0):
            raise ConfigurationError(f"Separation: distance must be positive, got {distance}")
        if normal not in ("reference", "position"):
            raise ConfigurationError(f"Separation: unknown normal {normal!r}")
        self.pair = (fleet.names[a], fleet.names[b])
        self.first, self.second = fleet.output_slice(a), fleet.output_slice(b)
        self.distance, self.normal = float(distance), normal
        self.min_distance = float(min_distance)
        self.dim = fleet.n_inputs
        if normal == "reference":
            if references is None or len(references) != 2:
                raise ConfigurationError(
                    f"Separation {self.pair}: normal='reference' needs references=(r_i, r_j)"
                )
            self.ref_i = self.parameter(references[0], "Separation.references[0]")
            self.ref_j = self.parameter(references[1], "Separation.references[1]")
        else:
            self.ref_i = self.ref_j = None

    @property
    def convex(self) -> bool:
        """True for the half-space mode."""
        return self.normal == "reference"

    @property
    def size(self) -> int:
        """One inequality."""
        return 1

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        """``d - n(t)·(y_i - y_j)`` (or ``d - ||y_i - y_j||``), shape ``(1, 1)`` (m)."""
        rel = signal[self.first] - signal[self.second]
        if self.normal == "position":
            return self.distance - ca.sqrt(ca.sumsqr(rel))
        gap = self.ref_i(t) - self.ref_j(t)
        return self.distance - ca.dot(gap / ca.sqrt(ca.sumsqr(gap)), rel)

    def check_convex(self, dim: int | None = None, **options: Any) -> None:
        """Affine in the half-space mode; the position mode is refused (not convex)."""
        self.check_dimension(self.dim if dim is None else dim)
        if self.normal == "position":
            raise NonConvexConstraintError(
                f"{self.labels()[0]} with normal='position' is the true distance, not convex; "
                "use normal='reference' or flatctl.layers.ApproximateOutputTVO"
            )

    def validate(self, t_final: float, n: int = 201, t0: float = 0.0) -> None:
        """Refuse references that cross on ``[t0, t_final]`` (s), naming the pair and the time.

        Parameters
        ----------
        t_final : float
            End of the checked interval (s).
        n : int
            Number of grid times (the closest approach between them is found too).
        t0 : float
            Start of the checked interval (s).

        Raises
        ------
        GeometryError
        """
        if self.normal == "reference":
            _check_crossing(
                self.labels()[0], self.ref_i, self.ref_j, t0, t_final, n, self.min_distance
            )

    def labels(self) -> tuple[str, ...]:
        """``("Separation[<i>,<j>]",)``."""
        return (f"Separation[{self.pair[0]},{self.pair[1]}]",)

    def __repr__(self) -> str:
        return f"Separation({self.pair}, d={self.distance:g}, normal={self.normal!r})"


class SeparationShare(Constraint):
    """One agent's share of a separation: ``d/2 - n(t)·(y - m(t)) <= 0`` on its own output.

    ``n = (r_own - r_other)/||r_own - r_other||``, ``m = (r_own + r_other)/2``. Built in pairs by
    :func:`split_separation`; the two shares together imply ``||y_i - y_j|| > d``.

    Parameters
    ----------
    own, other : Reference or callable
        The references of this agent and of the other (known signals, m).
    distance : float
        The pair's minimum distance ``d`` (m).
    pair : (str, str)
        This agent's and the other's names (labels, errors).
    min_distance : float
        Smallest accepted distance between the references (m).
    """

    def __init__(
        self, own: Any, other: Any, distance: float, pair: tuple[str, str], min_distance: float
    ) -> None:
        self.own = self.parameter(own, "SeparationShare.own")
        self.other = self.parameter(other, "SeparationShare.other")
        if self.own.size != self.other.size:
            raise ConfigurationError(f"SeparationShare {pair}: references of different sizes")
        self.distance, self.pair = float(distance), tuple(pair)
        self.min_distance = float(min_distance)
        self.dim = self.own.size
        self.convex = True

    @property
    def size(self) -> int:
        """One inequality."""
        return 1

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        """``d/2 - n(t)·(y - m(t))`` (m)."""
        ro, rt = self.own(t), self.other(t)
        gap = ro - rt
        return 0.5 * self.distance - ca.dot(gap / ca.sqrt(ca.sumsqr(gap)), signal - 0.5 * (ro + rt))

    def check_convex(self, dim: int | None = None, **options: Any) -> None:
        """Affine: only the size is checked."""
        self.check_dimension(self.dim if dim is None else dim)

    def validate(self, t_final: float, n: int = 201, t0: float = 0.0) -> None:
        """Refuse crossing references (see :meth:`Separation.validate`).

        Parameters
        ----------
        t_final : float
            End of the checked interval (s).
        n : int
            Number of grid times (the closest approach between them is found too).
        t0 : float
            Start of the checked interval (s).
        """
        _check_crossing(self.labels()[0], self.own, self.other, t0, t_final, n, self.min_distance)

    def labels(self) -> tuple[str, ...]:
        """``("SeparationShare[<own>,<other>]",)``."""
        return (f"SeparationShare[{self.pair[0]},{self.pair[1]}]",)


def split_separation(
    ref_i: Any,
    ref_j: Any,
    distance: float,
    names: tuple[str, str] = ("i", "j"),
    min_distance: float = 1e-3,
) -> tuple[SeparationShare, SeparationShare]:
    """A separation cut into two per-agent half-spaces at the references' midpoint.

    Parameters
    ----------
    ref_i, ref_j : Reference or callable
        The two agents' references (m).
    distance : float
        Minimum distance ``d > 0`` (m).
    names : (str, str)
        The agents' names, for labels and errors.
    min_distance : float
        Smallest accepted distance between the references (m).

    Returns
    -------
    (SeparationShare, SeparationShare)
        Agent ``i``'s constraint and agent ``j``'s, each on its own flat output.

    Examples
    --------
    >>> si, sj = split_separation([0.0, 0.0], [1.0, 0.0], 0.4, ("a", "b"))
    >>> float(si([-0.5, 0.0], 0.0)) + float(sj([1.5, 0.0], 0.0))
    -1.6
    """
    if not (np.isfinite(distance) and distance > 0):
        raise ConfigurationError(f"split_separation: distance must be positive, got {distance}")
    a, b = names
    return (
        SeparationShare(ref_i, ref_j, distance, (a, b), min_distance),
        SeparationShare(ref_j, ref_i, distance, (b, a), min_distance),
    )


class LiveSeparation(Constraint):
    """One agent's keep-away from a peer's live position: ``d - n·(y - p) <= 0``.

    ``p`` is the peer's flat output, a signal the output layer reads on its input port
    ``peer_<peer>`` (:class:`~flatctl.layers.PeerOutputTVO` substitutes it for
    :attr:`peer_position`); ``n = (r(t) - p) / ||r(t) - p||`` points from the peer to the agent's
    own reference ``r``, so the half-space turns with the peer's actual position. Affine in ``y``
    (convex, zero Hessian) and exact: every ``y`` it allows has ``||y - p|| > d``.

    Parameters
    ----------
    own : Reference or callable
        The agent's own reference ``r(t)`` (m), a known signal.
    peer : str
        The peer's name (the port ``peer_<peer>``).
    distance : float
        The minimum distance ``d > 0`` (m).
    agent : str
        This agent's name (labels).
    min_distance : float
        Smallest accepted ``||r(t) - p||`` (m; the normal is undefined at 0): the layer guards
        ``min_distance - ||r - p|| < 0`` along the run (:meth:`normal_guard`).

    Attributes
    ----------
    peer_position : casadi.SX, shape (m, 1)
        The placeholder of ``p`` in :meth:`evaluate`'s expression.

    Raises
    ------
    ConfigurationError
        A non-positive distance, or an empty peer name.

    Examples
    --------
    >>> import casadi as ca
    >>> sep = LiveSeparation([0.0, 0.0], "b", 0.5, agent="a")
    >>> sym = ca.SX.sym("y", 2)
    >>> g = ca.Function("g", [sym], [ca.substitute(sep(sym, 0.0), sep.peer_position,
    ...                                            ca.DM([1.0, 0.0]))])
    >>> float(g([0.0, 0.0]))  # 1 m from the peer, 0.5 m needed: 0.5 m inside
    -0.5
    """

    def __init__(
        self,
        own: Any,
        peer: str,
        distance: float,
        *,
        agent: str = "i",
        min_distance: float = 1e-3,
    ) -> None:
        if not (np.isfinite(distance) and distance > 0):
            raise ConfigurationError(f"LiveSeparation: distance must be positive, got {distance}")
        if not str(peer):
            raise ConfigurationError("LiveSeparation: the peer needs a name")
        self.own = self.parameter(own, "LiveSeparation.own")
        self.peer, self.agent = str(peer), str(agent)
        self.distance, self.min_distance = float(distance), float(min_distance)
        self.dim = self.own.size
        self.convex = True
        self._position = ca.SX.sym(f"p_{self.peer}", self.dim)

    @property
    def peer_position(self) -> Any:
        """The placeholder of the peer's position, shape (m, 1)."""
        return self._position

    @property
    def size(self) -> int:
        """One inequality."""
        return 1

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        """``d - n·(y - p)`` with ``p`` the placeholder :attr:`peer_position` (m)."""
        p = self._position
        gap = self.own(t) - p
        return self.distance - ca.dot(gap / ca.sqrt(ca.sumsqr(gap)), signal - p)

    def normal_guard(self, t: Any) -> Any:
        """``min_distance - ||r(t) - p||`` (m): negative while the normal is defined.

        Parameters
        ----------
        t : casadi.SX
            Time (s).
        """
        return self.min_distance - ca.sqrt(ca.sumsqr(self.own(t) - self._position))

    def check_convex(self, dim: int | None = None, **options: Any) -> None:
        """Affine in ``y``: only the size is checked."""
        self.check_dimension(self.dim if dim is None else dim)

    def labels(self) -> tuple[str, ...]:
        """``("LiveSeparation[<agent>,<peer>]",)``."""
        return (f"LiveSeparation[{self.agent},{self.peer}]",)

    def __repr__(self) -> str:
        return f"LiveSeparation({self.agent} from {self.peer}, d={self.distance:g})"
