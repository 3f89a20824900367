"""Figures in the style of the paper: trajectories (Fig. 2) and inputs with bounds (Fig. 3).

Takes :class:`~flatctl.result.Result` objects (arrays only); imported lazily by ``Result.plot``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg") if os.environ.get("MPLBACKEND") is None and not os.environ.get(
    "DISPLAY"
) else None
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["inputs_figure", "plot_comparison", "plot_result", "trajectory_figure"]

_COLORS = {"IC-TVO": "tab:blue", "NMPC": "tab:orange"}


def _label(result: Any) -> str:
    return str(result.meta.get("controller", "run"))


def trajectory_figure(results: Mapping[str, Any], title: str | None = None) -> Any:
    """Flat-output trajectories with the reference and the moving output constraint (Fig. 2).

    For 2-D flat outputs the plane ``(y_0, y_1)`` is drawn, each constraint's zero level at a few
    times fading with time; otherwise each output against time.
    """
    first = next(iter(results.values()))
    m = first.y.shape[1]
    if m == 2:
        fig, ax = plt.subplots(figsize=(6, 5))
        cf = first.field()
        if cf:
            n_snap = len(cf["times"])
            for s, _ts in enumerate(cf["times"]):
                alpha = 0.15 + 0.85 * (s + 1) / n_snap
                for p in range(cf["values"].shape[1]):
                    ax.contour(
                        cf["xs"],
                        cf["ys"],
                        cf["values"][s, p],
                        levels=[0.0],
                        colors="tab:red",
                        alpha=alpha,
                        linewidths=1.2,
                    )
                    ax.contourf(
                        cf["xs"],
                        cf["ys"],
                        cf["values"][s, p],
                        levels=[0.0, np.inf],
                        colors="tab:red",
                        alpha=0.04,
                    )
            ax.plot(
                [],
                [],
                color="tab:red",
                label=(
                    f"constraint, t = {cf['times'][0]:.1f}..{cf['times'][-1]:.1f} s (darker later)"
                ),
            )
        ref = first.reference
        if ref.size and not np.all(np.isnan(ref)):
            ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.2, label="reference")
        for name, r in results.items():
            ax.plot(r.y[:, 0], r.y[:, 1], color=_COLORS.get(name), lw=1.8, label=name)
            ax.plot(r.y[0, 0], r.y[0, 1], "o", color=_COLORS.get(name, "k"), ms=4)
        labels = first.meta.get("output_names") or ["y0", "y1"]
        ax.set_xlabel(f"{labels[0]} (m)")
        ax.set_ylabel(f"{labels[1]} (m)")
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlim(first.y[:, 0].min() - 0.6, first.y[:, 0].max() + 0.6)
        ax.set_ylim(first.y[:, 1].min() - 0.6, first.y[:, 1].max() + 0.6)
        ax.legend(loc="best", fontsize=8)
    else:
        fig, axes = plt.subplots(m, 1, figsize=(7, 2.2 * m), sharex=True, squeeze=False)
        for j, ax in enumerate(axes[:, 0]):
            ref = first.reference
            if ref.size and not np.all(np.isnan(ref)):
                ax.plot(first.times, ref[:, j], "k--", lw=1.2, label="reference")
            for name, r in results.items():
                ax.plot(r.times, r.y[:, j], color=_COLORS.get(name), label=name)
            ax.set_ylabel(f"y{j}")
            ax.legend(loc="best", fontsize=8)
        axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle(title or "Flat output trajectory")
    fig.tight_layout()
    return fig


def inputs_figure(results: Mapping[str, Any], title: str | None = None) -> Any:
    """Nominal input ``ur``, applied input ``ub``, baseline inputs and the bounds (Fig. 3)."""
    first = next(iter(results.values()))
    m = first.u.shape[1]
    names = first.input_names or [f"u{j}" for j in range(m)]
    fig, axes = plt.subplots(m, 1, figsize=(7, 2.4 * m), sharex=True, squeeze=False)
    for j, ax in enumerate(axes[:, 0]):
        for name, r in results.items():
            color = _COLORS.get(name)
            if not np.all(np.isnan(r.u_nominal[:, j])):
                ax.plot(
                    r.times,
                    r.u_nominal[:, j],
                    color=color,
                    ls=":",
                    lw=1.2,
                    label=f"{name} nominal $u_r$",
                )
            ax.plot(r.times, r.u[:, j], color=color, lw=1.6, label=f"{name} applied")
            for bound in (r.input_lower, r.input_upper):
                if bound.size and not np.all(np.isnan(bound[:, j])):
                    ax.plot(r.times, bound[:, j], color="tab:red", lw=1.0, ls="--")
        ax.plot([], [], color="tab:red", ls="--", label="bounds")
        ax.set_ylabel(names[j])
        ax.legend(loc="best", fontsize=7)
    axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle(title or "Inputs")
    fig.tight_layout()
    return fig


def _save(figs: list[Any], path: str | os.PathLike | None) -> list[Path]:
    if path is None:
        return []
    base = Path(path)
    base.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for fig, suffix in zip(figs, ("trajectory", "inputs"), strict=True):
        target = base.parent / f"{base.name}_{suffix}.png"
        fig.savefig(target, dpi=120)
        out.append(target)
    return out


def plot_result(
    result: Any, path: str | os.PathLike | None = None, *, title: str | None = None
) -> list[Any]:
    """Both figures for one run; saved as ``<path>_trajectory.png`` and ``<path>_inputs.png``."""
    return plot_comparison({_label(result): result}, path, title=title)


def plot_comparison(
    results: Mapping[str, Any], path: str | os.PathLike | None = None, *, title: str | None = None
) -> list[Any]:
    """Both figures with several runs overlaid (e.g. IC-TVO and NMPC on the same scenario)."""
    figs = [trajectory_figure(results, title), inputs_figure(results, title)]
    paths = _save(figs, path)
    for fig, p in zip(figs, paths, strict=False):
        fig.saved_path = p
    return figs
