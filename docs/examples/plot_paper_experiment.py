"""
The paper's experiment: a wheeled robot against a moving wall
=============================================================

The bundled scenario ``wmr_paper`` (what ``flatctl demo`` runs): a wheeled mobile robot tracks a
cubic spline that runs into the moving wall ``(1, 2) . p + 0.2 t - 0.1 <= 0``, with limits on its
acceleration (3 m/s²), turn rate (2 rad/s) and speed (1.2 m/s). Two of the figures are the
paper's Fig. 2 (trajectory) and Fig. 3 (nominal and applied inputs with their bounds); the third
shows each output and the constraint's value against time. How to read them is on
:doc:`/getting_started`.
"""

import flatctl as fc

scenario = fc.load_scenario(fc.bundled_scenario("wmr_paper"))
print(scenario.cascade)
result = fc.simulate(scenario.cascade, scenario.x0, scenario.t_final, **scenario.simulation)
print(f"RMSE {result.rmse():.4f} m, largest constraint value {result.max_violation():.2e}")

# %%
# :meth:`flatctl.Result.plot` returns the figures (and writes them as PNG files when given a
# path prefix): the path in the plane (Fig. 2), the outputs against time, the inputs (Fig. 3).
# sphinx_gallery_multi_image = "single"
figures = result.plot(title="wmr_paper: IC-TVO")
