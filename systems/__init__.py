"""Bundled flat systems (plug-ins, imported as ``flatctl.systems``).

Each system subclasses :class:`flatctl.system.FlatSystem` and registers under the entry-point
group ``flatctl.systems`` in ``pyproject.toml``, exactly as a third-party plug-in would; load one
by name with :func:`flatctl.load_system`.

- :class:`DoubleIntegrator` (``"double_integrator"``): ``pddot = u`` in ``dims`` axes, ``k = 2``.
- :class:`WheeledMobileRobot` (``"wmr"``): the unicycle with its speed as a state, ``k = 2``
  (theory §5); singular at speed 0.
- :class:`PlanarQuadrotor` (``"planar_quadrotor"``): thrust extended twice, ``k = 4``
  (theory §5); singular at thrust 0.

The modules import only the core (``flatctl.system``, ``flatctl.errors``), never each other.
"""

from .double_integrator import DoubleIntegrator
from .planar_quadrotor import PlanarQuadrotor
from .wmr import WheeledMobileRobot

__all__ = ["DoubleIntegrator", "PlanarQuadrotor", "WheeledMobileRobot"]
