"""Checks of a problem before it runs: the reference against the limits the cascade must keep.

From the flatness map, the input the plant needs to follow the reference exactly,
``u_r(t) = psi^-1(r, r', ..., r^(k))`` along the state ``x_r(t) = phi^-1(r, ..., r^(k-1))``, is
evaluated on a fine grid and compared with every input layer's limits; the reference itself is
compared with every output layer's constraints. Where the reference asks for more than the limits
give, or leaves a constraint, tracking will saturate or be cut short: worth knowing before a run,
and no reason to refuse it (the barriers keep the constraints). A reference run past its last
knot, and a reference through a singular point of the flatness maps, are reported too.

:meth:`flatctl.engine.cascade.Cascade.check` returns the findings as data; :func:`flatctl.simulate`
warns with them (:class:`ReferenceWarning`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..errors import FlatctlWarning

__all__ = ["Finding", "ReferenceWarning", "check_cascade", "warn_findings"]


class ReferenceWarning(FlatctlWarning):
    """The reference needs more than the limits give, leaves a constraint, or runs out."""


@dataclass(frozen=True)
class Finding:
    """One place where the reference and the problem's limits disagree.

    Attributes
    ----------
    kind : {"input limit", "state limit", "output constraint", "singular", "past last knot"}
        What was found.
    layer : str
        The layer whose limit or reference it is.
    label : str
        The limit's label (e.g. ``"Box.upper[1]"``), or the regular quantity.
    t_start, t_end : float
        The interval where it holds that contains the worst value (s).
    t_worst : float
        Where it is worst (s).
    value : float
        The worst value: a constraint value ``> 0`` (its units), or the regular quantity.
    reference_input : tuple of float
        ``u_r(t_worst)`` for an input limit, else empty.
    bound : str
        The limit in words over the signal's labels at ``t_worst`` (``"w >= -2"``, from
        :meth:`Constraint.describe`); the message names it. Empty: the message names ``label``.
    intervals : tuple of (float, float)
        Every interval where it holds (s), in time order: one finding per limit, not per
        interval.
    """

    kind: str
    layer: str
    label: str
    t_start: float
    t_end: float
    t_worst: float
    value: float
    reference_input: tuple[float, ...] = ()
    bound: str = ""
    intervals: tuple[tuple[float, float], ...] = ()

    def __str__(self) -> str:
        spans = self.intervals or ((self.t_start, self.t_end),)
        where = (
            "t = "
            + ", ".join(f"{a:.3f}-{b:.3f}" for a, b in spans)
            + f" s (worst {self.value:.3g} at {self.t_worst:.3f} s)"
        )
        limit = self.bound or self.label
        if self.kind == "input limit":
            u = ", ".join(f"{v:.3g}" for v in self.reference_input)
            return (
                f"{self.layer}: the reference needs an input beyond the limit {limit} over "
                f"{where}; exact tracking needs u = ({u}) at worst, so the input will saturate "
                "and tracking will lag"
            )
        if self.kind == "state limit":
            return (
                f"{self.layer}: the reference's state is beyond {limit} over {where}; "
                "the input layer keeps the limit, so tracking will lag there"
            )
        if self.kind == "output constraint":
            return (
                f"{self.layer}: the reference leaves the output constraint {limit} over "
                f"{where}; the barrier keeps the constraint, so tracking is cut short there"
            )
        if self.kind == "singular":
            return (
                f"{self.layer}: the reference passes where the flatness map is singular or "
                f"guarded ({self.label} = {self.value:.3g} at t = {self.t_worst:.3f} s); expect "
                "large inputs or a regularity guard taking over there"
            )
        return (
            f"{self.layer}: the run lasts to t = {self.t_end:g} s but the reference ends at its "
            f"last knot t = {self.t_start:g} s and is held constant after it"
        )


def _intervals(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, end]`` index pairs of the runs of True in ``mask``."""
    edges = np.diff(np.r_[0, mask.astype(int), 0])
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def _flag_function(system: Any, reference: Any) -> ca.Function:
    """``t -> (x_r, u_r, regular(x_r))`` through the flatness maps, by AD of the reference."""
    k = system.order
    t = ca.SX.sym("t")
    derivatives = [ca.vec(ca.SX(reference(t)))]
    for _ in range(k):
        derivatives.append(ca.jacobian(derivatives[-1], t))
    z, v = ca.vertcat(*derivatives[:k]), derivatives[k]
    x = system.state_from_flat(z)
    u = system.input_from_flat(z, v)
    regular = system.functions["regular"](x)
    return ca.Function("reference_flag", [t], [x, u, regular], ["t"], ["x", "u", "regular"])


