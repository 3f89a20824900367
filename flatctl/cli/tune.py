"""``flatctl tune``: argument parsing and printing (the work is
:func:`flatctl.studies.tune.tune`)."""

from __future__ import annotations

import argparse
from typing import Any

from ..jsonfile import write_json
from .plugins import add_plugin_option

__all__ = ["add_commands", "cmd_tune"]


def cmd_tune(args: argparse.Namespace) -> int:
    """``flatctl tune``: see :func:`flatctl.studies.tune.tune`."""
    from ..studies.tune import tune

    report = tune(
        args.scenario,
        args.trials,
        draws=args.draws,
        seed=args.seed,
        out=args.out,
        storage=args.storage,
        t_final=args.t_final,
        workers=args.workers,
        sampler_seed=args.sampler_seed,
        timeout=args.timeout,
        sampler=args.sampler,
        tpe_trials=args.tpe_trials,
    )
    best = report["best"]
    print(
        f"study {report['study']} in {report['storage']}: {report['trials']} trials "
        f"({report['complete']} complete); this call {report['wall_s']:.1f} s "
        f"(NMPC on the training draws: {report['nmpc_s']:.1f} s, 0 when cached)"
    )
    print(
        f"best trial {best['number']}: objective {best['value']:.4f}, RMSE ratio IC-TVO/NMPC "
        f"median {best['median']:.4f}, p90 {best['p90']:.4f}, IC-TVO failures "
        f"{best['failures']} ({best['failures_where_nmpc_feasible']} where the NMPC kept every "
        f"constraint) on {args.draws} draws of seed {args.seed}; input rate "
        f"{'-' if best['input_rate'] is None else format(best['input_rate'], '.3g')} "
        f"(proposed by {best['sampler']})"
    )
    for section, keys in best["tuning"].items():
        print(f"  [{section}] " + ", ".join(f"{k} = {v}" for k, v in keys.items()))
    print(f"scenario {report['out']}")
    if args.json:
        write_json(args.json, report)
        print(f"json     {args.json}")
    return 0


def add_commands(subparsers: Any) -> None:
    """Add ``tune`` to the ``flatctl`` argument parser's subcommands."""
    p = subparsers.add_parser(
        "tune",
        help="search both layers' tuning with Optuna over a scenario's family draws",
        description="Optuna study (TPE, CMA-ES or TPE then CMA-ES) over a smooth, monotone "
        "family of tunings of both layers, in a box scaled by the reference's bandwidth; the "
        "objective is robust over D family draws (RMSE ratio IC-TVO/NMPC, failures heavily "
        "penalised, the input rate lightly; the NMPC runs cached). The study is kept in a "
        "SQLite file and resumed by the next call; the best tuning is written as a scenario file.",
    )
    p.add_argument("scenario", help="scenario file (TOML) with a [family] table")
    add_plugin_option(p)
    p.add_argument("--trials", type=int, required=True, help="new trials to run in this call")
    p.add_argument("--draws", type=int, default=8, help="training draws (default 8)")
    p.add_argument("--seed", type=int, default=0, help="seed of the training draws (default 0)")
    p.add_argument("--out", default=None, help="tuned scenario file (default <stem>_tuned.toml)")
    p.add_argument("--storage", default=None, help="study SQLite file (default <out>.db)")
    p.add_argument("--t-final", type=float, default=None, dest="t_final", help="run length in s")
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="trials per batch on a local Dask cluster of this many processes (default 1: "
        "serial, in this process)",
    )
    p.add_argument(
        "--sampler-seed", type=int, default=0, dest="sampler_seed", help="the sampler's seed"
    )
    p.add_argument(
        "--sampler",
        choices=("tpe", "cmaes", "tpe+cmaes"),
        default="tpe",
        help="Optuna's TPE (default), its CMA-ES, or TPE for --tpe-trials complete trials and "
        "then CMA-ES from the best of them",
    )
    p.add_argument(
        "--tpe-trials",
        type=int,
        default=20,
        dest="tpe_trials",
        help="with --sampler tpe+cmaes: complete trials before CMA-ES takes over (default 20)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=None,
        help="seconds of search after which no new trial starts (fewer than --trials may run)",
    )
    p.add_argument("--json", metavar="FILE", help="write the report as JSON")
    p.set_defaults(func=cmd_tune)
