"""Pages of the flatctl site that are generated from the code, so that they cannot drift.

- :func:`write_api_index`: ``docs/api.rst``, an autosummary of every name in ``flatctl.__all__``
  and of every registered plug-in (grouped for reading; a name no group claims still appears,
  under "Other").
- ``.. flatctl-scenario-reference::``: every section and key the scenario parser accepts
  (``flatctl.scenario.builder``), with the type and default the parser applies (recorded while it
  parses),
  and the parameters of every registered system and constraint plug-in (from their signatures
  and numpydoc docstrings). A key without a description, or a description of a key the parser
  does not accept, stops the build.
- ``.. flatctl-results::``: the compare, bench, family and CBF-QP baseline tables, from
  ``docs/results/*.json``.
- ``.. flatctl-errors::``: the exception hierarchy of :mod:`flatctl.errors`.
- ``:flatctl-value:`compare_wmr:ictvo.rmse:.3f```: one number of ``docs/results/<file>.json``
  (a dotted key path, then a format: a Python format spec, ``ms`` for seconds shown in ms or s,
  ``x`` for a ratio shown as ``124×``, ``pct:<key>`` for a count as a percentage of another key),
  so that prose quoting a measurement cannot drift from it.
"""

from __future__ import annotations

import inspect
import json
import re
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.util.docutils import SphinxDirective, SphinxRole
from sphinx.util.nodes import nested_parse_with_titles

import flatctl

DOCS = Path(__file__).resolve().parents[1]

# ----------------------------------------------------------------------------- API index

API_GROUPS: list[tuple[str, str, list[str]]] = [
    (
        "Systems and signals",
        "A plant, its flat output and the references it follows.",
        [
            "FlatSystem",
            "Reference",
            "SplineReference",
            "CircleReference",
            "BentLineReference",
            "ConstantReference",
            "TimeVarying",
            "as_time_function",
        ],
    ),
    (
        "Costs, constraints and barriers",
        "What the layers optimise and keep; see :doc:`/theory` (M1-M4) and the relaxed "
        "barrier (:doc:`/relaxed_barrier`).",
        [
            "Cost",
            "Tracking",
            "Constraint",
            "LogBarrier",
            "ScheduledLogBarrier",
            "RelaxedLogBarrier",
        ],
    ),
    (
        "Layers and cascades",
        "The output layer (M5-M8), the input layer (M9, M10), and how layers are wired.",
        ["Layer", "OutputTVO", "InputTVO", "Cascade", "CascadeBuilder"],
    ),
    (
        "Running",
        "Simulation, results, scenario files, sweeps on Dask and plug-in discovery.",
        [
            "simulate",
            "sweep",
            "Result",
            "Scenario",
            "load_scenario",
            "bundled_scenario",
            "load_system",
            "load_constraint",
            "available_systems",
            "available_constraints",
            "register_system",
            "register_constraint",
        ],
    ),
]

#: Public names outside ``flatctl.__all__`` that a plug-in or layer author needs (documented when
#: importable).
API_EXTRAS: list[tuple[str, str, list[str]]] = [
    (
        "Checks and guards",
        "What is checked before and along a run besides the constraints themselves.",
        [
            "flatctl.engine.checks.ReferenceWarning",
            "flatctl.engine.checks.Finding",
            "flatctl.layers.regularity.RegularityGuard",
        ],
    ),
    (
        "Building blocks for layers and deployment",
        "Used when writing a layer (:doc:`/tutorials/new_layer`) or deploying a cascade "
        "(:doc:`/tutorials/deployment`).",
        [
            "flatctl.layers.BuildContext",
            "flatctl.layers.Guard",
            "flatctl.deploy.controller.SampledController",
            "flatctl.deploy.controller.generate_c",
            "flatctl.deploy.export.export_c",
            "flatctl.deploy.export.ExportedController",
            "flatctl.baselines.NMPC",
            "flatctl.baselines.CBFQP",
            "flatctl.model.bandwidth.reference_bandwidth",
            "flatctl.studies.campaign.run_campaign",
            "flatctl.studies.campaign.format_report",
        ],
    ),
]

ERROR_NAMES = {
    name
    for name in flatctl.__all__
    if inspect.isclass(getattr(flatctl, name))
    and issubclass(getattr(flatctl, name), (flatctl.FlatctlError, Warning))
}


