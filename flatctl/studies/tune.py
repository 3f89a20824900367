"""``flatctl tune``: an Optuna search of both layers' tuning, robust over a scenario's family.

The search runs over a small, smooth family of tunings; nothing in it is timed to an event of
one draw:

- output layer: a capped exponential penalty ``c(t) = (1/(c0 e^{rate t}) + 1/c_max)^-1``
  (:class:`~flatctl.model.barrier.LogBarrier` with ``c0``, ``rate``, ``c_max``), the barrier's
  ``reach``, and the target system: for flat order 2 a natural frequency and damping
  (``coefficients = [w^2, 2 zeta w]``), for other orders ``k`` repeated real poles;
- input layer: the penalty ``c0 e^{rate t}`` (``c0``, ``rate``), the ``gain`` and the
  ``output_weight``.

The search box is in units that scale with the scenario (:class:`Scales`): penalties in units
of one over the constraint values' range, the reach in units of that range, rates and
frequencies in units of the reference's bandwidth ``w_r`` measured from its derivatives
(:func:`flatctl.model.bandwidth.reference_bandwidth`, ``rms(r'') / rms(r')`` over the run), the
input gain relative to the target system's frequency; every box is searched log-uniformly except
the damping. The output weight's box is absolute (``1e-3 .. 3``). The box does not depend on how
the reference's way-points are spaced: the same path at the same speed through knots 0.25 s
apart or 1.25 s apart gets the same box.

The objective (minimised) of a tuning is computed over ``D`` family draws of one seed (the
*training* draws): per draw the RMSE ratio IC-TVO / NMPC; a draw where IC-TVO fails counts as
the ratio :data:`FAIL_RATIO`. With ``q_d = rms_t ||du/dt|| / (w_r U)`` the IC-TVO input's rate
on draw ``d`` in units of the bandwidth times the input scale ``U`` (:class:`Scales`), the
objective is::

    (median + p90) / 2  +  FEASIBLE_FAILURE_PENALTY * (IC-TVO failures where the NMPC completed
    within 1e-3 of every constraint)  +  OTHER_FAILURE_PENALTY * (other IC-TVO failures)
    +  INPUT_RATE_WEIGHT * median_d q_d

(:data:`FEASIBLE_FAILURE_PENALTY`, :data:`OTHER_FAILURE_PENALTY`, :data:`INPUT_RATE_WEIGHT`):
failures dominate, then tracking, and the input-rate term separates tunings that track alike
but chatter. The NMPC's run of
each draw does not depend on the trial: it is computed once and cached on disk (a JSON file
next to the study). IC-TVO runs without JIT compilation in the search (a build of a fraction of
a second instead of seconds; the numbers are the same).

The study lives in Optuna's storage (a SQLite file, default ``<out>.db``) under a name made of
the scenario's name, the seed and the number of draws, and is loaded if it exists, so a second
call adds trials to the first (an interrupted call leaves its unfinished trials marked failed).
Trials run in batches through :func:`flatctl.studies.sweep.sweep` (Optuna's ask and tell; one
batch of ``workers`` trials at a time, every draw of each trial a task of the sweep, so ``W``
workers run ``W`` draws at once); with one worker, in this process. The sampler is Optuna's TPE
(``sampler="tpe"``), its CMA-ES (``"cmaes"``, from the box's centre), or TPE for the first
``tpe_trials`` complete trials and then CMA-ES warm-started from them (``"tpe+cmaes"``: Optuna's
``source_trials``, the warm-starting CMA-ES that starts from the distribution of the best tenth,
once there are 10; before, CMA-ES started at the best one).
The best tuning is written as a scenario file: the base scenario's tables with the
tuned keys replaced (:func:`tuned_tables`), which :func:`flatctl.load_scenario` loads.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import hashlib
import json
import math
import re
import statistics
import sys
import time
import tomllib
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigurationError, ScenarioError
from ..extras import import_extra
from ..jsonfile import write_json
from ..scenario.builder import Scenario, build_scenario
from ..scenario.schema import search_box, tuned_keys
from .family import FEASIBLE_TOLERANCE, draw_data

__all__ = [
    "FAIL_RATIO",
    "FEASIBLE_FAILURE_PENALTY",
    "INPUT_RATE_WEIGHT",
    "OTHER_FAILURE_PENALTY",
    "SAMPLERS",
    "Scales",
    "nmpc_records",
    "objective",
    "scales_of",
    "suggest_tuning",
    "tune",
    "tuned_tables",
    "tuning_of",
]

FAIL_RATIO = 5.0  # the RMSE ratio a failed IC-TVO run counts as
FEASIBLE_FAILURE_PENALTY = 1.0  # per IC-TVO failure where the NMPC kept every constraint
OTHER_FAILURE_PENALTY = 0.2  # per other IC-TVO failure (the NMPC failed or left a constraint)
INPUT_RATE_WEIGHT = 0.02  # per unit of the median input rate q_d (see the module's description)
SAMPLERS = ("tpe", "cmaes", "tpe+cmaes")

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
    from ..model.bandwidth import reference_bandwidth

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


def tuned_tables(data: dict[str, Any], tuning: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """A copy of a scenario's tables with the tuned keys replaced.

    Every key of :data:`_OUTPUT_KEYS` / :data:`_INPUT_KEYS` of the base (a schedule ``c``,
    poles, coefficients, a relaxed barrier's settings) is removed and the tuning's are set;
    everything else (constraints, reference, family, NMPC) is kept.
    """
    out = copy.deepcopy(data)
    for section, keys in (("output_layer", _OUTPUT_KEYS), ("input_layer", _INPUT_KEYS)):
        if section not in tuning:
            continue
        table = out.setdefault(section, {})
        constraints = table.pop("constraints", None)
        for key in keys:
            table.pop(key, None)
        table.update(copy.deepcopy(tuning[section]))
        if constraints is not None:  # array of tables last, as TOML writes it
            table["constraints"] = constraints
    return out


# ----------------------------------------------------------------------------- runs
@functools.lru_cache(maxsize=256)
def _draw(text: str, seed: int, index: int, path: str) -> tuple[str, dict[str, Any]]:
    """Draw ``index`` (seed ``seed``) of the family of ``text``: its tables as JSON, and what was
    drawn. Cached per process (a worker draws each once)."""
    tables, drawn = draw_data(tomllib.loads(text), seed, index, path)
    return json.dumps(tables), drawn


def _draw_tables(text: str, seed: int, index: int, path: str) -> dict[str, Any]:
    return json.loads(_draw(text, seed, index, path)[0])


def _ictvo_task(task: dict[str, Any]) -> dict[str, Any]:
    """A sweep task: one draw run by IC-TVO with one tuning (no JIT)."""
    from .family import _run

    start = time.perf_counter()
    tables = tuned_tables(
        _draw_tables(task["text"], task["seed"], task["index"], task["path"]), task["tuning"]
    )
    tables.setdefault("simulation", {})["jit"] = False
    try:
        scenario = build_scenario(tables, f"{task['path']} [draw {task['index']}]")
    except ScenarioError as exc:
        record = {"completed": False, "error": f"ScenarioError: {exc}"}
    else:
        t_final = scenario.t_final if task.get("t_final") is None else float(task["t_final"])
        record = _run(scenario.cascade, scenario, t_final, dict(scenario.simulation))
    record.update(trial=task["trial"], index=task["index"], task_s=time.perf_counter() - start)
    return {"status": "ok" if record["completed"] else "failed", **record}


def _nmpc_task(task: dict[str, Any]) -> dict[str, Any]:
    """A sweep task: one draw run by the NMPC (no JIT)."""
    from ..baselines import NMPC
    from ..errors import FlatctlError
    from .family import _run

    start = time.perf_counter()
    tables = _draw_tables(task["text"], task["seed"], task["index"], task["path"])
    scenario = build_scenario(tables, f"{task['path']} [draw {task['index']}]")
    t_final = scenario.t_final if task.get("t_final") is None else float(task["t_final"])
    try:
        nmpc = NMPC.from_scenario(scenario, jit=False)
    except FlatctlError as exc:
        record: dict[str, Any] = {"completed": False, "error": f"{type(exc).__name__}: {exc}"}
    else:
        record = _run(nmpc, scenario, t_final, {})
    record.update(index=task["index"], task_s=time.perf_counter() - start)
    return {"status": "ok" if record["completed"] else "failed", **record}


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def nmpc_records(
    text: str,
    path: str,
    seed: int,
    draws: int,
    cache: Path,
    *,
    t_final: float | None = None,
    run: Callable[[list[dict[str, Any]], Callable], list[dict[str, Any]]] | None = None,
) -> list[dict[str, Any]]:
    """The NMPC's record of each training draw, from the cache file or computed and cached.

    Parameters
    ----------
    text, path : str
        The base scenario's TOML text and its path (for messages).
    seed, draws : int
        The training draws ``0 .. draws-1`` of seed ``seed``.
    cache : Path
        JSON file ``{key: record}``; a draw's key is made of the scenario text's digest, the
        seed, the index and the run length, so a changed scenario is run again.
    t_final : float, optional
        Run length (s); default the scenario's.
    run : callable, optional
        ``run(tasks, fn) -> records`` (default: in this process, in order).

    Returns
    -------
    list of dict
        One record per draw (``completed``, ``rmse``, ``max_violation``, ``wall_s``, ...).
    """
    stored: dict[str, Any] = json.loads(cache.read_text()) if cache.is_file() else {}
    digest = _digest(text)

    def key(i: int) -> str:
        return f"{digest}:{seed}:{i}:{t_final}"

    missing = [
        {"text": text, "path": path, "seed": seed, "index": i, "t_final": t_final}
        for i in range(draws)
        if key(i) not in stored
    ]
    if missing:
        records = (run or _serial)(missing, _nmpc_task)
        for task, record in zip(missing, records, strict=True):
            stored[key(task["index"])] = {k: v for k, v in record.items() if k != "key"}
        write_json(cache, stored, indent=1, allow_nan=False)
    return [stored[key(i)] for i in range(draws)]


def _serial(tasks: list[dict[str, Any]], fn: Callable) -> list[dict[str, Any]]:
    return [fn(task) for task in tasks]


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


# ----------------------------------------------------------------------------- the study
def _storage_url(path: Path) -> str:
    return f"sqlite:///{path.resolve()}"


def study_name(scenario_name: str, seed: int, draws: int) -> str:
    """The study's fixed name: scenario name, training seed and number of draws."""
    return f"flatctl-tune:{scenario_name}:seed={seed}:draws={draws}"


_HEADER = re.compile(r"^\s*\[\s*([A-Za-z_][\w.]*)\s*\]\s*(#.*)?$")
_ANY_HEADER = re.compile(r"^\s*\[")


def _toml_value(value: Any) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, str):
        return json.dumps(value)
    return repr(float(value))


