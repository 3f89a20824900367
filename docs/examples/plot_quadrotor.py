"""
The planar quadrotor: flat order four
=====================================

The bundled scenario ``planar_quadrotor``: the quadrotor's flat output is its position, its flat
order is ``k = 4`` (thrust and its rate are states of a dynamic extension), so the reference is a
quintic spline and the output layer's law (M7 on :doc:`/theory`) differentiates the surrogate four
times. The run is shortened to 2 s here.
"""

import flatctl as fc

scenario = fc.load_scenario(fc.bundled_scenario("planar_quadrotor"))
print(scenario.system)
print("output constraints:", scenario.output_constraints)
print("input constraints:", scenario.input_constraints)
result = fc.simulate(scenario.cascade, scenario.x0, 2.0, **scenario.simulation)
print(f"RMSE {result.rmse():.3f} m, largest constraint value {result.max_violation():.2e}")
# sphinx_gallery_multi_image = "single"
figures = result.plot(title="planar quadrotor, first 2 s")
