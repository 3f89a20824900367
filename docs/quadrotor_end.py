"""Why the planar quadrotor family loses draws near its end: the three questions of docs/tuning.md.

``references SEED:N ...``: each draw's reference through the flatness map (its thrust's second
derivative and torque as fractions of the draw's box, their largest values and where) and its
state at the end (tilt, thrust, vertical velocity and acceleration).

``split SEED INDEX [SECTION.KEY=VALUE ...]``: one draw run by IC-TVO (no JIT); every 0.05 s
through the climb off the floor (t = 3.7-4.3 s) the output layer's request ``v`` beside its
drift part ``-H^-1 D0 eta_3`` (the same law with the target's poles made tiny, so the feedback
``sum a_i eta_i`` drops out), both as inputs through the flatness map over the box; the applied
and the requested torque (the output weight's coupling) and the floor's slack.

``nmpc SEED:N ...``: the NMPC on each draw as the family runs it (the reference held past its
last knot, so its 1 s horizon sees a stop from t = 4 s on), with the reference continued at its
final velocity (``SplineReference.continued``, as the campaign's NMPC has it) and with its last
polynomial piece continued past the knot; RMSE of the three on [0, 5] s.

Usage: ``python docs/quadrotor_end.py references 7:8 0:8``, ``python docs/quadrotor_end.py split
7 6``, ``python docs/quadrotor_end.py nmpc 7:8 0:8`` (each from the repository's root).
"""

from __future__ import annotations

import copy
import dataclasses
import sys
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

from flatctl.baselines import NMPC
from flatctl.engine.simulate import simulate
from flatctl.errors import FlatctlError
from flatctl.model.cost import Tracking
from flatctl.scenario.builder import build_scenario
from flatctl.studies.family import _run
from flatctl.studies.tune.runs import _draw_tables
from flatctl.studies.variants import apply_changes, parse_change

SCENARIO = "scenarios/planar_quadrotor.toml"


def tables(seed: int, index: int) -> dict:
    """Draw ``index`` of ``seed`` of the bundled quadrotor family, without JIT."""
    data = _draw_tables(Path(SCENARIO).read_text(), seed, index, SCENARIO)
    data["simulation"]["jit"] = False
    return data


def draws(specs: list[str]) -> list[tuple[int, int]]:
    """``SEED:N`` arguments as ``(seed, index)`` pairs."""
    out = []
    for spec in specs:
        seed, n = map(int, spec.split(":"))
        out += [(seed, i) for i in range(n)]
    return out


def references(specs: list[str]) -> None:
    """Each draw's reference through the flatness map, against its box."""
    for seed, i in draws(specs):
        data = tables(seed, i)
        scenario = build_scenario(data, "draw")
        pp, quad = scenario.cost.reference.ppoly, scenario.system
        t = np.linspace(0.0, scenario.t_final, 501)
        z = np.hstack([pp(t)] + [pp.derivative(k)(t) for k in (1, 2, 3)])
        v = pp.derivative(4)(t)
        flat = [quad.reverse(z[j], v[j]) for j in range(t.size)]
        x = np.array([np.asarray(s).ravel() for s, _ in flat])
        u = np.array([np.asarray(w).ravel() for _, w in flat])
        hi = np.asarray(data["input_layer"]["constraints"][0]["upper"], float)
        frac = np.abs(u) / hi
        at = t[frac.argmax(axis=0)]
        print(
            f"seed {seed} draw {i}: pieces {np.unique(pp.x).size - 1}; max |Tddot| / bound "
            f"{frac[:, 0].max():.2f} at {at[0]:.2f} s, max |tau| / bound {frac[:, 1].max():.2f} "
            f"at {at[1]:.2f} s; at the end: th {x[-1, 2]:+.2f} rad, T {x[-1, 6]:.2f} N, zdot "
            f"{x[-1, 4]:+.2f} m/s, zddot {pp.derivative(2)(t[-1])[1]:+.2f} m/s^2"
        )


def split(seed: int, index: int, changes: list[str]) -> None:
    """The request at climb-off: the whole law and its drift part, as inputs over the box."""
    data = apply_changes(tables(seed, index), [parse_change(c) for c in changes])
    scenario = build_scenario(data, "draw")
    try:
        result = simulate(
            scenario.cascade,
            scenario.x0,
            scenario.t_final,
            **{**scenario.simulation, "check": False},
        )
    except FlatctlError as exc:
        print(f"IC-TVO: {str(exc).splitlines()[0]}")
        result = exc.partial
    quad = scenario.system
    law = scenario.cascade.layers[0].flat_law(quad)
    drift_data = copy.deepcopy(data)
    drift_data["output_layer"]["poles"] = [-1e-4] * 4
    drift = build_scenario(drift_data, "drift").cascade.layers[0].flat_law(quad)
    hi = result.input_upper
    for tq in np.arange(3.7, 4.31, 0.05):
        j = min(int(np.searchsorted(result.times, tq - 1e-9)), result.times.size - 1)
        t, x = result.times[j], result.states[j]
        z = ca.DM(quad.flat_state(ca.DM(x)))
        v, vd = law(z, t)[0], drift(z, t)[0]
        u = np.asarray(ca.DM(quad.input_from_flat(z, v))).ravel() / hi[j]
        ud = np.asarray(ca.DM(quad.input_from_flat(z, vd))).ravel() / hi[j]
        print(
            f"t = {t:.2f} s: v {np.round(np.asarray(v).ravel(), 1)} m/s^4 (drift "
            f"{np.round(np.asarray(vd).ravel(), 1)}); request / bound {np.round(u, 2)} (drift "
            f"alone {np.round(ud, 2)}); applied tau / bound {result.u[j, 1] / hi[j, 1]:+.2f}; "
            f"slack {-result.output_constraints[j, 0]:.3f} m"
        )


def nmpc(specs: list[str]) -> None:
    """The NMPC with the reference held past its last knot and continued two ways."""
    for seed, i in draws(specs):
        rmse = []
        for continued in ("held", "velocity", "polynomial"):
            scenario = build_scenario(tables(seed, i), "draw")
            ref = scenario.cost.reference
            if continued == "velocity":
                scenario = dataclasses.replace(
                    scenario,
                    cost=Tracking(
                        ref.continued(scenario.t_final + 2.0), weight=scenario.cost.weight
                    ),
                )
            elif continued == "polynomial":  # the last polynomial piece runs on to t = 1000 s
                ref._knots[-1] = 1e3
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                record = _run(
                    NMPC.from_scenario(scenario, jit=False), scenario, scenario.t_final, {}
                )
            rmse.append(record.get("rmse", float("nan")))
        print(
            f"seed {seed} draw {i}: NMPC RMSE held {rmse[0]:.4f} m; continued at the final "
            f"velocity {rmse[1]:.4f} m ({100 * (rmse[1] / rmse[0] - 1):+.1f} %), as a polynomial "
            f"{rmse[2]:.4f} m ({100 * (rmse[2] / rmse[0] - 1):+.1f} %)"
        )


if __name__ == "__main__":
    command, args = sys.argv[1], sys.argv[2:]
    if command == "references":
        references(args)
    elif command == "split":
        split(int(args[0]), int(args[1]), args[2:])
    elif command == "nmpc":
        nmpc(args)
    else:
        raise SystemExit(f"unknown command {command!r}: references, split or nmpc")