def _edited_text(text: str, tables: dict[str, Any], tuning: dict[str, Any], note: str) -> str:
    """The base file's text with the tuned keys replaced in place (comments and layout kept);
    ``""`` where that is not possible (then the tables are written afresh)."""
    lines = text.splitlines()
    out: list[str] = []
    section: str | None = None
    skip_depth = 0
    done: set[str] = set()
    for line in lines:
        if skip_depth > 0:  # continuation lines of a removed multi-line value
            skip_depth += line.count("[") - line.count("]")
            continue
        header = _HEADER.match(line)
        if header or _ANY_HEADER.match(line):
            section = header.group(1) if header else None
            out.append(line)
            if section in tuning:
                out.append(f"# {note}")
                out.extend(f"{k} = {_toml_value(v)}" for k, v in tuning[section].items())
                done.add(section)
            continue
        keys = _OUTPUT_KEYS if section == "output_layer" else _INPUT_KEYS
        match = re.match(r"^\s*([A-Za-z_]\w*)\s*=(.*)$", line)
        if section in tuning and match and match.group(1) in keys:
            value = match.group(2).split("#")[0]
            skip_depth = value.count("[") - value.count("]")
            continue
        if section is None and match and match.group(1) == "name":
            line = f"name = {json.dumps(tables['name'])}"
        out.append(line)
    edited = "\n".join(out) + "\n"
    try:
        same = tomllib.loads(edited) == tables
    except tomllib.TOMLDecodeError:
        same = False
    return edited if same and done == set(tuning) else ""


