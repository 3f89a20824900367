"""A cascade exported as a self-contained C controller: header, sources, Makefile, example.

``export_c(cascade, folder)`` writes

- ``flatctl_functions.c/.h``: the closed-loop vector field, the applied input with the guards
  and the regularity values, and for each stateful input layer the functions its initial state
  needs (CasADi's generated C);
- ``flatctl_controller.c/.h``: ``flatctl_init(x0, t0)`` (the input layer's initial state in C:
  the requested input clipped into every box a margin inside, then damped Newton on
  ``sigma = 0`` with a feasibility-keeping line search), ``flatctl_update(x_measured, t)``
  (fixed-step RK4 of the closed loop from the last update, then the plant part reset to the
  measurement) and ``flatctl_input(t, u)`` (the continuous-time input between samples); every
  call returns a status code instead of crashing, and nothing is allocated after init;
- ``Makefile`` (``make``: static and shared library and the example) and ``main.c``.

The header documents the state layout, the inputs and the guards.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ..errors import ConfigurationError
from ..layers import InputTVO, OutputTVO

__all__ = ["ExportedController", "export_c", "export_functions"]

_MAX_STEP = 5e-4


@dataclass
class ExportedController:
    """What :func:`export_c` wrote.

    Attributes
    ----------
    folder : Path
    files : list of Path
    header : Path
        ``flatctl_controller.h``.
    """

    folder: Path
    files: list[Path]
    header: Path


def _dense(f: ca.Function, name: str) -> ca.Function:
    """``f`` renamed, with every output dense (the C side reads plain arrays)."""
    args = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    outs = [ca.densify(ca.SX(r)) for r in f.call(args)]
    return ca.Function(name, args, outs, f.name_in(), f.name_out())


def _stateful_inputs(loop: Any, system: Any) -> list[dict[str, Any]]:
    """For each stateful layer: its C initialiser's pieces. Only input layers (a box clip plus
    Newton on ``sigma``) are supported; another stateful layer is refused by name."""
    by_name = {layer.name: layer for layer in loop.layers}
    layers = []
    for index, (name, f, where, _) in enumerate(loop.initializers):
        layer = by_name.get(name)
        X, tt = ca.SX.sym("X", loop.n_states), ca.SX.sym("t")
        if isinstance(layer, OutputTVO) and layer.stateful:
            # the law's (and the anti-windup's) state from the plant state at t0 (M11, M14)
            outs = f.f(X, tt)
            outs = list(outs) if isinstance(outs, (list, tuple)) else [outs]
            x = dict(zip(f.f.name_out(), outs, strict=True))["x"]
            xi = layer.initial_expression(system, system.flat_state(x), tt)
            init = ca.Function(f"law_init{index}", [X, tt], [ca.vec(xi)])
            layers.append(
                {
                    "law": _dense(init, f"flatctl_law_init{index}"),
                    "offset": where.start,
                    "size": where.stop - where.start,
                }
            )
            continue
        if not isinstance(layer, InputTVO):
            raise ConfigurationError(
                f"export_c: the stateful layer {name!r} has no C initialiser (only input "
                "layers and output layers with a law are exported to C)"
            )
        ins = dict(zip(f.f.name_out(), f.f(X, tt), strict=True))
        newton = layer.initial_functions(system, "barrier_curvature" in ins)["newton"].f
        t = ca.SX.sym("t")
        boxes = [c.bounds() for c in layer.constraints if c.bounds() is not None]
        box_f = None
        if boxes:
            lows, highs = [], []
            for lower, upper in boxes:
                lo, hi = ca.vec(lower(t)), ca.vec(upper(t))
                pad = layer.margin * (hi - lo)
                lows.append(lo + pad)
                highs.append(hi - pad)
            box_f = _dense(
                ca.Function(f"flatctl_boxes{index}", [t], [ca.horzcat(*lows), ca.horzcat(*highs)]),
                f"flatctl_boxes{index}",
            )
        curvature = ca.vec(ins["barrier_curvature"]) if "barrier_curvature" in ins else ca.SX(0, 1)
        inputs = _dense(
            ca.Function(f"init{index}", [X, tt], [ins["x"], ins["u"], curvature]),
            f"flatctl_init_inputs{index}",
        )
        layers.append(
            {
                "inputs": inputs,
                "newton": _dense(newton, f"flatctl_newton{index}"),
                "boxes": box_f,
                "n_boxes": len(boxes),
                "optimal": layer.initial == "optimal",
                "offset": where.start,
            }
        )
    return layers


def export_functions(loop: Any, system: Any) -> tuple[list[ca.Function], list[dict[str, Any]]]:
    """The CasADi Functions of the C controller, and the input layers' initialiser pieces."""
    X, t = ca.SX.sym("X", loop.n_states), ca.SX.sym("t")
    sig = loop.signals(X, t)
    names = loop.signals.name_out()
    functions = [
        _dense(ca.Function("rhs", [X, t], [loop.rhs(X, t)], ["X", "t"], ["Xdot"]), "flatctl_rhs"),
        _dense(
            ca.Function(
                "outputs",
                [X, t],
                ca.cse([sig[names.index(k)] for k in ("u", "guards", "regular")]),
                ["X", "t"],
                ["u", "guards", "regular"],
            ),
            "flatctl_outputs",
        ),
    ]
    layers = _stateful_inputs(loop, system)
    for entry in layers:
        if "law" in entry:
            functions.append(entry["law"])
            continue
        functions += [entry["inputs"], entry["newton"]]
        if entry["boxes"] is not None:
            functions.append(entry["boxes"])
    return functions, layers


