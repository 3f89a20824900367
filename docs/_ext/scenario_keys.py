"""The scenario file reference, checked against the parser (``flatctl.scenario.builder``).

Three sources, merged by :func:`documented_reference`:

- what the parser accepts: its whitelist of sections and keys, and every key it actually reads
  while parsing the bundled scenarios and a few variants (:func:`parser_reads` wraps the parsed
  TOML in dictionaries that record each lookup, and records the type and default of every
  ``_Reader.get`` call);
- the ``[nmpc]`` keys' defaults and meanings from :class:`flatctl.baselines.NMPC`'s signature and
  docstring (the parser hands that table to it unchanged);
- :data:`MEANINGS` below: the unit and meaning of each key, written by hand.

A key the parser accepts without an entry in :data:`MEANINGS`, or an entry for a key the parser
does not accept, raises :class:`ReferenceDrift`, which stops the docs build (and fails
``tests/test_docs.py``).
"""

from __future__ import annotations

import copy
import inspect
import re
import tomllib
from dataclasses import dataclass
from typing import Any
from unittest import mock

from flatctl.scenario import builder as scenario_module
from flatctl.scenario.builder import bundled_scenario, bundled_scenarios


class ReferenceDrift(RuntimeError):
    """The reference and the parser disagree on the keys a scenario file may hold."""


# section -> (title, blurb); section "" is the top level. The order is the page's.
SECTIONS: dict[str, tuple[str, str]] = {
    "": ("Keys outside any table.", ""),
    "system": ("The plant: a registered system plug-in (``flatctl list``).", ""),
    "initial": ("The start.", ""),
    "simulation": (
        "How :func:`flatctl.simulate` integrates the run (its keyword arguments).",
        "",
    ),
    "reference": (
        "The reference of the flat output: a spline through points (:class:`flatctl.SplineReference`, "
        "held at its end value after the last time) or a circle (:class:`flatctl.CircleReference`).",
        "``times``, ``points``, ``degree`` belong to a spline, ``center``, ``radius``, ``rate``, "
        "``phase`` to a circle; a key of the other kind is refused.",
    ),
    "cost": (
        "The tracking cost ``f0 = (y - r(t))^T W (y - r(t))`` (:class:`flatctl.Tracking`).",
        "",
    ),
    "output_layer": (
        "The output layer (:class:`flatctl.OutputTVO`; :doc:`/theory`, M1, M3, M5-M8).",
        "The barrier is either a schedule ``c`` of your own (:class:`flatctl.ScheduledLogBarrier`) "
        "or ``c0``, ``rate``, ``c_max`` (:class:`flatctl.LogBarrier`, or "
        ':class:`flatctl.RelaxedLogBarrier` with ``barrier = "relaxed"``): giving ``c`` with '
        "any of ``c0``, ``rate``, ``c_max``, ``barrier``, ``delta``, ``degree``, ``tolerance`` is "
        "refused. ``poles`` or ``coefficients`` fix the target system (one of the two; neither: "
        "the layer's default). Constraints are ``[[output_layer.constraints]]`` entries on the "
        "flat output (see below).",
    ),
    "input_layer": (
        "The input layer (:class:`flatctl.InputTVO`; :doc:`/theory`, M2, M9, M10). Optional: "
        "without it the nominal input is applied.",
        "Barrier keys as in ``[output_layer]``. Constraints are ``[[input_layer.constraints]]`` "
        "entries on the applied input (see below).",
    ),
    "family": (
        "How the draws of a scenario family differ from the scenario "
        "(``flatctl compare --family N``; :mod:`flatctl.studies.family`). Every key is optional.",
        "A draw is a function of the scenario, the seed and its index only "
        "(``numpy.random.default_rng([seed, index])``); a draw whose start is not strictly inside "
        "its output constraints is drawn again (at most 100 times).",
    ),
    "nmpc": (
        "The NMPC baseline of ``flatctl compare`` and ``flatctl bench`` "
        "(:class:`flatctl.baselines.NMPC`; its keyword arguments).",
        "",
    ),
}

