"""A parameter reassigned after a run acts like a fresh build, or is refused at once.

Over every public parameter (constructor argument) of every bundled class — systems,
constraints, costs, references, barriers, layers and the cascade — hypothesis picks a problem, an
object in it, one of its parameters and a new value. The object is built and run, the value is
assigned, the problem is run again, and the run must equal the run of a problem built fresh with
that value in the constructor (states, inputs and signals to 1e-10, or the same error). An
assignment may instead be refused at once with a :class:`~flatctl.errors.ConfigurationError`,
then only where the fresh build refuses the value too, and the object keeps its version.
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import flatctl as fc
from flatctl.configurable import Configurable
from flatctl.constraints import (
    Ball,
    Box,
    HalfSpace,
    KeepOutDisc,
    KeepOutEllipse,
    LiveSeparation,
    NormBound,
    Polytope,
    Separation,
    SpeedLimit,
    ThrustLimit,
    split_separation,
)
from flatctl.constraints.separation import SeparationShare
from flatctl.errors import ConfigurationError, FlatctlError
from flatctl.model.barrier import RelaxedLogBarrier, ScheduledLogBarrier
from flatctl.systems import DoubleIntegrator, PlanarQuadrotor, WheeledMobileRobot

RUN = {"method": "rk4", "dt": 2e-3, "verify": False}
T_FINAL = 0.4


def scale(lo: float, hi: float) -> st.SearchStrategy[float]:
    """A factor for a positive parameter."""
    return st.floats(lo, hi)


# ---------------------------------------------------------------- the problems, by role
# Each factory takes {role: {parameter: value}} and returns (objects by role, x0); every object
# is made with its role's overrides, so a fresh build with a new value is one call.


def _make(overrides: dict[str, dict[str, Any]], role: str, cls: type, **kwargs: Any) -> Any:
    return cls(**{**kwargs, **overrides.get(role, {})})


def double_integrator(o: dict[str, dict[str, Any]]) -> tuple[dict[str, Any], np.ndarray]:
    system = _make(o, "system", DoubleIntegrator, dims=2)
    reference = _make(o, "reference", fc.CircleReference, center=[0.0, 0.0], radius=1.0, rate=0.8)
    cost = _make(o, "cost", fc.Tracking, reference=reference, weight=1.0)
    wall = _make(o, "wall", HalfSpace, normal=[0.0, 1.0], offset=-1.3)
    polytope = _make(o, "polytope", Polytope, A=[[1.0, 0.0], [-1.0, 0.0]], b=[1.6, 1.6])
    norm = _make(o, "norm", NormBound, radius=2.5)
    out_barrier = _make(o, "out_barrier", fc.LogBarrier, c0=5.0, rate=0.5, c_max=None, reach=None)
    output = _make(
        o,
        "output_layer",
        fc.OutputTVO,
        cost=cost,
        constraints=[wall, polytope, norm],
        barrier=out_barrier,
        poles=[-3.0, -3.0],
    )
    box = _make(o, "box", Box, lower=[-3.0, -3.0], upper=[3.0, 3.0])
    in_barrier = _make(o, "in_barrier", fc.LogBarrier, c0=20.0, rate=0.5)
    inp = _make(o, "input_layer", fc.InputTVO, constraints=[box], barrier=in_barrier, gain=20.0)
    cascade = _make(o, "cascade", fc.Cascade, system=system, layers=[output, inp])
    objects = {
        "system": system,
        "reference": reference,
        "cost": cost,
        "wall": wall,
        "polytope": polytope,
        "norm": norm,
        "out_barrier": out_barrier,
        "output_layer": output,
        "box": box,
        "in_barrier": in_barrier,
        "input_layer": inp,
        "cascade": cascade,
    }
    return objects, np.array([1.0, 0.0, 0.0, 0.8])


def spline_1d(o: dict[str, dict[str, Any]]) -> tuple[dict[str, Any], np.ndarray]:
    system = _make(o, "system", DoubleIntegrator, dims=1)
    reference = _make(
        o,
        "spline",
        fc.SplineReference,
        times=[0.0, 0.5, 1.0, 1.5],
        points=[[0.0], [0.3], [0.2], [0.5]],
        degree=3,
    )
    cost = _make(o, "cost", fc.Tracking, reference=reference, weight=2.0)
    ball = _make(o, "ball", Ball, center=[0.1], radius=1.0)
    scheduled = _make(
        o, "scheduled", ScheduledLogBarrier, schedule=lambda t: 4.0 + t, label=None, reach=None
    )
    output = _make(
        o, "output_layer", fc.OutputTVO, cost=cost, constraints=[ball], barrier=scheduled
    )
    box = _make(o, "box", Box, lower=-2.0, upper=2.0)
    relaxed = _make(
        o,
        "relaxed",
        RelaxedLogBarrier,
        c0=20.0,
        rate=0.0,
        delta=1e-2,
        degree=4,
        c_max=None,
        tolerance=None,
    )
    inp = _make(o, "input_layer", fc.InputTVO, constraints=[box], barrier=relaxed)
    cascade = fc.Cascade(system, [output, inp])
    objects = {
        "system": system,
        "spline": reference,
        "cost": cost,
        "ball": ball,
        "scheduled": scheduled,
        "box": box,
        "relaxed": relaxed,
        "input_layer": inp,
        "cascade": cascade,
    }
    return objects, np.array([0.0, 0.0])


def constant_1d(o: dict[str, dict[str, Any]]) -> tuple[dict[str, Any], np.ndarray]:
    system = DoubleIntegrator(dims=1)
    reference = _make(o, "constant", fc.ConstantReference, value=[0.5])
    output = fc.OutputTVO(fc.Tracking(reference), poles=[-2.0, -2.0])
    inp = fc.InputTVO([Box(lower=-1.0, upper=1.0)])
    cascade = fc.Cascade(system, [output, inp])
    return {"constant": reference, "cascade": cascade}, np.array([0.0, 0.0])


def wmr(o: dict[str, dict[str, Any]]) -> tuple[dict[str, Any], np.ndarray]:
    system = _make(o, "system", WheeledMobileRobot)
    reference = fc.SplineReference(
        times=[0.0, 1.0, 2.0, 3.0],
        points=[[0.0, -3.0], [0.8, -2.6], [1.6, -3.0], [2.4, -2.8]],
        degree=3,
    )
    output = fc.OutputTVO(fc.Tracking(reference), poles=[-3.0, -3.0])
    limit = _make(o, "speed_limit", SpeedLimit, s_min=None, s_max=1.5, gain=20.0)
    box = Box(lower=[-3.0, -2.0], upper=[3.0, 2.0])
    inp = fc.InputTVO([box, limit], output_weight=0.5)
    cascade = fc.Cascade(system, [output, inp])
    return {"system": system, "speed_limit": limit, "cascade": cascade}, np.array(
        [0.0, -3.0, 0.46, 0.9]
    )


def quadrotor(o: dict[str, dict[str, Any]]) -> tuple[dict[str, Any], np.ndarray]:
    system = _make(o, "system", PlanarQuadrotor, mass=1.0, inertia=0.01, gravity=9.81)
    reference = fc.ConstantReference([0.1, 1.0])
    output = fc.OutputTVO(fc.Tracking(reference), poles=[-3.0] * 4)
    limit = _make(o, "thrust_limit", ThrustLimit, T_min=2.0, T_max=20.0, gain=5.0)
    inp = fc.InputTVO([Box(lower=[-15.0, -0.05], upper=[15.0, 0.05]), limit], gain=10.0)
    cascade = fc.Cascade(system, [output, inp])
    x0 = np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 9.81, 0.0])
    return {"system": system, "thrust_limit": limit, "cascade": cascade}, x0


def keep_out(o: dict[str, dict[str, Any]]) -> tuple[dict[str, Any], np.ndarray]:
    system = DoubleIntegrator(dims=2)
    reference = fc.CircleReference(center=[0.0, 0.0], radius=1.0, rate=0.8)
    disc = _make(o, "disc", KeepOutDisc, center=[0.0, 0.0], radius=0.4, towards=reference)
    ellipse = _make(
        o,
        "ellipse",
        KeepOutEllipse,
        center=lambda t: [0.05 * t, 0.0],
        semi_axes=(0.3, 0.2),
        angle=0.2,
        towards=reference,
    )
    output = fc.OutputTVO(
        fc.Tracking(reference), [disc, ellipse], fc.LogBarrier(5.0, 0.5), poles=[-3.0, -3.0]
    )
    inp = fc.InputTVO([Box(lower=[-3.0, -3.0], upper=[3.0, 3.0])], fc.LogBarrier(20.0, 0.5))
    cascade = fc.Cascade(system, [output, inp])
    return {"disc": disc, "ellipse": ellipse, "cascade": cascade}, np.array([1.0, 0.0, 0.0, 0.8])


def separation(o: dict[str, dict[str, Any]]) -> tuple[dict[str, Any], np.ndarray]:
    fleet = fc.Fleet([DoubleIntegrator(dims=2), DoubleIntegrator(dims=2)], names=["a", "b"])
    ra, rb = [-1.0, 0.0], [1.0, 0.0]
    whole = _make(o, "separation", Separation, fleet=fleet, i="a", j="b", distance=0.5,
                  references=(ra, rb))  # fmt: skip
    output = fc.OutputTVO(
        fleet.tracking([ra, rb]), [whole], fc.LogBarrier(5.0, 0.5), poles=[-3.0, -3.0]
    )
    cascade = fc.Cascade(fleet, [output])
    x0 = np.array([-0.8, 0.1, 0.0, 0.0, 0.8, -0.1, 0.0, 0.0])
    return {"separation": whole, "cascade": cascade}, x0


def separation_share(o: dict[str, dict[str, Any]]) -> tuple[dict[str, Any], np.ndarray]:
    ra, rb = [-1.0, 0.0], [1.0, 0.0]
    assert isinstance(split_separation(ra, rb, 0.5, ("a", "b"))[0], SeparationShare)
    share = _make(o, "share", SeparationShare, own=ra, other=rb, distance=0.5,
                  pair=("a", "b"), min_distance=1e-3)  # fmt: skip
    output = fc.OutputTVO(
        fc.Tracking(fc.ConstantReference(ra)), [share], fc.LogBarrier(5.0, 0.5), poles=[-3.0, -3.0]
    )
    cascade = fc.Cascade(DoubleIntegrator(dims=2), [output])
    return {"share": share, "cascade": cascade}, np.array([-0.8, 0.1, 0.0, 0.0])


def live_separation(o: dict[str, dict[str, Any]]) -> tuple[dict[str, Any], np.ndarray]:
    fleet = fc.Fleet([DoubleIntegrator(dims=2), DoubleIntegrator(dims=2)], names=["a", "b"])
    ra, rb = [-1.0, 0.0], [1.0, 0.0]
    live = _make(o, "live", LiveSeparation, own=rb, peer="a", distance=0.5, agent="b",
                 min_distance=1e-3)  # fmt: skip
    layers = [
        fc.PeerOutputTVO(fc.Tracking(fc.ConstantReference(ra)), [], fc.LogBarrier(5.0, 0.5),
                         poles=[-3.0, -3.0], name="a_out"),
        fc.PeerOutputTVO(fc.Tracking(fc.ConstantReference(rb)), [live], fc.LogBarrier(5.0, 0.5),
                         poles=[-3.0, -3.0], name="b_out", exact_peers=["a"]),
    ]  # fmt: skip
    parts = [fc.Cascade(a, [layer]) for a, layer in zip(fleet.agents, layers, strict=True)]
    cascade = _make(o, "cascade", fc.FleetCascade, fleet=fleet, cascades=parts)
    x0 = np.array([-0.8, 0.1, 0.0, 0.0, 0.8, -0.1, 0.0, 0.0])
    return {"live": live, "cascade": cascade}, x0


def bent_line(o: dict[str, dict[str, Any]]) -> tuple[dict[str, Any], np.ndarray]:
    system = DoubleIntegrator(dims=2)
    reference = _make(
        o, "bent_line", fc.BentLineReference, start=[0.0, 0.0], goal=[1.5, 0.5], duration=2.0,
        bend=0.3,
    )  # fmt: skip
    wall = HalfSpace(normal=[0.0, 1.0], offset=-1.0)
    law = _make(o, "law", fc.AnticipatingBarrier, beta=1.0, horizon=1.0, offset="dual", eps=0.1,
                gain=2.0, tau=0.05, input_limits=[3.0, 3.0])  # fmt: skip
    anti_windup = _make(o, "anti_windup", fc.AntiWindup, floor=0.3, recovery=2.0, tolerance=0.2,
                        start=1.0, directions="shortfall")  # fmt: skip
    preserve = _make(o, "preserve", fc.DirectionPreserving, limits=None, onset=0.5, width=1.0,
                     power=8, margin=0.05, reach=4.0)  # fmt: skip
    output = fc.OutputTVO(
        fc.Tracking(reference),
        [wall],
        fc.LogBarrier(5.0, 0.5),
        poles=[-3.0, -3.0],
        law=law,
        anti_windup=anti_windup,
        preserve=preserve,
    )
    inp = fc.InputTVO([Box(lower=[-3.0, -3.0], upper=[3.0, 3.0])], fc.LogBarrier(20.0, 0.5))
    cascade = fc.Cascade(system, [output, inp])
    objects = {
        "bent_line": reference,
        "law": law,
        "anti_windup": anti_windup,
        "preserve": preserve,
        "cascade": cascade,
    }
    return objects, np.array([0.1, -0.1, 0.0, 0.2])


PROBLEMS: dict[str, Callable[[dict[str, dict[str, Any]]], tuple[dict[str, Any], np.ndarray]]] = {
    "double_integrator": double_integrator,
    "spline_1d": spline_1d,
    "constant_1d": constant_1d,
    "wmr": wmr,
    "quadrotor": quadrotor,
    "keep_out": keep_out,
    "separation": separation,
    "separation_share": separation_share,
    "live_separation": live_separation,
    "bent_line": bent_line,
}

# ---------------------------------------------------------------- new values, per parameter
# A strategy per (class, parameter); REUSE assigns the object's current argument again (a
# parameter whose other values change the problem's structure, not a number: the plant, the
# layers, a state label).
REUSE = "reuse"
# Values every real, positive or planar parameter of the classes checked on reassignment below
# refuses (at construction and at assignment alike).
BAD_REAL = [float("nan"), float("inf"), "0.3", None, [0.3]]
BAD_POSITIVE = [0.0, -1.0, *BAD_REAL]
BAD_POINTS = [[1.0, 0.5, 0.0], [float("nan"), 0.5], "x", None]
schedules = st.sampled_from([lambda t: 3.0 + 2.0 * t, 6.0, lambda t: 5.0 - t])

VALUES: dict[type, dict[str, Any]] = {
    DoubleIntegrator: {"dims": REUSE},
    WheeledMobileRobot: {},
    PlanarQuadrotor: {
        "mass": scale(0.8, 1.3),
        "inertia": scale(0.008, 0.02),
        "gravity": st.sampled_from([9.81, 9.0, 10.0]),
    },
    fc.CircleReference: {
        "center": st.lists(st.floats(-0.2, 0.2), min_size=2, max_size=2),
        "radius": scale(0.8, 1.2),
        "rate": scale(0.5, 1.0),
        "phase": st.floats(-0.2, 0.2),
    },
    fc.SplineReference: {
        "times": st.just([0.0, 0.6, 1.2, 1.8]),
        "points": st.lists(st.floats(-0.4, 0.4), min_size=4, max_size=4).map(
            lambda p: [[v] for v in p]
        ),
        "degree": st.sampled_from([3, 5]),
        "bc_type": st.sampled_from([None, "natural", "clamped"]),
    },
    fc.ConstantReference: {"value": st.floats(-0.5, 0.5).map(lambda v: [v])},
    fc.Tracking: {"reference": REUSE, "weight": scale(0.5, 3.0)},
    HalfSpace: {
        "normal": st.sampled_from([[0.0, 1.0], [0.1, 1.0], [0.0, 2.0]]),
        "offset": st.one_of(
            st.floats(-1.6, -1.2), st.just(lambda t: -1.4 + 0.1 * t)
        ),  # wall.offset = -0.3 style numbers and a moving wall
    },
    Polytope: {
        "A": st.sampled_from([[[1.0, 0.0], [-1.0, 0.0]], [[1.0, 0.1], [-1.0, 0.0]]]),
        "b": st.lists(st.floats(1.5, 2.0), min_size=2, max_size=2),
    },
    NormBound: {"radius": scale(2.0, 3.0), "center": st.sampled_from([0.0, [0.1, 0.0]])},
    Ball: {"center": st.floats(-0.1, 0.2).map(lambda v: [v]), "radius": scale(0.9, 1.5)},
    Box: {
        "lower": st.one_of(st.floats(-3.5, -2.0), st.just([-2.5, -3.0])),
        "upper": st.one_of(st.floats(2.0, 3.5), st.just(lambda t: 2.5 + 0.0 * t)),
    },
    fc.LogBarrier: {
        "c0": scale(3.0, 30.0),
        "rate": st.floats(0.0, 1.0),
        "c_max": st.sampled_from([None, 40.0]),
        "reach": st.sampled_from([None, 0.3]),
    },
    ScheduledLogBarrier: {
        "schedule": schedules,
        "label": st.sampled_from([None, "c(t)"]),
        "reach": st.sampled_from([None, 0.5]),
    },
    RelaxedLogBarrier: {
        "c0": scale(10.0, 30.0),
        "rate": st.floats(0.0, 0.5),
        "delta": scale(1e-3, 5e-2),
        "degree": st.sampled_from([2, 4, 6]),
        "c_max": st.sampled_from([None, 40.0]),
        "tolerance": st.sampled_from([None, 0.5]),
    },
    fc.OutputTVO: {
        "cost": REUSE,
        "constraints": REUSE,
        "barrier": st.builds(fc.LogBarrier, c0=scale(3.0, 8.0), rate=st.floats(0.0, 1.0)),
        "poles": st.floats(-4.0, -2.0).map(lambda p: [p, p]),
        "law": st.one_of(st.none(), st.builds(fc.AnticipatingBarrier, beta=st.floats(0.2, 2.0))),
        "anti_windup": st.one_of(st.none(), st.builds(fc.AntiWindup, floor=st.floats(0.2, 0.8))),
        "preserve": st.one_of(
            st.none(), st.builds(fc.DirectionPreserving, reach=st.floats(2.0, 8.0))
        ),
        "coefficients": st.just(None),
        "name": st.sampled_from(["output_tvo", "outer"]),
        "check_convexity": st.booleans(),
        "scale": st.sampled_from(["auto", None, [1.0, 2.0]]),
    },
    fc.InputTVO: {
        "constraints": REUSE,
        "barrier": st.builds(fc.LogBarrier, c0=scale(10.0, 30.0), rate=st.floats(0.0, 1.0)),
        "gain": scale(10.0, 30.0),
        "cost": st.sampled_from([None, [[2.0, 0.0], [0.0, 1.0]]]),
        "initial": st.sampled_from(["optimal", "projected"]),
        "margin": scale(1e-4, 1e-2),
        "name": st.sampled_from(["input_tvo", "inner"]),
        "check_convexity": st.booleans(),
        # 0 and "auto" switch the barrier_curvature port: the chain is wired again.
        "output_weight": st.sampled_from([0.0, "auto", 0.5]),
        "regular_margin": st.sampled_from(["auto", None]),
        "regular_gain": scale(2.0, 8.0),
        "rate_limit": st.sampled_from([None, 50.0]),
        "deviation_scale": st.sampled_from([None, "box", 1.0]),
        "scale": st.sampled_from(["auto", None, [1.0, 2.0]]),
        "receding_band": st.sampled_from([None, 3.0]),
        "regular_braking": st.sampled_from([None, 0.8]),
    },
    fc.Cascade: {"system": REUSE, "layers": REUSE, "name": st.sampled_from(["cascade", "loop"])},
    SpeedLimit: {
        "s_min": st.sampled_from([None, 0.2]),
        "s_max": scale(1.2, 2.0),
        "gain": scale(10.0, 30.0),
        "state": st.sampled_from(["s", 3]),
        "input": st.sampled_from(["a", 0]),
        "speed_index": st.just(None),
        "accel_index": st.just(None),
    },
    ThrustLimit: {
        "T_min": scale(1.0, 3.0),
        "T_max": scale(15.0, 25.0),
        "gain": scale(3.0, 8.0),
        "state": st.just("T"),
        "rate": st.just("Tdot"),
        "input": st.just("Tddot"),
        "thrust_index": st.just(None),
        "thrust_rate_index": st.just(None),
        "input_index": st.just(None),
    },
    KeepOutDisc: {
        "center": st.lists(st.floats(-0.1, 0.1), min_size=2, max_size=2),
        "radius": scale(0.3, 0.5),
        "towards": REUSE,
        "normal": st.just("reference"),
        "name": st.sampled_from(["disc", "rock"]),
        "min_distance": st.sampled_from([1e-3, 1e-2]),
    },
    KeepOutEllipse: {
        "center": st.lists(st.floats(-0.1, 0.1), min_size=2, max_size=2),
        "semi_axes": st.tuples(scale(0.2, 0.35), scale(0.15, 0.3)),
        "angle": st.floats(-0.5, 0.5),
        "towards": REUSE,
        "normal": st.just("reference"),
        "name": st.sampled_from(["ellipse", "car"]),
        "min_distance": st.sampled_from([1e-3, 1e-2]),
    },
    Separation: {
        "fleet": REUSE,
        "i": REUSE,
        "j": REUSE,
        "distance": scale(0.3, 0.8),
        "references": REUSE,
        "normal": st.just("reference"),
        "min_distance": st.sampled_from([1e-3, 1e-2]),
    },
    LiveSeparation: {
        "own": REUSE,
        "peer": REUSE,
        "distance": scale(0.3, 0.8),
        "agent": st.sampled_from(["b", "robot"]),
        "min_distance": st.sampled_from([1e-3, 1e-2]),
    },
    fc.FleetCascade: {
        "fleet": REUSE,
        "cascades": REUSE,
        "connections": st.sampled_from([None, {"b.peer_a": "a.z", "b.peer_a_v": "a.v"}]),
        "name": st.sampled_from(["fleet", "pair"]),
    },
    SeparationShare: {
        "own": REUSE,
        "other": REUSE,
        "distance": scale(0.3, 0.8),
        "pair": REUSE,
        "min_distance": st.sampled_from([1e-3, 1e-2]),
    },
    fc.BentLineReference: {
        "start": st.lists(st.floats(-0.2, 0.2), min_size=2, max_size=2),
        "goal": st.one_of(
            st.lists(st.floats(1.2, 1.8), min_size=2, max_size=2), st.sampled_from(BAD_POINTS)
        ),
        "duration": st.one_of(scale(1.5, 3.0), st.sampled_from(BAD_POSITIVE)),
        "bend": st.one_of(st.floats(-0.5, 0.5), st.sampled_from(BAD_REAL)),
    },
    fc.AnticipatingBarrier: {
        "beta": st.one_of(st.floats(0.0, 2.0), st.sampled_from([-0.5, *BAD_REAL])),
        "horizon": scale(0.5, 2.0),
        "offset": st.sampled_from([*fc.AnticipatingBarrier.OFFSETS, "lagged"]),
        "eps": st.one_of(scale(0.05, 1.0), st.sampled_from([1.5, *BAD_POSITIVE])),
        "gain": scale(0.5, 5.0),
        "tau": st.one_of(scale(0.03, 0.3), st.sampled_from(BAD_POSITIVE)),
        "input_limits": st.sampled_from([[3.0, 3.0], [2.0, 4.0], [3.0, -1.0], "3"]),
    },
    fc.AntiWindup: {
        "floor": st.one_of(scale(0.1, 0.9), st.sampled_from([1.0, *BAD_POSITIVE])),
        "recovery": st.one_of(scale(0.5, 5.0), st.sampled_from(BAD_POSITIVE)),
        "tolerance": st.one_of(scale(0.05, 1.0), st.sampled_from(BAD_POSITIVE)),
        "start": st.one_of(scale(0.3, 1.0), st.sampled_from([1.2, *BAD_POSITIVE])),
        "directions": st.sampled_from([*fc.AntiWindup.DIRECTIONS, "none"]),
    },
    fc.DirectionPreserving: {
        "limits": st.sampled_from([None, [3.0, 3.0], [2.0, 4.0], [3.0, -1.0], "3"]),
        "onset": st.one_of(st.floats(0.3, 0.5), st.sampled_from([0.9, *BAD_POSITIVE])),
        "width": st.one_of(st.floats(0.5, 1.0), st.sampled_from(BAD_POSITIVE)),
        "power": st.sampled_from([4, 8, 3, True]),
        "margin": st.one_of(st.floats(0.02, 0.2), st.sampled_from([1.0, *BAD_POSITIVE])),
        "reach": st.one_of(scale(1.0, 8.0), st.sampled_from(BAD_POSITIVE)),
    },
}

CASES = [
    (problem, role)
    for problem, factory in PROBLEMS.items()
    for role, obj in factory({})[0].items()
    if obj.parameters()
]


def _run(objects: dict[str, Any], x0: np.ndarray) -> Any:
    try:
        return fc.simulate(objects["cascade"], x0, T_FINAL, **RUN)
    except FlatctlError as exc:
        return exc


def _same(a: Any, b: Any) -> None:
    if isinstance(a, Exception) or isinstance(b, Exception):
        assert type(a) is type(b), (a, b)
        return
    for name in ("times", "states", "u", "y", "sigma", "eta"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-10)
    assert set(a.signals) == set(b.signals)
    for key in a.signals:
        np.testing.assert_allclose(a.signals[key], b.signals[key], rtol=0, atol=1e-10)


@pytest.mark.filterwarnings("ignore::flatctl.FlatctlWarning")
@settings(deadline=None)
@given(data=st.data())
def test_a_reassignment_after_a_run_acts_like_a_fresh_build(data: st.DataObject) -> None:
    problem, role = data.draw(st.sampled_from(CASES))
    factory = PROBLEMS[problem]
    objects, x0 = factory({})
    target = objects[role]
    name = data.draw(st.sampled_from(target.parameters()))
    strategy = VALUES[type(target)][name]
    value = target._init_args[1].arguments[name] if strategy == REUSE else data.draw(strategy)
    _run(objects, x0)
    version = target.version
    try:
        setattr(target, name, value)
    except ConfigurationError as refused:
        assert str(refused)
        assert target.version == version  # refused at once, the object as it was
        with pytest.raises(ConfigurationError):
            factory({role: {name: value}})
        return
    after = _run(objects, x0)
    try:
        fresh, _ = factory({role: {name: value}} if strategy != REUSE else {})
    except FlatctlError as exc:  # the plant and the cascade are checked together when built
        _same(after, exc)
        return
    _same(after, _run(fresh, x0))


def test_every_public_parameter_of_every_bundled_class_has_values() -> None:
    bundled = {
        ep.load()
        for group in ("flatctl.systems", "flatctl.constraints")
        for ep in importlib.metadata.entry_points(group=group)
        if ep.value.startswith("flatctl.")
    }
    bundled |= {
        fc.CircleReference,
        fc.SplineReference,
        fc.ConstantReference,
        fc.Tracking,
        fc.LogBarrier,
        ScheduledLogBarrier,
        RelaxedLogBarrier,
        fc.OutputTVO,
        fc.InputTVO,
        fc.Cascade,
        fc.BentLineReference,
        fc.AnticipatingBarrier,
        fc.AntiWindup,
        fc.DirectionPreserving,
    }
    samples = {type(obj): obj for f in PROBLEMS.values() for obj in f({})[0].values()}
    assert bundled <= set(samples), f"no problem holds {bundled - set(samples)}"
    for cls, sample in samples.items():
        missing = set(sample.parameters()) - set(VALUES[cls])
        assert not missing, f"{cls.__name__}: no values for {sorted(missing)}"


def test_a_derived_attribute_or_an_unknown_one_is_refused_at_once() -> None:
    objects, _ = double_integrator({})
    box, wall, inp = objects["box"], objects["wall"], objects["input_layer"]
    with pytest.raises(ConfigurationError, match="derived from its parameters"):
        box.dim = 3
    with pytest.raises(ConfigurationError, match="no parameter 'tau'"):
        inp.tau = 0.3
    version = wall.version
    with pytest.raises(ConfigurationError, match="HalfSpace: offset must be a scalar"):
        wall.offset = [0.1, 0.2]
    assert wall.version == version and wall.offset.numeric(0.0)[0] == -1.3
    assert isinstance(wall, Configurable)


def test_wall_offset_assigned_a_number_is_coerced_as_the_constructor_does() -> None:
    objects, x0 = double_integrator({})
    _run(objects, x0)
    objects["wall"].offset = -1.25
    assert objects["wall"].offset.numeric(0.0)[0] == -1.25
    _same(_run(objects, x0), _run(double_integrator({"wall": {"offset": -1.25}})[0], x0))


def test_switching_the_output_weight_rewires_the_chain() -> None:
    objects, x0 = double_integrator({"input_layer": {"output_weight": 0.0}})
    cascade = objects["cascade"]
    _run(objects, x0)
    assert ("input_tvo", "barrier_curvature") not in cascade.wires
    objects["input_layer"].output_weight = "auto"
    after = _run(objects, x0)
    assert cascade.wires[("input_tvo", "barrier_curvature")] == ("output_tvo", "barrier_curvature")
    _same(after, _run(double_integrator({})[0], x0))


def test_the_controller_follows_a_parameter_change_at_its_next_update() -> None:
    objects, x0 = double_integrator({})
    cascade = objects["cascade"]
    ctrl = cascade.controller(x0, 0.0, method="rk4")
    ctrl.update(x0, 0.01)
    objects["box"].upper = [2.5, 2.5]
    x1 = x0 + 1e-3
    ctrl.update(x1, 0.02)
    fresh_objects, _ = double_integrator({"box": {"upper": [2.5, 2.5]}})
    fresh = fresh_objects["cascade"].controller(x1, 0.02, method="rk4")
    np.testing.assert_allclose(ctrl.input(0.03), fresh.input(0.03), rtol=0, atol=1e-12)


def _walls(offsets: list[float]) -> fc.Cascade:
    system = DoubleIntegrator(dims=2)
    walls = [
        HalfSpace(normal=[np.cos(a), np.sin(a)], offset=o)
        for a, o in zip(np.linspace(0, 2 * np.pi, 16, endpoint=False), offsets, strict=True)
    ]
    # An explicit barrier: the stacked sums are cached on it (a default one is made per build).
    barrier = fc.LogBarrier(5.0, 0.5)
    output = fc.OutputTVO(
        fc.Tracking(fc.ConstantReference([0.2, 0.0])), walls, barrier, poles=[-3, -3]
    )
    return fc.Cascade(system, [output, fc.InputTVO([Box(lower=[-3.0, -3.0], upper=[3.0, 3.0])])])


def test_moving_one_of_sixteen_stacked_walls_acts_like_a_fresh_build() -> None:
    offsets = [-1.0] * 16
    cascade = _walls(offsets)
    x0 = np.zeros(4)
    fc.simulate(cascade, x0, T_FINAL, **RUN)
    cascade.layers[0].constraints[0].offset = -0.3
    offsets[0] = -0.3
    _same(
        fc.simulate(cascade, x0, T_FINAL, **RUN), fc.simulate(_walls(offsets), x0, T_FINAL, **RUN)
    )


# Each parameter of the classes above with a new value that runs and the values it refuses:
# every refusal, at an assignment after a run as at construction, names the parameter and the
# value, and leaves the object as it was.
CHECKED: dict[str, dict[str, tuple[Any, list[Any]]]] = {
    "bent_line": {
        "start": ([0.1, -0.1], BAD_POINTS),
        "goal": ([1.4, 0.7], [[0.0, 0.0], *BAD_POINTS]),  # [0, 0] is the start
        "duration": (2.5, BAD_POSITIVE),
        "bend": (-0.2, BAD_REAL),
    },
    "law": {
        "beta": (0.5, [-0.5, *BAD_REAL]),
        "horizon": (1.5, BAD_POSITIVE),
        "offset": ("sharpness", ["lagged", 1.0]),
        "eps": (0.5, [1.5, *BAD_POSITIVE]),
        "gain": (3.0, BAD_POSITIVE),
        "tau": (0.1, BAD_POSITIVE),
        "input_limits": ([2.0, 4.0], [[3.0, -1.0], [3.0, float("nan")], "3", [], ["a", "b"]]),
    },
    "anti_windup": {
        "floor": (0.5, [1.0, *BAD_POSITIVE]),
        "recovery": (4.0, BAD_POSITIVE),
        "tolerance": (0.5, BAD_POSITIVE),
        "start": (0.6, [1.2, *BAD_POSITIVE]),
        "directions": ("all", ["none", None]),
    },
    "preserve": {
        "limits": ([3.0, 3.0], [[3.0, -1.0], [3.0, float("nan")], "3", [], ["a", "b"]]),
        "onset": (0.4, [0.9, *BAD_POSITIVE]),
        "width": (0.8, BAD_POSITIVE),
        "power": (4, [3, 1, True, "8"]),
        "margin": (0.1, [1.0, *BAD_POSITIVE]),
        "reach": (2.0, BAD_POSITIVE),
    },
}


def _shown(value: Any) -> list[str]:
    """How a message may show ``value``: its repr, or its numbers as the check coerced them."""
    shown = [repr(value)]
    if isinstance(value, list):
        shown.append(repr([float(v) for v in value if isinstance(v, (int, float))]))
    return shown


def test_every_parameter_checked_on_reassignment_is_listed() -> None:
    objects, _ = bent_line({})
    for role, values in CHECKED.items():
        assert set(values) == set(objects[role].parameters()), role


@pytest.mark.filterwarnings("ignore::flatctl.FlatctlWarning")
@pytest.mark.parametrize(
    ("role", "name"), [(role, name) for role, values in CHECKED.items() for name in values]
)
def test_a_reassigned_law_anti_windup_or_bent_line_is_checked_as_when_built(
    role: str, name: str
) -> None:
    good, bad = CHECKED[role][name]
    objects, x0 = bent_line({})
    target = objects[role]
    _run(objects, x0)
    for value in bad:
        with pytest.raises(ConfigurationError) as built:
            bent_line({role: {name: value}})
        version, before = target.version, repr(target)
        with pytest.raises(ConfigurationError) as assigned:
            setattr(target, name, value)
        assert target.version == version and repr(target) == before
        for message in (str(built.value), str(assigned.value)):
            assert name in message, message
            assert any(s in message for s in _shown(value)), (value, message)
    setattr(target, name, good)
    _same(_run(objects, x0), _run(bent_line({role: {name: good}})[0], x0))
