"""The numeric functions of a closed loop that runs call: on CasADi's virtual machine or compiled.

One :class:`LoopFunctions` per closed loop and path holds the vector field in the integrator's
form with its Jacobian, the stacked signal groups a :class:`~flatctl.engine.result.Result` is
assembled
from and the controller's outputs. The compiled path generates all of them into one C library
(:mod:`flatctl.engine.compiled`: cached on disk under a hash of the source and the flags); the
virtual-machine
path uses the same CasADi Functions as they are, so the two paths evaluate the same operations.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from ..layers.base import CompilableInitializer
from ..model.jit import NumericFunction
from .compiled import Library, compile_functions
from .dopri5 import driver_source
from .grid import GRID_HEADER, Grid, grid_source
from .lifted import bind, lift, lift_dae, liftable, state_jacobian, state_jacobian_function

__all__ = ["GROUPS", "LoopFunctions", "is_diagnostic", "loop_functions", "margin_function"]

GROUPS = ("checks", "diagnostics")


def is_diagnostic(loop: Any, name: str) -> bool:
    """Signals a Result evaluates only when read: the nominal input and the monitors the layers
    reported as diagnostic (:meth:`~flatctl.layers.base.BuildContext.monitor`: the gradient
    stacks, the requested input of an input layer)."""
    return name in loop.diagnostic_names


def dae_function(loop: Any, guarded: bool = True) -> ca.Function:
    """The closed loop in CasADi's integrator form, ``(t, x, z, p, u) -> (ode, alg, quad, zero)``.

    ``x`` is the closed-loop state, ``t`` the integrator's time ``tau`` and ``p = (start, h)``:
    ``ode = h f(x, start + h tau)``. A run over an output grid uses ``h = 1`` (tau is the time
    since ``start``); the sampled-data controller maps ``[t_last, t]`` onto ``tau`` in [0, 1].
    Time enters as the integrator's own time, not as a state with ``tdot = 1``: with time as a
    state, the BDF corrector on this stiff, explicitly time-varying barrier law accepted steps
    that crossed a barrier (measured: an input constraint at +1.4 where the same tolerances keep
    -2.8e-3). ``guarded``: the field is NaN outside the strict sets
    (:meth:`~flatctl.engine.cascade.ClosedLoop.guarded_rhs`).
    """
    nX = loop.n_states
    X, tau, p = ca.SX.sym("x", nX), ca.SX.sym("t"), ca.SX.sym("p", 2)
    start, h = p[0], p[1]
    field = loop.guarded_rhs if guarded else loop.rhs
    ode = h * field(X, start + h * tau)
    empty = ca.SX(0, 1)
    name = "cl_ode" if guarded else "cl_ode_plain"
    return ca.Function(
        name, [tau, X, empty, p, empty], [ode, empty, empty, empty], ca.dyn_in(), ca.dyn_out()
    )


def ode_jacobian(ode: ca.Function) -> ca.Function:
    """``jac_<ode>``: CVODES' Jacobian of the vector field ``ode`` (:func:`dae_function`), the
    block ``d ode / d x`` alone with its common subexpressions shared (the blocks of ``t``,
    ``p`` and ``u``, which CVODES never reads, structurally zero), as the shared library's
    (:func:`flatctl.engine.lifted.lift_dae`)."""
    args = [ca.SX.sym(ode.name_in(i), ode.sparsity_in(i)) for i in range(ode.n_in())]
    outs = ode.call(args)
    jac_x = state_jacobian(ode, args)
    return state_jacobian_function(ode, f"jac_{ode.name()}", args, outs, jac_x)


def signal_stack(loop: Any, group: str) -> tuple[ca.Function, dict[str, tuple[int, int]]]:
    """One ``group`` of signals stacked in one output, ``(X, t) -> stack``, with each signal's
    (offset, size) in the stack.

    ``"checks"``: what the feasibility checks and the tracking metrics need, evaluated for every
    run. ``"diagnostics"``: the nominal input and the layers' gradient stacks, evaluated when a
    Result first reads them (they cost as much again).
    """
    f = loop.signals
    X, t = ca.SX.sym("X", loop.n_states), ca.SX.sym("t")
    outs = dict(zip(f.name_out(), f(X, t), strict=True))
    names = [name for name in outs if (group == "diagnostics") == is_diagnostic(loop, name)]
    stacked = ca.Function(
        f"cl_signals_{group}",
        [X, t],
        [ca.densify(ca.cse(ca.vertcat(*[ca.vec(outs[name]) for name in names])))],
        ["X", "t"],
        ["stack"],
    )
    sizes = [outs[name].numel() for name in names]
    offsets = dict(zip(names, zip(np.cumsum([0, *sizes[:-1]]), sizes, strict=True), strict=True))
    return stacked, {k: (int(a), int(b)) for k, (a, b) in offsets.items()}


def outputs_function(loop: Any) -> ca.Function:
    """``(X, t) -> (u, guards, regular)``: the applied input, the stacked guards and the
    regularity values of the flatness maps (must stay > 0)."""
    X, t = ca.SX.sym("X", loop.n_states), ca.SX.sym("t")
    sig = loop.signals(X, t)
    names = loop.signals.name_out()
    outs = [ca.densify(sig[names.index(k)]) for k in ("u", "guards", "regular")]
    return ca.Function("cl_outputs", [X, t], ca.cse(outs), ["X", "t"], ["u", "guards", "regular"])


def rhs_function(loop: Any) -> ca.Function:
    """``(X, t) -> Xdot``: the plain closed-loop vector field."""
    X, t = ca.SX.sym("X", loop.n_states), ca.SX.sym("t")
    return ca.Function("cl_rhs", [X, t], [loop.rhs(X, t)], ["X", "t"], ["Xdot"])


def rhs_margin_function(loop: Any) -> ca.Function:
    """``(X, t) -> (Xdot, margin)``: the plain field and the largest strict guard (must stay
    < 0; ``-inf`` for a loop without strict guards), with their common subexpressions shared."""
    X, t = ca.SX.sym("X", loop.n_states), ca.SX.sym("t")
    strict = loop.strict_indices()
    if strict:
        guards = loop.signals(X, t)[loop.signals.index_out("guards")]
        margin = ca.mmax(guards[strict])
    else:
        margin = ca.SX(-ca.inf)
    outs = ca.cse([loop.rhs(X, t), margin])
    return ca.Function("cl_rhs_margin", [X, t], outs, ["X", "t"], ["Xdot", "margin"])


def margin_function(loop: Any) -> ca.Function:
    """``(X, t) -> margin``: the largest strict guard alone (must stay < 0; ``-inf`` for a loop
    without strict guards), the test of the guarded field (:func:`dae_function`) without the
    field. The Dormand-Prince driver checks its output samples between step ends with it
    (``cl_margin``, :mod:`flatctl.engine.dopri5`)."""
    X, t = ca.SX.sym("X", loop.n_states), ca.SX.sym("t")
    strict = loop.strict_indices()
    if strict:
        guards = loop.signals(X, t)[loop.signals.index_out("guards")]
        margin = ca.mmax(guards[strict])
    else:
        margin = ca.SX(-ca.inf)
    return ca.Function("cl_margin", [X, t], [ca.cse(margin)], ["X", "t"], ["margin"])


class LoopFunctions:
    """The functions a run of one closed loop calls, on one path.

    Parameters
    ----------
    loop : ClosedLoop
    compiled : bool
        Generate C, compile (:data:`~flatctl.engine.compiled.FLAGS`, cached) and load; else
        CasADi's virtual machine.
    shared : bool
        With ``compiled``: lift the numbers of loops without call nodes into an input, so loops
        that differ only in numbers load one cached library (:mod:`flatctl.engine.lifted`);
        False keeps the loop's own library, which also holds the compiled start. Both hold the
        Dormand-Prince driver.

    Attributes
    ----------
    ode : casadi.Function
        :func:`dae_function` (guarded); compiled together with its Jacobian ``jac_cl_ode``.
    rhs : casadi.Function
        ``(X, t) -> Xdot``, the plain field.
    rhs_margin : casadi.Function
        :func:`rhs_margin_function` (RK4's stages, :func:`flatctl.engine.rk4.rk4_step`).
    outputs : casadi.Function
        :func:`outputs_function`.
    signals : dict
        ``group -> (Function (X, t) -> stack, offsets)`` for :data:`GROUPS`.
    margin : casadi.Function
        :func:`margin_function`.
    library : Library or None
        The compiled library (None on the virtual machine), with the Dormand-Prince driver
        of :mod:`flatctl.engine.dopri5` (in either library).
    constants : dict
        In the shared library, the loop's numbers of the lifted ``"ode"``, ``"margin"`` and
        ``"outputs"`` that the driver passes (empty for the loop's own library).
    ode_lifted, ode_numbers : casadi.Function and numpy.ndarray, or None
        The shared library's lifted vector field (its Jacobian beside it) and this loop's
        numbers, which follow ``(start, h)`` in its ``p``: what CVODES integrates on the shared
        library (:meth:`ode_call`); None otherwise.
    grids : dict or None
        ``group -> Grid``: each signal stack over a run's output grid in one C call
        (:mod:`flatctl.engine.grid`); None on the virtual machine.
    """

    def __init__(self, loop: Any, compiled: bool, shared: bool = True) -> None:
        self.compiled = compiled
        ode = dae_function(loop)
        stacks = {group: signal_stack(loop, group) for group in GROUPS}
        functions = [ode, rhs_function(loop), rhs_margin_function(loop), outputs_function(loop)]
        functions += [f for f, _ in stacks.values()] + [margin_function(loop)]
        self.library: Library | None = None
        self.shared = False
        self.constants: dict[str, np.ndarray] = {}
        self.grids: dict[str, Grid] | None = None
        self.ode_lifted: ca.Function | None = None
        self.ode_numbers: np.ndarray | None = None
        if compiled and shared and all(liftable(f) for f in functions):
            # Numbers lifted into an input: loops that differ only in numbers share one library.
            # The layers' start stays on the virtual machine here (its numbers are the loop's).
            loaded = self._shared(functions)
        elif compiled:
            # The layers' start in the same library: the functions of their inputs at the start
            # (swapped into the loop's initializers) and the compilable initializers' own (the
            # input layer's clip and damped Newton), renamed after their layer's place so that
            # two layers never collide.
            starts = {}
            inputs = [f.f for _, f, _, _ in loop.initializers]  # each layer's start inputs
            for k, (*_, initial) in enumerate(loop.initializers):
                if isinstance(initial, CompilableInitializer):
                    starts[k] = {
                        f.name(): _renamed(f, f"{f.name()}_{k}") for f in initial.functions()
                    }
            own = [f for named in starts.values() for f in named.values()]
            # The Dormand-Prince driver (method="dopri5") is C of its own that calls cl_ode,
            # cl_margin (at its output samples between step ends) and cl_outputs.
            self.library = compile_functions(
                [*functions, ode_jacobian(ode), *inputs, *own],
                "flatctl_loop",
                extra_source=driver_source() + _grid_sources(stacks, lifted=False),
            )
            self.grids = {
                group: Grid(self.library, f.name(), f.nnz_in(0), f.nnz_out(0))
                for group, (f, _) in stacks.items()
            }
            loaded = {f.name(): self.library[f.name()] for f in functions}
            for k, (owner, f, where, initial) in enumerate(loop.initializers):
                compiled_f = NumericFunction(self.library[f.f.name()])
                loop.initializers[k] = (owner, compiled_f, where, initial)
            for k, named in starts.items():
                loop.initializers[k][3].load(
                    {name: self.library[f.name()] for name, f in named.items()}
                )
        else:
            loaded = {f.name(): f for f in functions}
        self.ode = loaded["cl_ode"]
        self.rhs = loaded["cl_rhs"]
        self.rhs_margin = loaded["cl_rhs_margin"]
        self.outputs = loaded["cl_outputs"]
        self.margin = loaded["cl_margin"]
        self.signals = {
            group: (loaded[f.name()], offsets) for group, (f, offsets) in stacks.items()
        }

    def ode_call(self) -> tuple[ca.Function, np.ndarray]:
        """The vector field CVODES integrates and the numbers that follow ``(start, h)`` in its
        ``p``: the lifted field and this loop's numbers on the shared library (the same values
        as :attr:`ode`, without its wrapper), else :attr:`ode` and none."""
        if self.ode_lifted is not None and self.ode_numbers is not None:
            return self.ode_lifted, self.ode_numbers
        return self.ode, np.zeros(0)

    def _shared(self, functions: list[ca.Function]) -> dict[str, ca.Function]:
        """Compile the functions with their numbers lifted into an input
        (:mod:`flatctl.engine.lifted`), so every loop with the same operations loads the same
        cached library, and bind each to this loop's numbers."""
        ode, rest = functions[0], functions[1:]
        lifts = [lift_dae(ode), *[lift(f) for f in rest]]
        extra = [g for item in lifts for g in item.extra]
        stacks = {f.name(): item for f, item in zip(functions, lifts, strict=True)}
        grids = {group: stacks[f"cl_signals_{group}"] for group in GROUPS}
        # The Dormand-Prince driver calls the lifted field, margin and outputs with the numbers
        # of this loop (self.constants), so it needs no library of its own either.
        self.library = compile_functions(
            [item.function for item in lifts] + extra,
            "flatctl_loop_shared",
            extra_source=driver_source(lifted=True)
            + _grid_sources(
                {group: (item.function, None) for group, item in grids.items()}, lifted=True
            ),
        )
        self.shared = True
        self.constants = {
            "ode": stacks["cl_ode"].constants,
            "margin": stacks["cl_margin"].constants,
            "outputs": stacks["cl_outputs"].constants,
        }
        # CVODES integrates the lifted field itself, its numbers after (start, h) in p: no
        # bound wrapper (a virtual-machine call and a copy of the numbers) per evaluation
        self.ode_lifted = self.library[lifts[0].function.name()]
        self.ode_numbers = lifts[0].constants
        self.grids = {
            group: Grid(
                self.library,
                item.function.name(),
                item.function.nnz_in(0),
                item.function.nnz_out(0),
                item.constants,
            )
            for group, item in grids.items()
        }
        return {
            f.name(): bind(f, self.library[item.function.name()], item.constants, dae=f is ode)
            for f, item in zip(functions, lifts, strict=True)
        }


def _grid_sources(stacks: dict[str, tuple[ca.Function, Any]], lifted: bool) -> str:
    """C of the grid drivers of the signal stacks (:mod:`flatctl.engine.grid`)."""
    return GRID_HEADER + "".join(grid_source(f, lifted) for f, _ in stacks.values())


def _renamed(f: ca.Function, name: str) -> ca.Function:
    """``f`` under another name (a call of it), for one library of distinct names."""
    args = [ca.MX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    return ca.Function(name, args, f.call(args), f.name_in(), f.name_out())


def loop_functions(loop: Any, compiled: bool, shared: bool = True) -> LoopFunctions:
    """The :class:`LoopFunctions` of ``loop`` on one path, built once per loop (kept in its
    ``cache``, so a rebuilt loop gets new ones). ``shared=False`` keeps the loop's own library
    (the compiled start is in it), never the shared one."""
    key = ("loop_functions", bool(compiled), bool(shared))
    if key not in loop.cache:
        loop.cache[key] = LoopFunctions(loop, bool(compiled), bool(shared))
    return loop.cache[key]
