"""Robustness of the WMR scenario's output-layer tuning: 81 perturbed runs.

The bundled schedule is ``c(t) = 1/(e^-t/10 + 1/C_MAX) + 1/(e^(-6 (t - T_RAMP))/C_MAX + 1/C_LATE)``
with a barrier reach ``REACH``: a smooth rise from 6.4 towards ``C_MAX``, then, once the robot runs
along the wall, a second rise centred on ``T_RAMP`` towards ``C_MAX + C_LATE``. Each run scales the
whole ``c(t)`` by 0.9, 1 or 1.1, the poles by 0.93, 1 or 1.07 and the reach by 0.9, 1 or 1.1, and
shifts ``T_RAMP`` by -0.1, 0 or +0.1 s.

Usage: ``python docs/wmr_tuning.py [C_MAX T_RAMP C_LATE POLE REACH]`` (defaults: the bundled
scenario; ``C_LATE = 0`` drops the second rise, ``REACH = 0`` the reach). Prints how many of the
runs fail and their RMSE spread.
"""

import itertools
import re
import sys

import numpy as np

import flatctl as fc
from flatctl.scenario import parse_scenario

TEMPLATE = "{f} * (1 / (exp(-t) / 10 + 1 / {c_max}){late})"
LATE = " + 1 / (exp(-6 * (t - {t_ramp})) / {c_max} + 1 / {c_late})"


def schedule(f: float, c_max: float, t_ramp: float, c_late: float) -> str:
    late = LATE.format(t_ramp=t_ramp, c_max=c_max, c_late=c_late) if c_late > 0 else ""
    return TEMPLATE.format(f=f, c_max=c_max, late=late)


text = fc.bundled_scenario("wmr_paper").read_text().replace("jit = true", "jit = false")
block = re.search(r"\[output_layer\]\nc = .*\nreach = .*\npoles = .*\n", text).group(0)
args = sys.argv[1:6] or (13.0, 4.5, 400.0, 6.0, 0.25)
c_max, t_ramp, c_late, pole, reach = (float(a) for a in args)
rmse = []
for f, fp, fr, dt in itertools.product(
    [0.9, 1.0, 1.1], [0.93, 1.0, 1.07], [0.9, 1.0, 1.1], [-0.1, 0.0, 0.1]
):
    c = schedule(f, c_max, round(t_ramp + dt, 6), c_late)
    reach_line = f"reach = {reach * fr}\n" if reach > 0 else ""
    new = f'[output_layer]\nc = "{c}"\n{reach_line}poles = [{-pole * fp}, {-pole * fp}]\n'
    scenario = parse_scenario(text.replace(block, new))
    try:
        run = fc.simulate(scenario.cascade, scenario.x0, scenario.t_final, **scenario.simulation)
        rmse.append(run.rmse())
    except fc.FlatctlError as exc:
        rmse.append(np.nan)
        when = getattr(exc, "time", float("nan"))
        print(
            f"c x{f} poles x{fp} reach x{fr} ramp {dt:+.1f} s: {type(exc).__name__} "
            f"at t = {when:.3f} s"
        )
rmse = np.array(rmse)
ok = rmse[~np.isnan(rmse)]
spread = (
    f"RMSE min {ok.min():.4f}, median {np.median(ok):.4f}, max {ok.max():.4f} m"
    if ok.size
    else "no run completes"
)
print(
    f"c_max={c_max:g} t_ramp={t_ramp:g} c_late={c_late:g} poles={-pole:g} reach={reach:g}: "
    f"{rmse.size - ok.size} of {rmse.size} perturbed runs fail; {spread}; nominal {rmse[40]:.4f} m"
)
