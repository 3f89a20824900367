"""Robots outside the bundle, written from the docs as a new user would, to measure the layers'
default tunings (issue 25, item 2; docs/tuning.md, "Defaults").

- :class:`KinematicCar`: python-control's kinematic bicycle (``control.flatsys`` example
  ``vehicle``) dynamically extended: state ``(px, py, th, v)``, inputs the acceleration and the
  tangent of the steering angle (so ``|delta| <= 0.5`` rad is an exact box on ``tan delta``).
- :func:`lane_change`: the car passing a slower car (a disc) by a lane change, kept out of the
  disc by a half-space tangent to it that turns towards the reference (:class:`TangentWall`).
- :func:`arm_move`: the two-joint arm of :mod:`closed_forms` moving between joint targets through
  a joint-space wall, with torque limits.

- :func:`untuned_scenario`: a bundled scenario (or one of its family draws) with every tuning
  key removed, so that its layers take the defaults.

``python tests/robots.py SET [--option NAME]`` (or ``family SEED [COUNT]``: :func:`car_family`;
``NAME`` in :data:`OPTIONS`) prints IC-TVO
with default-built layers against the NMPC on the
design cases, on fresh variations and on the untuned bundled scenarios (the command behind the
numbers in docs/tuning.md, "Defaults"). With ``ROBOTS_NMPC_CACHE=FILE`` the NMPC's RMSE of each
case is read from (or recorded in) that JSON file.
"""

from __future__ import annotations

import copy
import functools
import json
import os
import sys
import tomllib
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

import flatctl as fc
from flatctl.constraint import Constraint
from flatctl.system import FlatSystem

__all__ = ["KinematicCar", "TangentWall", "arm_move", "car_family", "lane_change"]


class KinematicCar(FlatSystem):
    """Kinematic bicycle with its speed as a state: ``x = (px, py, th, v)``, ``u = (a, kappa)``.

    ``kappa = tan(delta)`` (dimensionless), ``thdot = v kappa / wheelbase``, ``vdot = a`` (m/s^2);
    flat output the rear axle's position ``(px, py)`` (m), flat order 2, singular at ``v = 0``.
    """

    states = ("px", "py", "th", "v")
    inputs = ("a", "kappa")
    outputs = ("px", "py")
    output_units = ("m", "m")
    input_units = ("m/s^2", "1")
    planar_position = True
    order = 2

    def __init__(self, wheelbase: float = 3.0) -> None:
        super().__init__()
        self.wheelbase = float(wheelbase)

    def dynamics(self, x: Any, u: Any) -> Any:
        th, v = x[2], x[3]
        return ca.vertcat(v * ca.cos(th), v * ca.sin(th), v * u[1] / self.wheelbase, u[0])

    def forward(self, x: Any, u: Any) -> tuple[Any, Any]:
        th, v = x[2], x[3]
        e, n = ca.vertcat(ca.cos(th), ca.sin(th)), ca.vertcat(-ca.sin(th), ca.cos(th))
        return ca.vertcat(x[0], x[1], v * e), u[0] * e + v**2 * u[1] / self.wheelbase * n

    def reverse(self, z: Any, v: Any) -> tuple[Any, Any]:
        ydot = z[2:4]
        s = ca.sqrt(ydot[0] ** 2 + ydot[1] ** 2)
        a = (ydot[0] * v[0] + ydot[1] * v[1]) / s
        kappa = self.wheelbase * (ydot[0] * v[1] - ydot[1] * v[0]) / s**3
        return ca.vertcat(z[0], z[1], ca.atan2(ydot[1], ydot[0]), s), ca.vertcat(a, kappa)

    def regular(self, x: Any) -> Any:
        return x[3]

    def regular_labels(self) -> tuple[str, ...]:
        return ("speed v",)


class TangentWall(Constraint):
    """Keep out of a moving disc by the half-space tangent to it on the reference's side.

    ``f(y, t) = R - d(t) . (y - c(t)) <= 0`` with ``d = (r(t) - c(t)) / ||r(t) - c(t)||``: affine
    in ``y`` (convex), its normal turning as the reference passes the disc.
    """

    dim = 2

    def __init__(self, center: Any, radius: float, reference: fc.Reference) -> None:
        self.center, self.radius, self.reference = center, float(radius), reference

    @property
    def size(self) -> int:
        return 1

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        c = ca.vertcat(*self.center(t))
        d = self.reference(t) - c
        d = d / ca.sqrt(ca.sumsqr(d))
        return self.radius - ca.dot(d, signal - c)


