"""Fleet runs keep every separation and obstacle constraint strictly (issue 22, Tests).

Two double integrators swap ends of a line along bent references while a disc of random radius
crosses on a random straight path at a random time and speed; the starts are jittered off the
references and the distance, bend and controller (one stacked cascade, or one cascade per robot
with the separation split at the references' midpoint) are drawn too. A draw is kept when it is
well posed as the fleet campaign asks (flatctl/studies/campaign/fleet.py): the references at
least half the distance apart, each at least ``r / 2 + 0.1`` m from the disc's centre, starts and
goals ``r + 0.3`` m outside it. Every run must then complete, and the campaign's independent
check must find nothing: every constraint of every cascade strictly negative at every sample,
the true smallest pairwise distance above its limit and the true disc clearance positive.
"""

from __future__ import annotations

import warnings

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import flatctl as fc
from flatctl.scenario.fleet import FleetProblem, swap_references
from flatctl.studies.campaign.fleet import check_fleet, simulate_fleet
from flatctl.systems import DoubleIntegrator

T_FINAL = 3.0
SIMULATION = {"method": "rk4", "dt": 2e-3}
small = st.floats(-0.15, 0.15)


@settings(max_examples=6, deadline=None)
@given(
    jitter=st.lists(st.tuples(small, small), min_size=2, max_size=2),
    distance=st.floats(0.25, 0.5),
    bend=st.floats(0.2, 0.6),
    radius=st.floats(0.15, 0.4),
    crossing=st.tuples(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6)),
    heading=st.floats(0.0, 2 * np.pi),
    speed=st.floats(0.1, 0.6),
    when=st.floats(0.3, 0.7),
    controller=st.sampled_from(["centralized", "decentralized"]),
)
def test_fleet_runs_keep_every_constraint_strictly(
    jitter, distance, bend, radius, crossing, heading, speed, when, controller
):
    refs = swap_references([[-1.5, 0.0], [1.5, 0.0]], [[1.5, 0.0], [-1.5, 0.0]], T_FINAL, bend=bend)
    times = np.linspace(0.0, T_FINAL, 301)
    r = np.stack([ref.numeric(times) for ref in refs])
    assume(np.linalg.norm(r[0] - r[1], axis=1).min() >= 0.5 * distance)
    p, tc = np.asarray(crossing), when * T_FINAL
    v = speed * np.array([np.cos(heading), np.sin(heading)])
    o = p + (times - tc)[:, None] * v
    gap = np.linalg.norm(r - o[None], axis=2)
    assume(gap.min() >= 0.5 * radius + 0.1)
    assume(gap[:, 0].min() >= radius + 0.3 and gap[:, -1].min() >= radius + 0.3)
    problem = FleetProblem(
        [DoubleIntegrator(), DoubleIntegrator()],
        refs,
        distance,
        T_FINAL,
        obstacles=[
            {"center": lambda t: [p[0] + v[0] * (t - tc), p[1] + v[1] * (t - tc)], "radius": radius}
        ],
        input_lower=[-4.0, -4.0],
        input_upper=[4.0, 4.0],
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fc.FlatctlWarning)  # references into the disc
        runs, names = simulate_fleet(problem, problem.initial_state(jitter), controller, SIMULATION)
    problems, metrics = check_fleet(problem, runs, names)
    assert problems == []
    assert metrics["min_separation_margin"] > 0 and metrics["min_clearance_margin"] > 0
    assert metrics["max_violation"] < 0
