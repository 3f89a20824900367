"""Fleets wired by ports: live-position separations, the coupled loop, the algebraic-loop check."""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

import flatctl as fc
from flatctl.constraints import Box, LiveSeparation
from flatctl.layers.hurwitz import companion
from flatctl.scenario.fleet import FleetProblem, swap_references
from flatctl.systems import DoubleIntegrator

coord = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.tuples(coord, coord), st.tuples(coord, coord), st.tuples(coord, coord), st.floats(0.1, 2))
def test_live_separation_allows_only_points_d_away_from_the_peer(ref, peer, y, d):
    if np.hypot(ref[0] - peer[0], ref[1] - peer[1]) < 1e-2:
        return
    sep = LiveSeparation(list(ref), "b", d, agent="a")
    sym = ca.SX.sym("y", 2)
    f = ca.Function("f", [sym], [ca.substitute(sep(sym, 0.0), sep.peer_position, ca.DM(peer))])
    if float(f(y)) < 0:
        assert np.hypot(y[0] - peer[0], y[1] - peer[1]) > d


def _pair_problem(bend: float = 0.3, duration: float = 2.0) -> FleetProblem:
    """Two double integrators swap ends; their references pass ``2 bend`` apart (< d = 0.5 m
    for ``bend < 0.25``: the separation binds)."""
    refs = swap_references(
        [[-1.2, 0.0], [1.2, 0.0]], [[1.2, 0.0], [-1.2, 0.0]], duration, bend=bend
    )
    return FleetProblem(
        [DoubleIntegrator(), DoubleIntegrator()],
        refs,
        0.5,
        duration,
        input_lower=[-6.0, -6.0],
        input_upper=[6.0, 6.0],
        names=["a", "b"],
    )


@settings(max_examples=6, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3)), min_size=2, max_size=2),
    st.sampled_from(["priority", "drop"]),
    st.floats(0.1, 0.3),
)
def test_live_port_separations_keep_every_pair_apart(jitter, peer_inputs, bend):
    problem = _pair_problem(bend, duration=4.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fc.FlatctlWarning)  # the references come close
        net = problem.ports(peer_inputs)
        result = fc.simulate(net, problem.initial_state(jitter), 4.0, method="rk4", dt=4e-3)
    margins = problem.margins(result.times, result.y)
    assert margins["separation"].min() > 0  # measured on the positions, not the guards
    assert result.max_violation() < 0


def _output_only(exact: bool) -> tuple[fc.FleetCascade, FleetProblem, list]:
    """Two double integrators, output layers only (the nominal input applied): ``b`` yields to
    ``a``, reading its flat input (exact) or not (dropped)."""
    problem = _pair_problem(0.2)
    fleet, refs = problem.fleet, problem.references
    barrier = fc.LogBarrier(c0=5.0, rate=0.5, c_max=50.0)
    layers = [
        fc.PeerOutputTVO(fc.Tracking(refs[0]), barrier=barrier, poles=[-3, -3], name="a_out"),
        fc.PeerOutputTVO(
            fc.Tracking(refs[1]),
            [LiveSeparation(refs[1], "a", 0.5, agent="b")],
            barrier=barrier,
            poles=[-3, -3],
            name="b_out",
            exact_peers=["a"] if exact else [],
        ),
    ]
    parts = [fc.Cascade(agent, [layer]) for agent, layer in zip(fleet.agents, layers, strict=True)]
    return fc.FleetCascade(fleet, parts), problem, layers


def _departure(result, layer) -> tuple[np.ndarray, np.ndarray]:
    """``eta - exp(A t) eta(0)`` of ``layer`` and ``A`` (the target system ``Hhat ⊗ I``)."""
    eta = result.signals[f"{layer.name}.eta"]
    a = np.kron(companion(layer.target_coefficients(2)), np.eye(2))
    predicted = np.array([expm(a * t) @ eta[0] for t in result.times])
    return eta - predicted, a


def test_priority_is_exact_and_dropping_departs_by_the_reported_residual():
    net, problem, layers = _output_only(exact=True)
    x0 = problem.initial_state([[0.0, 0.0], [0.0, 0.1]])
    exact = fc.simulate(net, x0, 1.5, rtol=1e-9, atol=1e-11, dt=2e-3, jit=False)
    gap, _ = _departure(exact, layers[1])
    assert np.max(np.abs(gap)) < 1e-5
    with pytest.warns(fc.ApproximationWarning, match="dropped"):
        net, problem, layers = _output_only(exact=False)
    assert layers[1].approximate and not layers[0].approximate
    approx = fc.simulate(net, x0, 1.5, rtol=1e-9, atol=1e-11, dt=2e-3, jit=False)
    gap, a = _departure(approx, layers[1])
    assert np.max(np.abs(gap)) > 1e3 * 1e-5
    # The departure is the target system driven by the reported residual G p'' (it enters
    # d/dt eta_1): integrate delta' = A delta + [0; r] with the trapezoid rule on the samples.
    r = approx.signals["b_out.peer_residual"]
    h = approx.times[1] - approx.times[0]
    step, delta = expm(a * h), np.zeros(4)
    rebuilt = [delta]
    for n in range(len(approx.times) - 1):
        drive0, drive1 = np.r_[0.0, 0.0, r[n]], np.r_[0.0, 0.0, r[n + 1]]
        delta = step @ delta + 0.5 * h * (step @ drive0 + drive1)
        rebuilt.append(delta)
    scale = np.max(np.abs(gap))
    assert np.max(np.abs(np.array(rebuilt) - gap)) < 1e-3 * scale