# (section, key) -> (type, unit, meaning); type "" takes the parser's recorded type.
MEANINGS: dict[tuple[str, str], tuple[str, str, str]] = {
    ("", "name"): (
        "str",
        "",
        "Scenario name, in reports and figure file names (default: the file's stem).",
    ),
    ("", "description"): ("str", "", "One line shown by ``flatctl list``."),
    ("system", "name"): ("", "", "Registered system name (``wmr``, ``planar_quadrotor``, ...)."),
    ("system", "params"): ("table", "", "Keyword arguments of the system's class (below)."),
    ("initial", "state"): (
        "",
        "the system's",
        "Plant state ``x(0)``, one entry per state label of the system, in its order.",
    ),
    ("simulation", "t_final"): (
        "",
        "s",
        "Run length; must be a whole number of output steps ``dt``.",
    ),
    ("simulation", "method"): (
        "",
        "",
        '``"cvodes"`` (adaptive, the default) or ``"rk4"`` (fixed step ``dt``, halved where a step '
        "would cross a strict guard: :func:`flatctl.engine.rk4.rk4_step`).",
    ),
    ("simulation", "dt"): (
        "",
        "s",
        "Output grid spacing; for ``rk4`` also the step. Unset: :func:`flatctl.simulate`'s default.",
    ),
    ("simulation", "rtol"): ("", "", "CVODES relative tolerance."),
    ("simulation", "atol"): ("", "", "CVODES absolute tolerance."),
    ("simulation", "max_num_steps"): (
        "",
        "",
        "CVODES' limit on internal steps between two output samples.",
    ),
    ("simulation", "jit"): (
        "bool",
        "",
        "Compile the closed loop to C with the system compiler (seconds once, faster runs).",
    ),
    ("simulation", "multistep"): (
        "",
        "",
        'CVODES\' multistep family: ``"bdf"`` (the default, for stiff problems) or ``"adams"`` '
        "(fewer steps where they are set by accuracy).",
    ),
    ("reference", "type"): ("", "", '``"spline"`` or ``"circle"``.'),
    ("reference", "center"): ("", "the flat output's", "Circle: centre ``c``, shape ``(2,)``."),
    ("reference", "radius"): ("", "the flat output's", "Circle: radius ``R > 0``."),
    ("reference", "rate"): (
        "",
        "rad/s",
        "Circle: angular rate ``w``; the speed along the circle is ``R |w|``.",
    ),
    ("reference", "phase"): ("", "rad", "Circle: angle at ``t = 0``."),
    ("reference", "times"): ("", "s", "Spline: knot times, increasing."),
    ("reference", "points"): (
        "list of lists of float",
        "the flat output's",
        "Spline: one point of the flat output per knot time, shape ``(len(times), m)``.",
    ),
    ("reference", "degree"): (
        "",
        "",
        "Spline: its degree; must give the ``k`` time derivatives the flat law needs (3 for ``k <= 2``, 5 for ``k = 4``).",
    ),
    ("cost", "weight"): (
        "float or list",
        "",
        "Tracking weight ``W``: a number, a diagonal ``(m,)`` or a matrix ``(m, m)``, positive definite.",
    ),
    ("output_layer", "c"): (
        "",
        "",
        "Penalty schedule ``c(t) > 0``, an expression of ``t`` (checked positive over the run).",
    ),
    ("output_layer", "c0"): ("", "", "Initial penalty ``c(0)`` of ``c(t) = c0 e^{rate t}`` (M3)."),
    ("output_layer", "rate"): ("", "1/s", "Growth rate of the penalty."),
    ("output_layer", "c_max"): (
        "",
        "",
        "Cap on the penalty (bounds the stiffness); unset: no cap.",
    ),
    ("output_layer", "barrier"): (
        "",
        "",
        '``"log"`` (exact, strict) or ``"relaxed"`` (finite below ``delta``; :doc:`/relaxed_barrier`).',
    ),
    ("output_layer", "delta"): (
        "",
        "units of f",
        "Relaxed barrier: the slack below which ``-log`` is replaced by its Taylor polynomial.",
    ),
    ("output_layer", "degree"): (
        "",
        "",
        "Relaxed barrier: even degree of that polynomial, at least ``k + 2``.",
    ),
    ("output_layer", "tolerance"): (
        "",
        "units of f",
        "Relaxed barrier: the largest constraint value accepted before the run raises (unset: ``10 delta``).",
    ),
    ("output_layer", "reach"): (
        "",
        "units of f",
        "Log barrier ``-log(l (1 - e^{-s/l}))``: the pull of a constraint fades beyond slack ``l``.",
    ),
    ("output_layer", "poles"): (
        "list of float",
        "1/s",
        "Real poles of the target system, ``k`` of them, all negative; e.g. ``[-6.0, -6.0]`` (complex poles: give ``coefficients``).",
    ),
    ("output_layer", "coefficients"): (
        "list of float",
        "",
        "Target polynomial ``s^k + a_{k-1} s^{k-1} + ... + a_0`` as ``[a_0, ..., a_{k-1}]`` (Hurwitz).",
    ),
    ("output_layer", "constraints"): (
        "array of tables",
        "",
        "Constraints ``f(y, t) <= 0`` on the flat output (below).",
    ),
    ("output_layer", "scale"): (
        "false, float or list of float",
        "the flat output's",
        "Characteristic size ``L`` of each output: ``f0`` is divided by ``L^2`` (geometric mean), so one tuning serves any units (:doc:`/tutorials/tuning`); ``false``: 1.",
    ),
    ("output_layer", "law"): (
        "",
        "",
        '``"none"`` (the time-only barrier of M1) or ``"anticipating"``: the stateful :class:`~flatctl.layers.laws.AnticipatingBarrier` (theory M11–M13), its input limits from the input layer\'s box.',
    ),
    ("output_layer", "beta"): (
        "",
        "",
        "Anticipating law: weight of the anticipation term ``beta h(d / s)`` (M12).",
    ),
    ("output_layer", "horizon"): (
        "",
        "",
        "Anticipating law: multiplier of the plug-in's reversal time in the closing distance ``d``.",
    ),
    ("output_layer", "offset"): (
        "",
        "",
        'Anticipating law: offset removal after the meeting, ``"none"``, ``"dual"`` or ``"sharpness"`` (M13).',
    ),
    ("output_layer", "eps"): (
        "",
        "",
        "Anticipating law with an offset removal: the fraction of the barrier's push left at rest.",
    ),
    ("output_layer", "offset_gain"): (
        "",
        "1/s",
        "Anticipating law with an offset removal: the rate at which its state follows its target.",
    ),
    ("input_layer", "scale"): (
        "false, float or list of float",
        "the input's",
        "Characteristic size of each input: the deviation weight is divided by ``L_i L_j``; ``false``: 1.",
    ),
    ("input_layer", "regular_margin"): (
        "false, float or list of float",
        "the regular quantities'",
        "Regularity guard: keep each ``regular(x)`` quantity of the plant at least this far from 0 (:doc:`/tutorials/new_robot`); ``false``: no guard.",
    ),
    ("input_layer", "c"): ("", "", "Penalty schedule ``c_u(t) > 0``, an expression of ``t``."),
    ("input_layer", "c0"): ("", "", "Initial penalty ``c_u(0)``."),
    ("input_layer", "rate"): ("", "1/s", "Growth rate of the penalty."),
    ("input_layer", "c_max"): ("", "", "Cap on the penalty; unset: no cap."),
    ("input_layer", "barrier"): ("", "", '``"log"`` or ``"relaxed"``.'),
    ("input_layer", "delta"): (
        "",
        "units of l",
        "Relaxed barrier: slack below which the barrier is polynomial.",
    ),
    ("input_layer", "degree"): ("", "", "Relaxed barrier: even degree of the polynomial."),
    ("input_layer", "tolerance"): (
        "",
        "units of l",
        "Relaxed barrier: largest constraint value accepted (unset: ``10 delta``).",
    ),
    ("input_layer", "reach"): (
        "",
        "units of l",
        "Log barrier with a reach (as in ``[output_layer]``).",
    ),
    ("input_layer", "gain"): (
        "",
        "1/s",
        "Rate ``b`` of ``sigmadot = -b sigma`` (M9); several times the output layer's poles "
        "(unset: 4 times the fastest target pole's magnitude, :doc:`/tuning`, Defaults).",
    ),
    ("input_layer", "initial"): (
        "",
        "",
        '``ub(0)``: ``"optimal"`` (the minimiser of the surrogate at ``t = 0``) or ``"projected"`` (the nominal input moved strictly inside).',
    ),
    ("input_layer", "output_weight"): (
        "",
        "",
        '``beta`` of the deviation weight ``I + beta J^T Bhat J`` from the output layer\'s barrier curvature (:doc:`/tuning`); ``"auto"``: ``beta = 1`` while the request saturates, 0 while it is inside its limits (:doc:`/saturation`).',
    ),
    ("input_layer", "rate_limit"): (
        "float, list of float or expression of t",
        "input units/s",
        "Keep ``|d ub/dt| < r(t)`` per input by a smooth limiter of the rate (:doc:`/saturation`); unset: no limit.",
    ),
    ("input_layer", "deviation_scale"): (
        'float or ``"box"``',
        "input units",
        "``delta`` of a pseudo-Huber deviation from the nominal input (a runaway request pulls "
        '``ub`` with a bounded force); ``"box"``: the narrowest box width (:doc:`/saturation`).',
    ),
    ("input_layer", "constraints"): (
        "array of tables",
        "",
        "Constraints ``l(u, t[, x]) <= 0`` on the applied input (below).",
    ),
}


