"""Robustness of a scenario's output-layer tuning: 81 perturbed runs (docs/tuning.md).

Each run scales the whole penalty schedule ``c(t)`` by 0.9, 1 or 1.1, the output layer's poles by
0.93, 1 or 1.07 and the barrier reach by 0.9, 1 or 1.1, and shifts ``c(t)`` in time by -0.1, 0 or
+0.1 s (``c(t) -> c(t - dt)``; a time-varying reach moves with it). A tuning passes when every
perturbed run completes strictly feasible: a schedule timed to a knife edge fails some of them.

Usage: ``python docs/wmr_tuning.py [SCENARIO.toml] [--corners] [--starts N]
[--set SECTION.KEY=VALUE ...]`` (default: the bundled ``wmr_paper``; ``--corners`` runs only the 16
corners of the box; ``--starts N`` also runs the nominal
tuning from N starts moved by up to 0.1 m, the draw of ``flatctl bench``'s batch cases; each
``--set`` replaces one existing line ``KEY = ...`` of a section by ``KEY = VALUE``, VALUE in TOML,
to try another tuning without editing the file). Prints the failing runs, then how many fail and
the RMSE spread of the others; exits 1 if any fails.

Example (the bundled tuning with a larger output weight and a longer reach; docs/tuning.md has one
such command per row of its table)::

    python docs/wmr_tuning.py --set input_layer.output_weight=0.055 --set output_layer.reach=0.25

The scenario's ``[output_layer]`` must give its penalty either as ``c = "..."`` (an expression of
``t``) or as ``c0``, ``rate`` and optionally ``c_max`` (the capped exponential
``1 / (exp(-rate t) / c0 + 1 / c_max)``, which the perturbed run writes as an expression),
``reach`` (a number or an expression of ``t``) and ``poles`` or ``coefficients`` (the target
system's characteristic coefficients ``a_0, ..., a_{k-1}``, e.g. for complex poles; scaling the
poles by ``f`` scales ``a_j`` by ``f^(k-j)``), each on one line.
"""

from __future__ import annotations

import argparse
import itertools
import re
import sys
from pathlib import Path

import numpy as np

import flatctl as fc
from flatctl.engine.batch import perturbed_starts
from flatctl.scenario.builder import parse_scenario

C_SCALES = (0.9, 1.0, 1.1)
POLE_SCALES = (0.93, 1.0, 1.07)
REACH_SCALES = (0.9, 1.0, 1.1)
SHIFTS = (-0.1, 0.0, 0.1)  # s
_NUMBER = r"[-+\d.eE]+"
_SCHEDULE = {
    key: re.compile(rf"^{key} = (?P<value>{_NUMBER})\n", re.M) for key in ("c0", "rate", "c_max")
}
_LINE = {
    "c": re.compile(r'^c = "(?P<value>[^"\n]+)"$', re.M),
    "reach": re.compile(r'^reach = (?P<value>"[^"\n]+"|[-+\d.eE]+)$', re.M),
    "poles": re.compile(r"^(?P<key>poles|coefficients) = \[(?P<value>[^\]\n]+)\]$", re.M),
}


def perturbations(corners: bool = False) -> list[tuple[float, float, float, float]]:
    """``(c scale, pole scale, reach scale, shift in s)`` of every perturbed run (81, or the 16
    corners); with ``corners=False`` the nominal run is number 40."""
    if corners:
        axes = (C_SCALES, POLE_SCALES, REACH_SCALES, SHIFTS)
        return list(itertools.product(*[(axis[0], axis[-1]) for axis in axes]))
    return list(itertools.product(C_SCALES, POLE_SCALES, REACH_SCALES, SHIFTS))


def _shifted(expression: str, dt: float) -> str:
    """``expression`` with ``t`` replaced by ``t - dt``."""
    if dt == 0:
        return expression
    return re.sub(r"\bt\b", f"(t - {dt})" if dt > 0 else f"(t + {-dt})", expression)


def _section(text: str, name: str = "output_layer") -> tuple[int, int]:
    """Start and end of the table ``[name]`` in ``text`` (up to the next table header)."""
    start = text.index(f"[{name}]\n")
    following = re.search(r"^\[", text[start + 1 :], re.M)
    return start, start + 1 + following.start() if following else len(text)


def with_setting(text: str, setting: str) -> str:
    """Apply one ``SECTION.KEY=VALUE``: the line ``KEY = ...`` of ``[SECTION]`` becomes
    ``KEY = VALUE``."""
    target, _, value = setting.partition("=")
    section_name, _, key = target.rpartition(".")
    if not (section_name and key and value):
        raise SystemExit(f"--set wants SECTION.KEY=VALUE, got {setting!r}")
    start, end = _section(text, section_name)
    line = re.compile(rf"^{re.escape(key)} = .*$", re.M)
    section, count = line.subn(lambda _: f"{key} = {value}", text[start:end], count=1)
    if not count:
        raise SystemExit(f"[{section_name}] has no line '{key} = ...' to replace")
    return text[:start] + section + text[end:]


