"""Barrier functions and their penalty schedules (theory M1–M3, §4)."""

from __future__ import annotations

import itertools
import math
from typing import Any

import casadi as ca
import numpy as np

from ..configurable import Configurable, stamp
from ..constraint import affine_kernel
from ..errors import ConfigurationError
from ..timevarying import VALIDATION_SAMPLES, TimeLike, TimeVarying, as_time_function

__all__ = [
    "JET_MAX",
    "STACK_MIN",
    "LogBarrier",
    "RelaxedLogBarrier",
    "ScheduledLogBarrier",
    "frozen",
]

# Constraints of one kind are stacked into one mapped call from this many inequalities on.
# Inlined, every inequality adds ~190 operations to the vector field and ~1 100 to its Jacobian,
# and the C compiler's time grows with them (10 half-spaces: 5 s at -O3; 100: over a minute).
# Stacked, the generated code stays the size of one kernel's derivatives (~4 s to compile for any
# number), but each evaluation re-runs the nested derivative kernels per call site: about
# 2 us per inequality and evaluation compiled against ~0.1 us inlined, and far slower on the
# virtual machine. So few constraints are inlined and many stacked (python -m
# flatctl.studies.speed).
STACK_MIN = 16
# Most Taylor coefficients a stacked sum's jet may have (C(m + order, order) for a signal of size
# m); beyond it (a large fleet's stacked outputs) the sum stays one call node with nested
# derivative functions (LogBarrier.of_constraints).
JET_MAX = 400


def _constant(expr: Any, arg: Any) -> Any:
    """``expr`` (MX) with every derivative an exact 0 of a few operations on ``arg``.

    ``casadi.stop_diff`` alone would do, but CasADi's SX forward mode (3.8.2) turns the
    structurally empty derivative of a call into NaN; ``fmin(a, a) - a`` is a 0 whose
    derivatives AD sees (and finds 0).
    """
    zero = ca.sum1(ca.fmin(arg, arg) - arg)
    return ca.stop_diff(expr, 1) + ca.repmat(zero, expr.size1(), expr.size2())


_FROZEN: dict[int, ca.Function] = {}


def frozen(signal: Any) -> Any:
    """``signal`` in value, with derivatives 0 (one call node): the expansion point of a stacked
    sum's Taylor polynomial (:meth:`LogBarrier.of_constraints`).

    Parameters
    ----------
    signal : casadi.SX, shape (m, 1)
    """
    dim = int(signal.numel())
    if dim not in _FROZEN:
        s = ca.MX.sym("s", dim)
        _FROZEN[dim] = ca.Function(
            f"frozen_{dim}", [s], [_constant(s, s)], ["s"], ["s0"], {"never_inline": True}
        )
    return _FROZEN[dim](signal)


_POLYNOMIALS: dict[tuple[int, int], ca.Function] = {}


def taylor_polynomial(dim: int, order: int) -> ca.Function:
    """``(s, s0, lam) -> sum_r sum_j lam_jr (u_r . (s - s0))^j`` (:func:`directions` ``u_r``,
    degrees ``j <= order``, ``lam`` stacked by degree), never inlined; one per size and order.

    Parameters
    ----------
    dim : int
        Size ``m`` of the signal.
    order : int
        Degree.
    """
    key = (dim, order)
    if key not in _POLYNOMIALS:
        U = directions(dim, order)
        R = U.shape[0]
        s, s0 = ca.SX.sym("s", dim), ca.SX.sym("s0", dim)
        lam = ca.SX.sym("lam", (order + 1) * R)
        w = ca.mtimes(ca.DM(U), s - s0)
        total: Any = 0
        for r in range(R):
            poly = lam[order * R + r]
            for j in range(order - 1, -1, -1):  # Horner
                poly = lam[j * R + r] + w[r] * poly
            total += poly
        _POLYNOMIALS[key] = ca.Function(
            f"taylor_{dim}x{order}",
            [s, s0, lam],
            [total],
            ["s", "s0", "lam"],
            ["S"],
            {"never_inline": True},
        )
    return _POLYNOMIALS[key]


