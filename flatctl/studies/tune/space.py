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

# Keys the tuning replaces (a schedule, poles or a relaxed barrier of the base go with them).
_OUTPUT_KEYS = (
    "c",
    "c0",
    "rate",
    "c_max",
    "reach",
    "poles",
    "coefficients",
    "barrier",
    "delta",
    "degree",
    "tolerance",
)
_INPUT_KEYS = ("c", "c0", "rate", "c_max", "gain", "output_weight")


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


# (name, low, high, log) of every dimensionless search variable
_BOX: tuple[tuple[str, float, float, bool], ...] = (
    ("out_c0", 0.3, 300.0, True),  # c0 * constraint scale
    ("out_rate", 0.01, 10.0, True),  # rate * time scale (0.01: the bundled quadrotor tuning)
    ("out_cap", 1.0, 3000.0, True),  # c_max / c0
    ("out_reach", 0.003, 1.0, True),  # reach / constraint scale
    ("in_c0", 1.0, 1000.0, True),  # c0 * input scale
    ("in_rate", 0.03, 3.0, True),  # rate * time scale
    ("in_gain", 1.0, 30.0, True),  # gain / target frequency
    ("output_weight", 1e-3, 3.0, True),  # absolute
)
_SECOND_ORDER = (
    ("omega", 1.0, 20.0, True),  # natural frequency * time scale
    ("damping", 0.5, 3.0, False),
)
_OTHER_ORDER = (("pole", 1.0, 20.0, True),)  # repeated real pole speed * time scale


def _box(scales: Scales) -> tuple[tuple[str, float, float, bool], ...]:
    return _BOX + (_SECOND_ORDER if scales.order == 2 else _OTHER_ORDER)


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
