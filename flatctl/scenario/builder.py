"""TOML scenario files -> system, layers, cascade and run settings (validated field by field).

A scenario names a registered system, its start, the reference, the output and input layers
with their constraints (registered constraint plug-ins; time-varying values as expressions of
``t``), the run settings and, optionally, the NMPC baseline. See ``scenarios/*.toml``.
"""

from __future__ import annotations

import copy
import re
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..engine.cascade import Cascade
from ..engine.integrator import RUN_DEFAULTS
from ..errors import ConfigurationError, FlatctlError, ScenarioError
from ..layers import InputTVO, OutputTVO
from ..layers.hurwitz import hurwitz_coefficients
from ..layers.laws import AnticipatingBarrier
from ..model.barrier import LogBarrier, RelaxedLogBarrier, ScheduledLogBarrier
from ..model.cost import Tracking
from ..model.reference import CircleReference, SplineReference
from ..registry import load_constraint, load_system
from .expressions import parse_time_parameter, time_expression

__all__ = [
    "Scenario",
    "build_scenario",
    "bundled_scenario",
    "bundled_scenarios",
    "load_scenario",
    "parse_scenario",
]

FAMILY_KEYS = (
    "waypoint_jitter",
    "normal_rotation",
    "offset_shift",
    "speed_scale",
    "input_scale",
    "start_jitter",
)
# The output layer's stateful barrier (flatctl.layers.laws), flat keys of [output_layer].
LAW_KEYS = ("law", "beta", "horizon", "offset", "eps", "offset_gain")
_SECTIONS = {
    "name": None,
    "description": None,
    "system": {"name", "params"},
    "initial": {"state"},
    "simulation": {"t_final", "method", "dt", "rtol", "atol", "max_num_steps", "jit", "multistep"},
    "reference": {"type", "times", "points", "degree", "center", "radius", "rate", "phase"},
    "cost": {"weight"},
    "output_layer": {
        "c",
        "c0",
        "rate",
        "c_max",
        "poles",
        "coefficients",
        "constraints",
        "barrier",
        "delta",
        "degree",
        "tolerance",
        "reach",
        "scale",
        *LAW_KEYS,
    },
    "input_layer": {
        "c",
        "c0",
        "rate",
        "c_max",
        "gain",
        "constraints",
        "barrier",
        "delta",
        "degree",
        "tolerance",
        "reach",
        "initial",
        "output_weight",
        "scale",
        "regular_margin",
        "rate_limit",
        "deviation_scale",
    },
    "nmpc": {"horizon", "dt", "solver", "weight", "input_weight", "terminal_weight", "max_iter"},
    "family": set(FAMILY_KEYS),  # read by flatctl.studies.family
}


@dataclass
class Scenario:
    """A loaded scenario: the objects and the run settings.

    Attributes
    ----------
    name : str
        The file's ``name`` field (default: the file name without its suffix).
    description : str
        The file's ``description`` field (default empty).
    system : FlatSystem
    cascade : Cascade
    x0 : ndarray, shape (n,)
        Initial plant state.
    t_final : float
        Run length (s).
    simulation : dict
        Keyword arguments for :func:`flatctl.simulate`.
    cost : Tracking
    output_constraints, input_constraints : list of Constraint
    nmpc : dict
        Settings of the NMPC baseline.
    path : str
        Where the scenario was read from (``"<scenario>"`` for text parsed directly).
    data : dict
        The scenario's tables as parsed (what :func:`build_scenario` built the objects from);
        a copy changed and built again gives a variant (a family draw, a bench case).
    """

    name: str
    description: str
    system: Any
    cascade: Cascade
    x0: np.ndarray
    t_final: float
    simulation: dict[str, Any]
    cost: Tracking
    output_constraints: list[Any]
    input_constraints: list[Any]
    nmpc: dict[str, Any] = field(default_factory=dict)
    path: str = ""
    data: dict[str, Any] = field(default_factory=dict)


def _line_of(text: str, section: str | None, key: str) -> int | None:
    lines = text.splitlines()
    start = 0
    if section:
        pattern = re.compile(rf"^\s*\[\[?\s*{re.escape(section)}(\.[^\]]*)?\s*\]\]?\s*$")
        hits = [i for i, line in enumerate(lines) if pattern.match(line)]
        if hits:
            start = hits[0]
    key_re = re.compile(rf"^\s*{re.escape(key)}\s*=")
    for i in range(start, len(lines)):
        if key_re.match(lines[i]) or (not section and lines[i].strip().startswith(f"[{key}")):
            return i + 1
    return start + 1 if section else None


