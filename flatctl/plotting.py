"""Figures of runs, for any robot: names and units come from the plug-in through the Result.

- :func:`outputs_figure`: each flat output against time with its reference and its per-axis
  bounds, and the output-constraint values over time (must stay below 0).
- :func:`inputs_figure`: each input against time, applied and nominal, with its bounds (the
  paper's Fig. 3). The y-range fits the bounds and the applied input, so a spike of the nominal
  input does not squash the bounds band; where the nominal input leaves the range, its peak is
  marked at the edge with its value. Each applied input's legend entry gives its largest rate
  ``max |du/dt|`` (between samples) and, when the input layer keeps a rate limit, the limit.
- :func:`trajectory_figure`: the path in the plane with the reference and the moving output
  constraint (the paper's Fig. 2), only for plug-ins whose flat output is a planar position.

Takes :class:`~flatctl.engine.result.Result` objects (arrays only); imported lazily by
``Result.plot``.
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

__all__ = [
    "inputs_figure",
    "is_planar",
    "outputs_figure",
    "plot_comparison",
    "plot_result",
    "trajectory_figure",
    "trajectory_layout",
]

_COLORS = {"IC-TVO": "tab:blue", "NMPC": "tab:orange"}
_MAX_CONSTRAINT_LINES = 6  # beyond this, the largest constraint value is drawn instead


def _label(result: Any) -> str:
    return str(result.meta.get("controller", "run"))


def _axis_label(name: str, unit: str) -> str:
    return f"{name} ({unit})" if unit else name


def _names(result: Any, kind: str, m: int) -> tuple[list[str], list[str]]:
    """Names and units of the outputs (``kind = "output"``) or inputs of a result."""
    names = list(getattr(result, f"{kind}_names", []) or [])
    if kind == "output" and not names:
        names = list(result.meta.get("output_names") or [])
    if len(names) != m:
        names = [f"{'y' if kind == 'output' else 'u'}{j}" for j in range(m)]
    units = list(getattr(result, f"{kind}_units", []) or [])
    if len(units) != m:
        units = [""] * m
    return names, units


def _has(array: Any, j: int | None = None) -> bool:
    a = np.asarray(array)
    if a.size == 0:
        return False
    if j is not None:
        a = a[:, j]
    return bool(np.any(np.isfinite(a)))


def is_planar(results: Mapping[str, Any]) -> bool:
    """Whether the runs' plug-in says its flat output is a position in a plane (``m = 2``)."""
    first = next(iter(results.values()))
    return bool(getattr(first, "planar_position", False)) and first.y.shape[1] == 2


#: Largest ratio of the path's bounding-box sides drawn at equal scale; a longer, thinner path is
#: drawn with each axis fitted to its own span (and says so), so it does not shrink to a line.
EQUAL_ASPECT_MAX_RATIO = 4.0