def check_cascade(cascade: Any, t0: float, t_final: float, dt: float = 1e-3) -> list[Finding]:
    """The reference findings of a cascade over ``[t0, t_final]`` (see the module docstring).

    Parameters
    ----------
    cascade : Cascade
        The controller and its plant.
    t0, t_final : float
        The run's interval (s).
    dt : float
        Grid spacing (s); at most 20 001 points are used.

    Returns
    -------
    list of Finding
        Empty when the reference fits every limit.
    """
    loop = cascade.closed_loop
    system = cascade.system
    outs, ins = loop.layers_of("output"), loop.layers_of("input")
    n = int(min(20001, max(2, round((t_final - t0) / dt) + 1)))
    times = np.linspace(t0, t_final, n)
    findings: list[Finding] = []
    for out in outs:
        reference = out.cost.reference
        if reference is None:
            continue
        end = reference.end_time
        if end is not None and t_final > end + 1e-12:
            findings.append(
                Finding("past last knot", out.name, "reference", end, t_final, t_final, 0.0)
            )
        flag = _flag_function(system, reference)
        xs, us, regular = (np.asarray(a, float).T for a in flag.map(n)(times.reshape(1, -1)))
        t_sym, y_sym = ca.SX.sym("t"), ca.SX.sym("y", system.n_inputs)
        values = out.constraint_values(y_sym, t_sym)
        if values.numel():
            f = ca.Function("ref_constraints", [y_sym, t_sym], [values]).map(n)
            refs = np.asarray(reference.numeric(times), float)
            vals = np.asarray(f(refs.T, times.reshape(1, -1)), float).T
            findings += _exceedances(
                "output constraint", out.name, out.constraint_labels(), times, vals, None
            )
        labels = system.regular_labels()
        if regular.size:
            bad = ~np.isfinite(us).all(axis=1) | (regular <= 0).any(axis=1)
            for a, b in _intervals(bad):
                row = regular[a : b + 1]
                j = int(np.nanargmin(np.nanmin(row, axis=0)))
                i = a + int(np.nanargmin(row[:, j]))
                findings.append(
                    Finding(
                        "singular",
                        out.name,
                        labels[j],
                        float(times[a]),
                        float(times[b]),
                        float(times[i]),
                        float(regular[i, j]),
                    )
                )
        finite = np.isfinite(us).all(axis=1) & np.isfinite(xs).all(axis=1)
        for inp in ins:
            u_s, x_s = ca.SX.sym("u", system.n_inputs), ca.SX.sym("x", system.n_states)
            rows, labels, kinds, words = [], [], [], []
            for c in inp.all_constraints(system):
                limits = c.state_limits(x_s, t_sym)
                if limits is not None and limits.numel():
                    # a state limit kept through the input (a CBF): check the limit itself
                    rows.append(limits)
                    labels += list(c.state_limit_labels())
                    kinds += ["state limit"] * limits.numel()
                    words += [None] * limits.numel()
                else:
                    rows.append(c(u_s, t_sym, x_s if c.uses_state else None))
                    labels += list(c.labels())
                    kinds += ["input limit"] * c.size
                    words += [
                        lambda t, c=c, i=i: c.describe(system.inputs, t)[i] for i in range(c.size)
                    ]
            if not rows:
                continue
            f = ca.Function("ref_limits", [u_s, t_sym, x_s], [ca.vertcat(*rows)]).map(n)
            # rows where the map is singular are reported above; evaluate the rest only
            safe_u = np.where(finite[:, None], us, 0.0)
            safe_x = np.where(finite[:, None], xs, 0.0)
            with np.errstate(invalid="ignore"):
                vals = np.asarray(f(safe_u.T, times.reshape(1, -1), safe_x.T), float).T
            vals[~finite] = -np.inf
            for kind in ("input limit", "state limit"):
                cols = [j for j, k in enumerate(kinds) if k == kind]
                findings += _exceedances(
                    kind,
                    inp.name,
                    tuple(labels[j] for j in cols),
                    times,
                    vals[:, cols],
                    us,
                    [words[j] for j in cols],
                )
    return findings


def _exceedances(
    kind: str,
    layer: str,
    labels: tuple[str, ...],
    times: np.ndarray,
    values: np.ndarray,
    inputs: np.ndarray | None,
    words: list[Any] | None = None,
) -> list[Finding]:
    """One finding per limit exceeded, with every interval where it is and its worst point."""
    found = []
    for j, label in enumerate(labels):
        spans = _intervals(values[:, j] > 0)
        if not spans:
            continue
        i = int(np.argmax(np.where(values[:, j] > 0, values[:, j], -np.inf)))
        a, b = next((a, b) for a, b in spans if a <= i <= b)
        describe = words[j] if words is not None else None
        found.append(
            Finding(
                kind,
                layer,
                label,
                float(times[a]),
                float(times[b]),
                float(times[i]),
                float(values[i, j]),
                tuple(float(v) for v in inputs[i]) if inputs is not None else (),
                bound=describe(float(times[i])) if describe is not None else "",
                intervals=tuple((float(times[p]), float(times[q])) for p, q in spans),
            )
        )
    return found


def warn_findings(findings: list[Finding], stacklevel: int = 3) -> None:
    """Warn once per finding with :class:`ReferenceWarning`.

    Parameters
    ----------
    findings : list of Finding
        From :func:`check_cascade`.
    stacklevel : int
        Passed to :func:`warnings.warn`.
    """
    for finding in findings:
        warnings.warn(str(finding), ReferenceWarning, stacklevel=stacklevel)
