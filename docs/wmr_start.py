"""How IC-TVO and the NMPC start on family draws of the WMR scenario (the first 2 s).

Runs both controllers (no JIT) on draws of a scenario's ``[family]`` (default: the bundled
``wmr_paper``, draws 7:0 7:4 7:5 7:9 0:1 0:2 0:6, seed:index) and prints per draw: the RMS
position error over the first 2 s, the whole run's RMSE, the lowest speed in the first second
and the error at 1 s, NMPC / IC-TVO; with ``--detail``, both runs every 0.05-0.5 s of the first
second and a half (speed, heading, applied inputs, error). docs/tuning.md ("The misaligned
start") quotes these numbers.

Usage: ``python docs/wmr_start.py [--scenario FILE] [--detail] [SEED:INDEX ...]``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import flatctl as fc
from flatctl.baselines import NMPC
from flatctl.scenario.builder import build_scenario
from flatctl.studies.tune.runs import _draw_tables

DRAWS = ("7:0", "7:4", "7:5", "7:9", "0:1", "0:2", "0:6")
DETAIL = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5)  # s


def start_stats(result: fc.Result) -> tuple[float, float, float, float]:
    """RMS error over [0, 2) s, RMSE, lowest speed over [0, 1) s, error at 1 s."""
    t = result.times
    err = np.linalg.norm(result.y - result.reference, axis=1)
    i1, i2 = np.searchsorted(t, 1.0), np.searchsorted(t, 2.0)
    return (
        float(np.sqrt(np.mean(err[:i2] ** 2))),
        float(np.sqrt(np.mean(err**2))),
        float(result.states[:i1, 3].min()),
        float(err[i1]),
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("draws", nargs="*", default=list(DRAWS))
    parser.add_argument("--scenario", default=str(fc.bundled_scenario("wmr_paper")))
    parser.add_argument("--detail", action="store_true")
    args = parser.parse_args(argv)
    text = Path(args.scenario).read_text()
    print(
        "draw | RMS error 0-2 s | RMSE | lowest speed, first second | error at 1 s (NMPC / IC-TVO)"
    )
    for draw in args.draws:
        seed, index = (int(p) for p in draw.split(":"))
        tables = _draw_tables(text, seed, index, args.scenario)
        tables.setdefault("simulation", {})["jit"] = False
        scenario = build_scenario(tables, f"{args.scenario} [draw {draw}]")
        x0, t_final = scenario.x0, scenario.t_final
        runs = {
            "NMPC": fc.simulate(NMPC.from_scenario(scenario, jit=False), x0, t_final),
            "IC-TVO": fc.simulate(scenario.cascade, x0, t_final, **scenario.simulation),
        }
        n, c = (start_stats(r) for r in runs.values())
        print(
            f"{draw} | {n[0]:.3f} / {c[0]:.3f} | {n[1]:.3f} / {c[1]:.3f} | {n[2]:.2f} / {c[2]:.2f}"
            f" | {n[3]:.3f} / {c[3]:.3f}",
            flush=True,
        )
        if args.detail:
            for name, r in runs.items():
                err = np.linalg.norm(r.y - r.reference, axis=1)
                for t in DETAIL:
                    i = int(np.argmin(np.abs(r.times - t)))
                    s, th = r.states[i, 3], r.states[i, 2]
                    a, w = r.u[i]
                    print(
                        f"  {name:6s} t {r.times[i]:.2f} s {s:.3f} th {th:.3f} a {a:5.2f} "
                        f"w {w:5.2f} error {err[i]:.3f}"
                    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
