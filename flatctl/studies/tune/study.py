"""The Optuna study of ``flatctl tune``: its storage, its fixed name, its trials and its
samplers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

SAMPLERS = ("tpe", "cmaes", "tpe+cmaes")


# ----------------------------------------------------------------------------- the study
def _storage_url(path: Path) -> str:
    return f"sqlite:///{path.resolve()}"


def study_name(scenario_name: str, seed: int, draws: int) -> str:
    """The study's fixed name: scenario name, training seed and number of draws."""
    return f"flatctl-tune:{scenario_name}:seed={seed}:draws={draws}"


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