def plugin_targets(group: str) -> dict[str, str]:
    """``name -> dotted public path`` of every plug-in registered in entry-point ``group``.

    The path is the package's re-export (``flatctl.systems.WheeledMobileRobot``) when the
    package exports the class, else its module path.
    """
    out = {}
    for ep in entry_points(group=group):
        module, _, attr = ep.value.partition(":")
        package = module.rsplit(".", 1)[0]
        try:
            pkg = __import__(package, fromlist=["__all__"])
            exported = attr in getattr(pkg, "__all__", ())
        except ImportError:
            exported = False
        out[ep.name] = f"{package}.{attr}" if exported else f"{module}.{attr}"
    return dict(sorted(out.items()))


def _importable(dotted: str) -> bool:
    module, _, attr = dotted.rpartition(".")
    try:
        return hasattr(__import__(module, fromlist=[attr]), attr)
    except ImportError:
        return False


#: The sub-packages in the order data flows through them (docs/architecture.md), after the
#: top of the package (the plug-in API and the ground).
PACKAGES = ["model", "layers", "engine", "deploy", "baselines", "scenario", "studies"]


def _package_of(dotted: str) -> str:
    """``"flatctl"`` or ``"flatctl.<sub-package>"`` where the object named ``dotted`` lives."""
    module, _, attr = dotted.rpartition(".")
    obj = getattr(__import__(module, fromlist=[attr]), attr)
    home = getattr(obj, "__module__", module) or module
    parts = home.split(".")
    if len(parts) > 2 and parts[0] == "flatctl" and parts[1] in PACKAGES:
        return f"flatctl.{parts[1]}"
    return "flatctl"


def _package_title(package: str) -> str:
    if package == "flatctl":
        return "flatctl: the plug-in API and the ground"
    doc = inspect.getdoc(__import__(package, fromlist=["__doc__"])) or ""
    first = doc.split("\n\n")[0].replace("\n", " ").split(":")[0].strip().rstrip(".")
    return f"{package}: {first[0].lower() + first[1:]}" if first else package


def api_names() -> dict[str, list[str]]:
    """Section title -> fully qualified names documented in ``api.rst``, one section per
    package (``flatctl``, then ``flatctl.model`` ... ``flatctl.studies``), then the errors and
    the plug-ins. Public names keep their short path (``flatctl.Cascade``), placed by the
    package that defines them; within a section, the reading order of :data:`API_GROUPS`."""
    public = [n for n in flatctl.__all__ if n not in ERROR_NAMES]
    reading = [n for _, _, names in API_GROUPS + API_EXTRAS for n in names]
    rank = {n: i for i, n in enumerate(reading)}
    dotted = [f"flatctl.{n}" for n in public]
    dotted += [n for _, _, names in API_EXTRAS for n in names if _importable(n)]
    by_package: dict[str, list[str]] = {}
    for name in dotted:
        by_package.setdefault(_package_of(name), []).append(name)
    sections: dict[str, list[str]] = {}
    for package in ["flatctl"] + [f"flatctl.{p}" for p in PACKAGES]:
        names = by_package.pop(package, [])
        key = lambda n: (rank.get(n.removeprefix("flatctl."), rank.get(n, len(rank))), n)  # noqa: E731
        if names:
            sections[_package_title(package)] = sorted(names, key=key)
    for package, names in by_package.items():  # a package not in PACKAGES yet
        sections[package] = sorted(names)
    sections["Errors and warnings"] = [f"flatctl.{n}" for n in sorted(ERROR_NAMES)]
    sections["System plug-ins"] = list(plugin_targets("flatctl.systems").values())
    sections["Constraint plug-ins"] = list(plugin_targets("flatctl.constraints").values())
    return sections