def _path_box(results: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners of every run's path and the reference (finite samples)."""
    first = next(iter(results.values()))
    parts = [np.asarray(r.y, float)[:, :2] for r in results.values()]
    if _has(first.reference):
        parts.append(np.asarray(first.reference, float)[:, :2])
    points = np.concatenate(parts)
    points = points[np.all(np.isfinite(points), axis=1)]
    if points.size == 0:
        return np.zeros(2), np.ones(2)
    return points.min(axis=0), points.max(axis=0)


def trajectory_layout(lo: np.ndarray, hi: np.ndarray) -> dict[str, Any]:
    """Axis limits, aspect and figure size that fit a path with bounding box ``[lo, hi]``.

    Parameters
    ----------
    lo, hi : ndarray, shape (2,)
        Corners of the path's bounding box (plug-in units).

    Returns
    -------
    dict
        ``xlim``, ``ylim`` (padded by 6 % of the longer side at equal scale, of each side
        otherwise), ``equal`` (whether both axes share one scale: when the longer side is at most
        :data:`EQUAL_ASPECT_MAX_RATIO` times the shorter), ``stretch`` (how much the shorter axis
        is stretched when not equal, else 1) and ``figsize`` (inches).
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    span = np.maximum(hi - lo, 0.0)
    if not span.max() > 1e-9 * (1.0 + float(np.abs(lo).max())):
        span = np.ones(2)  # a single point (to rounding): a unit window around it
    longest = float(span.max())
    span = np.maximum(span, 1e-3 * longest)
    equal = longest / float(span.min()) <= EQUAL_ASPECT_MAX_RATIO
    if equal:
        box = span + 2 * 0.06 * longest
        shape = box[0] / box[1]  # width / height of the plot area
        stretch = 1.0
    else:
        box = span * 1.12
        shape = 2.6 if span[0] >= span[1] else 1 / 2.6
        data_shape = box[0] / box[1]
        stretch = float(max(data_shape / shape, shape / data_shape))
    # a plot area of about 7 in (wide) or 6 in (tall) on its longer side, margins for the labels,
    # the title and the legend below
    if shape >= 1:
        size = (7.0 + 1.0, max(2.0, 7.0 / shape) + 1.8)
    else:
        size = (max(2.4, 6.0 * shape) + 1.0, 6.0 + 1.8)
    center = (lo + hi) / 2
    return {
        "xlim": (float(center[0] - box[0] / 2), float(center[0] + box[0] / 2)),
        "ylim": (float(center[1] - box[1] / 2), float(center[1] + box[1] / 2)),
        "equal": bool(equal),
        "stretch": stretch,
        "figsize": (float(size[0]), float(size[1])),
    }


def trajectory_figure(results: Mapping[str, Any], title: str | None = None) -> Any:
    """The path in the plane ``(y_0, y_1)`` with the reference and the moving output
    constraints, each constraint's zero level at a few times fading with time (Fig. 2).

    For a plug-in whose flat output is a planar position (:func:`is_planar`); axes in the
    plug-in's units. The window fits the paths and the reference (:func:`trajectory_layout`):
    at equal scale unless the path is more than :data:`EQUAL_ASPECT_MAX_RATIO` times longer
    than wide, when each axis gets its own scale and the title says by how much the narrow one
    is stretched. The legend is below the axes, off the path.
    """
    first = next(iter(results.values()))
    names, units = _names(first, "output", first.y.shape[1])
    layout = trajectory_layout(*_path_box(results))
    fig, ax = plt.subplots(figsize=layout["figsize"], layout="constrained")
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
            label=f"constraint, t = {cf['times'][0]:.1f}..{cf['times'][-1]:.1f} s (darker later)",
        )
    ref = first.reference
    if _has(ref):
        ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.2, label="reference")
    for name, r in results.items():
        ax.plot(r.y[:, 0], r.y[:, 1], color=_COLORS.get(name), lw=1.8, label=name)
        ax.plot(r.y[0, 0], r.y[0, 1], "o", color=_COLORS.get(name, "k"), ms=4)
    ax.set_xlabel(_axis_label(names[0], units[0]))
    ax.set_ylabel(_axis_label(names[1], units[1]))
    ax.set_xlim(*layout["xlim"])
    ax.set_ylim(*layout["ylim"])
    if layout["equal"]:
        ax.set_aspect("equal", adjustable="box")
    ax.grid(True, lw=0.4, alpha=0.4)
    handles, _ = ax.get_legend_handles_labels()
    fig.legend(loc="outside lower center", ncol=min(3, max(1, len(handles))), fontsize=8)
    heading = title or "Flat output trajectory"
    if not layout["equal"]:
        narrow = names[1] if np.ptp(ax.get_ylim()) < np.ptp(ax.get_xlim()) else names[0]
        heading += f"\n(not to scale: {narrow} stretched {layout['stretch']:.1f}×)"
    fig.suptitle(heading)
    return fig


def _constraint_panel(ax: Any, results: Mapping[str, Any]) -> None:
    """Output-constraint values over time with the boundary 0."""
    for name, r in results.items():
        values = np.asarray(r.output_constraints)
        if values.size == 0:
            continue
        color = _COLORS.get(name)
        labels = list(r.output_labels) or [f"f{p}" for p in range(values.shape[1])]
        if values.shape[1] > _MAX_CONSTRAINT_LINES:
            ax.plot(
                r.times,
                values.max(axis=1),
                color=color,
                label=f"{name}: largest of {values.shape[1]}",
            )
            continue
        styles = ("-", "--", "-.", ":")
        for p in range(values.shape[1]):
            ax.plot(
                r.times,
                values[:, p],
                color=color,
                ls=styles[p % len(styles)],
                lw=1.3,
                label=f"{name}: {labels[p]}",
            )
    ax.axhline(0.0, color="tab:red", lw=1.0, ls="--", label="boundary (must stay < 0)")
    ax.set_ylabel("output constraint\nvalues f(y, t)")
    ax.legend(loc="best", fontsize=7)


def outputs_figure(results: Mapping[str, Any], title: str | None = None) -> Any:
    """Each flat output against time: runs, reference, per-axis bounds (box constraints on the
    output); below, the output-constraint values over time, which must stay below 0 (a
    half-space, a ball: any constraint). Labels and units from the plug-in."""
    first = next(iter(results.values()))
    m = first.y.shape[1]
    names, units = _names(first, "output", m)
    panel = any(np.asarray(r.output_constraints).size for r in results.values())
    rows = m + int(panel)
    fig, axes = plt.subplots(rows, 1, figsize=(7, 2.1 * rows + 0.6), sharex=True, squeeze=False)
    for j in range(m):
        ax = axes[j, 0]
        if _has(first.reference, j):
            ax.plot(first.times, first.reference[:, j], "k--", lw=1.2, label="reference")
        for name, r in results.items():
            ax.plot(r.times, r.y[:, j], color=_COLORS.get(name), lw=1.6, label=name)
        bounded = next(
            (
                r
                for r in results.values()
                if _has(getattr(r, "output_lower", []), j)
                or _has(getattr(r, "output_upper", []), j)
            ),
            None,
        )
        if bounded is not None:
            for bound in (bounded.output_lower, bounded.output_upper):
                ax.plot(bounded.times, bound[:, j], color="tab:red", lw=1.0, ls="--")
            ax.plot([], [], color="tab:red", ls="--", label="bounds")
        ax.set_ylabel(_axis_label(names[j], units[j]))
        ax.legend(loc="best", fontsize=7)
    if panel:
        _constraint_panel(axes[m, 0], results)
    axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle(title or "Flat outputs")
    fig.tight_layout()
    return fig


def _input_range(results: Mapping[str, Any], j: int) -> tuple[float, float] | None:
    """The y-range of input ``j``: the bounds and the applied inputs, with a margin."""
    values = []
    for r in results.values():
        values.append(np.asarray(r.u)[:, j])
        for bound in (r.input_lower, r.input_upper):
            if _has(bound, j):
                values.append(np.asarray(bound)[:, j])
    finite = np.concatenate(values) if values else np.zeros(0)
    finite = finite[np.isfinite(finite)]
    if finite.size == 0:
        return None
    lo, hi = float(finite.min()), float(finite.max())
    margin = 0.08 * (hi - lo) if hi > lo else 0.1 * max(1.0, abs(hi))
    return lo - margin, hi + margin


def _mark_clipped(ax: Any, times: np.ndarray, values: np.ndarray, span: tuple, color: Any) -> bool:
    """Mark where ``values`` leave ``span``: a triangle at the edge at each side's peak, with
    the peak value. Returns whether anything was clipped."""
    lo, hi = span
    clipped = False
    with np.errstate(invalid="ignore"):
        for side, outside, edge, marker in (
            ("above", values > hi, hi, "^"),
            ("below", values < lo, lo, "v"),
        ):
            if not np.any(outside):
                continue
            clipped = True
            i = int(np.nanargmax(values)) if side == "above" else int(np.nanargmin(values))
            ax.plot(times[i], edge, marker=marker, color=color, ms=7, clip_on=False, ls="none")
            ax.annotate(
                f"{values[i]:.3g}",
                (times[i], edge),
                textcoords="offset points",
                xytext=(6, -10 if side == "above" else 4),
                fontsize=7,
                color=color,
            )
    return clipped


def _rate_note(r: Any, j: int, unit: str) -> str:
    """``max |du/dt|`` of input ``j`` between samples, and the input layer's rate limit if any."""
    times, u = np.asarray(r.times, float), np.asarray(r.u, float)[:, j]
    if times.size < 2:
        return ""
    with np.errstate(invalid="ignore", divide="ignore"):
        rates = np.abs(np.diff(u) / np.diff(times))
    rates = rates[np.isfinite(rates)]
    if not rates.size:
        return ""
    per_s = f" ({unit})/s" if unit else "/s"
    note = f"max |du/dt| {rates.max():.3g}{per_s}"
    signals = getattr(r, "signals", None) or {}
    keys = [k for k in signals if k.endswith(".rate_limit")]
    if keys:
        limit = np.asarray(signals[keys[-1]], float)
        if limit.ndim == 2 and limit.shape[1] > j:
            note += f", limit {np.nanmin(limit[:, j]):.3g}"
    return f" ({note})"


def inputs_figure(results: Mapping[str, Any], title: str | None = None) -> Any:
    """Nominal input ``ur``, applied input ``ub``, baseline inputs and the bounds, against time
    (Fig. 3); units from the plug-in. The y-range fits the bounds and the applied inputs; a
    nominal input beyond it is clipped and its peak marked (triangle and value). The legend gives
    each applied input's largest rate between samples (and the input layer's rate limit)."""
    first = next(iter(results.values()))
    m = first.u.shape[1]
    names, units = _names(first, "input", m)
    fig, axes = plt.subplots(m, 1, figsize=(7, 2.4 * m + 0.6), sharex=True, squeeze=False)
    for j, ax in enumerate(axes[:, 0]):
        span = _input_range(results, j)
        clipped = False
        for name, r in results.items():
            color = _COLORS.get(name)
            nominal = np.asarray(r.u_nominal)[:, j]
            if np.any(np.isfinite(nominal)):
                ax.plot(
                    r.times, nominal, color=color, ls=":", lw=1.2, label=f"{name} nominal $u_r$"
                )
                if span is not None:
                    clipped |= _mark_clipped(ax, r.times, nominal, span, color)
            note = _rate_note(r, j, units[j])
            ax.plot(r.times, r.u[:, j], color=color, lw=1.6, label=f"{name} applied{note}")
            for bound in (r.input_lower, r.input_upper):
                if _has(bound, j):
                    ax.plot(r.times, bound[:, j], color="tab:red", lw=1.0, ls="--")
        ax.plot([], [], color="tab:red", ls="--", label="bounds")
        if clipped:
            ax.plot([], [], "k^", ms=5, ls="none", label="nominal beyond the axis (peak)")
        if span is not None:
            ax.set_ylim(*span)
        ax.set_ylabel(_axis_label(names[j], units[j]))
        ax.legend(loc="best", fontsize=7)
    axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle(title or "Inputs")
    fig.tight_layout()
    return fig


def _save(figs: list[tuple[str, Any]], path: str | os.PathLike | None) -> None:
    if path is None:
        return
    base = Path(path)
    base.parent.mkdir(parents=True, exist_ok=True)
    for suffix, fig in figs:
        target = base.parent / f"{base.name}_{suffix}.png"
        fig.savefig(target, dpi=120)
        fig.saved_path = target


def plot_result(
    result: Any, path: str | os.PathLike | None = None, *, title: str | None = None
) -> list[Any]:
    """The figures of one run (see :func:`plot_comparison`)."""
    return plot_comparison({_label(result): result}, path, title=title)


def plot_comparison(
    results: Mapping[str, Any], path: str | os.PathLike | None = None, *, title: str | None = None
) -> list[Any]:
    """The figures with several runs overlaid (e.g. IC-TVO and NMPC on the same scenario).

    Parameters
    ----------
    results : mapping of str to Result
        Runs by name (``"IC-TVO"``, ``"NMPC"`` get fixed colours).
    path : str or PathLike, optional
        Base path: writes ``<path>_trajectory.png`` (planar positions only, :func:`is_planar`),
        ``<path>_outputs.png`` and ``<path>_inputs.png``; each figure's file is its
        ``saved_path``.
    title : str, optional
        Figure title.

    Returns
    -------
    list of matplotlib.figure.Figure
        In the order trajectory (if drawn), outputs, inputs.
    """
    figs: list[tuple[str, Any]] = []
    if is_planar(results):
        figs.append(("trajectory", trajectory_figure(results, title)))
    figs.append(("outputs", outputs_figure(results, title)))
    figs.append(("inputs", inputs_figure(results, title)))
    _save(figs, path)
    return [fig for _, fig in figs]
