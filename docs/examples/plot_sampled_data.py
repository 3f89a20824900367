"""
Deployment: a sampled-data controller and C code
================================================

On a robot the controller does not integrate the plant: it receives a measured state at sample
times and commands an input in between. ``cascade.controller(x0)`` returns a
:class:`flatctl.deploy.controller.SampledController`: ``update(x_measured, t)`` takes a measurement,
``input(t)`` gives the applied input at any later time (the layers' states predicted by CVODES
from the last measurement). Here the measurements arrive at 50 Hz, the input is refreshed at
1 kHz and held between refreshes, and the "real" plant is integrated separately, with its
parameters deliberately 5 % off the model's. See :doc:`/tutorials/deployment`.
"""

import tempfile
from pathlib import Path

import casadi as ca
import matplotlib.pyplot as plt
import numpy as np

import flatctl as fc

scenario = fc.load_scenario(fc.bundled_scenario("double_integrator"))
cascade, x0 = scenario.cascade, scenario.x0

# The real plant: a double integrator whose actuators deliver 95 % of the command.
x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
h_in = 1e-3
plant = ca.integrator(
    "plant", "cvodes", {"x": x, "p": u, "ode": ca.vertcat(x[2:], 0.95 * u)}, 0.0, h_in
)

ctrl = cascade.controller(x0)
t_final, every = 6.0, 20  # a measurement every 20 input periods: 50 Hz
times, inputs, states = [0.0], [ctrl.input(0.0)], [np.array(x0)]
xk = np.array(x0, dtype=float)
for k in range(1, round(t_final / h_in) + 1):
    uk = inputs[-1]
    xk = np.asarray(plant(x0=xk, p=uk)["xf"]).reshape(-1)
    t = k * h_in
    if k % every == 0:
        ctrl.update(xk, t)
    times.append(t)
    inputs.append(ctrl.input(t))
    states.append(xk)
states, inputs = np.array(states), np.array(inputs)

ideal = fc.simulate(cascade, x0, t_final, **scenario.simulation)
ball = scenario.output_constraints[0]
margin = max(float(ball(s[:2], t)) for s, t in zip(states[::20], times[::20], strict=True))
print(f"sampled-data run: largest keep-in constraint value {margin:.3e} (strictly inside)")
print(
    f"largest distance from the continuous-time run: "
    f"{np.max(np.linalg.norm(states[::1, :2] - ideal.y, axis=1)):.3f} m"
)

# %%
# The path of the sampled-data loop on the model-mismatched plant, against the continuous one.
fig, ax = plt.subplots(figsize=(5, 4))
ax.plot(ideal.y[:, 0], ideal.y[:, 1], label="simulate(): continuous time, exact model")
ax.plot(states[:, 0], states[:, 1], "--", label="sampled data (50 Hz), 95 % actuators")
ax.plot(ideal.reference[:, 0], ideal.reference[:, 1], "k:", lw=1, label="reference")
ax.set(xlabel="p0 (m)", ylabel="p1 (m)", aspect="equal")
ax.legend(fontsize=7)
fig.tight_layout()

# %%
# C code: ``cascade.export_c(folder)`` (``flatctl export``) writes a self-contained C controller
# library with the same three calls, ``flatctl_init``, ``flatctl_update`` and ``flatctl_input``,
# a Makefile and an example (no solver inside); ``make`` in that folder builds it.
folder = Path(tempfile.mkdtemp()) / "double_integrator_c"
exported = cascade.export_c(folder, x0=x0, name="double_integrator")
print("written:", ", ".join(sorted(p.name for p in exported.files)))
for line in exported.header.read_text().splitlines():
    if line.startswith("int flatctl_"):
        print(" ", line)