def write_api_index(path: Path) -> None:
    """Write the API reference page (an autosummary per section); unchanged text is not
    rewritten, so Sphinx does not rebuild it needlessly."""
    blurbs: dict[str, str] = {}
    blurbs["Errors and warnings"] = (
        "Every error flatctl raises on purpose is a :class:`~flatctl.FlatctlError`; the "
        "hierarchy and what each one means are on :doc:`/errors`."
    )
    blurbs["System plug-ins"] = (
        "Registered in the entry-point group ``flatctl.systems`` (``flatctl list``); load one by "
        "name with :func:`flatctl.load_system`. See :doc:`/tutorials/new_robot`."
    )
    blurbs["Constraint plug-ins"] = (
        "Registered in the entry-point group ``flatctl.constraints``; in a scenario file, "
        '``type = "<name>"`` (:doc:`/scenario_reference`). See :doc:`/tutorials/new_constraint`.'
    )
    lines = [
        ".. This file is generated by docs/_ext/flatctl_docs.py (write_api_index): do not edit.",
        "",
        "API reference",
        "=============",
        "",
        "Every public name of :mod:`flatctl` (``flatctl.__all__``), the building blocks a plug-in",
        "or layer author needs, and every registered plug-in, one page each, generated from the",
        "docstrings; grouped by the package that defines them, in the order data flows",
        "(:doc:`/architecture`). Public names are imported from the top (``flatctl.Cascade``).",
        "",
    ]
    for title, names in api_names().items():
        if not names:
            continue
        lines += [title, "-" * len(title), "", blurbs.get(title, ""), ""]
        lines += [".. autosummary::", "   :toctree: generated", "   :nosignatures:", ""]
        lines += [f"   {n}" for n in names]
        lines.append("")
    text = "\n".join(lines)
    if not path.is_file() or path.read_text() != text:
        path.write_text(text)


# ----------------------------------------------------------------------------- gallery order

#: The gallery in a newcomer's order: the paper's experiment, the other bundled robots, then
#: extending flatctl (a robot, a constraint, a graph, a layer), deploying, and the studies. An
#: example not listed comes after these, by file name.
GALLERY_ORDER = [
    "plot_paper_experiment.py",
    "plot_double_integrator.py",
    "plot_quadrotor.py",
    "plot_two_link_arm.py",
    "plot_car.py",
    "plot_new_constraint.py",
    "plot_cascade_graph.py",
    "plot_filter_layer.py",
    "plot_sampled_data.py",
    "plot_relaxed_rk4.py",
    "plot_campaign.py",
]


class GalleryOrder:
    """``within_subsection_order`` of sphinx-gallery: :data:`GALLERY_ORDER`, then by name."""

    def __init__(self, src_dir: str) -> None:
        self.src_dir = src_dir

    def __call__(self, filename: str) -> tuple[int, str]:
        name = Path(filename).name
        rank = GALLERY_ORDER.index(name) if name in GALLERY_ORDER else len(GALLERY_ORDER)
        return rank, name

    def __repr__(self) -> str:
        return f"<{type(self).__name__}: {', '.join(GALLERY_ORDER)}>"


# ----------------------------------------------------------------------------- helpers


class _RstDirective(SphinxDirective):
    """A directive that renders generated reStructuredText."""

    has_content = False

    def rst(self) -> list[str]:
        raise NotImplementedError

    def run(self) -> list[nodes.Node]:
        container = nodes.section()
        source = self.get_source_info()[0]
        nested_parse_with_titles(self.state, StringList(self.rst(), source=source), container)
        return container.children


def _table(header: list[str], rows: list[list[str]], widths: str | None = None) -> list[str]:
    lines = [".. list-table::", "   :header-rows: 1"]
    if widths:
        lines.append(f"   :widths: {widths}")
    lines.append("")
    for row in [header, *rows]:
        lines.append(f"   * - {row[0] or ' '}")
        lines += [f"     - {cell or ' '}" for cell in row[1:]]
    lines.append("")
    return lines


# ----------------------------------------------------------------------------- scenario reference


class ScenarioReference(_RstDirective):
    """Every table and key of the scenario schema (see :mod:`scenario_keys`)."""

    def rst(self) -> list[str]:
        from scenario_keys import documented_reference

        import flatctl.baselines.nmpc
        import flatctl.scenario.schema
        import flatctl.studies.family
        import flatctl.studies.family.draw

        # rebuilt when the schema, the family reader, the NMPC or a plug-in changes
        sources = [flatctl.scenario.schema, flatctl.studies.family, flatctl.studies.family.draw]
        sources += [flatctl.baselines.nmpc]
        sources += [ep.load() for g in ("flatctl.systems", "flatctl.constraints")
                    for ep in entry_points(group=g)]  # fmt: skip
        for source in sources:
            self.env.note_dependency(inspect.getsourcefile(source))
        out: list[str] = []
        for section, title, blurb, rows in documented_reference():
            heading = f"``[{section}]``" if section else "Top level"
            out += [heading, "~" * len(heading), "", title, ""]
            if blurb:
                out += [blurb, ""]
            if rows:
                out += _table(
                    ["key", "type", "default", "unit", "meaning"],
                    [[f"``{r.key}``", r.type, r.default, r.unit, r.meaning] for r in rows],
                    "14 14 14 10 48",
                )
        out += _plugin_parameters()
        return out


