"""Was a problem solvable? The NMPC baseline and cheap certificates on a campaign scenario.

``flatctl campaign --against-nmpc`` runs the NMPC baseline (:class:`flatctl.baselines.NMPC`,
with the ``[nmpc]`` settings of the bundled scenario for the same plug-in, as ``flatctl compare``
uses them) on the same problem objects as IC-TVO, and classifies each IC-TVO failure:

- ``"feasible"``: the NMPC completes and keeps every constraint within :data:`FEASIBLE_TOL` at
  every 1 kHz sample: the problem can be solved, IC-TVO lost it;
- ``"infeasible"``: the NMPC also loses a constraint (likely infeasible), or the plug-in's own
  certificate proves that no admissible input keeps the constraints (the double integrator's
  full-braking bound against a half-space, ``DoubleIntegrator.infeasibility_certificate``; the
  planar quadrotor's thrust, a double integrator of its input ``Tddot``, reaching zero under the
  largest admissible ``Tddot``, ``PlanarQuadrotor.infeasibility_certificate``);
- ``"unclassified"``: the NMPC itself raised, and no certificate applies.

A plug-in offers a certificate through an optional method
``infeasibility_certificate(x0, t_final, output_constraints, input_constraints) -> str | None``
(a reason when the problem is proven infeasible); the core knows no plug-in's dynamics.
"""

from __future__ import annotations

import functools
import inspect
import time as _time
import tomllib
from importlib import resources
from typing import Any

import numpy as np

from ..engine.simulate import simulate
from ..errors import FlatctlError
from ..model.cost import Tracking
from .records import message_of

__all__ = ["FEASIBLE_TOL", "certificate", "classify", "nmpc_settings", "run_nmpc"]

#: Largest constraint value (1 kHz samples) an NMPC run may reach and still count as feasible.
FEASIBLE_TOL = 1e-3


@functools.cache
def _bundled_nmpc() -> dict[str, dict[str, Any]]:
    """System name -> the ``[nmpc]`` table of the first bundled scenario for it (by file name)."""
    tables: dict[str, dict[str, Any]] = {}
    files = sorted(
        (f for f in resources.files("flatctl.scenarios").iterdir() if f.name.endswith(".toml")),
        key=lambda f: f.name,
    )
    for f in files:
        data = tomllib.loads(f.read_text())
        name = data.get("system", {}).get("name")
        if name and "nmpc" in data:
            tables.setdefault(name, dict(data["nmpc"]))
    return tables


def nmpc_settings(system_name: str) -> dict[str, Any]:
    """The NMPC keywords for a plug-in: its bundled scenario's ``[nmpc]`` table (else defaults).

    Parameters
    ----------
    system_name : str
        Registered name of the plug-in.

    Returns
    -------
    dict
        :class:`~flatctl.baselines.NMPC` keywords (``horizon``, ``dt``, ``solver``, ``weight``,
        ...); empty when no bundled scenario uses the plug-in (the NMPC's own defaults then apply).
    """
    return dict(_bundled_nmpc().get(system_name, {}))


def certificate(scenario: Any) -> str | None:
    """The plug-in's proof that the scenario is infeasible, if it has one and it applies."""
    return scenario.system.infeasibility_certificate(
        scenario.x0, scenario.t_final, scenario.output_constraints, scenario.input_constraints
    )


def _previewed(reference: Any, t_final: float, options: dict[str, Any]) -> Any:
    """The reference the NMPC tracks: continued past its last knot when its horizon needs it.

    A generated reference ends a little after the run (at ``t_final`` to ``1.3 t_final``), while
    the NMPC's last horizon reaches ``t_final + horizon dt``; held there, the reference would make
    the NMPC brake ahead of the end (:class:`~flatctl.errors.HorizonWarning`), an unfair baseline.
    The NMPC gets the reference continued at its final velocity up to that time; on the run's span
    it is the same reference, so both controllers' RMSE are against the same signal.
    """
    from ..baselines.nmpc import NMPC

    defaults = inspect.signature(NMPC).parameters
    horizon = int(options.get("horizon", defaults["horizon"].default))
    dt = float(options.get("dt", defaults["dt"].default))
    reach = float(t_final) + horizon * dt
    end = getattr(reference, "end_time", None)
    if end is None or not hasattr(reference, "continued") or reach <= end:
        return reference
    return reference.continued(reach)


