"""The search of ``flatctl tune``: batches of trials asked and told, the best tuning written as
a scenario file, and the search's report.
"""

from __future__ import annotations

import sys
import time
import tomllib
from dataclasses import asdict
from pathlib import Path
from typing import Any

from ...errors import ConfigurationError, ScenarioError
from ...extras import import_extra
from ...scenario.builder import build_scenario
from .executor import _Executor
from .runs import _ictvo_task, nmpc_records
from .score import objective
from .space import scales_of, suggest_tuning, tuning_of
from .study import SAMPLERS, _existing, _sampler, _storage_url, study_name
from .tuned import _scenario_text, tuned_tables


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