def _template(name: str) -> str:
    return resources.files("flatctl.deploy").joinpath("c", name).read_text()


def _fill(text: str, values: dict[str, Any]) -> str:
    for key, value in values.items():
        text = text.replace(f"@{key}@", str(value))
    leftover = re.search(r"@[A-Z_0-9]+@", text)
    if leftover:
        raise RuntimeError(f"export_c: unfilled template field {leftover.group(0)}")
    return text


def export_c(
    cascade: Any,
    folder: str | Path,
    *,
    x0: Any = None,
    t_final: float = 5.0,
    name: str | None = None,
    max_step: float = _MAX_STEP,
) -> ExportedController:
    """Write the cascade as a self-contained C controller library into ``folder``.

    Parameters
    ----------
    cascade : Cascade
    folder : str or Path
        Created if missing; the files in it are overwritten.
    x0 : array_like, shape (n,), optional
        Initial plant state of the example ``main.c`` (default zeros).
    t_final : float
        Length of the example's run (s).
    name : str, optional
        Shown in the header (e.g. the scenario's name).
    max_step : float
        Default largest RK4 step of the prediction (s; ``FLATCTL_MAX_STEP``).

    Returns
    -------
    ExportedController

    Raises
    ------
    ConfigurationError
        A stateful layer other than an input layer (no C initialiser).
    """
    loop = cascade.closed_loop
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    functions, layers = export_functions(loop, cascade.system)
    gen = ca.CodeGenerator("flatctl_functions.c", {"with_header": True})
    for f in functions:
        gen.add(f)
    gen.generate(str(folder) + "/")
    system = cascade.system
    entries = loop.entry_guards()
    labels = loop.guard_labels()
    n_guards = len(labels)
    layout = "\n".join(f" *   X[{i}] = {label}" for i, label in enumerate(loop.state_labels))
    guards = (
        "\n".join(
            f" *   [{j}] {kind} {label} of {layer}{' (relaxed)' if entries[j].relaxed else ''}"
            for j, (kind, layer, label) in enumerate(labels)
        )
        or " *   (none)"
    )
    strict = ", ".join("0" if g.relaxed else "1" for g in entries) or "0"
    if n_guards:
        strict += ", 0"
    calls = []
    for i, entry in enumerate(layers):
        if "law" in entry:
            calls.append(
                f"  status = fc_init_law(c, (fc_fun)flatctl_law_init{i}, {entry['offset']}, "
                f"{entry['size']}, t0);\n"
                "  if (status != FLATCTL_OK) return status;"
            )
            continue
        boxes = f"(fc_fun)flatctl_boxes{i}" if entry["boxes"] is not None else "0"
        calls.append(
            f"  status = fc_init_layer(c, (fc_fun)flatctl_init_inputs{i}, "
            f"(fc_fun)flatctl_newton{i}, {boxes}, {entry['n_boxes']}, "
            f"{int(entry['optimal'])}, {entry['offset']}, t0);\n"
            "  if (status != FLATCTL_OK) return status;"
        )
    work = np.array([[f.sz_arg(), f.sz_res(), f.sz_iw(), f.sz_w()] for f in functions]).max(axis=0)
    x0 = np.zeros(system.n_states) if x0 is None else np.asarray(x0, float).reshape(-1)
    values = {
        "SCENARIO": name or type(system).__name__,
        "LAYOUT": layout,
        "INPUTS": ", ".join(f"u[{i}] = {u}" for i, u in enumerate(system.inputs)),
        "GUARDS": guards,
        "NX": loop.n_states,
        "NPLANT": loop.n_plant,
        "NU": system.n_inputs,
        "NG": n_guards,
        "NR": len(loop.regular_labels),
        "MAXBOX": max([1] + [e["n_boxes"] for e in layers if "law" not in e]),
        "MAX_STEP": repr(float(max_step)),
        "SZ_ARG": int(work[0]),
        "SZ_RES": int(work[1]),
        "SZ_IW": int(work[2]),
        "SZ_W": int(work[3]),
        "STRICT": strict,
        "INIT_CALLS": "\n".join(calls),
        "X0": ", ".join(repr(float(v)) for v in x0),
        "T_FINAL": repr(float(t_final)),
    }
    written = [folder / "flatctl_functions.c", folder / "flatctl_functions.h"]
    for template, target in (
        ("controller.h.in", "flatctl_controller.h"),
        ("controller.c.in", "flatctl_controller.c"),
        ("main.c.in", "main.c"),
        ("Makefile.in", "Makefile"),
    ):
        path = folder / target
        path.write_text(_fill(_template(template), values))
        written.append(path)
    return ExportedController(folder, written, folder / "flatctl_controller.h")


