"""``flatctl compare`` and ``flatctl bench``: argument parsing and printing.

The work is done by :mod:`flatctl.studies.compare` (IC-TVO and the NMPC side by side on one
scenario),
:mod:`flatctl.studies.bench` (the scaling suite) and :mod:`flatctl.studies.family` (scenario
families).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..errors import ConfigurationError
from ..jsonfile import write_json
from .plugins import add_plugin_option

__all__ = ["add_commands"]

_SOLVERS = ("ipopt", "fatrop", "sqpmethod")


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def _print_compare(payload: dict[str, Any], details: dict[str, Any]) -> None:
    sc, ic, nm = details["scenario"], payload["ictvo"], payload["nmpc"]
    r_nm = details["results"]["nmpc"]
    stats = details["nmpc"]
    units = details["results"]["ictvo"].rmse_units()
    head = (
        f"{payload['scenario']} ({type(sc.system).__name__}), {details['t_final']:g} s; "
        f"median of {details['repeats']} whole runs after a warm-up, one process"
    )
    nm_name = (
        f"NMPC ({details['solver']}, N={r_nm.meta['horizon']}, "
        f"{1 / r_nm.meta['dt']:.0f} Hz, hold {r_nm.meta['hold_constraints']})"
    )
    rows = [
        (
            f"RMSE ({units})" if units else "RMSE",
            _fmt(ic["rmse"], ".4f"),
            _fmt(nm["rmse"], ".4f"),
        ),
        (
            "max violation, 1 kHz",
            _fmt(ic["max_violation"], ".3g"),
            _fmt(nm["max_violation"], ".3g"),
        ),
        ("max violation, NMPC nodes", "-", _fmt(stats["max_node_violation"], ".3g")),
        ("whole-run wall (ms)", _fmt(1e3 * ic["wall_s"], ".2f"), _fmt(1e3 * nm["wall_s"], ".1f")),
        ("per-solve median (ms)", "-", f"{nm['per_step_ms']:.2f} ({stats['solves']} solves)"),
        ("failed solves", "-", f"{nm['failures']} of {stats['solves']}"),
        (
            "warm-up incl. build (s)",
            _fmt(details["first_s"]["ictvo"], ".2f"),
            _fmt(details["first_s"]["nmpc"], ".2f"),
        ),
    ]
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len("IC-TVO"), *(len(r[1]) for r in rows))
    print(head)
    print(f"{'':<{w0}}  {'IC-TVO':>{w1}}  {nm_name}")
    for name, a, b in rows:
        print(f"{name:<{w0}}  {a:>{w1}}  {b}")
    print(f"wall-time ratio NMPC / IC-TVO: {payload['ratio_wall']:.1f}x")
    rmse_ic, rmse_nm = payload["ictvo"]["rmse"], payload["nmpc"]["rmse"]
    if rmse_ic is not None and rmse_nm:
        ratio = rmse_ic / rmse_nm
        print(f"RMSE ratio IC-TVO / NMPC: {ratio:.3f} ({100 * (ratio - 1):+.1f} %)")
    cb = payload.get("cbf_qp")
    if cb is not None:
        r_cb = details["results"].get("cbf_qp")
        if cb["completed"]:
            meta = r_cb.meta
            poles = ", ".join(f"{p:.3g}" for p in meta["poles"])
            print(
                f"CBF-QP ({meta['qp_solver']}, {1 / meta['dt']:.0f} Hz, poles {poles}): RMSE "
                f"{_fmt(cb['rmse'], '.4f')}, max violation {_fmt(cb['max_violation'], '.3g')}, "
                f"wall {_fmt(1e3 * cb['wall_s'], '.1f')} ms, per sample "
                f"{_fmt(cb['per_step_ms'], '.3f')} ms, {cb['failures']} samples needed slack"
            )
            if cb.get("rmse_ratio_nmpc") is not None:
                print(f"RMSE ratio CBF-QP / NMPC: {cb['rmse_ratio_nmpc']:.3f}")
        else:
            print(f"CBF-QP failed: {cb['error']}")
    fleet = payload.get("fleet")
    if fleet is not None:
        ic, nm = fleet["ictvo"], fleet["nmpc"]
        print(
            f"fleet: {fleet['robots']} robots, {fleet['coupled_pairs']} coupled pairs; smallest "
            f"separation margin IC-TVO {_fmt(ic['min_separation_margin'], '.3f')} / NMPC "
            f"{_fmt(nm['min_separation_margin'], '.3f')} m, disc clearance IC-TVO "
            f"{_fmt(ic['min_clearance_margin'], '.3f')} / NMPC "
            f"{_fmt(nm['min_clearance_margin'], '.3f')} m (1 kHz samples)"
        )
        print(
            f"fleet RMSE IC-TVO {_fmt(ic['rmse'], '.4f')} / NMPC {_fmt(nm['rmse'], '.4f')} m: "
            f"ratio {_fmt(fleet['rmse_ratio'], '.2f')}"
        )
    for f in details["figures"]:
        print(f"figure  {f}")


def _side(entry: dict[str, Any]) -> str:
    if not entry.get("completed"):
        error = entry.get("error", "not run")
        when = entry.get("error_time")
        return error.split(":")[0] + (f" at {when:.2f} s" if when is not None else "")
    return f"RMSE {_fmt(entry.get('rmse'), '.4f')}, max {_fmt(entry.get('max_violation'), '.2g')}"


def _print_draw(r: dict[str, Any]) -> None:
    if "error" in r:
        print(f"  draw {r['index']:3d}: {r['error']}", flush=True)
        return
    flag = (
        "  IC-TVO failed where the NMPC kept every constraint"
        if r["ictvo_failed_where_nmpc_feasible"]
        else ""
    )
    print(
        f"  draw {r['index']:3d}: {_side(r['ictvo']):<36} | {_side(r['nmpc']):<36} "
        f"| {_side(r['cbf_qp']) if 'cbf_qp' in r else '-':<36} "
        f"ratio {_fmt(r['rmse_ratio'], '.3f')}, CBF-QP {_fmt(r.get('cbf_qp_rmse_ratio'), '.3f')}"
        f"{flag}",
        flush=True,
    )


def _print_family(payload: dict[str, Any]) -> None:
    print(f"IC-TVO failures: {payload['ictvo_failures']} of {payload['draws']}")
    print(f"NMPC failures:   {payload['nmpc_failures']} of {payload['draws']}")
    print(
        "IC-TVO failures where the NMPC completed within 1e-3 of every constraint: "
        f"{payload['ictvo_failures_where_nmpc_feasible']}"
    )
    print(
        f"RMSE ratio IC-TVO / NMPC (draws both complete): median "
        f"{_fmt(payload['rmse_ratio_median'], '.3f')}, 90th percentile "
        f"{_fmt(payload['rmse_ratio_p90'], '.3f')}"
    )
    print(f"wall-time ratio NMPC / IC-TVO (summed): {_fmt(payload['ratio_wall'], '.1f')}x")
    if "cbf_qp_failures" in payload:
        print(
            f"CBF-QP failures: {payload['cbf_qp_failures']} of {payload['draws']} "
            f"({payload['cbf_qp_infeasible_qp']} infeasible QP; "
            f"{payload['cbf_qp_failures_where_nmpc_feasible']} where the NMPC kept every "
            "constraint)"
        )
        print(
            f"RMSE ratio CBF-QP / NMPC: median {_fmt(payload['cbf_qp_rmse_ratio_median'], '.3f')}"
            f", 90th percentile {_fmt(payload['cbf_qp_rmse_ratio_p90'], '.3f')}"
        )
        walls = [payload[f"{k}_wall_s_median"] for k in ("ictvo", "nmpc", "cbf_qp")]
        print(
            "median wall per draw (s): IC-TVO {}, NMPC {}, CBF-QP {}".format(
                *(_fmt(w, ".3f") for w in walls)
            )
        )


def _cmd_family(args: argparse.Namespace) -> int:
    from ..studies.family import run_family

    path = Path(args.scenario)
    if not path.is_file():
        raise ConfigurationError(f"no scenario file at {path}")
    print(
        f"{path.stem}: {args.family} family draws, seed {args.seed} (IC-TVO | NMPC | CBF-QP)",
        flush=True,
    )
    payload = run_family(
        path.read_text(),
        args.family,
        args.seed,
        path=str(path),
        t_final=args.t_final,
        jit=False if args.no_jit else None,
        on_record=_print_draw,
        workers=args.workers,
    )
    _print_family(payload)
    if args.json:
        write_json(args.json, payload, allow_nan=False)
        print(f"json    {args.json}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    """``flatctl compare``: see :func:`flatctl.studies.compare.compare_scenario` and, with
    ``--family``, :func:`flatctl.studies.family.run_family`."""
    if args.family is not None:
        if args.family < 1:
            raise ConfigurationError(f"compare: --family must be >= 1, got {args.family}")
        return _cmd_family(args)
    if args.repeats < 1:
        raise ConfigurationError(f"compare: --repeats must be >= 1, got {args.repeats}")
    from ..studies.compare import compare_scenario

    payload, details = compare_scenario(
        args.scenario,
        repeats=args.repeats,
        solver=args.solver,
        t_final=args.t_final,
        out=Path(args.out),
        jit=False if args.no_jit else None,
        hold=args.hold,
        gif=args.gif,
    )
    _print_compare(payload, details)
    if args.json:
        write_json(args.json, payload, allow_nan=False)
        print(f"json    {args.json}")
    return 0


def _case_line(entry: dict[str, Any]) -> str:
    if "skipped" in entry:
        return f"{entry['name']:<24} skipped: {entry['skipped']}"
    if "error" in entry:
        return f"{entry['name']:<24} error: {entry['error']}"
    if "ictvo_sweep_wall_s" in entry:
        return (
            f"{entry['name']:<24} {entry['robots']} independent runs on {entry['workers']} "
            f"worker(s): {entry['ictvo_sweep_wall_s']:.2f} s (mean run "
            f"{1e3 * entry['run_mean_s']:.1f} ms), failed {entry['failed']}"
        )
    if "speedup" in entry:
        return (
            f"{entry['name']:<24} 1 worker {entry['serial_s']:.1f} s, {entry.get('workers', 2)} "
            f"workers {entry['parallel_s']:.1f} s: speed-up {entry['speedup']:.2f}x "
            f"(same records: {entry['same_records']})"
        )
    ic, nm, ratio = entry["ictvo_wall_s"], entry["nmpc_wall_s"], entry["ratio"]
    parts = [f"{entry['name']:<24}", f"IC-TVO {1e3 * ic:9.2f} ms"]
    if entry.get("ictvo_wall_min_s") is not None:
        parts.append(f"(min {1e3 * entry['ictvo_wall_min_s']:.2f})")
    parts.append(f"NMPC {1e3 * nm:9.1f} ms" if nm is not None else f"NMPC {'-':>9}   ")
    parts.append(f"ratio {ratio:7.1f}x" if ratio is not None else f"ratio {'-':>7} ")
    rm_ic, rm_nm = entry.get("ictvo_rmse"), entry.get("nmpc_rmse")
    unit = entry.get("rmse_units", "")
    parts.append(f"RMSE {_fmt(rm_ic, '.4f')} / {_fmt(rm_nm, '.4f')} {unit}".rstrip())
    if entry.get("ictvo_cpu_s") is not None:
        cpu = f"CPU IC-TVO {1e3 * entry['ictvo_cpu_s']:.1f} ms"
        if entry.get("nmpc_cpu_s") is not None:
            cpu += f" / NMPC {1e3 * entry['nmpc_cpu_s']:.0f} ms ({entry['ratio_cpu']:.1f}x)"
        parts.append(cpu)
    if entry.get("nmpc_failures"):
        parts.append(f"NMPC failures {entry['nmpc_failures']}")
    if entry.get("ictvo_steps"):
        parts.append(
            f"steps/RHS/Jac {entry['ictvo_steps']}/{entry['ictvo_rhs']}/{entry['ictvo_jacobians']}"
        )
    if "min_separation_margin" in entry:
        parts.append(
            f"margins sep {entry['min_separation_margin']:.3f} / clear "
            f"{entry['min_clearance_margin']:.3f} m"
        )
    if "ictvo_loop_wall_s" in entry:
        loop_ms = 1e3 * entry["ictvo_loop_wall_s"]
        parts.append(f"(IC-TVO as {entry['robots']} separate runs: {loop_ms:.1f} ms)")
    return "  ".join(parts)


def cmd_bench(args: argparse.Namespace) -> int:
    """``flatctl bench``: see :func:`flatctl.studies.bench.run_bench`."""
    print("case                      times: median (min) whole runs after a warm-up, one process")
    from ..studies.bench import run_bench

    payload = run_bench(
        quick=args.quick,
        repeats=args.repeats,
        solver=args.solver,
        on_case=lambda entry: print(_case_line(entry), flush=True),
        only=args.only,
        fleet_sizes=tuple(args.robots) if args.robots else None,
    )
    if args.json:
        write_json(args.json, payload, allow_nan=False)
        print(f"json    {args.json}")
    return 0


# ----------------------------------------------------------------------------- commands
def add_commands(subparsers: Any) -> None:
    """Add ``compare`` and ``bench`` to the ``flatctl`` argument parser's subcommands."""
    p = subparsers.add_parser(
        "compare",
        help="IC-TVO, NMPC and CBF-QP on one scenario, side by side: one table, Fig. 2 and 3",
        description="Run IC-TVO, the NMPC and the CBF-QP baselines on the same scenario in one "
        "process; each is timed as the median of N whole runs after a warm-up. JSON: {scenario, "
        "ictvo: {rmse, max_violation, wall_s}, nmpc: {rmse, max_violation, wall_s, per_step_ms, "
        "failures}, ratio_wall, cbf_qp: {completed, feasible, rmse, max_violation, wall_s, "
        "per_step_ms, failures, rmse_ratio_nmpc | error, error_time}}; the CBF-QP baseline "
        "(flatctl.baselines.CBFQP) runs beside the NMPC. On a fleet scenario ([fleet], "
        "docs/fleets.md) the NMPC solves the stacked problem with the true distances, the JSON "
        "gains fleet: {robots, coupled_pairs, ictvo: {min_separation_margin, "
        "min_clearance_margin, rmse}, nmpc: {...}, rmse_ratio} and the figures are the fleet's: "
        "each controller's paths fading in time with the discs and its inputs against their "
        "bounds, both controllers' smallest distance and clearance against their limits "
        "(--gif: each one's animation too).",
    )
    p.add_argument("scenario", help="scenario file (TOML)")
    add_plugin_option(p)
    p.add_argument(
        "--family",
        type=int,
        default=None,
        metavar="N",
        help="run N draws of the scenario's [family] instead (one run of each controller per "
        "draw); JSON: {draws, ictvo_failures, nmpc_failures, "
        "ictvo_failures_where_nmpc_feasible, rmse_ratio_median, rmse_ratio_p90, ratio_wall, "
        "cbf_qp_failures, cbf_qp_infeasible_qp, cbf_qp_failures_where_nmpc_feasible, "
        "cbf_qp_rmse_ratio_median, cbf_qp_rmse_ratio_p90, ictvo_wall_s_median, "
        "nmpc_wall_s_median, cbf_qp_wall_s_median, per_draw}",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the family draws (default 0)")
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="W",
        help="with --family: run the draws on a local Dask cluster of W worker processes "
        "(flatctl.sweep; 1: in this process); default: one after the other, no Dask",
    )
    p.add_argument("--json", metavar="FILE", help="write the metrics as JSON")
    p.add_argument(
        "--out", default="flatctl-out", help="folder for the figures (default ./flatctl-out)"
    )
    p.add_argument("--repeats", type=int, default=5, help="timed runs after a warm-up (default 5)")
    p.add_argument(
        "--solver", choices=_SOLVERS, default=None, help="NMPC solver (default: the scenario's)"
    )
    p.add_argument(
        "--t-final",
        type=float,
        default=None,
        dest="t_final",
        help="run length in s (default: the scenario's)",
    )
    p.add_argument(
        "--no-jit",
        action="store_true",
        dest="no_jit",
        help="no JIT compilation, whatever the scenario says",
    )
    p.add_argument(
        "--hold",
        choices=("all", "bounds", "none"),
        default=None,
        help="where the NMPC's held input must meet the input constraints: both ends "
        "of each hold interval (all, default), bounds only, or the samples only",
    )
    p.add_argument(
        "--gif",
        action="store_true",
        help="on a fleet scenario: also write each controller's animation (GIF, Pillow)",
    )
    p.set_defaults(func=cmd_compare)
    b = subparsers.add_parser(
        "bench",
        help="benchmark suite: scenarios, constraint count, run length, batch size",
        description="Each case runs IC-TVO and NMPC side by side in one process (median of whole "
        "runs after a warm-up). JSON: {cases: [{name, ictvo_wall_s, nmpc_wall_s, ratio, ...}]}; "
        "null where a controller was not run.",
    )
    b.add_argument("--json", metavar="FILE", help="write the cases as JSON")
    b.add_argument("--quick", action="store_true", help="short runs and small sizes (tests)")
    b.add_argument("--repeats", type=int, default=None, help="timed runs per case (default 3)")
    b.add_argument("--solver", choices=_SOLVERS, default="ipopt", help="NMPC solver")
    b.add_argument(
        "--only",
        nargs="+",
        metavar="CASE",
        default=None,
        help="run only these cases (e.g. wmr_paper wmr_horizon_50s; fleet: the fleet_coupled_N "
        "cases); the build table only with build_table",
    )
    b.add_argument(
        "--robots", type=int, nargs="+", default=None, help="fleet sizes (default 2 4 8 16 32)"
    )
    b.set_defaults(func=cmd_bench)