@dataclass
class Case:
    """One problem: plant, start, run length, cost and constraints (both controllers use them)."""

    name: str
    system: FlatSystem
    x0: np.ndarray
    t_final: float
    cost: fc.Tracking
    output_constraints: list
    input_constraints: list
    nmpc_cost: fc.Tracking


def _lane_reference(
    width: float, speed: float, length: float, start: float, t_end: float
) -> fc.SplineReference:
    """``(speed t, width q((speed t - start) / length))``, ``q`` the quintic smooth step, as a
    cubic spline with 0.25 s knots up to ``t_end``."""
    times = np.arange(0.0, t_end + 1e-9, 0.25)
    xi = np.clip((speed * times - start) / length, 0.0, 1.0)
    lateral = width * xi**3 * (10 - 15 * xi + 6 * xi**2)
    return fc.SplineReference(times, np.c_[speed * times, lateral], degree=3)


def lane_change(
    width: float = 3.5,
    speed: float = 10.0,
    length: float = 40.0,
    obstacle_speed: float = 5.0,
    meeting: float = 0.4,
    radius: float = 1.5,
) -> Case:
    """The car passing a slower car by a lane change (issue 25's kinematic-car row).

    The lane change of ``width`` (m) at ``speed`` (m/s) spans ``length`` (m) from x = 10 m; the
    slower car, a disc of ``radius`` (m) on the first lane moving at ``obstacle_speed`` (m/s), is
    met (same x) when the lane change is a fraction ``meeting`` done (0.4: the reference is then
    1.1 m off the first lane, inside the disc). ``|delta| <= 0.5`` rad, ``|a| <= 2`` m/s^2, speed in
    [2, 15] m/s (a CBF on the acceleration). The run ends 2 s after the lane change; the NMPC's
    reference runs 2 s further so that its horizon never sees the reference stop.
    """
    car = KinematicCar(3.0)
    start = 10.0
    t_final = round((start + length) / speed + 2.0, 2)
    ref = _lane_reference(width, speed, length, start, t_final)
    ref_long = _lane_reference(width, speed, length, start, t_final + 2.0)
    x_meet = start + meeting * length
    obstacle_start = x_meet - obstacle_speed * x_meet / speed

    def center(t: Any) -> tuple[Any, Any]:
        return (obstacle_start + obstacle_speed * t, 0.0 * t)

    wall = TangentWall(center, radius, ref)
    box = fc.load_constraint("box", lower=[-2.0, -np.tan(0.5)], upper=[2.0, np.tan(0.5)])
    limit = fc.load_constraint("speed_limit", s_min=2.0, s_max=15.0, state="v", input="a")
    return Case(
        f"lane w={width:g} v={speed:g} L={length:g} obs={obstacle_speed:g} meet={meeting:g}",
        car,
        np.array([0.0, 0.0, 0.0, speed]),
        t_final,
        fc.Tracking(ref),
        [wall],
        [box, limit.bind(car)],
        fc.Tracking(ref_long),
    )


def arm_move(
    target: tuple[float, float] = (1.0, -0.2), duration: float = 2.0, wall: float = 0.9
) -> Case:
    """The two-joint arm moving from rest at 0 to ``target`` (rad) in ``duration`` (s) and back
    to rest, ``q1 + q2 <= wall`` (rad) kept, torques within 1 N m and 0.5 N m."""
    from closed_forms import TwoJointArm

    arm = TwoJointArm()
    t_final = duration + 1.0

    def reference(t_end: float) -> fc.SplineReference:
        times = np.arange(0.0, t_end + 1e-9, 0.1)
        xi = np.clip(times / duration, 0.0, 1.0)
        q = xi**3 * (10 - 15 * xi + 6 * xi**2)
        return fc.SplineReference(times, np.outer(q, target), degree=3)

    joint_wall = fc.load_constraint("halfspace", normal=[1.0, 1.0], offset=-wall)
    box = fc.load_constraint("box", lower=[-1.0, -0.5], upper=[1.0, 0.5])
    return Case(
        f"arm target=({target[0]:g}, {target[1]:g}) T={duration:g} wall={wall:g}",
        arm,
        np.zeros(4),
        t_final,
        fc.Tracking(reference(t_final)),
        [joint_wall],
        [box],
        fc.Tracking(reference(t_final + 2.0)),
    )


