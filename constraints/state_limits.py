"""State-dependent input constraints in control-barrier-function form.

A limit on a *state* (the WMR's speed, the quadrotor's thrust) is not an input set, but it becomes
one through a control barrier function (CBF): with ``h(x, t) >= 0`` the state limit, an input
inequality that enforces ``hdot >= -lam h`` (relative degree 1) or ``hddot + 2 lam hdot + lam^2 h
>= 0`` (relative degree 2, an exponential CBF with a double pole at ``-lam``) keeps ``h >= 0`` along
the closed loop. Each inequality is affine in the input, so convex, and depends on the plant state
``x``: the input layer takes its total time derivative along the closed loop by AD (M9).

The constrained entries are chosen by label (``SpeedLimit(state="s", input="a")``), resolved
against the plant's ``states`` and ``inputs`` by :meth:`SpeedLimit.bind`; each bundled plug-in
offers a factory that returns the bound constraint (``WheeledMobileRobot.speed_limit``,
``PlanarQuadrotor.thrust_limit``).

Time derivatives of the limits are taken by CasADi AD of the time-varying parameter; at a numeric
time they come from a :class:`casadi.Function` of a time symbol.
"""

from __future__ import annotations

import copy
import operator
import warnings
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from flatctl.constraint import Constraint
from flatctl.errors import ConfigurationError, FlatctlWarning
from flatctl.timevarying import VALIDATION_SAMPLES, TimeLike, TimeVarying, validation_grid

__all__ = ["SpeedLimit", "ThrustLimit"]


def _reference(value: Any, name: str, owner: str) -> str | int:
    """A state or input selected by its label (a non-empty string) or by its index (>= 0)."""
    if isinstance(value, str):
        if not value:
            raise ConfigurationError(f"{owner}: {name} must be a label or an index, got ''")
        return value
    return _index(value, name, owner)


def _index(value: Any, name: str, owner: str) -> int:
    try:
        index = operator.index(value)
    except TypeError:
        raise ConfigurationError(f"{owner}: {name} must be an integer, got {value!r}") from None
    if index < 0:
        raise ConfigurationError(f"{owner}: {name} must be >= 0, got {index}")
    return index


def _gain(value: Any, owner: str) -> float:
    gain = float(value)
    if not (np.isfinite(gain) and gain > 0):
        raise ConfigurationError(f"{owner}: gain must be positive and finite (1/s), got {gain}")
    return gain


def _scalar(param: TimeVarying, owner: str) -> TimeVarying:
    if param.size != 1:
        raise ConfigurationError(
            f"{owner}: {param.name} must be a scalar (or a callable returning one), got size "
            f"{param.size}"
        )
    return param


class _Derivatives:
    """``[p(t), p'(t), ..., p^(order)(t)]`` of a scalar time-varying parameter, by AD.

    A symbolic time (an SX/MX symbol) is differentiated directly, so later AD by the layers sees a
    plain expression; a number or a compound expression goes through a cached Function.
    """

    def __init__(self, param: TimeVarying, order: int) -> None:
        self.param, self.order = param, order
        self._function: ca.Function | None = None

    def __call__(self, t: Any) -> list[Any]:
        if self.param.is_constant:
            return [self.param(t)] + [ca.DM(0.0)] * self.order
        if isinstance(t, (ca.SX, ca.MX)) and t.is_symbolic():
            values = [type(t)(self.param(t))]
            for _ in range(self.order):
                values.append(ca.jacobian(values[-1], t))
            return values
        if self._function is None:
            tau = ca.SX.sym("t")
            exprs = [ca.SX(self.param(tau))]
            for _ in range(self.order):
                exprs.append(ca.jacobian(exprs[-1], tau))
            names = [f"d{j}" for j in range(self.order + 1)]
            self._function = ca.Function(
                self.param.name.replace(".", "_"), [tau], exprs, ["t"], names
            )
        return list(self._function.call([t]))