def directions(dim: int, order: int) -> np.ndarray:
    """Unit directions ``u_r`` whose ``j``-th powers ``(u_r . d)^j`` span the forms of degree
    ``j <= order`` in ``dim`` variables: the lattice points ``beta`` with ``|beta| = order``,
    normalised; shape ``(C(dim + order - 1, order), dim)``."""
    rows = []
    for index in itertools.combinations_with_replacement(range(dim), order):
        beta = np.bincount(np.asarray(index, int), minlength=dim).astype(float)
        rows.append(beta / np.linalg.norm(beta))
    return np.array(rows).reshape(-1, dim)


def jet_tables(normals: np.ndarray, order: int) -> list[np.ndarray]:
    """Per degree ``j <= order``, the table ``W_j`` (rows x directions) with
    ``sum_i g_i (-a_i . d)^j / j! = sum_r (g W_j)_r (u_r . d)^j`` for any row weights ``g``.

    Parameters
    ----------
    normals : numpy.ndarray, shape (m, n)
        The rows' normals ``a_i`` as columns.
    order : int
        Highest degree.
    """
    dim, n = normals.shape
    U = directions(dim, order)
    tables = []
    for j in range(order + 1):
        indices = list(itertools.combinations_with_replacement(range(dim), j))
        # coefficients of the monomials d^alpha: rows' forms (n x N) and directions' (N x R)
        forms = np.empty((n, len(indices)))
        powers = np.empty((len(indices), U.shape[0]))
        for k, index in enumerate(indices):
            counts = np.bincount(np.asarray(index, int), minlength=dim)
            multinomial = math.factorial(j) / math.prod(math.factorial(c) for c in counts)
            forms[:, k] = multinomial * np.prod((-normals) ** counts[:, None], axis=0)
            powers[k, :] = multinomial * np.prod(U.T ** counts[:, None], axis=0)
        tables.append(forms @ np.linalg.pinv(powers).T / math.factorial(j))
    return tables


