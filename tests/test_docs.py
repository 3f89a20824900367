"""The documentation site: it builds with warnings as errors, documents every public name and
every scenario key the parser accepts, and the examples in docstrings run.

The build (``sphinx-build -W``, the gallery examples executed) runs once per session, in a
subprocess, into a temporary folder; it takes 30-60 s on two cores.
"""

from __future__ import annotations

import copy
import doctest
import html
import importlib
import inspect
import os
import pkgutil
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import flatctl
from flatctl.scenario.builder import bundled_scenario, bundled_scenarios

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
sys.path.insert(0, str(DOCS / "_ext"))

import scenario_keys  # noqa: E402  (docs/_ext: the reference's link to the parser)


@pytest.fixture(scope="session")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The site built with warnings as errors (the README's docs command, into a temp folder)."""
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
         "-d", str(out / "doctrees"), str(DOCS), str(out / "html")],
        cwd=ROOT, capture_output=True, text=True, timeout=900,
        env={**os.environ, "FLATCTL_DOCS_RERUN": "1"},  # run every example, cached or not
    )  # fmt: skip
    assert proc.returncode == 0, f"sphinx-build -W failed:\n{proc.stderr[-6000:]}"
    return out / "html"


def _text(path: Path) -> str:
    return html.unescape(re.sub(r"<[^>]+>", " ", path.read_text()))


def test_the_site_builds_with_warnings_as_errors(site: Path) -> None:
    for page in ("index", "getting_started", "theory", "scenario_reference", "results", "api",
                 "errors", "tutorials/new_robot", "auto_examples/index"):  # fmt: skip
        assert (site / f"{page}.html").is_file(), page
    theory = _text(site / "theory.html")
    for label in [f"M{i}" for i in range(1, 11)]:  # docstrings cite these labels
        assert re.search(rf"\\tag{{{label}}}|\({label}\)|{label}\b", theory), label


_EXTERNAL = re.compile(r"^(?:[a-zA-Z][a-zA-Z0-9+.-]*:|//)")
_TAG = re.compile(r"<(script|link|img|iframe)\b([^>]*)>", re.I)
_ATTR = re.compile(r"""\b(src|href)\s*=\s*(?:"([^"]*)"|'([^']*)')""", re.I)


def external_resources(page: str) -> list[str]:
    """The ``src``/``href`` of every script, style sheet, icon, image or frame of ``page`` that
    points outside the site (a scheme such as ``https:``, or ``//host``; inline ``data:`` URLs
    are part of the page). Links a reader follows (``<a href>``) load nothing and are not
    counted."""
    found = []
    for tag, attrs in _TAG.findall(page):
        for _, dq, sq in _ATTR.findall(attrs):
            url = dq or sq
            if _EXTERNAL.match(url) and not url.startswith("data:"):
                found.append(f"<{tag}> {url}")
    return found


def test_external_resources_are_found() -> None:
    page = (
        '<script src="https://cdn.example/x.js"></script><link rel="stylesheet" href="//h/x.css">'
        '<script src="_static/mathjax/tex-chtml.js"></script><a href="https://example.org">x</a>'
        "<img src='data:image/png;base64,AA'>"
    )
    assert external_resources(page) == ["<script> https://cdn.example/x.js", "<link> //h/x.css"]


def test_no_page_loads_anything_from_outside_the_site(site: Path) -> None:
    """A reader offline (or behind a firewall) sees the same site: MathJax and every script and
    style come with the build (sphinx-mathjax-offline copies MathJax into ``_static``)."""
    assert (site / "_static" / "mathjax" / "tex-chtml.js").is_file()
    offenders = {}
    for path in sorted(site.rglob("*.html")):
        found = external_resources(path.read_text(errors="replace"))
        if found:
            offenders[str(path.relative_to(site))] = found
    first = dict(list(offenders.items())[:5])
    assert not offenders, f"pages loading from outside the site: {first}"
    theory = (site / "theory.html").read_text()
    assert "_static/mathjax/tex-chtml.js" in theory
    # M10 is an aligned block with a tag: Sphinx must not wrap it in split (MathJax refuses a
    # tag there), so it is an amsmath equation* (written out as it is, numbered by its tag only)
    m10 = theory[theory.rindex("<div ", 0, theory.index(r"\tag{M10}")) :]
    m10 = m10[: m10.index(r"\tag{M10}")]
    assert r"\begin{split}" not in m10 and 'class="eqno"' not in m10