def build(folder: str | Path, compiler: str | None = None) -> Path:
    """Compile an exported controller into ``libflatctl_controller.so`` and ``example`` (the
    Makefile's targets, without ``make``); returns the shared library.

    Raises
    ------
    ConfigurationError
        No C compiler, or it failed.
    """
    import subprocess

    from ..engine.compiled import find_compiler

    folder = Path(folder)
    cc = compiler or find_compiler()
    if cc is None:
        raise ConfigurationError("export build: no C compiler found (set FLATCTL_CC)")
    sources = [str(folder / "flatctl_functions.c"), str(folder / "flatctl_controller.c")]
    for args in (
        [cc, "-O3", "-fPIC", "-shared", *sources, "-o", str(folder / "libflatctl_controller.so")],
        [cc, "-O3", str(folder / "main.c"), *sources, "-o", str(folder / "example")],
    ):
        done = subprocess.run([*args, "-lm"], capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise ConfigurationError(f"export build: {cc} failed:\n{done.stderr[-3000:]}")
    return folder / "libflatctl_controller.so"


class CController:
    """An exported and built C controller loaded through :mod:`ctypes` (tests, the bench).

    Parameters
    ----------
    library : str or Path
        ``libflatctl_controller.so`` (see :func:`build`).
    n_states, n_plant, n_inputs : int
        Closed-loop state, plant state and input sizes (from the header).

    Every method returns the C status code (0: ok; see the header's ``flatctl_status``).
    """

    def __init__(self, library: str | Path, n_states: int, n_plant: int, n_inputs: int) -> None:
        import ctypes

        self._ct = ctypes
        self.lib = ctypes.CDLL(str(library))
        self.lib.flatctl_controller_size.restype = ctypes.c_size_t
        self.lib.flatctl_status_text.restype = ctypes.c_char_p
        self._buffer = ctypes.create_string_buffer(self.lib.flatctl_controller_size())
        self.n_states, self.n_plant, self.n_inputs = n_states, n_plant, n_inputs

    def _ptr(self, array: np.ndarray) -> Any:
        return array.ctypes.data_as(self._ct.POINTER(self._ct.c_double))

    @property
    def state(self) -> np.ndarray:
        """The closed-loop state at the last update (a copy), shape (n_states,)."""
        return np.frombuffer(self._buffer, dtype=np.float64, count=self.n_states).copy()

    def init(self, x0: Any, t0: float) -> int:
        """``flatctl_init``."""
        x = np.ascontiguousarray(x0, dtype=float)
        return int(self.lib.flatctl_init(self._buffer, self._ptr(x), self._ct.c_double(t0)))

    def update(self, x: Any, t: float) -> int:
        """``flatctl_update``."""
        x = np.ascontiguousarray(x, dtype=float)
        return int(self.lib.flatctl_update(self._buffer, self._ptr(x), self._ct.c_double(t)))

    def input(self, t: float) -> tuple[int, np.ndarray]:
        """``flatctl_input``: the status and the input, shape (n_inputs,)."""
        u = np.zeros(self.n_inputs)
        return int(self.lib.flatctl_input(self._buffer, self._ct.c_double(t), self._ptr(u))), u

    def set_max_step(self, max_step: float) -> int:
        """``flatctl_set_max_step``."""
        return int(self.lib.flatctl_set_max_step(self._buffer, self._ct.c_double(max_step)))

    def status_text(self, status: int) -> str:
        """``flatctl_status_text``."""
        return self.lib.flatctl_status_text(int(status)).decode()