# Defaults of keys the parser reads without ``_Reader.get`` (so they are not recorded).
DEFAULTS: dict[tuple[str, str], str] = {
    ("", "name"): "the file's stem",
    ("", "description"): "``''``",
    ("system", "params"): "``{}``",
    ("reference", "points"): "required",
    ("cost", "weight"): "``1.0``",
    ("output_layer", "poles"): "``k`` poles at ``-4 omega_r``, the reference's bandwidth "
    "(:doc:`/tuning`, Defaults)",
    ("output_layer", "coefficients"): "unset",
    ("output_layer", "constraints"): "none",
    ("input_layer", "constraints"): "none",
    ("output_layer", "c"): "unset (then ``c0``, ``rate``, ``c_max``)",
    ("output_layer", "scale"): "the plug-in's ``output_scale`` (none: 1)",
    ("input_layer", "scale"): "the plug-in's ``input_scale`` (none: the box half-widths with "
    "the default barrier, else 1)",
    ("input_layer", "regular_margin"): "the plug-in's ``regular_margin`` (none: no guard)",
    ("input_layer", "c"): "unset (then ``c0``, ``rate``, ``c_max``)",
    ("input_layer", "output_weight"): '``"auto"``',
    ("input_layer", "rate_limit"): "unset (no limit)",
    ("input_layer", "deviation_scale"): "unset (quadratic)",
}