class _SelectsEntries(Constraint):
    """A state-dependent constraint that finds its entries of the state and input by label.

    Each *role* (the speed, the thrust, ...) names an entry of the plant state or of the input,
    either by its label (``"s"``, matched against ``system.states`` / ``system.inputs``) or by an
    explicit index. :meth:`bind` resolves the labels against a system and returns a bound copy;
    the input layer (and each plug-in's own factory, e.g. ``WheeledMobileRobot.speed_limit``)
    binds the constraint to its plant.
    """

    #: role -> (``"state"`` or ``"input"``, keyword, index an unbound label falls back to).
    _ROLES: ClassVar[dict[str, tuple[str, str, int]]] = {}

    def _select(self, owner: str, **refs: Any) -> None:
        self._owner = owner
        self._refs = {
            role: _reference(refs[role], self._ROLES[role][1], owner) for role in self._ROLES
        }
        self._bound: dict[str, int] | None = None
        self._bound_to: str | None = None

    def bind(self, system: Any) -> Any:
        """A copy of this constraint with its labels resolved against ``system``.

        Parameters
        ----------
        system : FlatSystem
            The plant: its ``states`` and ``inputs`` labels.

        Returns
        -------
        Constraint
            The bound copy (this object is left unchanged).

        Raises
        ------
        ConfigurationError
            A label the system does not have (its labels are listed), or an index out of range.
        """
        labels = {"state": tuple(system.states), "input": tuple(system.inputs)}
        resolved: dict[str, int] = {}
        for role, ref in self._refs.items():
            where, keyword, _ = self._ROLES[role]
            known = labels[where]
            if isinstance(ref, int):
                if ref >= len(known):
                    raise ConfigurationError(
                        f"{self._owner}: {keyword} = {ref} is out of range of the {where} of "
                        f"{system!r} ({len(known)} entries: {', '.join(known)})"
                    )
                resolved[role] = ref
            elif ref not in known:
                raise ConfigurationError(
                    f"{self._owner}: {system!r} has no {where} labelled {ref!r} (its {where}s: "
                    f"{', '.join(known)}); pass {keyword}=<label> for its {role}"
                )
            else:
                resolved[role] = known.index(ref)
        bound = copy.copy(self)
        bound._bound, bound._bound_to = resolved, repr(system)
        return bound

    @property
    def bound(self) -> bool:
        """Whether every label is resolved (by :meth:`bind`, or given as an index)."""
        return self._bound is not None or all(isinstance(r, int) for r in self._refs.values())

    def index_of(self, role: str) -> int:
        """Index of ``role``'s entry in the state or input.

        An unbound label falls back to that entry's place in the bundled plug-in that defines it,
        with a :class:`~flatctl.errors.FlatctlWarning`: bind the constraint to its plant.
        """
        if self._bound is not None:
            return self._bound[role]
        ref = self._refs[role]
        if isinstance(ref, int):
            return ref
        where, keyword, fallback = self._ROLES[role]
        warnings.warn(
            f"{self._owner}({keyword}={ref!r}) is not bound to a system: its {where} entry is "
            f"taken at index {fallback}; call .bind(system) to resolve the label",
            FlatctlWarning,
            stacklevel=3,
        )
        return fallback


