"""Constraints ``f(signal, t[, x]) <= 0``, convex in the signal (theory §1).

The output layer applies constraints to the flat output ``y``; the input layer to its state ``ub``,
optionally also to the plant state ``x`` (state-dependent actuator limits, theory §3).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from .configurable import Configurable
from .errors import ConfigurationError, NonConvexConstraintError
from .timevarying import VALIDATION_SAMPLES, TimeLike, TimeVarying, as_time_function

__all__ = ["Constraint", "affine_kernel"]

_AFFINE_KERNELS: dict[int, ca.Function] = {}


def affine_kernel(dim: int) -> ca.Function:
    """The kernel of affine inequalities ``a . s + b <= 0``: ``(s, p) -> p[:dim] . s + p[dim]``.

    One Function per signal size, shared by every affine constraint (half-spaces, polytope rows),
    so the barrier stacks them all into one mapped call (:meth:`Constraint.kernel`).
    """
    if dim not in _AFFINE_KERNELS:
        s, p = ca.SX.sym("s", dim), ca.SX.sym("p", dim + 1)
        _AFFINE_KERNELS[dim] = ca.Function(
            f"affine_kernel_{dim}", [s, p], [ca.dot(p[:dim], s) + p[dim]], ["s", "p"], ["f"]
        )
    return _AFFINE_KERNELS[dim]


class Constraint(Configurable, ABC):
    """A vector of inequalities ``f(signal, t[, x]) <= 0``, each convex in ``signal``.

    Subclasses implement :meth:`evaluate` with CasADi operations, and :attr:`size`.

    Attributes
    ----------
    uses_state : bool
        True when the constraint also depends on the plant state ``x`` (input layer only).
    dim : int or None
        Size of the signal it applies to, when fixed by its parameters; ``None`` if any size works.
    """

    uses_state: bool = False
    dim: int | None = None

    @property
    @abstractmethod
    def size(self) -> int:
        """Number of scalar inequalities."""

    @abstractmethod
    def evaluate(self, signal: Any, t: Any, x: Any = None) -> Any:
        """Constraint values, shape ``(size, 1)``; the set is where every entry is ``<= 0``.

        Parameters
        ----------
        signal : CasADi column, shape (m, 1)
            The constrained signal (flat output or input); :meth:`__call__` has converted it and
            checked its size against :attr:`dim`.
        t : float or CasADi scalar
            Time (s).
        x : CasADi column or array_like, optional
            The plant state, for constraints with :attr:`uses_state`.
        """

    def __call__(self, signal: Any, t: Any, x: Any = None) -> Any:
        """Evaluate ``f(signal, t[, x])`` (numbers or CasADi symbols); see :meth:`evaluate`."""
        if self.uses_state and x is None:
            raise ConfigurationError(f"{self!r} depends on the plant state; pass x")
        s = Constraint.column(signal)
        self.check_dimension(s.numel(), "the signal")
        return ca.vec(self.evaluate(s, t, x))

    def kernel(self, t: Any) -> tuple[ca.Function, Any] | None:
        """A stackable form of the constraint, or ``None`` (the default: not stackable).

        ``(kernel, P)``: ``kernel(signal, P[:, j])`` is inequality ``j`` (a scalar), with one
        kernel Function object shared by every constraint of one kind and signal size, and ``P``
        (shape ``(n_p, size)``) its parameters, numbers or expressions of ``t``. A barrier over
        many constraints of one kind then evaluates them by one mapped call instead of inlined
        copies, so the expression graph, its derivatives and the generated code stay the size of
        one kernel (:meth:`~flatctl.model.barrier.LogBarrier.of_constraints`). The values must equal
        :meth:`evaluate`'s.

        Parameters
        ----------
        t : casadi.SX
            The time symbol (s); ``P`` may depend on it and on nothing else.

        Returns
        -------
        (casadi.Function, casadi.SX) or None
        """
        return None

    def bounds(self) -> tuple[TimeVarying, TimeVarying] | None:
        """``(lower, upper)`` when the constraint is an elementwise box ``lower(t) < s <
        upper(t)`` on the whole signal, each a :class:`~flatctl.timevarying.TimeVarying` of the
        signal's size; ``None`` (the default) for any other set.

        The input layer clips its start into a box, gates and scales by its width, the NMPC
        turns it into variable bounds, results and the exported C carry it.

        Returns
        -------
        (TimeVarying, TimeVarying) or None
        """
        return None

    def validate(self, t_final: float, t0: float = 0.0, samples: int = VALIDATION_SAMPLES) -> None:
        """Check the time-varying parameters over ``[t0, t_final]`` (crossed bounds, a radius
        that turns negative), at ``samples`` equally spaced times; every run calls it before it
        starts. Default: nothing to check.

        Parameters
        ----------
        t_final : float
            End of the interval (s).
        t0 : float
            Its start (s).
        samples : int
            Number of times checked, both ends included
            (:data:`~flatctl.timevarying.VALIDATION_SAMPLES`).

        Raises
        ------
        ConfigurationError
            Naming the first time and the values where a parameter is not valid.
        """

    def state_limits(self, x: Any, t: Any) -> Any | None:
        """State inequalities ``h(x, t) < 0`` that this constraint keeps through the input.

        A state-dependent input constraint in control-barrier-function form (a speed or thrust
        limit) keeps a *state* limit only if that limit holds at the start; the input layer checks
        these values at the start and along the run. Default: none.

        Parameters
        ----------
        x : CasADi column or array_like, shape (n, 1)
            The plant state.
        t : float or CasADi scalar
            Time (s).

        Returns
        -------
        CasADi column or None
            The state inequalities, one per label of :meth:`state_limit_labels`; ``None`` (the
            default) when the constraint keeps no state limit.
        """
        return None

    def state_limit_labels(self) -> tuple[str, ...]:
        """Labels of :meth:`state_limits`."""
        return ()

    def bind(self, system: Any) -> Constraint:
        """This constraint for ``system``: a constraint that names plant entries by label (a
        speed or thrust limit) resolves them here; the layers bind every constraint to their
        plant when they are set up and built. Default: the constraint itself.

        Parameters
        ----------
        system : FlatSystem
            The plant.

        Returns
        -------
        Constraint
        """
        return self

    def labels(self) -> tuple[str, ...]:
        """A name for each inequality, used in results and error messages."""
        base = type(self).__name__
        return tuple(f"{base}[{i}]" for i in range(self.size))

    def describe(self, signal_labels: Sequence[str], t: float = 0.0) -> tuple[str, ...]:
        """Each inequality in words over the signal's own labels at time ``t`` (``"a >= -2"``).

        What a message a person reads names; :meth:`labels` stay the machine names of results.
        Default: :meth:`labels`.

        Parameters
        ----------
        signal_labels : sequence of str
            The labels of the constrained signal's entries (a plant's ``inputs`` or
            ``outputs``), in order.
        t : float
            Time (s) at which time-varying parameters are evaluated.

        Returns
        -------
        tuple of str
            One description per inequality, in the order of :meth:`labels`.
        """
        return self.labels()

    @staticmethod
    def column(value: Any) -> Any:
        """A signal or state as a CasADi column (symbols pass through, numbers become a DM).

        Parameters
        ----------
        value : array_like or casadi.SX, casadi.MX or casadi.DM
            A number or array (flattened), or a CasADi matrix (stacked column by column).

        Returns
        -------
        casadi.DM, casadi.SX or casadi.MX, shape (k, 1)
        """
        if isinstance(value, (ca.SX, ca.MX, ca.DM)):
            return ca.vec(value)
        return ca.DM(np.asarray(value, dtype=float).reshape(-1))

    @staticmethod
    def parameter(value: TimeLike | TimeVarying, name: str) -> TimeVarying:
        """Wrap a time-varying parameter (number, array or callable of the time symbol).

        Parameters
        ----------
        value : float, array_like, callable or TimeVarying
            A constant, or a callable ``value(t)`` of the time (s); a
            :class:`~flatctl.timevarying.TimeVarying` is returned as it is.
        name : str
            Name used in error messages (e.g. ``"HalfSpace.offset"``).

        Returns
        -------
        TimeVarying

        Raises
        ------
        ConfigurationError
            A constant that is not finite, or a callable that fails on a symbolic time.
        """
        return as_time_function(value, name)

    def check_dimension(self, dim: int, where: str = "") -> None:
        """Raise :class:`ConfigurationError` if the constraint does not fit a signal of ``dim``.

        Parameters
        ----------
        dim : int
            Size of the signal the constraint is applied to.
        where : str
            What the signal is, for the message (e.g. ``"the flat output"``; default
            ``"the signal"``).

        Raises
        ------
        ConfigurationError
            :attr:`dim` is set and differs from ``dim``.
        """
        if self.dim is not None and self.dim != dim:
            raise ConfigurationError(
                f"{self!r} applies to a signal of size {self.dim}, but {where or 'the signal'} "
                f"has size {dim}"
            )

    def check_convex(
        self,
        dim: int | None = None,
        *,
        n_samples: int = 32,
        seed: int = 0,
        scale: float = 3.0,
        t_range: tuple[float, float] = (0.0, 10.0),
        n_states: int | None = None,
        tol: float = 1e-9,
    ) -> None:
        """Spot check of convexity: every Hessian ``d2 f_i / d signal^2`` is PSD at samples.

        Parameters
        ----------
        dim : int, optional
            Signal size (default :attr:`dim`).
        n_samples : int
            Number of sampled points ``(signal, t[, x])``.
        seed : int
            Sampler seed.
        scale : float
            Signal and state entries are drawn uniformly in ``[-scale, scale]``.
        t_range : (float, float)
            Times are drawn uniformly in this interval (s).
        n_states : int, optional
            Plant state size, for constraints with :attr:`uses_state`.
        tol : float
            A smallest eigenvalue below ``-tol (1 + |lambda_max|)`` fails the check.

        Raises
        ------
        NonConvexConstraintError
            Naming the inequality, the point and the eigenvalue.
        """
        dim = self.dim if dim is None else dim
        if dim is None:
            raise ConfigurationError(f"{self!r}.check_convex needs the signal size `dim`")
        s, t = ca.SX.sym("s", dim), ca.SX.sym("t")
        x = ca.SX.sym("x", n_states or 0) if self.uses_state else None
        if self.uses_state and not n_states:
            raise ConfigurationError(f"{self!r} depends on the state; pass n_states")
        values = self(s, t, x)
        hessians = [ca.hessian(values[i], s)[0] for i in range(values.numel())]
        args = [s, t] + ([x] if x is not None else [])
        hess = ca.Function("constraint_hessians", args, hessians)
        rng = np.random.default_rng(seed)
        labels = self.labels()
        for _ in range(n_samples):
            point = [rng.uniform(-scale, scale, dim), rng.uniform(*t_range)]
            if x is not None:
                point.append(rng.uniform(-scale, scale, n_states))
            for i, h in enumerate(hess(*point) if len(hessians) > 1 else [hess(*point)]):
                eig = np.linalg.eigvalsh(np.asarray(h, dtype=float).reshape(dim, dim))
                if eig[0] < -tol * (1.0 + abs(eig[-1])):
                    raise NonConvexConstraintError(
                        f"{labels[i]} is not convex in its signal: the Hessian has eigenvalue "
                        f"{eig[0]:.3g} at signal = {np.round(point[0], 4).tolist()}, "
                        f"t = {point[1]:.3f} s"
                    )

    def __repr__(self) -> str:
        return f"{type(self).__name__}(size={self.size})"