@dataclass
class Row:
    """One key of the reference."""

    key: str
    type: str
    default: str
    unit: str
    meaning: str


class _Recording(dict):
    """A dict that records each key looked up in it (``in``, ``[]``, ``get``)."""

    def __init__(self, data: dict, path: str, log: set[tuple[str, str]]) -> None:
        super().__init__(data)
        self._path, self._log = path, log

    def __contains__(self, key: object) -> bool:
        self._log.add((self._path, str(key)))
        return super().__contains__(key)

    def __getitem__(self, key: str) -> Any:
        self._log.add((self._path, key))
        return super().__getitem__(key)

    def get(self, key: str, default: Any = None) -> Any:
        self._log.add((self._path, key))
        return super().get(key, default)


def _wrap(data: dict, log: set[tuple[str, str]]) -> _Recording:
    top = {
        key: _Recording(value, key, log) if isinstance(value, dict) else value
        for key, value in data.items()
    }
    return _Recording(top, "", log)


def _variants() -> list[dict]:
    """The bundled scenarios and variants that take the parser's other branches."""
    base = [tomllib.loads(bundled_scenario(n).read_text()) for n in bundled_scenarios()]
    wmr = tomllib.loads(bundled_scenario("wmr_paper").read_text())
    relaxed = copy.deepcopy(wmr)
    relaxed["output_layer"] = {
        "c0": 2.0,
        "rate": 0.5,
        "c_max": 50.0,
        "barrier": "relaxed",
        "delta": 0.05,
        "degree": 4,
        "tolerance": 0.5,
        "poles": [-4.0, -4.0],
        "constraints": wmr["output_layer"]["constraints"],
    }
    relaxed["input_layer"].update(
        {"barrier": "relaxed", "delta": 0.01, "degree": 4, "tolerance": 0.1, "initial": "projected"}
    )
    relaxed["simulation"].update({"method": "rk4", "dt": 0.01, "max_num_steps": 1000})
    reach = copy.deepcopy(wmr)
    reach["input_layer"] = {
        "c": "20 + t",
        "reach": 0.5,
        "gain": 40.0,
        "constraints": wmr["input_layer"]["constraints"],
    }
    circle = copy.deepcopy(wmr)
    circle["reference"] = {
        "type": "circle",
        "center": [0.0, -1.0],
        "radius": 2.0,
        "rate": 0.5,
        "phase": -1.5708,
    }
    law = copy.deepcopy(wmr)
    law["output_layer"].update({"law": "anticipating", "offset": "dual", "eps": 0.1})
    return [*base, relaxed, reach, circle, law]


def parser_reads() -> tuple[set[tuple[str, str]], dict[tuple[str, str], set[tuple[str, str]]]]:
    """Parse every variant with recording dictionaries.

    Returns
    -------
    reads : set of (section, key)
        Every key the parser looked up.
    typed : dict (section, key) -> set of (type, default)
        The type and default of each ``_Reader.get`` call.
    """
    reads: set[tuple[str, str]] = set()
    typed: dict[tuple[str, str], set[tuple[str, str]]] = {}
    original_get = scenario_module._Reader.get
    kinds = {float: "float", int: "int", str: "str", "vector": "list of float", None: "any"}

    def recording_get(self, data, section, key, kind=None, default=..., check=None):
        if default is ...:
            shown = "required"
        elif default is None:
            shown = "unset"
        else:
            shown = f"``{default!r}``"
        typed.setdefault((section, key), set()).add((kinds.get(kind, str(kind)), shown))
        return original_get(self, data, section, key, kind, default, check)

    for data in _variants():
        with (
            mock.patch.object(scenario_module._Reader, "get", recording_get),
            mock.patch.object(
                scenario_module.tomllib, "loads", lambda _text, d=data: _wrap(d, reads)
            ),
        ):
            scenario_module.parse_scenario("", "<variant>")
    return reads, typed


