"""Random draws for generated scenarios: the kit a plug-in's campaign hook draws its part with.

A campaign (:mod:`flatctl.studies.campaign`) asks each registered system class for its own part of a
scenario through the class method ``campaign_draw(rng, t_final)`` (see :class:`CampaignDraw`): the
system with drawn parameters, a feasible and regular start, a smooth reference and its input
constraints (state limits included, bound to the system's state labels). The core draws the rest
(output constraints, poles, barriers, gains, integrator settings) the same way for every plug-in.
The helpers here are the building blocks those hooks share; every one of them draws from the
generator it is given, so a scenario is a function of ``(seed, index)`` alone.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from ..model.reference import SplineReference
from ..registry import load_constraint

__all__ = [
    "CampaignDraw",
    "derivatives",
    "draw_box",
    "draw_reference",
    "flat_flag",
    "log_uniform",
    "unit",
]


@dataclass
class CampaignDraw:
    """A plug-in's part of a generated scenario (what ``campaign_draw`` returns).

    Attributes
    ----------
    system : FlatSystem
        The plant, with its drawn parameters.
    x0 : ndarray, shape (n,)
        A start that is regular and strictly inside every state limit of ``input_constraints``.
    reference : SplineReference
        A reference for the flat output, at least ``system.order`` times differentiable, defined
        up to ``t_final`` or beyond.
    input_constraints : list of Constraint
        Input limits; state-dependent ones (a speed or thrust limit) bound to ``system``.
    description : dict
        The drawn parameters (JSON-ready), merged into the scenario's description.
    """

    system: Any
    x0: np.ndarray
    reference: SplineReference
    input_constraints: list[Any] = field(default_factory=list)
    description: dict[str, Any] = field(default_factory=dict)


def log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    """A number drawn log-uniformly in ``[lo, hi]`` (``0 < lo <= hi``)."""
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def unit(rng: np.random.Generator, m: int) -> np.ndarray:
    """A direction drawn uniformly on the unit sphere of ``R^m``, shape ``(m,)``."""
    d = rng.normal(size=m)
    return d / np.linalg.norm(d)


def _spline_path(
    rng: np.random.Generator,
    m: int,
    y0: np.ndarray,
    degree: int,
    t_final: float,
    speed: tuple[float, float],
    turn: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Knot times over ``[0, >= t_final]`` and way-points of a forward-moving path from ``y0``."""
    n_knots = degree + 1 + int(rng.integers(0, 3))
    times = np.linspace(0.0, t_final * rng.uniform(1.0, 1.3), n_knots)
    direction = unit(rng, m)
    points = [np.asarray(y0, float)]
    for dt in np.diff(times):
        direction = direction + turn * rng.normal(size=m)
        direction /= np.linalg.norm(direction)
        points.append(points[-1] + rng.uniform(*speed) * dt * direction)
    return times, np.array(points)


def draw_reference(
    rng: np.random.Generator,
    m: int,
    y0: np.ndarray,
    degree: int,
    t_final: float,
    speed: tuple[float, float],
    accept: Callable[[SplineReference], bool] = lambda ref: True,
) -> SplineReference:
    """A spline reference from ``y0`` that passes ``accept``, gentler after each rejection.

    Parameters
    ----------
    rng : numpy.random.Generator
    m : int
        Output size.
    y0 : array_like, shape (m,)
        First way-point (m, or the output's unit).
    degree : int
        Spline degree (3: cubic, 5: quintic).
    t_final : float
        The reference covers ``[0, t_final]`` at least (s).
    speed : (float, float)
        Range of the way-point speeds (output units per second).
    accept : callable, optional
        ``accept(reference) -> bool``; after 30 rejections a straight line is returned.
    """
    turn = 0.6
    for _ in range(30):
        times, points = _spline_path(rng, m, y0, degree, t_final, speed, turn)
        ref = SplineReference(times, points, degree=degree)
        if accept(ref):
            return ref
        turn *= 0.7
    times = np.linspace(0.0, t_final, degree + 1)
    direction = unit(rng, m)
    points = y0 + np.outer(times, np.mean(speed) * direction)
    return SplineReference(times, points, degree=degree)


def derivatives(ref: SplineReference, orders: int, t: np.ndarray) -> list[np.ndarray]:
    """``[r(t), r'(t), ..., r^(orders)(t)]`` from scipy's piecewise polynomial, each (N, m)."""
    return [ref.ppoly.derivative(j)(t) if j else ref.ppoly(t) for j in range(orders + 1)]


def flat_flag(ref: SplineReference, k: int, t: float = 0.0) -> np.ndarray:
    """``z = (r, r', ..., r^(k-1))`` at ``t``, shape ``(k m,)``."""
    return np.concatenate([d.reshape(-1) for d in derivatives(ref, k - 1, np.array([t]))])


def draw_box(
    rng: np.random.Generator, scales: list[tuple[float, float]]
) -> tuple[Any, dict[str, Any]]:
    """An input box ``lower(t) < 0 < upper(t)``, channel scales log-uniform in ``scales``.

    Sometimes (30 %) the bounds oscillate in time. Returns the constraint and its description.
    """
    mags = np.array([log_uniform(rng, lo, hi) for lo, hi in scales])
    lower = -mags * rng.uniform(0.6, 1.4, size=mags.size)
    upper = mags * rng.uniform(0.6, 1.4, size=mags.size)
    desc: dict[str, Any] = {"type": "box", "lower": lower.tolist(), "upper": upper.tolist()}
    if rng.random() < 0.3:
        amp = rng.uniform(0.0, 0.5, size=(2, mags.size))
        omega = rng.uniform(0.5, 3.0, size=(2, mags.size))
        phase = rng.uniform(0.0, 2 * np.pi, size=(2, mags.size))

        def varying(base: np.ndarray, row: int) -> Callable[[Any], Any]:
            return lambda t: [
                base[i] * (1.0 + amp[row, i] * ca.sin(omega[row, i] * t + phase[row, i]))
                for i in range(base.size)
            ]

        desc.update(amplitude=amp.tolist(), omega=omega.tolist(), phase=phase.tolist())
        return load_constraint("box", lower=varying(lower, 0), upper=varying(upper, 1)), desc
    return load_constraint("box", lower=lower, upper=upper), desc
