"""The fleet's separations built four ways, side by side on the bundled fleet scenarios.

``python -m flatctl.studies.fleet_modes [--json FILE] [--repeats R]`` runs
``scenarios/fleet_swap.toml`` and ``scenarios/fleet_circle.toml`` (``robots = 4, 8``) with:

- ``central``: one stacked cascade, separations as half-spaces from the references
  (:meth:`~flatctl.scenario.fleet.FleetProblem.centralized`);
- ``split``: one cascade per robot, each separation cut at the references' midpoint, run one
  after the other (:meth:`~flatctl.scenario.fleet.FleetProblem.decentralized`);
- ``ports_priority`` and ``ports_drop``: one cascade per robot wired to its peers' live
  positions by ports, one coupled ODE (:meth:`~flatctl.scenario.fleet.FleetProblem.ports`).

Each record: the coupled pairs, the smallest separation and clearance margins (m, over the
1 kHz samples), the tracking RMSE (m), the closed-loop ODE sizes, the CPU time of the first run
(symbolic build included) and the smallest CPU time of ``R`` warm runs (``time.process_time``:
the machine is shared, wall times are noisy; the load average is recorded), and for
``ports_drop`` the largest ``|peer_residual|`` (how far the dropped peers' flat inputs push
``d/dt eta_{k-1}`` off the target system).
"""

from __future__ import annotations

import argparse
import copy
import os
import time
import tomllib
import warnings
from typing import Any

import numpy as np

from ..engine.simulate import simulate
from ..errors import FlatctlError, FlatctlWarning
from ..jsonfile import write_json
from ..scenario.builder import build_scenario, bundled_scenario
from .fleet_bench import run_decentralized

__all__ = ["CASES", "MODES", "mode_record", "run"]

#: (scenario, robots) of the study.
CASES = (("fleet_swap", 4), ("fleet_circle", 4), ("fleet_circle", 8))
#: The four constructions.
MODES = ("central", "split", "ports_priority", "ports_drop")


def _scenario(name: str, robots: int) -> Any:
    path = bundled_scenario(name)
    data = copy.deepcopy(tomllib.loads(path.read_text()))
    if name == "fleet_circle":
        data["fleet"]["robots"] = int(robots)
    return build_scenario(data, f"{path} (robots = {robots})")


def mode_record(name: str, robots: int, mode: str, repeats: int = 2) -> dict[str, Any]:
    """One (scenario, size, mode) record (see the module).

    Parameters
    ----------
    name : str
        ``"fleet_swap"`` or ``"fleet_circle"``.
    robots : int
        Robots of the circle layout (the square has 4).
    mode : str
        One of :data:`MODES`.
    repeats : int
        Warm runs after the first.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlatctlWarning)
        sc = _scenario(name, robots)
        problem, sim = sc.fleet, dict(sc.simulation)
        if mode == "split":
            cascades = problem.decentralized()

            def once() -> tuple[np.ndarray, np.ndarray, Any]:
                times, y, _ = run_decentralized(cascades, problem, sc.x0, sim)
                return times, y, None

            sizes = [c.closed_loop.n_states for c in cascades]
        else:
            cascade = sc.cascade if mode == "central" else problem.ports(mode.split("_")[1])

            def once() -> tuple[np.ndarray, np.ndarray, Any]:
                r = simulate(cascade, sc.x0, problem.t_final, **sim)
                return r.times, r.y, r

            sizes = [cascade.closed_loop.n_states]
        record: dict[str, Any] = {
            "scenario": name,
            "robots": problem.fleet.n_agents,
            "mode": mode,
            "coupled_pairs": len(problem.pairs),
            "ode_sizes": sorted(set(sizes)),
            "odes": len(sizes),
        }
        try:
            start = time.process_time()
            times, y, result = once()
            record["first_cpu_s"] = time.process_time() - start
            warm, walls = [], []
            for _ in range(repeats):
                start, wall = time.process_time(), time.perf_counter()
                once()
                warm.append(time.process_time() - start)
                walls.append(time.perf_counter() - wall)
        except FlatctlError as exc:
            record["error"] = f"{type(exc).__name__}: {exc}"[:400]
            return record
    margins = problem.margins(times, y)
    record.update(
        min_separation_margin=float(margins["separation"].min()),
        min_clearance_margin=float(margins["clearance"].min()),
        rmse=problem.rmse(times, y),
        warm_cpu_min_s=min(warm) if warm else None,
        warm_wall_min_s=min(walls) if walls else None,
        load=os.getloadavg()[0],
    )
    if mode == "ports_drop":
        residual = [
            float(np.max(np.abs(result.signals[key])))
            for key in result.signals
            if key.endswith(".peer_residual")
        ]
        record["max_peer_residual"] = max(residual) if residual else 0.0
    return record


def run(repeats: int = 2, cases: Any = CASES, modes: Any = MODES) -> list[dict[str, Any]]:
    """Every record of the study, printed as it comes."""
    out = []
    for name, robots in cases:
        for mode in modes:
            record = mode_record(name, robots, mode, repeats)
            print(_row(record), flush=True)
            out.append(record)
    return out


def _row(r: dict[str, Any]) -> str:
    if "error" in r:
        return f"| {r['scenario']} | {r['robots']} | {r['mode']} | failed: {r['error'][:80]} |"
    residual = r.get("max_peer_residual")
    return (
        f"| {r['scenario']} | {r['robots']} | {r['mode']} | {r['coupled_pairs']} | "
        f"{r['odes']} x {'/'.join(map(str, r['ode_sizes']))} | "
        f"{r['min_separation_margin']:.3f} | {r['min_clearance_margin']:.3f} | "
        f"{r['rmse']:.3f} | {r['first_cpu_s']:.2f} | {r['warm_cpu_min_s']:.2f} | "
        f"{'' if residual is None else f'{residual:.3g}'} |"
    )


def main(argv: list[str] | None = None) -> None:
    """Command line: ``python -m flatctl.studies.fleet_modes [--json FILE] [--repeats R]``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write the records here")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args(argv)
    print(
        "| scenario | N | mode | pairs | ODEs x states | sep margin (m) | clearance (m) | "
        "RMSE (m) | first CPU (s) | warm CPU (s) | max peer_residual |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    records = run(args.repeats)
    if args.json:
        write_json(args.json, {"records": records})


if __name__ == "__main__":
    main()
