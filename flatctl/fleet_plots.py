"""Figures of a fleet run: paths fading in time with the discs, the smallest pairwise distance and
obstacle clearance against their limits, each agent's inputs against its bounds, an animation.

Every function takes a :class:`~flatctl.scenario.fleet.FleetProblem` and the run's arrays, so
IC-TVO's result and the NMPC's plot alike.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["animate_fleet", "plot_fleet", "plot_fleet_margins"]


def _discs(problem: Any, t: float) -> list[tuple[np.ndarray, float]]:
    out = []
    for disc in problem._discs(0, "position"):
        out.append((disc.center.numeric(t), float(disc.radius.numeric(t)[0])))
    return out


def plot_fleet(
    problem: Any, times: Any, y: Any, u: Any, prefix: Path | str, title: str = ""
) -> list[Any]:
    """Write ``<prefix>_fleet_paths.png``, ``_fleet_margins.png``, ``_fleet_inputs.png``.

    Parameters
    ----------
    problem : FleetProblem
    times : array_like, shape (S,)
        Sample times (s).
    y : array_like, shape (S, m)
        Stacked flat outputs (m).
    u : array_like, shape (S, m)
        Stacked applied inputs (their units).
    prefix : path
        File prefix.
    title : str
        Figure title prefix.

    Returns
    -------
    list of matplotlib.figure.Figure
        Each with ``saved_path`` set.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Circle

    times, y, u = (np.asarray(a, float) for a in (times, y, u))
    prefix = Path(prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    p = problem.fleet.positions(y)
    figs = []

    fig, ax = plt.subplots(figsize=(6, 6))
    colors = plt.cm.tab10(np.arange(p.shape[0]) % 10)
    fade = 0.15 + 0.85 * times / max(times[-1], 1e-9)
    for i in range(p.shape[0]):
        seg = np.stack([p[i, :-1], p[i, 1:]], axis=1)
        rgba = np.tile(colors[i], (seg.shape[0], 1))
        rgba[:, 3] = fade[1:]
        ax.add_collection(LineCollection(seg, colors=rgba, linewidths=2))
        ref = problem.references[i].numeric(times)
        ax.plot(ref[:, 0], ref[:, 1], ":", color=colors[i], lw=0.8)
        ax.plot(*p[i, 0], "o", color=colors[i])
        ax.plot(*p[i, -1], "s", color=colors[i])
    for t in np.linspace(times[0], times[-1], 6):
        alpha = 0.1 + 0.5 * (t - times[0]) / max(times[-1] - times[0], 1e-9)
        for c, r in _discs(problem, t):
            ax.add_patch(Circle(c, r, color="k", alpha=alpha, lw=0))
    ax.set_aspect("equal")
    ax.autoscale()
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{title} paths (fading: early; discs darker later)")
    figs.append(_save(fig, prefix, "fleet_paths"))

    m = problem.margins(times, y)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(times, m["separation"] + problem.distance, label="smallest pairwise distance")
    ax.axhline(problem.distance, color="C0", ls="--", label=f"limit d = {problem.distance:g} m")
    if np.isfinite(m["clearance"]).any():
        ax.plot(times, m["clearance"], color="C1", label="smallest disc clearance")
        ax.axhline(0.0, color="C1", ls="--", label="limit 0")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("m")
    ax.legend(fontsize=8)
    ax.set_title(f"{title} separation and clearance")
    figs.append(_save(fig, prefix, "fleet_margins"))

    agent = problem.fleet.agents[0]
    k = agent.n_inputs
    fig, axes = plt.subplots(k, 1, figsize=(7, 2.5 * k), sharex=True)
    axes = np.atleast_1d(axes)
    lo, hi = np.broadcast_to(problem.input_lower, (k,)), np.broadcast_to(problem.input_upper, (k,))
    for c in range(k):
        for i in range(p.shape[0]):
            sl = problem.fleet.input_slice(i)
            axes[c].plot(times, u[:, sl.start + c], color=colors[i], lw=1)
        axes[c].axhline(lo[c], color="k", ls="--")
        axes[c].axhline(hi[c], color="k", ls="--")
        unit = agent.input_units[c]
        axes[c].set_ylabel(f"{agent.inputs[c]} ({unit})" if unit else agent.inputs[c])
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(f"{title} inputs of every agent against the bounds")
    figs.append(_save(fig, prefix, "fleet_inputs"))
    return figs


def _save(fig: Any, prefix: Path, what: str) -> Any:
    import matplotlib.pyplot as plt

    path = prefix.parent / f"{prefix.name}_{what}.png"
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    fig.saved_path = path
    plt.close(fig)
    return fig


def plot_fleet_margins(problem: Any, runs: dict[str, Any], path: Path | str) -> Path:
    """Several runs' smallest pairwise distance and disc clearance against their limits, one
    figure (solid: distance; dashed: clearance; one colour per run).

    Parameters
    ----------
    problem : FleetProblem
    runs : dict
        Label -> ``(times (S,), y (S, m))`` of each run (s, m).
    path : path
        The ``.png`` to write.

    Returns
    -------
    pathlib.Path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for c, (label, (times, y)) in enumerate(runs.items()):
        m = problem.margins(np.asarray(times, float), np.asarray(y, float))
        axes[0].plot(times, m["separation"] + problem.distance, color=f"C{c}", label=label)
        if np.isfinite(m["clearance"]).any():
            axes[1].plot(times, m["clearance"], color=f"C{c}", label=label)
    axes[0].axhline(problem.distance, color="k", ls="--", label=f"limit d = {problem.distance:g} m")
    axes[1].axhline(0.0, color="k", ls="--", label="limit 0")
    axes[0].set_ylabel("smallest distance (m)")
    axes[1].set_ylabel("smallest disc clearance (m)")
    axes[1].set_xlabel("t (s)")
    for ax in axes:
        ax.legend(fontsize=8)
    axes[0].set_title("smallest pairwise distance and disc clearance against their limits")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def animate_fleet(
    problem: Any, times: Any, y: Any, path: Path | str, fps: int = 10, frames: int = 60
) -> Path:
    """An animated GIF of the run (matplotlib's Pillow writer).

    Parameters
    ----------
    problem : FleetProblem
    times : array_like, shape (S,)
    y : array_like, shape (S, m)
    path : path
        The ``.gif`` to write.
    fps, frames : int
        Frame rate and number of frames.

    Returns
    -------
    pathlib.Path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.patches import Circle

    times, y = np.asarray(times, float), np.asarray(y, float)
    p = problem.fleet.positions(y)
    idx = np.linspace(0, times.size - 1, int(frames)).astype(int)
    fig, ax = plt.subplots(figsize=(5, 5))
    lo, hi = p.reshape(-1, 2).min(axis=0) - 0.8, p.reshape(-1, 2).max(axis=0) + 0.8
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    colors = plt.cm.tab10(np.arange(p.shape[0]) % 10)
    bodies = [Circle((0, 0), problem.distance / 2, color=colors[i]) for i in range(p.shape[0])]
    discs = [Circle((0, 0), 1.0, color="k", alpha=0.4) for _ in problem.obstacles]
    for patch in bodies + discs:
        ax.add_patch(patch)
    trails = [ax.plot([], [], color=colors[i], lw=1)[0] for i in range(p.shape[0])]
    label = ax.set_title("")

    def frame(j: int) -> list[Any]:
        s = idx[j]
        for i, body in enumerate(bodies):
            body.center = tuple(p[i, s])
            trails[i].set_data(p[i, : s + 1, 0], p[i, : s + 1, 1])
        for patch, (c, r) in zip(discs, _discs(problem, times[s]), strict=True):
            patch.center, patch.radius = tuple(c), r
        label.set_text(f"t = {times[s]:.1f} s (robots drawn with radius d/2)")
        return bodies + discs + trails

    anim = FuncAnimation(fig, frame, frames=len(idx), blit=False)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    anim.save(path, writer=PillowWriter(fps=fps))
    plt.close(fig)
    return path
