"""The tuned scenario file: the base scenario's tables, and its text where possible, with the
tuned keys replaced.
"""

from __future__ import annotations

import copy
import json
import re
import tomllib
from typing import Any

from ...extras import import_extra
from .space import _INPUT_KEYS, _OUTPUT_KEYS


def tuned_tables(data: dict[str, Any], tuning: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """A copy of a scenario's tables with the tuned keys replaced.

    Every key of :data:`_OUTPUT_KEYS` / :data:`_INPUT_KEYS` of the base (a schedule ``c``,
    poles, coefficients, a relaxed barrier's settings) is removed and the tuning's are set;
    everything else (constraints, reference, family, NMPC) is kept.
    """
    out = copy.deepcopy(data)
    for section, keys in (("output_layer", _OUTPUT_KEYS), ("input_layer", _INPUT_KEYS)):
        if section not in tuning:
            continue
        table = out.setdefault(section, {})
        constraints = table.pop("constraints", None)
        for key in keys:
            table.pop(key, None)
        table.update(copy.deepcopy(tuning[section]))
        if constraints is not None:  # array of tables last, as TOML writes it
            table["constraints"] = constraints
    return out


_HEADER = re.compile(r"^\s*\[\s*([A-Za-z_][\w.]*)\s*\]\s*(#.*)?$")
_ANY_HEADER = re.compile(r"^\s*\[")


def _toml_value(value: Any) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, str):
        return json.dumps(value)
    return repr(float(value))


def _edited_text(text: str, tables: dict[str, Any], tuning: dict[str, Any], note: str) -> str:
    """The base file's text with the tuned keys replaced in place (comments and layout kept);
    ``""`` where that is not possible (then the tables are written afresh)."""
    lines = text.splitlines()
    out: list[str] = []
    section: str | None = None
    skip_depth = 0
    done: set[str] = set()
    for line in lines:
        if skip_depth > 0:  # continuation lines of a removed multi-line value
            skip_depth += line.count("[") - line.count("]")
            continue
        header = _HEADER.match(line)
        if header or _ANY_HEADER.match(line):
            section = header.group(1) if header else None
            out.append(line)
            if section in tuning:
                out.append(f"# {note}")
                out.extend(f"{k} = {_toml_value(v)}" for k, v in tuning[section].items())
                done.add(section)
            continue
        keys = _OUTPUT_KEYS if section == "output_layer" else _INPUT_KEYS
        match = re.match(r"^\s*([A-Za-z_]\w*)\s*=(.*)$", line)
        if section in tuning and match and match.group(1) in keys:
            value = match.group(2).split("#")[0]
            skip_depth = value.count("[") - value.count("]")
            continue
        if section is None and match and match.group(1) == "name":
            line = f"name = {json.dumps(tables['name'])}"
        out.append(line)
    edited = "\n".join(out) + "\n"
    try:
        same = tomllib.loads(edited) == tables
    except tomllib.TOMLDecodeError:
        same = False
    return edited if same and done == set(tuning) else ""


def _scenario_text(
    text: str, tables: dict[str, Any], tuning: dict[str, Any], header: str, note: str
) -> str:
    comment = "".join(f"# {line}".rstrip() + "\n" for line in header.splitlines())
    edited = _edited_text(text, tables, tuning, note)
    if edited:
        return comment + edited
    tomli_w = import_extra("tomli_w", "tune", "flatctl tune (writing a tuned scenario)")
    return comment + "\n" + tomli_w.dumps(tables)