def test_mutual_flat_input_wires_are_an_algebraic_loop_named_by_path():
    problem = _pair_problem()
    refs = problem.references
    layers = [
        fc.PeerOutputTVO(
            fc.Tracking(refs[i]),
            [LiveSeparation(refs[i], other, 0.5, agent=me)],
            barrier=fc.LogBarrier(c0=5.0),
            poles=[-3, -3],
            name=f"{me}_out",
            exact_peers=[other],
        )
        for i, (me, other) in enumerate((("a", "b"), ("b", "a")))
    ]
    parts = [fc.Cascade(s, [layer]) for s, layer in zip(problem.fleet.agents, layers, strict=True)]
    with pytest.raises(fc.AlgebraicLoopError, match=r"algebraic loop (a -> b -> a|b -> a -> b)"):
        fc.FleetCascade(problem.fleet, parts)
    with pytest.raises(fc.AlgebraicLoopError, match=r"reads b\.v.*priority order"):
        fc.FleetCascade(problem.fleet, parts)
    with pytest.raises(fc.AlgebraicLoopError, match="does not output"):
        fc.FleetCascade(problem.fleet, parts, {"a.peer_b_v": "b.w"})


def test_ports_mode_from_a_scenario_file():
    text = fc.bundled_scenario("fleet_swap").read_text()
    text = text.replace('mode = "reference"', 'mode = "ports"\npeer_inputs = "drop"')
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fc.FlatctlWarning)
        sc = fc.scenario.parse_scenario(text, "x.toml")
    assert isinstance(sc.cascade, fc.FleetCascade)
    assert all(layer.approximate for layer in sc.cascade.agent_layers() if layer.role == "output")
    bad = text.replace('mode = "ports"\n', 'mode = "reference"\n')
    with pytest.raises(fc.ScenarioError, match=r"fleet\.peer_inputs.*mode = \"ports\""):
        fc.scenario.parse_scenario(bad, "x.toml")


def test_a_fleet_cascade_of_independent_robots_matches_their_own_cascades():
    """A fleet of two independent robots (no peers) run as one FleetCascade gives each the same
    trajectory as its own cascade: the agent contexts share the loop correctly."""
    problem = _pair_problem()
    fleet = problem.fleet

    def part(i: int) -> fc.Cascade:
        return fc.Cascade(
            fleet.agents[i],
            [
                fc.OutputTVO(fc.Tracking(problem.references[i]), poles=[-3, -3], name=f"o{i}"),
                fc.InputTVO([Box([-2.0, -2.0], [2.0, 2.0])], gain=20.0, name=f"i{i}"),
            ],
        )

    x0 = problem.initial_state()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fc.FlatctlWarning)
        joint = fc.simulate(fc.FleetCascade(fleet, [part(0), part(1)]), x0, 1.0, method="rk4")
        alone = fc.simulate(part(1), x0[fleet.state_slice(1)], 1.0, method="rk4")
    assert np.max(np.abs(joint.y[:, 2:] - alone.y)) < 1e-9


@settings(max_examples=5, deadline=None)
@given(c_a=st.floats(1.0, 5.0), same=st.booleans(), wall=st.booleans())
def test_a_fleet_cascade_reports_its_agents_fields_stacked(c_a, same, wall):
    """The fleet's ``eta``, ``sigma``, input and output bounds are its agents' stacked in the
    fleet's order (``eta_j`` of every agent, then ``eta_{j+1}``), each as that agent's own
    cascade reports it; its ``c_output`` is the agents' common ``c(t)``, or NaN with the reason
    in ``meta`` when they differ."""
    problem = _pair_problem()
    fleet = problem.fleet
    c_b = c_a if same else c_a + 1.0

    def part(i: int) -> fc.Cascade:
        box = [Box([-3.0, -3.0], [3.0, 3.0])] if wall and i == 0 else []
        return fc.Cascade(
            fleet.agents[i],
            [
                fc.OutputTVO(
                    fc.Tracking(problem.references[i]),
                    box,
                    barrier=fc.LogBarrier([c_a, c_b][i], 0.2),
                    poles=[-3, -3],
                    name=f"o{i}",
                ),
                fc.InputTVO([Box([-2.0 - i, -2.0], [2.0, 2.0 + i])], gain=20.0, name=f"i{i}"),
            ],
        )

    x0 = problem.initial_state()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fc.FlatctlWarning)
        joint = fc.simulate(fc.FleetCascade(fleet, [part(0), part(1)]), x0, 0.3, method="rk4")
        alone = [fc.simulate(part(i), x0[fleet.state_slice(i)], 0.3, method="rk4") for i in (0, 1)]
    n = joint.times.size
    eta = np.concatenate([r.eta.reshape(n, 2, 2) for r in alone], axis=2).reshape(n, 8)
    np.testing.assert_allclose(joint.eta, eta, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(joint.sigma, np.hstack([r.sigma for r in alone]), atol=1e-9)
    for name in ("input_lower", "input_upper", "output_lower", "output_upper"):
        want = np.hstack([getattr(r, name) for r in alone])
        np.testing.assert_array_equal(getattr(joint, name), want)
    assert np.all(np.isfinite(joint.input_lower)) and np.all(np.isfinite(joint.c_input))
    assert np.isnan(joint.output_lower[:, 2:]).all()  # agent b has no box on its output
    assert np.isfinite(joint.output_lower[:, :2]).all() == wall
    if same:
        np.testing.assert_array_equal(joint.c_output, alone[0].c_output)
        assert "c_output" not in joint.meta
    else:
        assert np.isnan(joint.c_output).all()
        assert "different barrier penalties" in joint.meta["c_output"]
        np.testing.assert_array_equal(joint.signals["o1.c"].reshape(-1), alone[1].c_output)
