"""The objective of ``flatctl tune``: one tuning's score from its IC-TVO records and the NMPC's,
draw by draw (the formula is in :mod:`flatctl.studies.tune`'s description).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..family import FEASIBLE_TOLERANCE

FAIL_RATIO = 5.0  # the RMSE ratio a failed IC-TVO run counts as
FEASIBLE_FAILURE_PENALTY = 1.0  # per IC-TVO failure where the NMPC kept every constraint
OTHER_FAILURE_PENALTY = 0.2  # per other IC-TVO failure (the NMPC failed or left a constraint)
INPUT_RATE_WEIGHT = 0.02  # per unit of the median input rate q_d (see the module's description)


def objective(
    ictvo: list[dict[str, Any]],
    nmpc: list[dict[str, Any]],
    rate_scale: float | None = None,
) -> dict[str, Any]:
    """The objective of one tuning from its IC-TVO records and the NMPC's, draw by draw.

    Parameters
    ----------
    ictvo, nmpc : list of dict
        The runs' records, one per draw (``completed``, ``rmse``, ``max_violation`` and, for
        the input-rate term, ``input_rate_rms``).
    rate_scale : float, optional
        ``w_r U`` (units of the input per second): with it, the objective adds
        :data:`INPUT_RATE_WEIGHT` times the median over completed draws of
        ``input_rate_rms / rate_scale``; without it, no input-rate term.

    Returns
    -------
    dict
        ``value`` (minimised; see the module's description), ``median``, ``p90`` (of the ratios,
        failures counted as :data:`FAIL_RATIO`), ``failures``, ``failures_where_nmpc_feasible``,
        ``input_rate`` (the median ``q_d``, ``None`` without ``rate_scale`` or a completed
        draw), ``ratios`` (per draw; ``None`` where the NMPC did not complete and IC-TVO did).
    """
    ratios: list[float | None] = []
    failed_feasible = failed_other = 0
    for ic, nm in zip(ictvo, nmpc, strict=True):
        nm_ok = bool(nm.get("completed")) and bool(nm.get("rmse"))
        feasible = nm_ok and (nm.get("max_violation") or 0.0) <= FEASIBLE_TOLERANCE
        if not ic.get("completed") or ic.get("rmse") is None:
            ratios.append(FAIL_RATIO)
            if feasible:
                failed_feasible += 1
            else:
                failed_other += 1
        elif nm_ok:
            ratios.append(min(float(ic["rmse"]) / float(nm["rmse"]), FAIL_RATIO))
        else:
            ratios.append(None)
    known = [r for r in ratios if r is not None]
    median = float(np.percentile(known, 50)) if known else FAIL_RATIO
    p90 = float(np.percentile(known, 90)) if known else FAIL_RATIO
    value = (
        0.5 * (median + p90)
        + FEASIBLE_FAILURE_PENALTY * failed_feasible
        + OTHER_FAILURE_PENALTY * failed_other
    )
    input_rate = None
    if rate_scale is not None and rate_scale > 0:
        rates = [
            float(ic["input_rate_rms"]) / rate_scale
            for ic in ictvo
            if ic.get("completed") and ic.get("input_rate_rms") is not None
        ]
        if rates:
            input_rate = float(np.median(rates))
            value += INPUT_RATE_WEIGHT * input_rate
    return {
        "value": value,
        "median": median,
        "p90": p90,
        "input_rate": input_rate,
        "failures": failed_feasible + failed_other,
        "failures_where_nmpc_feasible": failed_feasible,
        "ratios": ratios,
    }