def _scenario_text(
    text: str, tables: dict[str, Any], tuning: dict[str, Any], header: str, note: str
) -> str:
    comment = "".join(f"# {line}".rstrip() + "\n" for line in header.splitlines())
    edited = _edited_text(text, tables, tuning, note)
    if edited:
        return comment + edited
    tomli_w = import_extra("tomli_w", "tune", "flatctl tune (writing a tuned scenario)")
    return comment + "\n" + tomli_w.dumps(tables)


def tune(
    scenario: str | Path,
    trials: int,
    *,
    draws: int = 8,
    seed: int = 0,
    out: str | Path | None = None,
    storage: str | Path | None = None,
    t_final: float | None = None,
    workers: int = 1,
    sampler_seed: int = 0,
    progress: bool | None = None,
    timeout: float | None = None,
    sampler: str = "tpe",
    tpe_trials: int = 20,
) -> dict[str, Any]:
    """Search the tuning of both layers on ``draws`` family draws; write the best as a scenario.

    Parameters
    ----------
    scenario : str or Path
        A scenario file with a ``[family]`` table.
    trials : int
        New trials to run in this call (``>= 1``); the study keeps those of earlier calls.
    draws : int
        Training draws ``0 .. draws-1`` of the family seeded by ``seed``.
    seed : int
        Seed of the training draws (validate on another).
    out : str or Path, optional
        The tuned scenario file to write (default ``<scenario stem>_tuned.toml`` here).
    storage : str or Path, optional
        The study's SQLite file (default ``<out>.db``); the NMPC cache is ``<storage>.nmpc.json``.
    t_final : float, optional
        Run length (s) of every run; default the scenario's.
    workers : int
        Trials per batch, run as the draws' tasks on a local Dask cluster of this many worker
        processes; ``1`` runs them one after the other in this process.
    sampler_seed : int
        Seed of Optuna's sampler.
    progress : bool, optional
        The tqdm bar over trials; default when standard error is a terminal.
    timeout : float, optional
        Ask no new batch of trials after this many seconds of the search (s; the NMPC runs
        not counted): fewer than ``trials`` may run.
    sampler : {"tpe", "cmaes", "tpe+cmaes"}
        Optuna's TPE (multivariate, constant liar), its CMA-ES from the box's centre, or TPE
        until the study holds ``tpe_trials`` complete trials and CMA-ES warm-started from them
        after (the study's earlier trials count, so a resumed call goes on where it stopped).
    tpe_trials : int
        With ``"tpe+cmaes"``: the complete trials TPE runs before CMA-ES takes over (>= 1).

    Returns
    -------
    dict
        ``study`` (name), ``storage``, ``out``, ``trials`` (in the study, all states),
        ``complete`` (completed trials), ``best`` (``number``, ``value``, ``median``, ``p90``,
        ``failures``, ``failures_where_nmpc_feasible``, ``ratios``, ``input_rate``, ``sampler``
        (the class that proposed it), ``params``, ``tuning``), ``sampler``, ``scales``,
        ``nmpc`` (per-draw NMPC records), ``wall_s`` (this call), ``nmpc_s`` (NMPC runs this
        call; zero when cached).

    Raises
    ------
    ConfigurationError
        No scenario file, ``trials``, ``draws`` or ``workers`` below 1.
    ScenarioError
        A malformed scenario or ``[family]``.
    """
    optuna = import_extra("optuna", "tune", "flatctl tune")
    tqdm = import_extra("tqdm", "tune", "flatctl tune").tqdm

    start = time.perf_counter()
    path = Path(scenario)
    if not path.is_file():
        raise ConfigurationError(f"tune: no scenario file at {path}")
    for name, value in (
        ("trials", trials),
        ("draws", draws),
        ("workers", workers),
        ("tpe_trials", tpe_trials),
    ):
        if isinstance(value, bool) or int(value) < 1:
            raise ConfigurationError(f"tune: {name} must be >= 1, got {value!r}")
    if sampler not in SAMPLERS:
        raise ConfigurationError(f"tune: sampler must be one of {SAMPLERS}, got {sampler!r}")
    text = path.read_text()
    try:
        base_data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: malformed TOML: {exc}") from exc
    base = build_scenario(base_data, str(path), text=text)
    if "family" not in base_data:
        raise ScenarioError(f"{path}: no [family] table: tune needs the scenario's family")
    scales = scales_of(base)
    out_path = Path(out) if out is not None else Path(f"{path.stem}_tuned.toml")
    db = Path(storage) if storage is not None else Path(str(out_path) + ".db")
    db.parent.mkdir(parents=True, exist_ok=True)

    with _Executor(int(workers)) as run:
        nmpc_start = time.perf_counter()
        cache = Path(str(db) + ".nmpc.json")
        cached = cache.is_file()
        nmpc = nmpc_records(text, str(path), int(seed), int(draws), cache, t_final=t_final, run=run)
        nmpc_s = 0.0 if cached and len(nmpc) == draws else time.perf_counter() - nmpc_start

        optuna.logging.set_verbosity(optuna.logging.WARNING)
        offset = int(sampler_seed) + len(_existing(optuna, db, base.name, seed, draws))
        study = optuna.create_study(
            study_name=study_name(base.name, int(seed), int(draws)),
            storage=_storage_url(db),
            direction="minimize",
            sampler=_sampler(optuna, "cmaes" if sampler == "cmaes" else "tpe", offset),
            load_if_exists=True,
        )
        for stale in study.get_trials(states=(optuna.trial.TrialState.RUNNING,)):
            study.tell(stale.number, state=optuna.trial.TrialState.FAIL)  # an interrupted call
        study.set_user_attr("scenario", str(path))
        study.set_user_attr("scales", asdict(scales))
        bar = tqdm(
            total=int(trials),
            desc=f"tune {base.name}",
            unit="trial",
            file=sys.stderr,
            disable=(not sys.stderr.isatty()) if progress is None else not progress,
            dynamic_ncols=True,
        )
        try:
            done = 0
            search_start = time.perf_counter()
            while done < trials:
                if timeout is not None and time.perf_counter() - search_start > timeout:
                    break
                if sampler == "tpe+cmaes" and not isinstance(
                    study.sampler, optuna.samplers.CmaEsSampler
                ):
                    complete = study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))
                    if len(complete) >= int(tpe_trials):
                        study.sampler = _sampler(optuna, "cmaes", offset, complete)
                batch = [study.ask() for _ in range(min(int(workers), int(trials) - done))]
                tunings = {t.number: tuning_of(suggest_tuning(t, scales), scales) for t in batch}
                tasks = [
                    {
                        "text": text,
                        "path": str(path),
                        "seed": int(seed),
                        "index": i,
                        "t_final": t_final,
                        "trial": t.number,
                        "tuning": tunings[t.number],
                    }
                    for t in batch
                    for i in range(int(draws))
                ]
                records = run(tasks, _ictvo_task)
                for t in batch:
                    mine = sorted(
                        (r for r in records if r.get("trial") == t.number),
                        key=lambda r: r["index"],
                    )
                    score = objective(mine, nmpc, rate_scale=scales.input / scales.time)
                    for k in (
                        "median",
                        "p90",
                        "failures",
                        "failures_where_nmpc_feasible",
                        "input_rate",
                    ):
                        t.set_user_attr(k, score[k])
                    t.set_user_attr("sampler", type(study.sampler).__name__)
                    t.set_user_attr("ratios", score["ratios"])
                    t.set_user_attr("tuning", tunings[t.number])
                    t.set_user_attr("ictvo_wall_s", sum(r.get("wall_s") or 0.0 for r in mine))
                    t.set_user_attr("task_s", sum(r.get("task_s") or 0.0 for r in mine))
                    t.set_user_attr(
                        "errors", sorted({r["error"].split(":")[0] for r in mine if "error" in r})
                    )
                    study.tell(t, score["value"])
                    done += 1
                    best = study.best_trial
                    bar.set_postfix_str(
                        f"best {best.value:.3f} (#{best.number}: median "
                        f"{best.user_attrs['median']:.3f}, failures "
                        f"{best.user_attrs['failures']})",
                        refresh=False,
                    )
                    bar.update(1)
        finally:
            bar.close()

    best = study.best_trial
    tuning = best.user_attrs["tuning"]
    header = (
        f"{base.name}, tuned by flatctl tune: trial {best.number} of study {study.study_name!r}\n"
        f"({len(study.trials)} trials, {draws} training draws of seed {seed}): objective "
        f"{best.value:.4f}, median RMSE ratio IC-TVO/NMPC {best.user_attrs['median']:.4f}, "
        f"p90 {best.user_attrs['p90']:.4f},\n{best.user_attrs['failures']} IC-TVO failures on "
        "the training draws. Validate on another seed: flatctl compare FILE --family N --seed S."
    )
    tables = tuned_tables(base_data, tuning)
    tables["name"] = f"{base.name}_tuned"
    out_path.parent.mkdir(parents=True, exist_ok=True)
    note = f"tuned by flatctl tune (trial {best.number}; see the header)"
    body = _scenario_text(text, tables, tuning, header, note)
    build_scenario(tomllib.loads(body), str(out_path))  # it loads, or nothing is written
    tmp = out_path.with_suffix(out_path.suffix + ".tmp")
    tmp.write_text(body)
    tmp.replace(out_path)
    complete = study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))
    return {
        "study": study.study_name,
        "storage": str(db),
        "out": str(out_path),
        "trials": len(study.trials),
        "complete": len(complete),
        "best": {
            "number": best.number,
            "value": best.value,
            **{
                k: best.user_attrs.get(k)
                for k in (
                    "median",
                    "p90",
                    "failures",
                    "failures_where_nmpc_feasible",
                    "ratios",
                    "input_rate",
                    "sampler",
                )
            },
            "params": best.params,
            "tuning": tuning,
        },
        "sampler": sampler,
        "scales": asdict(scales),
        "nmpc": nmpc,
        "nmpc_s": nmpc_s,
        "wall_s": time.perf_counter() - start,
    }


