"""``flatctl tune``: an Optuna search of both layers' tuning, robust over a scenario's family.

The search runs over a small, smooth family of tunings; nothing in it is timed to an event of
one draw:

- output layer: a capped exponential penalty ``c(t) = (1/(c0 e^{rate t}) + 1/c_max)^-1``
  (:class:`~flatctl.model.barrier.LogBarrier` with ``c0``, ``rate``, ``c_max``), the barrier's
  ``reach``, and the target system: for flat order 2 a natural frequency and damping
  (``coefficients = [w^2, 2 zeta w]``), for other orders ``k`` repeated real poles;
- input layer: the penalty ``c0 e^{rate t}`` (``c0``, ``rate``), the ``gain`` and the
  ``output_weight``.

The search box is in units that scale with the scenario (:class:`Scales`): penalties in units
of one over the constraint values' range, the reach in units of that range, rates and
frequencies in units of the reference's bandwidth ``w_r`` measured from its derivatives
(:func:`flatctl.model.bandwidth.reference_bandwidth`, ``rms(r'') / rms(r')`` over the run), the
input gain relative to the target system's frequency; every box is searched log-uniformly except
the damping. The output weight's box is absolute (``1e-3 .. 3``). The box does not depend on how
the reference's way-points are spaced: the same path at the same speed through knots 0.25 s
apart or 1.25 s apart gets the same box.

The objective (minimised) of a tuning is computed over ``D`` family draws of one seed (the
*training* draws): per draw the RMSE ratio IC-TVO / NMPC; a draw where IC-TVO fails counts as
the ratio :data:`FAIL_RATIO`. With ``q_d = rms_t ||du/dt|| / (w_r U)`` the IC-TVO input's rate
on draw ``d`` in units of the bandwidth times the input scale ``U`` (:class:`Scales`), the
objective is::

    (median + p90) / 2  +  FEASIBLE_FAILURE_PENALTY * (IC-TVO failures where the NMPC completed
    within 1e-3 of every constraint)  +  OTHER_FAILURE_PENALTY * (other IC-TVO failures)
    +  INPUT_RATE_WEIGHT * median_d q_d

(:data:`FEASIBLE_FAILURE_PENALTY`, :data:`OTHER_FAILURE_PENALTY`, :data:`INPUT_RATE_WEIGHT`):
failures dominate, then tracking, and the input-rate term separates tunings that track alike
but chatter. The NMPC's run of
each draw does not depend on the trial: it is computed once and cached on disk (a JSON file
next to the study). IC-TVO runs without JIT compilation in the search (a build of a fraction of
a second instead of seconds; the numbers are the same).

The study lives in Optuna's storage (a SQLite file, default ``<out>.db``) under a name made of
the scenario's name, the seed and the number of draws, and is loaded if it exists, so a second
call adds trials to the first (an interrupted call leaves its unfinished trials marked failed).
Trials run in batches through :func:`flatctl.studies.sweep.sweep` (Optuna's ask and tell; one
batch of ``workers`` trials at a time, every draw of each trial a task of the sweep, so ``W``
workers run ``W`` draws at once); with one worker, in this process. The sampler is Optuna's TPE
(``sampler="tpe"``), its CMA-ES (``"cmaes"``, from the box's centre), or TPE for the first
``tpe_trials`` complete trials and then CMA-ES warm-started from them (``"tpe+cmaes"``: Optuna's
``source_trials``, the warm-starting CMA-ES that starts from the distribution of the best tenth,
once there are 10; before, CMA-ES started at the best one).
The best tuning is written as a scenario file: the base scenario's tables with the
tuned keys replaced (:func:`tuned_tables`), which :func:`flatctl.load_scenario` loads.

The package, one job a module: :mod:`.space` (the scales, the box and the keys a tuning sets),
:mod:`.score` (the objective), :mod:`.runs` (one draw's run as a sweep task, the NMPC's cache),
:mod:`.executor` (where the tasks run), :mod:`.study` (the Optuna study: storage, name,
samplers), :mod:`.tuned` (the tuned scenario file) and :mod:`.search` (:func:`tune`: the search
and its report). Every name is importable from :mod:`flatctl.studies.tune` as before.
"""

from __future__ import annotations

from ...errors import ConfigurationError as ConfigurationError
from ...errors import ScenarioError as ScenarioError
from ...extras import import_extra as import_extra
from ...jsonfile import write_json as write_json
from ...scenario.builder import Scenario as Scenario
from ...scenario.builder import build_scenario as build_scenario
from ...scenario.schema import search_box as search_box
from ...scenario.schema import tuned_keys as tuned_keys
from ..family import FEASIBLE_TOLERANCE as FEASIBLE_TOLERANCE
from ..family import draw_data as draw_data
from .executor import _Executor as _Executor
from .executor import _task_key as _task_key
from .runs import _digest as _digest
from .runs import _draw as _draw
from .runs import _draw_tables as _draw_tables
from .runs import _ictvo_task as _ictvo_task
from .runs import _nmpc_task as _nmpc_task
from .runs import _serial as _serial
from .runs import nmpc_records
from .score import (
    FAIL_RATIO,
    FEASIBLE_FAILURE_PENALTY,
    INPUT_RATE_WEIGHT,
    OTHER_FAILURE_PENALTY,
    objective,
)
from .search import tune
from .space import _INPUT_KEYS as _INPUT_KEYS
from .space import _OUTPUT_KEYS as _OUTPUT_KEYS
from .space import Scales, scales_of, suggest_tuning, tuning_of
from .space import _box as _box
from .space import _median_positive as _median_positive
from .space import _rounded as _rounded
from .study import _WARM_START_MIN as _WARM_START_MIN
from .study import SAMPLERS
from .study import _existing as _existing
from .study import _sampler as _sampler
from .study import _storage_url as _storage_url
from .study import study_name as study_name
from .tuned import _ANY_HEADER as _ANY_HEADER
from .tuned import _HEADER as _HEADER
from .tuned import _edited_text as _edited_text
from .tuned import _scenario_text as _scenario_text
from .tuned import _toml_value as _toml_value
from .tuned import tuned_tables

__all__ = [
    "FAIL_RATIO",
    "FEASIBLE_FAILURE_PENALTY",
    "INPUT_RATE_WEIGHT",
    "OTHER_FAILURE_PENALTY",
    "SAMPLERS",
    "Scales",
    "nmpc_records",
    "objective",
    "scales_of",
    "suggest_tuning",
    "tune",
    "tuned_tables",
    "tuning_of",
]
