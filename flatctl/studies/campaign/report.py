"""Campaign, step 4: the report of a campaign's records (counts by outcome) and its text table.

Runs are counted by system and outcome (ok, error by class, silent violation), relaxed barriers'
reported exceedances are listed, and with ``against_nmpc`` the IC-TVO failures are split into
failures on feasible and on infeasible problems, with the RMSE ratios of the runs both complete.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

__all__ = ["format_report", "summarize"]


def summarize(records: list[dict[str, Any]], seed: int) -> dict[str, Any]:
    """The campaign report of a list of run records (any order; counted in index order).

    See :func:`run_campaign` for the fields; ``wall_s`` here is the sum of the runs' own times.
    """
    records = sorted(records, key=lambda r: int(r.get("index", -1)))
    errors: Counter[str] = Counter()
    by_system: dict[str, dict[str, Any]] = {}
    violations, ok, relaxed = [], 0, 0
    relaxed_worst: dict[str, Any] | None = None
    failures, unexpected = [], []
    for record in records:
        entry = by_system.setdefault(
            str(record.get("system")), {"runs": 0, "ok": 0, "violations": 0, "errors": Counter()}
        )
        entry["runs"] += 1
        if record["status"] == "ok":
            ok += 1
            entry["ok"] += 1
        elif record["status"] == "violation":
            violations.append(record)
            entry["violations"] += 1
        else:
            errors[record["error"]] += 1
            entry["errors"][record["error"]] += 1
            brief = {
                k: record.get(k) for k in ("index", "system", "error", "stage", "time", "message")
            }
            if len(failures) < 50:
                failures.append(brief)
            if not record.get("flatctl", False):
                unexpected.append(brief)
        if "relaxed_exceedance" in record:
            relaxed += 1
            if relaxed_worst is None or record["relaxed_exceedance"] > relaxed_worst["value"]:
                relaxed_worst = {
                    "index": record["index"],
                    "system": record["system"],
                    "value": record["relaxed_exceedance"],
                }
    report: dict[str, Any] = {
        "runs": len(records),
        "violations": len(violations),
        "errors": dict(sorted(errors.items())),
        "seed": int(seed),
        "wall_s": float(sum(float(r.get("wall_s") or 0.0) for r in records)),
        "ok": ok,
        "relaxed_exceedances": relaxed,
        "relaxed_worst": relaxed_worst,
        "by_system": {
            name: {**entry, "errors": dict(sorted(entry["errors"].items()))}
            for name, entry in sorted(by_system.items())
        },
        "unexpected": unexpected[:50],
        "violation_details": violations[:50],
        "failures": failures,
    }
    if any("class" in r for r in records):
        report.update(_against_nmpc_summary(records))
    return report


def _against_nmpc_summary(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts of IC-TVO failures by class, per plug-in and error class; RMSE ratios."""
    from ..feasibility import FEASIBLE_TOL, ratio_stats

    kinds = ("feasible", "infeasible", "unclassified")
    totals: Counter[str] = Counter()
    table: dict[str, dict[str, dict[str, int]]] = {}
    ratios: list[float] = []
    certified = 0
    for r in records:
        kind = r.get("class")
        if kind is not None:
            totals[kind] += 1
            row = table.setdefault(str(r["system"]), {}).setdefault(
                r["error"], dict.fromkeys(kinds, 0)
            )
            row[kind] += 1
            certified += bool(r.get("certificate"))
        nmpc = r.get("nmpc") or {}
        if r["status"] == "ok" and nmpc.get("status") == "ok":
            ic, nm = r.get("rmse"), nmpc.get("rmse")
            if ic is not None and nm is not None and np.isfinite(ic) and nm > 0:
                ratios.append(float(ic) / float(nm))
    median, p90 = ratio_stats(ratios)
    return {
        "failures_feasible": totals["feasible"],
        "failures_infeasible": totals["infeasible"],
        "failures_unclassified": totals["unclassified"],
        "rmse_ratio_median": median,
        "rmse_ratio_p90": p90,
        "against_nmpc": {
            "tolerance": FEASIBLE_TOL,
            "nmpc_runs": sum(1 for r in records if r.get("nmpc") is not None),
            "certified_infeasible": certified,
            "both_complete": len(ratios),
            "by_system": {k: dict(sorted(v.items())) for k, v in sorted(table.items())},
        },
    }


