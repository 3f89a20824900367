"""Scenario campaign: many generated scenarios, each run and then checked for silent violations.

A campaign draws ``n`` scenarios "hypothesis-style" from a NumPy generator seeded by ``seed`` (run
``i`` uses ``numpy.random.default_rng([seed, i])``, so any single run can be reproduced on its own
with :func:`generate_scenario`). The core only orchestrates: draw ``(seed, index)`` -> scenario ->
run -> check -> record. It picks a registered plug-in that draws its own part of a scenario (the
class method ``campaign_draw(rng, t_final)`` of the system, returning a
:class:`flatctl.scenario.draws.CampaignDraw`: the system with drawn parameters, a feasible and
regular start, a smooth reference, its input limits and state limits bound to its own state labels),
and draws the rest the same way for every plug-in: feasible output constraints (half-spaces and
keep-in balls that contain the start strictly, some of them moving), random poles, gains, barrier
schedules and integrator settings.

Each run calls :func:`flatctl.simulate` and catches the library's errors by class. Every run that
raises *no* error is then checked independently of the simulator's own guards: every output and
input constraint, re-evaluated from the constraint objects on the returned samples, must be strictly
negative over the whole run (a relaxed barrier's constraints may be slightly positive, but
:meth:`Result.max_violation` must report it), the flatness maps must stay regular, the state limits
that the input constraints keep (their ``state_limits``) must hold, every array must be finite and
the run must reach ``t_final``. A run that fails any of these without an error is a *silent
violation*; there must be none.

Runs are independent tasks of :func:`flatctl.studies.sweep.sweep` (in process, on a local Dask
cluster or on a running scheduler), each built from its ``(seed, index)`` on the worker, so the
records are the same on any number of workers. Plug-ins are loaded through the registry (entry
points), exactly like a user's, and nothing is reused between runs. With ``against_nmpc`` each run
is also given to the NMPC baseline, and each IC-TVO failure is classified as a failure on a feasible
problem or a likely infeasible one (:mod:`flatctl.studies.feasibility`).

The package holds one module per step: :mod:`~flatctl.studies.campaign.generate` (draw),
:mod:`~flatctl.studies.campaign.run` (simulate, against the NMPC if asked, as sweep tasks),
:mod:`~flatctl.studies.campaign.execute` (the one runner both campaigns share: their tasks as one
sweep, then their summary), :mod:`~flatctl.studies.campaign.check` (the independent check),
:mod:`~flatctl.studies.campaign.report` (counts and the text table) and
:mod:`~flatctl.studies.campaign.measure` (the sweep bench); :mod:`~flatctl.studies.campaign.fleet`
is the same campaign on fleet problems (``flatctl campaign --fleet``). Every public name is
importable from here."""

from .check import check_result
from .fleet import (
    check_fleet,
    format_fleet_report,
    generate_fleet,
    run_fleet_campaign,
    simulate_fleet,
)
from .generate import TUNINGS, CampaignScenario, campaign_systems, generate_scenario
from .measure import measure_sweep
from .report import format_report, summarize
from .run import (
    NMPC_MODES,
    campaign_task,
    campaign_tasks,
    nmpc_records_of,
    run_campaign,
    run_one,
)

__all__ = [
    "NMPC_MODES",
    "TUNINGS",
    "CampaignScenario",
    "campaign_systems",
    "campaign_task",
    "campaign_tasks",
    "check_fleet",
    "check_result",
    "format_fleet_report",
    "format_report",
    "generate_fleet",
    "generate_scenario",
    "measure_sweep",
    "nmpc_records_of",
    "run_campaign",
    "run_fleet_campaign",
    "run_one",
    "simulate_fleet",
    "summarize",
]
