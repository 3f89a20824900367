"""Speed measurements of the compiled closed loop, the controllers and the build (for the bench).

Each function returns numbers; none is asserted anywhere (speed is measured, never tested).
``python -m flatctl.studies.speed`` prints the build-time table against the number of constraints
and the
warm-cache first run of a second process.

- :func:`eval_us`: one compiled evaluation of the closed-loop vector field (us).
- :func:`update_us`: one Python :meth:`~flatctl.deploy.controller.SampledController.update` per
  sample (us).
- :func:`c_update_us`: one exported C ``flatctl_update`` per 1 ms step (us).
- :func:`build_first`: symbolic build, library compile and first run of a cascade (s).
- :func:`build_table`: :func:`build_first` for the WMR scenario with 1, 10, 100, 1000 half-spaces,
  each in a fresh process with a cold cache.
- :func:`warm_first_s`: a second process's build and first run with the cache warm (s).
"""

from __future__ import annotations

import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..jsonfile import write_json

__all__ = [
    "build_first",
    "build_table",
    "c_update_us",
    "case_fields",
    "eval_us",
    "prediction_accuracy",
    "start_us",
    "update_us",
    "warm_first_s",
]


def eval_us(
    cascade: Any, x0: Any, samples: int = 20000, repeats: int = 9, median: bool = False
) -> float:
    """Microseconds per compiled evaluation of the closed-loop vector field: the best (or with
    ``median``, the median) of ``repeats`` mapped evaluations over ``samples`` copies of the
    initial state at ``x0``, through prebuilt buffers (no conversion to CasADi matrices)."""
    best, middle = eval_us_stats(cascade, x0, samples, repeats)
    return middle if median else best


def eval_us_stats(
    cascade: Any, x0: Any, samples: int = 20000, repeats: int = 9
) -> tuple[float, float]:
    """``(least, median)`` of :func:`eval_us` from one set of ``repeats`` timings (us)."""
    from ..engine.loop_functions import loop_functions
    from ..model.jit import Buffered

    loop = cascade.closed_loop
    rhs = Buffered(loop_functions(loop, True).rhs.map(samples), (0, 1), (0,))
    X0 = np.ascontiguousarray(np.tile(cascade.initial_state(x0, 0.0), (samples, 1)))
    t = np.zeros(samples)
    out = [np.empty((samples, loop.n_states))]
    rhs(X0, t, out=out)
    walls = []
    for _ in range(repeats):
        start = time.perf_counter()
        rhs(X0, t, out=out)
        walls.append(time.perf_counter() - start)
    return 1e6 * min(walls) / samples, 1e6 * statistics.median(walls) / samples


def update_us(
    cascade: Any,
    x0: Any,
    t_final: float = 2.0,
    period: float = 0.01,
    prediction: str = "cvodes",
    best: bool = False,
    **sim: Any,
) -> float:
    """Median (``best``: least) microseconds of one Python ``update()`` per sample of ``period``
    s, fed the states of a simulated run (compiled path; ``prediction``: the controller's
    ``method``, see :class:`~flatctl.deploy.controller.SampledController`; ``sim``: options of
    the simulated run)."""
    middle, least = update_us_stats(cascade, x0, t_final, period, prediction, **sim)
    return least if best else middle


def update_us_stats(
    cascade: Any,
    x0: Any,
    t_final: float = 2.0,
    period: float = 0.01,
    prediction: str = "cvodes",
    cpu: bool = False,
    **sim: Any,
) -> tuple[float, float]:
    """``(median, least)`` of :func:`update_us` from one run's samples (us); ``cpu``: process
    CPU time of each update instead of wall time (less sensitive to other jobs)."""
    from ..engine.simulate import simulate

    run = simulate(cascade, x0, t_final, **sim)
    ctrl = cascade.controller(x0, jit=True, method=prediction)
    clock = time.process_time if cpu else time.perf_counter
    walls = []
    for k in range(1, round(t_final / period)):
        t = k * period
        measured = run.states[round(t / run.meta["dt"])]
        start = clock()
        ctrl.update(measured, t)
        walls.append(clock() - start)
    return 1e6 * statistics.median(walls), 1e6 * min(walls)


def start_us(cascade: Any, x0: Any, repeats: int = 300, shared: bool = True) -> float:
    """Microseconds of process CPU time of one closed-loop initial state
    (:meth:`~flatctl.engine.cascade.Cascade.initial_state`: every layer's start, the input
    layer's box clip and damped Newton among them), least of ``repeats``, on the compiled
    path (the loop library built first). ``shared`` as the default run (a loop without call
    nodes loads the shared library and keeps its start on the virtual machine); False: the
    loop's own library, with the start compiled into it."""
    from ..engine.loop_functions import loop_functions

    loop_functions(cascade.closed_loop, True, shared=shared)  # builds the start's path
    cascade.initial_state(x0, 0.0)
    best = math.inf
    for _ in range(repeats):
        start = time.process_time()
        cascade.initial_state(x0, 0.0)
        best = min(best, time.process_time() - start)
    return 1e6 * best


