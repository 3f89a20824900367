"""An output layer whose constraints read other agents' live signals on input ports.

A constraint that reads a peer (a :class:`~flatctl.constraints.LiveSeparation`) declares
``peer`` (the peer's name) and ``peer_position`` (a CasADi placeholder of the peer's flat output
in its expression). :class:`PeerOutputTVO` gets an input port ``peer_<name>`` per peer, carrying
the peer's flat state ``w = col(p, pdot, ..., p^(k-1))`` (from the peer's plant state through
its flatness map: a state signal, no algebraic loop), and substitutes ``p`` for the placeholder.

The law M7 then needs the total time derivatives of ``grad F`` with the peer moving: ``eta_i``
(``i < k``) need ``w`` only, and the predictor ``D0 eta_{k-1}`` needs the peer's ``k``-th
derivative ``p^(k)``, its flat input, which its own output layer computes from *this* agent's
signals: two agents that each read the other's flat input form an algebraic loop. The layer
takes it in one of two ways, per peer:

- on the port ``peer_<name>_v`` (``exact_peers``): the peer's nominal flat input, wired from its
  cascade's ``v``. The invariant ``eta(t) = exp((Hhat ⊗ I) t) eta(0)`` then holds as for one
  robot (with the nominal inputs applied); the wiring must be acyclic (a priority order),
  which :class:`~flatctl.engine.network.FleetCascade` checks;
- dropped (every other peer): ``p^(k) = 0`` in the predictor (the peer predicted at constant
  ``p^(k-1)``). Then ``d/dt eta_{k-1} = -sum_i a_i eta_i + G p^(k)`` with
  ``G = d eta_{k-1} / d p^(k-1)``: the invariant holds only approximately. The layer says so
  (:attr:`PeerOutputTVO.approximate`, :class:`~flatctl.layers.ApproximationWarning`) and outputs
  ``G`` on its port ``peer_gain``, from which the fleet reports the departure ``G p^(k)`` as
  the signal ``<layer>.peer_residual``.

The half-space itself is exact either way: the constraint is evaluated on the peer's actual
position at every instant.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from ..constraint import Constraint
from ..errors import ConfigurationError
from . import defaults
from .approximate import ApproximationWarning
from .base import BuildContext, Guard
from .output_tvo import OutputTVO

__all__ = ["PeerOutputTVO", "peer_input_port", "peer_port"]


def peer_port(peer: str) -> str:
    """The input port that carries peer ``peer``'s flat state: ``"peer_<peer>"``."""
    return f"peer_{peer}"


def peer_input_port(peer: str) -> str:
    """The input port that carries peer ``peer``'s flat input: ``"peer_<peer>_v"``."""
    return f"peer_{peer}_v"


class _OnPeers(Constraint):
    """A peer-reading constraint with its placeholder replaced by an expression."""

    def __init__(self, inner: Any, position: Any) -> None:
        self.inner, self.position = inner, position
        self.dim = inner.dim

    @property
    def size(self) -> int:
        return self.inner.size

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        return ca.substitute(self.inner(signal, t), self.inner.peer_position, self.position)

    def labels(self) -> tuple[str, ...]:
        return self.inner.labels()


def _reads_peer(c: Any) -> bool:
    return getattr(c, "peer", None) is not None and getattr(c, "peer_position", None) is not None