def accepted_keys() -> set[tuple[str, str]]:
    """Every ``(section, key)`` the parser accepts: its whitelist and every key it reads."""
    sections = scenario_module._SECTIONS
    keys = {("", name) for name, allowed in sections.items() if allowed is None}
    keys |= {(name, key) for name, allowed in sections.items() if allowed for key in allowed}
    reads, _ = parser_reads()
    tables = {name for name, allowed in sections.items() if allowed is not None}
    keys |= {(s, k) for s, k in reads if s in tables or (s == "" and k not in tables)}
    return keys


def _family_rows() -> dict[str, tuple[str, str, str]]:
    """``key -> (type, default, meaning)`` from :mod:`flatctl.studies.family`'s docstring, whose
    definition list documents every key of ``FAMILY_KEYS`` (a key missing there is drift)."""
    from flatctl.studies import family

    out = {}
    entries = re.findall(r"^``(\w+) = ([^`]+)``\n((?:    .+\n?)+)", family.__doc__ or "", re.M)
    for key, example, text in entries:
        kind = (
            "table"
            if example.startswith("{")
            else "[low, high]"
            if example.startswith("[")
            else "float"
        )
        out[key] = (kind, "unset (no change)", " ".join(text.split()))
    return out


def _nmpc_rows() -> dict[str, tuple[str, str, str]]:
    from numpydoc.docscrape import ClassDoc

    from flatctl.baselines import NMPC

    docs = {}
    for p in ClassDoc(NMPC, config={"show_class_members": False})["Parameters"]:
        for name in p.name.split(","):
            docs[name.strip()] = (p.type, " ".join(p.desc))
    out = {}
    for p in inspect.signature(NMPC.__init__).parameters.values():
        if p.name in docs:
            default = "required" if p.default is p.empty else f"``{p.default!r}``"
            out[p.name] = (docs[p.name][0], default, docs[p.name][1])
    return out


def documented_reference() -> list[tuple[str, str, str, list[Row]]]:
    """``[(section, title, blurb, rows)]`` for the page, checked against the parser."""
    accepted = accepted_keys()
    nmpc = _nmpc_rows()
    family = _family_rows()
    # Every NMPC keyword could be read from [nmpc]; only those the parser accepts are listed.
    described = (
        set(MEANINGS)
        | {("nmpc", k) for k in nmpc if ("nmpc", k) in accepted}
        | {("family", k) for k in family}
    )
    missing = sorted(accepted - described - {("nmpc", k) for k in nmpc})
    stale = sorted(described - accepted)
    unknown_sections = sorted({s for s, _ in accepted} - set(SECTIONS))
    if missing or unknown_sections:
        raise ReferenceDrift(
            "the scenario parser accepts keys the reference does not describe: "
            f"{missing or unknown_sections}; add them to docs/_ext/scenario_keys.py"
        )
    if stale:
        raise ReferenceDrift(
            f"the reference describes keys the scenario parser does not accept: {stale}"
        )
    _, typed = parser_reads()
    out = []
    for section, (title, blurb) in SECTIONS.items():
        rows = []
        for s, key in sorted(k for k in accepted if k[0] == section):
            if section in ("nmpc", "family"):
                kind, default, meaning = (nmpc if section == "nmpc" else family)[key]
                rows.append(Row(key, kind, default, "", meaning))
                continue
            kind, unit, meaning = MEANINGS[(s, key)]
            seen = typed.get((s, key), set())
            recorded_kinds = sorted({k for k, _ in seen})
            defaults = sorted({d for _, d in seen})
            if not kind:
                kind = " or ".join(recorded_kinds) or "any"
            if (s, key) in DEFAULTS:
                default = DEFAULTS[(s, key)]
            elif len(defaults) == 1:
                default = defaults[0]
            elif defaults:
                default = " or ".join(defaults) + " (depends on the system)"
            else:
                default = "unset"
            rows.append(Row(key, kind, default, unit, meaning))
        out.append((section, title, blurb, rows))
    return out
