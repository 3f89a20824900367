"""The input layer's output weight: its deviation measured by the upstream output layer's
barrier curvature, gated by how close the request is to an input limit (``output_weight``)."""

from __future__ import annotations

from typing import Any

import casadi as ca

from ..errors import ConfigurationError

__all__ = ["AUTO_OUTPUT_WEIGHT", "GATE_BAND", "OutputWeight", "receding_gate"]

#: ``beta`` of ``output_weight="auto"`` where an upstream output layer provides its barrier
#: curvature (docs/saturation.md: the campaign measurements behind it).
AUTO_OUTPUT_WEIGHT = 1.0
#: Band of the saturation gate of ``"auto"``: the weight rises from 0 to its full value while a
#: limit's value at the request goes from ``-GATE_BAND`` (box: times its width) to 0.
GATE_BAND = 0.1


def _smooth_step(z: Any) -> Any:
    """The quintic smooth step: 0 for ``z <= 0``, 1 for ``z >= 1``, C^2 in between."""
    z = ca.fmin(ca.fmax(z, 0), 1)
    return z**3 * (10 - 15 * z + 6 * z**2)


def receding_gate(curvature: Any, rate: Any, band: float) -> Any:
    """``g in [0, 1]``: 1 while the barrier curvature holds or grows, 0 once it falls fast.

    With ``kappa = tr(Bhat) >= 0`` and its total time derivative ``kappadot``, the relative
    rate ``rho = kappadot / kappa`` (1/s) is ``-2 sdot / s`` for a log barrier on a slack ``s``
    and ``-sdot / l`` for one with a reach ``l`` far from the boundary: negative while the plant
    recedes from its constraints. ``g`` is the quintic smooth step of ``1 + rho / band``: 1 for
    ``rho >= 0``, 0 for ``rho <= -band``. Where ``kappa = 0`` (no constraint near), ``g = 1``.

    Parameters
    ----------
    curvature : casadi.SX, shape (m, m)
        ``Bhat``, the output layer's barrier curvature (positive semi-definite).
    rate : casadi.SX, shape (m, m)
        Its total time derivative along the closed loop.
    band : float
        ``> 0`` (1/s): the rate of fall over which the gate goes from 1 to 0.

    Returns
    -------
    casadi.SX, shape (1, 1)
    """
    kappa, kappadot = ca.trace(curvature), ca.trace(rate)
    rho = kappadot / ca.fmax(kappa, 1e-300)
    return ca.if_else(kappa > 0, _smooth_step(1 + rho / band), 1)


class OutputWeight:
    """Part of :class:`~flatctl.layers.input_tvo.InputTVO`: ``beta``, the saturation gate and
    the deviation weight ``W + beta J^T Bhat J`` (see its ``output_weight`` parameter)."""

    def beta(self, has_curvature: bool) -> float:
        """The output weight in effect: a number as given; ``"auto"``:
        :data:`AUTO_OUTPUT_WEIGHT` with the barrier curvature wired, else 0.

        Parameters
        ----------
        has_curvature : bool
            Whether the ``barrier_curvature`` port is wired.
        """
        if self.output_weight == "auto":
            return AUTO_OUTPUT_WEIGHT if has_curvature else 0.0
        return float(self.output_weight)

    def saturation_gate(self, system: Any, ur: Any, t: Any, x: Any) -> Any:
        """``g(ur, t, x)`` in [0, 1]: 0 while the request is well inside every input limit, 1 once
        it reaches one; the ``"auto"`` output weight is ``g`` :data:`AUTO_OUTPUT_WEIGHT`.

        Each limit's value at the request, ``l_i(ur)`` (divided by the box width for a box), is
        passed through a quintic smooth step from 0 at ``-GATE_BAND`` to 1 at 0 (C^2);
        ``g = 1 - prod_i (1 - step_i)``.

        Parameters
        ----------
        system : FlatSystem
            The plant.
        ur : casadi.SX, shape (m, 1)
            Requested input.
        t : casadi.SX
            Time (s).
        x : casadi.SX, shape (n, 1)
            Plant state.
        """
        rows = []
        for c in self.all_constraints(system):
            value = c(ur, t, x if c.uses_state else None)
            box = c.bounds()
            if box is not None:
                width = box[1](t) - box[0](t)
                value = value / ca.vertcat(width, width)
            rows.append(value)
        if not rows:
            return ca.SX(0)
        z = ca.fmin(ca.fmax(1 + ca.vertcat(*rows) / GATE_BAND, 0), 1)
        step = z**3 * (10 - 15 * z + 6 * z**2)
        free = 1
        for i in range(step.numel()):
            free = free * (1 - step[i])
        return 1 - free

    def deviation_weight(
        self, system: Any, ur: Any, x: Any, curvature: Any = None, t: Any = None
    ) -> Any:
        """The weight of ``l0``: ``W``, plus ``beta J^T Bhat J`` with an ``output_weight``.

        Parameters
        ----------
        system : FlatSystem
            The plant.
        ur : casadi.SX, shape (m, 1)
            Requested input (``J = dv/du`` is taken there).
        x : casadi.SX, shape (n, 1)
            Plant state.
        curvature : casadi.SX, shape (m, m), optional
            ``Bhat``, the upstream output layer's barrier curvature (its ``barrier_curvature``
            port, wired to this layer's input port of the same name).
        t : casadi.SX, optional
            Time (s): with ``"auto"``, ``beta`` is gated by :meth:`saturation_gate` (without
            ``t``, ungated).
        """
        weight = ca.DM(self.weight(system))
        beta = self.beta(curvature is not None)
        if not beta:
            return weight
        if curvature is None:
            raise ConfigurationError(
                f"{self.name}: output_weight = {self.output_weight:g} needs the upstream output "
                "layer's barrier curvature on its input port 'barrier_curvature'"
            )
        m = system.n_inputs
        u_sym = ca.SX.sym("u", m)
        _, v = system.forward(x, u_sym)
        jac = ca.substitute(ca.jacobian(v, u_sym), u_sym, ur)
        if self.output_weight == "auto" and t is not None:
            beta = beta * self.saturation_gate(system, ur, t, x)
        return weight + beta * ca.mtimes([jac.T, curvature, jac])
