"""The scenario file reference, read from the schema (:mod:`flatctl.scenario.schema`).

Every table and key, its type, default, unit and meaning come from
:data:`flatctl.scenario.schema.SCHEMA`, the declarations the builder reads the files through, and
what ``flatctl tune`` searches from each key's :class:`~flatctl.scenario.schema.Search` entries.
Two tables are handed on unchanged, and their meanings are taken from where they are read:
``[nmpc]`` from :class:`flatctl.baselines.NMPC`'s signature and docstring, ``[family]`` from
:mod:`flatctl.studies.family`'s docstring. A key of those tables that its reader does not
document raises :class:`ReferenceDrift`, which stops the docs build (and fails
``tests/test_docs.py``).
"""

from __future__ import annotations

import inspect
import re
from dataclasses import dataclass

from flatctl.scenario.schema import SCHEMA, Key


class ReferenceDrift(RuntimeError):
    """The reference and the code that reads a table disagree on its keys."""


@dataclass
class Row:
    """One key of the reference."""

    key: str
    type: str
    default: str
    unit: str
    meaning: str


def accepted_keys() -> set[tuple[str, str]]:
    """Every ``(section, key)`` a scenario file may hold (section ``""``: the top level)."""
    return {(t.name, k.name) for t in SCHEMA.values() for k in t.keys}


def _family_rows() -> dict[str, tuple[str, str, str]]:
    """``key -> (type, default, meaning)`` from :mod:`flatctl.studies.family`'s docstring, whose
    definition list documents every key of ``[family]``."""
    from flatctl.studies import family

    out = {}
    entries = re.findall(r"^``(\w+) = ([^`]+)``\n((?:    .+\n?)+)", family.__doc__ or "", re.M)
    for key, example, text in entries:
        kind = (
            "table"
            if example.startswith("{")
            else "[low, high]"
            if example.startswith("[")
            else "float"
        )
        out[key] = (kind, "unset (no change)", " ".join(text.split()))
    return out


def _nmpc_rows() -> dict[str, tuple[str, str, str]]:
    from numpydoc.docscrape import ClassDoc

    from flatctl.baselines import NMPC

    docs = {}
    for p in ClassDoc(NMPC, config={"show_class_members": False})["Parameters"]:
        for name in p.name.split(","):
            docs[name.strip()] = (p.type, " ".join(p.desc))
    out = {}
    for p in inspect.signature(NMPC.__init__).parameters.values():
        if p.name in docs:
            default = "required" if p.default is p.empty else f"``{p.default!r}``"
            out[p.name] = (docs[p.name][0], default, docs[p.name][1])
    return out


def _tuning(key: Key) -> str:
    """What ``flatctl tune`` does with a key, for its meaning."""
    if not key.tuned:
        return ""
    parts = []
    for s in key.search:
        scale = "log-uniform" if s.log else "uniform"
        only = {"2": ", flat order 2", "other": ", flat orders other than 2"}.get(s.order, "")
        parts.append(f"``{s.name}`` = {s.rule} in [{s.low:g}, {s.high:g}] ({scale}{only})")
    if parts:
        return " Tuned by ``flatctl tune``: " + "; ".join(parts) + "."
    return " Replaced by ``flatctl tune`` (dropped from the base scenario)."


def documented_reference() -> list[tuple[str, str, str, list[Row]]]:
    """``[(section, title, blurb, rows)]`` for the page, in the schema's order."""
    handed = {"flatctl.baselines.NMPC": _nmpc_rows(), "flatctl.studies.family": _family_rows()}
    out = []
    for table in SCHEMA.values():
        rows = []
        for key in sorted(table.keys, key=lambda k: k.name):
            if table.handed_to:
                described = handed[table.handed_to]
                if key.name not in described:
                    raise ReferenceDrift(
                        f"[{table.name}] {key.name} is accepted but {table.handed_to} does not "
                        "document it"
                    )
                kind, default, meaning = described[key.name]
                rows.append(Row(key.name, kind, default, "", meaning))
                continue
            meaning = key.doc + _tuning(key)
            rows.append(Row(key.name, key.type_name, key.default_text, key.unit, meaning))
        out.append((table.name, table.title, table.blurb, rows))
    return out