def default_cascade(case: Case, **output_kw: Any) -> fc.Cascade:
    """The cascade a new user writes first: no tuning argument given."""
    return fc.Cascade(
        case.system,
        [
            fc.OutputTVO(case.cost, constraints=case.output_constraints, **output_kw),
            fc.InputTVO(constraints=case.input_constraints),
        ],
    )


def rmse(result: fc.Result, reference: fc.Reference) -> float:
    """Root mean square of ``||y - r||`` over the run's samples (m or rad)."""
    error = result.y - reference.numeric(result.times)
    return float(np.sqrt(np.mean(np.sum(error**2, axis=1))))


#: A JSON file of NMPC RMSEs by case name (``ROBOTS_NMPC_CACHE``): the NMPC does not depend on
#: the defaults, so reruns of a set after a change of formula reuse its runs. Unset: no cache.
NMPC_CACHE = os.environ.get("ROBOTS_NMPC_CACHE")


def _cached_nmpc(name: str, run: Any) -> float:
    """The NMPC's RMSE of case ``name``: from :data:`NMPC_CACHE` if recorded, else ``run()``
    (recorded there)."""
    if not NMPC_CACHE:
        return float(run())
    table = {}
    if os.path.exists(NMPC_CACHE):
        with open(NMPC_CACHE) as handle:
            table = json.loads(handle.read())
    if name not in table:
        table[name] = float(run())
        with open(NMPC_CACHE, "w") as handle:
            handle.write(json.dumps(table, indent=1, sort_keys=True))
    return float(table[name])


def run_case(case: Case, nmpc: bool = True) -> dict[str, Any]:
    """IC-TVO with default layers and (optionally) the NMPC on one case: RMSE, worst constraint."""
    from flatctl.baselines import NMPC

    row: dict[str, Any] = {"case": case.name}
    try:
        result = fc.simulate(default_cascade(case), case.x0, case.t_final, jit=False)
        row["ictvo"] = rmse(result, case.cost.reference)
        row["ictvo_worst"] = float(np.max(result.output_constraints))
    except fc.FlatctlError as exc:
        row["ictvo"], row["error"] = float("nan"), f"{type(exc).__name__}: {exc}"[:160]
    if nmpc:

        def baseline() -> float:
            controller = NMPC(
                case.system,
                case.nmpc_cost,
                case.output_constraints,
                case.input_constraints,
                horizon=30,
                dt=1 / 30,
                weight=10.0,
                input_weight=0.01,
                terminal_weight=10.0,
            )
            return rmse(fc.simulate(controller, case.x0, case.t_final), case.cost.reference)

        row["nmpc"] = _cached_nmpc(case.name, baseline)
        row["ratio"] = row["ictvo"] / row["nmpc"]
    return row


#: The keys a bundled scenario's layers are tuned by; :func:`untuned_scenario` removes them.
TUNING_KEYS = (
    "c0", "rate", "c_max", "reach", "poles", "coefficients", "gain", "output_weight",
    "law", "beta", "eps", "offset", "horizon", "offset_gain",
)  # fmt: skip


def untuned_scenario(name: str, seed: int | None = None, index: int | None = None) -> Any:
    """The bundled scenario ``name`` (or draw ``index`` of its family of ``seed``) with every
    tuning key removed from its layers, built without JIT."""
    from flatctl.scenario.builder import build_scenario, bundled_scenario
    from flatctl.studies.family.draw import draw_data

    data = tomllib.loads(bundled_scenario(name).read_text())
    if seed is not None:
        data, _ = draw_data(data, seed, int(index or 0))
    data = copy.deepcopy(data)
    data.pop("family", None)
    for section in ("output_layer", "input_layer"):
        for key in TUNING_KEYS:
            data.get(section, {}).pop(key, None)
    data["simulation"]["jit"] = False
    return build_scenario(data)


