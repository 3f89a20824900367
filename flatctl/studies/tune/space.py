"""The search space of ``flatctl tune``: the scenario's scales, the box of dimensionless
variables, and the layers' keys a point of it sets (and the base keys it replaces).
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...scenario.builder import Scenario
from ...scenario.schema import search_box, tuned_keys

# Keys the tuning replaces (a schedule, poles or a relaxed barrier of the base go with them):
# declared in the scenario schema, as are the search box's variables.
_OUTPUT_KEYS = tuned_keys("output_layer")
_INPUT_KEYS = tuned_keys("input_layer")


# ----------------------------------------------------------------------------- the box
@dataclass(frozen=True)
class Scales:
    """The scenario's own units, which the search box is measured in.

    Attributes
    ----------
    time : float
        Time scale (s): one over the reference's bandwidth ``w_r``
        (:func:`flatctl.model.bandwidth.reference_bandwidth` over ``[0, t_final]``), whatever the
        spacing of its knots.
    constraint : float
        Output constraint scale (units of the constraint values): the median over the output
        constraints of the range of each one's values along the reference over the run (1 when
        there is none).
    input : float
        Input constraint scale (units of the input constraint values): the median slack of the
        input constraints at zero input, the start and ``t = 0`` (1 when none is positive).
    order : int
        The plant's flat order ``k``.
    """

    time: float
    constraint: float
    input: float
    order: int


def _median_positive(values: list[float]) -> float:
    good = [v for v in values if math.isfinite(v) and v > 0]
    return float(statistics.median(good)) if good else 1.0


def scales_of(scenario: Scenario) -> Scales:
    """The :class:`Scales` of a built scenario (see there for each definition)."""
    from ...model.bandwidth import reference_bandwidth

    time_scale = 1.0 / reference_bandwidth(scenario.cost.reference, 0.0, scenario.t_final)
    grid = np.linspace(0.0, scenario.t_final, 201)
    reference = scenario.cost.reference.numeric(grid)
    ranges = []
    for constraint in scenario.output_constraints:
        values = np.array(
            [
                np.asarray(constraint(r, t), dtype=float).reshape(-1)
                for r, t in zip(reference, grid, strict=True)
            ]
        )
        ranges.extend((values.max(axis=0) - values.min(axis=0)).tolist())
    slacks: list[float] = []
    zero = np.zeros(scenario.system.n_inputs)
    for constraint in scenario.input_constraints:
        x = scenario.x0 if constraint.uses_state else None
        values = np.asarray(constraint(zero, 0.0, x), dtype=float).reshape(-1)
        slacks.extend((-values).tolist())
    return Scales(
        time=time_scale,
        constraint=_median_positive(ranges),
        input=_median_positive(slacks),
        order=int(scenario.system.order),
    )


def _box(scales: Scales) -> tuple[tuple[str, float, float, bool], ...]:
    """``(name, low, high, log)`` of every dimensionless search variable (the schema's
    :class:`~flatctl.scenario.schema.Search` entries)."""
    return search_box(scales.order)


def suggest_tuning(trial: Any, scales: Scales) -> dict[str, float]:
    """Ask ``trial`` (an Optuna trial) for every dimensionless variable of the box."""
    return {
        name: trial.suggest_float(name, low, high, log=log) for name, low, high, log in _box(scales)
    }


def tuning_of(params: dict[str, float], scales: Scales) -> dict[str, dict[str, Any]]:
    """The layers' keys (scenario fields, physical units) of a point of the box.

    Returns
    -------
    dict
        ``{"output_layer": {c0, rate, c_max, reach, coefficients | poles}, "input_layer":
        {c0, rate, gain, output_weight}}``.
    """
    T, F, U, k = scales.time, scales.constraint, scales.input, scales.order
    c0 = params["out_c0"] / F
    out: dict[str, Any] = {
        "c0": c0,
        "rate": params["out_rate"] / T,
        "c_max": c0 * params["out_cap"],
        "reach": params["out_reach"] * F,
    }
    if k == 2:
        w = params["omega"] / T
        out["coefficients"] = [w * w, 2.0 * params["damping"] * w]
        speed = w
    else:
        speed = params["pole"] / T
        out["poles"] = [-speed] * k
    inp = {
        "c0": params["in_c0"] / U,
        "rate": params["in_rate"] / T,
        "gain": params["in_gain"] * speed,
        "output_weight": params["output_weight"],
    }
    return {"output_layer": _rounded(out), "input_layer": _rounded(inp)}


def _rounded(values: dict[str, Any]) -> dict[str, Any]:
    """Four significant digits: what a scenario file shows (and what is run)."""

    def r(v: float) -> float:
        return float(f"{v:.4g}")

    return {k: [r(x) for x in v] if isinstance(v, list) else r(v) for k, v in values.items()}
