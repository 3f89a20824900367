"""The integration methods of a run side by side: CVODES (BDF, Adams) against the compiled
Dormand-Prince 5(4) driver (:mod:`flatctl.engine.dopri5`), at the same tolerances.

For one scenario, each method's whole ``simulate`` run: its process CPU time and wall time
(least and median of interleaved repeats, after a warm-up), its steps, field and Jacobian
evaluations, and its accuracy, the largest deviation of the plant states and of the applied
input from a tight CVODES reference (BDF at ``rtol = 1e-11, atol = 1e-13``); and the compiler's
CPU time for the loop library with and without the driver. Speed is measured, never asserted.

``python -m flatctl.studies.integrators [SCENARIO ...] [--repeats N] [--t-final T] [--json PATH]``
prints a markdown table per scenario (bundled names or files); ``--halfspaces N`` the same for
the bench's WMR case with ``N`` half-spaces; ``--family N [--seed S] [--repeats R]`` the
outcomes on ``N`` family draws (:func:`family_check`; ``R`` timed runs per method, default 20
as for the tables: use a few); ``--guard-cost`` the cost of dopri5's output-sample guard
(:func:`dense_guard_cost`).
"""

from __future__ import annotations

import os
import resource
import statistics
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ..jsonfile import write_json

__all__ = [
    "METHODS",
    "REFERENCE",
    "compare_integrators",
    "dense_guard_cost",
    "driver_compile_s",
    "family_check",
]

#: The methods compared: label -> simulate options.
METHODS = {
    "cvodes_bdf": {"method": "cvodes", "multistep": "bdf"},
    "cvodes_adams": {"method": "cvodes", "multistep": "adams"},
    "dopri5": {"method": "dopri5"},
}
#: The tight reference's tolerances.
REFERENCE = {"method": "cvodes", "multistep": "bdf", "rtol": 1e-11, "atol": 1e-13}


def _settings(scenario: Any) -> dict[str, Any]:
    """The scenario's run settings without the method (and jit: the compiled path)."""
    drop = ("jit", "method", "multistep")
    return {k: v for k, v in scenario.simulation.items() if k not in drop}


def compare_integrators(
    scenario: Any, repeats: int = 20, t_final: float | None = None
) -> dict[str, Any]:
    """Each of :data:`METHODS` on ``scenario``'s run; a record of flat keys.

    Parameters
    ----------
    scenario : Scenario
    repeats : int
        Timed runs per method, interleaved (round-robin) after one warm-up each.
    t_final : float, optional
        Run length (s); default the scenario's.

    Returns
    -------
    dict
        Per method label ``L``: ``L_cpu_ms`` / ``L_cpu_median_ms`` (process CPU time of the
        whole run, least / median), ``L_wall_ms`` (least), ``L_steps``, ``L_rhs``,
        ``L_jacobians``, ``L_dev_x`` and ``L_dev_u`` (largest deviation of the plant states and
        of the applied input from the reference, in their units); ``rtol``, ``atol``,
        ``t_final``, ``reference`` and ``samples``.
    """
    from ..engine.simulate import simulate

    sim = _settings(scenario)
    length = float(t_final or scenario.t_final)

    def run(options: dict[str, Any]) -> Any:
        merged = {**sim, **options}
        return simulate(scenario.cascade, scenario.x0, length, jit=True, check=False, **merged)

    reference = run(REFERENCE)
    record: dict[str, Any] = {
        "rtol": sim.get("rtol"),
        "atol": sim.get("atol"),
        "t_final": length,
        "reference": f"CVODES BDF rtol={REFERENCE['rtol']:g} atol={REFERENCE['atol']:g}",
        "samples": int(reference.times.size),
    }
    cpu: dict[str, list[float]] = {label: [] for label in METHODS}
    wall: dict[str, list[float]] = {label: [] for label in METHODS}
    last: dict[str, Any] = {label: run(options) for label, options in METHODS.items()}
    for _ in range(repeats):
        for label, options in METHODS.items():
            c0, w0 = time.process_time(), time.perf_counter()
            last[label] = run(options)
            cpu[label].append(time.process_time() - c0)
            wall[label].append(time.perf_counter() - w0)
    for label, result in last.items():
        counts = result.meta["integrator"]
        record.update(
            {
                f"{label}_cpu_ms": 1e3 * min(cpu[label]),
                f"{label}_cpu_median_ms": 1e3 * statistics.median(cpu[label]),
                f"{label}_wall_ms": 1e3 * min(wall[label]),
                f"{label}_steps": counts["steps"],
                f"{label}_rhs": counts["rhs"],
                f"{label}_jacobians": counts["jacobians"],
                f"{label}_dev_x": float(np.max(np.abs(result.states - reference.states))),
                f"{label}_dev_u": float(np.max(np.abs(result.u - reference.u))),
            }
        )
    return record