def test_every_gallery_example_ran_and_drew(site: Path) -> None:
    examples = sorted((DOCS / "examples").glob("plot_*.py"))
    assert len(examples) >= 7
    for example in examples:
        page = site / "auto_examples" / f"{example.stem}.html"
        assert page.is_file(), example.name
        assert "sphx-glr-single-img" in page.read_text() or "sphx-glr-multi-img" in (
            page.read_text()
        ), f"{example.name} drew no figure"


def _plugin_pages(group: str) -> dict[str, set[str]]:
    from importlib.metadata import entry_points

    out = {}
    for ep in entry_points(group=group):
        cls = ep.load()
        package = cls.__module__.rsplit(".", 1)[0]
        out[ep.name] = {f"{cls.__module__}.{cls.__name__}", f"{package}.{cls.__name__}"}
    return out


def test_every_public_name_and_plugin_has_an_api_page(site: Path) -> None:
    api = (site / "api.html").read_text()
    missing = []
    for name in flatctl.__all__:
        if not (site / "generated" / f"flatctl.{name}.html").is_file():
            missing.append(name)
        elif f"generated/flatctl.{name}.html" not in api:
            missing.append(f"{name} (not linked from the API page)")
    plugins = {
        **{f"system {k}": v for k, v in _plugin_pages("flatctl.systems").items()},
        **{f"constraint {k}": v for k, v in _plugin_pages("flatctl.constraints").items()},
    }
    # installed plug-ins (entry points); classes registered in-process by a test need no page
    assert {k.split()[1] for k in plugins if k.startswith("system")} <= set(
        flatctl.available_systems()
    )
    assert {k.split()[1] for k in plugins if k.startswith("constraint")} <= set(
        flatctl.available_constraints()
    )
    for label, paths in plugins.items():
        if not any((site / "generated" / f"{p}.html").is_file() for p in paths):
            missing.append(label)
    assert not missing, f"no API page for {missing}"


def _variants() -> list[dict]:
    """The bundled scenarios and variants that take the builder's other branches."""
    base = [tomllib.loads(bundled_scenario(n).read_text()) for n in bundled_scenarios()]
    wmr = tomllib.loads(bundled_scenario("wmr_paper").read_text())
    relaxed = copy.deepcopy(wmr)
    relaxed["output_layer"] = {
        "c0": 2.0, "rate": 0.5, "c_max": 50.0, "barrier": "relaxed", "delta": 0.05,
        "degree": 4, "tolerance": 0.5, "poles": [-4.0, -4.0],
        "constraints": wmr["output_layer"]["constraints"],
    }  # fmt: skip
    relaxed["input_layer"].update(
        {"barrier": "relaxed", "delta": 0.01, "degree": 4, "tolerance": 0.1, "initial": "projected"}
    )
    relaxed["simulation"].update({"method": "rk4", "dt": 0.01, "max_num_steps": 1000})
    reach = copy.deepcopy(wmr)
    reach["input_layer"] = {
        "c": "20 + t", "reach": 0.5, "gain": 40.0, "rate_limit": 50.0, "deviation_scale": "box",
        "scale": False, "regular_margin": False, "output_weight": 0.5,
        "constraints": wmr["input_layer"]["constraints"],
    }  # fmt: skip
    reach["output_layer"]["coefficients"] = [9.0, 6.0]
    reach["output_layer"].update(
        {"preserve": True, "preserve_onset": 0.4, "preserve_width": 1.0, "preserve_reach": 4.0}
    )
    reach["output_layer"].pop("poles", None)
    reach["cost"] = {"weight": 2.0}
    reach["description"] = "a variant"
    circle = copy.deepcopy(wmr)
    circle["reference"] = {
        "type": "circle", "center": [0.0, -1.0], "radius": 2.0, "rate": 0.5, "phase": -1.5708,
    }  # fmt: skip
    circle["output_layer"] = {
        "c": "5 + t", "poles": [-3.0, -3.0], "constraints": wmr["output_layer"]["constraints"]
    }  # fmt: skip
    own = copy.deepcopy(wmr)
    own["system"] = {"class": "flatctl.systems.wmr:WheeledMobileRobot", "params": {}}
    return [*base, relaxed, reach, circle, own]


