"""``flatctl compare`` and ``flatctl bench``: IC-TVO and the NMPC baseline side by side.

Both commands time the two controllers in one process, on the same problem objects, each as the
median wall time of whole :func:`flatctl.simulate` calls after one warm-up run (which pays for
building the closed loop, the NLP solver and any JIT compilation). The runs alternate between the
controllers, so a change in machine load affects both alike. Speed is measured here and reported,
never asserted.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import tempfile
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .barrier import LogBarrier
from .errors import ConfigurationError, ConstraintViolation, FlatctlError, IntegrationError
from .integrator import IntegratorOptions
from .reference import Reference

__all__ = ["add_commands", "compare_scenario", "perturbed_starts", "run_bench"]

_SOLVERS = ("ipopt", "fatrop", "sqpmethod")
_JIT_OPTIONS = {
    "jit": True,
    "compiler": "shell",
    "jit_options": {
        "flags": ["-O1"],
        "verbose": False,
        "directory": os.path.join(tempfile.gettempdir(), ""),
    },
}


# ----------------------------------------------------------------------------- helpers
def _finite(value: Any) -> float | None:
    """A JSON-safe number: ``None`` for NaN and infinities (strict JSON has neither)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _write_json(path: Path, payload: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2, allow_nan=False) + "\n")
    tmp.replace(path)


def _timed(run: Callable[[], Any]) -> tuple[Any, float]:
    start = time.perf_counter()
    out = run()
    return out, time.perf_counter() - start


class _NMPCRuns:
    """Runs of one NMPC, built on the first run (so the build is paid in the warm-up) and every
    result kept for the per-solve statistics.

    Parameters
    ----------
    build : callable
        ``() -> NMPC``.
    """

    def __init__(self, build: Callable[[], Any]) -> None:
        self._build, self._nmpc = build, None
        self.results: list[Any] = []

    def run(self, x0: Any, t_final: float) -> Any:
        """One closed-loop run from ``x0`` to ``t_final`` (s)."""
        from .simulate import simulate

        if self._nmpc is None:
            self._nmpc = self._build()
        result = simulate(self._nmpc, x0, t_final)
        self.results.append(result)
        return result


def _side_by_side(
    runs: dict[str, Callable[[], Any] | None], repeats: int
) -> dict[str, dict[str, Any]]:
    """One warm-up run each, then ``repeats`` alternating timed runs; medians of whole runs.

    Returns, per name: ``result`` (the last run's), ``wall_s`` (median), ``walls`` and
    ``first_s`` (the warm-up, including any build).
    """
    out: dict[str, dict[str, Any]] = {}
    for name, run in runs.items():
        if run is not None:
            result, first = _timed(run)
            out[name] = {"result": result, "first_s": first, "walls": []}
    for _ in range(max(0, repeats)):
        for name, run in runs.items():
            if run is not None:
                out[name]["result"], wall = _timed(run)
                out[name]["walls"].append(wall)
    for entry in out.values():
        walls = entry["walls"] or [entry["first_s"]]
        entry["wall_s"] = statistics.median(walls)
    return out


def _nmpc_stats(results: list[Any]) -> dict[str, Any]:
    """Per-solve median (ms) and failures over the NMPC results of the timed runs."""
    per = [r.meta["per_step_ms"] for r in results]
    return {
        "per_step_ms": statistics.median(per),
        "failures": max(int(r.meta["failures"]) for r in results),
        "solves": int(results[-1].meta["solves"]),
        "max_node_violation": _finite(results[-1].meta.get("max_node_violation")),
    }


def _simulation_settings(scenario: Any, *, jit: bool | None = None) -> dict[str, Any]:
    sim = dict(scenario.simulation)
    if jit is not None and "jit" in sim:
        sim["jit"] = jit
    return sim