_WARM_START_MIN = 10  # WS-CMA-ES keeps the best 10 % of its source trials: at least one


def _sampler(optuna: Any, kind: str, seed: int, source: list[Any] | None = None) -> Any:
    """Optuna's TPE (multivariate, constant liar) or CMA-ES: from the box's centre, or
    warm-started from the complete trials ``source`` (Optuna's ``source_trials``, WS-CMA-ES,
    from 10 of them on; with fewer, started at the best one)."""
    if kind == "cmaes":
        import warnings

        options: dict[str, Any] = {}
        if source and len(source) >= _WARM_START_MIN:
            options["source_trials"] = source
        elif source:
            options["x0"] = min(source, key=lambda t: t.value).params
        with warnings.catch_warnings():  # source_trials is experimental, x0 deprecated in 4.9
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            warnings.simplefilter("ignore", FutureWarning)
            return optuna.samplers.CmaEsSampler(
                seed=seed, warn_independent_sampling=False, **options
            )
    return optuna.samplers.TPESampler(seed=seed, constant_liar=True, multivariate=True)


def _existing(optuna: Any, db: Path, name: str, seed: int, draws: int) -> list[Any]:
    """The trials already in the study (to seed a resumed sampler differently)."""
    if not db.is_file():
        return []
    try:
        study = optuna.load_study(
            study_name=study_name(name, int(seed), int(draws)), storage=_storage_url(db)
        )
    except KeyError:
        return []
    return list(study.trials)