def format_report(report: dict[str, Any]) -> str:
    """A short text table of a campaign report."""
    lines = [
        f"campaign: {report['runs']} runs, seed {report['seed']}, {report['wall_s']:.1f} s "
        f"({1e3 * report['wall_s'] / max(report['runs'], 1):.0f} ms per run)"
        + (f", tuning {report['tuning']}" if report.get("tuning", "drawn") != "drawn" else ""),
        f"{'system':<20}{'runs':>6}{'ok':>6}{'errors':>8}{'violations':>12}",
    ]
    for name, entry in report["by_system"].items():
        lines.append(
            f"{name:<20}{entry['runs']:>6}{entry['ok']:>6}{sum(entry['errors'].values()):>8}"
            f"{entry['violations']:>12}"
        )
    n_err = sum(report["errors"].values())
    lines.append(
        f"{'total':<20}{report['runs']:>6}{report['ok']:>6}{n_err:>8}{report['violations']:>12}"
    )
    if report["errors"]:
        lines.append("errors by class:")
        lines += [f"  {name:<26}{count:>6}" for name, count in report["errors"].items()]
    if report.get("relaxed_exceedances"):
        worst = report.get("relaxed_worst") or {}
        lines.append(
            f"relaxed barriers exceeded (reported by max_violation, not raised): "
            f"{report['relaxed_exceedances']} runs, worst {worst.get('value', float('nan')):.3g} "
            f"(run {worst.get('index')}, {worst.get('system')})"
        )
    if report.get("unexpected"):
        lines.append(
            f"errors that are not FlatctlError (library bugs): {len(report['unexpected'])}"
        )
    if "failures_feasible" in report:
        lines += _format_against_nmpc(report)
    lines.append(f"silent violations: {report['violations']}")
    for v in report.get("violation_details", [])[:10]:
        lines.append(f"  run {v['index']} ({v['system']}): {'; '.join(v['problems'])}")
    return "\n".join(lines)


def _format_against_nmpc(report: dict[str, Any]) -> list[str]:
    """The ``--against-nmpc`` part of the text report."""
    info = report["against_nmpc"]
    fails = sum(report["errors"].values())
    lines = [
        f"IC-TVO failures against the NMPC ({info['nmpc_runs']} NMPC runs; feasible: the NMPC "
        f"keeps every constraint within {info['tolerance']:g}):",
        f"  {'system':<20}{'error':<24}{'feasible':>10}{'infeasible':>12}{'unclassified':>14}",
    ]
    for name, rows in info["by_system"].items():
        for error, counts in rows.items():
            lines.append(
                f"  {name:<20}{error:<24}{counts['feasible']:>10}{counts['infeasible']:>12}"
                f"{counts['unclassified']:>14}"
            )
    lines.append(
        f"  {'total':<44}{report['failures_feasible']:>10}{report['failures_infeasible']:>12}"
        f"{report['failures_unclassified']:>14}"
    )
    runs = max(report["runs"], 1)
    lines.append(
        f"  failures on feasible problems: {report['failures_feasible']} of {fails} failures, "
        f"{100 * report['failures_feasible'] / runs:.1f} % of all runs; "
        f"{info['certified_infeasible']} proven infeasible by a certificate"
    )
    median, p90 = report["rmse_ratio_median"], report["rmse_ratio_p90"]
    if median is not None:
        lines.append(
            f"  RMSE ratio IC-TVO / NMPC on {info['both_complete']} runs both complete: median "
            f"{median:.3f}, 90th percentile {p90:.3f}"
        )
    return lines