def run_scenario(name: str, seed: int | None = None, index: int | None = None) -> dict[str, Any]:
    """IC-TVO with default layers and the NMPC (its ``[nmpc]``) on an untuned scenario."""
    from flatctl.baselines import NMPC

    label = name if seed is None else f"{name} draw {index} of seed {seed}"
    scenario = untuned_scenario(name, seed, index)
    row: dict[str, Any] = {"case": f"{label} (untuned)"}
    try:
        sim = {**scenario.simulation, "check": False}
        result = fc.simulate(scenario.cascade, scenario.x0, scenario.t_final, **sim)
        row["ictvo"], row["ictvo_worst"] = float(result.rmse()), float(result.max_violation())
    except fc.FlatctlError as exc:
        row["ictvo"], row["error"] = float("nan"), f"{type(exc).__name__}: {exc}"[:160]
    row["nmpc"] = _cached_nmpc(
        row["case"],
        lambda: fc.simulate(NMPC.from_scenario(scenario), scenario.x0, scenario.t_final).rmse(),
    )
    row["ratio"] = row["ictvo"] / row["nmpc"]
    return row


DESIGN = {
    "car": [{}],
    "arm": [{}],
}
FRESH = {
    "car": [
        {"width": 3.0, "speed": 8.0, "length": 35.0, "obstacle_speed": 4.0, "meeting": 0.35},
        {"width": 4.0, "speed": 12.0, "length": 50.0, "obstacle_speed": 6.0, "meeting": 0.45},
        {"width": 3.5, "speed": 14.0, "length": 45.0, "obstacle_speed": 8.0, "meeting": 0.5},
        {"width": 2.5, "speed": 6.0, "length": 30.0, "obstacle_speed": 3.0, "meeting": 0.3},
    ],
    "arm": [
        {"target": (0.6, 0.5), "duration": 1.5, "wall": 1.0},
        {"target": (-0.8, 1.2), "duration": 2.5, "wall": 0.5},
        {"target": (1.2, -0.2), "duration": 1.6, "wall": 1.1},
    ],
}


# Written after the first formulas had been measured on DESIGN and FRESH (FRESH then became part
# of the design set); no formula was looked at on these before the numbers in docs/tuning.md.
HOLDOUT = {
    "car": [
        {"width": 3.2, "speed": 9.0, "length": 38.0, "obstacle_speed": 5.5, "meeting": 0.38},
        {"width": 3.8, "speed": 11.0, "length": 42.0, "obstacle_speed": 4.0, "meeting": 0.42},
        {"width": 3.0, "speed": 13.0, "length": 55.0, "obstacle_speed": 7.0, "meeting": 0.33},
        {"width": 3.5, "speed": 7.0, "length": 32.0, "obstacle_speed": 3.5, "meeting": 0.45},
        {"width": 4.2, "speed": 10.0, "length": 45.0, "obstacle_speed": 6.0, "meeting": 0.36},
    ],
    "arm": [
        {"target": (0.9, 0.3), "duration": 1.8, "wall": 1.1},
        {"target": (-0.5, 0.9), "duration": 2.2, "wall": 0.35},
        {"target": (1.1, 0.1), "duration": 1.4, "wall": 1.15},
        {"target": (0.4, -0.9), "duration": 2.0, "wall": 0.0},
    ],
}

# Written after the holdout set had been run on the first formulas and before the entering-speed
# term of the standoff was run on it (docs/tuning.md).
HOLDOUT2 = {
    "car": [
        {"width": 3.6, "speed": 9.5, "length": 44.0, "obstacle_speed": 4.5, "meeting": 0.41},
        {"width": 3.3, "speed": 12.5, "length": 48.0, "obstacle_speed": 6.5, "meeting": 0.37},
        {"width": 2.8, "speed": 8.5, "length": 36.0, "obstacle_speed": 5.0, "meeting": 0.44},
    ],
    "arm": [
        {"target": (0.7, 0.6), "duration": 1.9, "wall": 1.2},
        {"target": (1.3, -0.4), "duration": 2.4, "wall": 1.0},
        {"target": (-0.6, 1.0), "duration": 1.7, "wall": 0.45},
    ],
}


# Written (drawn from seed 2026, in the ranges of FRESH and HOLDOUT) after the formulas of issue
# 25's defaults were chosen on DESIGN, FRESH and the untuned scenarios' draws of seed 7; run once.
HOLDOUT3 = {
    "car": [
        {"width": 3.05, "speed": 10.84, "length": 41.35, "obstacle_speed": 4.80, "meeting": 0.380},
        {"width": 3.91, "speed": 12.43, "length": 35.55, "obstacle_speed": 5.78, "meeting": 0.372},
        {"width": 4.15, "speed": 12.52, "length": 44.72, "obstacle_speed": 6.13, "meeting": 0.402},
    ],
    "arm": [
        {"target": (0.90, 0.21), "duration": 1.84, "wall": 0.62},
        {"target": (-0.48, 0.35), "duration": 1.93, "wall": 0.93},
    ],
}


