"""
A campaign: generated scenarios, counted by outcome
===================================================

``flatctl campaign --n 200 --seed 0`` draws random scenarios (system, reference, constraints,
barriers, integrator), runs each, and counts the outcomes: completed, or stopped by one of
flatctl's errors (:doc:`/errors`). What must never happen is a **silent violation**: a run that
returns normally with a sample outside a strict constraint (each returned sample is re-checked
against the constraint objects). This is a small campaign (12 runs); see :doc:`/tutorials/sweeps`.
"""

import matplotlib.pyplot as plt

from flatctl.studies.campaign import format_report, run_campaign

report = run_campaign(12, seed=0)
print(format_report(report))
assert report["violations"] == 0

# %%
# Outcomes by system.
systems = sorted(report["by_system"])
ok = [report["by_system"][s]["ok"] for s in systems]
runs = [report["by_system"][s]["runs"] for s in systems]
fig, ax = plt.subplots(figsize=(5, 2.6))
ax.barh(systems, runs, color="#dde6f5", label="runs")
ax.barh(systems, ok, color="tab:blue", label="completed, strictly feasible")
ax.set(xlabel="runs")
ax.legend(fontsize=7, loc="lower right")
fig.tight_layout()