class SpeedLimit(_SelectsEntries):
    """Speed limits ``s_min(t) <= s <= s_max(t)`` of the WMR as CBF input constraints.

    For the wheeled mobile robot (state ``(px, py, th, s)``, input ``(a, w)``, ``sdot = a``) the
    speed has relative degree 1 with respect to the acceleration ``a``.

    Parameters
    ----------
    s_min : float or callable, optional
        Lower speed limit ``s_min(t)`` (m/s); ``None`` for no lower limit.
    s_max : float or callable, optional
        Upper speed limit ``s_max(t)`` (m/s); ``None`` for no upper limit. At least one of the two
        must be given.
    gain : float
        CBF gain ``lam > 0`` (1/s): how fast the speed may approach a limit (``h`` decays at most
        like ``exp(-lam t)``).
    state : str or int
        The speed in the plant state: its label in ``system.states`` (default ``"s"``) or its
        index; a label is resolved by :meth:`bind`.
    input : str or int
        The input that drives it (``sdot = input``): its label in ``system.inputs`` (default
        ``"a"``) or its index.
    speed_index, accel_index : int, optional
        Explicit indices, the same as ``state=`` / ``input=`` given as integers.

    Raises
    ------
    ConfigurationError
        If neither limit is given, a limit is not a scalar or not finite, constant limits have
        ``s_min >= s_max``, the gain is not positive and finite, or an index is negative (or, at
        evaluation, out of range of the signal or state); from :meth:`bind`, a label the system
        does not have.

    Notes
    -----
    With ``h+ = s_max(t) - s`` and ``hdot+ >= -lam h+``:

    ``f_max(a, x, t) = a - s_max'(t) - lam (s_max(t) - s) <= 0``

    and with ``h- = s - s_min(t)``:

    ``f_min(a, x, t) = -a + s_min'(t) - lam (s - s_min(t)) <= 0``.

    Both are affine in the input (convex). If the speed starts within its limits it stays there
    (forward invariance of ``h >= 0``); the input layer must start strictly inside, i.e. with
    ``f < 0``. The WMR is singular at ``s = 0``, so a lower limit ``s_min > 0`` also keeps the
    flatness maps regular. The values have units of acceleration (m/s^2).
    ``s_max'`` is computed by AD of the parameter.

    Examples
    --------
    >>> import flatctl as fc
    >>> limit = SpeedLimit(s_max=1.2, gain=5.0, state="s", input="a").bind(fc.load_system("wmr"))
    >>> round(float(limit([0.5, 0.0], 0.0, [0.0, 0.0, 0.0, 1.0])), 12)
    -0.5
    """

    uses_state = True
    _ROLES: ClassVar[dict[str, tuple[str, str, int]]] = {
        "speed": ("state", "state", 3),
        "acceleration": ("input", "input", 0),
    }

    def __init__(
        self,
        s_min: TimeLike | TimeVarying | None = None,
        s_max: TimeLike | TimeVarying | None = None,
        gain: float = 1.0,
        state: str | int = "s",
        input: str | int = "a",
        *,
        speed_index: int | None = None,
        accel_index: int | None = None,
    ) -> None:
        owner = "SpeedLimit"
        if s_min is None and s_max is None:
            raise ConfigurationError("SpeedLimit: give s_max, s_min or both")
        self.gain = _gain(gain, owner)
        self._select(
            owner,
            speed=state if speed_index is None else _index(speed_index, "speed_index", owner),
            acceleration=input
            if accel_index is None
            else _index(accel_index, "accel_index", owner),
        )
        self.s_max = (
            None if s_max is None else _scalar(self.parameter(s_max, "SpeedLimit.s_max"), owner)
        )
        self.s_min = (
            None if s_min is None else _scalar(self.parameter(s_min, "SpeedLimit.s_min"), owner)
        )
        if (
            self.s_min is not None
            and self.s_max is not None
            and self.s_min.is_constant
            and self.s_max.is_constant
            and not self.s_min.numeric(0.0)[0] < self.s_max.numeric(0.0)[0]
        ):
            raise ConfigurationError(
                f"SpeedLimit: need s_min < s_max, got s_min = {self.s_min.numeric(0.0)[0]:g}, "
                f"s_max = {self.s_max.numeric(0.0)[0]:g} m/s"
            )
        self._d_max = None if self.s_max is None else _Derivatives(self.s_max, 1)
        self._d_min = None if self.s_min is None else _Derivatives(self.s_min, 1)

    @property
    def speed_index(self) -> int:
        """Index of the speed in the plant state (resolved label or given index)."""
        return self.index_of("speed")

    @property
    def accel_index(self) -> int:
        """Index of the acceleration in the input (resolved label or given index)."""
        return self.index_of("acceleration")

    @property
    def size(self) -> int:
        """One inequality per given limit: the upper one first."""
        return int(self.s_max is not None) + int(self.s_min is not None)

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        """CBF values ``[f_max; f_min]`` (those given), shape ``(size, 1)``, in m/s^2.

        Parameters
        ----------
        signal : CasADi column or array_like
            The input, with the acceleration ``a`` (m/s^2) at :attr:`accel_index`.
        t : float or CasADi scalar
            Time (s).
        x : CasADi column or array_like
            The plant state, with the speed ``s`` (m/s) at :attr:`speed_index`.
        """
        u, state = Constraint.column(signal), Constraint.column(x)
        i_a, i_s = self.accel_index, self.speed_index
        if u.numel() <= i_a:
            raise ConfigurationError(
                f"SpeedLimit: accel_index {i_a} is out of range of an input of size {u.numel()}"
            )
        if state.numel() <= i_s:
            raise ConfigurationError(
                f"SpeedLimit: speed_index {i_s} is out of range of a state of size {state.numel()}"
            )
        a, s = u[i_a], state[i_s]
        rows = []
        if self._d_max is not None:
            s_max, s_max_dot = self._d_max(t)
            rows.append(a - s_max_dot - self.gain * (s_max - s))
        if self._d_min is not None:
            s_min, s_min_dot = self._d_min(t)
            rows.append(-a + s_min_dot - self.gain * (s - s_min))
        return ca.vertcat(*rows)

    def state_limits(self, x: Any, t: Any) -> Any:
        """The speed limits themselves, ``[s - s_max(t); s_min(t) - s]`` (those given), in m/s.

        The CBF keeps them only if they hold at the start.

        Parameters
        ----------
        x : CasADi column or array_like, shape (n,)
            The plant state.
        t : float or CasADi scalar
            Time (s).

        Returns
        -------
        CasADi column, shape (size, 1)
        """
        s = Constraint.column(x)[self.speed_index]
        rows = []
        if self.s_max is not None:
            rows.append(s - self.s_max(t))
        if self.s_min is not None:
            rows.append(self.s_min(t) - s)
        return ca.vertcat(*rows)

    def state_limit_labels(self) -> tuple[str, ...]:
        """``speed s <= s_max`` and/or ``speed s >= s_min``."""
        return tuple(
            name
            for name, p in (
                ("SpeedLimit.max: speed s <= s_max", self.s_max),
                ("SpeedLimit.min: speed s >= s_min", self.s_min),
            )
            if p is not None
        )

    def validate(self, t_final: float, t0: float = 0.0, samples: int = VALIDATION_SAMPLES) -> None:
        """Check ``s_min(t) < s_max(t)`` on ``samples`` times in ``[t0, t_final]`` (s).

        Parameters
        ----------
        t_final : float
            End of the checked interval (s).
        t0 : float
            Start of the checked interval (s, default 0).
        samples : int
            Number of equally spaced grid times, both ends included.

        Raises
        ------
        ConfigurationError
            Naming the time and both values where the limits cross.
        """
        grid = validation_grid("SpeedLimit", t_final, t0, samples)
        if self.s_min is None or self.s_max is None:
            return
        los, his = self.s_min.on_grid(grid)[0], self.s_max.on_grid(grid)[0]
        for t, lo, hi in zip(grid, los, his, strict=True):
            if not lo < hi:
                raise ConfigurationError(
                    f"SpeedLimit: crossed limits: s_min = {lo:g} >= s_max = {hi:g} m/s at "
                    f"t = {t:g} s"
                )

    def labels(self) -> tuple[str, ...]:
        """``SpeedLimit.max`` and/or ``SpeedLimit.min``."""
        return tuple(
            name
            for name, p in (("SpeedLimit.max", self.s_max), ("SpeedLimit.min", self.s_min))
            if p is not None
        )

    def __repr__(self) -> str:
        def kind(p: TimeVarying | None) -> str:
            if p is None:
                return "None"
            return f"{p.numeric(0.0)[0]:g}" if p.is_constant else "callable"

        return f"SpeedLimit(s_min={kind(self.s_min)}, s_max={kind(self.s_max)}, gain={self.gain:g})"