class _Executor:
    """``run(tasks, fn) -> records`` in this process (one worker) or on a local Dask cluster
    through :func:`flatctl.studies.sweep.sweep`; a context manager that closes the cluster."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._stack = contextlib.ExitStack()
        self._client: Any = None

    def __enter__(self) -> Callable[[list[dict[str, Any]], Callable], list[dict[str, Any]]]:
        if self.workers > 1:
            from .cluster import local_cluster

            purpose = f"flatctl tune --workers {self.workers}"
            self._client = self._stack.enter_context(local_cluster(self.workers, purpose=purpose))
        return self.run

    def run(self, tasks: list[dict[str, Any]], fn: Callable) -> list[dict[str, Any]]:
        from .sweep import sweep

        if not tasks:
            return []
        records = sweep(
            tasks,
            fn,
            workers=1 if self._client is None else None,
            client=self._client,
            key=_task_key,
            progress=False,
            quiet=True,
        )
        # A task that raised is an error record of the sweep's: give it its draw (and trial).
        return [
            {**{k: task[k] for k in ("index", "trial") if k in task}, **record}
            for task, record in zip(tasks, records, strict=True)
        ]

    def __exit__(self, *exc: Any) -> None:
        self._stack.close()


def _task_key(task: dict[str, Any]) -> str:
    """A task's identity for the sweep: its fields, the scenario text by its digest."""
    return json.dumps({**task, "text": _digest(task["text"])}, sort_keys=True)