def prediction_accuracy(
    cascade: Any, x0: Any, t_final: float = 2.0, period: float = 0.01, **sim: Any
) -> dict[str, float]:
    """How far the sampled-data controller's applied input moves with its prediction method.

    Controllers with the CVODES prediction (the run's tolerances), the RK4 prediction (0.5 ms
    steps), the dopri5 prediction (the run's tolerances) and a tight CVODES prediction
    (``rtol = 1e-11``, the reference) are fed the states of one simulated run every ``period``
    s; each one's input halfway between samples and at each sample is compared with the
    reference's.

    Returns
    -------
    dict
        ``cvodes_dev_u``, ``rk4_dev_u`` and ``dopri5_dev_u``: the largest deviation of the
        input from the reference's (the input's units); ``u_range``: the largest input
        magnitude, for scale.
    """
    from ..engine.simulate import simulate

    run = simulate(cascade, x0, t_final, **sim)
    tol = {k: sim[k] for k in ("rtol", "atol") if k in sim}
    controllers = {
        "cvodes": cascade.controller(x0, jit=True, method="cvodes", **tol),
        "rk4": cascade.controller(x0, jit=True, method="rk4"),
        "dopri5": cascade.controller(x0, jit=True, method="dopri5", **tol),
        "reference": cascade.controller(x0, jit=True, method="cvodes", rtol=1e-11, atol=1e-13),
    }
    inputs: dict[str, list[np.ndarray]] = {name: [] for name in controllers}
    for k in range(1, round(t_final / period)):
        t = k * period
        measured = run.states[round(t / run.meta["dt"])]
        for name, ctrl in controllers.items():
            inputs[name].append(ctrl.input(t - period / 2))
            ctrl.update(measured, t)
            inputs[name].append(ctrl.input(t))
    ref = np.array(inputs["reference"])
    return {
        "cvodes_dev_u": float(np.max(np.abs(np.array(inputs["cvodes"]) - ref))),
        "rk4_dev_u": float(np.max(np.abs(np.array(inputs["rk4"]) - ref))),
        "dopri5_dev_u": float(np.max(np.abs(np.array(inputs["dopri5"]) - ref))),
        "u_range": float(np.max(np.abs(ref))),
    }


def c_update_us(
    cascade: Any, x0: Any, steps: int = 5000, max_step: float = 5e-4, name: str = "bench"
) -> float:
    """Microseconds of one exported C ``flatctl_update`` per 1 ms step (mean over ``steps``
    updates, each fed the controller's own prediction; RK4 steps of at most ``max_step`` s)."""
    from ..deploy.export import build, export_c

    with tempfile.TemporaryDirectory(prefix="flatctl-export-") as folder:
        export_c(cascade, folder, x0=x0, name=name, max_step=max_step)
        build(folder)
        out = subprocess.run(
            [str(Path(folder) / "example"), "--bench", str(steps), repr(max_step)],
            capture_output=True,
            text=True,
            check=False,
        )
        if out.returncode != 0:
            raise RuntimeError(f"exported controller failed: {out.stderr.strip()}")
        return float(out.stdout.strip())


