"""
The double integrator: a moving keep-in ball and shrinking limits
=================================================================

A point mass in the plane (``pddot = u``, flat order ``k = 2``) tracks a spline through a keep-in
ball whose centre drifts, while its acceleration limits shrink from 4 to about 2 m/s²
(time-varying input bounds, as in the paper's Fig. 3). This is the bundled scenario
``double_integrator`` built in Python, object by object: a time-varying parameter is a callable of
CasADi's time symbol.
"""

import casadi as ca

import flatctl as fc
from flatctl.constraints import Ball, Box
from flatctl.systems import DoubleIntegrator

plant = DoubleIntegrator(dims=2)
ref = fc.SplineReference(
    [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
    [[0.0, 0.0], [1.0, 0.8], [2.0, 0.0], [2.5, -1.2], [2.0, -2.0], [1.0, -1.5], [0.5, -0.5]],
)
ball = Ball(center=lambda t: ca.vertcat(1.2 + 0.1 * t, -0.3 - 0.2 * t), radius=1.8)
limit = lambda t: 2.0 + 2.0 * ca.exp(-0.5 * t)  # noqa: E731  (m/s², from 4 down to 2)
limits = Box(
    lower=lambda t: -ca.vertcat(limit(t), limit(t)), upper=lambda t: ca.vertcat(limit(t), limit(t))
)

cascade = fc.Cascade(
    plant,
    [
        fc.OutputTVO(fc.Tracking(ref), [ball], barrier=fc.LogBarrier(2.0, 0.5), poles=[-3.0, -3.0]),
        fc.InputTVO([limits], barrier=fc.LogBarrier(20.0, 0.5), gain=30.0),
    ],
)
result = fc.simulate(cascade, [0.0, 0.0, 0.5, 0.0], 6.0, dt=1e-3, rtol=1e-6, atol=1e-8)
print(f"RMSE {result.rmse():.3f} m, largest constraint value {result.max_violation():.2e}")

# %%
# The same problem from the bundled file gives the same run.
scenario = fc.load_scenario(fc.bundled_scenario("double_integrator"))
again = fc.simulate(scenario.cascade, scenario.x0, scenario.t_final, **scenario.simulation)
print(f"from the file: RMSE {again.rmse():.3f} m")
# sphinx_gallery_multi_image = "single"
figures = result.plot(title="double integrator in a moving ball")