def _as_expression(section: str) -> str:
    """``section`` with a ``c0`` / ``rate`` / ``c_max`` schedule replaced by the equivalent line
    ``c = "..."`` (unchanged if it has none)."""
    found = {key: pattern.search(section) for key, pattern in _SCHEDULE.items()}
    if found["c0"] is None:
        return section
    c0 = found["c0"]["value"]
    rate = found["rate"]["value"] if found["rate"] else "0.0"
    cap = f" + 1 / {found['c_max']['value']}" if found["c_max"] else ""
    line = f'c = "1 / (exp(-{rate} * t) / {c0}{cap})"\n'
    for match in sorted((m for m in found.values() if m), key=lambda m: -m.start()):
        section = section[: match.start()] + section[match.end() :]
    head = section.index("\n") + 1  # right under the [output_layer] header
    return section[:head] + line + section[head:]


def perturbed(text: str, f: float, fp: float, fr: float, dt: float) -> str:
    """The scenario ``text`` with its output-layer tuning perturbed as described above."""
    start, end = _section(text)
    section = _as_expression(text[start:end])
    found = {key: pattern.search(section) for key, pattern in _LINE.items()}
    missing = [key for key, match in found.items() if match is None]
    if missing:
        raise SystemExit(f"[output_layer] lacks a one-line {', '.join(missing)} to perturb")
    c = f'c = "{f} * ({_shifted(found["c"]["value"], dt)})"'
    reach_value = found["reach"]["value"]
    if reach_value.startswith('"'):
        reach = f'reach = "{fr} * ({_shifted(reach_value.strip(chr(34)), dt)})"'
    else:
        reach = f"reach = {fr * float(reach_value)}"
    values = [float(v) for v in found["poles"]["value"].split(",")]
    if found["poles"]["key"] == "poles":
        poles = f"poles = {[fp * p for p in values]}"
    else:  # a_j of s^k + a_{k-1} s^(k-1) + ... + a_0: poles scaled by fp scale a_j by fp^(k-j)
        order = len(values)
        poles = f"coefficients = {[a * fp ** (order - j) for j, a in enumerate(values)]}"
    replacements = {"c": c, "reach": reach, "poles": poles}
    for key, match in sorted(found.items(), key=lambda kv: -kv[1].start()):
        section = section[: match.start()] + replacements[key] + section[match.end() :]
    return text[:start] + section + text[end:]


def run_starts(text: str, count: int) -> list[str]:
    """Run the scenario from the bench's perturbed starts; a line for each start that raises."""
    scenario = parse_scenario(text.replace("jit = true", "jit = false"))
    failures = []
    for i, x0 in enumerate(perturbed_starts(scenario.x0, count)):
        try:
            fc.simulate(scenario.cascade, x0, scenario.t_final, **scenario.simulation)
        except fc.FlatctlError as exc:
            when = float("nan") if exc.time is None else exc.time
            failures.append(
                f"start {i} {np.round(x0, 4).tolist()}: {type(exc).__name__} at {when:.3f} s"
            )
    return failures


def run(text: str) -> fc.Result:
    """Simulate a scenario text without JIT (raises on a lost constraint)."""
    scenario = parse_scenario(text.replace("jit = true", "jit = false"))
    return fc.simulate(scenario.cascade, scenario.x0, scenario.t_final, **scenario.simulation)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", type=Path, default=None)
    parser.add_argument("--corners", action="store_true", help="the 16 corners only")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    parser.add_argument(
        "--starts", type=int, default=0, metavar="N", help="also run N perturbed starts"
    )
    args = parser.parse_args(argv)
    path = args.scenario or fc.bundled_scenario("wmr_paper")
    corners = args.corners
    text = path.read_text()
    for setting in args.set:
        text = with_setting(text, setting)
    try:
        nominal = run(text).rmse()
    except fc.FlatctlError as exc:
        print(f"{path.name}: the nominal run fails: {type(exc).__name__}: {exc}")
        return 1
    rmse = []
    for f, fp, fr, dt in perturbations(corners):
        try:
            rmse.append(run(perturbed(text, f, fp, fr, dt)).rmse())
        except fc.FlatctlError as exc:
            rmse.append(np.nan)
            when = float("nan") if exc.time is None else exc.time
            print(
                f"c x{f} poles x{fp} reach x{fr} shift {dt:+.1f} s: {type(exc).__name__} "
                f"at t = {when:.3f} s"
            )
    values = np.array(rmse)
    ok = values[~np.isnan(values)]
    spread = (
        f"RMSE min {ok.min():.4f}, median {np.median(ok):.4f}, max {ok.max():.4f} m"
        if ok.size
        else "no run completes"
    )
    print(
        f"{path.name}: {values.size - ok.size} of {values.size} perturbed runs fail; {spread}; "
        f"nominal {nominal:.4f} m"
    )
    failed_starts = run_starts(text, args.starts) if args.starts else []
    for line in failed_starts:
        print(line)
    if args.starts:
        print(f"{len(failed_starts)} of {args.starts} perturbed starts fail")
    return 0 if ok.size == values.size and not failed_starts else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
