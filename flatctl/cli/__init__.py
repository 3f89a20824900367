"""Command line: ``flatctl demo | run | compare | bench | list | campaign | export | tune``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..errors import FlatctlError
from ..studies.runner import run_scenario
from .plugins import add_plugin_option, register_plugins

__all__ = ["main", "run_scenario"]  # run_scenario is flatctl.studies.runner's, kept importable here


def _progress(label: str) -> Any:
    if not sys.stderr.isatty():
        return None
    state = {"last": -1}

    def report(fraction: float) -> None:
        pct = int(100 * fraction)
        if pct // 5 != state["last"]:
            state["last"] = pct // 5
            print(
                f"\r{label}: {pct:3d} %", end="" if pct < 100 else "\n", file=sys.stderr, flush=True
            )

    return report


def _print_metrics(m: dict[str, Any]) -> None:
    print(f"scenario        {m['scenario']} ({m['system']})")
    print(f"RMSE            {m['rmse']:.4f} {m['rmse_units']}".rstrip())
    print(f"max violation   {m['max_violation']:.4g}  (negative: strictly feasible throughout)")
    print(
        f"wall time       {1e3 * m['wall_s']:.2f} ms controller (initialisation + integration), "
        f"{1e3 * m['total_s']:.2f} ms whole simulate() call, medians of 3"
    )
    first = (
        "builds the integrator and compiles the closed loop to C, or loads it from the disk cache"
        if m.get("compiled")
        else "builds the integrator; the closed loop runs on CasADi's virtual machine, jit = false"
    )
    print(
        f"build           {1e3 * m['build_s']:.0f} ms symbolic, {m['first_run_s']:.2f} s first run "
        f"({first}), both once"
    )
    print(
        f"nominal input crosses its bounds: {'yes' if m['nominal_input_crosses_bounds'] else 'no'}"
    )
    for finding in m.get("reference_findings", []):
        print(f"reference check {finding}")
    for f in m["figures"]:
        print(f"figure          {f}")
    print(f"metrics         {m['metrics_file']}")


def cmd_demo(args: argparse.Namespace) -> int:
    from ..scenario.builder import bundled_scenario

    metrics = run_scenario(
        bundled_scenario("wmr_paper"),
        Path(args.out),
        progress=None if args.quiet else _progress("wmr_paper"),
    )
    _print_metrics(metrics)
    return 0 if metrics["max_violation"] < 0 else 1


def cmd_run(args: argparse.Namespace) -> int:
    metrics = run_scenario(
        args.scenario,
        Path(args.out),
        progress=None if args.quiet else _progress(Path(args.scenario).stem),
    )
    _print_metrics(metrics)
    return 0


def _with_units(names: Any, units: Any) -> str:
    return ", ".join(f"{n} ({u})" if u else n for n, u in zip(names, units, strict=True))


def cmd_list(args: argparse.Namespace) -> int:
    from ..registry import (
        CONSTRAINTS_GROUP,
        available_constraints,
        available_systems,
        load_system,
        plugin_class,
    )
    from ..scenario.builder import bundled_scenarios

    print("systems (entry-point group flatctl.systems):")
    for name in available_systems():
        system = load_system(name)
        status = ""
        if args.verify:
            system.verify(n_samples=args.samples)
            status = "  verify: ok"
        print(
            f"  {name:<18} order {system.order}  states {', '.join(system.states)}  "
            f"inputs {_with_units(system.inputs, system.input_units)}  "
            f"outputs {_with_units(system.outputs, system.output_units)}{status}"
        )
    print("constraints (entry-point group flatctl.constraints):")
    for name in available_constraints():
        cls = plugin_class(CONSTRAINTS_GROUP, name)
        doc = (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""
        print(f"  {name:<18} {cls.__name__}: {doc}")
    print("bundled scenarios: " + ", ".join(bundled_scenarios()))
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flatctl", description="IC-TVO control of differentially flat robots"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="run the paper's WMR experiment; write figures and metrics")
    p.add_argument("--out", default="flatctl-out", help="output folder (default ./flatctl-out)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_demo)
    p = sub.add_parser("run", help="run a scenario file with IC-TVO")
    p.add_argument("scenario")
    add_plugin_option(p)
    p.add_argument("--out", default="flatctl-out")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_run)
    p = sub.add_parser("list", help="list registered systems, constraints and scenarios")
    p.add_argument("--verify", action="store_true", help="run each system's flatness check")
    p.add_argument("--samples", type=int, default=20)
    p.set_defaults(func=cmd_list)
    _add_optional_commands(sub)
    return parser


def _add_optional_commands(sub: Any) -> None:
    """Subcommands that live in their own modules (compare and bench, campaign, export, tune)."""
    from importlib import import_module

    for module in ("compare", "campaign", "export", "tune"):
        try:
            commands = import_module(f"{__package__}.{module}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{__package__}.{module}":
                raise
            continue
        commands.add_commands(sub)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``flatctl`` command."""
    args = _parser().parse_args(argv)
    try:
        register_plugins(args)
        return int(args.func(args) or 0)
    except FlatctlError as exc:
        print(f"flatctl: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
