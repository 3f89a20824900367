"""``flatctl export SCENARIO --out DIR``: the scenario's controller as a C library."""

from __future__ import annotations

import argparse
from typing import Any

from .plugins import add_plugin_option

__all__ = ["add_commands", "cmd_export"]


def cmd_export(args: argparse.Namespace) -> int:
    """Write the C controller of a scenario (see :func:`flatctl.deploy.export.export_c`)."""
    from ..deploy.export import export_c
    from ..scenario.builder import load_scenario

    scenario = load_scenario(args.scenario)
    written = export_c(
        scenario.cascade,
        args.out,
        x0=scenario.x0,
        t_final=scenario.t_final,
        name=scenario.name,
        max_step=args.max_step,
    )
    print(f"{scenario.name}: wrote {len(written.files)} files to {written.folder} (make -C it)")
    return 0


def add_commands(sub: Any) -> None:
    """Register ``export`` on the ``flatctl`` parser."""
    p = sub.add_parser("export", help="write a scenario's controller as a self-contained C library")
    p.add_argument("scenario")
    add_plugin_option(p)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument(
        "--max-step", type=float, default=5e-4, help="default RK4 step of the prediction (s)"
    )
    p.set_defaults(func=cmd_export)
