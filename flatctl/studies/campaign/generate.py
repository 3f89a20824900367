"""Campaign, step 1: draw scenario ``index`` of seed ``seed`` (a plug-in's part, then the rest).

Run ``i`` draws from ``numpy.random.default_rng([seed, i])``, so any run can be reproduced on its
own. A registered plug-in draws its own part (its class method ``campaign_draw(rng, t_final)``,
returning a :class:`flatctl.scenario.draws.CampaignDraw`: the system with drawn parameters, a
feasible and regular start, a smooth reference, its input limits and the state limits bound to its
own labels); the rest is drawn the same way for every plug-in: feasible output constraints
(half-spaces and keep-in balls containing the start strictly, some of them moving), random poles,
gains, barrier schedules and integrator settings.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from ...engine.cascade import Cascade
from ...errors import ConfigurationError
from ...layers import InputTVO, OutputTVO
from ...model.barrier import LogBarrier, RelaxedLogBarrier
from ...model.cost import Tracking
from ...model.reference import SplineReference
from ...registry import SYSTEMS_GROUP, available_systems, load_constraint, plugin_class
from ...scenario.draws import CampaignDraw, log_uniform, unit
from ...system import FlatSystem

__all__ = [
    "TUNINGS",
    "CampaignScenario",
    "campaign_systems",
    "generate_scenario",
    "system_of",
]

#: How a generated scenario's layers are tuned: the drawn poles, gains, barrier schedules and
#: integrator settings (a stress test of the invariants), or none of them: the layers' own
#: defaults from what the robot declares (docs/tuning.md, "Defaults") and the default method.
TUNINGS = ("drawn", "defaults")


@dataclass
class CampaignScenario:
    """One generated scenario: the objects to simulate and a JSON-ready description.

    Attributes
    ----------
    index : int
        Run number in the campaign.
    system_name : str
        Registered name of the plug-in.
    system : FlatSystem
    cascade : Cascade
    x0 : ndarray, shape (n,)
        Feasible, regular start.
    t_final : float
        Run length (s), 1 to 3.
    simulation : dict
        Keyword arguments of :func:`flatctl.simulate`.
    output_constraints, input_constraints : list of Constraint
    output_relaxed, input_relaxed : bool
        Whether the layer's barrier is a :class:`RelaxedLogBarrier` (its constraints may then be
        slightly violated, honestly reported).
    state_limits : list of (callable, str)
        ``(g(x, t) -> array of values that must be < 0, label)`` for the plant-state limits that
        the CBF input constraints keep (speed, thrust).
    description : dict
        The drawn parameters, for reports.
    """

    index: int
    system_name: str
    system: Any
    cascade: Cascade
    x0: np.ndarray
    t_final: float
    simulation: dict[str, Any]
    output_constraints: list[Any]
    input_constraints: list[Any]
    output_relaxed: bool
    input_relaxed: bool
    state_limits: list[tuple[Callable[[np.ndarray, np.ndarray], np.ndarray], str]] = field(
        default_factory=list
    )
    description: dict[str, Any] = field(default_factory=dict)


def _poles(rng: np.random.Generator, k: int) -> list[complex] | list[float]:
    """``k`` Hurwitz poles: real ones, or conjugate pairs (1/s)."""
    lo, hi = (1.5, 5.0) if k <= 2 else (1.0, 3.0)
    if k % 2 == 0 and rng.random() < 0.3:
        poles: list[complex] = []
        for _ in range(k // 2):
            sigma = rng.uniform(lo, hi)
            omega = rng.uniform(0.0, sigma)
            poles += [complex(-sigma, omega), complex(-sigma, -omega)]
        return poles
    return [-float(rng.uniform(lo, hi)) for _ in range(k)]


def _barrier(
    rng: np.random.Generator, c0_range: tuple[float, float], k: int, p_relaxed: float
) -> tuple[LogBarrier, dict[str, Any]]:
    c0 = log_uniform(rng, *c0_range)
    rate = float(rng.uniform(0.0, 1.0)) if rng.random() < 0.7 else 0.0
    c_max = (
        log_uniform(rng, 20.0 * c0_range[0], 500.0 * c0_range[0]) if rng.random() < 0.3 else None
    )
    desc: dict[str, Any] = {"c0": c0, "rate": rate, "c_max": c_max}
    if rng.random() < p_relaxed:
        delta = log_uniform(rng, 0.01, 0.1)
        degree = k + 2 + 2 * int(rng.integers(0, 2))
        desc.update(kind="relaxed", delta=delta, degree=degree)
        return RelaxedLogBarrier(c0, rate, delta=delta, degree=degree, c_max=c_max), desc
    desc["kind"] = "log"
    return LogBarrier(c0, rate, c_max=c_max), desc


def _output_constraints(
    rng: np.random.Generator, y0: np.ndarray, ref: SplineReference, t_final: float
) -> tuple[list[Any], list[dict[str, Any]]]:
    """0 to 3 half-spaces / keep-in balls, each containing ``y0`` strictly at ``t = 0``."""
    m = y0.size
    constraints, desc = [], []
    for _ in range(int(rng.integers(0, 4))):
        if rng.random() < 0.6:
            # A wall that the reference runs into, most of the time.
            target = ref.ppoly(rng.uniform(0.3, 1.0) * t_final)
            direction = target - y0
            if np.linalg.norm(direction) < 1e-3:
                direction = unit(rng, m)
            normal_dir = direction / np.linalg.norm(direction) + 0.5 * rng.normal(size=m)
            normal_dir /= np.linalg.norm(normal_dir)
            ahead = float(normal_dir @ (target - y0))
            if ahead > 0.25 and rng.random() < 0.7:
                d = float(rng.uniform(0.2, 0.8) * ahead)  # the reference crosses the wall
            else:
                d = float(rng.uniform(0.1, 1.5))
            d = max(d, 0.05)
            normal = normal_dir * rng.uniform(0.5, 2.0)
            scale = float(np.linalg.norm(normal))
            b0 = float(-normal @ y0 - d * scale)
            bdot = float(rng.uniform(-0.2, 0.2) * scale) if rng.random() < 0.4 else 0.0
            offset: Any = b0 if bdot == 0.0 else (lambda t, b0=b0, bdot=bdot: b0 + bdot * t)
            constraints.append(load_constraint("halfspace", normal=normal, offset=offset))
            desc.append(
                {"type": "halfspace", "normal": normal.tolist(), "offset": b0, "offset_rate": bdot}
            )
        else:
            radius = float(rng.uniform(0.6, 3.0))
            c0 = y0 + unit(rng, m) * rng.uniform(0.0, 0.7) * radius
            vc = rng.normal(scale=0.15, size=m) if rng.random() < 0.4 else np.zeros(m)
            rdot = float(rng.uniform(-0.15, 0.15)) if rng.random() < 0.3 else 0.0
            rdot = max(rdot, -0.5 * radius / t_final)
            center: Any = (
                c0
                if not vc.any()
                else (lambda t, c0=c0, vc=vc: [c0[i] + vc[i] * t for i in range(c0.size)])
            )
            rad: Any = radius if rdot == 0.0 else (lambda t, r=radius, rd=rdot: r + rd * t)
            constraints.append(load_constraint("ball", center=center, radius=rad))
            desc.append(
                {
                    "type": "ball",
                    "center": c0.tolist(),
                    "center_rate": vc.tolist(),
                    "radius": radius,
                    "radius_rate": rdot,
                }
            )
    return constraints, desc


def _state_limit_checks(
    system: Any, constraints: list[Any]
) -> list[tuple[Callable[[np.ndarray, np.ndarray], np.ndarray], str]]:
    """Numeric ``g(x (N, n), t (N,)) -> (N, rows)`` of every constraint's ``state_limits``.

    Read from the constraint objects themselves (a plug-in's speed or thrust limit says which
    state limits its CBF keeps), so the checker knows no plug-in's state layout.
    """
    checks = []
    x, t = ca.SX.sym("x", system.n_states), ca.SX.sym("t")
    for c in constraints:
        values = c.state_limits(x, t)
        if values is None or not values.numel():
            continue
        f = ca.Function("state_limits", [x, t], [values])

        def check(xs: np.ndarray, ts: np.ndarray, f: ca.Function = f) -> np.ndarray:
            mapped = f.map(xs.shape[0])
            return np.asarray(mapped(xs.T, np.asarray(ts, float)[None, :]), float).T

        label = " / ".join(c.state_limit_labels()) or repr(c)
        checks.append((check, label))
    return checks


def _hook(name: str) -> Callable[[np.random.Generator, float], CampaignDraw] | None:
    """The ``campaign_draw`` class method of the system registered as ``name``, if it has one."""
    cls = plugin_class(SYSTEMS_GROUP, name)
    if (
        not (isinstance(cls, type) and issubclass(cls, FlatSystem))
        or not cls.provides_campaign_draw()
    ):
        return None
    return cls.campaign_draw


def campaign_systems() -> list[str]:
    """Registered systems that draw their own campaign scenarios (a ``campaign_draw`` hook)."""
    return [name for name in available_systems() if _hook(name) is not None]


def generate_scenario(seed: int, index: int, tuning: str = "drawn") -> CampaignScenario:
    """Draw scenario ``index`` of the campaign seeded by ``seed`` (reproducible on its own).

    Parameters
    ----------
    seed, index : int
        The run (drawn from ``default_rng([seed, index])``).
    tuning : {"drawn", "defaults"}
        ``"drawn"``: the layers take the drawn poles, gains, barrier schedules and integrator
        settings. ``"defaults"``: the same problem (system, start, reference, tracking weight,
        constraints; every draw is still made, so the problem is identical), the layers built
        with no tuning argument and the default integration method.

    Raises
    ------
    ConfigurationError
        An unknown ``tuning``.
    FlatctlError
        Whatever the library raises while building the objects (counted by the campaign).
    """
    if tuning not in TUNINGS:
        raise ConfigurationError(f"campaign tuning must be one of {TUNINGS}, got {tuning!r}")
    drawn_tuning = tuning == "drawn"
    rng = np.random.default_rng([int(seed), int(index)])
    names = campaign_systems()
    name = names[int(rng.integers(len(names)))]
    # On the 1 ms output grid, so that the last sample is exactly t_final.
    t_final = round(float(rng.uniform(1.0, 3.0)), 2)
    hook = _hook(name)
    assert hook is not None
    drawn = hook(rng, t_final)
    if not isinstance(drawn, CampaignDraw):
        raise ConfigurationError(
            f"{name}.campaign_draw must return a flatctl.scenario.draws.CampaignDraw, got {drawn!r}"
        )
    system = drawn.system
    k = system.order
    y0 = np.asarray(system.flat_output(drawn.x0), float).reshape(-1)
    out_cons, out_desc = _output_constraints(rng, y0, drawn.reference, t_final)
    poles = _poles(rng, k)
    out_barrier, out_bdesc = _barrier(rng, (0.5, 10.0), k, p_relaxed=0.1)
    weight = log_uniform(rng, 0.3, 3.0)
    cost = Tracking(drawn.reference, weight=weight)
    if drawn_tuning:
        layers: list[Any] = [OutputTVO(cost, out_cons, barrier=out_barrier, poles=poles)]
    else:
        layers = [OutputTVO(cost, out_cons)]
    in_cons = drawn.input_constraints
    use_input = bool(in_cons) or rng.random() < 0.5
    in_bdesc: dict[str, Any] | None = None
    gain = None
    input_relaxed = False
    if use_input:
        in_barrier, in_bdesc = _barrier(rng, (5.0, 50.0), k, p_relaxed=0.05)
        input_relaxed = drawn_tuning and bool(in_barrier.relaxed)
        gain = float(max(abs(complex(p)) for p in poles) * rng.uniform(5.0, 15.0))
        layers.append(
            InputTVO(in_cons, barrier=in_barrier, gain=gain) if drawn_tuning else InputTVO(in_cons)
        )
    else:
        in_cons = []
    cascade = Cascade(system, layers)
    if rng.random() < 0.8:
        rtol, atol = (1e-6, 1e-8) if rng.random() < 0.7 else (1e-8, 1e-10)
        # CVODES's step budget is per output interval (1 ms): a regular run here needs well under
        # 200 steps in one, and the default 20000 only makes a stiff, failing run 40x slower.
        simulation: dict[str, Any] = {
            "method": "cvodes",
            "rtol": rtol,
            "atol": atol,
            "max_num_steps": 500,
        }
    else:
        simulation = {"method": "rk4", "dt": float(rng.choice([1e-3, 2e-3]))}
    if not drawn_tuning:
        simulation = {}
    description = {
        "index": int(index),
        "system": name,
        "t_final": t_final,
        "x0": drawn.x0.tolist(),
        "reference": {
            "degree": drawn.reference.degree,
            "times": drawn.reference.times.tolist(),
            "points": drawn.reference.points.tolist(),
        },
        "tracking_weight": weight,
        "tuning": tuning,
        "poles": [str(p) for p in poles] if drawn_tuning else None,
        "output_barrier": out_bdesc if drawn_tuning else None,
        "output_constraints": out_desc,
        "input_layer": None
        if not use_input
        else ({"barrier": in_bdesc, "gain": gain} if drawn_tuning else {}),
        "simulation": simulation,
        **drawn.description,
    }
    return CampaignScenario(
        index=int(index),
        system_name=name,
        system=system,
        cascade=cascade,
        x0=drawn.x0,
        t_final=t_final,
        simulation=simulation,
        output_constraints=out_cons,
        input_constraints=in_cons,
        output_relaxed=bool(drawn_tuning and out_barrier.relaxed),
        input_relaxed=input_relaxed,
        state_limits=_state_limit_checks(system, in_cons),
        description=description,
    )


def system_of(seed: int, index: int) -> str:
    """The system drawn for run ``index`` of seed ``seed`` (what the scenario would be built on)."""
    rng = np.random.default_rng([int(seed), int(index)])
    names = campaign_systems()
    return names[int(rng.integers(len(names)))]