def _numpydoc_parameters(cls: type) -> dict[str, tuple[str, str]]:
    from numpydoc.docscrape import ClassDoc

    doc = ClassDoc(cls, config={"show_class_members": False})
    return {p.name.strip(): (p.type, " ".join(p.desc)) for p in doc["Parameters"]}


def plugin_parameters(group: str) -> dict[str, list[tuple[str, str, str, str]]]:
    """``plug-in name -> [(parameter, type, default, description)]`` from the signatures."""
    out = {}
    for ep in sorted(entry_points(group=group), key=lambda e: e.name):
        cls = ep.load()
        docs = {}
        for names, (kind, desc) in _numpydoc_parameters(cls).items():
            for name in names.split(","):
                docs[name.strip()] = (kind, desc)
        rows = []
        for p in inspect.signature(cls.__init__).parameters.values():
            if p.name == "self" or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                continue
            kind, desc = docs.get(p.name, ("", ""))
            default = "required" if p.default is p.empty else f"``{p.default!r}``"
            rows.append((p.name, kind, default, desc))
        out[ep.name] = rows
    return out


def _plugin_parameters() -> list[str]:
    out: list[str] = []
    for group, title, intro in (
        (
            "flatctl.systems",
            "System parameters (``[system] params``)",
            "``name`` is one of the registered systems below; ``params`` (an inline table) "
            "holds the keyword arguments of its class.",
        ),
        (
            "flatctl.constraints",
            "Constraint parameters (``[[output_layer.constraints]]``, "
            "``[[input_layer.constraints]]``)",
            "Each entry names a registered constraint by ``type``; every other key is a keyword "
            "argument of its class. A time-varying parameter is a number, a list, or a string "
            'expression of ``t`` (``"0.2 * t - 0.1"``; numbers, ``t``, ``pi``, ``+ - * / **``, '
            "``sin cos tan exp log sqrt tanh atan abs``), per entry in a list.",
        ),
    ):
        out += [title, "~" * len(title), "", intro, ""]
        targets = plugin_targets(group)
        for name, rows in plugin_parameters(group).items():
            out += [
                f"``{name}`` (:class:`{targets[name]}`)",
                "",
            ]
            if rows:
                out += _table(
                    ["key", "type", "default", "meaning"],
                    [[f"``{p}``", k, d, desc] for p, k, d, desc in rows],
                    "14 20 12 54",
                )
            else:
                out += ["No parameters.", ""]
    return out


# ----------------------------------------------------------------------------- results


def _ictvo_time(case: dict) -> str:
    """The IC-TVO column of a bench case: a whole run, or a sweep's wall time (the Dask cases,
    whose records have no single run)."""
    if case.get("ictvo_wall_s") is not None:
        return _ms(case["ictvo_wall_s"])
    if case.get("ictvo_sweep_wall_s") is not None:
        return f"{_ms(case['ictvo_sweep_wall_s'])} ({case['robots']} runs, {case['workers']} w.)"
    if case.get("serial_s") is not None:
        return (
            f"{_ms(case['serial_s'])} / {_ms(case['parallel_s'])} ({case['runs']} runs, 1 / "
            f"{case['workers']} workers: {case['speedup']:.2f}×)"
        )
    return ""


def _ms(seconds: float) -> str:
    return f"{1e3 * seconds:.1f} ms" if seconds < 1 else f"{seconds:.2f} s"


def _pair(d: dict, median: str, p90: str) -> str:
    a, b = d.get(median), d.get(p90)
    return f"{a:.3f} / {b:.3f}" if a is not None and b is not None else "–"