def driver_compile_s(scenario: Any) -> dict[str, float]:
    """The compiler's CPU time (s, user + system of the child process) for the scenario's loop
    library with the library's flags (:data:`flatctl.engine.compiled.FLAGS`), without and with
    the Dormand-Prince driver (a fresh temporary folder, so
    nothing is cached)."""
    from ..engine.compiled import FLAGS, find_compiler
    from ..engine.dopri5 import driver_source
    from ..engine.loop_functions import dae_function, outputs_function, rhs_function

    compiler = find_compiler()
    if compiler is None:
        return {}
    loop = scenario.cascade.closed_loop
    ode = dae_function(loop)
    gen = ca.CodeGenerator("flatctl_loop.c", {"with_header": False})
    for f in (ode, ode.jacobian(), rhs_function(loop), outputs_function(loop)):
        gen.add(f)
    base = gen.dump()
    times = {}
    with tempfile.TemporaryDirectory(prefix="flatctl-cc-") as work:
        for key, source in (("without_s", base), ("with_s", f"{base}\n{driver_source()}")):
            path = Path(work) / f"{key}.c"
            path.write_text(source)
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            subprocess.run(
                [compiler, *FLAGS, str(path), "-o", str(path.with_suffix(".so")), "-lm"],
                check=True,
                capture_output=True,
            )
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            times[key] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {
        "compile_without_driver_s": times["without_s"],
        "compile_with_driver_s": times["with_s"],
    }


def dense_guard_cost(scenario: Any, repeats: int = 15) -> dict[str, Any]:
    """The cost of guarding dopri5's output samples between step ends: the driver alone over
    the scenario's run (compiled, shared library) with the guard (``dopri5_cpu_ms``, the
    default) and without it (``unguarded_cpu_ms``; only for this measurement), least and median
    of ``repeats`` interleaved calls of process CPU time, and the guarded call's counts
    (``nguards``: margin evaluations, ``ndense_rejected``: steps rejected for a sample)."""
    from ..engine.dopri5 import Dopri5
    from ..engine.integrator import IntegratorOptions
    from ..engine.loop_functions import loop_functions

    sim = _settings(scenario)
    loop = scenario.cascade.closed_loop
    functions = loop_functions(loop, True)
    X0 = scenario.cascade.initial_state(scenario.x0, 0.0)
    dt = float(sim.get("dt") or 1e-3)
    n = round(scenario.t_final / dt)
    options = IntegratorOptions(sim["rtol"], sim["atol"])
    drivers = {
        label: Dopri5(functions.library, loop.n_states, n, dt, options, guard, functions.constants)
        for label, guard in (("unguarded", False), ("dopri5", True))
    }
    cpu: dict[str, list[float]] = {label: [] for label in drivers}
    p = np.array([0.0, 1.0])
    for _ in range(repeats):
        for label, driver in drivers.items():
            start = time.process_time()
            driver(X0, p)
            cpu[label].append(1e3 * (time.process_time() - start))
    record: dict[str, Any] = {}
    for label, times in cpu.items():
        record[f"{label}_cpu_ms"] = min(times)
        record[f"{label}_cpu_median_ms"] = statistics.median(times)
    record.update(drivers["dopri5"].stats())
    record["load_average"] = os.getloadavg()[0]
    return record


def family_check(
    path: Path, seed: int, draws: int, repeats: int = 1, report: Any = None
) -> list[dict[str, Any]]:
    """The tight reference, CVODES (BDF, Adams; the scenario's settings) and dopri5 on
    ``draws`` draws of a scenario's ``[family]``
    (:func:`flatctl.studies.family.draw.draw_scenario`).

    Per draw and method: the outcome (``"ok"`` or the error class, ``L_error`` its first line),
    the process CPU time of a whole run after a warm-up (ms; least and median of ``repeats``
    runs, interleaved across the methods), steps, the run's largest strict constraint value
    (``L_max_violation``, < 0: strictly feasible at every sample; the run's checks are off, so
    a returned infeasible sample would show here), dopri5's steps rejected for an output sample
    outside (``dopri5_dense_rejected``), and the deviation of the plant states from the tight
    reference (relative to the trajectory's size). Each draw is a new problem, so each
    compiles its own libraries first (minutes for many draws). ``report``: called with each
    draw's record as soon as it is done."""
    from ..engine.simulate import simulate
    from ..errors import FlatctlError
    from .family.draw import draw_scenario

    text = Path(path).read_text()
    records = []
    for index in range(draws):
        scenario = draw_scenario(text, seed, index, str(path))
        sim = _settings(scenario)
        record: dict[str, Any] = {"index": index}
        results: dict[str, Any] = {}
        runs: dict[str, Any] = {}
        for label, options in (("reference", REFERENCE), *METHODS.items()):
            merged = {**sim, **options}

            def run(merged: dict[str, Any] = merged, scenario: Any = scenario) -> Any:
                return simulate(
                    scenario.cascade,
                    scenario.x0,
                    scenario.t_final,
                    jit=True,
                    check=False,
                    **merged,
                )

            try:
                run()  # compiles, warms up
                results[label] = run()
                if label != "reference":
                    runs[label] = run
                counts = results[label].meta["integrator"]
                record[f"{label}_steps"] = counts["steps"]
                if "dense_rejected" in counts:
                    record[f"{label}_dense_rejected"] = counts["dense_rejected"]
                record[f"{label}_max_violation"] = results[label].max_violation()
                record[f"{label}_outcome"] = "ok"
            except FlatctlError as exc:
                record[f"{label}_outcome"] = type(exc).__name__
                record[f"{label}_error"] = str(exc).splitlines()[0][:300]
        cpu: dict[str, list[float]] = {label: [] for label in runs}
        for _ in range(max(1, int(repeats))):
            for label, run in runs.items():
                start = time.process_time()
                run()
                cpu[label].append(1e3 * (time.process_time() - start))
        for label, times in cpu.items():
            record[f"{label}_cpu_ms"] = min(times)
            record[f"{label}_cpu_median_ms"] = statistics.median(times)
        reference = results.get("reference")
        for label in METHODS:
            if reference is not None and label in results:
                scale = 1.0 + np.max(np.abs(reference.states), axis=0)
                deviation = np.abs(results[label].states - reference.states) / scale
                record[f"{label}_dev"] = float(np.max(deviation))
        record["load_average"] = os.getloadavg()[0]
        records.append(record)
        if report is not None:
            report(record)
    return records


