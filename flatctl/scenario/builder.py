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
from ..errors import ConfigurationError, FlatctlError, ScenarioError
from ..layers import AnticipatingBarrier, AntiWindup, DirectionPreserving, InputTVO, OutputTVO
from ..layers.hurwitz import hurwitz_coefficients
from ..model.barrier import LogBarrier, RelaxedLogBarrier, ScheduledLogBarrier
from ..model.cost import Tracking
from ..model.reference import CircleReference, SplineReference
from ..registry import CONSTRAINTS_GROUP, load_constraint, load_system, make_system, plugin_class
from .expressions import parse_time_parameter, time_expression
from .schema import FAMILY_KEYS, SCHEMA, is_time_parameter

__all__ = [
    "FAMILY_KEYS",
    "Scenario",
    "build_scenario",
    "bundled_scenario",
    "bundled_scenarios",
    "load_scenario",
    "parse_scenario",
]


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


def _line_of(text: str, section: str | None, key: str, entry: int = 0) -> int | None:
    """The line of ``key`` in table ``section`` (its ``entry``-th one for an array of tables)."""
    lines = text.splitlines()
    start = 0
    if section:
        pattern = re.compile(rf"^\s*\[\[?\s*{re.escape(section)}(\.[^\]]*)?\s*\]\]?\s*$")
        exact = re.compile(rf"^\s*\[\[?\s*{re.escape(section)}\s*\]\]?\s*$")
        hits = [i for i, line in enumerate(lines) if exact.match(line)]
        hits = hits or [i for i, line in enumerate(lines) if pattern.match(line)]
        if hits:
            start = hits[min(entry, len(hits) - 1)]
    key_re = re.compile(rf"^\s*{re.escape(key)}\s*=")
    for i in range(start, len(lines)):
        if section and i > start and lines[i].lstrip().startswith("["):
            break  # the next table: the key is not written out in this one
        if key_re.match(lines[i]) or (not section and lines[i].strip().startswith(f"[{key}")):
            return i + 1
    return start + 1 if section else None


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


