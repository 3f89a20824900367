"""Tests of :class:`flatctl.Result`: metrics against numpy formulas, truncation, and the atomic
``.npz`` round trip (every array, label and meta entry equal after ``save`` / ``load``; no
temporary file left behind, also when writing fails)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import flatctl as fc
from flatctl.constraints import Box, HalfSpace
from flatctl.engine.result import _ARRAYS
from flatctl.systems import DoubleIntegrator, WheeledMobileRobot

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


@st.composite
def results(draw: Any, n_max: int = 40) -> fc.Result:
    """A Result with random contents of consistent shapes (N samples, m outputs)."""
    n = draw(st.integers(1, n_max))
    m = draw(st.integers(1, 3))
    p = draw(st.integers(0, 3))
    q = draw(st.integers(0, 4))

    def arr(*shape: int, nan: bool = False) -> np.ndarray:
        elements = finite | st.just(np.nan) if nan else finite
        return draw(hnp.arrays(np.float64, shape, elements=elements))

    times = np.cumsum(
        np.r_[0.0, draw(hnp.arrays(np.float64, n - 1, elements=st.floats(1e-3, 1.0)))]
    )
    return fc.Result(
        times=times,
        states=arr(n, 2 * m),
        controller_states=arr(n, m),
        y=arr(n, m),
        reference=arr(n, m),
        u=arr(n, m),
        u_nominal=arr(n, m, nan=True),
        output_constraints=arr(n, p),
        input_constraints=arr(n, q),
        c_output=arr(n),
        c_input=arr(n, nan=True),
        eta=arr(n, 2 * m),
        sigma=arr(n, m),
        input_lower=arr(n, m, nan=True),
        input_upper=arr(n, m, nan=True),
        output_labels=[f"out{i}" for i in range(p)],
        input_labels=[f"in{i}" for i in range(q)],
        state_labels=[f"x{i}" for i in range(2 * m)] + [f"ub{i}" for i in range(m)],
        input_names=[f"u{i}" for i in range(m)],
        meta=draw(
            st.fixed_dictionaries(
                {
                    "system": st.text(max_size=10),
                    "method": st.sampled_from(["cvodes", "rk4"]),
                    "dt": st.floats(1e-4, 1e-1),
                    "wall_s": st.floats(0, 100),
                    "jit": st.booleans(),
                    "note": st.one_of(
                        st.none(), st.integers(-10, 10), st.lists(finite, max_size=3)
                    ),
                }
            )
        ),
        constraint_field=draw(
            st.one_of(
                st.just({}),
                st.builds(
                    lambda xs, ys, ts: {
                        "xs": xs,
                        "ys": ys,
                        "times": ts,
                        "values": np.zeros((ts.size, 1, ys.size, xs.size)),
                    },
                    hnp.arrays(np.float64, 4, elements=finite),
                    hnp.arrays(np.float64, 3, elements=finite),
                    hnp.arrays(np.float64, 2, elements=finite),
                ),
            )
        ),
    )


def assert_same(a: fc.Result, b: fc.Result) -> None:
    for name in _ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and x.dtype == y.dtype, name
        assert np.array_equal(x, y, equal_nan=True), name
    for name in ("output_labels", "input_labels", "state_labels", "input_names", "meta"):
        assert getattr(a, name) == getattr(b, name), name
    assert a.constraint_field.keys() == b.constraint_field.keys()
    for key in a.constraint_field:
        assert np.array_equal(a.constraint_field[key], b.constraint_field[key]), key


# ----------------------------------------------------------------------------- metrics


@given(result=results())
def test_rmse_is_the_root_mean_square_of_the_tracking_error(result: fc.Result) -> None:
    e = result.y - result.reference
    want = np.sqrt(np.mean(np.sum(e**2, axis=1)))
    assert result.rmse() == pytest.approx(want, rel=1e-12, abs=1e-12)
    per_sample = np.sqrt(np.sum(e**2, axis=1))
    assert result.rmse() <= per_sample.max() * (1 + 1e-12) + 1e-12


@given(result=results())
def test_max_violation_is_the_largest_constraint_value(result: fc.Result) -> None:
    values = [a.ravel() for a in (result.output_constraints, result.input_constraints) if a.size]
    want = np.max(np.concatenate(values)) if values else -np.inf
    assert result.max_violation() == want


def test_metrics_without_reference_or_constraints() -> None:
    result = fc.simulate(
        fc.Cascade(DoubleIntegrator(1), [fc.OutputTVO(fc.Tracking([0.5]))]), [0.0, 0.0], 0.2
    )
    assert result.max_violation() == -np.inf
    assert result.rmse() == pytest.approx(np.sqrt(np.mean((result.y[:, 0] - 0.5) ** 2)), rel=1e-12)
    result.reference = np.full_like(result.reference, np.nan)
    assert np.isnan(result.rmse())


@given(result=results(), data=st.data())
def test_truncated_keeps_the_first_samples(result: fc.Result, data: Any) -> None:
    n = data.draw(st.integers(1, result.times.size))
    part = result.truncated(n)
    for name in _ARRAYS:
        assert np.array_equal(getattr(part, name), getattr(result, name)[:n], equal_nan=True)
    assert part.meta == dict(result.meta, partial=True)
    assert "partial" not in result.meta  # the original is untouched


# ----------------------------------------------------------------------------- save / load


@given(result=results())
def test_save_load_round_trips_exactly(tmp_path_factory: Any, result: fc.Result) -> None:
    folder = tmp_path_factory.mktemp("run")
    path = result.save(folder / "run.npz")
    assert path == folder / "run.npz"
    assert sorted(p.name for p in folder.iterdir()) == ["run.npz"]  # no temporary file left
    assert_same(fc.Result.load(path), result)


def test_save_adds_the_suffix_and_creates_folders(tmp_path: Path) -> None:
    result = fc.simulate(
        fc.Cascade(DoubleIntegrator(1), [fc.OutputTVO(fc.Tracking([0.5]))]), [0.0, 0.0], 0.1
    )
    path = result.save(tmp_path / "deep" / "er" / "run")
    assert path == tmp_path / "deep" / "er" / "run.npz" and path.exists()
    assert_same(fc.Result.load(path), result)


@pytest.mark.parametrize("plant", ["double_integrator", "wmr"])
def test_a_simulated_run_round_trips_exactly(tmp_path: Path, plant: str) -> None:
    if plant == "wmr":
        cascade = fc.Cascade(
            WheeledMobileRobot(),
            [
                fc.OutputTVO(
                    fc.Tracking([2.0, 1.0]), [HalfSpace([1.0, 2.0], lambda t: 0.2 * t - 5.0)]
                ),
                fc.InputTVO([Box([-3.0, -3.0], [3.0, 3.0])], gain=20.0),
            ],
        )
        x0 = [0.0, 0.0, 0.3, 1.0]
    else:
        cascade = fc.Cascade(
            DoubleIntegrator(2),
            [
                fc.OutputTVO(fc.Tracking([1.0, -1.0]), [HalfSpace([0.0, 1.0], -1.0)]),
                fc.InputTVO([Box([-5.0, -5.0], [5.0, 5.0])], gain=20.0),
            ],
        )
        x0 = [0.0, 0.0, 0.0, 0.0]
    result = fc.simulate(cascade, x0, 0.3)
    assert result.field()  # 2-D flat output with a constraint: the field is saved too
    path = result.save(tmp_path / "run.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.npz"]
    loaded = fc.Result.load(path)
    assert_same(loaded, result)
    assert loaded.rmse() == result.rmse() and loaded.max_violation() == result.max_violation()


def test_save_is_atomic_when_writing_fails(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A failed write leaves the previous file intact and no temporary file behind."""
    result = fc.simulate(
        fc.Cascade(DoubleIntegrator(1), [fc.OutputTVO(fc.Tracking([0.5]))]), [0.0, 0.0], 0.1
    )
    path = result.save(tmp_path / "run.npz")
    before = path.read_bytes()

    def broken(handle: Any, **payload: Any) -> None:
        handle.write(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken)
    other = result.truncated(3)
    with pytest.raises(OSError, match="disk full"):
        other.save(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.npz"]
    monkeypatch.undo()
    assert_same(fc.Result.load(path), result)


def test_overwrite_replaces_the_file(tmp_path: Path) -> None:
    result = fc.simulate(
        fc.Cascade(DoubleIntegrator(1), [fc.OutputTVO(fc.Tracking([0.5]))]), [0.0, 0.0], 0.1
    )
    path = result.save(tmp_path / "run.npz")
    result.truncated(5).save(path)
    loaded = fc.Result.load(path)
    assert loaded.times.size == 5 and loaded.meta["partial"] is True
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.npz"]


def test_diagnostics_are_evaluated_when_first_read_and_kept() -> None:
    scenario = fc.load_scenario(fc.bundled_scenario("double_integrator"))
    result = fc.simulate(scenario.cascade, scenario.x0, 1.0)
    raw = object.__getattribute__
    assert all(type(raw(result, name)).__name__ == "Deferred" for name in ("eta", "sigma"))
    eta = result.eta  # evaluated now, from the same closed loop as the checks
    assert isinstance(raw(result, "eta"), np.ndarray) and result.eta is eta
    assert eta.shape == (result.times.size, 2 * scenario.system.n_inputs)
    assert np.all(np.isfinite(eta)) and np.all(np.isfinite(result.u_nominal))
    # eta_0 = grad_y F (M6), rebuilt here from the scenario's own cost, constraints and barrier
    layer = scenario.cascade.closed_loop.layers_of(fc.OutputTVO)[0]
    y, t = ca.SX.sym("y", scenario.system.n_inputs), ca.SX.sym("t")
    values = ca.vertcat(*[c(y, t) for c in layer.constraints])
    grad = ca.Function("g", [y, t], [ca.gradient(layer.cost(y, t) + layer.barrier(values, t), y)])
    for i in (0, 500, 1000):
        expected = np.asarray(grad(result.y[i], result.times[i])).reshape(-1)
        np.testing.assert_allclose(eta[i, : y.numel()], expected, rtol=1e-9, atol=1e-9)
