"""Robustness of the WMR scenario's output-layer tuning: perturb c0, rate and the poles by +-10 %.

Usage: ``python docs/wmr_tuning.py C0 RATE C_MAX POLE`` (defaults: the bundled scenario's values).
Prints how many of the 27 perturbed runs fail and the spread of their RMSE.
"""

import itertools
import re
import sys

import numpy as np

import flatctl as fc
from flatctl.scenario import parse_scenario

text = fc.bundled_scenario("wmr_paper").read_text().replace("jit = true", "jit = false")
block = re.search(r"\[output_layer\]\nc0 = .*\nrate = .*\nc_max = .*\npoles = .*\n", text).group(0)
c0, rate, c_max, pole = (float(a) for a in (sys.argv[1:5] or (10.0, 1.0, 18.0, 6.0)))
rmse = []
for f0, fr, fp in itertools.product([0.9, 1.0, 1.1], repeat=3):
    p = pole * (1 + (fp - 1) * 0.7)
    new = (f"[output_layer]\nc0 = {c0 * f0}\nrate = {rate * fr}\nc_max = {c_max}\n"
           f"poles = [{-p}, {-p}]\n")
    scenario = parse_scenario(text.replace(block, new))
    try:
        run = fc.simulate(scenario.cascade, scenario.x0, scenario.t_final, **scenario.simulation)
        rmse.append(run.rmse())
    except fc.FlatctlError as exc:
        rmse.append(np.nan)
        print(f"c0 {c0 * f0:.3g} rate {rate * fr:.3g} pole {-p:.3g}: {type(exc).__name__}")
rmse = np.array(rmse)
print(f"c0={c0:g} rate={rate:g} c_max={c_max:g} poles={-pole:g}: {np.isnan(rmse).sum()} of "
      f"{rmse.size} perturbed runs fail; RMSE min {np.nanmin(rmse):.4f}, median "
      f"{np.nanmedian(rmse):.4f}, max {np.nanmax(rmse):.4f} m; nominal {rmse[13]:.4f} m")