class _Reader:
    """Reads a scenario's tables through :data:`~flatctl.scenario.schema.SCHEMA`: each value
    checked by its key's declaration, each refusal naming the file, line and field."""

    def __init__(self, text: str, path: str) -> None:
        self.text, self.path = text, path
        self.seen: set[tuple[str, str]] = set()

    def fail(self, section: str | None, key: str, message: str, entry: int = 0) -> ScenarioError:
        line = _line_of(self.text, section, key, entry) if self.text else None
        where = f"{self.path}:{line}" if line else self.path
        field_name = f"{section}.{key}" if section else key
        return ScenarioError(f"{where}: field {field_name!r}: {message}")

    def table(self, data: dict, section: str) -> dict:
        """Table ``section`` of the file (``{}`` when absent and optional)."""
        self.seen.add(("", section))
        if section not in data:
            if SCHEMA[section].required:
                raise self.fail(None, section, "is required")
            return {}
        value = data[section]
        if not isinstance(value, dict):
            raise self.fail(None, section, f"must be a table [{section}], got {value!r}")
        return value

    def get(self, data: dict, section: str, key: str) -> Any:
        """The value of ``key`` of ``section`` (``data`` holds that table's keys), or its
        declared default."""
        spec = SCHEMA[section][key]
        self.seen.add((section, key))
        if key not in data:
            if spec.required:
                raise self.fail(section, key, "is required")
            return copy.deepcopy(spec.default)
        value = data[key]
        if isinstance(value, str) and value in spec.literals:
            return value
        also = "".join(f' or "{v}"' for v in spec.literals)
        kind = spec.kind
        if kind == "float":
            if not _is_number(value) or not np.isfinite(value):
                raise self.fail(section, key, f"must be a finite number{also}, got {value!r}")
            value = float(value)
        elif kind == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise self.fail(section, key, f"must be an integer, got {value!r}")
        elif kind == "bool":
            if not isinstance(value, bool):
                raise self.fail(section, key, "must be true or false")
        elif kind == "vector":
            try:
                value = np.asarray(value, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                raise self.fail(section, key, f"must be a list of numbers, got {value!r}") from None
            if not np.all(np.isfinite(value)):
                raise self.fail(section, key, f"must be finite, got {value.tolist()}")
        elif kind in ("str", "label", "expression") and not isinstance(value, str):
            raise self.fail(section, key, f"must be a string, got {value!r}")
        elif kind == "table" and not isinstance(value, dict):
            raise self.fail(section, key, f"must be a table, got {value!r}")
        elif kind == "tables" and not isinstance(value, list):
            raise self.fail(section, key, f"must be an array of tables [[{section}.{key}]]")
        elif kind == "time_parameter":
            try:
                value = parse_time_parameter(value)
            except FlatctlError as exc:
                raise self.fail(section, key, str(exc)) from exc
        if spec.choices and value not in spec.choices:
            raise self.fail(section, key, "must be " + " or ".join(map(repr, spec.choices)))
        if spec.check is not None:
            problem = spec.check(value)
            if problem:
                raise self.fail(section, key, problem + also)
        return value

    def unread(self, data: dict) -> list[tuple[str, str]]:
        """Keys present in ``data`` that were not read (and so would be silently ignored)."""
        out = []
        for name, value in data.items():
            if name in SCHEMA[""]:
                if ("", name) not in self.seen:
                    out.append(("", name))
            elif not SCHEMA[name].handed_to and isinstance(value, dict):
                out += [(name, k) for k in value if (name, k) not in self.seen]
        return out


def _check_names(reader: _Reader, data: dict) -> None:
    """Refuse a table or key the schema does not declare."""
    tables = [t for t in SCHEMA if t]
    for key, value in data.items():
        if key in SCHEMA[""]:
            continue
        if key not in SCHEMA:
            known = sorted([*SCHEMA[""].names(), *tables])
            raise reader.fail(None, key, f"unknown section; known: {known}")
        if isinstance(value, dict):
            for sub in value:
                if sub not in SCHEMA[key]:
                    known = sorted(SCHEMA[key].names())
                    raise reader.fail(key, sub, f"unknown field; known: {known}")


_BARRIER_KEYS = ("c", "c0", "rate", "c_max", "reach", "barrier", "delta", "degree", "tolerance")
_SCHEDULE_CLASH = ("c0", "rate", "c_max", "barrier", "delta", "degree", "tolerance")
_RELAXED_ONLY = ("delta", "degree", "tolerance")


def _barrier(reader: _Reader, data: dict, section: str) -> LogBarrier | None:
    """The section's barrier; None (the layer's derived default) when it sets no barrier key.
    The declared defaults fill ``c0`` and ``rate`` of a barrier given in part."""
    if not any(key in data for key in _BARRIER_KEYS):
        for key in _BARRIER_KEYS:
            reader.get(data, section, key)  # read (absent): the layer derives its barrier
        return None
    reach = reader.get(data, section, "reach")
    if "c" in data:  # a schedule c(t) of the user's, e.g. "20 + 380 / (1 + exp(-6 (t - 4.5)))"
        clash = [k for k in _SCHEDULE_CLASH if k in data]
        if clash:
            raise reader.fail(section, "c", f"give either c or {', '.join(clash)}, not both")
        text = reader.get(data, section, "c")
        try:
            return ScheduledLogBarrier(time_expression(text), label=repr(text), reach=reach)
        except FlatctlError as exc:
            raise reader.fail(section, "c", str(exc)) from exc
    c0 = reader.get(data, section, "c0")
    rate = reader.get(data, section, "rate")
    c_max = reader.get(data, section, "c_max")
    kind = reader.get(data, section, "barrier")
    if kind == "relaxed":
        if reach is not None:
            raise reader.fail(section, "reach", "is for the log barrier, not the relaxed one")
        delta, degree, tolerance = (reader.get(data, section, k) for k in _RELAXED_ONLY)
        return RelaxedLogBarrier(
            c0, rate, delta=delta, degree=degree, c_max=c_max, tolerance=tolerance
        )
    foreign = [k for k in _RELAXED_ONLY if k in data]
    if foreign:
        raise reader.fail(
            section, foreign[0], 'is for the relaxed barrier (barrier = "relaxed"), not the log one'
        )
    return LogBarrier(c0, rate, c_max=c_max, reach=reach)


def _constraints(reader: _Reader, table: dict, section: str, system: Any) -> list[Any]:
    items = reader.get(table, section, "constraints")
    where = f"{section}.constraints"
    out = []
    for entry, item in enumerate(items or []):
        if not isinstance(item, dict) or "type" not in item:
            raise reader.fail(
                where,
                "type",
                "each constraint needs a 'type' (a registered constraint name)",
                entry,
            )
        name = item["type"]
        try:
            cls = plugin_class(CONSTRAINTS_GROUP, name)
        except FlatctlError as exc:
            raise reader.fail(where, "type", f"{name}: {exc}", entry) from exc
        params = {}
        for key, value in item.items():
            if key == "type":
                continue
            if not is_time_parameter(cls, key):  # a label (state = "v"), an index, a matrix
                params[key] = value
                continue
            try:
                params[key] = parse_time_parameter(value)
            except FlatctlError as exc:
                raise reader.fail(where, key, f"{name}: {exc}", entry) from exc
        try:
            constraint = load_constraint(name, **params)
        except FlatctlError as exc:
            raise reader.fail(where, "type", f"{name}: {exc}", entry) from exc
        try:
            constraint.bind(system)  # its labels resolve against the plant (the layers bind again)
        except FlatctlError as exc:
            labels = [k for k, v in params.items() if isinstance(v, str) and repr(v) in str(exc)]
            raise reader.fail(where, labels[0] if labels else "type", str(exc), entry) from exc
        out.append(constraint)
    return out


def _scale(reader: _Reader, table: dict[str, Any], section: str, key: str, size: int) -> Any:
    """A per-entry positive size: absent -> ``"auto"`` (the plug-in's), ``false`` -> None, a
    number or a list of ``size`` numbers."""
    reader.get(table, section, key)
    if key not in table:
        return "auto"
    value = table[key]
    if value is False:
        return None
    values = np.asarray(value if isinstance(value, list) else [value], dtype=object)
    ok = all(_is_number(v) and v > 0 for v in values)
    if not ok or values.size not in (1, size):
        raise reader.fail(
            section,
            key,
            f"must be false, a positive number or {size} positive numbers, got {value!r}",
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
    kind = reader.get(ref_data, "reference", "type")
    other = {k.name for k in SCHEMA["reference"].keys if k.variant not in ("", kind)}
    foreign = sorted(other & set(ref_data))
    if foreign:
        raise reader.fail("reference", foreign[0], f"is not a field of a {kind} reference")
    if kind == "circle":
        center, radius, rate, phase = (
            reader.get(ref_data, "reference", k) for k in ("center", "radius", "rate", "phase")
        )
        try:
            return CircleReference(center, radius, rate, phase)
        except FlatctlError as exc:
            raise reader.fail("reference", "center", str(exc)) from exc
    times = reader.get(ref_data, "reference", "times")
    points = reader.get(ref_data, "reference", "points")
    degree = reader.get(ref_data, "reference", "degree")
    if degree is None:  # enough derivatives for the flat law of the system's order
        degree = 3 if system.order <= 2 else 5
    try:
        return SplineReference(times, np.asarray(points, dtype=float), degree=degree)
    except (FlatctlError, TypeError, ValueError) as exc:
        raise reader.fail("reference", "points", str(exc)) from exc


def _system(reader: _Reader, data: dict, folder: Path | None) -> Any:
    table = reader.table(data, "system")
    name, spec = reader.get(table, "system", "name"), reader.get(table, "system", "class")
    params = reader.get(table, "system", "params") or {}
    if (name is None) == (spec is None):
        raise reader.fail(
            "system",
            "name" if name is not None else "class",
            "give either name or class"
            + (", not both" if name is not None else " (a registered name or 'module:Class')"),
        )
    try:
        if name is not None:
            return load_system(name, **params)
        return make_system(spec, folders=[folder] if folder else [], **params)
    except FlatctlError as exc:
        raise reader.fail("system", "name" if name is not None else "class", str(exc)) from exc


def _simulation(reader: _Reader, data: dict) -> tuple[float, dict[str, Any]]:
    sim = reader.table(data, "simulation")
    t_final = reader.get(sim, "simulation", "t_final")
    keys = [k for k in SCHEMA["simulation"].names() if k != "t_final"]
    return t_final, {k: reader.get(sim, "simulation", k) for k in keys}


def _output_layer(reader: _Reader, data: dict, system: Any, cost: Tracking) -> Any:
    table = reader.table(data, "output_layer")
    constraints = _constraints(reader, table, "output_layer", system)
    poles = reader.get(table, "output_layer", "poles")
    coefficients = reader.get(table, "output_layer", "coefficients")
    poles = None if poles is None else table["poles"]  # as written: the layer checks them
    coefficients = None if coefficients is None else table["coefficients"]
    if poles is not None or coefficients is not None:
        key = "poles" if poles is not None else "coefficients"
        try:
            hurwitz_coefficients(system.order, poles, coefficients)
        except (FlatctlError, TypeError, ValueError) as exc:
            raise reader.fail("output_layer", key, str(exc)) from exc
    barrier = _barrier(reader, table, "output_layer")  # names its own field
    scale = _scale(reader, table, "output_layer", "scale", system.n_inputs)
    try:
        layer = OutputTVO(
            cost, constraints, barrier=barrier, poles=poles, coefficients=coefficients, scale=scale
        )
    except FlatctlError as exc:
        raise reader.fail("output_layer", "poles", str(exc)) from exc
    return layer, constraints


LAW_KEYS = ("law", "beta", "horizon", "offset", "eps", "offset_gain")


def _law(reader: _Reader, table: dict, in_cons: list[Any], m: int, t_final: float) -> Any:
    """``[output_layer]``'s ``law`` and its keys: an :class:`AnticipatingBarrier` or ``None``.

    Its input limits are the input layer's box: the smallest ``|bound|`` per input over the run.
    """
    section = "output_layer"
    kind = reader.get(table, section, "law")
    if kind == "none":
        given = [k for k in LAW_KEYS[1:] if k in table]
        if given:
            raise reader.fail(section, given[0], 'needs law = "anticipating"')
        return None
    offset = reader.get(table, section, "offset")
    limits = None
    boxes = [box for box in (c.bounds() for c in in_cons) if box is not None]
    if boxes:
        times = np.linspace(0.0, t_final, 21)
        bounds = [
            np.abs(np.vstack([np.reshape(side.numeric(t), -1) for t in times for side in box]))
            for box in boxes
        ]
        if all(b.shape[1] == m for b in bounds):
            limits = np.min(np.vstack(bounds), axis=0)
    params = {
        "beta": reader.get(table, section, "beta"),
        "horizon": reader.get(table, section, "horizon"),
        "offset": None if offset == "none" else offset,
        "eps": reader.get(table, section, "eps"),
        "gain": reader.get(table, section, "offset_gain"),
        "input_limits": limits,
    }
    try:
        return AnticipatingBarrier(**params)
    except FlatctlError as exc:
        raise reader.fail(section, "law", str(exc)) from exc


WINDUP_KEYS = (
    "anti_windup",
    "windup_floor",
    "windup_recovery",
    "windup_tolerance",
    "windup_directions",
    "windup_start",
)


def _anti_windup(reader: _Reader, table: dict) -> Any:
    """``[output_layer]``'s ``anti_windup`` and its keys: an :class:`AntiWindup` or ``None``."""
    section = "output_layer"
    if not reader.get(table, section, "anti_windup"):
        given = [k for k in WINDUP_KEYS[1:] if k in table]
        if given:
            raise reader.fail(section, given[0], "needs anti_windup = true")
        return None
    try:
        return AntiWindup(
            floor=reader.get(table, section, "windup_floor"),
            recovery=reader.get(table, section, "windup_recovery"),
            tolerance=reader.get(table, section, "windup_tolerance"),
            directions=reader.get(table, section, "windup_directions"),
            start=reader.get(table, section, "windup_start"),
        )
    except FlatctlError as exc:
        raise reader.fail(section, "anti_windup", str(exc)) from exc


PRESERVE_KEYS = ("preserve", "preserve_onset", "preserve_width", "preserve_reach")


def _preserve(reader: _Reader, table: dict) -> Any:
    """``[output_layer]``'s ``preserve`` and its keys: a :class:`DirectionPreserving` or ``None``
    (its box is the input layer's, read at build)."""
    section = "output_layer"
    if not reader.get(table, section, "preserve"):
        given = [k for k in PRESERVE_KEYS[1:] if k in table]
        if given:
            raise reader.fail(section, given[0], "needs preserve = true")
        return None
    try:
        return DirectionPreserving(
            onset=reader.get(table, section, "preserve_onset"),
            width=reader.get(table, section, "preserve_width"),
            reach=reader.get(table, section, "preserve_reach"),
        )
    except FlatctlError as exc:
        raise reader.fail(section, "preserve", str(exc)) from exc


def _input_layer(reader: _Reader, data: dict, system: Any, t_final: float) -> Any:
    table = reader.table(data, "input_layer")
    constraints = _constraints(reader, table, "input_layer", system)
    rate_limit = reader.get(table, "input_layer", "rate_limit")  # number, list or f(t)
    if rate_limit is not None:
        try:
            InputTVO(rate_limit=rate_limit).validate_rate_limit(system, t_final)
        except (FlatctlError, TypeError, ValueError) as exc:
            raise reader.fail("input_layer", "rate_limit", str(exc)) from exc
    n_regular = len(system.regular_labels())
    layer = InputTVO(
        constraints,
        barrier=_barrier(reader, table, "input_layer"),
        gain=reader.get(table, "input_layer", "gain"),
        initial=reader.get(table, "input_layer", "initial"),
        output_weight=reader.get(table, "input_layer", "output_weight"),
        scale=_scale(reader, table, "input_layer", "scale", system.n_inputs),
        regular_margin=_scale(reader, table, "input_layer", "regular_margin", n_regular),
        rate_limit=rate_limit,
        deviation_scale=reader.get(table, "input_layer", "deviation_scale"),
        receding_band=reader.get(table, "input_layer", "receding_band"),
        regular_braking=reader.get(table, "input_layer", "regular_braking"),
    )
    return layer, constraints


def build_scenario(data: dict[str, Any], path: str = "<scenario>", *, text: str = "") -> Scenario:
    """Build a :class:`Scenario` from the parsed tables of a scenario file.

    The one scenario-to-objects builder: ``flatctl run``, ``compare``, ``bench`` and the
    scenario families all build through it, so a field of a scenario file means the same
    everywhere. Every table and key is read through its declaration in
    :data:`flatctl.scenario.schema.SCHEMA` (type, default, check).

    Parameters
    ----------
    data : dict
        The tables, as ``tomllib`` gives them (see ``scenarios/*.toml``).
    path : str
        Where the data came from, for messages; its folder is searched first for the module
        of a ``[system] class``.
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
    if "fleet" in data:  # a fleet of robots swapping places (flatctl/scenario/fleet.py)
        from .fleet import build_fleet_scenario

        return build_fleet_scenario(data, path, text)
    return _build(_Reader(text, path), data)


def _build(reader: _Reader, data: dict[str, Any]) -> Scenario:
    path = reader.path
    _check_names(reader, data)
    name = str(reader.get(data, "", "name") or Path(path).stem)
    description = reader.get(data, "", "description")
    folder = Path(path).parent if path and not path.startswith("<") else None
    system = _system(reader, data, folder)
    x0 = reader.get(reader.table(data, "initial"), "initial", "state")
    if x0.size != system.n_states:
        raise reader.fail(
            "initial", "state", f"needs {system.n_states} entries {system.states}, got {x0.size}"
        )
    t_final, simulation = _simulation(reader, data)
    reference = _reference(reader, reader.table(data, "reference"), system)
    weight = reader.get(reader.table(data, "cost"), "cost", "weight")
    try:
        cost = Tracking(reference, weight=weight)
    except FlatctlError as exc:
        raise reader.fail("cost", "weight", str(exc)) from exc
    out_layer, out_cons = _output_layer(reader, data, system, cost)
    layers: list[Any] = [out_layer]
    in_cons: list[Any] = []
    if "input_layer" in data:
        in_layer, in_cons = _input_layer(reader, data, system, t_final)
        layers.append(in_layer)
    out_layer.law = _law(
        reader, reader.table(data, "output_layer"), in_cons, system.n_inputs, t_final
    )
    out_layer.anti_windup = _anti_windup(reader, reader.table(data, "output_layer"))
    out_layer.preserve = _preserve(reader, reader.table(data, "output_layer"))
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
    reader.table(data, "nmpc")
    reader.table(data, "family")
    unread = reader.unread(data)
    if unread:  # a declared key this builder forgot would otherwise be silently ignored
        section, key = unread[0]
        raise reader.fail(section or None, key, "is declared but not read (a flatctl bug)")
    return Scenario(
        name=name,
        description=description,
        system=system,
        cascade=cascade,
        x0=x0,
        t_final=t_final,
        simulation=simulation,
        cost=cost,
        output_constraints=out_cons,
        input_constraints=in_cons,
        nmpc=dict(data.get("nmpc", {})),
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