def _cbf_qp_table(env: Any) -> list[str]:
    """IC-TVO, the NMPC and the CBF-QP baseline per family, from docs/results/cbf_qp_*.json."""
    rows = []
    for path in sorted((DOCS / "results").glob("cbf_qp_*.json")):
        env.note_dependency(str(path))
        d = json.loads(path.read_text())
        walls = [d.get(f"{k}_wall_s_median") for k in ("ictvo", "nmpc", "cbf_qp")]
        rows.append(
            [
                f"``{path.stem.removeprefix('cbf_qp_')}``",
                str(d["draws"]),
                f"{d['ictvo_failures']} ({d['ictvo_failures_where_nmpc_feasible']})",
                str(d["nmpc_failures"]),
                f"{d['cbf_qp_failures']} ({d['cbf_qp_failures_where_nmpc_feasible']}; "
                f"{d['cbf_qp_infeasible_qp']} infeasible QP)",
                _pair(d, "rmse_ratio_median", "rmse_ratio_p90"),
                _pair(d, "cbf_qp_rmse_ratio_median", "cbf_qp_rmse_ratio_p90"),
                " / ".join("–" if w is None else _ms(w) for w in walls),
            ]
        )
    head = ["family", "draws", "IC-TVO failures (where the NMPC was feasible)", "NMPC failures",
            "CBF-QP failures (where the NMPC was feasible)",
            "RMSE ratio IC-TVO / NMPC, median / p90", "RMSE ratio CBF-QP / NMPC, median / p90",
            "median wall per draw, IC-TVO / NMPC / CBF-QP"]  # fmt: skip
    return _table(head, rows, "12 6 12 8 16 14 14 18")


def _campaign_table(env: Any) -> list[str]:
    """The 1 000-run campaigns against the NMPC, from docs/results/campaign_against_nmpc_*.json."""
    rows = []
    paths = sorted((DOCS / "results").glob("campaign_against_nmpc_seed*.json"))
    paths += sorted((DOCS / "results").glob("campaign_defaults_seed*.json"))
    for path in paths:
        env.note_dependency(str(path))
        d = json.loads(path.read_text())
        runs = d["runs"]
        rows.append(
            [
                str(d["seed"]),
                str(d.get("tuning", "drawn")),
                str(runs),
                str(d["ok"]),
                f"{d['failures_feasible']} ({100 * d['failures_feasible'] / runs:.1f} %)",
                str(d["failures_infeasible"]),
                str(d["violations"]),
                _pair(d, "rmse_ratio_median", "rmse_ratio_p90"),
            ]
        )
    head = ["seed", "tuning", "runs", "complete", "IC-TVO failures where the NMPC succeeds",
            "failures on problems no controller solves", "silent violations",
            "RMSE ratio IC-TVO / NMPC, median / p90"]  # fmt: skip
    return _table(head, rows, "6 8 6 10 20 18 10 18")


