"""
A cascade drawn as a graph
==========================

Layers are blocks with named ports; :class:`flatctl.CascadeBuilder` wires them
(``"layer.port"``; the plant's state is ``"plant.x"``, its applied input ``"plant.u"``) and checks
the whole graph once when it builds: an unconnected input, an unknown port or a cycle among layers
is refused with its name (:class:`flatctl.AlgebraicLoopError`). ``connection_table()`` lists every
wire, ``draw()`` draws the block diagram. See :doc:`/tutorials/graphs`.
"""

import flatctl as fc
from flatctl.constraints import Box, HalfSpace
from flatctl.systems import WheeledMobileRobot

robot = WheeledMobileRobot()
ref = fc.SplineReference([0, 1.25, 2.5, 3.75, 5], [(0, -3), (1, -2.5), (2, -3), (3, -2), (4, -2)])
wall = HalfSpace(normal=[1, 2], offset=lambda t: 0.2 * t - 0.1)
limits = Box(lower=[-3.0, -2.0], upper=[3.0, 2.0])

builder = fc.CascadeBuilder(robot)
builder.add(fc.OutputTVO(fc.Tracking(ref), [wall], barrier=fc.LogBarrier(10.0, 1.0, c_max=18.0)))
builder.add(fc.InputTVO([limits], barrier=fc.LogBarrier(20.0, 0.5), gain=60.0))
builder.connect("output_tvo.u", "input_tvo.u")
builder.connect("input_tvo.u", "plant.u")
cascade = builder.build()
print(cascade.connection_table())

# %%
# The ``x`` inputs of both layers are wired to ``plant.x`` by default. A mistake is caught at
# build time, with the signals that exist:
broken = fc.CascadeBuilder(robot)
broken.add(fc.OutputTVO(fc.Tracking(ref), [wall]))
broken.add(fc.InputTVO([limits]))
broken.connect("output_tvo.u", "input_tvo.u")
try:
    broken.build()
except fc.AlgebraicLoopError as exc:
    print("refused:", exc)

# %%
# The block diagram.
ax = cascade.draw()