class LogBarrier(Configurable):
    """Log barrier ``-(1/c(t)) sum_i log(-f_i)`` with ``c(t) = c0 exp(rate t)`` (M1–M3).

    Parameters
    ----------
    c0 : float
        Initial penalty ``c(0) > 0`` (dimensionless; the barrier scales as ``1/c``).
    rate : float
        Growth rate ``alpha >= 0`` (1/s) of the schedule.
    c_max : float, optional
        Cap on the penalty. The cap is smooth, ``c = (1/(c0 e^{alpha t}) + 1/c_max)^-1``, so every
        time derivative the layers take of ``c`` stays continuous; it bounds the stiffness.
    reach : float, optional
        Range ``l > 0`` of the barrier (units of the constraint values). With it the barrier is
        ``B(s) = -log(l (1 - e^{-s/l}))`` of the slack ``s = -f``: ``-log s`` near the boundary
        (``s << l``), but its pull ``|B'(s)| = 1 / (l (e^{s/l} - 1))`` fades exponentially
        beyond ``l`` instead of as ``1/s``, so a far constraint no longer drags the optimum. ``B``
        is convex and decreasing, and the optimality gap stays within ``n_f / c`` (M4: each
        constraint contributes ``s |B'(s)| / c <= 1 / c``). Default: the plain ``-log s``.

    Raises
    ------
    ConfigurationError
        For a non-positive ``c0``, ``c_max`` or ``reach``, a negative or non-finite ``rate``.
    """

    relaxed = False
    #: Largest constraint value a run accepts: 0 (exclusive) for a strict barrier.
    tolerance: float = 0.0

    def __init__(
        self,
        c0: float,
        rate: float = 0.0,
        c_max: float | None = None,
        reach: float | None = None,
    ) -> None:
        if reach is not None and not (0 < float(reach) < float("inf")):
            raise ConfigurationError(f"LogBarrier: reach must be positive and finite, got {reach}")
        self.reach = None if reach is None else float(reach)
        c0, rate = float(c0), float(rate)
        if not (c0 > 0 and c0 < float("inf")):
            raise ConfigurationError(f"LogBarrier: c0 must be positive and finite, got {c0}")
        if not (rate >= 0 and rate < float("inf")):
            raise ConfigurationError(f"LogBarrier: rate must be >= 0 and finite, got {rate}")
        if c_max is not None and not (float(c_max) > 0):
            raise ConfigurationError(f"LogBarrier: c_max must be positive, got {c_max}")
        self.c0, self.rate = c0, rate
        self.c_max = None if c_max is None else float(c_max)

    def validate(self, t_final: float, t0: float = 0.0, samples: int = VALIDATION_SAMPLES) -> None:
        """Check the penalty schedule over ``[t0, t_final]`` before a run (every layer's barrier
        is checked so). ``c0 e^{rate t}`` is positive by construction: nothing to check.

        Parameters
        ----------
        t_final, t0 : float
            The run's interval (s).
        samples : int
            Number of equally spaced times checked, both ends included.
        """

    def penalty(self, t: Any) -> Any:
        """Penalty ``c(t)`` (M3), a CasADi expression or number.

        Parameters
        ----------
        t : float or CasADi scalar
            Time (s).

        Returns
        -------
        float or CasADi scalar
            ``c0 e^{rate t}``, or its smooth cap with ``c_max`` (dimensionless); a float for a
            numeric ``t``.
        """
        if self.c_max is None:
            return self.c0 * ca.exp(self.rate * t)
        # Written with exp(-rate t) so that neither the value nor its derivatives overflow.
        return 1.0 / (ca.exp(-self.rate * t) / self.c0 + 1.0 / self.c_max)

    def slack_barrier(self, slack: Any) -> Any:
        """``-log(s)``, or ``-log(l (1 - e^{-s/l}))`` with a reach ``l``, elementwise on slacks
        ``s = -f > 0``.

        Parameters
        ----------
        slack : CasADi column, shape (p, 1)
            Slacks ``s = -f`` of the constraint values (units of the constraint), ``> 0``.

        Returns
        -------
        CasADi column, shape (p, 1)
            ``B(s)`` of each slack (not yet divided by ``c(t)``).
        """
        if self.reach is None:
            return -ca.log(slack)
        return -ca.log(-self.reach * ca.expm1(-slack / self.reach))

    def of_constraints(
        self, constraints: Any, signal: Any, t: Any, x: Any = None, order: int | None = None
    ) -> Any:
        """Barrier term ``(1/c(t)) sum_i B(-f_i(signal, t[, x]))`` of a list of constraints.

        Inequalities of one stackable kind (:meth:`~flatctl.constraint.Constraint.kernel`), at
        least :data:`STACK_MIN` of them, are evaluated by one call of a mapped kernel (a CasADi
        call node, never inlined): the expression graph, every derivative the layers and the
        integrator take of it, and the generated C stay the size of one kernel plus a loop, so the
        build cost grows linearly in the number of constraints. The others are inlined. Equal to
        ``self(values, t)`` with the stacked values.

        With an ``order``, a stacked group of fixed affine inequalities (half-spaces, polytope
        rows whose parameters do not depend on time) is its Taylor polynomial of that degree
        about the current signal, whose coefficients (every partial derivative of the sum up to
        ``order``) come from one call that AD treats as a constant (:meth:`_jet`): every
        derivative of the term up to ``order``, at the point where it is evaluated, is the sum's
        own, and no derivative re-runs the walls' kernels. Derivatives of higher order are zero,
        so ``order`` must be the highest the caller's functions take (the output layer: ``k +
        3``).

        Parameters
        ----------
        constraints : sequence of Constraint
        signal : casadi.SX, shape (m, 1)
        t : casadi.SX scalar (s)
        x : casadi.SX, optional
            The plant state, for constraints that use it.
        order : int, optional
            Highest derivative order of the term in ``signal`` that will be taken (see above);
            default: none, every stacked group is a call node (exact at every order).
        """
        tau = ca.SX.sym("t")
        groups: dict[tuple[int, bool], tuple[ca.Function, list[Any], list[Any]]] = {}
        inline: list[Any] = []
        for c in constraints:
            form = None if c.uses_state else c.kernel(tau)
            if form is None:
                inline.append(c)
                continue
            kernel, params = form
            # Fixed and time-varying parameters apart: a fixed group is one constant table.
            moving = bool(ca.depends_on(params, tau))
            group = groups.setdefault((id(kernel), moving), (kernel, [], []))
            group[1].append(params)
            group[2].append(c)
        total: Any = 0
        for kernel, blocks, members in groups.values():
            params = ca.horzcat(*blocks)
            if params.size2() < STACK_MIN:
                inline.extend(members)
            elif order is not None and self._jet_fits(kernel, tau, params, order):
                total += self._taylor(self._jet(params, members, order), signal, order)
            else:
                total += self._stacked(kernel, tau, params, members)(signal, t)
        if inline:
            values = ca.vertcat(*[c(signal, t, x if c.uses_state else None) for c in inline])
            total += ca.sum1(self.slack_barrier(-values))
        if isinstance(total, int):
            return 0
        return total / self.penalty(t)

    @staticmethod
    def _jet_fits(kernel: ca.Function, tau: Any, params: Any, order: int) -> bool:
        """Whether a stacked group takes the jet path: fixed affine rows, a modest jet."""
        dim = kernel.size1_in(0)
        return (
            kernel is affine_kernel(dim)
            and not ca.depends_on(params, tau)
            and math.comb(dim + int(order), int(order)) <= JET_MAX
        )

    def _jet(self, params: Any, members: list, order: int) -> ca.Function:
        """``s -> lam``: the weights of the sum's Taylor polynomial about the signal ``s``,
        ``S(s + d) ~ sum_r sum_j lam_jr (u_r . d)^j`` (degrees ``j <= order``, directions
        :func:`directions`), declared constant to AD (``casadi.stop_diff``), never inlined.

        ``S(s) = sum_i B(-(A_i . s + b_i))``: its degree-``j`` Taylor part is
        ``sum_i B^(j)(s_i) (-A_i . d)^j / j!`` with the slacks ``s_i``, one form in ``d`` per row;
        ``lam_j`` writes their sum over the few fixed directions ``u_r`` (the minimum-norm
        solution of the linear system of the forms' coefficients, exact: the ``j``-th powers of
        the directions span the forms of degree ``j``). The barrier's derivatives ``B^(j)`` come
        by AD (one scalar function mapped over the rows), the sum over the rows is one matrix
        product per degree with a constant table: the work is linear in the rows, the generated
        code independent of their number.
        """
        cache = self.__dict__.setdefault("_stacked_sums", {})
        key = ("jet", int(order), stamp(self, list(members)))
        if key not in cache:
            P = np.asarray(ca.evalf(params), float)
            dim, n = P.shape[0] - 1, P.shape[1]
            name = f"affine_jet{len(cache)}_{n}x{order}"
            sigma = ca.SX.sym("slack")
            derivs = [self.slack_barrier(sigma)]
            for _ in range(order):
                derivs.append(ca.gradient(derivs[-1], sigma))
            slack_jet = ca.Function(f"{name}_slack", [sigma], [ca.vertcat(*derivs)])
            S = ca.MX.sym("s", dim)
            A, b = ca.DM(P[:dim, :]), ca.DM(P[dim, :])
            slacks = -(ca.mtimes(A.T, S) + b)  # (n, 1)
            values = slack_jet.map(n, "serial")(slacks.T)  # (order + 1, n): B^(j)(s_i)
            weights = [
                ca.mtimes(values[j, :], ca.DM(table))
                for j, table in enumerate(jet_tables(P[:dim, :], order))
            ]
            jet = _constant(ca.vertcat(*[w.T for w in weights]), S)
            cache[key] = ca.Function(name, [S], [jet], ["s"], ["lam"], {"never_inline": True})
        return cache[key]

    def _taylor(self, jet: ca.Function, signal: Any, order: int) -> Any:
        """``sum_r sum_j lam_jr (u_r . (s - s0))^j`` with ``s0 = frozen(s)`` and ``lam =
        jet(s)``, both ``s`` in value with derivatives 0: equal to the sum at ``s``, and so is
        every derivative up to ``order`` there. The polynomial is one call node too
        (:func:`taylor_polynomial`): its nested derivatives are a few hundred operations
        whatever the number of rows, and the jet's are a few operations on ``s``."""
        dim = int(signal.numel())
        poly = taylor_polynomial(dim, order)
        return poly(signal, frozen(signal), jet(signal))

    def _stacked(self, kernel: ca.Function, tau: Any, params: Any, members: list) -> ca.Function:
        """``(s, t) -> sum_j B(-kernel(s, P(t)[:, j]))``, never inlined; ``P(t)`` is evaluated
        inside, so every call site passes ``s`` and ``t`` only (not ``n`` parameters)."""
        cache = self.__dict__.setdefault("_stacked_sums", {})
        # Keyed by the versions of the barrier and of every member (flatctl.configurable): a
        # moved wall or a changed reach builds a new sum, never reuses the stale one.
        key = (kernel.name(), stamp(self, list(members)))
        if key not in cache:
            n = params.size2()
            name = f"{kernel.name()}_barrier{len(cache)}_{n}"
            dim = kernel.size1_in(0)
            S, T = ca.MX.sym("s", dim), ca.MX.sym("t")
            if ca.depends_on(params, tau):
                P = ca.Function(f"{name}_params", [tau], [params])(T)
            else:  # fixed parameters: one constant table in the generated code, no derivatives
                P = ca.DM(ca.evalf(params))
            if kernel is affine_kernel(dim):
                # Same-kind affine inequalities as one matrix form A s + b: every derivative of
                # the sum is a few whole-vector operations (one matrix product, elementwise
                # barrier derivatives), not n kernel calls nested per derivative order.
                values = ca.mtimes(P[:dim, :].T, S) + P[dim, :].T
                total = ca.sum1(self.slack_barrier(-values))
            else:
                s, p = ca.MX.sym("s", dim), ca.MX.sym("p", kernel.size1_in(1))
                term = ca.Function(f"{name}_term", [s, p], [self.slack_barrier(-kernel(s, p))])
                total = term.map(f"{name}_map", "serial", n, [0], [0])(S, P)
            cache[key] = ca.Function(
                name, [S, T], [total], ["s", "t"], ["B"], {"never_inline": True}
            )
        return cache[key]

    def __call__(self, values: Any, t: Any) -> Any:
        """Barrier term ``(1/c(t)) sum_i B(-f_i)`` for constraint values ``f`` (shape (p, 1))."""
        if values.numel() == 0:
            return 0
        return ca.sum1(self.slack_barrier(-values)) / self.penalty(t)

    def __repr__(self) -> str:
        cap = "" if self.c_max is None else f", c_max={self.c_max:g}"
        reach = "" if self.reach is None else f", reach={self.reach:g}"
        return f"{type(self).__name__}(c0={self.c0:g}, rate={self.rate:g}{cap}{reach})"


