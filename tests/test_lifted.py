"""Numbers lifted out of a closed loop's functions (flatctl/engine/lifted.py) and the opaque
numbers that keep expressions alike (flatctl/model/reference.py: Opaque, BentLineReference).

A lifted function must give the values of the original at any input; expressions that differ
only in opaque numbers, special values (0, 1, -1) included, must lift to the same generated
source; cascades that differ only in such numbers must run on one compiled library and agree
with the virtual machine.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import flatctl as fc
from flatctl.constraints import Box
from flatctl.engine.compiled import find_compiler
from flatctl.engine.lifted import lift, lift_dae, liftable
from flatctl.engine.loop_functions import LoopFunctions, dae_function
from flatctl.errors import ConfigurationError
from flatctl.model.reference import Opaque
from flatctl.systems import DoubleIntegrator

needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
SPECIAL = st.sampled_from([0.0, -0.0, 1.0, -1.0, 2.0, 0.5])
NUMBER = st.one_of(SPECIAL, st.floats(-5.0, 5.0, allow_nan=False))


def _source(f: ca.Function) -> str:
    gen = ca.CodeGenerator("probe.c", {"with_header": False})
    gen.add(f)
    return gen.dump()


@given(st.lists(NUMBER, min_size=4, max_size=4), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0))
def test_a_lifted_function_gives_the_original_values(c, x0, t0) -> None:
    x, t = ca.SX.sym("x", 2), ca.SX.sym("t")
    expr = ca.vertcat(c[0] * x[0] + c[1] * ca.sin(x[1] * t), c[2] - x[0] / (c[3] ** 2 + 1.0))
    f = ca.Function("f", [x, t], [expr, ca.sumsqr(expr) * c[1]])
    assert liftable(f)
    lifted = lift(f)
    args = [np.array([x0, 0.5 * x0 - 1.0]), t0]
    for a, b in zip(f(*args), lifted.function(*args, lifted.constants), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@given(
    st.lists(NUMBER, min_size=2, max_size=2),
    st.lists(NUMBER, min_size=2, max_size=2),
    NUMBER,
    st.lists(NUMBER, min_size=2, max_size=2),
    st.lists(NUMBER, min_size=2, max_size=2),
    NUMBER,
)
def test_expressions_differing_only_in_opaque_numbers_lift_to_one_source(a, b, bend, c, d, bend2):
    if np.allclose(a, b) or np.allclose(c, d):  # a path needs two distinct ends
        return
    t = ca.SX.sym("t")
    functions = []
    for start, goal, w in ((a, b, bend), (c, d, bend2)):
        r = fc.BentLineReference(start, goal, 4.0, w)
        value = r(t)
        rate = ca.jacobian(value, t)
        f = ca.Function("r", [t], [ca.cse(ca.vertcat(value, rate, ca.jacobian(rate, t)))])
        functions.append((r, f))
    lifted = [lift(f) for _, f in functions]
    assert _source(lifted[0].function) == _source(lifted[1].function)
    for (r, f), item in zip(functions, lifted, strict=True):
        for tt in (0.3, 2.0, 3.9):
            np.testing.assert_array_equal(
                np.asarray(f(tt)), np.asarray(item.function(tt, item.constants))
            )
            np.testing.assert_allclose(
                np.asarray(f(tt))[:2].ravel(), r.numeric([tt])[0], rtol=0, atol=1e-12
            )


def test_equal_opaque_numbers_of_two_owners_stay_apart_under_cse() -> None:
    t = ca.SX.sym("t")
    p, q = Opaque([1.0, 2.0]), Opaque([1.0, 3.0])
    merged = ca.cse(ca.vertcat(*p(t), *q(t), *p(t)))
    f = ca.Function("f", [t], [merged])
    assert np.asarray(f(0.7)).ravel().tolist() == [1.0, 2.0, 1.0, 3.0, 1.0, 2.0]
    fmins = sum(f.instruction_id(k) == ca.OP_FMIN for k in range(f.n_instructions()))
    assert fmins == 4  # p's two calls merged, q's 1.0 not merged with p's
    assert Opaque([1.5, -2.0])(0.25) == [1.5, -2.0]


def test_the_lifted_vector_field_and_its_jacobian_match_the_original() -> None:
    cascade = _cascade([0.0, 0.0], [2.0, 0.0])
    ode = dae_function(cascade.closed_loop)
    item = lift_dae(ode)
    (jac,) = item.extra
    X = np.array([0.1, -0.2, 0.3, 0.05, 0.4, -0.1])[: cascade.closed_loop.n_states]
    p = np.r_[0.0, 1.0, item.constants]
    np.testing.assert_array_equal(
        np.asarray(ode(0.4, X, [], [0.0, 1.0], [])[0]),
        np.asarray(item.function(0.4, X, [], p, [])[0]),
    )
    full = ode.jacobian()
    ix = full.index_out("jac_ode_x")
    reference = np.asarray(full(0.4, X, [], [0.0, 1.0], [], 0, 0, 0, 0)[ix])
    mine = np.asarray(jac(0.4, X, [], p, [], 0, 0, 0, 0)[jac.index_out("jac_ode_x")])
    np.testing.assert_allclose(mine, reference, rtol=1e-13, atol=1e-13)
    assert float(ca.DM(jac(0.4, X, [], p, [], 0, 0, 0, 0)[jac.index_out("jac_ode_p")]).nnz()) == 0


def test_a_bent_line_reference_refuses_bad_paths() -> None:
    with pytest.raises(ConfigurationError, match="goal must differ from start"):
        fc.BentLineReference([1.0, 1.0], [1.0, 1.0], 2.0)
    with pytest.raises(ConfigurationError, match="duration must be > 0"):
        fc.BentLineReference([0.0, 0.0], [1.0, 1.0], 0.0)
    with pytest.raises(ConfigurationError, match="start must be 2 finite numbers"):
        fc.BentLineReference([0.0, 0.0, 0.0], [1.0, 1.0], 1.0)


def _cascade(start, goal) -> fc.Cascade:
    return fc.Cascade(
        DoubleIntegrator(dims=2),
        [
            fc.OutputTVO(
                fc.Tracking(fc.BentLineReference(start, goal, 3.0, bend=0.3)), poles=[-3, -3]
            ),
            fc.InputTVO([Box([-8.0, -8.0], [8.0, 8.0])], barrier=fc.LogBarrier(20.0, 0.5)),
        ],
    )


@needs_cc
def test_cascades_differing_only_in_numbers_share_one_library(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("FLATCTL_CACHE_DIR", str(tmp_path))
    along_axis = _cascade([0.0, 0.0], [2.0, 0.0])  # exact zeros and ones in its numbers
    diagonal = _cascade([0.3, -0.2], [1.7, 1.1])
    first = LoopFunctions(along_axis.closed_loop, compiled=True)
    second = LoopFunctions(diagonal.closed_loop, compiled=True)
    assert first.shared and second.shared
    assert first.library.compiled and not second.library.compiled
    assert first.library.path == second.library.path
    for cascade in (along_axis, diagonal):
        x0 = np.zeros(4)
        compiled = fc.simulate(cascade, x0, 1.0, jit=True, method="cvodes")  # as on the VM
        machine = fc.simulate(cascade, x0, 1.0, jit=False)
        for field in ("states", "u", "y", "output_constraints"):
            np.testing.assert_allclose(getattr(compiled, field), getattr(machine, field), atol=1e-9)
        assert compiled.rmse() < 1.0


@needs_cc
@pytest.mark.parametrize("shared", [True, False])
def test_the_signal_grids_equal_the_mapped_signal_functions(shared: bool) -> None:
    """The C loop over the output grid (flatctl/engine/grid.py) evaluates the library's own
    signal functions: the values of CasADi's map of them, to the last bit, on either library."""
    from flatctl.engine.loop_functions import GROUPS

    cascade = _cascade([0.3, -0.2], [1.7, 1.1])
    loop = cascade.closed_loop
    functions = LoopFunctions(loop, compiled=True, shared=shared)
    assert functions.shared is shared and functions.grids is not None
    rng = np.random.default_rng(3)
    n = 7
    states = rng.normal(scale=0.3, size=(n, loop.n_states))
    times = np.linspace(0.0, 2.0, n)
    for group in GROUPS:
        f, offsets = functions.signals[group]
        mapped = np.asarray(f.map(n)(states.T, times.reshape(1, -1))).T
        got = functions.grids[group](states, times)
        assert got.shape == mapped.shape == (n, sum(size for _, size in offsets.values()))
        np.testing.assert_array_equal(got, mapped)
    with pytest.raises(ValueError, match="states of shape"):
        functions.grids["checks"](states[:, :-1], times)
