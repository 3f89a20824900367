"""
A new constraint: a keep-in ellipse
===================================

A constraint is a vector of inequalities ``f(signal, t[, x]) <= 0``, convex in the signal,
written with CasADi operations. This one keeps the flat output inside a moving ellipse,
``(s - c(t))^T P (s - c(t)) - 1 <= 0`` with ``P`` positive definite.
:doc:`/tutorials/new_constraint`
explains each part; a plug-in package registers it under the entry-point group
``flatctl.constraints`` to make it usable from scenario files.
"""

# sphinx_gallery_start_constraint
import casadi as ca
import numpy as np

import flatctl as fc


class KeepInEllipse(fc.Constraint):
    """Keep-in ellipse ``(s - c(t))^T P (s - c(t)) <= 1``.

    Parameters
    ----------
    center : array_like, shape (m,), or callable
        Centre ``c(t)`` (units of the signal); a callable of the CasADi time symbol may move it.
    semi_axes : array_like, shape (m,)
        Semi-axes along the coordinate axes (units of the signal), positive: ``P = diag(1/a^2)``.
    """

    def __init__(self, center, semi_axes):
        self.center = self.parameter(center, "KeepInEllipse.center")
        axes = np.asarray(semi_axes, dtype=float).reshape(-1)
        if axes.size != self.center.size or not np.all(axes > 0):
            raise fc.ConfigurationError(
                f"KeepInEllipse: semi_axes must be {self.center.size} positive numbers, "
                f"got {axes.tolist()}"
            )
        self.weights = 1.0 / axes**2
        self.dim = axes.size  # the signal it applies to

    @property
    def size(self):
        return 1  # one scalar inequality

    def evaluate(self, signal, t, x=None):
        d = signal - self.center(t)
        return ca.dot(ca.DM(self.weights) * d, d) - 1.0

    def labels(self):
        return ("KeepInEllipse",)


# sphinx_gallery_end_constraint


# %%
# Use it, and check what the layers check
# ---------------------------------------
# The output layer spot-checks convexity at setup (sampled Hessians); a concave "keep-out"
# version would be refused with :class:`flatctl.NonConvexConstraintError`.

# sphinx_gallery_start_use
from flatctl.systems import DoubleIntegrator  # noqa: E402

room = KeepInEllipse(center=lambda t: ca.vertcat(0.3 * t, 0.0), semi_axes=[2.0, 0.6])
print("f at the centre, t = 0:", float(room([0.0, 0.0], 0.0)))  # -1: inside
room.check_convex(2)

ref = fc.SplineReference([0.0, 2.0, 4.0, 6.0], [[0.0, 0.0], [1.5, 1.0], [2.0, -1.0], [2.5, 0.0]])
cascade = fc.Cascade(
    DoubleIntegrator(),
    [
        fc.OutputTVO(fc.Tracking(ref), [room], barrier=fc.LogBarrier(5.0, 0.5), poles=[-3.0, -3.0]),
    ],
)
result = fc.simulate(cascade, [0.0, 0.0, 0.5, 0.0], 6.0)
print(f"RMSE {result.rmse():.3f} m, largest constraint value {result.max_violation():.2e}")
# sphinx_gallery_end_use

# %%
# sphinx_gallery_multi_image = "single"
figures = result.plot(title="double integrator in a moving ellipse")
