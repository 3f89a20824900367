"""``flatctl campaign``: run generated scenarios and count silent violations and errors by class."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..jsonfile import write_json

__all__ = ["add_commands", "cmd_campaign"]


def cmd_campaign(args: argparse.Namespace) -> int:
    """Run the campaign; print the table; exit 1 when a silent violation was found."""
    from ..errors import ConfigurationError
    from ..studies.campaign import format_report, run_campaign
    from ..studies.cluster import parse_workers

    if args.n < 0:
        print("flatctl campaign: --n must be >= 0", file=sys.stderr)
        return 2
    if args.resume and not args.records:
        raise ConfigurationError("flatctl campaign: --resume needs --records FILE")
    workers = parse_workers(args.workers)
    if args.fleet:
        if args.tuning == "drawn" or args.nmpc_from:
            raise ConfigurationError(
                "flatctl campaign --fleet: --tuning is defaults or wmr, and --nmpc-from is for "
                "single-robot campaigns"
            )
        return _fleet(args, workers)
    if args.tuning == "wmr":
        raise ConfigurationError(
            "flatctl campaign: --tuning wmr is for --fleet campaigns only (single-robot "
            "campaigns: drawn or defaults)"
        )
    if args.nmpc_from and not args.against_nmpc:
        raise ConfigurationError("flatctl campaign: --nmpc-from needs --against-nmpc")
    if args.measure:
        return _measure(args, workers or 2)
    progress = None
    if args.verbose:

        def progress(i: int, record: dict[str, Any]) -> None:
            what = record.get("error") or (
                "; ".join(record["problems"]) if record["status"] == "violation" else "ok"
            )
            if record.get("class"):
                what += f" [{record['class']}]"
            print(
                f"run {record['index']:>6} {record['system']:<18} "
                f"{record['wall_s'] * 1e3:7.0f} ms  {what}",
                flush=True,
            )

    report = run_campaign(
        args.n,
        args.seed,
        progress=progress,
        workers=workers,
        scheduler=args.scheduler,
        records=args.records,
        resume=args.resume,
        against_nmpc=args.nmpc_on if args.against_nmpc else None,
        show_progress=None if not args.verbose else False,
        quiet=False,
        batch=args.batch,
        tuning=args.tuning or "drawn",
        nmpc_from=args.nmpc_from,
    )
    print(format_report(report))
    if args.records:
        print(f"records         {args.records}")
    if args.json:
        write_json(Path(args.json), report)
        print(f"report          {args.json}")
    return 0 if report["violations"] == 0 else 1


def _fleet(args: argparse.Namespace, workers: int | None) -> int:
    """``--fleet``: the fleet campaign; exit 1 when a silent violation was found."""
    from ..errors import ConfigurationError
    from ..studies.campaign.fleet import format_fleet_report, run_fleet_campaign

    for flag, given in (("--against-nmpc", args.against_nmpc), ("--measure", args.measure)):
        if given:
            raise ConfigurationError(
                f"flatctl campaign: {flag} is not available with --fleet (the stacked NMPC takes "
                "a minute per fleet run: flatctl compare and flatctl bench --only fleet run it)"
            )
    progress = None
    if args.verbose:

        def progress(i: int, record: dict[str, Any]) -> None:
            if record["status"] == "ok":
                what = (
                    f"ok, margins {record['min_separation_margin']:.3f} / "
                    f"{record.get('min_clearance_margin') or float('nan'):.3f} m, RMSE "
                    f"{record['rmse']:.4f} m"
                )
            elif record["status"] == "violation":
                what = "; ".join(record["problems"])
            else:
                what = f"{record['error']} ({record.get('agent')}, t = {record.get('time')})"
            print(
                f"run {record['index']:>6} {record['system']:<10} "
                f"{record.get('controller')!s:<14}{record['wall_s'] * 1e3:7.0f} ms  {what}",
                flush=True,
            )

    report = run_fleet_campaign(
        args.n,
        args.seed,
        tuning=args.tuning or "defaults",
        progress=progress,
        workers=workers,
        scheduler=args.scheduler,
        records=args.records,
        resume=args.resume,
        show_progress=None if not args.verbose else False,
        quiet=False,
        batch=args.batch,
    )
    report["command"] = _fleet_command(args)
    print(format_fleet_report(report))
    if args.records:
        print(f"records         {args.records}")
    if args.json:
        write_json(Path(args.json), report)
        print(f"report          {args.json}")
    return 0 if report["violations"] == 0 else 1


def _fleet_command(args: argparse.Namespace) -> str:
    """The command line that reruns this fleet campaign (its results, not its wall times)."""
    parts = ["flatctl campaign --fleet", f"--n {args.n}", f"--seed {args.seed}"]
    if args.tuning:
        parts.append(f"--tuning {args.tuning}")
    for flag, value in (("--workers", args.workers), ("--records", args.records)):
        if value:
            parts.append(f"{flag} {value}")
    if args.json:
        parts.append(f"--json {args.json}")
    return " ".join(parts)


def _measure(args: argparse.Namespace, workers: int) -> int:
    """``--measure``: the campaign on 1 worker and on ``workers``; speed-up and overhead."""
    from ..studies.campaign import measure_sweep

    m = measure_sweep(args.n, args.seed, workers)
    print(
        f"campaign of {m['runs']} runs (seed {m['seed']}) on a {m['cores']}-core machine, "
        f"load {m['load_before']:.1f} before, {m['load_after']:.1f} after"
    )
    print(f"1 worker (in process)      {m['serial_s']:8.1f} s")
    print(
        f"{m['workers']} workers (local cluster)  {m['parallel_s']:8.1f} s   speed-up "
        f"{m['speedup']:.2f}x ({m['speedup_with_start']:.2f}x with the cluster start, "
        f"{m['cluster_start_s']:.1f} s)"
    )
    print(
        f"per run: {m['run_ms']:.0f} ms of work in process, {m['run_ms_parallel']:.0f} ms on a "
        f"cluster worker; executor overhead {m['overhead_ms_cluster']:.2f} ms per run on the "
        f"cluster, {m['overhead_ms_in_process']:.2f} ms in process (record written)"
    )
    print(f"same records on 1 and {m['workers']} workers: {m['same_records']}")
    if args.json:
        write_json(Path(args.json), m)
        print(f"report          {args.json}")
    return 0 if m["same_records"] else 1


def add_commands(subparsers: Any) -> None:
    """Register ``flatctl campaign`` on the main parser's subcommands."""
    p = subparsers.add_parser(
        "campaign",
        help="run N generated scenarios; report silent violations and errors by class",
        description=(
            "Run N hypothesis-style generated scenarios (random plug-in, constraints containing "
            "the start, smooth reference, gains and barrier schedules, input limits) and check "
            "every error-free run for constraint values >= 0 or a singular state: a silent "
            "violation. Exit status 1 if there is any. The runs are Dask tasks: a local "
            "cluster of one worker process per core by default, in this process with "
            "--workers 1, or a running scheduler with --scheduler; each record is appended to "
            "--records as its run finishes, and --resume continues an interrupted campaign. "
            "With --fleet: random fleet problems instead (2 to 4 wheeled robots swapping across "
            "a circle or a square, jittered starts and paths, 0 to 2 moving discs of random "
            "radius and path, random input and speed limits, the centralized or the "
            "decentralized cascade; docs/fleets.md), each checked for every constraint of "
            "every cascade and for the true pairwise distances and disc clearances at every "
            "1 kHz sample; the same executor, records, --resume and exit status."
        ),
    )
    p.add_argument("--n", type=int, default=100, help="number of runs (default 100)")
    p.add_argument("--seed", type=int, default=0, help="seed of the generator (default 0)")
    p.add_argument("--json", metavar="FILE", help="write the report as JSON to FILE")
    p.add_argument(
        "--records",
        metavar="FILE",
        help="append one JSON line per run to FILE as runs finish (JSON lines)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="keep the runs already in --records and run only the missing ones",
    )
    p.add_argument(
        "--workers",
        metavar="N",
        help="worker processes of a local Dask cluster (default: one per core; 1: no cluster)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run on an existing Dask scheduler, e.g. tcp://host:8786 (instead of a local one)",
    )
    p.add_argument(
        "--batch",
        type=int,
        default=1,
        metavar="K",
        help="runs per Dask task (default 1; 10-100 on a large cluster spares the scheduler)",
    )
    p.add_argument(
        "--against-nmpc",
        action="store_true",
        help=(
            "also run the NMPC baseline (bundled [nmpc] settings) and classify each IC-TVO "
            "failure as feasible (the NMPC keeps every constraint within 1e-3) or infeasible"
        ),
    )
    p.add_argument(
        "--nmpc-on",
        choices=("all", "failures"),
        default="all",
        help=(
            "with --against-nmpc: run the NMPC on every run (default; gives the RMSE ratio on "
            "runs both complete, ~0.5-1.5 s each) or only where IC-TVO raised"
        ),
    )
    p.add_argument(
        "--measure",
        action="store_true",
        help=(
            "time the campaign on 1 worker and on --workers N (default 2): wall times, "
            "speed-up and the executor's per-task overhead"
        ),
    )
    p.add_argument(
        "--fleet",
        action="store_true",
        help=(
            "run the fleet campaign (flatctl.studies.campaign.fleet): random fleet swaps among "
            "moving discs; the report's table is by layout"
        ),
    )
    p.add_argument(
        "--tuning",
        choices=("drawn", "defaults", "wmr"),
        default=None,
        help=(
            "the layers' tuning. Single robots: drawn (default: random poles, gains, barrier "
            "schedules and integrator settings, a stress test of the invariants) or defaults "
            "(the same problems, the layers built with no tuning argument: what a new robot "
            "gets). With --fleet: defaults (default, what the fleet scenarios use) or the "
            "single-robot WMR scenario's (wmr, for comparison)"
        ),
    )
    p.add_argument(
        "--nmpc-from",
        metavar="FILE",
        default=None,
        help=(
            "with --against-nmpc: reuse the NMPC runs of an earlier --against-nmpc campaign of "
            "the same seed (its --records file; the problems are the same whatever --tuning), "
            "running the NMPC only where the file has none"
        ),
    )
    p.add_argument("--verbose", action="store_true", help="one line per run")
    p.set_defaults(func=cmd_campaign)
