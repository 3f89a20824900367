"""Where IC-TVO loses tracking to the NMPC on the WMR scenario: the meeting with the wall.

Runs both controllers on a scenario (default: the bundled ``wmr_paper``) in one process and prints,
every 0.1 s over t = 3.4-4.7 s, each one's tracking error (m), speed s (m/s), heading th (rad),
applied acceleration a (m/s^2) and turn rate w (rad/s) and the wall's constraint value f; then how
the excess squared tracking error of IC-TVO over the NMPC splits over time windows (a negative
share: IC-TVO tracks better there). docs/tuning.md quotes these numbers.

Usage: ``python docs/wmr_meeting.py [SCENARIO.toml]``
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import flatctl as fc
from flatctl.baselines import NMPC

ROWS = np.arange(3.4, 4.75, 0.1)  # s
WINDOWS = ((0.0, 3.5), (3.5, 3.8), (3.8, 4.3), (4.3, 4.6), (4.6, np.inf))  # s


def squared_error(result: fc.Result) -> np.ndarray:
    """Squared tracking error at every sample, shape (N,)."""
    return np.sum((result.y - result.reference) ** 2, axis=1)


def main(argv: list[str]) -> int:
    path = Path(argv[0]) if argv else fc.bundled_scenario("wmr_paper")
    scenario = fc.load_scenario(path)
    x0, t_final = scenario.x0, scenario.t_final
    runs = {
        "IC-TVO": fc.simulate(scenario.cascade, x0, t_final, **scenario.simulation),
        "NMPC": fc.simulate(NMPC.from_scenario(scenario), x0, t_final),
    }
    for name, result in runs.items():
        error = np.sqrt(squared_error(result))
        print(f"{name}: RMSE {result.rmse():.4f} m")
        for t in ROWS:
            i = int(np.argmin(np.abs(result.times - t)))
            x, u = result.states[i], result.u[i]
            print(
                f"  t = {result.times[i]:.1f} s  error {error[i]:.3f}  s {x[3]:.3f}  th {x[2]:+.3f}"
                f"  a {u[0]:+.2f}  w {u[1]:+.2f}  f {result.output_constraints[i, 0]:+.4f}"
            )
    ictvo, nmpc = runs["IC-TVO"], runs["NMPC"]
    excess = squared_error(ictvo) - squared_error(nmpc)
    print("share of IC-TVO's excess squared error over the NMPC's:")
    for start, end in WINDOWS:
        window = (ictvo.times >= start) & (ictvo.times < end)
        share = 100 * excess[window].sum() / excess.sum()
        print(f"  t in [{start:.1f}, {end:.1f}) s: {share:+.0f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