class _Reader:
    def __init__(self, text: str, path: str) -> None:
        self.text, self.path = text, path

    def fail(self, section: str | None, key: str, message: str) -> ScenarioError:
        line = _line_of(self.text, section, key) if self.text else None
        where = f"{self.path}:{line}" if line else self.path
        field_name = f"{section}.{key}" if section else key
        return ScenarioError(f"{where}: field {field_name!r}: {message}")

    def get(
        self,
        data: dict,
        section: str,
        key: str,
        kind: Any = None,
        default: Any = ...,
        check: Any = None,
    ) -> Any:
        if key not in data:
            if default is ...:
                raise self.fail(section, key, "is required")
            return default
        value = data[key]
        if kind is float:
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not np.isfinite(value)
            ):
                raise self.fail(section, key, f"must be a finite number, got {value!r}")
            value = float(value)
        elif kind is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise self.fail(section, key, f"must be an integer, got {value!r}")
        elif kind == "vector":
            try:
                value = np.asarray(value, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                raise self.fail(section, key, f"must be a list of numbers, got {value!r}") from None
            if not np.all(np.isfinite(value)):
                raise self.fail(section, key, f"must be finite, got {value.tolist()}")
        elif kind is str and not isinstance(value, str):
            raise self.fail(section, key, f"must be a string, got {value!r}")
        if check is not None:
            problem = check(value)
            if problem:
                raise self.fail(section, key, problem)
        return value


_BARRIER_KEYS = ("c", "c0", "rate", "c_max", "reach", "barrier", "delta", "degree", "tolerance")


def _barrier(
    reader: _Reader, data: dict, section: str, defaults: tuple[float, float]
) -> LogBarrier | None:
    """The section's barrier; None (the layer's derived default) when it sets no barrier key.
    ``defaults`` fill ``c0`` and ``rate`` of a barrier given in part."""
    if not any(key in data for key in _BARRIER_KEYS):
        return None
    reach = reader.get(
        data, section, "reach", float, None, lambda v: None if v > 0 else "must be > 0"
    )
    if "c" in data:  # a schedule c(t) of the user's, e.g. "20 + 380 / (1 + exp(-6 (t - 4.5)))"
        clash = [
            k
            for k in ("c0", "rate", "c_max", "barrier", "delta", "degree", "tolerance")
            if k in data
        ]
        if clash:
            raise reader.fail(section, "c", f"give either c or {', '.join(clash)}, not both")
        text = reader.get(data, section, "c", str)
        try:
            return ScheduledLogBarrier(time_expression(text), label=repr(text), reach=reach)
        except FlatctlError as exc:
            raise reader.fail(section, "c", str(exc)) from exc
    c0 = reader.get(
        data, section, "c0", float, defaults[0], lambda v: None if v > 0 else "must be > 0"
    )
    rate = reader.get(
        data, section, "rate", float, defaults[1], lambda v: None if v >= 0 else "must be >= 0"
    )
    c_max = reader.get(data, section, "c_max", float, None)
    kind = reader.get(
        data,
        section,
        "barrier",
        str,
        "log",
        lambda v: None if v in ("log", "relaxed") else "must be 'log' or 'relaxed'",
    )
    if kind == "relaxed":
        if reach is not None:
            raise reader.fail(section, "reach", "is for the log barrier, not the relaxed one")
        delta = reader.get(data, section, "delta", float, 1e-2)
        degree = reader.get(data, section, "degree", int, 4)
        tolerance = reader.get(
            data, section, "tolerance", float, None, lambda v: None if v >= 0 else "must be >= 0"
        )
        return RelaxedLogBarrier(
            c0, rate, delta=delta, degree=degree, c_max=c_max, tolerance=tolerance
        )
    return LogBarrier(c0, rate, c_max=c_max, reach=reach)


def _law(reader: _Reader, data: dict, in_cons: list[Any], m: int, t_final: float) -> Any:
    """``[output_layer]``'s ``law`` and its keys: an :class:`AnticipatingBarrier` or ``None``.

    Its input limits are the input layer's box: the smallest ``|bound|`` per input over the run.
    """
    section = "output_layer"
    kind = reader.get(
        data,
        section,
        "law",
        str,
        "none",
        lambda v: None if v in ("none", "anticipating") else "must be 'none' or 'anticipating'",
    )
    if kind == "none":
        given = [k for k in LAW_KEYS[1:] if k in data]
        if given:
            raise reader.fail(section, given[0], 'needs law = "anticipating"')
        return None
    offset = reader.get(
        data,
        section,
        "offset",
        str,
        "none",
        lambda v: None if v in ("none", "dual", "sharpness") else "must be none, dual or sharpness",
    )
    limits = None
    boxes = [c for c in in_cons if hasattr(c, "lower") and hasattr(c.lower, "numeric")]
    if boxes:
        times = np.linspace(0.0, t_final, 21)
        bounds = [
            np.abs(np.vstack([side.numeric(t) for t in times for side in (b.lower, b.upper)]))
            for b in boxes
        ]
        if all(b.shape[1] == m for b in bounds):
            limits = np.min(np.vstack(bounds), axis=0)
    params = {
        "beta": reader.get(data, section, "beta", float, 1.0),
        "horizon": reader.get(data, section, "horizon", float, 1.0),
        "offset": None if offset == "none" else offset,
        "eps": reader.get(data, section, "eps", float, 0.1),
        "gain": reader.get(data, section, "offset_gain", float, 2.0),
        "input_limits": limits,
    }
    try:
        return AnticipatingBarrier(**params)
    except FlatctlError as exc:
        raise reader.fail(section, "law", str(exc)) from exc


def _constraints(reader: _Reader, items: Any, section: str) -> list[Any]:
    if not isinstance(items, list):
        raise reader.fail(section, "constraints", "must be an array of tables [[...constraints]]")
    out = []
    for item in items:
        if not isinstance(item, dict) or "type" not in item:
            raise reader.fail(
                f"{section}.constraints",
                "type",
                "each constraint needs a 'type' (a registered constraint name)",
            )
        params = {k: parse_time_parameter(v) for k, v in item.items() if k != "type"}
        try:
            out.append(load_constraint(item["type"], **params))
        except FlatctlError as exc:
            raise reader.fail(f"{section}.constraints", "type", f"{item['type']}: {exc}") from exc
    return out


def _deviation_scale(reader: Any, data: dict[str, Any]) -> float | str | None:
    """``input_layer.deviation_scale``: unset (the quadratic deviation), ``"box"`` or a number
    ``> 0`` (input units)."""
    value = data.get("deviation_scale")
    if value is None or value == "box":
        return value
    return reader.get(
        data, "input_layer", "deviation_scale", float, None,
        lambda v: None if v > 0 else 'must be > 0 or "box"',
    )  # fmt: skip


def _scale(reader: Any, section: dict[str, Any], name: str, key: str, size: int) -> Any:
    """A per-entry positive size: absent -> ``"auto"`` (the plug-in's), ``false`` -> None, a
    number or a list of ``size`` numbers."""
    if key not in section:
        return "auto"
    value = section[key]
    if value is False:
        return None
    values = np.asarray(value if isinstance(value, list) else [value], dtype=object)
    ok = all(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in values)
    if not ok or values.size not in (1, size):
        raise reader.fail(
            name, key, f"must be false, a positive number or {size} positive numbers, got {value!r}"
        )
    return np.asarray(values, dtype=float)


def parse_scenario(text: str, path: str = "<scenario>") -> Scenario:
    """Build a :class:`Scenario` from TOML text (see :func:`build_scenario`).

    Parameters
    ----------
    text : str
        The scenario file's TOML text.
    path : str
        Where it came from, for messages.

    Raises
    ------
    ScenarioError
        Malformed TOML (the line from the parser), an unknown section or field, a missing or
        ill-typed field (its line), or objects that refuse their parameters.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: malformed TOML: {exc}") from exc
    return build_scenario(data, path, text=text)


def _reference(reader: _Reader, ref_data: dict, system: Any) -> Any:
    kind = reader.get(
        ref_data,
        "reference",
        "type",
        str,
        "spline",
        lambda v: None if v in ("spline", "circle") else "must be 'spline' or 'circle'",
    )
    spline_keys, circle_keys = {"times", "points", "degree"}, {"center", "radius", "rate", "phase"}
    foreign = sorted((circle_keys if kind == "spline" else spline_keys) & set(ref_data))
    if foreign:
        raise reader.fail("reference", foreign[0], f"is not a field of a {kind} reference")
    if kind == "circle":
        center = reader.get(ref_data, "reference", "center", "vector")
        radius = reader.get(ref_data, "reference", "radius", float)
        rate = reader.get(ref_data, "reference", "rate", float)
        phase = reader.get(ref_data, "reference", "phase", float, 0.0)
        try:
            return CircleReference(center, radius, rate, phase)
        except FlatctlError as exc:
            raise reader.fail("reference", "center", str(exc)) from exc
    times = reader.get(ref_data, "reference", "times", "vector")
    points = ref_data.get("points")
    degree = reader.get(ref_data, "reference", "degree", int, 3 if system.order <= 2 else 5)
    try:
        return SplineReference(times, np.asarray(points, dtype=float), degree=degree)
    except (FlatctlError, TypeError, ValueError) as exc:
        raise reader.fail("reference", "points", str(exc)) from exc


def build_scenario(data: dict[str, Any], path: str = "<scenario>", *, text: str = "") -> Scenario:
    """Build a :class:`Scenario` from the parsed tables of a scenario file.

    The one scenario-to-objects builder: ``flatctl run``, ``compare``, ``bench`` and the
    scenario families all build through it, so a field of a scenario file means the same
    everywhere.

    Parameters
    ----------
    data : dict
        The tables, as ``tomllib`` gives them (see ``scenarios/*.toml``).
    path : str
        Where the data came from, for messages.
    text : str, optional
        The TOML text, to name lines in messages.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        An unknown section or field, a missing or ill-typed field, or objects that refuse their
        parameters.
    """
    reader = _Reader(text, path)
    for key, value in data.items():
        if key not in _SECTIONS:
            raise reader.fail(None, key, f"unknown section; known: {sorted(_SECTIONS)}")
        allowed = _SECTIONS[key]
        if allowed is not None and isinstance(value, dict):
            for sub in value:
                if sub not in allowed:
                    raise reader.fail(key, sub, f"unknown field; known: {sorted(allowed)}")
    sys_data = reader.get(data, "", "system", dict)
    sys_name = reader.get(sys_data, "system", "name", str)
    try:
        system = load_system(sys_name, **sys_data.get("params", {}))
    except FlatctlError as exc:
        raise reader.fail("system", "name", str(exc)) from exc
    init = reader.get(data, "", "initial", dict)
    x0 = reader.get(
        init,
        "initial",
        "state",
        "vector",
        check=lambda v: (
            None
            if v.size == system.n_states
            else f"needs {system.n_states} entries {system.states}, got {v.size}"
        ),
    )
    sim = data.get("simulation", {})
    t_final = reader.get(
        sim, "simulation", "t_final", float, check=lambda v: None if v > 0 else "must be > 0"
    )
    simulation = {
        "method": reader.get(
            sim,
            "simulation",
            "method",
            str,
            RUN_DEFAULTS.method,
            lambda v: None if v in ("cvodes", "rk4") else "must be 'cvodes' or 'rk4'",
        ),
        "dt": reader.get(sim, "simulation", "dt", float, None),
        "rtol": reader.get(sim, "simulation", "rtol", float, RUN_DEFAULTS.rtol),
        "atol": reader.get(sim, "simulation", "atol", float, RUN_DEFAULTS.atol),
        "max_num_steps": reader.get(
            sim,
            "simulation",
            "max_num_steps",
            int,
            RUN_DEFAULTS.max_num_steps,
            lambda v: None if v > 0 else "must be > 0",
        ),
        "jit": reader.get(
            sim,
            "simulation",
            "jit",
            None,
            False,
            lambda v: None if isinstance(v, bool) else "must be true or false",
        ),
        # the integrator's multistep family (flatctl.engine.integrator.MULTISTEP)
        "multistep": reader.get(
            sim,
            "simulation",
            "multistep",
            str,
            "bdf",
            lambda v: None if v in ("bdf", "adams") else "must be 'bdf' or 'adams'",
        ),
    }
    ref_data = reader.get(data, "", "reference", dict)
    reference = _reference(reader, ref_data, system)
    weight = data.get("cost", {}).get("weight", 1.0)
    try:
        cost = Tracking(reference, weight=weight)
    except FlatctlError as exc:
        raise reader.fail("cost", "weight", str(exc)) from exc
    out_data = reader.get(data, "", "output_layer", dict)
    in_data = data.get("input_layer")
    out_cons = _constraints(reader, out_data.get("constraints", []), "output_layer")
    layers: list[Any] = []
    try:
        poles = out_data.get("poles")
        coefficients = out_data.get("coefficients")
        if poles is not None or coefficients is not None:
            key = "poles" if poles is not None else "coefficients"
            try:
                hurwitz_coefficients(system.order, poles, coefficients)
            except (FlatctlError, TypeError, ValueError) as exc:
                raise reader.fail("output_layer", key, str(exc)) from exc
        barrier = _barrier(reader, out_data, "output_layer", (5.0, 0.5))  # names its own field
        layers.append(
            OutputTVO(
                cost,
                out_cons,
                barrier=barrier,
                poles=poles,
                coefficients=coefficients,
                scale=_scale(reader, out_data, "output_layer", "scale", system.n_inputs),
            )
        )
    except ScenarioError:
        raise
    except FlatctlError as exc:
        raise reader.fail("output_layer", "poles", str(exc)) from exc
    in_cons: list[Any] = []
    if in_data is not None:
        in_cons = _constraints(reader, in_data.get("constraints", []), "input_layer")
        gain = reader.get(  # None: the layer's derived default
            in_data, "input_layer", "gain", float, None, lambda v: None if v > 0 else "must be > 0"
        )
        initial = reader.get(in_data, "input_layer", "initial", str, "optimal")
        output_weight = (  # "auto" (the layer's default) or a number >= 0
            "auto"
            if in_data.get("output_weight", "auto") == "auto"
            else reader.get(
                in_data,
                "input_layer",
                "output_weight",
                float,
                0.0,
                lambda v: None if v >= 0 else "must be >= 0",
            )
        )
        rate_limit = in_data.get("rate_limit")  # input units per second: number, list, "f(t)"
        if rate_limit is not None:
            try:
                rate_limit = parse_time_parameter(rate_limit)
                InputTVO(rate_limit=rate_limit).validate_rate_limit(system, t_final)
            except (FlatctlError, TypeError, ValueError) as exc:
                raise reader.fail("input_layer", "rate_limit", str(exc)) from exc
        layers.append(
            InputTVO(
                in_cons,
                barrier=_barrier(reader, in_data, "input_layer", (20.0, 0.5)),
                gain=gain,
                initial=initial,
                output_weight=output_weight,
                scale=_scale(reader, in_data, "input_layer", "scale", system.n_inputs),
                regular_margin=_scale(
                    reader, in_data, "input_layer", "regular_margin", len(system.regular_labels())
                ),
                rate_limit=rate_limit,
                deviation_scale=_deviation_scale(reader, in_data),
            )
        )
    if layers:
        layers[0].law = _law(reader, out_data, in_cons, system.n_inputs, t_final)
    try:
        cascade = Cascade(system, layers)
    except FlatctlError as exc:
        raise ScenarioError(f"{path}: the cascade could not be built: {exc}") from exc
    for layer, section in zip(layers, ("output_layer", "input_layer"), strict=False):
        if isinstance(layer.barrier, ScheduledLogBarrier):
            try:
                layer.barrier.validate(t_final)
            except FlatctlError as exc:
                raise reader.fail(section, "c", str(exc)) from exc
    for c in in_cons:
        try:
            c.validate(t_final)
        except FlatctlError as exc:
            raise reader.fail("input_layer", "constraints", str(exc)) from exc
    nmpc = dict(data.get("nmpc", {}))
    return Scenario(
        name=str(data.get("name", Path(path).stem)),
        description=str(data.get("description", "")),
        system=system,
        cascade=cascade,
        x0=x0,
        t_final=t_final,
        simulation=simulation,
        cost=cost,
        output_constraints=out_cons,
        input_constraints=in_cons,
        nmpc=nmpc,
        path=path,
        data=copy.deepcopy(data),
    )


def load_scenario(path: str | Path) -> Scenario:
    """Read and build a scenario file (see :func:`parse_scenario`).

    Parameters
    ----------
    path : str or pathlib.Path
        A TOML scenario file (e.g. :func:`bundled_scenario`'s).

    Returns
    -------
    Scenario

    Raises
    ------
    ConfigurationError
        No file at ``path``.
    ScenarioError
        A malformed file (as :func:`parse_scenario`), naming the file, line and field.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigurationError(f"no scenario file at {p}")
    return parse_scenario(p.read_text(), str(p))


def bundled_scenarios() -> list[str]:
    """Names of the scenarios shipped with flatctl."""
    return sorted(
        f.name[:-5]
        for f in resources.files("flatctl.scenarios").iterdir()
        if f.name.endswith(".toml")
    )


def bundled_scenario(name: str) -> Path:
    """Path of a bundled scenario (``"wmr_paper"``, ...).

    Parameters
    ----------
    name : str
        The scenario's file name without ``.toml`` (one of :func:`bundled_scenarios`).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ConfigurationError
        No bundled scenario of that name (the message lists the known ones).
    """
    target = resources.files("flatctl.scenarios") / f"{name}.toml"
    if not target.is_file():
        raise ConfigurationError(f"no bundled scenario {name!r}; known: {bundled_scenarios()}")
    return Path(str(target))
