"""Simulation results: arrays, metrics, and atomic save / load."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigurationError
from ..jsonfile import json_default

__all__ = ["Deferred", "Result", "Signals", "grid_steps"]

_ARRAYS = (
    "times",
    "states",
    "controller_states",
    "y",
    "reference",
    "u",
    "u_nominal",
    "output_constraints",
    "input_constraints",
    "c_output",
    "c_input",
    "eta",
    "sigma",
    "input_lower",
    "input_upper",
    "output_lower",
    "output_upper",
)


class Deferred:
    """A Result field computed when first read (then stored): for the costly diagnostics.

    Parameters
    ----------
    compute : callable
        ``() -> ndarray``, the field's value.
    name : str
        The field, for ``repr``.
    """

    __slots__ = ("compute", "name")

    def __init__(self, compute: Any, name: str) -> None:
        self.compute, self.name = compute, name

    def __repr__(self) -> str:
        return f"Deferred({self.name})"


class Signals(Mapping):
    """``"layer.monitor" -> array`` (one row per sample) for every monitor of every layer.

    Values that are costly to evaluate (the gradient stacks) are computed when first read and
    kept, like the :class:`Result` fields.

    Parameters
    ----------
    values : mapping of str to numpy.ndarray or Deferred
        The signals.
    """

    def __init__(self, values: Mapping[str, Any] | None = None) -> None:
        self._values: dict[str, Any] = dict(values or {})

    def __getitem__(self, name: str) -> np.ndarray:
        value = self._values[name]
        if type(value) is Deferred:
            value = self._values[name] = value.compute()
        return value

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Mapping) or set(self) != set(other):
            return False
        return all(_same(self[k], other[k]) for k in self)

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"Signals({sorted(self._values)})"


def _same(a: Any, b: Any) -> bool:
    """Equality for Result fields: arrays by value (NaN equal to NaN), the rest by ``==``."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape:
            return False
        if a.dtype.kind in "fc" or b.dtype.kind in "fc":
            return bool(np.array_equal(a, b, equal_nan=True))
        return bool(np.array_equal(a, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


@dataclass(eq=False)
class Result:
    """One closed-loop run, sampled on an output grid.

    Attributes
    ----------
    times : ndarray, shape (N,)
        Sample times (s).
    states : ndarray, shape (N, n)
        Plant state.
    controller_states : ndarray, shape (N, q)
        Controller (layer) states, e.g. the input layer's ``ub``.
    y : ndarray, shape (N, m)
        Flat output.
    reference : ndarray, shape (N, m)
        Tracked reference (NaN when the cost has none).
    u : ndarray, shape (N, m)
        Applied input (``ub`` with an input layer).
    u_nominal : ndarray, shape (N, m)
        Nominal input ``ur`` of the output layer (M8); NaN for a baseline.
    output_constraints, input_constraints : ndarray, shape (N, p), (N, q)
        Constraint values; strictly negative means strictly feasible.
    c_output, c_input : ndarray, shape (N,)
        Barrier penalties ``c(t)``, ``c_u(t)`` (NaN without such a layer).
    eta : ndarray, shape (N, k m)
        Output-layer gradient stack ``(eta_0, ..., eta_{k-1})`` (M6).
    sigma : ndarray, shape (N, m)
        Input-layer gradient ``sigma`` (M9).
    input_lower, input_upper : ndarray, shape (N, m)
        Box input bounds over time, for plots (NaN where there is none).
    output_lower, output_upper : ndarray, shape (N, m) or (0, 0)
        Box bounds on the flat output over time, for plots (NaN where there is none; empty when
        the controller gives none).
    output_labels, input_labels, state_labels : list of str
        Column names of the constraint values and of the states.
    output_names, input_names : list of str
        Names of the flat output's and the input's entries (the plug-in's ``outputs``,
        ``inputs``).
    output_units, input_units : list of str
        Their units (the plug-in's; ``""`` where unknown).
    planar_position : bool
        The flat output is a position in a plane (the plug-in's flag): figures draw the path.
    meta : dict
        Run information: system, controller, method, tolerances; ``wall_s`` is the controller's
        cost of the run (s): initialisation and closed-loop integration for IC-TVO, solves and
        plant integration for a baseline; ``total_s`` adds building this Result (evaluating the
        signals on the output grid and checking feasibility).
    constraint_field : dict
        For 2-D flat outputs: output-constraint values on a plane grid at a few times
        (``xs``, ``ys``, ``times``, ``values`` of shape (T, P, G, G)), for drawing moving sets.
    signals : Signals
        ``"layer.monitor" -> array`` of shape (N, size) for every monitor of every layer (user
        layers included), e.g. ``"output_tvo.eta"``, ``"input_tvo.sigma"``; empty for a
        baseline.

    Notes
    -----
    ``u_nominal``, ``eta`` and ``sigma`` of a simulated cascade cost as much to evaluate as all
    the other signals together; they are computed when first read (a :class:`Deferred` until
    then) and kept. Reading, saving or comparing a Result always gives arrays; ``==`` compares
    every array by value (NaN equal to NaN), the labels and ``meta``.

    Examples
    --------
    >>> import flatctl as fc
    >>> from flatctl.systems import DoubleIntegrator
    >>> cascade = fc.Cascade(
    ...     DoubleIntegrator(dims=1),
    ...     [fc.OutputTVO(fc.Tracking(fc.ConstantReference([1.0])), poles=[-2.0, -2.0])],
    ... )
    >>> result = fc.simulate(cascade, [0.0, 0.0], 2.0, jit=False)
    >>> result.times.shape, result.y.shape, result.u.shape  # 1 kHz samples
    ((2001,), (2001, 1), (2001, 1))
    >>> result.output_units, result.rmse_units()
    (['m'], 'm')
    >>> sorted(result.summary())[:4]
    ['max_violation', 'rmse', 'rmse_units', 'samples']
    >>> loaded = fc.Result.load(result.save("cart.npz"))  # arrays, labels and meta
    >>> loaded == result
    True
    """

    times: np.ndarray
    states: np.ndarray
    controller_states: np.ndarray
    y: np.ndarray
    reference: np.ndarray
    u: np.ndarray
    u_nominal: np.ndarray
    output_constraints: np.ndarray
    input_constraints: np.ndarray
    c_output: np.ndarray
    c_input: np.ndarray
    eta: np.ndarray
    sigma: np.ndarray
    input_lower: np.ndarray
    input_upper: np.ndarray
    output_lower: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    output_upper: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    output_labels: list[str] = field(default_factory=list)
    input_labels: list[str] = field(default_factory=list)
    state_labels: list[str] = field(default_factory=list)
    input_names: list[str] = field(default_factory=list)
    output_names: list[str] = field(default_factory=list)
    output_units: list[str] = field(default_factory=list)
    input_units: list[str] = field(default_factory=list)
    planar_position: bool = False
    meta: dict[str, Any] = field(default_factory=dict)
    constraint_field: dict[str, np.ndarray] = field(default_factory=dict)
    signals: Signals = field(default_factory=Signals)

    def __post_init__(self) -> None:
        if not isinstance(self.signals, Signals):
            self.signals = Signals(self.signals)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Result):
            return NotImplemented
        return all(
            _same(getattr(self, f.name), getattr(other, f.name))
            for f in fields(self)
            if f.name != "constraint_field"
        ) and _same(self.field(), other.field())

    __hash__ = None  # type: ignore[assignment]

    def __getattribute__(self, name: str) -> Any:
        value = object.__getattribute__(self, name)
        if type(value) is Deferred:  # a diagnostic not read yet: evaluate it once, keep it
            value = value.compute()
            object.__setattr__(self, name, value)
        return value

    # ---------------------------------------------------------------- metrics
    def rmse(self) -> float:
        """Root-mean-square tracking error ``sqrt(mean_t ||y - r||^2)`` (units of ``y``)."""
        if self.reference.size == 0 or np.all(np.isnan(self.reference)):
            return float("nan")
        err = np.sum((self.y - self.reference) ** 2, axis=1)
        return float(np.sqrt(np.mean(err)))

    def max_violation(self) -> float:
        """Largest constraint value over the run; negative means strictly feasible throughout.

        Returns ``-inf`` when the run has no constraint.
        """
        values = [a for a in (self.output_constraints, self.input_constraints) if a.size]
        if not values:
            return float("-inf")
        return float(max(np.max(a) for a in values))

    def set_field_source(self, source: Any) -> None:
        """Give a callable that computes :attr:`constraint_field` when first needed.

        Parameters
        ----------
        source : callable
            ``() -> dict`` of str to numpy.ndarray, the field (``xs``, ``ys``, ``times``,
            ``values``); called once, by :meth:`field`, and only if :attr:`constraint_field` is
            still empty then.
        """
        self._field_source = source

    def field(self) -> dict[str, np.ndarray]:
        """:attr:`constraint_field`, computed on first use (plots, save) rather than per run."""
        source = getattr(self, "_field_source", None)
        if not self.constraint_field and source is not None:
            self.constraint_field = source()
            self._field_source = None
        return self.constraint_field

    def truncated(self, n: int) -> Result:
        """The first ``n`` samples (for a partial result).

        Parameters
        ----------
        n : int
            Number of samples kept (a slice ``[:n]`` of every per-sample array and signal).

        Returns
        -------
        Result
            A new Result with ``meta["partial"] = True``; labels and the constraint field are
            shared with this one.
        """
        kwargs = {f.name: getattr(self, f.name) for f in fields(self)}
        for name in _ARRAYS:
            kwargs[name] = kwargs[name][:n]
        kwargs["meta"] = dict(self.meta, partial=True)
        kwargs["signals"] = Signals({k: v[:n] for k, v in self.signals.items()})
        return Result(**kwargs)

    def rmse_units(self) -> str:
        """Units of :meth:`rmse`: the flat output's unit when its entries share one, the units
        joined by ``", "`` when they differ, ``""`` when unknown."""
        units = list(dict.fromkeys(u for u in self.output_units if u))
        return ", ".join(units)

    def summary(self) -> dict[str, Any]:
        """Metrics as a JSON-ready dict: rmse (in ``rmse_units``, the flat output's units),
        max_violation, wall_s, samples."""
        return {
            "rmse": self.rmse(),
            "rmse_units": self.rmse_units(),
            "max_violation": self.max_violation(),
            "wall_s": self.meta.get("wall_s"),
            "samples": int(self.times.size),
        }

    # ---------------------------------------------------------------- figures
    def plot(self, path: str | os.PathLike | None = None, *, title: str | None = None) -> list[Any]:
        """Figures of the run (see :func:`flatctl.plotting.plot_result`): each output against time
        with its reference and constraints (``<path>_outputs.png``), the inputs with their bounds
        (``<path>_inputs.png``, the paper's Fig. 3) and, where the plug-in says its outputs are a
        planar position, the path in the plane with the moving constraint
        (``<path>_trajectory.png``, Fig. 2).

        Parameters
        ----------
        path : str or os.PathLike, optional
            Prefix of the PNG files (missing parent directories are created); default: draw
            only, write nothing.
        title : str, optional
            Title of the figures.

        Returns
        -------
        list of matplotlib.figure.Figure
        """
        from .. import plotting

        return plotting.plot_result(self, path, title=title)

    # ---------------------------------------------------------------- files
    def save(self, path: str | os.PathLike) -> Path:
        """Write an ``.npz`` file atomically (temporary file in the same folder, then rename).

        Every array, the labels, ``meta`` (as JSON), the constraint field (computed now if it is
        deferred) and every signal are written.

        Parameters
        ----------
        path : str or os.PathLike
            The file (its suffix is replaced by ``.npz``; missing parent directories are
            created).

        Returns
        -------
        pathlib.Path
            The file written.
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        payload = {name: np.asarray(getattr(self, name)) for name in _ARRAYS}
        text = {
            "output_labels": self.output_labels,
            "input_labels": self.input_labels,
            "state_labels": self.state_labels,
            "input_names": self.input_names,
            "output_names": self.output_names,
            "output_units": self.output_units,
            "input_units": self.input_units,
            "planar_position": self.planar_position,
            "meta": self.meta,
        }
        payload["_json"] = np.array(json.dumps(text, default=json_default))
        for key, value in self.field().items():
            payload[f"_field_{key}"] = np.asarray(value)
        for key, value in self.signals.items():
            payload[f"_signal_{key}"] = np.asarray(value)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as handle:
                np.savez(handle, **payload)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> Result:
        """Read a file written by :meth:`save`.

        Parameters
        ----------
        path : str or os.PathLike
            The ``.npz`` file.

        Returns
        -------
        Result
            The saved arrays, labels, ``meta`` (as read back from JSON), constraint field and
            signals.
        """
        with np.load(Path(path), allow_pickle=False) as data:
            arrays = {name: data[name] for name in _ARRAYS if name in data.files}
            text = json.loads(str(data["_json"]))
            cfield = {k[len("_field_") :]: data[k] for k in data.files if k.startswith("_field_")}
            signals = {
                k[len("_signal_") :]: data[k] for k in data.files if k.startswith("_signal_")
            }
        return cls(**arrays, **text, constraint_field=cfield, signals=Signals(signals))


def grid_steps(t0: float, t_final: float, dt: float, who: str = "simulate") -> int:
    """Number of output steps ``n`` with ``t0 + n dt = t_final`` (s); a run ends exactly there.

    Raises
    ------
    ConfigurationError
        If ``t_final`` is not on the grid ``t0 + k dt`` (to 1e-9 relative): the run would end
        early or late without notice.
    """
    n = round((t_final - t0) / dt)
    if n < 1 or abs(t0 + n * dt - t_final) > 1e-9 * max(1.0, abs(t_final)):
        raise ConfigurationError(
            f"{who}: t_final = {t_final:.12g} s is not on the output grid t0 + k dt "
            f"(t0 = {t0:g} s, dt = {dt:g} s): the run would end at {t0 + max(n, 0) * dt:.12g} s "
            "instead; choose t_final on the grid or another dt"
        )
    return n