def car_family(seed: int, count: int = 8) -> list[Case]:
    """``count`` lane changes drawn from ``seed``: width U(2.5, 4.2) m, speed U(6, 14) m/s, length
    U(30, 55) m, the slower car at U(0.3, 0.6) of the speed, met at U(0.3, 0.5) of the lane change
    (the ranges of FRESH and HOLDOUT). A family no formula was chosen on, for validation."""
    rng = np.random.default_rng(seed)
    cases = []
    for _ in range(count):
        speed = float(rng.uniform(6.0, 14.0))
        cases.append(
            lane_change(
                width=round(float(rng.uniform(2.5, 4.2)), 2),
                speed=round(speed, 2),
                length=round(float(rng.uniform(30.0, 55.0)), 2),
                obstacle_speed=round(speed * float(rng.uniform(0.3, 0.6)), 2),
                meeting=round(float(rng.uniform(0.3, 0.5)), 3),
            )
        )
    return cases


#: Untuned bundled scenarios: (name, family seed, draw); seed 7 was used in designing the
#: defaults of issue 25, seed 99 only to validate them.
SCENARIOS = {
    "scenarios": [
        (name, seed, index)
        for name in ("wmr_paper", "double_integrator", "planar_quadrotor")
        for seed, index in ((None, None), (7, 0), (7, 1))
    ],
    "scenarios99": [
        (name, 99, index)
        for name in ("wmr_paper", "double_integrator", "planar_quadrotor")
        for index in (0, 1)
    ],
}


#: ``--option NAME``: the options of the defaults measured beside them (docs/tuning.md,
#: "Defaults"): the braking standoff with the boundary's own acceleration (every case), and on
#: the robots the anti-windup (M14) or the anticipating law (M12) over the default layers.
OPTIONS = ("boundary-motion", "anti-windup", "anticipating")


def use_option(name: str) -> None:
    """Switch the option ``name`` (:data:`OPTIONS`) on for the cases run after it."""
    global default_cascade
    if name not in OPTIONS:
        raise SystemExit(f"--option must be one of {OPTIONS}, got {name!r}")
    if name == "boundary-motion":
        from flatctl.layers import defaults

        defaults.output_defaults = functools.partial(defaults.output_defaults, boundary_motion=True)
        return
    plain = default_cascade

    def with_option(case: Case, **output_kw: Any) -> fc.Cascade:
        if name == "anti-windup":
            output_kw["anti_windup"] = fc.AntiWindup()
        else:
            from flatctl.layers import defaults

            size, ref = case.system.n_inputs, case.cost.reference
            limits = defaults.input_limits(case.input_constraints, size, ref)
            output_kw["law"] = fc.AnticipatingBarrier(input_limits=list(limits))
        return plain(case, **output_kw)

    default_cascade = with_option


def main(which: str = "design", *args: str) -> None:
    """Print the table for ``which`` in {"design", "fresh", "holdout", "holdout2", "holdout3",
    "scenarios", "scenarios99"}, or ``family SEED [COUNT]`` (:func:`car_family`); ``--option
    NAME`` anywhere after it switches an option of :data:`OPTIONS` on."""
    rest = list(args)
    while "--option" in rest:
        at = rest.index("--option")
        use_option(rest[at + 1])
        del rest[at : at + 2]
    seed, count = (rest + ["1", "8"][len(rest) :])[:2]
    if which == "family":
        rows = (run_case(case) for case in car_family(int(seed), int(count)))
    elif which in SCENARIOS:
        rows: Any = (run_scenario(*spec) for spec in SCENARIOS[which])
    else:
        table = {
            "design": DESIGN,
            "fresh": FRESH,
            "holdout": HOLDOUT,
            "holdout2": HOLDOUT2,
            "holdout3": HOLDOUT3,
        }[which]
        rows = (
            run_case((lane_change if robot == "car" else arm_move)(**kw))
            for robot, variations in table.items()
            for kw in variations
        )
    for row in rows:
        print(
            f"{row['case']:55s} ictvo {row['ictvo']:.4f} nmpc {row.get('nmpc', np.nan):.4f} "
            f"ratio {row.get('ratio', np.nan):.2f} worst {row.get('ictvo_worst', np.nan):.3g} "
            f"{row.get('error', '')}",
            flush=True,
        )


if __name__ == "__main__":
    main(*sys.argv[1:])