class PeerOutputTVO(OutputTVO):
    """:class:`OutputTVO` with constraints on other agents' live signals (see the module).

    Parameters
    ----------
    cost, constraints, barrier, poles, coefficients, name, check_convexity, scale
        As :class:`OutputTVO`; a constraint with ``peer`` and ``peer_position`` (a
        :class:`~flatctl.constraints.LiveSeparation`) reads that peer on a port.
    exact_peers : sequence of str
        Peers whose flat input is read on ``peer_<name>_v`` (exact predictor); the others'
        is dropped (approximate invariant, warned).

    Attributes
    ----------
    peers : tuple of str
        Every peer a constraint reads, in first-use order.
    dropped_peers : tuple of str
        The peers whose flat input the predictor drops.
    approximate : bool
        True when some peer's flat input is dropped.

    Raises
    ------
    ConfigurationError
        An exact peer no constraint reads, or a stateful ``law`` (not supported here).

    Warns
    -----
    ApproximationWarning
        At construction, when some peer's flat input is dropped.

    Notes
    -----
    Ports: input ``x``, ``peer_<name>`` (``k m_p``: the peer's flat state) per peer and
    ``peer_<name>_v`` (``m_p``) per exact peer; outputs those of :class:`OutputTVO` and
    ``peer_gain`` (``m x sum m_p`` over the dropped peers: ``d eta_{k-1} / d p^(k-1)``).
    """

    def __init__(
        self,
        cost: Any,
        constraints: Sequence[Constraint] = (),
        barrier: Any = None,
        poles: Any = None,
        coefficients: Any = None,
        name: str | None = None,
        check_convexity: bool = True,
        scale: Any = "auto",
        exact_peers: Sequence[str] = (),
    ) -> None:
        super().__init__(
            cost,
            constraints,
            barrier=barrier,
            poles=poles,
            coefficients=coefficients,
            name=name or "peer_output_tvo",
            check_convexity=check_convexity,
            scale=scale,
        )
        peers: list[str] = []
        for c in self.constraints:
            if _reads_peer(c) and c.peer not in peers:
                peers.append(str(c.peer))
        exact = tuple(str(p) for p in exact_peers)
        unknown = sorted(set(exact) - set(peers))
        if unknown:
            raise ConfigurationError(
                f"{self.name}: exact_peers {unknown} are not read by any constraint (peers: "
                f"{peers})"
            )
        self.exact_peers = exact
        self.peers = tuple(peers)
        self.dropped_peers = tuple(p for p in peers if p not in exact)
        if self.dropped_peers:
            warnings.warn(
                f"{self.name}: the flat inputs of peers {list(self.dropped_peers)} are dropped "
                "from the predictor (an algebraic loop otherwise); the target-system invariant "
                "holds only approximately (see the signal peer_residual)",
                ApproximationWarning,
                stacklevel=2,
            )

    @property
    def approximate(self) -> bool:  # type: ignore[override]
        """True when some peer's flat input is dropped."""
        return bool(self.dropped_peers)

    @property
    def input_ports(self) -> tuple[str, ...]:  # type: ignore[override]
        """``x``, ``peer_<name>`` per peer, ``peer_<name>_v`` per exact peer."""
        return (
            "x",
            *[peer_port(p) for p in self.peers],
            *[peer_input_port(p) for p in self.exact_peers],
        )

    @property
    def output_ports(self) -> tuple[str, ...]:  # type: ignore[override]
        """Those of :class:`OutputTVO` and ``peer_gain``."""
        return (*OutputTVO.output_ports, "peer_gain")

    def _peer_size(self, peer: str) -> int:
        return next(
            int(c.peer_position.numel())
            for c in self.constraints
            if _reads_peer(c) and c.peer == peer
        )

    def _bound(self, positions: dict[str, Any]) -> list[Any]:
        """The constraints with each peer's placeholder replaced by ``positions[peer]``."""
        return [_OnPeers(c, positions[c.peer]) if _reads_peer(c) else c for c in self.constraints]

    def barrier_for(self, system: Any) -> Any:
        """The barrier given, or the default derived from the reference and the constraints
        that read no peer (a peer's motion is not known before the run).

        Parameters
        ----------
        system : FlatSystem
            The plant.
        """
        if self.barrier is not None or not self.peers:
            return super().barrier_for(system)
        return defaults.output_barrier(
            self.cost.reference,
            [c for c in self.constraints if not _reads_peer(c)],
            system.order,
            float(np.sqrt(self.cost_scale(system))),
            self.target_rate(system.order),
        )

    def flat_law(self, system: Any) -> ca.Function:
        """Refused: this layer's law also reads the peers (:meth:`peer_law`)."""
        if not self.peers:
            return super().flat_law(system)
        raise ConfigurationError(
            f"{self.name}: the law reads peers {list(self.peers)}; use peer_law (it runs inside "
            "a FleetCascade)"
        )

    def peer_law(self, system: Any) -> ca.Function:
        """M7 with the peers moving: ``(z, w, a, t) -> (v, eta, F, G)`` (by AD).

        ``w`` stacks every peer's flat state (``k m_p`` each, in :attr:`peers` order), ``a``
        every peer's flat input (``m_p`` each; zero for a dropped peer); ``G`` is
        ``d eta_{k-1} / d p^(k-1)`` of the dropped peers, shape ``(m, sum m_p)``.

        Parameters
        ----------
        system : FlatSystem
            The agent's plant.
        """
        k, m = system.order, system.n_inputs
        coeff = self.target_coefficients(k)
        z, t = ca.SX.sym("z", k * m), ca.SX.sym("t")
        y = z[:m]
        sizes = {p: self._peer_size(p) for p in self.peers}
        w = {p: ca.SX.sym(f"w_{p}", k * q) for p, q in sizes.items()}
        a = {p: ca.SX.sym(f"a_{p}", q) for p, q in sizes.items()}
        bound = self._bound({p: w[p][: sizes[p]] for p in self.peers})
        barrier = self.barrier_for(system)
        surrogate = self.cost.f0(y, t) / self.cost_scale(system) + barrier.of_constraints(
            bound, y, t
        )
        W = ca.vertcat(*[w[p] for p in self.peers])
        A = ca.vertcat(*[a[p] for p in self.peers])
        args = ca.vertcat(z, W, t)
        chain = z[m:] if k > 1 else ca.SX(0, 1)
        peer_chain = [ca.vertcat(w[p][sizes[p] :], a[p]) for p in self.peers]
        direction = ca.vertcat(chain, ca.DM.zeros(m), *peer_chain, 1)

        def d0(e: Any) -> Any:
            return ca.jtimes(e, args, direction)

        eta = [ca.gradient(surrogate, y)]
        for _ in range(1, k):
            eta.append(d0(eta[-1]))
        hessian = ca.hessian(surrogate, y)[0]
        predictor = d0(eta[-1])
        correction = sum(float(coeff[i]) * eta[i] for i in range(k)) + predictor
        v = -ca.solve(hessian, correction)
        dropped = [a[p] for p in self.dropped_peers]
        gain = ca.jacobian(predictor, ca.vertcat(*dropped)) if dropped else ca.SX(m, 0)
        return ca.Function(
            "peer_law",
            [z, W, A, t],
            [v, ca.vertcat(*eta), surrogate, gain],
            ["z", "w", "a", "t"],
            ["v", "eta", "F", "G"],
        )

    def setup(self, system: Any) -> None:
        """:meth:`OutputTVO.setup`, and no stateful ``law`` with peers."""
        super().setup(system)
        if self.peers and self.law is not None:
            raise ConfigurationError(f"{self.name}: a stateful law is not supported with peers")

    def outputs(self, ctx: BuildContext, inputs: dict[str, Any]) -> dict[str, Any]:
        """``u``, ``v``, ``y``, ``barrier_curvature``, ``target_rate``, ``peer_gain`` from the
        plant state and the peers' signals (M7, M8).

        Parameters
        ----------
        ctx : BuildContext
            The build in progress.
        inputs : dict
            ``x`` and the peers' ports.
        """
        if not self.peers:
            outs = super().outputs(ctx, inputs)
            outs["peer_gain"] = ca.SX(ctx.system.n_inputs, 0)
            return outs
        system, t = ctx.system, ctx.t
        k, m = system.order, system.n_inputs
        z = system.flat_state(inputs["x"])
        sizes = {p: self._peer_size(p) for p in self.peers}
        w = {p: ca.vec(inputs[peer_port(p)]) for p in self.peers}
        for p, q in sizes.items():
            if w[p].numel() != k * q:
                raise ConfigurationError(
                    f"{self.name}: port {peer_port(p)} carries {w[p].numel()} entries; the "
                    f"peer's flat state has {k * q} (k = {k}, {q} outputs)"
                )
        a = {
            p: ca.vec(inputs[peer_input_port(p)]) if p in self.exact_peers else ca.DM.zeros(q)
            for p, q in sizes.items()
        }
        W = ca.vertcat(*[w[p] for p in self.peers])
        A = ca.vertcat(*[a[p] for p in self.peers])
        v, eta, _, gain = self.peer_law(system)(z, W, A, t)
        u = system.input_from_flat(z, v)
        y = z[:m]
        barrier = self.barrier_for(system)
        bound = self._bound({p: w[p][: sizes[p]] for p in self.peers})
        values = ctx.constrain(
            self.name,
            bound,
            y,
            kind="output",
            barrier=barrier,
            check_convexity=False,
            where=f"the flat output of {type(system).__name__}",
        )
        normals = [
            (
                c.labels()[0] + ".normal",
                ca.substitute(c.normal_guard(t), c.peer_position, w[c.peer][: sizes[c.peer]]),
            )
            for c in self.constraints
            if _reads_peer(c) and hasattr(c, "normal_guard")
        ]
        if normals:
            ctx.guards.append(
                Guard(self.name, tuple(n for n, _ in normals), ca.vertcat(*[e for _, e in normals]))
            )
        y_sym = ca.SX.sym("y", m)
        curvature = ca.hessian(barrier.of_constraints(bound, y_sym, t), y_sym)[0]
        curvature = ca.substitute(curvature, y_sym, y)
        ctx.monitor(self.name, "eta", eta, diagnostic=True)
        ctx.monitor(self.name, "c", barrier.penalty(t))
        ctx.monitor(self.name, "constraints", values)
        if self.cost.reference is not None:
            ctx.monitor(self.name, "reference", self.cost.reference(t))
        rate = ca.SX(self.target_rate(k))
        return {
            "u": u,
            "v": v,
            "y": y,
            "barrier_curvature": curvature,
            "target_rate": rate,
            "peer_gain": gain,
        }

    def __repr__(self) -> str:
        return (
            f"PeerOutputTVO(name={self.name!r}, constraints={len(self.constraints)}, "
            f"peers={list(self.peers)}, exact_peers={list(self.exact_peers)})"
        )