def _markdown(name: str, record: dict[str, Any]) -> str:
    lines = [
        f"{name} ({record['t_final']:g} s, rtol {record['rtol']:g}, atol {record['atol']:g}; "
        f"reference {record['reference']})",
        "",
        "| method | CPU min (ms) | CPU median (ms) | steps | RHS | Jacobians | max dev x | "
        "max dev u |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label in METHODS:
        lines.append(
            f"| {label} | {record[f'{label}_cpu_ms']:.2f} | {record[f'{label}_cpu_median_ms']:.2f} "
            f"| {record[f'{label}_steps']} | {record[f'{label}_rhs']} | "
            f"{record[f'{label}_jacobians']} | {record[f'{label}_dev_x']:.2e} | "
            f"{record[f'{label}_dev_u']:.2e} |"
        )
    if "compile_with_driver_s" in record:
        lines.append(
            f"\ncompile (CPU, the library's flags): {record['compile_without_driver_s']:.2f} s "
            f"without the driver, {record['compile_with_driver_s']:.2f} s with it"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m flatctl.studies.integrators``: the table per scenario."""
    import argparse

    from ..scenario.builder import bundled_scenario, load_scenario

    parser = argparse.ArgumentParser(prog="python -m flatctl.studies.integrators")
    parser.add_argument("scenarios", nargs="*", default=["wmr_paper", "double_integrator"])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--t-final", type=float, default=None)
    parser.add_argument("--no-compile-cost", action="store_true")
    parser.add_argument("--json", help="also write the records as JSON here")
    parser.add_argument(
        "--family", type=int, default=0, help="instead: CVODES against dopri5 on N family draws"
    )
    parser.add_argument("--seed", type=int, default=4242, help="the family draws' seed")
    parser.add_argument(
        "--guard-cost",
        action="store_true",
        help="instead: dopri5's driver with and without its output-sample guard",
    )
    parser.add_argument(
        "--halfspaces",
        type=int,
        default=0,
        help="instead: the WMR paper scenario with N half-spaces (the bench's case)",
    )
    args = parser.parse_args(argv)
    if args.halfspaces:
        import tomllib

        from .bench import constraints_scenario

        data = tomllib.loads(bundled_scenario("wmr_paper").read_text())
        scenario = constraints_scenario(data, args.halfspaces)
        record = compare_integrators(scenario, args.repeats, args.t_final)
        record["load_average"] = os.getloadavg()[0]
        print(_markdown(f"wmr_constraints_{args.halfspaces}", record), flush=True)
        if args.json:
            write_json(args.json, {f"wmr_constraints_{args.halfspaces}": record})
        return 0
    if args.guard_cost:
        for name in args.scenarios:
            path = Path(name) if os.path.exists(name) else bundled_scenario(name)
            print(name, dense_guard_cost(load_scenario(path)), flush=True)
        return 0
    if args.family:
        out: dict[str, Any] = {}
        for name in args.scenarios:
            path = Path(name) if os.path.exists(name) else bundled_scenario(name)
            out[name] = family_check(
                path,
                args.seed,
                args.family,
                args.repeats,
                report=lambda row, name=name: print(name, row, flush=True),
            )
        if args.json:
            write_json(args.json, out)
        return 0
    records = {}
    for name in args.scenarios:
        path = Path(name) if os.path.exists(name) else bundled_scenario(name)
        scenario = load_scenario(path)
        record = compare_integrators(scenario, args.repeats, args.t_final)
        if not args.no_compile_cost:
            record.update(driver_compile_s(scenario))
        record["load_average"] = os.getloadavg()[0]
        records[scenario.name] = record
        print(_markdown(scenario.name, record), flush=True)
        print()
    if args.json:
        write_json(args.json, records)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
