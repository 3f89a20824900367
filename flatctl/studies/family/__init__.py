"""Scenario families: seeded draws around a scenario, and IC-TVO against the NMPC on each draw.

A ``[family]`` table in a scenario file says how draws differ from the base scenario; every
entry is optional (absent: no change):

``waypoint_jitter = r``
    Every way-point of a spline reference but the first (the start is on it) moves by a vector
    drawn uniformly in the ball of radius ``r`` (units of the flat output); a circle reference's
    centre moves likewise.
``normal_rotation = a``
    Every output constraint with a ``normal`` (a half-space) turns by an angle drawn uniformly in
    ``[-a, a]`` degrees (in two dimensions a rotation; in more, towards a random orthogonal
    direction), about the point of its boundary nearest to where the reference comes closest to
    it (so the draw still meets the constraint where the base scenario does).
``offset_shift = s``
    Every output constraint's ``offset`` (a half-space) and each entry of its ``center`` (a ball)
    shifts by an amount drawn uniformly in ``[-s, s]``.
``speed_scale = [k_lo, k_hi]``
    Every time-varying parameter of the output constraints is evaluated at ``k t`` instead of
    ``t``, ``k`` drawn uniformly in the range: the constraints move ``k`` times as fast.
``input_scale = [k_lo, k_hi]``
    The ``lower`` and ``upper`` limits of every input constraint are multiplied by ``k``, drawn
    uniformly in the range.
``start_jitter = { label = a, ... }``
    Each named state entry (by the plug-in's state label) moves by an amount drawn uniformly in
    ``[-a, a]``.

A draw is a function of ``(scenario, seed, index)`` only: its generator is
``numpy.random.default_rng([seed, index])``. A draw whose start is not strictly inside its output
constraints is drawn again from the same generator (at most 100 times).

:class:`DrawTask` runs one draw with both controllers and returns a JSON-ready record; tasks are
independent and picklable, so any executor can run them (:func:`run_tasks`), and
:func:`run_family` sends them through :func:`flatctl.studies.sweep.sweep` (Dask) with ``workers``.

The package, one job a module: :mod:`.draw` (the ``[family]`` table and one seeded draw) and
:mod:`.run` (the draws run, and their summary). Every name is importable from
:mod:`flatctl.studies.family` as before.
"""

from __future__ import annotations

from ...errors import FlatctlError as FlatctlError
from ...errors import ScenarioError as ScenarioError
from ...scenario.builder import FAMILY_KEYS
from ...scenario.builder import Scenario as Scenario
from ...scenario.builder import build_scenario as build_scenario
from .draw import _ATTEMPTS as _ATTEMPTS
from .draw import _T as _T
from .draw import _add as _add
from .draw import _draw_once as _draw_once
from .draw import _family as _family
from .draw import _in_ball as _in_ball
from .draw import _parse as _parse
from .draw import _pivot as _pivot
from .draw import _scaled as _scaled
from .draw import _start_inside as _start_inside
from .draw import _state_labels as _state_labels
from .draw import _time_scaled as _time_scaled
from .draw import _turned as _turned
from .draw import draw_data, draw_scenario
from .run import FEASIBLE_TOLERANCE as FEASIBLE_TOLERANCE
from .run import DrawTask, family_tasks, run_draw, run_family, run_tasks, summarize
from .run import Executor as Executor
from .run import _call as _call
from .run import _finite as _finite
from .run import _percentile as _percentile
from .run import _run as _run
from .run import _sweep as _sweep
from .run import input_rate_rms as input_rate_rms

__all__ = [
    "FAMILY_KEYS",
    "DrawTask",
    "draw_data",
    "draw_scenario",
    "family_tasks",
    "run_draw",
    "run_family",
    "run_tasks",
    "summarize",
]