# ----------------------------------------------------------------------------- compare
def compare_scenario(
    path: str | Path,
    *,
    repeats: int = 5,
    solver: str | None = None,
    t_final: float | None = None,
    out: Path | None = None,
    jit: bool | None = None,
    hold: str | None = None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Run IC-TVO and NMPC on one scenario; time both; optionally write the two figures.

    Parameters
    ----------
    path : str or Path
        Scenario file.
    repeats : int
        Timed whole runs of each controller after one warm-up each; the median is reported.
    solver : {"ipopt", "fatrop", "sqpmethod"}, optional
        NMPC solver; default the scenario's ``[nmpc] solver``.
    t_final : float, optional
        Run length (s); default the scenario's.
    out : Path, optional
        Folder for Fig. 2 and Fig. 3 (``<name>_compare_trajectory.png``, ``..._inputs.png``).
    jit : bool, optional
        Override the scenario's ``jit`` setting for both controllers.
    hold : {"all", "bounds", "none"}, optional
        The NMPC's ``hold_constraints`` (default ``"all"``).

    Returns
    -------
    payload : dict
        The JSON record (see the command's help).
    details : dict
        ``results`` (the last IC-TVO and NMPC results), ``figures`` (paths), ``nmpc`` (extra
        NMPC statistics), ``first_s`` (warm-up times), the scenario and the settings used.
    """
    from .baselines import NMPC
    from .scenario import load_scenario
    from .simulate import simulate

    scenario = load_scenario(path)
    t_end = scenario.t_final if t_final is None else float(t_final)
    sim = _simulation_settings(scenario, jit=jit)
    overrides: dict[str, Any] = {}
    if solver is not None:
        overrides["solver"] = solver
    if jit is not None:
        overrides["jit"] = jit
    if hold is not None:
        overrides["hold_constraints"] = hold
    nmpc = _NMPCRuns(lambda: NMPC.from_scenario(scenario, **overrides))

    def run_ictvo() -> Any:
        return simulate(scenario.cascade, scenario.x0, t_end, **sim)

    timing = _side_by_side(
        {"ictvo": run_ictvo, "nmpc": lambda: nmpc.run(scenario.x0, t_end)}, repeats
    )
    nmpc_results = nmpc.results
    r_ic, r_nm = timing["ictvo"]["result"], timing["nmpc"]["result"]
    timed = nmpc_results[1:] or nmpc_results
    stats = _nmpc_stats(timed)
    ic_wall, nm_wall = timing["ictvo"]["wall_s"], timing["nmpc"]["wall_s"]
    payload = {
        "scenario": scenario.name,
        "ictvo": {
            "rmse": _finite(r_ic.rmse()),
            "max_violation": _finite(r_ic.max_violation()),
            "wall_s": ic_wall,
        },
        "nmpc": {
            "rmse": _finite(r_nm.rmse()),
            "max_violation": _finite(r_nm.max_violation()),
            "wall_s": nm_wall,
            "per_step_ms": stats["per_step_ms"],
            "failures": stats["failures"],
        },
        "ratio_wall": nm_wall / ic_wall,
    }
    figures: list[str] = []
    if out is not None:
        from .plotting import plot_comparison

        figs = plot_comparison(
            {"IC-TVO": r_ic, "NMPC": r_nm},
            out / f"{scenario.name}_compare",
            title=f"{scenario.name}: IC-TVO vs NMPC ({r_nm.meta['solver']})",
        )
        figures = [str(getattr(f, "saved_path", "")) for f in figs]
        import matplotlib.pyplot as plt

        for f in figs:
            plt.close(f)
    details = {
        "scenario": scenario,
        "results": {"ictvo": r_ic, "nmpc": r_nm},
        "figures": figures,
        "nmpc": stats,
        "first_s": {k: v["first_s"] for k, v in timing.items()},
        "t_final": t_end,
        "repeats": repeats,
        "solver": r_nm.meta["solver"],
    }
    return payload, details


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def _print_compare(payload: dict[str, Any], details: dict[str, Any]) -> None:
    sc, ic, nm = details["scenario"], payload["ictvo"], payload["nmpc"]
    r_nm = details["results"]["nmpc"]
    stats = details["nmpc"]
    head = (
        f"{payload['scenario']} ({type(sc.system).__name__}), {details['t_final']:g} s; "
        f"median of {details['repeats']} whole runs after a warm-up, one process"
    )
    nm_name = (
        f"NMPC ({details['solver']}, N={r_nm.meta['horizon']}, "
        f"{1 / r_nm.meta['dt']:.0f} Hz, hold {r_nm.meta['hold_constraints']})"
    )
    rows = [
        ("RMSE (m)", _fmt(ic["rmse"], ".4f"), _fmt(nm["rmse"], ".4f")),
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
    for f in details["figures"]:
        print(f"figure  {f}")


def cmd_compare(args: argparse.Namespace) -> int:
    """``flatctl compare``: see :func:`compare_scenario`."""
    if args.repeats < 1:
        raise ConfigurationError(f"compare: --repeats must be >= 1, got {args.repeats}")
    payload, details = compare_scenario(
        args.scenario,
        repeats=args.repeats,
        solver=args.solver,
        t_final=args.t_final,
        out=Path(args.out),
        jit=False if args.no_jit else None,
        hold=args.hold,
    )
    _print_compare(payload, details)
    if args.json:
        _write_json(Path(args.json), payload)
        print(f"json    {args.json}")
    return 0


# ----------------------------------------------------------------------------- bench cases
class CircleReference(Reference):
    """``r(t) = c + R (cos(w t + phi), sin(w t + phi))`` (m): exact in ``t`` at any run length.

    A spline through way-points over 500 s would need hundreds of knots, and its symbolic form
    grows with them (``pw_const`` is linear in the knot count), which would confound a test of how
    the cost scales with the run length.

    Parameters
    ----------
    center : array_like, shape (2,)
        Centre ``c`` (m).
    radius : float
        Radius ``R`` (m).
    rate : float
        Angular rate ``w`` (rad/s); the speed is ``R |w|``.
    phase : float
        Angle ``phi`` at ``t = 0`` (rad).
    """

    smoothness = float("inf")

    def __init__(self, center: Any, radius: float, rate: float, phase: float) -> None:
        self.center = np.asarray(center, dtype=float).reshape(2)
        self.radius, self.rate, self.phase = float(radius), float(rate), float(phase)
        self.dim = 2

    def __call__(self, t: Any) -> Any:
        a = self.rate * t + self.phase
        return ca.vertcat(
            self.center[0] + self.radius * ca.cos(a), self.center[1] + self.radius * ca.sin(a)
        )


def _layers_from_toml(
    data: dict[str, Any],
    cost: Any,
    output_constraints: list[Any],
    input_constraints: list[Any],
    input_c_max: float | None,
    output_barrier: Any = None,
) -> list[Any]:
    """The scenario's output and input layer settings applied to new problem objects
    (``output_barrier`` replaces the output layer's)."""
    from .barrier import RelaxedLogBarrier, ScheduledLogBarrier
    from .expressions import time_expression
    from .layers import InputTVO, OutputTVO

    def barrier(section: dict[str, Any], c0: float, rate: float, c_max: float | None) -> Any:
        if "c" in section:
            return ScheduledLogBarrier(
                time_expression(section["c"]), label=repr(section["c"]), reach=section.get("reach")
            )
        args = (float(section.get("c0", c0)), float(section.get("rate", rate)))
        cap = section.get("c_max", c_max)
        if section.get("barrier", "log") == "relaxed":
            return RelaxedLogBarrier(
                *args,
                delta=section.get("delta", 1e-2),
                degree=section.get("degree", 4),
                c_max=cap,
                tolerance=section.get("tolerance"),
            )
        return LogBarrier(*args, c_max=cap, reach=section.get("reach"))

    ol, il = data["output_layer"], data.get("input_layer", {})
    layers = [
        OutputTVO(
            cost,
            output_constraints,
            barrier=output_barrier or barrier(ol, 5.0, 0.5, None),
            poles=ol.get("poles"),
            coefficients=ol.get("coefficients"),
        )
    ]
    if "input_layer" in data:
        layers.append(
            InputTVO(
                input_constraints,
                barrier=barrier(il, 20.0, 0.5, input_c_max),
                gain=float(il.get("gain", 20.0)),
                initial=il.get("initial", "optimal"),
            )
        )
    return layers


def _extra_halfspaces(count: int, center: tuple[float, float], radius: float) -> str:
    """TOML for ``count`` half-spaces tangent to a circle around the path (inactive walls)."""
    blocks = []
    for i in range(count):
        a = 2 * np.pi * (i + 0.5) / max(count, 1)
        nx, ny = math.cos(a), math.sin(a)
        offset = -(nx * center[0] + ny * center[1] + radius)
        blocks.append(
            '\n[[output_layer.constraints]]\ntype = "halfspace"\n'
            f"normal = [{nx:.12g}, {ny:.12g}]\noffset = {offset:.12g}\n"
        )
    return "".join(blocks)


def _case_record(
    name: str, timing: dict[str, dict[str, Any]], nmpc_results: list[Any], **extra: Any
) -> dict[str, Any]:
    ic = timing.get("ictvo")
    nm = timing.get("nmpc")
    record: dict[str, Any] = {
        "name": name,
        "ictvo_wall_s": ic["wall_s"] if ic else None,
        "nmpc_wall_s": nm["wall_s"] if nm else None,
        "ratio": (nm["wall_s"] / ic["wall_s"]) if ic and nm else None,
    }
    if ic:
        r = ic["result"]
        record["ictvo_rmse"] = _finite(r.rmse()) if hasattr(r, "rmse") else _finite(r["rmse"])
        record["ictvo_max_violation"] = (
            _finite(r.max_violation())
            if hasattr(r, "max_violation")
            else _finite(r["max_violation"])
        )
        record["ictvo_first_s"] = ic["first_s"]
    if nm:
        r = nm["result"]
        many = isinstance(r, list)
        last = r if many else [r]
        record["nmpc_rmse"] = _finite(float(np.sqrt(np.mean([x.rmse() ** 2 for x in last]))))
        record["nmpc_max_violation"] = _finite(max(x.max_violation() for x in last))
        timed = nmpc_results[len(last) :] or nmpc_results
        record["nmpc_per_step_ms"] = statistics.median(x.meta["per_step_ms"] for x in timed)
        record["nmpc_failures"] = max(int(x.meta["failures"]) for x in timed)
        record["nmpc_first_s"] = nm["first_s"]
    record.update(extra)
    return record


def _bench_scenario(
    name: str,
    scenario: Any,
    t_final: float,
    repeats: int,
    solver: str,
    jit: bool | None,
    with_nmpc: bool = True,
    **extra: Any,
) -> dict[str, Any]:
    from .baselines import NMPC
    from .simulate import simulate

    sim = _simulation_settings(scenario, jit=jit)
    overrides: dict[str, Any] = {"solver": solver}
    if jit is not None:
        overrides["jit"] = jit
    nmpc = _NMPCRuns(lambda: NMPC.from_scenario(scenario, **overrides))

    def run_nmpc() -> Any:
        return nmpc.run(scenario.x0, t_final)

    runs = {
        "ictvo": lambda: simulate(scenario.cascade, scenario.x0, t_final, **sim),
        "nmpc": run_nmpc if with_nmpc else None,
    }
    timing = _side_by_side(runs, repeats)
    return _case_record(name, timing, nmpc.results, t_final=t_final, **extra)


def perturbed_starts(x0: Any, count: int, seed: int = 0) -> np.ndarray:
    """The batch cases' starts: ``x0`` with its first two entries (a position, m) moved by up to
    0.1 each, uniformly, from ``numpy.random.default_rng(seed)``; shape ``(count, n)``."""
    x0 = np.asarray(x0, dtype=float)
    rng = np.random.default_rng(seed)
    scale = np.zeros(x0.size)
    scale[: min(x0.size, 2)] = 0.1
    return x0 + rng.uniform(-1.0, 1.0, (count, x0.size)) * scale


def _batch_case(
    name: str,
    scenario: Any,
    robots: int,
    t_final: float,
    repeats: int,
    solver: str,
    jit: bool | None,
    with_nmpc: bool,
    seed: int = 0,
) -> dict[str, Any]:
    """``robots`` copies of the scenario's plant from perturbed starts, as one batch.

    IC-TVO: the closed loops stacked into one ODE (block-diagonal Jacobian) and integrated by one
    CVODES call on the 1 kHz grid, then every robot's flat output and guards evaluated by one
    mapped function; that is how one would simulate a fleet. The time of ``robots`` separate
    ``simulate`` calls is reported too (``ictvo_loop_wall_s``). NMPC: one independent NLP per
    robot and sample, so ``robots`` separate runs (no batching is possible short of threads).
    """
    from .baselines import NMPC
    from .simulate import simulate

    sim = _simulation_settings(scenario, jit=jit)
    x0s = perturbed_starts(scenario.x0, robots, seed)
    cascade = scenario.cascade
    loop = cascade.closed_loop
    nX = loop.n_states
    h = float(sim.get("dt") or 1e-3)
    n_out = round(t_final / h)
    times = h * np.arange(n_out + 1)
    X = ca.SX.sym("X", nX * robots)
    t = ca.SX.sym("t")
    # The guarded field simulate integrates (ClosedLoop.guarded_rhs): no accepted step of the
    # batch crosses a strict constraint of any robot.
    ode = ca.vertcat(*[loop.guarded_rhs(X[i * nX : (i + 1) * nX], t) for i in range(robots)])
    opts: dict[str, Any] = IntegratorOptions(
        sim.get("rtol", 1e-8), sim.get("atol", 1e-10), 200000
    ).cvodes()
    if sim.get("jit"):
        opts.update(_JIT_OPTIONS)
    batch = ca.integrator(
        "batch_cvodes", "cvodes", {"x": X, "t": t, "ode": ode}, 0.0, list(times[1:]), opts
    )
    xs, ts = ca.SX.sym("x", nX), ca.SX.sym("t")
    sig = loop.signals.call({"X": xs, "t": ts})
    metrics = ca.Function("batch_metrics", [xs, ts], [sig["y"], sig["guards"]]).map(
        robots * (n_out + 1)
    )
    reference = scenario.cost.reference.numeric(times)
    t_all = np.tile(times, robots)[None, :]

    def run_ictvo() -> dict[str, float]:
        X0 = np.concatenate([cascade.initial_state(x, 0.0) for x in x0s])
        try:
            out = np.asarray(batch(x0=X0)["xf"])
        except RuntimeError as exc:  # e.g. no step of some robot can stay inside (the guard)
            raise IntegrationError(
                f"batch of {robots} robots: CVODES failed: {exc}", time=None, state=X0
            ) from exc
        full = np.hstack([X0[:, None], out])
        per_robot = full.reshape(robots, nX, n_out + 1).transpose(1, 0, 2).reshape(nX, -1)
        y, guards = (np.asarray(v) for v in metrics(per_robot, t_all))
        _check_batch(loop, guards.reshape(guards.shape[0], robots, n_out + 1), times)
        err = y.T.reshape(robots, n_out + 1, -1) - reference[None, :, :]
        return {
            "rmse": float(np.sqrt(np.mean(np.sum(err**2, axis=2)))),
            "max_violation": float(guards.max()) if guards.size else -math.inf,
        }

    def run_loop() -> None:
        for x in x0s:
            simulate(cascade, x, t_final, **sim)

    overrides: dict[str, Any] = {"solver": solver}
    if jit is not None:
        overrides["jit"] = jit
    nmpc = _NMPCRuns(lambda: NMPC.from_scenario(scenario, **overrides))
    nmpc_results = nmpc.results

    def run_nmpc() -> list[Any]:
        return [nmpc.run(x, t_final) for x in x0s]

    timing = _side_by_side(
        {"ictvo": run_ictvo, "loop": run_loop, "nmpc": run_nmpc if with_nmpc else None}, repeats
    )
    loop_timing = timing.pop("loop")
    note = "IC-TVO: one stacked CVODES call for the whole batch; NMPC: one run per robot"
    if not with_nmpc:
        note += "; NMPC not run at this size (one NLP per robot and sample)"
    return _case_record(
        name,
        timing,
        nmpc_results,
        robots=robots,
        t_final=t_final,
        ictvo_loop_wall_s=loop_timing["wall_s"],
        note=note,
    )


def _check_batch(loop: Any, guards: np.ndarray, times: np.ndarray) -> None:
    """Raise :class:`ConstraintViolation` at the first sample where a robot of a batch lost a
    strict constraint (``guards`` shape (n_guards, robots, samples)), as ``simulate`` would."""
    strict = loop.strict_indices()
    if not strict:
        return
    lost = ~(guards[strict] < 0)
    if not lost.any():
        return
    i = int(np.argmax(lost.any(axis=(0, 1))))  # the first sample where any robot lost one
    j, robot = (int(k) for k in np.argwhere(lost[:, :, i])[0])
    kind, layer, label = loop.guard_labels()[strict[j]]
    value = float(guards[strict[j], robot, i])
    raise ConstraintViolation(
        f"batch robot {robot} at t = {times[i]:.4f} s: {kind} constraint {label} of {layer} = "
        f"{value:.4g} (must stay < 0)",
        time=float(times[i]),
        constraint=label,
        value=value,
    )


def run_bench(
    *,
    quick: bool = False,
    repeats: int | None = None,
    solver: str = "ipopt",
    log: Callable[[str], Any] | None = None,
) -> dict[str, Any]:
    """The benchmark suite; returns ``{"cases": [...]}`` (see ``flatctl bench --help``).

    Parameters
    ----------
    quick : bool
        Short runs and small sizes (for tests): 0.5 s runs, 1 and 10 constraints, run lengths
        0.5 and 1 s, a batch of 2, one timed repeat, no JIT.
    repeats : int, optional
        Timed runs per controller and case after a warm-up (default 3, quick 1).
    solver : {"ipopt", "fatrop", "sqpmethod"}
        NMPC solver for every case.
    log : callable, optional
        Receives one line per finished case.
    """
    from .baselines import NMPC
    from .cost import Tracking
    from .registry import load_constraint
    from .scenario import bundled_scenario, load_scenario, parse_scenario

    reps = (1 if quick else 3) if repeats is None else int(repeats)
    jit = False if quick else None
    short = 0.5 if quick else None
    cases: list[dict[str, Any]] = []

    def record(entry: dict[str, Any]) -> None:
        cases.append(entry)
        if log is not None:
            log(_case_line(entry))

    def guarded(name: str, build: Callable[[], dict[str, Any]]) -> None:
        try:
            record(build())
        except FlatctlError as exc:
            record(
                {
                    "name": name,
                    "ictvo_wall_s": None,
                    "nmpc_wall_s": None,
                    "ratio": None,
                    "error": f"{type(exc).__name__}: {exc}",
                }
            )

    wmr_path = bundled_scenario("wmr_paper")
    for name in ("wmr_paper", "double_integrator", "planar_quadrotor"):
        try:
            path = bundled_scenario(name)
        except ConfigurationError:
            record(
                {
                    "name": name,
                    "ictvo_wall_s": None,
                    "nmpc_wall_s": None,
                    "ratio": None,
                    "skipped": f"no scenario file {name}.toml",
                }
            )
            continue

        def build(path: Path = path, name: str = name) -> dict[str, Any]:
            from .speed import case_fields

            sc = load_scenario(path)
            entry = _bench_scenario(
                name, sc, short or sc.t_final, reps, solver, jit, scenario_name=sc.name
            )
            if quick and name != "wmr_paper":  # quick: the speed fields of one case only
                return entry
            return {**entry, **case_fields(sc, quick)}  # eval_us, update_us, c_update_us

        guarded(name, build)

    text = wmr_path.read_text()
    data = tomllib.loads(text)
    for count in (1, 10) if quick else (1, 10, 100):

        def build_c(count: int = count) -> dict[str, Any]:
            extra = _extra_halfspaces(count - 1, (2.0, -2.5), 6.0)
            sc = parse_scenario(text + extra, f"{wmr_path} + {count - 1} half-spaces")
            return _bench_scenario(
                f"wmr_constraints_{count}",
                sc,
                short or sc.t_final,
                reps,
                solver,
                jit,
                output_constraints=count,
            )

        guarded(f"wmr_constraints_{count}", build_c)

    base = load_scenario(wmr_path)
    circle = CircleReference((0.0, 0.0), 2.0, 0.5, -np.pi / 2)
    cost = Tracking(circle, weight=data.get("cost", {}).get("weight", 1.0))
    for length in (0.5, 1.0) if quick else (5.0, 50.0, 500.0):

        def build_h(length: float = length) -> dict[str, Any]:
            from .cascade import Cascade
            from .simulate import simulate

            wall = load_constraint(
                "halfspace", normal=[1.0, 0.0], offset=lambda t: -1.5 - 0.2 * ca.sin(0.3 * t)
            )
            # The paper scenario's schedule without its second rise, which is timed for the
            # paper's wall at t = 4.5 s: c rises to 18 and stays.
            layers = _layers_from_toml(
                data, cost, [wall], base.input_constraints, 1e3, LogBarrier(10.0, 1.0, c_max=18.0)
            )
            cascade = Cascade(base.system, layers)
            x0 = np.array([0.0, -2.0, 0.0, 1.0])
            sim = _simulation_settings(base, jit=jit)
            with_nmpc = length <= 50.0
            settings = dict(base.nmpc, solver=solver, jit=bool(sim.get("jit", False)))
            nmpc = _NMPCRuns(
                lambda: NMPC(base.system, cost, [wall], base.input_constraints, **settings)
            )

            def run_nmpc() -> Any:
                return nmpc.run(x0, length)

            timing = _side_by_side(
                {
                    "ictvo": lambda: simulate(cascade, x0, length, **sim),
                    "nmpc": run_nmpc if with_nmpc else None,
                },
                reps if length < 500.0 else min(reps, 1),
            )
            note = (
                "circle of radius 2 m at 1 m/s against a wall x <= 1.5 + 0.2 sin(0.3 t); "
                "output barrier c0 = 10, rate = 1, c_max = 18; "
                "input barrier capped at c_max = 1e3 when the scenario has no cap"
            )
            if not with_nmpc:
                note += "; NMPC not run (15 000 solves)"
            return _case_record(
                f"wmr_horizon_{length:g}s", timing, nmpc.results, t_final=length, note=note
            )

        guarded(f"wmr_horizon_{length:g}s", build_h)

    for robots in (2,) if quick else (10, 100):

        def build_b(robots: int = robots) -> dict[str, Any]:
            return _batch_case(
                f"wmr_batch_{robots}",
                base,
                robots,
                short or base.t_final,
                reps,
                solver,
                jit,
                with_nmpc=robots <= 10,
            )

        guarded(f"wmr_batch_{robots}", build_b)
    if quick:
        return {"cases": cases}
    from .speed import build_table  # build + first run against 1..1000 half-spaces, cold cache

    return {"cases": cases, "build_table": build_table()}


def _case_line(entry: dict[str, Any]) -> str:
    if "skipped" in entry:
        return f"{entry['name']:<24} skipped: {entry['skipped']}"
    if "error" in entry:
        return f"{entry['name']:<24} error: {entry['error']}"
    ic, nm, ratio = entry["ictvo_wall_s"], entry["nmpc_wall_s"], entry["ratio"]
    parts = [f"{entry['name']:<24}", f"IC-TVO {1e3 * ic:9.2f} ms"]
    parts.append(f"NMPC {1e3 * nm:9.1f} ms" if nm is not None else f"NMPC {'-':>9}   ")
    parts.append(f"ratio {ratio:7.1f}x" if ratio is not None else f"ratio {'-':>7} ")
    rm_ic, rm_nm = entry.get("ictvo_rmse"), entry.get("nmpc_rmse")
    parts.append(f"RMSE {_fmt(rm_ic, '.4f')} / {_fmt(rm_nm, '.4f')} m")
    if entry.get("nmpc_failures"):
        parts.append(f"NMPC failures {entry['nmpc_failures']}")
    if "ictvo_loop_wall_s" in entry:
        loop_ms = 1e3 * entry["ictvo_loop_wall_s"]
        parts.append(f"(IC-TVO as {entry['robots']} separate runs: {loop_ms:.1f} ms)")
    return "  ".join(parts)


def cmd_bench(args: argparse.Namespace) -> int:
    """``flatctl bench``: see :func:`run_bench`."""
    print("case                      times: median whole runs after a warm-up, one process")
    payload = run_bench(
        quick=args.quick,
        repeats=args.repeats,
        solver=args.solver,
        log=lambda line: print(line, flush=True),
    )
    if args.json:
        _write_json(Path(args.json), payload)
        print(f"json    {args.json}")
    return 0


# ----------------------------------------------------------------------------- commands
def add_commands(subparsers: Any) -> None:
    """Add ``compare`` and ``bench`` to the ``flatctl`` argument parser's subcommands."""
    p = subparsers.add_parser(
        "compare",
        help="IC-TVO and NMPC on one scenario, side by side: one table, Fig. 2 and 3",
        description="Run IC-TVO and the NMPC baseline on the same scenario in one process; "
        "each is timed as the median of N whole runs after a warm-up. JSON: {scenario, ictvo: "
        "{rmse, max_violation, wall_s}, nmpc: {rmse, max_violation, wall_s, per_step_ms, "
        "failures}, ratio_wall}.",
    )
    p.add_argument("scenario", help="scenario file (TOML)")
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
    b.set_defaults(func=cmd_bench)
