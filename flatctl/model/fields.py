"""Output constraints sampled on a plane at a few times, to draw moving sets in the figures."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from .jit import JIT_OPTIONS, Buffered, compiling

__all__ = ["ConstraintField"]


class ConstraintField:
    """Sample constraints ``f(y, t)`` (2-D flat output) on a grid around a trajectory.

    Parameters
    ----------
    constraints : sequence of Constraint
        Output constraints on ``y`` (shape (2,)).
    grid : int
        Points per axis.
    snapshots : int
        Number of times, evenly spaced over the run.
    jit : bool
        Compile the sampler to C.
    """

    def __init__(
        self, constraints: Sequence[Any], grid: int = 41, snapshots: int = 6, jit: bool = False
    ) -> None:
        self.grid, self.snapshots = grid, snapshots
        y, t = ca.SX.sym("y", 2), ca.SX.sym("t")
        values = ca.vertcat(*[ca.vec(c(y, t)) for c in constraints])
        with compiling(jit):
            f = ca.Function("constraint_field", [y, t], [values], dict(JIT_OPTIONS) if jit else {})
            self._eval = Buffered(f.map(grid * grid * snapshots), (0, 1), (0,))

    def __call__(self, y: np.ndarray, times: np.ndarray) -> dict[str, np.ndarray]:
        """``{"xs", "ys", "times", "values"}`` with values of shape (snapshots, p, grid, grid).

        Parameters
        ----------
        y : ndarray, shape (N, 2)
            The trajectory (sets the plotted window, padded by half its span + 0.5).
        times : ndarray, shape (N,)
            Its times (s).
        """
        g, n = self.grid, self.snapshots
        pad = 0.5 * float(np.ptp(y, axis=0).max()) + 0.5
        xs = np.linspace(y[:, 0].min() - pad, y[:, 0].max() + pad, g)
        ys = np.linspace(y[:, 1].min() - pad, y[:, 1].max() + pad, g)
        gx, gy = np.meshgrid(xs, ys)
        snap_times = np.linspace(times[0], times[-1], n)
        points = np.tile(np.column_stack([gx.ravel(), gy.ravel()]), (n, 1))
        (flat,) = self._eval(points, np.repeat(snap_times, g * g))
        values = flat.reshape(n, g, g, -1).transpose(0, 3, 1, 2)
        return {"xs": xs, "ys": ys, "times": snap_times, "values": values}
