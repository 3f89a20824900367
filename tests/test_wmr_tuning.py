"""The bundled WMR tuning is not a knife edge: nudging its gains keeps the wall (docs/tuning.md).

The 16 corners of the perturbation box of ``docs/wmr_tuning.py`` (the whole ``c(t)`` scaled by
0.9 or 1.1, the poles by 0.93 or 1.07, the reach by 0.9 or 1.1, the second rise shifted by
-0.1 or +0.1 s) must all complete strictly feasible, with a tracking error near the nominal one.
"""

from __future__ import annotations

import itertools
import re

import numpy as np

import flatctl as fc
from flatctl.scenario import parse_scenario

TEXT = fc.bundled_scenario("wmr_paper").read_text().replace("jit = true", "jit = false")
SCHEDULE = re.compile(
    r'c = "1 / \(exp\(-t\) / 10 \+ 1 / (?P<cmax>[\d.]+)\) \+ '
    r'1 / \(exp\(-6 \* \(t - (?P<t1>[\d.]+)\)\) / [\d.]+ \+ 1 / (?P<late>[\d.]+)\)"\n'
    r"reach = (?P<reach>[\d.]+)\npoles = \[(?P<pole>-[\d.]+), -[\d.]+\]\n"
)


def _run(text: str) -> fc.Result:
    scenario = parse_scenario(text)
    return fc.simulate(scenario.cascade, scenario.x0, scenario.t_final, **scenario.simulation)


def test_bundled_tuning_survives_perturbed_gains() -> None:
    found = SCHEDULE.search(TEXT)
    assert found, "the bundled output layer is not in the form docs/wmr_tuning.py perturbs"
    cmax, t1, late, reach = (float(found[k]) for k in ("cmax", "t1", "late", "reach"))
    pole = float(found["pole"])
    nominal = _run(TEXT).rmse()
    for f, fp, fr, dt in itertools.product([0.9, 1.1], [0.93, 1.07], [0.9, 1.1], [-0.1, 0.1]):
        c = (
            f"{f} * (1 / (exp(-t) / 10 + 1 / {cmax}) + "
            f"1 / (exp(-6 * (t - {t1 + dt})) / {cmax} + 1 / {late}))"
        )
        block = f'c = "{c}"\nreach = {reach * fr}\npoles = [{pole * fp}, {pole * fp}]\n'
        result = _run(TEXT.replace(found[0], block))  # raises if the wall or a limit is lost
        assert result.max_violation() < 0
        assert abs(result.rmse() - nominal) < 0.03 * nominal, (f, fp, fr, dt, result.rmse())
    assert np.isfinite(nominal)
