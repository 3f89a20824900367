"""
Fixed-step RK4 with the relaxed barrier
=======================================

The paper's experiment (without the speed limit) integrated by fixed-step RK4 at 20 ms. With the
exact log barrier the run is stopped, correctly, when the turn rate crosses its bound between two
steps (:class:`flatctl.ConstraintViolation`, with the partial result). With the relaxed barrier
(:ref:`relaxed`, :doc:`/relaxed_barrier`) the same steps complete: the wall is still strictly kept
and the turn-rate bound is exceeded by about ``delta_u``, reported by ``max_violation()``.
"""

import matplotlib.pyplot as plt

import flatctl as fc
from flatctl.constraints import Box, HalfSpace
from flatctl.systems import WheeledMobileRobot

exact = None
X0 = [0.0, -3.0, 1.1526, 1.0]


def paper_cascade(relaxed: bool) -> fc.Cascade:
    ref = fc.SplineReference(
        [0.0, 1.25, 2.5, 3.75, 5.0],
        [[0.0, -3.0], [1.0, -2.5], [2.0, -3.0], [3.0, -2.0], [4.0, -2.0]],
    )
    wall = HalfSpace(normal=[1.0, 2.0], offset=lambda t: 0.2 * t - 0.1)
    limits = Box(lower=[-3.0, -2.0], upper=[3.0, 2.0])
    if relaxed:
        out_b = fc.RelaxedLogBarrier(2.0, 0.5, delta=0.05, degree=4)
        in_b = fc.RelaxedLogBarrier(20.0, 0.5, delta=0.01, degree=4)
    else:
        out_b, in_b = fc.LogBarrier(2.0, 0.5), fc.LogBarrier(20.0, 0.5)
    return fc.Cascade(
        WheeledMobileRobot(),
        [
            fc.OutputTVO(fc.Tracking(ref), [wall], barrier=out_b, poles=[-4.0, -4.0]),
            fc.InputTVO([limits], barrier=in_b, gain=40.0),
        ],
    )


try:
    fc.simulate(paper_cascade(False), X0, 5.0, method="rk4", dt=0.02)
except (fc.ConstraintViolation, fc.IntegrationError) as exc:
    exact = exc.partial
    print(f"exact barrier, RK4 20 ms: {type(exc).__name__} at t = {exc.time:.2f} s")
    print(str(exc).splitlines()[0][:160])

relaxed = fc.simulate(paper_cascade(True), X0, 5.0, method="rk4", dt=0.02)
print(
    f"relaxed barrier, RK4 20 ms: completes, RMSE {relaxed.rmse():.3f} m, "
    f"max_violation() = {relaxed.max_violation():.4f} (delta_u = 0.01)"
)

# %%
# The turn rate of the relaxed run against its bound.
fig, ax = plt.subplots(figsize=(6, 2.8))
ax.plot(relaxed.times, relaxed.u[:, 1], label="applied turn rate, relaxed, RK4 20 ms")
if exact is not None:
    ax.plot(exact.times, exact.u[:, 1], "--", label="exact barrier, until it stops")
ax.axhline(-2.0, color="tab:red", ls=":", label="bound")
ax.set(xlabel="t (s)", ylabel="w (rad/s)", xlim=(3.0, 5.0), ylim=(-2.2, 0.5))
ax.legend(fontsize=7)
fig.tight_layout()
