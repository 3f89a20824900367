"""Run time against fleet size, log-log, from the ``fleet_coupled_N`` cases of ``flatctl bench``.

Usage::

    flatctl bench --only fleet --json docs/results/bench_fleet.json
    python docs/fleet_scaling.py docs/results/bench_fleet.json docs/figures/fleet_scaling.png

Draws IC-TVO (decentralized, and centralized where it was timed) and the NMPC's whole-run wall
times (and process CPU times, dotted, where the record has them) against ``N``, with the number
of coupled pairs for reference (a line through the first
IC-TVO point growing like the pairs).
"""

from __future__ import annotations

import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def main(source: str, target: str) -> None:
    with open(source) as f:
        cases = [c for c in json.load(f)["cases"] if c["name"].startswith("fleet_coupled")]
    cases = [c for c in cases if c.get("ictvo_wall_s")]
    n = [c["robots"] for c in cases]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.loglog(
        n,
        [c["ictvo_wall_s"] for c in cases],
        "o-",
        color="C0",
        label="IC-TVO, one cascade per robot",
    )
    cpu = [(c["robots"], c["ictvo_cpu_s"]) for c in cases if c.get("ictvo_cpu_s")]
    if cpu:
        ax.loglog(*zip(*cpu, strict=True), "o:", color="C0", label="IC-TVO, CPU time")
    central = [(c["robots"], c["central_wall_s"]) for c in cases if c.get("central_wall_s")]
    if central:
        ax.loglog(
            *zip(*central, strict=True), "s--", color="C1", label="IC-TVO, one stacked cascade"
        )
    nmpc = [(c["robots"], c["nmpc_wall_s"]) for c in cases if c.get("nmpc_wall_s")]
    if nmpc:
        ax.loglog(
            *zip(*nmpc, strict=True), "^-", color="C2", label="NMPC (stacked, true distances)"
        )
    nmpc_cpu = [(c["robots"], c["nmpc_cpu_s"]) for c in cases if c.get("nmpc_cpu_s")]
    if nmpc_cpu:
        ax.loglog(*zip(*nmpc_cpu, strict=True), "^:", color="C2", label="NMPC, CPU time")
    pairs = [max(c["coupled_pairs"], 1) for c in cases]
    scale = cases[0]["ictvo_wall_s"] / pairs[0]
    ax.loglog(n, [scale * p for p in pairs], ":", color="gray", label="~ coupled pairs")
    ax.set_xticks(n, [str(k) for k in n])
    ax.minorticks_off()
    ax.set_xlabel("robots N")
    ax.set_ylabel(f"time of a {cases[0]['t_final']:g} s run (s): wall, and CPU dotted")
    ax.set_title("fleet_coupled_N: N robots swap across a circle")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(target, dpi=120)


if __name__ == "__main__":
    main(*sys.argv[1:3])
