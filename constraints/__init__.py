"""Bundled constraint plug-ins ``f(signal, t[, x]) <= 0``, each convex in the signal.

Every parameter that may vary in time is a number, an array or a callable of the CasADi time
symbol (:func:`flatctl.as_time_function`). The classes register under the entry-point group
``flatctl.constraints`` exactly as a third party's would, so ``flatctl.load_constraint("box",
lower=..., upper=...)`` and a direct import give the same object.

- :class:`HalfSpace`: ``normal . s + offset(t) <= 0``.
- :class:`Box`: ``lower(t) <= s <= upper(t)`` elementwise.
- :class:`Ball`: keep-in ball ``||s - c(t)||^2 <= r(t)^2``.
- :class:`Polytope`: ``A s <= b(t)``.
- :class:`NormBound`: ``||s - center|| <= radius(t)``.
- :class:`KeepOutDisc`, :class:`KeepOutEllipse`: keep out of a moving obstacle through a
  separating half-space turned towards a known signal (exact and affine in the signal).
- :class:`Separation`, :func:`split_separation`: a minimum distance between two agents of a
  :class:`flatctl.Fleet` (separating half-spaces from the references, or the true distance for
  the approximate layer); :class:`LiveSeparation`: one agent's keep-away from a peer's live
  position read on a port (:class:`flatctl.layers.PeerOutputTVO`).
- :class:`SpeedLimit`, :class:`ThrustLimit`: state limits as control-barrier-function input
  constraints (state-dependent; input layer only).
"""

from .ball import Ball
from .box import Box
from .halfspace import HalfSpace
from .keep_out import KeepOutDisc, KeepOutEllipse
from .norm import NormBound
from .polytope import Polytope
from .separation import LiveSeparation, Separation, split_separation
from .state_limits import SpeedLimit, ThrustLimit

__all__ = [
    "Ball",
    "Box",
    "HalfSpace",
    "KeepOutDisc",
    "KeepOutEllipse",
    "LiveSeparation",
    "NormBound",
    "Polytope",
    "Separation",
    "SpeedLimit",
    "ThrustLimit",
    "split_separation",
]