def test_the_builder_reads_every_key_the_schema_declares() -> None:
    """Every declared key is read by the builder in some scenario (a declared key it never reads
    would be silently ignored; the builder also refuses one present but unread); ``[nmpc]`` is
    handed to the NMPC, whose keywords must cover it, and ``[family]`` to
    :mod:`flatctl.studies.family`, whose docstring must define each of its keys."""
    from flatctl.baselines import NMPC
    from flatctl.scenario.builder import _build, _Reader
    from flatctl.scenario.fleet import build_fleet_scenario
    from flatctl.scenario.schema import SCHEMA
    from flatctl.studies import family

    seen: set[tuple[str, str]] = set()
    for data in _variants():
        reader = _Reader("", "<variant>")
        if "fleet" in data:  # a fleet file has its own builder, on the same reader
            build_fleet_scenario(data, "<variant>", reader=reader)
        else:
            _build(reader, data)
        seen |= reader.seen
    declared = {(t.name, k.name) for t in SCHEMA.values() if not t.handed_to for k in t.keys}
    assert not declared - seen, f"declared but never read: {sorted(declared - seen)}"
    assert set(SCHEMA["nmpc"].names()) <= set(inspect.signature(NMPC.__init__).parameters)
    assert set(SCHEMA["family"].names()) == set(family.FAMILY_KEYS)
    for key in family.FAMILY_KEYS:
        assert f"``{key} = " in (family.__doc__ or ""), f"[family] {key} is not documented"
    assert scenario_keys.accepted_keys() == {
        (t.name, k.name) for t in SCHEMA.values() for k in t.keys
    }


def test_the_scenario_reference_lists_every_key_the_parser_accepts(site: Path) -> None:
    page = (site / "scenario_reference.html").read_text()
    chunks = {}
    for match in re.finditer(r'<section id="([^"]+)">(.*?)(?=<section id=|\Z)', page, re.S):
        chunks[match.group(1)] = match.group(2)
    missing = []
    for section, key in sorted(scenario_keys.accepted_keys()):
        anchor = section.replace("_", "-") if section else "top-level"
        chunk = chunks.get(anchor, "")
        if f'<span class="pre">{key}</span>' not in chunk:
            missing.append(f"[{section}] {key}")
    assert not missing, f"the scenario reference does not list {missing}"
    for group in ("flatctl.systems", "flatctl.constraints"):
        for name, rows in scenario_keys_plugin_parameters(group).items():
            for parameter in rows:
                assert f'<span class="pre">{parameter}</span>' in page, (name, parameter)


def scenario_keys_plugin_parameters(group: str) -> dict[str, list[str]]:
    from importlib.metadata import entry_points

    out = {}
    for ep in entry_points(group=group):
        params = inspect.signature(ep.load().__init__).parameters.values()
        out[ep.name] = [
            p.name
            for p in params
            if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        ]
    return out


def _modules() -> list[str]:
    names = []
    for package in (flatctl, importlib.import_module("flatctl.systems"),
                    importlib.import_module("flatctl.constraints")):  # fmt: skip
        names.append(package.__name__)
        for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
            names.append(info.name)
    return sorted(set(names))


@pytest.mark.parametrize("module", _modules())
def test_docstring_examples_run(module: str, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # examples that write files write them here
    # examples may register plug-ins in this process (register_system's does): undo that after
    from flatctl import registry

    snapshot = {group: dict(classes) for group, classes in registry._REGISTERED.items()}
    monkeypatch.setattr(registry, "_REGISTERED", snapshot)
    mod = importlib.import_module(module)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    failures = []
    for test in finder.find(mod, module):
        if test.examples:
            result = runner.run(test, out=failures.append)
            assert result.failed == 0, f"{test.name}:\n{''.join(failures)}"
