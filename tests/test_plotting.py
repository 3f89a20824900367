"""Figures fit any robot: names and units come from the plug-in, every run gets time series, the
planar path only where the plug-in says its outputs are a planar position, and a spike of the
nominal input does not squash the bounds band."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pytest
from closed_forms import TwoJointArm
from hypothesis import given, settings
from hypothesis import strategies as st

import flatctl as fc
from flatctl.constraints import Box, HalfSpace
from flatctl.plotting import (
    EQUAL_ASPECT_MAX_RATIO,
    inputs_figure,
    trajectory_figure,
    trajectory_layout,
)


@pytest.fixture(scope="module")
def arm_result() -> fc.Result:
    arm = TwoJointArm()
    ref = fc.SplineReference(
        [0.0, 0.5, 1.0, 1.5], [(0.0, 0.0), (0.6, -0.4), (1.0, -0.6), (1.1, -0.5)]
    )
    joint_limits = Box(lower=[-1.0, -0.55], upper=[0.9, 1.0])  # rad; the reference leaves both
    torque = Box(lower=[-2.0, -1.0], upper=[2.0, 1.0])  # N m
    cascade = fc.Cascade(
        arm,
        [
            fc.OutputTVO(
                fc.Tracking(ref), [joint_limits], barrier=fc.LogBarrier(5.0, 1.0), poles=[-5, -5]
            ),
            fc.InputTVO([torque], barrier=fc.LogBarrier(20.0, 0.5), gain=40.0),
        ],
    )
    return fc.simulate(cascade, [0.0, 0.0, 0.0, 0.0], 1.5)


def _labels(fig: Any) -> tuple[list[str], list[str]]:
    axes = fig.axes
    return [ax.get_ylabel() for ax in axes], [ax.get_xlabel() for ax in axes]


def test_an_arms_figures_are_in_rad_against_time(arm_result: fc.Result, tmp_path: Path) -> None:
    figs = arm_result.plot(tmp_path / "arm", title="arm")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arm_inputs.png", "arm_outputs.png"]
    outputs, inputs = figs  # no planar-path figure: joint angles are not a position
    ylabels, xlabels = _labels(outputs)
    assert ylabels[:2] == ["q1 (rad)", "q2 (rad)"]
    assert "output constraint" in ylabels[2]  # the joint limits' values over time
    assert xlabels[-1] == "t (s)"
    ylabels, xlabels = _labels(inputs)
    assert ylabels == ["tau1 (N m)", "tau2 (N m)"] and xlabels[-1] == "t (s)"
    # the joint limits are drawn as per-axis bounds on the output panels
    for ax, (lo, hi) in zip(outputs.axes[:2], [(-1.0, 0.9), (-0.55, 1.0)], strict=True):
        flat = [np.unique(line.get_ydata()) for line in ax.get_lines()]
        constant = {float(v[0]) for v in flat if v.size == 1}
        assert {lo, hi} <= constant
    for fig in figs:
        plt.close(fig)
    assert arm_result.summary()["rmse_units"] == "rad"


def test_labels_and_units_survive_save_and_load(arm_result: fc.Result, tmp_path: Path) -> None:
    loaded = fc.Result.load(arm_result.save(tmp_path / "arm.npz"))
    for name in ("output_names", "output_units", "input_names", "input_units", "planar_position"):
        assert getattr(loaded, name) == getattr(arm_result, name), name
    assert loaded.output_units == ["rad", "rad"] and loaded.planar_position is False
    np.testing.assert_array_equal(loaded.output_upper, arm_result.output_upper)


def test_planar_plugins_get_the_path_figure_too() -> None:
    from flatctl.systems import DoubleIntegrator

    assert DoubleIntegrator(dims=2).planar_position and not DoubleIntegrator(dims=3).planar_position
    plant = DoubleIntegrator(dims=2)
    cascade = fc.Cascade(plant, [fc.OutputTVO(fc.Tracking(fc.ConstantReference([0.3, 0.1])))])
    figs = fc.simulate(cascade, [0.0, 0.0, 0.0, 0.0], 0.2).plot()
    assert len(figs) == 3 and figs[0].axes[0].get_xlabel() == "p0 (m)"
    for fig in figs:
        plt.close(fig)


def test_a_nominal_spike_does_not_squash_the_bounds_band(arm_result: fc.Result) -> None:
    n = arm_result.times.size
    spiky = arm_result.truncated(n)
    nominal = np.array(arm_result.u_nominal, copy=True)
    nominal[n // 2, 0] = 400.0  # a spike 200x the torque bound
    spiky.u_nominal = nominal
    fig = inputs_figure({"IC-TVO": spiky})
    low, high = fig.axes[0].get_ylim()
    assert -2.5 < low < -2.0 and 2.0 < high < 2.5  # the bounds +- a margin, not the spike
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert "400" in texts  # the clipped peak is marked with its value
    plt.close(fig)


def test_plugin_units_are_checked() -> None:
    class Bad(TwoJointArm):
        output_units = ("rad",)

    with pytest.raises(fc.ConfigurationError, match="output_units must be 2 strings"):
        Bad()

    class NotPlanar(TwoJointArm):
        planar_position = True
        inputs = ("tau1",)
        states = ("q1", "q1d")
        outputs = ("q1",)
        output_units = ("rad",)
        input_units = ("N m",)

    with pytest.raises(fc.ConfigurationError, match="planar_position"):
        NotPlanar()


@settings(max_examples=60, deadline=None)
@given(
    corner=st.tuples(st.floats(-100, 100), st.floats(-100, 100)),
    size=st.tuples(*[st.one_of(st.just(0.0), st.floats(1e-3, 200.0))] * 2),
)
def test_the_trajectory_window_holds_the_path_at_equal_scale_unless_it_is_long_and_thin(
    corner: tuple[float, float], size: tuple[float, float]
) -> None:
    lo = np.array(corner)
    hi = lo + np.array(size)
    layout = trajectory_layout(lo, hi)
    (x0, x1), (y0, y1) = layout["xlim"], layout["ylim"]
    assert x0 < lo[0] <= hi[0] < x1 and y0 < lo[1] <= hi[1] < y1
    longest = max(size)
    thin = longest > 0 and longest > EQUAL_ASPECT_MAX_RATIO * max(min(size), 1e-3 * longest)
    assert layout["equal"] is (not thin)
    assert layout["stretch"] == 1.0 if layout["equal"] else layout["stretch"] >= 1.0
    width, height = layout["figsize"]
    assert 2.0 < width <= 9.0 and 2.0 < height <= 9.0


def test_a_50_m_by_3_5_m_path_fills_its_figure_and_the_legend_stays_off_it() -> None:
    """The figure an issue reported as mostly white space, with its legend over the path."""
    from flatctl.systems import DoubleIntegrator

    ref = fc.SplineReference(
        [0.0, 2.5, 5.0, 7.5, 10.0], [(0.0, 0.0), (12.5, 1.0), (25.0, 1.5), (37.5, 2.5), (50.0, 3.5)]
    )
    wall = HalfSpace(normal=[0.0, 1.0], offset=-3.8)  # p_y <= 3.8 m
    cascade = fc.Cascade(DoubleIntegrator(dims=2), [fc.OutputTVO(fc.Tracking(ref), [wall])])
    run = fc.simulate(cascade, [0.0, 0.0, 5.0, 0.0], 10.0)
    np.testing.assert_allclose(np.ptp(run.reference, axis=0), [50.0, 3.5], atol=0.05)
    fig = trajectory_figure({"IC-TVO": run})
    fig.canvas.draw()
    ax = fig.axes[0]
    path = ax.transData.transform(run.y)
    extent = np.ptp(path, axis=0)
    assert extent[0] > 0.6 * fig.bbox.width and extent[1] > 0.3 * fig.bbox.height
    assert extent[0] * extent[1] > 0.25 * fig.bbox.width * fig.bbox.height
    legend = fig.legends[0].get_window_extent()
    assert not legend.overlaps(ax.get_window_extent())
    assert "not to scale" in fig._suptitle.get_text()
    plt.close(fig)
