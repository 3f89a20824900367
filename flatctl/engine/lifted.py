"""The numbers of a closed loop's functions lifted out into an input, so that closed loops which
differ only in their numbers (the robots of a fleet: other references, other obstacles' paths)
share one compiled library.

:func:`lift` rebuilds an SX Function instruction by instruction with every numeric constant read
from a parameter vector instead of written into the code; the generated C then no longer holds
the numbers, so two closed loops with the same operations produce the same source, hence the same
hash and the same cached library (:mod:`flatctl.engine.compiled`): one compile serves all of
them. :func:`bind` makes a Function of the original signature that calls the lifted one with its
own numbers. Operations CasADi simplified away at build time because of a value (a product with
an exact zero, a sum with 0, ``2 x`` as a doubling) stay simplified, so loops whose numbers
differ in such values get libraries of their own: the hash of the source decides, never a guess.
Numbers that differ from loop to loop should enter as :class:`flatctl.model.reference.Opaque`
nodes, which no simplification touches (:class:`~flatctl.BentLineReference` does).

The lifted functions evaluate the original's operations on the same values, so their results
are the original's to the last bit; only the C compiler sees loads where it saw literals.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

__all__ = [
    "Lifted",
    "bind",
    "lift",
    "lift_dae",
    "liftable",
    "state_jacobian",
    "state_jacobian_function",
]


class Lifted:
    """A Function with its numbers as an input, and those numbers.

    Attributes
    ----------
    function : casadi.Function
        The lifted SX Function: the original inputs, then ``c`` (or, for :func:`lift_dae`, the
        numbers appended to the parameter input ``p``).
    constants : numpy.ndarray, shape (n_c,)
        The numbers of the original, in the order of ``c``.
    extra : list of casadi.Function
        Functions compiled with it (the lifted vector field's Jacobian).
    """

    def __init__(
        self, function: ca.Function, constants: np.ndarray, extra: Sequence[ca.Function] = ()
    ) -> None:
        self.function, self.constants, self.extra = function, constants, list(extra)


def _rebuild(f: ca.Function, inputs: list[Any]) -> tuple[list[Any], list[Any], list[float]]:
    """The outputs of SX Function ``f`` rebuilt on ``inputs`` (one list of scalar SX per input,
    its nonzeros), every use of a constant a new symbol; those symbols and their values.

    A new symbol per use, not per constant: CasADi shares one node between equal constants, so
    two loops whose numbers coincide differently would otherwise differ in structure."""
    work: list[Any] = [None] * f.sz_w()
    number = [False] * f.sz_w()
    outs: list[list[Any]] = [[ca.SX(0)] * f.nnz_out(j) for j in range(f.n_out())]
    symbols: list[Any] = []
    values: list[float] = []

    def read(j: int) -> Any:
        if not number[j]:
            return work[j]
        symbols.append(ca.SX.sym(f"c{len(symbols)}"))
        values.append(work[j])
        return symbols[-1]

    unary, binary = ca.SX.unary, ca.SX.binary
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        o = f.instruction_output(k)
        i = f.instruction_input(k)
        if op == ca.OP_CONST:
            work[o[0]], number[o[0]] = float(f.instruction_constant(k)), True
            continue
        if op == ca.OP_INPUT:
            value = inputs[i[0]][i[1]]
        elif op == ca.OP_OUTPUT:
            outs[o[0]][o[1]] = read(i[0])
            continue
        elif len(i) == 1:
            value = unary(op, read(i[0]))
        else:
            value = binary(op, read(i[0]), read(i[1]))
        work[o[0]], number[o[0]] = value, False
    results = [
        ca.SX(f.sparsity_out(j), ca.vertcat(*outs[j])) if outs[j] else ca.SX(f.sparsity_out(j))
        for j in range(f.n_out())
    ]
    return results, symbols, values


def _canonical(
    args: list[Any], outs: list[Any], symbols: list[Any], values: list[float]
) -> tuple[list[Any], np.ndarray]:
    """The constant symbols and values in the order the rebuilt Function first reads them, which
    depends on its operations only (not on the order of ``f``'s instructions, which follows the
    sharing of equal constants)."""
    c = ca.vertcat(*symbols) if symbols else ca.SX(0, 1)
    probe = ca.Function("probe", [*args, c], outs)
    ic = len(args)
    order = []
    for k in range(probe.n_instructions()):
        if probe.instruction_id(k) == ca.OP_INPUT:
            i = probe.instruction_input(k)
            if i[0] == ic:
                order.append(i[1])
    seen = set(order)
    order += [j for j in range(len(symbols)) if j not in seen]
    return [symbols[j] for j in order], np.asarray([values[j] for j in order], dtype=float)


def _scalars(x: Any) -> list[Any]:
    return ca.vertsplit(x) if x.numel() else []


def liftable(f: ca.Function) -> bool:
    """True for an SX Function with dense inputs, no free symbols and no calls of other
    Functions (only elementary operations), which :func:`lift` can rebuild."""
    if not f.is_a("SXFunction") or f.has_free():
        return False
    if not all(f.sparsity_in(i).is_dense() for i in range(f.n_in())):
        return False
    ops = {f.instruction_id(k) for k in range(f.n_instructions())}
    return ca.OP_CALL not in ops


def lift(f: ca.Function, name: str | None = None) -> Lifted:
    """``f(inputs...)`` as ``f_lifted(inputs..., c)`` with every numeric constant of ``f`` the
    matching entry of ``c``; ``f`` must be :func:`liftable`.

    Parameters
    ----------
    f : casadi.Function
        An SX Function.
    name : str, optional
        Name of the lifted Function (default ``<name>_lifted``).
    """
    inputs = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    outs, symbols, values = _rebuild(f, [_scalars(x) for x in inputs])
    symbols, constants = _canonical(inputs, outs, symbols, values)
    c = ca.vertcat(*symbols) if symbols else ca.SX(0, 1)
    lifted = ca.Function(
        name or f"{f.name()}_lifted",
        [*inputs, c],
        outs,
        [*f.name_in(), "c"],
        f.name_out(),
    )
    return Lifted(lifted, constants)


def state_jacobian(f: ca.Function, args: list[Any] | None = None, shared: bool = True) -> Any:
    """``d ode / d x`` of a vector field in CasADi's integrator form, as an SX expression on
    ``args`` (default: new symbols).

    ``shared``: its common subexpressions shared (:func:`casadi.cse`: the same operations on
    the same values, evaluated once; the values are the same to the last bit). Not before a
    lift: equal numbers would merge in one loop and not in another.
    """
    args = args or [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    jac = ca.jacobian(f.call(args)[f.index_out("ode")], args[f.index_in("x")])
    return ca.cse(jac) if shared else jac


def state_jacobian_function(
    f: ca.Function, name: str, args: list[Any], outs: list[Any], jac_x: Any
) -> ca.Function:
    """CVODES' Jacobian Function ``name`` (``jac_<field>``) of a vector field ``f`` in
    integrator form: ``jac_x`` (``d ode / d x`` on ``args``) as its ``jac_ode_x`` block, every
    other block declared structurally zero (CVODES' Newton iteration reads only ``d ode / d x``;
    this Function must not be used for sensitivities). ``outs``: ``f``'s outputs on ``args``
    (their sizes)."""
    ix, io = f.index_in("x"), f.index_out("ode")
    out_syms = [ca.SX.sym(f"out_{f.name_out(j)}", f.sparsity_out(j)) for j in range(f.n_out())]
    blocks, names = [], []
    for j in range(f.n_out()):
        for i in range(f.n_in()):
            if (j, i) == (io, ix):
                blocks.append(jac_x)
            else:
                blocks.append(ca.SX(outs[j].numel(), args[i].numel()))
            names.append(f"jac_{f.name_out(j)}_{f.name_in(i)}")
    return ca.Function(
        name,
        [*args, *out_syms],
        blocks,
        [*f.name_in(), *[f"out_{n}" for n in f.name_out()]],
        names,
    )


def lift_dae(f: ca.Function, name: str | None = None) -> Lifted:
    """A vector field in CasADi's integrator form ``(t, x, z, p, u) -> (ode, alg, quad, zero)``
    lifted with its numbers appended to ``p``, and its Jacobian ``jac_<name>``.

    The Jacobian is ``d ode / d x`` of ``f`` as it is (:func:`state_jacobian`: with its
    numbers, as CVODES forms it on the virtual machine, so both paths take the same Newton
    steps), lifted in turn; its numbers follow the field's in ``p``. Its blocks of ``t``, ``p``
    and ``u`` are declared structurally zero (:func:`state_jacobian_function`).
    """
    name = name or f"{f.name()}_lifted"
    ip = f.index_in("p")
    args = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    jx = ca.Function("jx", args, [state_jacobian(f, args, shared=False)])
    scalars = [_scalars(x) for x in args]
    outs, symbols, values = _rebuild(f, scalars)
    symbols, constants = _canonical(args, outs, symbols, values)
    (jac_x,), jsymbols, jvalues = _rebuild(jx, scalars)
    # common subexpressions shared after the lift, where every number is a symbol of its own:
    # what is merged then depends on the operations only, never on equal values
    jac_x = ca.cse(jac_x)
    jsymbols, jconstants = _canonical(args, [jac_x], jsymbols, jvalues)
    p = args[ip]
    args[ip] = ca.vertcat(p, *symbols, *jsymbols)
    lifted = ca.Function(name, args, outs, f.name_in(), f.name_out())
    jac = state_jacobian_function(f, f"jac_{name}", args, outs, jac_x)
    return Lifted(lifted, np.r_[constants, jconstants], [jac])


def bind(original: ca.Function, loaded: ca.Function, constants: np.ndarray, dae: bool) -> Any:
    """A Function with ``original``'s name and signature that calls ``loaded`` (the compiled
    lifted Function) with ``constants`` (appended to ``p`` for a vector field, ``dae=True``)."""
    args = [ca.MX.sym(original.name_in(i), original.sparsity_in(i)) for i in range(original.n_in())]
    numbers = ca.DM(constants)
    if dae:
        call = list(args)
        ip = original.index_in("p")
        call[ip] = ca.vertcat(args[ip], numbers)
    else:
        call = [*args, numbers]
    return ca.Function(
        original.name(), args, loaded.call(call), original.name_in(), original.name_out()
    )
