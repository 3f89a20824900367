"""The flat-system abstraction: a control-affine plant with a 0-flat structure (theory §0).

A :class:`FlatSystem` declares its state and input labels and its flat order ``k`` and provides the
plant ``xdot = f(x) + g(x) u`` and the two flatness maps in python-control's vocabulary:
``forward(x, u) -> (z, v)`` and ``reverse(z, v) -> (x, u)``, where ``z = col(y, ydot, ...,
y^(k-1))`` (zero-based, shape ``(k m,)``) depends on ``x`` alone and ``v = y^(k)`` (shape ``(m,)``).
Everything else (compiled functions, the Brunovsky check) is derived by CasADi AD.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

import casadi as ca
import numpy as np

from .configurable import Configurable
from .errors import ConfigurationError, FlatnessError, SingularityError

__all__ = ["FlatSystem"]


class FlatSystem(Configurable, ABC):
    """A control-affine, 0-flat plant.

    Subclasses set the class attributes and implement :meth:`dynamics`, :meth:`forward` and
    :meth:`reverse` with CasADi operations (they are called with SX symbols once, then compiled).

    Attributes
    ----------
    states : tuple of str
        Labels of the state ``x``, shape ``(n,)``; ``n = order * len(inputs)``.
    inputs : tuple of str
        Labels of the input ``u``, shape ``(m,)``; there are ``m`` flat outputs.
    outputs : tuple of str
        Labels of the flat output ``y`` (default ``y0 ... y{m-1}``), as python-control's
        ``outputs``.
    output_units, input_units : tuple of str
        Units of each flat output and each input, e.g. ``("m", "m")``, ``("m/s^2", "rad/s")``,
        ``("rad",)``, ``("N m",)``; figures and summaries print them. Default ``""`` each
        (unknown: printed without a unit).
    planar_position : bool
        True when the flat output is a position in a plane, ``m = 2`` (a wheeled robot's
        ``(px, py)``, a planar quadrotor's ``(x, z)``): then figures also draw the path in that
        plane. Default False (e.g. joint angles: only time series).
    order : int
        Flat order ``k``: the flat input is ``v = y^(k)``.
    regular_margin : tuple of float or None
        Optional: how far each :meth:`regular` quantity is kept from 0 by the input layer's
        regularity guard (its units; ``None``: no guard by default).
    output_scale, input_scale : tuple of float or None
        Optional characteristic size of each flat output and input, in their units (a length in
        m, an angle in rad, a torque in N m): the layers divide their quadratic costs by them,
        so one default tuning serves robots whose outputs differ in units or size (``None``: 1).

    Notes
    -----
    ``forward`` and ``reverse`` are python-control's names (``control.flatsys``), restricted to
    the 0-flat case: ``z = phi(x)`` is a diffeomorphism, ``u = psi^-1(z, v)`` (theory §0).

    Examples
    --------
    A cart on a line, pushed by an acceleration: the flat output is its position, of flat order
    2, and the flat flag is the state itself.

    >>> import casadi as ca
    >>> import flatctl as fc
    >>> class Cart(fc.FlatSystem):
    ...     states = ("p", "v")
    ...     inputs = ("a",)
    ...     outputs = ("p",)
    ...     output_units, input_units = ("m",), ("m/s^2",)
    ...     order = 2
    ...
    ...     def dynamics(self, x, u):
    ...         return ca.vertcat(x[1], u[0])
    ...
    ...     def forward(self, x, u):  # (z, v) = ((p, v), a)
    ...         return x, u
    ...
    ...     def reverse(self, z, v):  # (x, u) from the flat flag
    ...         return z, v
    >>> cart = Cart()
    >>> cart.n_states, cart.n_inputs
    (2, 1)
    >>> cart.verify()  # round trips, the Brunovsky chain, affine in u: raises if one fails
    >>> print(cart.input_from_flat([0.5, 1.0], [2.0]))
    2

    A model with too few states for its flat order is refused, naming the fix:

    >>> class Unicycle(Cart):
    ...     states = ("px", "py", "theta")
    ...     inputs = ("speed", "turn")
    >>> Unicycle()
    Traceback (most recent call last):
    ...
    flatctl.errors.ConfigurationError: Unicycle is not 0-flat as declared: n = 3 states but
    order * m = 2 * 2; add a dynamic extension (theory §0)
    """

    #: Labels of the state ``x``, shape ``(n,)``; ``n = order * len(inputs)`` (0-flat).
    states: tuple[str, ...] = ()
    #: Labels of the input ``u``, shape ``(m,)``; there are as many flat outputs.
    inputs: tuple[str, ...] = ()
    #: Labels of the flat output ``y`` (default ``y0``, ``y1``, and so on), python-control's
    #: ``outputs``.
    outputs: tuple[str, ...] = ()
    #: Unit of each flat output, as in ``("m", "m")``; ``""`` (the default) when unknown.
    output_units: tuple[str, ...] = ()
    #: Unit of each input, as in ``("m/s^2", "rad/s")``; ``""`` (the default) when unknown.
    input_units: tuple[str, ...] = ()
    #: True when the flat output is a position in a plane (``m = 2``): figures draw the path.
    planar_position: bool = False
    #: Flat order ``k``: the flat input is ``v = y^(k)``; the flat state stacks ``y`` and its
    #: first ``k - 1`` derivatives.
    order: int = 0
    #: How far each :meth:`regular` quantity is kept from 0 by the input layer's regularity
    #: guard, in its units (``None``: no guard by default).
    regular_margin: tuple[float, ...] | None = None
    #: Characteristic size of each flat output (its units): the layers divide their quadratic
    #: costs by it, so one default tuning serves robots of different sizes (``None``: 1).
    output_scale: tuple[float, ...] | None = None
    #: Characteristic size of each input (its units), as :attr:`output_scale` (``None``: 1).
    input_scale: tuple[float, ...] | None = None

    def __init__(self) -> None:
        cls = type(self)
        if not self.states or not self.inputs or int(self.order) < 1:
            raise ConfigurationError(
                f"{cls.__name__} must set class attributes `states`, `inputs` (non-empty tuples) "
                f"and `order` >= 1; got states={self.states!r}, inputs={self.inputs!r}, "
                f"order={self.order!r}"
            )
        if len(self.states) != self.order * len(self.inputs):
            raise ConfigurationError(
                f"{cls.__name__} is not 0-flat as declared: n = {len(self.states)} states but "
                f"order * m = {self.order} * {len(self.inputs)}; add a dynamic extension "
                "(theory §0)"
            )
        m = len(self.inputs)
        if not self.outputs:
            self.outputs = tuple(f"y{i}" for i in range(m))
        if not self.output_units:
            self.output_units = ("",) * m
        if not self.input_units:
            self.input_units = ("",) * m
        for what in ("outputs", "output_units", "input_units"):
            value = getattr(self, what)
            if len(value) != m or not all(isinstance(v, str) for v in value):
                raise ConfigurationError(
                    f"{cls.__name__}.{what} must be {m} strings (one per input and flat output), "
                    f"got {value!r}"
                )
        if self.planar_position and m != 2:
            raise ConfigurationError(
                f"{cls.__name__}.planar_position is True but the flat output has {m} entries "
                f"{self.outputs}; a planar position has 2"
            )

    # ----------------------------------------------------------------- sizes
    @property
    def n_states(self) -> int:
        """Number of states ``n``."""
        return len(self.states)

    @property
    def n_inputs(self) -> int:
        """Number of inputs and of flat outputs ``m``."""
        return len(self.inputs)

    def signal_labels(self) -> dict[str, Any]:
        """Names and units of the flat output and the input, as a
        :class:`~flatctl.engine.result.Result`
        carries them: ``output_names``, ``output_units``, ``input_names``, ``input_units`` (lists
        of str, one per entry) and ``planar_position`` (bool)."""
        return {
            "output_names": list(self.outputs),
            "output_units": list(self.output_units),
            "input_names": list(self.inputs),
            "input_units": list(self.input_units),
            "planar_position": bool(self.planar_position),
        }

    # ------------------------------------------------------------- abstract
    @abstractmethod
    def dynamics(self, x: Any, u: Any) -> Any:
        """Plant vector field ``xdot = f(x) + g(x) u``.

        Parameters
        ----------
        x : casadi.SX or casadi.MX, shape (n, 1)
            State.
        u : casadi.SX or casadi.MX, shape (m, 1)
            Input.

        Returns
        -------
        casadi expression, shape (n, 1)
            State derivative (units of state per second).
        """

    @abstractmethod
    def forward(self, x: Any, u: Any) -> tuple[Any, Any]:
        """Flat flag of a state and input: ``(z, v)``.

        Parameters
        ----------
        x : casadi.SX, shape (n, 1)
            State.
        u : casadi.SX, shape (m, 1)
            Input.

        Returns
        -------
        z : casadi expression, shape (k m, 1)
            ``col(y, ydot, ..., y^(k-1))``; must not depend on ``u``.
        v : casadi expression, shape (m, 1)
            Flat input ``y^(k)``.
        """

    @abstractmethod
    def reverse(self, z: Any, v: Any) -> tuple[Any, Any]:
        """State and input from the flat flag: ``(x, u) = (phi^-1(z), psi^-1(z, v))``.

        Parameters
        ----------
        z : casadi.SX, shape (k m, 1)
            Flat state ``col(y, ydot, ..., y^(k-1))``.
        v : casadi.SX, shape (m, 1)
            Flat input ``y^(k)``.

        Returns
        -------
        x : casadi expression, shape (n, 1)
        u : casadi expression, shape (m, 1)
        """

    def regular(self, x: Any) -> Any | None:
        """Inequalities ``r(x) > 0`` that define where the flatness maps are defined.

        Returns ``None`` (the default) when the maps are defined everywhere; otherwise a CasADi
        column, shape ``(n_r, 1)``, each entry of which must be strictly positive.

        Parameters
        ----------
        x : casadi.SX, shape (n, 1)
            State.

        Returns
        -------
        casadi expression, shape (n_r, 1), or None
            A list or tuple of scalar expressions is stacked into a column.
        """
        return None

    # ----------------------------------------------------------------- plug-in hooks
    @classmethod
    def campaign_draw(cls, rng: np.random.Generator, t_final: float) -> Any:
        """Hook: draw this plug-in's part of a generated campaign scenario (its start,
        reference, constraints and layer settings; :class:`flatctl.scenario.draws.CampaignDraw`).

        Default: not provided (:meth:`provides_campaign_draw` is False and ``flatctl campaign``
        draws no scenario of this system; calling it raises :class:`NotImplementedError`).

        Parameters
        ----------
        rng : numpy.random.Generator
            The draw's generator.
        t_final : float
            The run's length (s).

        Returns
        -------
        flatctl.scenario.draws.CampaignDraw
        """
        raise NotImplementedError(f"{cls.__name__} provides no campaign_draw")

    @classmethod
    def provides_campaign_draw(cls) -> bool:
        """Whether the plug-in overrides :meth:`campaign_draw` (campaigns draw only those)."""
        return cls.campaign_draw.__func__ is not FlatSystem.campaign_draw.__func__  # type: ignore[attr-defined]

    def infeasibility_certificate(
        self, x0: Any, t_final: float, output_constraints: Any, input_constraints: Any
    ) -> str | None:
        """Hook: a proof, cheap to check, that no admissible input keeps the constraints from
        ``x0`` over ``[0, t_final]`` (the campaign then counts an IC-TVO failure as expected).

        Default: not provided, ``None`` (nothing proven).

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Start.
        t_final : float
            Run length (s).
        output_constraints, input_constraints : sequence of Constraint
            The problem's constraints.

        Returns
        -------
        str or None
            The reason, or ``None`` when not proven.
        """
        return None

    def regular_labels(self) -> tuple[str, ...]:
        """Names of the entries of :meth:`regular`, used in error messages."""
        return tuple(f"regular[{i}]" for i in range(self.functions["regular"].size1_out(0)))

    def reversal_time(self, z: Any, normal: Any, limits: Any, closing: Any = None) -> Any:
        """Time (s) to stop the flat output's approach to a constraint at the input limits.

        The output layer's :class:`~flatctl.layers.laws.AnticipatingBarrier` reads it (theory
        M12): the constraint closes by about ``T (r+ + (df/dt)+) / 2`` while the plant reverses
        its approach; so do the layers' defaults (:mod:`flatctl.layers.defaults`). It must read
        ``y`` and ``ydot`` only (the first ``2 m`` entries of ``z``) and ``closing``. The
        approach is the one *relative to the boundary*: ``closing``, the constraint's total time
        derivative along the plant over its gradient's norm, ``(grad f . ydot + df/dt) /
        |grad f|``, counts the boundary's own motion (a wall moving towards the plant closes
        faster than the plant's normal speed ``n . ydot``; one moving away, slower). The default,
        for any plug-in: the authority ``A = sum_j |u_j|max |n . dv/du_j|`` of the flat input
        along ``n`` at the state of the flag ``(y, ydot, 0, ..., 0)`` (the plant's own speed),
        and the bang-bang time to bring the closing speed ``v_c`` to 0 through ``j = k - 1``
        integrators of ``v``, ``T = (j! 2^{j-1} v_c+ / A)^{1/j}`` (``k = 1``: 0; ``v_c+`` a
        softplus of width 0.05 output units per s). A plug-in with a better answer overrides it
        (the WMR: its turn-around time at the turn-rate limit).

        Parameters
        ----------
        z : casadi.SX, shape (k m, 1)
            Flat state.
        normal : casadi.SX, shape (m, 1)
            Unit normal of a constraint, pointing out of the feasible set.
        limits : casadi.DM, shape (m, 1)
            The largest ``|u_j|`` the plant can apply (its input units).
        closing : casadi.SX scalar, optional
            ``v_c`` (output units per s), positive while the constraint closes. None: the
            boundary is taken as fixed, ``v_c = n . ydot``.

        Returns
        -------
        casadi.SX scalar
            ``>= 0`` (s), smooth in ``z`` and ``closing``.
        """
        k, m = self.order, self.n_inputs
        if k < 2:
            return ca.SX(0)
        flag = ca.vertcat(z[: 2 * m], ca.DM.zeros((k - 2) * m))
        x = self.state_from_flat(flag)
        u = ca.SX.sym("u", m)
        _, v = self.forward(x, u)
        gain = ca.substitute(ca.jacobian(ca.vec(v), u), u, ca.DM.zeros(m))
        along = ca.mtimes(normal.T, gain)  # 1 x m
        authority = ca.mtimes(ca.sqrt(along**2 + 1e-8), limits) + 1e-9
        vn = ca.dot(normal, z[m : 2 * m]) if closing is None else closing
        vn_plus = ca.fmax(vn, 0) + 0.05 * ca.log1p(ca.exp(-ca.fabs(vn) / 0.05))  # softplus
        j = k - 1
        return (float(math.factorial(j) * 2 ** (j - 1)) * vn_plus / authority) ** (1.0 / j)

    def sample_flat(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Draw a flat flag ``(z, v)`` for :meth:`verify`; override to stay in a regular region.

        The default draws every entry from a standard normal distribution; :meth:`verify`
        skips draws that are not regular.

        Parameters
        ----------
        rng : numpy.random.Generator
            The sampler (seeded by :meth:`verify`).

        Returns
        -------
        z : ndarray, shape (k m,)
        v : ndarray, shape (m,)
        """
        return rng.normal(size=self.order * self.n_inputs), rng.normal(size=self.n_inputs)

    # --------------------------------------------------------- given maps
    def flat_output(self, x: Any) -> Any:
        """Flat output ``y = h(x)``, shape ``(m, 1)``: the first block of :meth:`flat_state`.

        Parameters
        ----------
        x : array_like or CasADi column, shape (n,)
            State (numeric or symbolic).

        Returns
        -------
        casadi.DM, casadi.SX or casadi.MX, shape (m, 1)
        """
        return self.flat_state(x)[: self.n_inputs]

    def flat_state(self, x: Any) -> Any:
        """Flat state ``z = phi(x)``, shape ``(k m, 1)`` (theory §0).

        Parameters
        ----------
        x : array_like or CasADi column, shape (n,)
            State (numeric or symbolic).

        Returns
        -------
        casadi.DM, casadi.SX or casadi.MX, shape (k m, 1)
            ``col(y, ydot, ..., y^(k-1))``.
        """
        return self.functions["flat_state"](x)

    def state_from_flat(self, z: Any) -> Any:
        """Inverse flat state map ``x = phi^-1(z)``, shape ``(n, 1)``.

        Parameters
        ----------
        z : array_like or CasADi column, shape (k m,)
            Flat state ``col(y, ydot, ..., y^(k-1))`` (numeric or symbolic).

        Returns
        -------
        casadi.DM, casadi.SX or casadi.MX, shape (n, 1)
        """
        return self.functions["state_from_flat"](z)

    def input_from_flat(self, z: Any, v: Any) -> Any:
        """Physical input ``u = psi^-1(z, v)``, shape ``(m, 1)`` (theory M8).

        Parameters
        ----------
        z : array_like or CasADi column, shape (k m,)
            Flat state (numeric or symbolic).
        v : array_like or CasADi column, shape (m,)
            Flat input ``y^(k)``.

        Returns
        -------
        casadi.DM, casadi.SX or casadi.MX, shape (m, 1)
        """
        return self.functions["input_from_flat"](z, v)

    @property
    def functions(self) -> dict[str, ca.Function]:
        """Compiled maps, built once: ``dynamics``, ``flat_state``, ``flat_input``,
        ``state_from_flat``, ``input_from_flat``, ``regular`` (named inputs and outputs).

        Rebuilt after a parameter of the system is reassigned (:mod:`flatctl.configurable`).
        """
        cached = self.__dict__.get("_functions")
        if cached is None or cached[0] != self.version:
            self._functions = (self.version, self._build_functions())
        return self._functions[1]

    def _build_functions(self) -> dict[str, ca.Function]:
        n, m, k = self.n_states, self.n_inputs, self.order
        x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
        z, v = ca.SX.sym("z", k * m), ca.SX.sym("v", m)
        name = type(self).__name__
        xdot = self._column(self.dynamics(x, u), n, "dynamics(x, u)")
        zf, vf = self.forward(x, u)
        zf = self._column(zf, k * m, "forward(x, u)[0] (z)")
        vf = self._column(vf, m, "forward(x, u)[1] (v)")
        if ca.depends_on(zf, u):
            raise FlatnessError(
                f"{name}.forward: the flat state z depends on the input u; the system is not "
                "0-flat in this form (theory §0)"
            )
        xr, ur = self.reverse(z, v)
        xr = self._column(xr, n, "reverse(z, v)[0] (x)")
        ur = self._column(ur, m, "reverse(z, v)[1] (u)")
        reg = self.regular(x)
        if reg is None:
            reg = ca.SX(0, 1)
        elif isinstance(reg, (list, tuple)):
            reg = ca.vec(ca.vertcat(*reg))
        else:
            reg = ca.vec(ca.SX(reg) if not isinstance(reg, ca.SX) else reg)
        return {
            "dynamics": ca.Function("dynamics", [x, u], [xdot], ["x", "u"], ["xdot"]),
            "flat_state": ca.Function("flat_state", [x], [zf], ["x"], ["z"]),
            "flat_input": ca.Function("flat_input", [x, u], [vf], ["x", "u"], ["v"]),
            "state_from_flat": ca.Function("state_from_flat", [z], [xr], ["z"], ["x"]),
            "input_from_flat": ca.Function("input_from_flat", [z, v], [ur], ["z", "v"], ["u"]),
            "regular": ca.Function("regular", [x], [reg], ["x"], ["r"]),
        }

    def _column(self, expr: Any, size: int, what: str) -> Any:
        expr = ca.vec(ca.vertcat(*expr)) if isinstance(expr, (list, tuple)) else ca.vec(expr)
        if expr.numel() != size:
            raise ConfigurationError(
                f"{type(self).__name__}.{what} has {expr.numel()} entries, expected {size}"
            )
        return expr

    # ------------------------------------------------------------ checks
    def check_state(self, x: Any, t: float = 0.0, what: str = "state") -> np.ndarray:
        """Validate a numeric state: size, finiteness and regularity.

        Parameters
        ----------
        x : array_like, shape (n,)
        t : float
            Time (s), for the message.
        what : str
            What the state is, for the message (e.g. ``"initial state"``).

        Returns
        -------
        ndarray, shape (n,)

        Raises
        ------
        ConfigurationError
            Wrong size or a non-finite entry.
        SingularityError
            ``regular(x) <= 0``: the flatness maps are undefined there.
        """
        array = np.asarray(x, dtype=float).reshape(-1)
        if array.size != self.n_states:
            raise ConfigurationError(
                f"{what} of {type(self).__name__} must have {self.n_states} entries "
                f"{self.states}, got {array.size}"
            )
        if not np.all(np.isfinite(array)):
            bad = [self.states[i] for i in np.flatnonzero(~np.isfinite(array))]
            raise ConfigurationError(
                f"{what} at t = {t:g} s is not finite in {bad}: {array.tolist()}"
            )
        reg = np.asarray(self.functions["regular"](array), dtype=float).reshape(-1)
        if reg.size and np.any(reg <= 0):
            i = int(np.argmin(reg))
            raise SingularityError(
                f"{what} at t = {t:g} s is singular for {type(self).__name__}: "
                f"{self.regular_labels()[i]} = {reg[i]:.3g} must be > 0 (x = {array.tolist()})"
            )
        return array

    def verify(self, n_samples: int = 20, seed: int = 0, tol: float = 1e-8) -> None:
        """Check the flatness structure numerically at sampled regular states.

        At each sample ``(z, v)`` from :meth:`sample_flat` (kept when ``regular`` holds) with
        ``(x, u) = reverse(z, v)``, checks, in order: the round trips
        ``forward(reverse(z, v)) == (z, v)`` and ``reverse(forward(x, u)) == (x, u)``; that
        ``dz/dt`` along ``dynamics`` is the Brunovsky chain ``(z_1, ..., z_{k-1}, v)``; that
        ``dynamics`` is affine in ``u``. That ``z`` does not depend on ``u`` is checked
        structurally (exactly) when :attr:`functions` is first built, which every check uses.

        Parameters
        ----------
        n_samples : int
            Number of regular samples to check.
        seed : int
            Seed of the sampler.
        tol : float
            Tolerance on each residual, relative to ``1 + |value|``.

        Raises
        ------
        FlatnessError
            Naming the first failing check, the sample and the residual.
        """
        f = self.functions
        n, m, _k = self.n_states, self.n_inputs, self.order
        x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
        xdot = f["dynamics"](x, u)
        zx = f["flat_state"](x)
        chain = ca.Function("chain", [x, u], [ca.jtimes(zx, x, xdot), ca.jacobian(xdot, u)])
        rng = np.random.default_rng(seed)
        name = type(self).__name__
        flag = self._flag_labels()
        states = ("states", tuple(self.states))
        inputs = ("inputs", tuple(self.inputs))
        z_block = ("flat state z", flag[: _k * m])
        v_block = ("flat input v", flag[_k * m :])
        chain_labels = tuple(f"d({z})/dt" for z in flag[: _k * m])
        # np.asarray of the (n, m) Jacobian, flattened row by row: state-major
        gain_labels = tuple(f"d({s}')/d({i})" for s in self.states for i in self.inputs)
        checked, attempts = 0, 0
        while checked < n_samples:
            attempts += 1
            if attempts > 100 * n_samples:
                raise FlatnessError(
                    f"{name}.verify: only {checked} of {n_samples} samples were regular after "
                    f"{attempts} draws; override sample_flat to draw regular flat flags"
                )
            z0, v0 = self.sample_flat(rng)
            x0 = np.asarray(f["state_from_flat"](z0)).reshape(-1)
            u0 = np.asarray(f["input_from_flat"](z0, v0)).reshape(-1)
            if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(u0))):
                continue
            reg = np.asarray(f["regular"](x0)).reshape(-1)
            if reg.size and np.any(reg <= 1e-6):
                continue
            x_text = ", ".join(f"{s} = {v:.6g}" for s, v in zip(self.states, x0, strict=False))
            u_text = ", ".join(f"{s} = {v:.6g}" for s, v in zip(self.inputs, u0, strict=False))
            sample = f"sample {checked} (x: {x_text}; u: {u_text})"
            zf = np.asarray(f["flat_state"](x0)).reshape(-1)
            vf = np.asarray(f["flat_input"](x0, u0)).reshape(-1)
            self._expect(
                "forward(reverse(z, v)) == (z, v)",
                np.r_[zf, vf],
                np.r_[z0, v0],
                sample,
                tol,
                [z_block, v_block],
            )
            xr = np.asarray(f["state_from_flat"](zf)).reshape(-1)
            ur = np.asarray(f["input_from_flat"](zf, vf)).reshape(-1)
            self._expect(
                "reverse(forward(x, u)) == (x, u)",
                np.r_[xr, ur],
                np.r_[x0, u0],
                sample,
                tol,
                [states, inputs],
            )
            zdot, g0 = (np.asarray(a) for a in chain(x0, u0))
            brunovsky = np.r_[z0[m:], v0]
            self._expect(
                "dz/dt along dynamics is the Brunovsky chain",
                zdot.reshape(-1),
                brunovsky,
                sample,
                1e3 * tol,
                [("Brunovsky chain", chain_labels)],
            )
            u1 = u0 + rng.normal(size=m)
            g1 = np.asarray(chain(x0, u1)[1])
            self._expect(
                "dynamics is control-affine (dxdot/du independent of u)",
                g1.reshape(-1),
                g0.reshape(-1),
                sample,
                tol,
                [("input gain dxdot/du", gain_labels)],
            )
            checked += 1

    def _flag_labels(self) -> tuple[str, ...]:
        """Labels of the flat flag ``(z, v)``: ``y``, ``y'``, ``y''``, ``y^(3)``, ... per output."""
        m, k = self.n_inputs, self.order
        outputs = tuple(self.outputs)
        if len(outputs) != m:
            outputs = tuple(f"y{i}" for i in range(m))

        def derivative(name: str, j: int) -> str:
            return name + "'" * j if j <= 2 else f"{name}^({j})"

        return tuple(derivative(y, j) for j in range(k + 1) for y in outputs)

    def _expect(
        self,
        check: str,
        got: np.ndarray,
        want: np.ndarray,
        sample: str,
        tol: float,
        blocks: list[tuple[str, tuple[str, ...]]],
    ) -> None:
        """Raise a FlatnessError naming the block (and its entries) where ``got != want``."""
        residual = np.abs(got - want) / (1.0 + np.abs(want))
        wrong = ~np.isfinite(got) | (residual > tol)
        if not np.any(wrong):
            return
        names, entries, start = [], [], 0
        for block, labels in blocks:
            size = len(labels)
            bad = np.flatnonzero(wrong[start : start + size])
            if bad.size:
                names.append(block)
                entries += [
                    f"{labels[i]} = {got[start + i]:.6g}, expected {want[start + i]:.6g}"
                    for i in bad[:4]
                ]
            start += size
        worst = float(np.nanmax(residual)) if np.any(np.isfinite(residual)) else float("nan")
        raise FlatnessError(
            f"{type(self).__name__}.verify failed: {check}: wrong {' and '.join(names)} at "
            f"{sample}: {'; '.join(entries)} (largest relative residual {worst:.3g} > {tol:g})"
        )

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(states={self.states}, inputs={self.inputs}, order={self.order})"
        )
