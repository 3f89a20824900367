"""Files <-> objects: the scenario schema (declared once), TOML scenario files built through it,
their time expressions, and the draws of families."""

from .builder import (
    FAMILY_KEYS,
    Scenario,
    build_scenario,
    bundled_scenario,
    bundled_scenarios,
    load_scenario,
    parse_scenario,
)

__all__ = [
    "FAMILY_KEYS",
    "Scenario",
    "build_scenario",
    "bundled_scenario",
    "bundled_scenarios",
    "load_scenario",
    "parse_scenario",
]
