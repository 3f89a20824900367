"""The CBF-QP baseline on a scenario family's draws, beside a family run's IC-TVO and NMPC.

``flatctl compare FILE --family N --seed S`` runs all three controllers on each draw. This script
runs only the CBF-QP baseline (:class:`flatctl.baselines.CBFQP`, its defaults) on the same draws
and takes IC-TVO's and the NMPC's records of each draw from an earlier ``flatctl compare --family
... --json`` file, so that the baseline can be measured on 50 draws without rerunning the NMPC.
The records of a draw depend on the draw only (scenario text, seed, index); ``--check-nmpc K``
reruns the NMPC on the first ``K`` draws and stops if its RMSE differs from the file's (a stale
file). The output has the fields of the family summary (:func:`flatctl.studies.family.summarize`,
the ``cbf_qp_*`` ones included).

Usage::

    python docs/cbf_qp_family.py scenarios/wmr_paper.toml --draws 50 --seed 99 \\
        --against docs/results/family_wmr.json --json docs/results/cbf_qp_wmr.json --check-nmpc 1

``--set KEY=VALUE`` passes a :class:`~flatctl.baselines.CBFQP` keyword (VALUE in JSON), e.g.
``--set slack=true`` for the softened filter.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import flatctl as fc
from flatctl.baselines import CBFQP, NMPC
from flatctl.jsonfile import write_json
from flatctl.studies.family import FEASIBLE_TOLERANCE, _run, draw_scenario, summarize


def cbf_record(text: str, seed: int, index: int, path: str, options: dict) -> dict:
    """The CBF-QP run of one draw, as the family's per-draw ``cbf_qp`` record."""
    scenario = draw_scenario(text, seed, index, path)
    try:
        controller = CBFQP.from_scenario(scenario, **options)
    except fc.FlatctlError as exc:
        return {"completed": False, "error": f"{type(exc).__name__}: {exc}"}
    return _run(controller, scenario, scenario.t_final, {})


def merged(record: dict, cbf: dict) -> dict:
    """A family record with the CBF-QP's fields added as :class:`DrawTask` adds them."""
    out = dict(record, cbf_qp=cbf)
    nm = record.get("nmpc", {})
    nmpc_feasible = bool(record.get("nmpc_feasible"))
    ok = bool(cbf.get("completed")) and (cbf.get("max_violation") or 0.0) <= FEASIBLE_TOLERANCE
    out["cbf_qp_feasible"] = ok
    out["cbf_qp_failed_where_nmpc_feasible"] = nmpc_feasible and not ok
    both = ok and nm.get("completed") and cbf.get("rmse") and nm.get("rmse")
    out["cbf_qp_rmse_ratio"] = cbf["rmse"] / nm["rmse"] if both else None
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario")
    parser.add_argument("--draws", type=int, default=50)
    parser.add_argument("--seed", type=int, default=99)
    parser.add_argument("--against", required=True, help="a flatctl compare --family JSON file")
    parser.add_argument("--json", required=True, help="the merged summary to write")
    parser.add_argument("--check-nmpc", type=int, default=1, dest="check_nmpc")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a CBFQP keyword, VALUE in JSON (e.g. --set slack=true)",
    )
    args = parser.parse_args(argv)
    options = {}
    for item in args.set:
        key, _, value = item.partition("=")
        options[key] = json.loads(value)
    path = Path(args.scenario)
    text = path.read_text()
    family = json.loads(Path(args.against).read_text())
    by_index = {r["index"]: r for r in family["per_draw"] if r.get("seed") == args.seed}
    missing = [i for i in range(args.draws) if i not in by_index]
    if missing:
        print(f"{args.against} has no record of seed {args.seed}, draws {missing}")
        return 2
    for i in range(min(args.check_nmpc, args.draws)):
        scenario = draw_scenario(text, args.seed, i, str(path))
        fresh = _run(NMPC.from_scenario(scenario), scenario, scenario.t_final, {})
        stored = by_index[i]["nmpc"]
        if not math.isclose(fresh.get("rmse") or 0, stored.get("rmse") or 0, rel_tol=1e-4):
            print(f"draw {i}: the NMPC's RMSE is {fresh.get('rmse')}, the file has "
                  f"{stored.get('rmse')}: {args.against} is not of this scenario")  # fmt: skip
            return 1
        print(f"draw {i}: NMPC RMSE {fresh['rmse']:.6f} as in {args.against}", flush=True)
    records = []
    start = time.perf_counter()
    for i in range(args.draws):
        record = merged(by_index[i], cbf_record(text, args.seed, i, str(path), options))
        cb = record["cbf_qp"]
        state = (
            f"RMSE {cb['rmse']:.4f}, max {cb['max_violation']:.2g}"
            if cb.get("completed")
            else cb.get("error", "").split(":")[0] + f" at {cb.get('error_time')}"
        )
        print(f"draw {i:3d}: CBF-QP {state}; ratio {record['cbf_qp_rmse_ratio']}", flush=True)
        records.append(record)
    summary = summarize(records)
    summary["source"] = {
        "ictvo_nmpc": str(args.against),
        "cbf_qp": f"python docs/cbf_qp_family.py {args.scenario} --draws {args.draws} "
        f"--seed {args.seed}" + "".join(f" --set {item}" for item in args.set),
        "options": options,
        "wall_s": time.perf_counter() - start,
    }
    write_json(args.json, summary, allow_nan=False)
    keys = [k for k in summary if k not in ("per_draw", "source")]
    print(json.dumps({k: summary[k] for k in keys}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
