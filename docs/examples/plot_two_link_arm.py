"""
A new robot: the two-link arm
=============================

A planar two-link arm in a vertical plane, driven by its joint torques, whose tip must follow a
path under a ceiling, with torque limits. The whole plug-in is the class below: the plant
``xdot = f(x) + g(x) u`` and the two flatness maps, written with CasADi operations (flatctl
differentiates them; nothing else is needed). :doc:`/tutorials/new_robot` explains each part.

Model: point masses ``m1``, ``m2`` at the ends of links of lengths ``l1``, ``l2``; joint angles
``q = (q1, q2)`` (``q1`` from the horizontal, ``q2`` relative), so
``M(q) qdd + c(q, qd) + G(q) = tau``. The flat output is the tip position ``y = p(q)`` and the flat
order is ``k = 2``: ``z = (p, J qd)``, ``v = J qdd + Jdot qd``, with ``J = dp/dq``. Inverting them
needs inverse kinematics (elbow-down branch, ``0 < q2 < pi``) and ``J^-1``: both exist where
``sin q2 > 0``, which is the arm's regular domain.
"""

# sphinx_gallery_start_robot
import casadi as ca
import numpy as np

import flatctl as fc


class TwoLinkArm(fc.FlatSystem):
    """Planar two-link arm, torques in, tip position out (``k = 2``).

    State ``x = (q1, q2, qd1, qd2)`` (rad, rad/s), input ``u = (tau1, tau2)`` (N m), flat output
    ``y = (px, py)`` (m), the tip. Regular where ``sin q2 > 0`` (elbow bent, one branch).
    """

    states = ("q1", "q2", "qd1", "qd2")
    inputs = ("tau1", "tau2")
    outputs = ("px", "py")
    output_units = ("m", "m")  # printed by figures and summaries
    input_units = ("N m", "N m")
    planar_position = True  # the flat output is a point in a plane: figures draw its path
    order = 2
    regular_margin = (0.05,)  # the input layer keeps sin(q2) >= 0.05 (a regularity guard)

    def __init__(self, l1=1.0, l2=0.8, m1=1.0, m2=1.0, gravity=9.81):
        self.l1, self.l2, self.m1, self.m2, self.gravity = l1, l2, m1, m2, gravity
        super().__init__()

    # -- the model -------------------------------------------------------------------------
    def tip(self, q):
        l1, l2 = self.l1, self.l2
        return ca.vertcat(
            l1 * ca.cos(q[0]) + l2 * ca.cos(q[0] + q[1]),
            l1 * ca.sin(q[0]) + l2 * ca.sin(q[0] + q[1]),
        )

    def mass_matrix(self, q):
        l1, l2, m1, m2 = self.l1, self.l2, self.m1, self.m2
        c2 = ca.cos(q[1])
        m12 = m2 * l2**2 + m2 * l1 * l2 * c2
        return ca.blockcat(
            [[(m1 + m2) * l1**2 + m2 * l2**2 + 2 * m2 * l1 * l2 * c2, m12], [m12, m2 * l2**2]]
        )

    def bias(self, q, qd):
        """Coriolis, centrifugal and gravity torques ``c(q, qd) + G(q)``."""
        l1, l2, m1, m2, g = self.l1, self.l2, self.m1, self.m2, self.gravity
        h = m2 * l1 * l2 * ca.sin(q[1])
        coriolis = ca.vertcat(-h * (2 * qd[0] * qd[1] + qd[1] ** 2), h * qd[0] ** 2)
        grav = ca.vertcat(
            (m1 + m2) * g * l1 * ca.cos(q[0]) + m2 * g * l2 * ca.cos(q[0] + q[1]),
            m2 * g * l2 * ca.cos(q[0] + q[1]),
        )
        return coriolis + grav

    def kinematics(self, q, qd):
        """``(J, Jdot qd)`` of the tip, for any expressions ``q``, ``qd`` (one CasADi Function
        built from fresh symbols, since ``jacobian`` needs a symbol to differentiate by)."""
        qs, qds = ca.SX.sym("q", 2), ca.SX.sym("qd", 2)
        J = ca.jacobian(self.tip(qs), qs)
        kin = ca.Function("kinematics", [qs, qds], [J, ca.jtimes(J @ qds, qs, qds)])
        return kin(q, qd)

    def dynamics(self, x, u):
        q, qd = x[:2], x[2:]
        qdd = ca.solve(self.mass_matrix(q), u - self.bias(q, qd))
        return ca.vertcat(qd, qdd)

    # -- the flatness maps -----------------------------------------------------------------
    def forward(self, x, u):
        q, qd = x[:2], x[2:]
        J, jdot_qd = self.kinematics(q, qd)
        qdd = self.dynamics(x, u)[2:]
        return ca.vertcat(self.tip(q), J @ qd), J @ qdd + jdot_qd

    def reverse(self, z, v):
        l1, l2 = self.l1, self.l2
        p, ydot = z[:2], z[2:]
        c2 = (ca.sumsqr(p) - l1**2 - l2**2) / (2 * l1 * l2)
        q2 = ca.atan2(ca.sqrt(1 - c2**2), c2)  # elbow-down branch, 0 < q2 < pi
        q1 = ca.atan2(p[1], p[0]) - ca.atan2(l2 * ca.sin(q2), l1 + l2 * ca.cos(q2))
        q = ca.vertcat(q1, q2)
        J, _ = self.kinematics(q, ca.SX.zeros(2))
        qd = ca.solve(J, ydot)
        _, jdot_qd = self.kinematics(q, qd)
        qdd = ca.solve(J, v - jdot_qd)
        tau = self.mass_matrix(q) @ qdd + self.bias(q, qd)
        return ca.vertcat(q, qd), tau

    def regular(self, x):
        return ca.sin(x[1])  # > 0: the Jacobian is invertible and the branch is the elbow-down one

    def regular_labels(self):
        return ("sin(q2) (elbow bent)",)

    def sample_flat(self, rng):
        """Flat flags of regular states, for verify(): draw the joints, then map them."""
        x = np.r_[rng.uniform(-np.pi, np.pi), rng.uniform(0.3, 2.8), rng.normal(size=2)]
        u = rng.normal(scale=5.0, size=2)
        f = self.functions
        return np.asarray(f["flat_state"](x)).ravel(), np.asarray(f["flat_input"](x, u)).ravel()