class ThrustLimit(_SelectsEntries):
    """Thrust limits ``T_min(t) <= T <= T_max(t)`` of the planar quadrotor (second-order CBF).

    For the planar quadrotor with dynamic extension (state
    ``(x, z, th, xdot, zdot, thdot, T, Tdot)``, input ``(Tddot, tau)``) the thrust has
    relative degree 2 with respect to ``Tddot``.

    Parameters
    ----------
    T_min : float or callable
        Lower thrust limit ``T_min(t) > 0`` (N). Must be positive: the flatness maps are singular
        at ``T = 0``.
    T_max : float or callable
        Upper thrust limit ``T_max(t)`` (N).
    gain : float
        CBF gain ``lam > 0`` (1/s): both poles of the barrier dynamics sit at ``-lam``.
    state : str or int
        The thrust in the plant state: its label in ``system.states`` (default ``"T"``) or its
        index; a label is resolved by :meth:`bind`.
    rate : str or int
        The thrust rate ``Tdot`` in the plant state (default label ``"Tdot"``).
    input : str or int
        The input that drives it (``d Tdot / dt = input``; default label ``"Tddot"``).
    thrust_index, thrust_rate_index, input_index : int, optional
        Explicit indices, the same as ``state=``, ``rate=``, ``input=`` given as integers.

    Raises
    ------
    ConfigurationError
        If a limit is not a scalar or not finite, a constant ``T_min`` is not positive, constant
        limits have ``T_min >= T_max``, the gain is not positive and finite, an index is negative,
        the two state indices coincide, or (at evaluation) an index is out of range.

    Notes
    -----
    Exponential CBF for ``h+ = T_max(t) - T``: ``hddot + 2 lam hdot + lam^2 h >= 0``, i.e.

    ``f_max = Tddot - T_max'' + 2 lam (Tdot - T_max') - lam^2 (T_max - T) <= 0``,

    and for ``h- = T - T_min(t)``:

    ``f_min = -Tddot + T_min'' - 2 lam (Tdot - T_min') - lam^2 (T - T_min) <= 0``.

    With ``psi = hdot + lam h``, the condition reads ``psidot + lam psi >= 0``; so ``h >= 0`` is
    kept for all time when it holds at the start together with ``hdot(0) + lam h(0) >= 0`` (the
    thrust must not start moving towards a limit too fast). The values have units of N/s^2;
    ``T'`` and ``T''`` of the limits are computed by AD of the parameters.

    Examples
    --------
    >>> limit = ThrustLimit(T_min=1.0, T_max=20.0, gain=4.0)
    >>> limit.labels()
    ('ThrustLimit.max', 'ThrustLimit.min')
    """

    uses_state = True
    _ROLES: ClassVar[dict[str, tuple[str, str, int]]] = {
        "thrust": ("state", "state", 6),
        "rate": ("state", "rate", 7),
        "input": ("input", "input", 0),
    }

    def __init__(
        self,
        T_min: TimeLike | TimeVarying,
        T_max: TimeLike | TimeVarying,
        gain: float,
        state: str | int = "T",
        rate: str | int = "Tdot",
        input: str | int = "Tddot",
        *,
        thrust_index: int | None = None,
        thrust_rate_index: int | None = None,
        input_index: int | None = None,
    ) -> None:
        owner = "ThrustLimit"
        self.gain = _gain(gain, owner)

        def pick(ref: Any, index: int | None, name: str) -> Any:
            return ref if index is None else _index(index, name, owner)

        self._select(
            owner,
            thrust=pick(state, thrust_index, "thrust_index"),
            rate=pick(rate, thrust_rate_index, "thrust_rate_index"),
            input=pick(input, input_index, "input_index"),
        )
        self._check_distinct()
        self.T_min = _scalar(self.parameter(T_min, "ThrustLimit.T_min"), owner)
        self.T_max = _scalar(self.parameter(T_max, "ThrustLimit.T_max"), owner)
        if self.T_min.is_constant and not self.T_min.numeric(0.0)[0] > 0:
            raise ConfigurationError(
                f"ThrustLimit: T_min must be positive (the quadrotor is singular at T = 0), got "
                f"{self.T_min.numeric(0.0)[0]:g} N"
            )
        if (
            self.T_min.is_constant
            and self.T_max.is_constant
            and not self.T_min.numeric(0.0)[0] < self.T_max.numeric(0.0)[0]
        ):
            raise ConfigurationError(
                f"ThrustLimit: need T_min < T_max, got T_min = {self.T_min.numeric(0.0)[0]:g}, "
                f"T_max = {self.T_max.numeric(0.0)[0]:g} N"
            )
        self._d_max = _Derivatives(self.T_max, 2)
        self._d_min = _Derivatives(self.T_min, 2)

    def _check_distinct(self) -> None:
        """The thrust and its rate are different entries of the state (as resolved so far)."""
        refs = self._refs
        if self._bound is not None:
            same = self._bound["thrust"] == self._bound["rate"]
        elif isinstance(refs["thrust"], int) != isinstance(refs["rate"], int):
            # Only one is an index; the other, unbound, would be read at its fallback index.
            thrust, rate = (
                ref if isinstance(ref, int) else self._ROLES[role][2]
                for role, ref in (("thrust", refs["thrust"]), ("rate", refs["rate"]))
            )
            same = thrust == rate
        else:
            same = refs["thrust"] == refs["rate"]
        if same:
            raise ConfigurationError(
                f"ThrustLimit: the thrust and its rate must be different states, both are "
                f"{refs['thrust']!r} (thrust_index and thrust_rate_index must differ)"
            )

    def bind(self, system: Any) -> Any:
        """A copy with the labels resolved against ``system`` (see ``SpeedLimit.bind``)."""
        bound = super().bind(system)
        bound._check_distinct()
        return bound

    @property
    def thrust_index(self) -> int:
        """Index of the thrust ``T`` in the plant state."""
        return self.index_of("thrust")

    @property
    def thrust_rate_index(self) -> int:
        """Index of the thrust rate ``Tdot`` in the plant state."""
        return self.index_of("rate")

    @property
    def input_index(self) -> int:
        """Index of ``Tddot`` in the input."""
        return self.index_of("input")

    @property
    def size(self) -> int:
        """Two inequalities: upper, then lower."""
        return 2

    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        """CBF values ``[f_max; f_min]``, shape ``(2, 1)``, in N/s^2.

        Parameters
        ----------
        signal : CasADi column or array_like
            The input, with ``Tddot`` (N/s^2) at :attr:`input_index`.
        t : float or CasADi scalar
            Time (s).
        x : CasADi column or array_like
            The plant state, with ``T`` (N) and ``Tdot`` (N/s) at :attr:`thrust_index` and
            :attr:`thrust_rate_index`.
        """
        u, state = Constraint.column(signal), Constraint.column(x)
        i_u, i_t, i_r = self.input_index, self.thrust_index, self.thrust_rate_index
        if u.numel() <= i_u:
            raise ConfigurationError(
                f"ThrustLimit: input_index {i_u} is out of range of an input of size {u.numel()}"
            )
        needed = max(i_t, i_r)
        if state.numel() <= needed:
            raise ConfigurationError(
                f"ThrustLimit: state index {needed} is out of range of a state of size "
                f"{state.numel()}"
            )
        tddot = u[i_u]
        thrust, rate = state[i_t], state[i_r]
        lam = self.gain
        hi, hi_dot, hi_ddot = self._d_max(t)
        lo, lo_dot, lo_ddot = self._d_min(t)
        upper = tddot - hi_ddot + 2 * lam * (rate - hi_dot) - lam**2 * (hi - thrust)
        lower = -tddot + lo_ddot - 2 * lam * (rate - lo_dot) - lam**2 * (thrust - lo)
        return ca.vertcat(upper, lower)

    def state_limits(self, x: Any, t: Any) -> Any:
        """The thrust limits and the CBF start conditions, each ``< 0`` (N and N/s).

        ``[T - T_max; T_min - T; -(hdot+ + lam h+); -(hdot- + lam h-)]`` with ``h+ = T_max - T``,
        ``h- = T - T_min``: the second-order CBF keeps ``h >= 0`` only if ``psi = hdot + lam h``
        starts non-negative too (the thrust must not start towards a limit too fast).

        Parameters
        ----------
        x : CasADi column or array_like, shape (n,)
            The plant state.
        t : float or CasADi scalar
            Time (s).

        Returns
        -------
        CasADi column, shape (4, 1)
        """
        state = Constraint.column(x)
        thrust, rate = state[self.thrust_index], state[self.thrust_rate_index]
        hi, hi_dot, _ = self._d_max(t)
        lo, lo_dot, _ = self._d_min(t)
        lam = self.gain
        return ca.vertcat(
            thrust - hi,
            lo - thrust,
            -((hi_dot - rate) + lam * (hi - thrust)),
            -((rate - lo_dot) + lam * (thrust - lo)),
        )

    def state_limit_labels(self) -> tuple[str, ...]:
        """Labels of :meth:`state_limits`."""
        return (
            "ThrustLimit.max: thrust T <= T_max",
            "ThrustLimit.min: thrust T >= T_min",
            "ThrustLimit.max: start condition Tdot <= T_max' + lam (T_max - T)",
            "ThrustLimit.min: start condition Tdot >= T_min' - lam (T - T_min)",
        )

    def validate(self, t_final: float, t0: float = 0.0, samples: int = VALIDATION_SAMPLES) -> None:
        """Check ``0 < T_min(t) < T_max(t)`` on ``samples`` times in ``[t0, t_final]`` (s).

        Parameters
        ----------
        t_final : float
            End of the checked interval (s).
        t0 : float
            Start of the checked interval (s, default 0).
        samples : int
            Number of equally spaced grid times, both ends included.

        Raises
        ------
        ConfigurationError
            Naming the time and the values where the limits cross or ``T_min`` is not positive.
        """
        grid = validation_grid("ThrustLimit", t_final, t0, samples)
        los, his = self.T_min.on_grid(grid)[0], self.T_max.on_grid(grid)[0]
        for t, lo, hi in zip(grid, los, his, strict=True):
            if not 0 < lo < hi:
                raise ConfigurationError(
                    f"ThrustLimit: need 0 < T_min < T_max, at t = {t:g} s T_min = {lo:g}, "
                    f"T_max = {hi:g} N"
                )

    def labels(self) -> tuple[str, ...]:
        """``("ThrustLimit.max", "ThrustLimit.min")``."""
        return ("ThrustLimit.max", "ThrustLimit.min")

    def __repr__(self) -> str:
        def kind(p: TimeVarying) -> str:
            return f"{p.numeric(0.0)[0]:g}" if p.is_constant else "callable"

        return (
            f"ThrustLimit(T_min={kind(self.T_min)}, T_max={kind(self.T_max)}, gain={self.gain:g})"
        )
