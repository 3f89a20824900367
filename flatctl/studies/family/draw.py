"""Drawing a scenario family: the ``[family]`` table checked, and the tables of one seeded draw
around the base scenario.
"""

from __future__ import annotations

import copy
import math
import re
import tomllib
from typing import Any

import numpy as np

from ...errors import FlatctlError, ScenarioError
from ...scenario.builder import FAMILY_KEYS, Scenario, build_scenario

_ATTEMPTS = 100
_T = re.compile(r"\bt\b")


# ----------------------------------------------------------------------------- the table
def _family(data: dict[str, Any], path: str) -> dict[str, Any]:
    """The ``[family]`` table, checked: numbers where numbers belong, ranges ``[lo, hi]``."""
    table = data.get("family")
    if not isinstance(table, dict):
        raise ScenarioError(f"{path}: no [family] table: the scenario describes no family")
    out: dict[str, Any] = {}
    for key, value in table.items():
        where = f"{path}: field 'family.{key}'"
        if key not in FAMILY_KEYS:
            raise ScenarioError(f"{where}: unknown field; known: {sorted(FAMILY_KEYS)}")
        if key in ("waypoint_jitter", "normal_rotation", "offset_shift"):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
                raise ScenarioError(f"{where}: must be a number >= 0, got {value!r}")
            out[key] = float(value)
        elif key in ("speed_scale", "input_scale"):
            ok = (
                isinstance(value, list)
                and len(value) == 2
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
                and 0 < value[0] <= value[1]
            )
            if not ok:
                raise ScenarioError(f"{where}: must be [low, high] with 0 < low <= high")
            out[key] = (float(value[0]), float(value[1]))
        else:  # start_jitter
            bad = not isinstance(value, dict) or any(
                isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0
                for v in value.values()
            )
            if bad:
                raise ScenarioError(f"{where}: must be a table {{state label = amplitude >= 0}}")
            out[key] = {str(k): float(v) for k, v in value.items()}
    return out


# ----------------------------------------------------------------------------- one draw
def _in_ball(rng: np.random.Generator, dim: int, radius: float) -> np.ndarray:
    """A point drawn uniformly in the ball of ``radius`` in ``dim`` dimensions."""
    direction = rng.normal(size=dim)
    direction /= np.linalg.norm(direction) or 1.0
    return radius * rng.uniform() ** (1.0 / dim) * direction


def _turned(rng: np.random.Generator, normal: np.ndarray, degrees: float) -> tuple:
    """``normal`` turned by an angle uniform in ``[-degrees, degrees]``; (new normal, angle)."""
    angle = math.radians(rng.uniform(-degrees, degrees))
    if normal.size == 2:
        c, s = math.cos(angle), math.sin(angle)
        return np.array([c * normal[0] - s * normal[1], s * normal[0] + c * normal[1]]), angle
    other = rng.normal(size=normal.size)
    other -= other @ normal / (normal @ normal) * normal
    other *= np.linalg.norm(normal) / (np.linalg.norm(other) or 1.0)
    return math.cos(angle) * normal + math.sin(angle) * other, angle


def _add(value: Any, shift: float) -> Any:
    """A scenario parameter (number or expression of ``t``) plus ``shift``."""
    if isinstance(value, str):
        return f"({value}) + {shift!r}"
    return float(value) + shift


def _scaled(value: Any, k: float) -> Any:
    """A parameter (number, expression or list of them) times ``k``."""
    if isinstance(value, list):
        return [_scaled(v, k) for v in value]
    if isinstance(value, str):
        return f"{k!r} * ({value})"
    return float(value) * k


def _time_scaled(value: Any, k: float) -> Any:
    """A parameter with ``t`` replaced by ``k t`` (numbers unchanged)."""
    if isinstance(value, list):
        return [_time_scaled(v, k) for v in value]
    if isinstance(value, str):
        return _T.sub(f"({k!r} * t)", value)
    return value


def _pivot(scenario: Scenario, index: int, normal: np.ndarray) -> np.ndarray:
    """The boundary point of output constraint ``index`` (a half-space) nearest to where the
    reference comes closest to it, on a grid of 201 times over the run."""
    times = np.linspace(0.0, scenario.t_final, 201)
    reference = scenario.cost.reference.numeric(times)
    constraint = scenario.output_constraints[index]
    values = np.array(
        [
            float(np.asarray(constraint(r, t)).reshape(-1)[0])
            for r, t in zip(reference, times, strict=True)
        ]
    )
    i = int(np.argmin(np.abs(values)))
    return reference[i] - values[i] * normal / (normal @ normal)


