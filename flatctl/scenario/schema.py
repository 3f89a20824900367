"""The scenario file's schema, declared once: every table, every key, its type, unit, default,
meaning and check, and what ``flatctl tune`` searches.

The builder (:mod:`flatctl.scenario.builder`) reads a file through these declarations only, the
tuner (:mod:`flatctl.studies.tune`) takes the keys it replaces and its search box from them, and
the docs' scenario reference is rendered from them. A new key is one :class:`Key` entry in its
:class:`Table`; a new table one :class:`Table` in :data:`SCHEMA`.

The kinds of a key (:attr:`Key.kind`):

``"float"``, ``"int"``, ``"str"``, ``"bool"``
    A finite number, an integer, a string, ``true``/``false``.
``"vector"``
    A list of finite numbers.
``"matrix"``
    A list of lists of numbers (checked by the object it builds).
``"label"``
    A name (a string), never parsed.
``"expression"``
    An expression of ``t`` (a string; :func:`~flatctl.scenario.expressions.time_expression`).
``"time_parameter"``
    A number, a list or an expression of ``t`` (per entry in a list).
``"scale"``
    ``false``, a positive number or one positive number per entry.
``"weight"``
    A number, a list (diagonal) or a list of lists (matrix).
``"table"``, ``"tables"``
    An inline table (keyword arguments), an array of tables (constraint entries).
``"any"``
    Handed on unchanged (``[nmpc]`` to :class:`flatctl.baselines.NMPC`, ``[family]`` to
    :mod:`flatctl.studies.family`, which check it).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ..engine.integrator import METHODS, MULTISTEP, RUN_DEFAULTS

__all__ = [
    "FAMILY_KEYS",
    "KINDS",
    "REQUIRED",
    "SCHEMA",
    "Key",
    "Search",
    "Table",
    "is_time_parameter",
    "search_box",
    "tuned_keys",
]


class _Required:
    """The default of a key that must be given."""

    def __repr__(self) -> str:
        return "REQUIRED"


#: The default of a required key.
REQUIRED: Any = _Required()

KINDS = (
    "float",
    "int",
    "str",
    "bool",
    "vector",
    "matrix",
    "label",
    "expression",
    "time_parameter",
    "scale",
    "weight",
    "table",
    "tables",
    "any",
)

_TYPE_NAMES = {
    "float": "float",
    "int": "int",
    "str": "str",
    "bool": "bool",
    "vector": "list of float",
    "matrix": "list of lists of float",
    "label": "str",
    "expression": "expression of t",
    "time_parameter": "float, list of float or expression of t",
    "scale": "false, float or list of float",
    "weight": "float or list",
    "table": "table",
    "tables": "array of tables",
    "any": "any",
}


def positive(value: Any) -> str | None:
    """Check: ``value > 0``."""
    return None if value > 0 else "must be > 0"


def nonnegative(value: Any) -> str | None:
    """Check: ``value >= 0``."""
    return None if value >= 0 else "must be >= 0"


@dataclass(frozen=True)
class Search:
    """One dimensionless variable of ``flatctl tune``'s search box.

    Attributes
    ----------
    name : str
        The Optuna parameter's name (e.g. ``"out_c0"``).
    low, high : float
        Its bounds (dimensionless: in the scenario's own units, see ``rule``).
    log : bool
        Searched log-uniformly.
    rule : str
        What the variable is, in the units of :class:`flatctl.studies.tune.Scales` (e.g.
        ``"c0 * constraint scale"``).
    order : {None, "2", "other"}
        Searched for every plant (None), for flat order 2 only, or for the other orders only.
    """

    name: str
    low: float
    high: float
    log: bool = True
    rule: str = ""
    order: str | None = None


@dataclass(frozen=True)
class Key:
    """One key of a scenario table.

    Attributes
    ----------
    name : str
    kind : str
        One of :data:`KINDS` (see the module's description).
    default : object
        The value when the key is absent: :data:`REQUIRED`, None (unset) or a value.
    unit : str
    doc : str
        Its meaning, one sentence or two (reStructuredText).
    check : callable, optional
        ``check(value) -> None | str``: the problem with a value of the right kind.
    choices : tuple of str
        The accepted values of a ``"str"`` key (empty: any string).
    literals : tuple of str
        Strings accepted besides the kind (e.g. ``"auto"`` for a number), returned unchanged.
    shown_default : str
        The default in words, where it is not a literal (it depends on the system, ...).
    shown_type : str
        The type in words, where the kind's name does not say it.
    variant : str
        The variant of the table this key belongs to (``"spline"``, ``"circle"``), or ``""``.
    tuned : bool
        ``flatctl tune`` replaces this key (a base scenario's value is dropped).
    search : tuple of Search
        The variables of the search box that set it.
    """

    name: str
    kind: str
    default: Any = None
    unit: str = ""
    doc: str = ""
    check: Callable[[Any], str | None] | None = None
    choices: tuple[str, ...] = ()
    literals: tuple[str, ...] = ()
    shown_default: str = ""
    shown_type: str = ""
    variant: str = ""
    tuned: bool = False
    search: tuple[Search, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"key {self.name!r}: unknown kind {self.kind!r}; known: {KINDS}")

    @property
    def required(self) -> bool:
        """Whether the key must be given."""
        return self.default is REQUIRED

    @property
    def type_name(self) -> str:
        """The type as the reference shows it."""
        if self.shown_type:
            return self.shown_type
        if self.choices:
            return " or ".join(f'``"{c}"``' for c in self.choices)
        name = _TYPE_NAMES[self.kind]
        return " or ".join([name, *(f'``"{v}"``' for v in self.literals)])

    @property
    def default_text(self) -> str:
        """The default as the reference shows it."""
        if self.shown_default:
            return self.shown_default
        if self.required:
            return "required"
        if self.default is None:
            return "unset"
        if isinstance(self.default, bool):
            return f"``{str(self.default).lower()}``"
        if isinstance(self.default, str):
            return f'``"{self.default}"``'
        return f"``{self.default!r}``"


@dataclass(frozen=True)
class Table:
    """One table of a scenario file (``""``: the keys outside any table).

    Attributes
    ----------
    name : str
    title, blurb : str
        The reference's sentence on the table, and its notes (reStructuredText).
    keys : tuple of Key
    required : bool
        The file must hold the table.
    handed_to : str
        Where a table of ``"any"`` keys is checked (its documentation is taken from there).
    """

    name: str
    title: str
    keys: tuple[Key, ...] = ()
    blurb: str = ""
    required: bool = False
    handed_to: str = ""
    _index: dict[str, Key] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._index.update({k.name: k for k in self.keys})
        if len(self._index) != len(self.keys):
            raise ValueError(f"table {self.name!r} declares a key twice")

    def __getitem__(self, name: str) -> Key:
        return self._index[name]

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def names(self) -> list[str]:
        """The table's key names, in declaration order."""
        return [k.name for k in self.keys]


# ----------------------------------------------------------------------------- barrier keys
def _barrier_keys(layer: str, c0: float, rate: float) -> tuple[Key, ...]:
    """The barrier keys of a layer: a schedule ``c`` or ``c0, rate, c_max`` (log or relaxed)."""
    out = layer == "output_layer"
    f = "f" if out else "l"
    return (
        Key("c", "expression", unit="", tuned=True,
            doc="Penalty schedule ``c(t) > 0``, an expression of ``t`` (checked positive over "
                "the run).",
            shown_default="unset (then ``c0``, ``rate``, ``c_max``)"),
        Key("c0", "float", c0, check=positive, tuned=True,
            doc="Initial penalty ``c(0)`` of ``c(t) = c0 e^{rate t}`` (M3).",
            search=(Search("out_c0", 0.3, 300.0, rule="c0 * constraint scale"),) if out
            else (Search("in_c0", 1.0, 1000.0, rule="c0 * input scale"),)),
        Key("rate", "float", rate, unit="1/s", check=nonnegative, tuned=True,
            doc="Growth rate of the penalty.",
            search=(Search("out_rate", 0.01, 10.0, rule="rate * time scale"),) if out
            else (Search("in_rate", 0.03, 3.0, rule="rate * time scale"),)),
        Key("c_max", "float", None, tuned=True,
            doc="Cap on the penalty (bounds the stiffness); unset: no cap.",
            search=(Search("out_cap", 1.0, 3000.0, rule="c_max / c0"),) if out else ()),
        Key("barrier", "str", "log", choices=("log", "relaxed"), tuned=out,
            doc='``"log"`` (exact, strict) or ``"relaxed"`` (finite below ``delta``; '
                ":doc:`/relaxed_barrier`)."),
        Key("delta", "float", 1e-2, unit=f"units of {f}", tuned=out,
            doc="Relaxed barrier: the slack below which ``-log`` is replaced by its Taylor "
                "polynomial."),
        Key("degree", "int", 4, tuned=out,
            doc="Relaxed barrier: even degree of that polynomial, at least ``k + 2``."),
        Key("tolerance", "float", None, unit=f"units of {f}", check=nonnegative, tuned=out,
            doc="Relaxed barrier: the largest constraint value accepted before the run raises "
                "(unset: ``10 delta``)."),
        Key("reach", "float", None, unit=f"units of {f}", check=positive, tuned=out,
            doc="Log barrier ``-log(l (1 - e^{-s/l}))``: the pull of a constraint fades beyond "
                "slack ``l``.",
            search=(Search("out_reach", 0.003, 1.0, rule="reach / constraint scale"),) if out
            else ()),
    )  # fmt: skip


# ----------------------------------------------------------------------------- the tables
#: Keys of ``[family]`` (read by :mod:`flatctl.studies.family`, whose docstring defines them).
FAMILY_KEYS = (
    "waypoint_jitter",
    "normal_rotation",
    "offset_shift",
    "speed_scale",
    "input_scale",
    "start_jitter",
)

_TABLES = (
    Table("", "Keys outside any table.", (
        Key("name", "str", shown_default="the file's stem",
            doc="Scenario name, in reports and figure file names."),
        Key("description", "str", "", doc="One line shown by ``flatctl list``."),
    )),
    Table("system", "The plant: a registered system plug-in (``flatctl list``) or a class of "
          "your own.", (
        Key("name", "label", shown_default="required (or ``class``)",
            doc="Registered system name (``wmr``, ``planar_quadrotor``, ...)."),
        Key("class", "label", shown_type='``"module:Class"``',
            doc="A :class:`flatctl.FlatSystem` subclass of your own, instead of ``name``: "
                "``module`` is found next to the scenario file, in the current directory or "
                "among the installed packages (:doc:`/tutorials/new_robot`)."),
        Key("params", "table", shown_default="``{}``",
            doc="Keyword arguments of the system's class (below)."),
    ), blurb="Give ``name`` or ``class``, not both. ``flatctl run``, ``compare``, ``tune`` and "
       "``export`` also take ``--plugin [NAME=]module:Class``, which registers a class of your "
       "own (a system or a constraint) under ``NAME`` for that command "
       "(:doc:`/tutorials/new_robot`).", required=True),
    Table("initial", "The start.", (
        Key("state", "vector", REQUIRED, unit="the system's",
            doc="Plant state ``x(0)``, one entry per state label of the system, in its order."),
    ), required=True),
    Table("simulation", "How :func:`flatctl.simulate` integrates the run (its keyword "
          "arguments).", (
        Key("t_final", "float", REQUIRED, unit="s", check=positive,
            doc="Run length; must be a whole number of output steps ``dt``."),
        Key("method", "str", RUN_DEFAULTS.method, choices=METHODS,
            doc='``"auto"`` (dopri5 on the compiled path, CVODES on the virtual machine), '
                '``"cvodes"`` (adaptive), ``"rk4"`` (fixed step ``dt``, halved where a step '
                "would cross a strict guard: :func:`flatctl.engine.rk4.rk4_step`) or "
                '``"dopri5"`` (the compiled adaptive Dormand-Prince 5(4) pair, the whole run one '
                "C call: :mod:`flatctl.engine.dopri5`; needs a C compiler)."),
        Key("dt", "float", None, unit="s", check=positive,
            doc="Output grid spacing; for ``rk4`` also the step. Unset: "
                ":func:`flatctl.simulate`'s default."),
        Key("rtol", "float", RUN_DEFAULTS.rtol, check=positive,
            doc="Relative tolerance (CVODES, dopri5)."),
        Key("atol", "float", RUN_DEFAULTS.atol, check=positive,
            doc="Absolute tolerance (CVODES, dopri5)."),
        Key("max_num_steps", "int", RUN_DEFAULTS.max_num_steps, check=positive,
            doc="CVODES' limit on internal steps between two output samples."),
        Key("jit", "bool", False,
            doc="Compile the closed loop to C with the system compiler (seconds once, faster "
                "runs)."),
        Key("multistep", "str", RUN_DEFAULTS.multistep, choices=MULTISTEP,
            doc='CVODES\' multistep family: ``"bdf"`` (the default, for stiff problems) or '
                '``"adams"`` (fewer steps where they are set by accuracy).'),
    ), required=True),
    Table("reference", "The reference of the flat output: a spline through points "
          "(:class:`flatctl.SplineReference`, held at its end value after the last time) or a "
          "circle (:class:`flatctl.CircleReference`).", (
        Key("type", "str", "spline", choices=("spline", "circle"),
            doc='``"spline"`` or ``"circle"``.'),
        Key("times", "vector", REQUIRED, unit="s", variant="spline",
            doc="Spline: knot times, increasing."),
        Key("points", "matrix", REQUIRED, unit="the flat output's", variant="spline",
            doc="Spline: one point of the flat output per knot time, shape "
                "``(len(times), m)``."),
        Key("degree", "int", None, variant="spline",
            shown_default="``3`` or ``5`` (depends on the system)",
            doc="Spline: its degree; must give the ``k`` time derivatives the flat law needs "
                "(3 for ``k <= 2``, 5 for ``k = 4``)."),
        Key("center", "vector", REQUIRED, unit="the flat output's", variant="circle",
            doc="Circle: centre ``c``, shape ``(2,)``."),
        Key("radius", "float", REQUIRED, unit="the flat output's", variant="circle",
            doc="Circle: radius ``R > 0``."),
        Key("rate", "float", REQUIRED, unit="rad/s", variant="circle",
            doc="Circle: angular rate ``w``; the speed along the circle is ``R |w|``."),
        Key("phase", "float", 0.0, unit="rad", variant="circle",
            doc="Circle: angle at ``t = 0``."),
    ), blurb="``times``, ``points``, ``degree`` belong to a spline, ``center``, ``radius``, "
       "``rate``, ``phase`` to a circle; a key of the other kind is refused.", required=True),
    Table("cost", "The tracking cost ``f0 = (y - r(t))^T W (y - r(t))`` "
          "(:class:`flatctl.Tracking`).", (
        Key("weight", "weight", 1.0,
            doc="Tracking weight ``W``: a number, a diagonal ``(m,)`` or a matrix ``(m, m)``, "
                "positive definite."),
    )),
    Table("output_layer", "The output layer (:class:`flatctl.OutputTVO`; :doc:`/theory`, M1, "
          "M3, M5-M8).", (
        *_barrier_keys("output_layer", 5.0, 0.5),
        Key("poles", "vector", None, unit="1/s", tuned=True,
            shown_default="``k`` poles at ``-4 omega_r``, the reference's bandwidth "
            "(:doc:`/tuning`, Defaults)",
            doc="Real poles of the target system, ``k`` of them, all negative; e.g. "
                "``[-6.0, -6.0]`` (complex poles: give ``coefficients``).",
            search=(Search("pole", 1.0, 20.0, rule="repeated real pole speed * time scale",
                           order="other"),)),
        Key("coefficients", "vector", None, tuned=True,
            doc="Target polynomial ``s^k + a_{k-1} s^{k-1} + ... + a_0`` as "
                "``[a_0, ..., a_{k-1}]`` (Hurwitz).",
            search=(Search("omega", 1.0, 20.0, rule="natural frequency * time scale", order="2"),
                    Search("damping", 0.5, 3.0, log=False, rule="damping ratio", order="2"))),
        Key("scale", "scale", shown_default="the plug-in's ``output_scale`` (none: 1)",
            unit="the flat output's",
            doc="Characteristic size ``L`` of each output: ``f0`` is divided by ``L^2`` "
                "(geometric mean), so one tuning serves any units (:doc:`/tutorials/tuning`); "
                "``false``: 1."),
        Key("constraints", "tables", shown_default="none",
            doc="Constraints ``f(y, t) <= 0`` on the flat output (below)."),
        Key("law", "str", "none", choices=("none", "anticipating"),
            doc='``"none"`` (the time-only barrier of M1) or ``"anticipating"``: the stateful '
                ":class:`~flatctl.layers.laws.AnticipatingBarrier` (theory M11–M13), its input "
                "limits from the input layer's box."),
        Key("beta", "float", 1.0, check=positive,
            doc="Anticipating law: weight of the anticipation term ``beta h(d / s)`` (M12)."),
        Key("horizon", "float", 1.0, check=positive,
            doc="Anticipating law: multiplier of the plug-in's reversal time in the closing "
                "distance ``d``."),
        Key("offset", "str", "none", choices=("none", "dual", "sharpness"),
            doc='Anticipating law: offset removal after the meeting, ``"none"``, ``"dual"`` or '
                '``"sharpness"`` (M13).'),
        Key("eps", "float", 0.1, check=positive,
            doc="Anticipating law with an offset removal: the fraction of the barrier's push "
                "left at rest."),
        Key("offset_gain", "float", 2.0, unit="1/s", check=positive,
            doc="Anticipating law with an offset removal: the rate at which its state follows "
                "its target."),
        Key("anti_windup", "bool", False,
            doc="Slow the target system along the flat-input directions the input layer does "
                "not deliver (:class:`~flatctl.layers.anti_windup.AntiWindup`, theory M14)."),
        Key("windup_floor", "float", 0.3, check=positive,
            doc="Anti-windup: the slowest scale of the target's poles, in (0, 1)."),
        Key("windup_recovery", "float", 2.0, unit="1/s", check=positive,
            doc="Anti-windup: the rate at which the scale returns to 1 once the input is "
                "delivered."),
        Key("windup_directions", "str", "shortfall", choices=("shortfall", "all", "request"),
            doc='Anti-windup: ``"shortfall"`` slows the target along the undelivered flat-input '
                'direction only, ``"all"`` along every direction alike, ``"request"`` along the '
                "nominal request's own direction."),
        Key("windup_tolerance", "float", 0.2, check=positive,
            doc="Anti-windup: the shortfall of the applied flat input, relative to the nominal "
                "one, at which the contraction is half its limit."),
        Key("windup_start", "float", 1.0, check=positive,
            doc="Anti-windup: the scale of the target's poles at the start, in (0, 1] (1: the "
                "plain target)."),
        Key("preserve", "bool", False,
            doc="Scale the tracking part of the request into the input box, the barrier's part "
                "whole (:class:`~flatctl.layers.direction.DirectionPreserving`, theory M15)."),
        Key("preserve_onset", "float", 0.5, check=positive,
            doc="Direction-preserving request: the request's size, relative to the input box, "
                "below which nothing is scaled."),
        Key("preserve_width", "float", 1.0, check=positive,
            doc="Direction-preserving request: the length of the blend (onset + width / 2 <= 1)."),
        Key("preserve_reach", "float", 1.0, check=positive,
            doc="Direction-preserving request: the request is scaled into this many times the "
                "input box."),
    ), blurb="The barrier is either a schedule ``c`` of your own "
       "(:class:`flatctl.ScheduledLogBarrier`) or ``c0``, ``rate``, ``c_max`` "
       "(:class:`flatctl.LogBarrier`, or :class:`flatctl.RelaxedLogBarrier` with "
       '``barrier = "relaxed"``): giving ``c`` with any of ``c0``, ``rate``, ``c_max``, '
       "``barrier``, ``delta``, ``degree``, ``tolerance`` is refused. ``poles`` or "
       "``coefficients`` fix the target system (one of the two; neither: the layer's default). "
       "Constraints are ``[[output_layer.constraints]]`` entries on the flat output (see below).",
       required=True),
    Table("input_layer", "The input layer (:class:`flatctl.InputTVO`; :doc:`/theory`, M2, M9, "
          "M10). Optional: without it the nominal input is applied.", (
        *_barrier_keys("input_layer", 20.0, 0.5),
        Key("gain", "float", None, unit="1/s", check=positive, tuned=True,
            shown_default="4 times the fastest target pole's magnitude",
            doc="Rate ``b`` of ``sigmadot = -b sigma`` (M9); several times the output layer's "
                "poles (unset: the layer's derived default, :doc:`/tuning`, Defaults).",
            search=(Search("in_gain", 1.0, 30.0, rule="gain / target frequency"),)),
        Key("initial", "str", "optimal", choices=("optimal", "projected"),
            doc='``ub(0)``: ``"optimal"`` (the minimiser of the surrogate at ``t = 0``) or '
                '``"projected"`` (the nominal input moved strictly inside).'),
        Key("output_weight", "float", "auto", literals=("auto",), check=nonnegative, tuned=True,
            doc="``beta`` of the deviation weight ``I + beta J^T Bhat J`` from the output "
                'layer\'s barrier curvature (:doc:`/tuning`); ``"auto"``: ``beta = 1`` while '
                "the request saturates, 0 while it is inside its limits (:doc:`/saturation`).",
            search=(Search("output_weight", 1e-3, 3.0, rule="absolute"),)),
        Key("receding_band", "float", None, unit="1/s", check=positive,
            shown_default="unset (the weight as given)",
            doc="Release the output weight while the plant recedes from the output constraints: "
                "the barrier curvature's relative rate of fall (1/s) at which the weight is gone "
                "(:class:`flatctl.InputTVO`, :doc:`/tuning`)."),
        Key("scale", "scale",
            shown_default="the plug-in's ``input_scale`` (none: the box half-widths with the "
            "default barrier, else 1)",
            unit="the input's",
            doc="Characteristic size of each input: the deviation weight is divided by "
                "``L_i L_j``; ``false``: 1."),
        Key("regular_margin", "scale", unit="the regular quantities'",
            shown_default="the plug-in's ``regular_margin`` (none: no guard)",
            doc="Regularity guard: keep each ``regular(x)`` quantity of the plant at least this "
                "far from 0 (:doc:`/tutorials/new_robot`); ``false``: no guard."),
        Key("regular_braking", "float", None, check=positive,
            shown_default="unset (the exponential CBF)",
            doc="Regularity guard by the distance to stop under this share (0, 1] of the input "
                "box's recovery, for regular quantities of relative degree 2 "
                "(:class:`flatctl.InputTVO`, :doc:`/tuning`)."),
        Key("rate_limit", "time_parameter", unit="input units/s",
            shown_default="unset (no limit)",
            doc="Keep ``|d ub/dt| < r(t)`` per input by a smooth limiter of the rate "
                "(:doc:`/saturation`); unset: no limit."),
        Key("deviation_scale", "float", None, literals=("box",), check=positive,
            unit="input units", shown_default="unset (quadratic)",
            doc="``delta`` of a pseudo-Huber deviation from the nominal input (a runaway "
                'request pulls ``ub`` with a bounded force); ``"box"``: the narrowest box width '
                "(:doc:`/saturation`)."),
        Key("constraints", "tables", shown_default="none",
            doc="Constraints ``l(u, t[, x]) <= 0`` on the applied input (below)."),
    ), blurb="Barrier keys as in ``[output_layer]``. Constraints are "
       "``[[input_layer.constraints]]`` entries on the applied input (see below)."),
    Table("family", "How the draws of a scenario family differ from the scenario "
          "(``flatctl compare --family N``; :mod:`flatctl.studies.family`). Every key is "
          "optional.", tuple(Key(k, "any", shown_default="unset (no change)")
                             for k in FAMILY_KEYS),
          blurb="A draw is a function of the scenario, the seed and its index only "
          "(``numpy.random.default_rng([seed, index])``); a draw whose start is not strictly "
          "inside its output constraints is drawn again (at most 100 times).",
          handed_to="flatctl.studies.family"),
    Table("fleet", "A fleet of planar robots swapping places among moving discs "
          "(:mod:`flatctl.scenario.fleet`): each keeps a distance from the others, out of the "
          "discs and inside its input and speed limits.", (
        Key("system", "label", "wmr", doc="Registered system name of every agent."),
        Key("layout", "str", "circle", choices=("square", "circle"),
            doc='``"square"``: four agents at the corners of a square swap diagonally; '
                '``"circle"``: ``robots`` agents equally spaced on a circle swap with their '
                "antipodes."),
        Key("robots", "int", 4, doc="Number of agents of the circle layout (at least 2)."),
        Key("size", "float", 4.0, unit="m", check=positive,
            doc="Side of the square or radius of the circle."),
        Key("bend", "float", 0.0, unit="m",
            doc="Sideways bend of each path to its right at mid-way (a roundabout: paths "
                "through one point do not cross there)."),
        Key("spacing", "float", None, check=positive,
            doc="Circle layout: the bend is chosen so that the references pass the middle "
                "``spacing * distance`` apart (overrides ``bend``; the circle grows to at least "
                "twice the bend)."),
        Key("min_bend", "float", 0.0, unit="m", check=nonnegative,
            doc="With ``spacing``: the smallest bend, to keep the references off the middle."),
        Key("distance", "float", 0.4, unit="m", check=positive,
            doc="Minimum distance between any two agents."),
        Key("couple_within", "float", None, unit="m", check=positive,
            doc="Pairs whose references come closer than this get a separation constraint "
                "(unset: ``3 distance``)."),
        Key("mode", "str", "reference", choices=("reference", "position", "ports"),
            doc='``"reference"``: one stacked cascade, separations as exact half-spaces from '
                'the references; ``"position"``: the true distances, with '
                ":class:`~flatctl.layers.ApproximateOutputTVO`; ``\"ports\"``: one cascade "
                "per robot wired to its peers' live positions by ports "
                "(:meth:`~flatctl.scenario.fleet.FleetProblem.ports`, exact half-spaces whose "
                "normals follow the peers)."),
        Key("peer_inputs", "str", "priority", choices=("priority", "drop"),
            doc='With ``mode = "ports"``: ``"priority"``, of each coupled pair the robot of '
                "larger index yields, reading the other's flat input (exact predictor, no "
                'loop); ``"drop"``, both yield and the predictor drops the peer\'s flat input '
                "(the invariant then holds only approximately)."),
        Key("input_lower", "vector", (-3.0, -2.0), unit="the agent's inputs",
            doc="Each agent's input lower bounds (the WMR's acceleration in m/s^2 and turn "
                "rate in rad/s)."),
        Key("input_upper", "vector", (3.0, 2.0), unit="the agent's inputs",
            doc="Each agent's input upper bounds."),
        Key("speed_max", "float", None, unit="m/s", check=positive,
            doc="Each agent's speed limit; unset: none."),
        Key("obstacles", "tables", (), shown_default="none",
            doc="Moving discs, ``[[fleet.obstacles]]`` entries: ``type = \"keep_out_disc\"``, "
                "``center`` (two numbers or expressions of ``t``, m), ``radius`` (a number or "
                "an expression of ``t``, m), ``name``."),
        Key("output_layer", "table", None, shown_default="the layer's own defaults",
            doc="Output-layer tuning: ``c0``, ``rate``, ``c_max``, ``reach``, "
                "``coefficients`` (or ``poles``); what is not given is derived from the "
                "problem (:mod:`flatctl.layers.defaults`)."),
        Key("input_layer", "table", None, shown_default="the layer's own defaults",
            doc="Input-layer tuning: ``c0``, ``rate``, ``c_max``, ``gain``; what is not given "
                "is derived from the problem."),
    ), blurb="A fleet scenario holds ``[fleet]`` instead of ``[system]``, ``[initial]``, "
       "``[reference]``, ``[cost]`` and the layers' tables; besides it only the top-level keys, "
       "``[simulation]`` and ``[nmpc]`` (the NMPC gets the true distances and clearances)."),
    Table("nmpc", "The NMPC baseline of ``flatctl compare`` and ``flatctl bench`` "
          "(:class:`flatctl.baselines.NMPC`; its keyword arguments).",
          tuple(Key(k, "any") for k in ("horizon", "dt", "solver", "weight", "input_weight",
                                        "terminal_weight", "max_iter")),
          handed_to="flatctl.baselines.NMPC"),
)  # fmt: skip

#: Every table of a scenario file, by name (``""``: the top level), in the reference's order.
SCHEMA: dict[str, Table] = {t.name: t for t in _TABLES}


# ----------------------------------------------------------------------------- readers of it
def tuned_keys(table: str) -> tuple[str, ...]:
    """The keys of ``table`` that ``flatctl tune`` replaces (a base scenario's are dropped)."""
    return tuple(k.name for k in SCHEMA[table].keys if k.tuned)


def search_box(order: int) -> tuple[tuple[str, float, float, bool], ...]:
    """``flatctl tune``'s search box for a plant of flat order ``order``.

    Returns
    -------
    tuple of (name, low, high, log)
        The variables of every tuned key, output layer first, then those that depend on the
        order (the target system's).
    """
    rules = [s for t in ("output_layer", "input_layer") for k in SCHEMA[t].keys for s in k.search]
    this = "2" if order == 2 else "other"
    ordered = [s for s in rules if s.order is None] + [s for s in rules if s.order == this]
    return tuple((s.name, s.low, s.high, s.log) for s in ordered)


def is_time_parameter(cls: type, name: str) -> bool:
    """Whether parameter ``name`` of a constraint class is a function of time.

    A parameter annotated ``TimeLike`` or ``TimeVarying`` (or not annotated) is: a string given
    for it is an expression of ``t``. Any other (a label such as ``state = "v"``, annotated
    ``str``) is passed on as it is.
    """
    try:
        parameter = inspect.signature(cls.__init__).parameters.get(name)
    except (TypeError, ValueError):
        return True
    if parameter is None or parameter.annotation is inspect.Parameter.empty:
        return True
    annotation = str(parameter.annotation)
    return "TimeLike" in annotation or "TimeVarying" in annotation