def _cpu() -> float:
    """CPU time of this process and of its finished children (the C compiler), s."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def build_first(scenario_text: str, label: str = "scenario", warm: int = 5) -> dict[str, float]:
    """Build a scenario's cascade and run it once, compiled; the time of each phase (s).

    ``symbolic_s``: the closed loop (CasADi expressions, AD); ``compile_s``: generating,
    hashing and (cache cold) compiling the library; ``first_run_s``: the first ``simulate``;
    ``total_s``: all three, from the parsed scenario (wall times; ``*_cpu_s`` the CPU time of
    each, the compiler's included). Then ``warm`` more runs: ``warm_cpu_min_s`` and
    ``warm_cpu_median_s`` (CPU), and the integrator's ``steps``, ``rhs`` and ``jacobians`` of
    the last. Also ``ops_rhs``, ``ops_jacobian`` (operations of the vector field and of its
    Jacobian) and ``compiled`` (1 if this call compiled).
    """
    from ..engine.loop_functions import loop_functions
    from ..engine.simulate import simulate
    from ..scenario.builder import parse_scenario

    cpu = [_cpu()]
    scenario = parse_scenario(scenario_text, label)
    start = time.perf_counter()
    cpu.append(_cpu())
    loop = scenario.cascade.closed_loop
    symbolic = time.perf_counter()
    cpu.append(_cpu())
    functions = loop_functions(loop, True)
    compiled = time.perf_counter()
    cpu.append(_cpu())
    sim = {k: v for k, v in scenario.simulation.items() if k != "jit"}
    run = simulate(scenario.cascade, scenario.x0, scenario.t_final, jit=True, **sim)
    done = time.perf_counter()
    cpu.append(_cpu())
    warm_cpu = []
    for _ in range(warm):
        before = time.process_time()
        run = simulate(scenario.cascade, scenario.x0, scenario.t_final, jit=True, **sim)
        warm_cpu.append(time.process_time() - before)
    counts = run.meta.get("integrator", {})
    return {
        "parse_cpu_s": cpu[1] - cpu[0],
        "symbolic_cpu_s": cpu[2] - cpu[1],
        "compile_cpu_s": cpu[3] - cpu[2],
        "first_run_cpu_s": cpu[4] - cpu[3],
        "warm_cpu_min_s": min(warm_cpu, default=math.nan),
        "warm_cpu_median_s": statistics.median(warm_cpu) if warm_cpu else math.nan,
        **{k: float(v) for k, v in counts.items()},
        "symbolic_s": symbolic - start,
        "compile_s": compiled - symbolic,
        "first_run_s": done - compiled,
        "total_s": done - start,
        "ops_rhs": float(loop.rhs.n_instructions()),
        "ops_jacobian": float(_jacobian_ops(loop)),
        "compiled": float(bool(functions.library and functions.library.compiled)),
        "library_kb": float(functions.library.path.stat().st_size / 1024)
        if functions.library
        else math.nan,
    }


def _jacobian_ops(loop: Any) -> int:
    from ..engine.loop_functions import dae_function

    return int(dae_function(loop).jacobian().n_instructions())


def wmr_with_halfspaces(count: int) -> str:
    """The bundled WMR scenario with ``count - 1`` extra half-spaces (inactive walls tangent to a
    circle of 6 m around the path), as TOML text, with the output layer of the bench's
    constraint-count cases (:func:`flatctl.studies.bench.constraints_scenario`): the search's
    time-only barrier (:data:`flatctl.studies.bench.TIME_ONLY_BARRIER`), no stateful law and no
    anti-windup; the rest as bundled."""
    from ..scenario.builder import LAW_KEYS, WINDUP_KEYS
    from .bench import TIME_ONLY_BARRIER

    text = resources.files("flatctl.scenarios").joinpath("wmr_paper.toml").read_text()
    dropped = {*LAW_KEYS, *WINDUP_KEYS, "c", *TIME_ONLY_BARRIER}
    lines, section = [], ""
    for line in text.splitlines(keepends=True):
        if line.startswith("["):
            section = line.strip()
            lines.append(line)
            if section == "[output_layer]":
                lines += [f"{key} = {value!r}\n" for key, value in TIME_ONLY_BARRIER.items()]
            continue
        key = line.split("=", 1)[0].strip()
        if section == "[output_layer]" and "=" in line and key in dropped:
            continue
        lines.append(line)
    text = "".join(lines)
    blocks = []
    for i in range(count - 1):
        a = 2 * math.pi * (i + 0.5) / max(count - 1, 1)
        nx, ny = math.cos(a), math.sin(a)
        offset = -(nx * 2.0 + ny * -2.5 + 6.0)
        blocks.append(
            '\n[[output_layer.constraints]]\ntype = "halfspace"\n'
            f"normal = [{nx:.12g}, {ny:.12g}]\noffset = {offset:.12g}\n"
        )
    return text + "".join(blocks)


def _in_fresh_process(code: str, env: dict[str, str]) -> dict[str, Any]:
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=False,
        env={**os.environ, **env},
    )
    if out.returncode != 0:
        raise RuntimeError(f"measurement process failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def build_table(
    counts: tuple[int, ...] = (1, 10, 100, 1000), cache: str | None = None
) -> list[dict[str, Any]]:
    """:func:`build_first` for the WMR scenario with ``count`` half-spaces, each in a fresh
    process with an empty cache folder (cold: everything is compiled), then again in a second
    fresh process with that cache warm (``warm_total_s``)."""
    rows = []
    for count in counts:
        with tempfile.TemporaryDirectory(prefix="flatctl-cache-") as folder:
            env = {"FLATCTL_CACHE_DIR": cache or folder}
            code = (
                "import json; from flatctl.studies.speed import build_first, wmr_with_halfspaces; "
                f"print(json.dumps(build_first(wmr_with_halfspaces({count}))))"
            )
            cold = _in_fresh_process(code, env)
            warm = _in_fresh_process(code, env)
        rows.append({"constraints": count, **cold, "warm_total_s": warm["total_s"]})
    return rows


def warm_first_s(scenario_text: str) -> float:
    """A second process's build and first run (s) with the library cache warm (the first
    process fills it)."""
    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as handle:
        handle.write(scenario_text)
    code = (
        "import json, pathlib; from flatctl.studies.speed import build_first; "
        f"print(json.dumps(build_first(pathlib.Path({handle.name!r}).read_text())))"
    )
    try:
        _in_fresh_process(code, {})
        return float(_in_fresh_process(code, {})["total_s"])
    finally:
        os.unlink(handle.name)


def case_fields(scenario: Any, quick: bool = False) -> dict[str, float | None]:
    """The speed fields of a bench case for one scenario.

    ``eval_us`` (least; ``eval_median_us``), ``update_us`` (the default prediction,
    ``method="auto"``: dopri5 on this compiled path; median, ``update_min_us`` the least),
    ``update_cvodes_us`` (CVODES; ``update_cvodes_min_us``), ``update_rk4_us`` (RK4, 0.5 ms
    steps; ``update_rk4_min_us``) and
    ``c_update_us`` (mean); ``start_us`` (:func:`start_us`); the prediction's accuracy
    (``prediction_cvodes_dev_u``, ``prediction_rk4_dev_u``, ``prediction_u_range``:
    :func:`prediction_accuracy`) and the
    whole run by each integration method (``integrator_<method>_cpu_ms``, ``_steps``,
    ``_rhs``, ``_jacobians``, ``_dev_x``, ``_dev_u`` for ``cvodes_bdf``, ``cvodes_adams`` and
    ``dopri5``: :func:`flatctl.studies.integrators.compare_integrators`); ``None`` where no C
    compiler exists or the measurement fails (the reason in ``speed_error``).

    Parameters
    ----------
    scenario : Scenario
    quick : bool
        Shorter runs (tests).
    """
    from ..engine.compiled import find_compiler

    fields: dict[str, Any] = {
        "eval_us": None,
        "update_us": None,
        "update_rk4_us": None,
        "c_update_us": None,
    }
    if find_compiler() is None:
        fields["speed_error"] = "no C compiler"
        return fields
    sim = {k: v for k, v in scenario.simulation.items() if k != "jit"}
    try:
        fields["eval_us"], fields["eval_median_us"] = eval_us_stats(scenario.cascade, scenario.x0)
        fields["start_us"] = start_us(scenario.cascade, scenario.x0)
        span = 0.5 if quick else min(2.0, scenario.t_final)
        methods = (("update", "auto"), ("update_cvodes", "cvodes"), ("update_rk4", "rk4"))
        for key, method in methods:
            fields[f"{key}_us"], fields[f"{key}_min_us"] = update_us_stats(
                scenario.cascade, scenario.x0, span, prediction=method, **sim
            )
        fields["c_update_us"] = c_update_us(
            scenario.cascade, scenario.x0, 200 if quick else 5000, name=scenario.name
        )
        accuracy = prediction_accuracy(scenario.cascade, scenario.x0, span, **sim)
        fields.update({f"prediction_{key}": value for key, value in accuracy.items()})
        from .integrators import compare_integrators  # CVODES BDF / Adams against dopri5

        integrators = compare_integrators(
            scenario, repeats=1 if quick else 10, t_final=0.5 if quick else None
        )
        fields.update({f"integrator_{key}": value for key, value in integrators.items()})
    except Exception as exc:  # a measurement, not a check: report why it is missing
        fields["speed_error"] = f"{type(exc).__name__}: {exc}"
    return fields


def _table_markdown(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| constraints | symbolic (s) | compile (s) | first run (s) | build + first run (s) "
        "| warm cache, new process (s) | ops rhs | ops Jacobian | library (kB) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['constraints']} | {r['symbolic_s']:.3f} | {r['compile_s']:.2f} | "
            f"{r['first_run_s']:.3f} | {r['total_s']:.2f} | {r['warm_total_s']:.3f} | "
            f"{r['ops_rhs']:.0f} | {r['ops_jacobian']:.0f} | {r['library_kb']:.0f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m flatctl.studies.speed [COUNTS...] [--json PATH]``: the build-time table."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m flatctl.studies.speed")
    parser.add_argument("counts", nargs="*", type=int, default=[1, 10, 100, 1000])
    parser.add_argument("--json", help="also write the rows as JSON here")
    args = parser.parse_args(argv)
    rows = build_table(tuple(args.counts))
    print(_table_markdown(rows))
    if args.json:
        write_json(args.json, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