class ScheduledLogBarrier(LogBarrier):
    """Log barrier with a penalty schedule ``c(t)`` of the user's instead of ``c0 e^{rate t}``.

    For a scenario whose difficulty is known in time: e.g. a moderate ``c`` while the plant meets
    a constraint with an input saturated (a sharp barrier there is felt too late), raised once it
    runs along it (the barrier's offset from the boundary is ``~1/c``). The optimality-gap bound
    ``n_f / c(t)`` and every law of the layers hold for any smooth positive ``c(t)``.

    Parameters
    ----------
    schedule : float or callable
        ``c(t)`` (dimensionless): a callable of the CasADi time symbol, smooth (the output layer
        differentiates it ``k`` times along the closed loop) and positive over the run.
    label : str, optional
        Text shown in ``repr`` (e.g. the scenario's expression).
    reach : float, optional
        As :class:`LogBarrier`.

    Raises
    ------
    ConfigurationError
        If the schedule is not scalar; from :meth:`validate`, if it is not positive and finite
        over the run.
    """

    def __init__(
        self,
        schedule: TimeLike | TimeVarying,
        label: str | None = None,
        reach: float | None = None,
    ) -> None:
        self.schedule = as_time_function(schedule, "barrier schedule c(t)")
        if self.schedule.size != 1:
            raise ConfigurationError(
                f"ScheduledLogBarrier: c(t) must be a scalar, got {self.schedule.size} values"
            )
        self.label = label or repr(schedule)
        c0 = float(self.schedule.numeric(0.0)[0])
        super().__init__(c0 if c0 > 0 and np.isfinite(c0) else 1.0, 0.0, reach=reach)
        self.c0 = c0

    def penalty(self, t: Any) -> Any:
        """Penalty ``c(t)``, a CasADi expression or number.

        Parameters
        ----------
        t : float or CasADi scalar
            Time (s).

        Returns
        -------
        CasADi scalar
            The schedule's value ``c(t)`` (dimensionless; a ``casadi.DM`` for a numeric ``t``).
        """
        return self.schedule(t)

    def validate(self, t_final: float, t0: float = 0.0, samples: int = VALIDATION_SAMPLES) -> None:
        """Check ``c(t) > 0`` and finite on ``samples`` times over ``[t0, t_final]``.

        Parameters
        ----------
        t_final : float
            End of the checked interval (s).
        t0 : float
            Its start (s, default 0).
        samples : int
            Number of equally spaced times checked, both ends included.

        Raises
        ------
        ConfigurationError
            Naming the first time and value where it is not.
        """
        tsym = ca.SX.sym("t")
        f = ca.Function("c_schedule", [tsym], [self.penalty(tsym)]).map(samples)
        times = np.linspace(t0, t_final, samples)
        values = np.asarray(f(times)).reshape(-1)
        bad = ~(np.isfinite(values) & (values > 0))
        if bad.any():
            i = int(np.argmax(bad))
            raise ConfigurationError(
                f"ScheduledLogBarrier {self.label}: c(t) must stay positive and finite, got "
                f"{values[i]:.6g} at t = {times[i]:.4g} s"
            )

    def __repr__(self) -> str:
        reach = "" if self.reach is None else f", reach={self.reach:g}"
        return f"ScheduledLogBarrier(c(t) = {self.label}{reach})"