class Results(_RstDirective):
    """``.. flatctl-results:: compare`` or ``bench``: a table from docs/results/*.json."""

    required_arguments = 1

    def rst(self) -> list[str]:
        kind = self.arguments[0]
        if kind == "compare":
            path = DOCS / "results" / "compare_wmr.json"
            self.env.note_dependency(str(path))
            d = json.loads(path.read_text())
            i, n = d["ictvo"], d["nmpc"]
            rows = [
                ["RMSE (m)", f"{i['rmse']:.4f}", f"{n['rmse']:.4f}"],
                ["RMSE ratio IC-TVO / NMPC", f"{i['rmse'] / n['rmse']:.3f}", ""],
                [
                    "largest constraint value (negative: strictly feasible)",
                    f"{i['max_violation']:.2e}",
                    f"{n['max_violation']:.2e}",
                ],
                ["whole run", _ms(i["wall_s"]), _ms(n["wall_s"])],
                ["NMPC solve, median", "", f"{n.get('per_step_ms', float('nan')):.1f} ms"],
                ["NMPC failed solves", "", str(n.get("failures", ""))],
                ["wall-time ratio NMPC / IC-TVO", "", f"{d['ratio_wall']:.0f}×"],
            ]
            head = [f"scenario ``{d['scenario']}``", "IC-TVO", "NMPC"]
            return _table(head, rows, "50 25 25")
        if kind == "bench":
            path = DOCS / "results" / "bench.json"
            self.env.note_dependency(str(path))
            d = json.loads(path.read_text())
            rows = []
            for c in d["cases"]:
                nmpc = c.get("nmpc_wall_s")
                ratio = c.get("ratio")
                rmse = (
                    f"{c['ictvo_rmse']:.3f} / {c['nmpc_rmse']:.3f}"
                    if c.get("nmpc_rmse") is not None
                    else f"{c['ictvo_rmse']:.3f} / –"
                    if c.get("ictvo_rmse") is not None
                    else ""
                )
                rows.append(
                    [
                        f"``{c['name']}``",
                        _ictvo_time(c),
                        _ms(nmpc) if nmpc else "not run",
                        f"{ratio:.0f}×" if ratio else "",
                        rmse,
                        f"{c['ictvo_max_violation']:.1e}"
                        if c.get("ictvo_max_violation") is not None
                        else "",
                    ]
                )
            head = [
                "case",
                "IC-TVO",
                "NMPC (ipopt)",
                "ratio",
                "RMSE IC-TVO / NMPC (m)",
                "IC-TVO largest constraint value",
            ]
            out = _table(head, rows, "26 12 14 8 22 18")
            notes: dict[str, list[str]] = {}
            for c in d["cases"]:
                if c.get("note"):
                    notes.setdefault(c["note"], []).append(f"``{c['name']}``")
            if notes:
                out += ["Notes:", ""]
                out += [f"- {', '.join(names)}: {note}" for note, names in notes.items()]
                out.append("")
            return out
        if kind == "family":
            rows = []
            for path in sorted((DOCS / "results").glob("family_*.json")):
                self.env.note_dependency(str(path))
                d = json.loads(path.read_text())
                ratio = d.get("rmse_ratio_median"), d.get("rmse_ratio_p90")
                rows.append(
                    [
                        f"``{path.stem.removeprefix('family_')}``",
                        str(d["draws"]),
                        str(d["ictvo_failures"]),
                        str(d["nmpc_failures"]),
                        str(d["ictvo_failures_where_nmpc_feasible"]),
                        f"{ratio[0]:.3f} / {ratio[1]:.3f}" if None not in ratio else "",
                        f"{d['ratio_wall']:.0f}×" if d.get("ratio_wall") else "",
                    ]
                )
            head = ["family", "draws", "IC-TVO failures", "NMPC failures",
                    "IC-TVO failures where the NMPC was feasible", "RMSE ratio median / p90",
                    "wall-time ratio"]  # fmt: skip
            return _table(head, rows, "18 8 12 12 20 16 14")
        if kind == "cbf_qp":
            return _cbf_qp_table(self.env)
        if kind == "campaign":
            return _campaign_table(self.env)
        raise self.error(
            f"flatctl-results: unknown table {kind!r} (compare, bench, family, cbf_qp, campaign)"
        )


# ----------------------------------------------------------------------------- one value


def result_value(spec: str) -> str:
    """The text of ``:flatctl-value:`FILE:KEY.PATH[:FORMAT]``` (see the module docstring)."""
    name, _, rest = spec.partition(":")
    key, _, fmt = rest.partition(":")
    path = DOCS / "results" / f"{name.removesuffix('.json')}.json"
    if not path.is_file():
        raise ValueError(f"no results file {path.name}")
    data = json.loads(path.read_text())

    def lookup(dotted: str) -> Any:
        value: Any = data
        for part in dotted.split("."):
            if isinstance(value, list):
                matches = [c for c in value if isinstance(c, dict) and c.get("name") == part]
                if not matches:
                    raise KeyError(f"{path.name}: no case named {part!r} in {dotted!r}")
                value = matches[0]
            elif isinstance(value, dict) and part in value:
                value = value[part]
            else:
                raise KeyError(f"{path.name} has no {dotted!r}")
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise TypeError(f"{path.name}: {dotted!r} is {value!r}, not a number")
        return value

    value = lookup(key)
    if fmt == "ms":
        return _ms(value)
    if fmt == "x":
        return f"{value:.0f}×"
    if fmt.startswith("pct:"):
        return f"{100 * value / lookup(fmt[4:]):.1f} %"
    return format(value, fmt or "g")


