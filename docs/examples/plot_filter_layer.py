"""
A new layer mid-cascade: a first-order filter on the nominal input
==================================================================

A layer is a block with named ports and, optionally, a state. This one low-pass filters the
output layer's nominal input before the input layer sees it,
``tau wdot = u_nominal - w``, output ``w``. It is placed between the two IC-TVO layers with
:class:`flatctl.CascadeBuilder`; the input layer then needs ``d/dt w`` (M9), which the cascade
gives exactly by AD because the filter is upstream. :doc:`/tutorials/new_layer` explains each
method.
"""

# sphinx_gallery_start_layer
import numpy as np

import flatctl as fc


class FirstOrderFilter(fc.Layer):
    """``tau wdot = u - w`` per channel; output ``w``. State: ``w``, shape (m,)."""

    input_ports = ("u",)
    output_ports = ("u",)

    def __init__(self, tau: float, name: str | None = None) -> None:
        super().__init__(name)
        if not tau > 0:
            raise fc.ConfigurationError(f"FirstOrderFilter: tau must be > 0 s, got {tau!r}")
        self.tau = float(tau)

    def declare(self, ctx):
        m = ctx.system.n_inputs
        ctx.new_state(self.name, m, tuple(f"{self.name}.w{i}" for i in range(m)))

    def outputs(self, ctx, inputs):
        w = ctx.state_of(self.name)
        ctx.monitor(self.name, "lag", inputs["u"] - w)  # Result.signals["filter.lag"]
        return {"u": w}

    def state_rate(self, ctx, inputs):
        w = ctx.state_of(self.name)
        ctx.set_rate(w, (inputs["u"] - w) / self.tau)

    def initial_state(self, system, inputs, t0):
        return np.asarray(inputs["u"], dtype=float)  # start on the request: no initial transient


# sphinx_gallery_end_layer


# %%
# Wire it between the layers, on the paper's experiment (its bundled layers, reused).

# sphinx_gallery_start_wire
scenario = fc.load_scenario(fc.bundled_scenario("wmr_paper"))
output_layer, input_layer = scenario.cascade.layers


def filtered_cascade(tau: float) -> fc.Cascade:
    builder = fc.CascadeBuilder(scenario.system)
    builder.add(output_layer)
    builder.add(FirstOrderFilter(tau=tau, name="filter"))
    builder.add(input_layer)
    builder.connect("output_tvo.u", "filter.u")
    builder.connect("filter.u", "input_tvo.u")
    builder.connect("input_tvo.u", "plant.u")
    # the input layer's output weight reads the output layer's barrier curvature (theory §3)
    builder.connect("output_tvo.barrier_curvature", "input_tvo.barrier_curvature")
    return builder.build()


filtered = filtered_cascade(0.02)
print(filtered.connection_table())
plain = fc.simulate(scenario.cascade, scenario.x0, scenario.t_final, **scenario.simulation)
result = fc.simulate(filtered, scenario.x0, scenario.t_final, **scenario.simulation)
print(f"without a filter: RMSE {plain.rmse():.4f} m, max constraint {plain.max_violation():.1e}")
print(f"20 ms filter: RMSE {result.rmse():.4f} m, max constraint {result.max_violation():.1e}")
# sphinx_gallery_end_wire

# %%
# The lag costs tracking (the output layer's target system assumes its request is applied at
# once). Too much lag loses the run: with a 50 ms filter the robot meets the moving wall too
# late, and the run stops with the reason, the time and the state instead of returning a wrong
# result.
try:
    fc.simulate(filtered_cascade(0.05), scenario.x0, scenario.t_final, **scenario.simulation)
except fc.FlatctlError as exc:
    print(f"50 ms filter: {type(exc).__name__}: {str(exc)[:150]}...")

# %%
# The block diagram, and the filter's state against the request it filters.
import matplotlib.pyplot as plt  # noqa: E402

ax = filtered.draw()
fig, ax = plt.subplots(figsize=(6, 2.6))
lag = result.signals["filter.lag"]  # what the layer reported: u_nominal - w, per sample
ax.plot(result.times, result.u_nominal[:, 0], ":", label="nominal a (output layer)")
ax.plot(result.times, result.u_nominal[:, 0] - lag[:, 0], label="filtered a")
ax.plot(result.times, result.u[:, 0], label="applied a (input layer)")
ax.set(xlabel="t (s)", ylabel="a (m/s²)")
ax.legend(fontsize=7)
fig.tight_layout()