def run_nmpc(scenario: Any, settings: dict[str, Any] | None = None) -> tuple[dict[str, Any], Any]:
    """Run the NMPC baseline on a campaign scenario's problem objects.

    Parameters
    ----------
    scenario : CampaignScenario
        Supplies the system, the tracking cost (the output layer's), the output and input
        constraints, the start and ``t_final``.
    settings : dict, optional
        :class:`~flatctl.baselines.NMPC` keywords; default :func:`nmpc_settings` of the plug-in.

    Returns
    -------
    record : dict
        ``status`` (``"ok"`` or ``"error"``), ``max_violation`` and ``rmse`` (a completed run),
        ``solves`` and ``failures`` (its NLP solves), ``error`` and ``message`` (a run that
        raised), ``wall_s`` (build and run).
    result : Result or None
        The NMPC's result when it completed.
    """
    from ..baselines import NMPC

    start = _time.perf_counter()
    cost = scenario.cascade.layers[0].cost
    options = nmpc_settings(scenario.system_name) if settings is None else dict(settings)
    record: dict[str, Any] = {"status": "ok"}
    result = None
    try:
        nmpc = NMPC(
            scenario.system,
            Tracking(_previewed(cost.reference, scenario.t_final, options), weight=cost.weight),
            scenario.output_constraints,
            scenario.input_constraints,
            **options,
        )
        result = simulate(nmpc, scenario.x0, scenario.t_final)
    except Exception as exc:  # an NMPC that raises decides nothing; recorded by class
        record.update(
            status="error",
            error=type(exc).__name__,
            flatctl=isinstance(exc, FlatctlError),
            message=message_of(exc),
        )
    else:
        record.update(
            max_violation=result.max_violation(),
            rmse=result.rmse(),
            solves=int(result.meta.get("solves", 0)),
            failures=int(result.meta.get("failures", 0)),
        )
    record["wall_s"] = _time.perf_counter() - start
    return record, result


def classify(ictvo: dict[str, Any], nmpc: dict[str, Any] | None, proof: str | None) -> str | None:
    """The kind of an IC-TVO failure: ``"feasible"``, ``"infeasible"`` or ``"unclassified"``.

    Parameters
    ----------
    ictvo : dict
        The IC-TVO run's campaign record (``status``).
    nmpc : dict or None
        The NMPC run's record from :func:`run_nmpc` (``None``: not run).
    proof : str or None
        A certificate of infeasibility (:func:`certificate`).

    Returns
    -------
    str or None
        ``None`` when IC-TVO did not raise; otherwise ``"infeasible"`` with a certificate or when
        the NMPC completed with a constraint above :data:`FEASIBLE_TOL`, ``"feasible"`` when the
        NMPC completed within it, and ``"unclassified"`` when the NMPC raised (or was not run).
    """
    if ictvo.get("status") != "error":
        return None
    if proof:
        return "infeasible"
    if nmpc is None or nmpc.get("status") != "ok":
        return "unclassified"
    worst = nmpc.get("max_violation")
    worst = float("-inf") if worst is None else float(worst)
    return "feasible" if worst <= FEASIBLE_TOL else "infeasible"


def ratio_stats(ratios: list[float]) -> tuple[float | None, float | None]:
    """Median and 90th percentile of the RMSE ratios (``None`` without any)."""
    finite = [r for r in ratios if np.isfinite(r)]
    if not finite:
        return None, None
    return float(np.median(finite)), float(np.percentile(finite, 90))