class ResultValue(SphinxRole):
    """``:flatctl-value:`compare_wmr:ictvo.rmse:.3f```: one measured number, read at build."""

    def run(self) -> tuple[list[nodes.Node], list[nodes.system_message]]:
        name = self.text.partition(":")[0].removesuffix(".json")
        self.env.note_dependency(str(DOCS / "results" / f"{name}.json"))
        try:
            text = result_value(self.text)
        except (ValueError, KeyError, TypeError) as exc:
            msg = self.inliner.reporter.error(f"flatctl-value: {exc}", line=self.lineno)
            return [nodes.problematic(self.rawtext, self.rawtext)], [msg]
        return [nodes.inline(self.rawtext, text, classes=["flatctl-value"])], []


# ----------------------------------------------------------------------------- errors


class ErrorTaxonomy(_RstDirective):
    """The subclasses of FlatctlError (and FlatctlWarning) as a nested list."""

    def rst(self) -> list[str]:
        import flatctl.engine.checks
        import flatctl.errors

        for module in (flatctl.errors, flatctl.engine.checks):
            self.env.note_dependency(inspect.getsourcefile(module))
        out: list[str] = []

        def walk(cls: type, depth: int) -> None:
            doc = inspect.getdoc(cls) or ""
            first = doc.split("\n\n")[0].replace("\n", " ")
            public = cls.__name__ in flatctl.__all__
            name = (
                f":class:`~flatctl.{cls.__name__}`" if public else f"``{cls.__name__}`` (private)"
            )
            also = [
                b.__name__
                for b in cls.__bases__
                if not b.__module__.startswith("flatctl") and b not in (Exception, object)
            ]
            if also and depth:
                name += f" (also a ``{'``, ``'.join(also)}``)"
            out.append(f"{'  ' * depth}- {name}: {first}")
            out.append("")
            for sub in sorted(cls.__subclasses__(), key=lambda c: c.__name__):
                if sub.__module__.startswith("flatctl"):
                    walk(sub, depth + 1)

        walk(flatctl.FlatctlError, 0)
        walk(flatctl.FlatctlWarning, 0)
        return out


# ----------------------------------------------------------------------------- modules


class ModuleTable(_RstDirective):
    """Every module of the package with the first sentence of its docstring."""

    def rst(self) -> list[str]:
        import pkgutil

        rows = []
        for info in sorted(
            pkgutil.walk_packages(flatctl.__path__, "flatctl."), key=lambda i: i.name
        ):
            module = __import__(info.name, fromlist=["__doc__"])
            self.env.note_dependency(inspect.getsourcefile(module))
            doc = inspect.getdoc(module) or ""
            first = " ".join(doc.split("\n\n")[0].split())
            rows.append([f"``{info.name}``", first])
        return _table(["module", "what it does (its docstring)"], rows, "28 72")


# ----------------------------------------------------------------------------- theory links

_THEORY = re.compile(r"theory (?:§(\d)(?:\.(\d))?|M(\d+))(?:[–-]M\d+)?")


def _theory_link(match: re.Match) -> str:
    section, sub, equation = match.groups()
    suffix = f"-{sub}" if sub else ""
    label = f"m{equation}" if equation else f"theory-s{section}{suffix}"
    return f":ref:`{match.group(0)} <{label}>`"


def link_theory(app: Any, what: str, name: str, obj: Any, options: Any, lines: list[str]) -> None:
    """Docstrings cite the theory page as "theory §3" or "theory M7": make those links."""
    for i, line in enumerate(lines):
        if ">>>" in line or line.count("``") % 2:
            continue  # a doctest, or a literal that runs on to the next line
        parts = line.split("``")  # even parts are text, odd ones literals
        parts[::2] = [_THEORY.sub(_theory_link, part) for part in parts[::2]]
        lines[i] = "``".join(parts)


def setup(app: Any) -> dict[str, Any]:
    app.connect("autodoc-process-docstring", link_theory)
    app.add_directive("flatctl-scenario-reference", ScenarioReference)
    app.add_directive("flatctl-results", Results)
    app.add_directive("flatctl-errors", ErrorTaxonomy)
    app.add_directive("flatctl-modules", ModuleTable)
    app.add_role("flatctl-value", ResultValue())
    return {"parallel_read_safe": True, "parallel_write_safe": True}