# sphinx_gallery_end_robot


# %%
# Check the maps
# --------------
# ``verify()`` samples regular flat flags and checks both round trips, that ``z`` follows the
# Brunovsky chain along ``dynamics``, and that ``dynamics`` is affine in the torques. A wrong sign
# anywhere raises :class:`flatctl.FlatnessError` naming the check and the sample.

# sphinx_gallery_start_verify
arm = TwoLinkArm()
arm.verify()
print(arm, "passes verify()")
try:
    arm.check_state([0.3, 0.0, 0.0, 0.0])  # arm stretched out: sin(q2) = 0
except fc.SingularityError as exc:
    print("refused:", exc)
# sphinx_gallery_end_verify

# %%
# Control it
# ----------
# The tip follows a spline that rises above a ceiling ``py <= 1.1`` m, with torque limits of
# 30 and 7 N m (the elbow limit binds). The arm starts at rest, with its tip on the
# reference's first point. Before it runs, ``simulate`` checks the reference against the
# constraints and the limits and warns where exact tracking is impossible (here both: the
# reference crosses the ceiling, and following it would need more elbow torque).

# sphinx_gallery_start_run
import warnings  # noqa: E402

from flatctl.constraints import Box, HalfSpace  # noqa: E402

ref = fc.SplineReference(
    [0.0, 1.0, 2.0, 3.0, 4.0], [[1.2, 0.2], [1.0, 0.8], [0.6, 1.3], [0.2, 1.1], [0.3, 0.6]]
)
ceiling = HalfSpace(normal=[0.0, 1.0], offset=-1.1)  # py - 1.1 <= 0
torques = Box(lower=[-30.0, -7.0], upper=[30.0, 7.0])  # N m
# c(0) = 20: 0.9 m below the ceiling the barrier shifts the tip by about 1 / (2 c d) = 3 cm
# (see the tuning tutorial); c rises to 200 so that the tip can run close under the ceiling.
cascade = fc.Cascade(
    arm,
    [
        fc.OutputTVO(
            fc.Tracking(ref),
            [ceiling],
            barrier=fc.LogBarrier(20.0, 1.0, c_max=200.0),
            poles=[-5.0, -5.0],
        ),
        fc.InputTVO([torques], barrier=fc.LogBarrier(20.0, 0.5), gain=50.0),
    ],
)
q0 = np.asarray(arm.functions["state_from_flat"]([1.2, 0.2, 0.0, 0.0])).ravel()
with warnings.catch_warnings(record=True) as caught:  # the checks before the run
    warnings.simplefilter("always")
    result = fc.simulate(cascade, q0, 4.0)
for w in caught:
    if not issubclass(w.category, fc.FlatctlWarning):
        continue
    print(f"{type(w.message).__name__}: {w.message}")
print(f"RMSE {result.rmse():.3f} m, largest constraint value {result.max_violation():.2e}")
# sphinx_gallery_end_run

# %%
# sphinx_gallery_multi_image = "single"
figures = result.plot(title="two-link arm under a ceiling")

# %%
# Register it
# -----------
# In one process, :func:`flatctl.register_system` makes the class available by name, as an
# entry point in the group ``flatctl.systems`` does for an installed package: to
# :func:`flatctl.load_system` and to scenario files (``[system] name = "two_link_arm"``, its
# keyword arguments in ``params``).
fc.register_system("two_link_arm", TwoLinkArm, replace=True)
print(fc.load_system("two_link_arm", l2=0.7), "l2 =", fc.load_system("two_link_arm", l2=0.7).l2)