class RelaxedLogBarrier(LogBarrier):
    """Relaxed log barrier: ``-log s`` for ``s > delta``, an even Taylor extension below (§4).

    Below ``delta`` the barrier is ``T_p(s) = -ln delta + sum_{j=1}^p (-1)^j w^j / j`` with
    ``w = (s - delta)/delta``: the Taylor polynomial of degree ``p`` of ``-log`` at ``delta``, so
    the barrier is ``C^p`` there and, ``p`` even, convex. It is finite everywhere, so a relaxed
    constraint may be slightly violated: ``max_violation()`` reports it.

    Parameters
    ----------
    c0, rate, c_max
        As :class:`LogBarrier`.
    delta : float
        Relaxation threshold on the slack ``s = -f`` (units of the constraint), ``> 0``.
    degree : int
        Even degree ``p`` of the extension; the output law needs ``p >= k + 2`` (checked by the
        layer).
    tolerance : float, optional
        Largest constraint value a run may reach (units of the constraint) before it raises
        :class:`~flatctl.errors.ConstraintViolation`; default ``10 delta``. ``math.inf`` accepts
        any violation (then read :meth:`~flatctl.engine.result.Result.max_violation`).
    """

    relaxed = True

    def __init__(
        self,
        c0: float,
        rate: float = 0.0,
        delta: float = 1e-2,
        degree: int = 4,
        c_max: float | None = None,
        tolerance: float | None = None,
    ) -> None:
        super().__init__(c0, rate, c_max)
        if not (float(delta) > 0 and np.isfinite(float(delta))):
            raise ConfigurationError(f"RelaxedLogBarrier: delta must be > 0, got {delta}")
        if int(degree) < 2 or int(degree) % 2:
            raise ConfigurationError(
                f"RelaxedLogBarrier: degree must be even and >= 2 (convexity), got {degree}"
            )
        self.delta, self.degree = float(delta), int(degree)
        self.tolerance = 10.0 * self.delta if tolerance is None else float(tolerance)
        if not self.tolerance >= 0:
            raise ConfigurationError(f"RelaxedLogBarrier: tolerance must be >= 0, got {tolerance}")

    @property
    def smoothness(self) -> int:
        """Order of continuity ``p`` of the barrier at ``delta``."""
        return self.degree

    def slack_barrier(self, slack: Any) -> Any:
        """Relaxed ``B_delta(s)`` elementwise (theory §4; docs: relaxed_barrier).

        Parameters
        ----------
        slack : CasADi column, shape (p, 1)
            Slacks ``s = -f`` (units of the constraint); any real value: below ``delta``
            (including ``s <= 0``, a violated constraint) the polynomial extension applies.

        Returns
        -------
        CasADi column, shape (p, 1)
            ``B_delta(s)`` of each slack (finite everywhere).
        """
        delta = self.delta
        w = (slack - delta) / delta
        poly = -ca.log(delta) + sum((-1) ** j * w**j / j for j in range(1, self.degree + 1))
        return ca.if_else(slack > delta, -ca.log(ca.fmax(slack, delta)), poly)

    def __repr__(self) -> str:
        return (
            f"RelaxedLogBarrier(c0={self.c0:g}, rate={self.rate:g}, delta={self.delta:g}, "
            f"degree={self.degree}, tolerance={self.tolerance:g})"
        )