def _draw_once(
    base: dict[str, Any], family: dict[str, Any], rng: np.random.Generator, path: str
) -> tuple[dict[str, Any], dict[str, Any]]:
    data = copy.deepcopy(base)
    data.pop("family", None)
    drawn: dict[str, Any] = {}
    ref = data.get("reference", {})
    if family.get("waypoint_jitter"):
        r = family["waypoint_jitter"]
        if ref.get("type", "spline") == "circle":
            move = _in_ball(rng, len(ref["center"]), r)
            ref["center"] = (np.asarray(ref["center"], float) + move).tolist()
            drawn["center_moved"] = move.tolist()
        else:
            points = np.asarray(ref["points"], dtype=float)
            moves = np.zeros_like(points)
            for j in range(1, points.shape[0]):
                moves[j] = _in_ball(rng, points.shape[1], r)
            ref["points"] = (points + moves).tolist()
            drawn["waypoints_moved"] = moves[1:].tolist()
    constraints = data.get("output_layer", {}).get("constraints", [])
    if "speed_scale" in family:
        k = float(rng.uniform(*family["speed_scale"]))
        for table in constraints:
            for key in [key for key in table if key != "type"]:
                table[key] = _time_scaled(table[key], k)
        drawn["speed_scale"] = k
    if family.get("offset_shift"):
        s, shifts = family["offset_shift"], []
        for table in constraints:
            if "offset" in table or "normal" in table:
                shift = float(rng.uniform(-s, s))
                table["offset"] = _add(table.get("offset", 0.0), shift)
                shifts.append(shift)
            if "center" in table:
                moves = rng.uniform(-s, s, size=len(table["center"]))
                table["center"] = [
                    _add(c, float(d)) for c, d in zip(table["center"], moves, strict=True)
                ]
                shifts.append(moves.tolist())
        drawn["offset_shift"] = shifts
    if family.get("normal_rotation") and any("normal" in c for c in constraints):
        located = build_scenario(data, path)  # the drawn reference, to find the pivots
        angles = []
        for i, table in enumerate(constraints):
            if "normal" not in table:
                continue
            normal = np.asarray(table["normal"], dtype=float)
            pivot = _pivot(located, i, normal)
            turned, angle = _turned(rng, normal, family["normal_rotation"])
            table["normal"] = turned.tolist()
            table["offset"] = _add(table.get("offset", 0.0), float((normal - turned) @ pivot))
            angles.append(math.degrees(angle))
        drawn["normal_rotation_deg"] = angles
    if "input_scale" in family:
        k = float(rng.uniform(*family["input_scale"]))
        for table in data.get("input_layer", {}).get("constraints", []):
            for key in ("lower", "upper"):
                if key in table:
                    table[key] = _scaled(table[key], k)
        drawn["input_scale"] = k
    if family.get("start_jitter"):
        state = list(data["initial"]["state"])
        labels = _state_labels(base, path)
        moves = {}
        for label, amplitude in family["start_jitter"].items():
            if label not in labels:
                raise ScenarioError(
                    f"{path}: field 'family.start_jitter': no state {label!r}; states: {labels}"
                )
            move = float(rng.uniform(-amplitude, amplitude))
            state[labels.index(label)] += move
            moves[label] = move
        data["initial"]["state"] = state
        drawn["start_moved"] = moves
    return data, drawn


def _state_labels(data: dict[str, Any], path: str) -> list[str]:
    from ...registry import load_system

    system = data.get("system", {})
    try:
        return list(load_system(system.get("name", ""), **system.get("params", {})).states)
    except FlatctlError as exc:
        raise ScenarioError(f"{path}: [system]: {exc}") from exc


def _start_inside(scenario: Scenario) -> bool:
    y0 = np.asarray(scenario.system.flat_output(scenario.x0)).reshape(-1)
    return all(np.all(np.asarray(c(y0, 0.0)) < 0) for c in scenario.output_constraints)


def draw_data(
    data: dict[str, Any], seed: int, index: int, path: str = "<scenario>"
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The tables of draw ``index`` of the family of ``data`` seeded by ``seed``.

    Parameters
    ----------
    data : dict
        The base scenario's tables, with its ``[family]``.
    seed, index : int
        The family's seed and the draw's number (>= 0).
    path : str
        For messages.

    Returns
    -------
    tables : dict
        The draw's scenario tables (without ``[family]``).
    drawn : dict
        What was drawn (JSON-ready): way-point moves, rotation angles (deg), shifts, scales,
        start moves, and ``attempts`` (draws until the start was strictly inside).

    Raises
    ------
    ScenarioError
        A malformed ``[family]``, or no draw in 100 with a start strictly inside.
    """
    family = _family(data, path)
    rng = np.random.default_rng([int(seed), int(index)])
    for attempt in range(1, _ATTEMPTS + 1):
        tables, drawn = _draw_once(data, family, rng, path)
        if _start_inside(build_scenario(tables, path)):
            drawn["attempts"] = attempt
            return tables, drawn
    raise ScenarioError(
        f"{path}: family draw {index} (seed {seed}): no start strictly inside the output "
        f"constraints in {_ATTEMPTS} draws; narrow the [family] ranges"
    )


def draw_scenario(text: str, seed: int, index: int, path: str = "<scenario>") -> Scenario:
    """Draw ``index`` of the family of the scenario ``text`` (TOML) seeded by ``seed``, built."""
    tables, drawn = draw_data(_parse(text, path), seed, index, path)
    scenario = build_scenario(tables, f"{path} [draw {index}, seed {seed}]")
    scenario.data["drawn"] = drawn
    return scenario


def _parse(text: str, path: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: malformed TOML: {exc}") from exc
