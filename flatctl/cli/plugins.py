"""``--plugin [NAME=]module:Class``: a robot or constraint class of the user's, for one command."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..registry import register_plugin

__all__ = ["add_plugin_option", "register_plugins"]


def add_plugin_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--plugin`` (repeatable) to a command that reads a scenario file."""
    parser.add_argument(
        "--plugin",
        action="append",
        default=[],
        metavar="[NAME=]MODULE:CLASS",
        help="register a FlatSystem or Constraint class of your own under NAME (default: the "
        "class name in lower case) for this command; MODULE is looked for next to the scenario "
        "file, in the current directory, then among the installed packages",
    )


def register_plugins(args: argparse.Namespace) -> None:
    """Register every ``--plugin`` of the parsed command line.

    Raises
    ------
    ConfigurationError
        A class is not found or is neither a system nor a constraint (the message names the
        module, the class and why).
    """
    scenario = getattr(args, "scenario", None)
    folders = [Path(scenario).parent] if scenario else []
    for item in getattr(args, "plugin", None) or []:
        name, _, spec = item.rpartition("=")
        register_plugin(spec, name or None, folders)
