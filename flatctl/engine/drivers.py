"""The integration drivers of a run: CVODES or the compiled Dormand-Prince pair
(:mod:`flatctl.engine.dopri5`) over the whole output grid in one call, or fixed-step RK4; rerun
in chunks after a failure so the partial result keeps every good sample; SUNDIALS' own failure
text captured from the C stderr.

A mixin of :class:`~flatctl.engine.simulate.Simulator`, which owns the state it reads.
"""

from __future__ import annotations

import atexit
import os
import re
import sys
import tempfile
from typing import Any

import casadi as ca
import numpy as np

from ..model.jit import Buffered
from .cascade import ClosedLoop
from .dopri5 import Dopri5
from .integrator import IntegratorOptions
from .loop_functions import dae_function
from .rk4 import rk4_step


class Drivers:
    """The integrators of a :class:`~flatctl.engine.simulate.Simulator`."""

    loop: ClosedLoop
    method: str
    dt: float
    options: IntegratorOptions
    functions: Any
    rk4_refine: int
    chunk_steps: int
    counts: dict[str, int]
    _steppers: dict[tuple[int, bool], Buffered | Dopri5]

    def _stepper(self, n_steps: int, guarded: bool = True) -> Buffered | Dopri5:
        """States at ``t0 + dt, ..., t0 + n dt`` from ``(X0, t0)``: a buffered call
        ``(X0, p) -> xf``, ``xf`` of shape (nX, n) (``p = (t0, 1)`` for CVODES, ``t0`` for RK4).

        CVODES integrates the guarded vector field (:meth:`ClosedLoop.guarded_rhs`) unless
        ``guarded`` is False (used only to name the constraint a failed run would cross), in one
        call over the whole output grid; compiled, the field and its Jacobian are the cached C
        library's (:mod:`flatctl.engine.loop_functions`). ``"dopri5"``: the library's
        Dormand-Prince driver on the guarded field, one C call (the unguarded step after a
        failure is CVODES')."""
        if (n_steps, guarded) in self._steppers:
            return self._steppers[(n_steps, guarded)]
        nX, h = self.loop.n_states, self.dt
        if self.method == "dopri5" and guarded:
            functions = self.functions
            stepper: Buffered | Dopri5 = Dopri5(
                functions.library, nX, n_steps, h, self.options, constants=functions.constants
            )
        elif self.method in ("cvodes", "dopri5"):
            grid = [h * (i + 1) for i in range(n_steps)]
            # The guarded field and its Jacobian come from the loop's functions (compiled or
            # not); the plain one, used only after a failure, always from the virtual machine.
            dae = self.functions.ode_call()[0] if guarded else dae_function(self.loop, False)
            flow = ca.integrator(
                "closed_loop_cvodes", "cvodes", dae, 0.0, grid, self.options.cvodes()
            )
            stepper = Buffered(
                flow, (flow.index_in("x0"), flow.index_in("p")), (flow.index_out("xf"),)
            )
        else:
            functions = self.functions
            step = rk4_step(functions.rhs_margin, nX, h, self.rk4_refine)
            roll = step.mapaccum("rk4_roll", n_steps)
            x0, p = ca.MX.sym("x0", nX), ca.MX.sym("p")
            start = ca.vertcat(x0, p, *functions.rhs_margin(x0, p))
            f = ca.Function("closed_loop_rk4", [x0, p], [roll(start)[:nX, :]])
            stepper = Buffered(f, (0, 1), (0,))
        self._steppers[(n_steps, guarded)] = stepper
        return stepper

    def _advance(
        self,
        X0: np.ndarray,
        t0: float,
        n_steps: int,
        guarded: bool = True,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """States at ``t0 + dt, ..., t0 + n dt``, shape (nX, n); RuntimeError on a failure.

        ``out``: a C-contiguous array of shape (n, nX) the states are written into (the result
        is its transpose). The integrator's counts are added to :attr:`counts`. SUNDIALS prints
        its own failure text on the C stderr; it is captured and put into the RuntimeError's
        message instead (with times shifted from the chunk's clock to the run's). The
        Dormand-Prince driver prints nothing and names the run's time itself.
        """
        stepper = self._stepper(n_steps, guarded)
        if self.method == "rk4":
            p = np.array([t0])
        elif guarded and not isinstance(stepper, Dopri5):  # with the lifted numbers, if any
            p = np.r_[t0, 1.0, self.functions.ode_call()[1]]
        else:
            p = np.array([t0, 1.0])
        if isinstance(stepper, Dopri5):
            try:
                (result,) = stepper(X0, p, out=None if out is None else [out])
            finally:
                self._count(stepper, n_steps)
            return result.T
        with _CapturedStderr() as captured:
            try:
                (result,) = stepper(X0, p, out=None if out is None else [out])
            except RuntimeError as exc:
                said = captured.text()
                self._count(stepper, n_steps)
                raise RuntimeError(
                    f"{exc}\nCVODES: {_shift_times(said, t0)}" if said else str(exc)
                ) from exc
        self._count(stepper, n_steps)
        return result.T

    def _count(self, stepper: Buffered | Dopri5, n_steps: int) -> None:
        """Add one integrator call's steps, field and Jacobian evaluations to :attr:`counts`
        (dopri5: also ``dense_rejected``, the steps it rejected because an output sample between
        their ends left a strict set)."""
        if self.method != "rk4":
            stats = stepper.stats()
            done = (stats.get("nsteps", 0), stats.get("nfevals", 0), stats.get("nlinsetups", 0))
        else:  # RK4: fixed steps (refined halvings not counted), 4 stages each
            done = (n_steps, 4 * n_steps, 0)
        for key, value in zip(("steps", "rhs", "jacobians"), done, strict=True):
            self.counts[key] += int(value)
        if isinstance(stepper, Dopri5):  # steps rejected for an output sample outside
            rejected = self.counts.get("dense_rejected", 0) + stats["ndense_rejected"]
            self.counts["dense_rejected"] = int(rejected)

    def _integrate(
        self, X0: np.ndarray, t0: float, n_total: int, progress: Any
    ) -> tuple[np.ndarray, Any]:
        """The states at every sample, shape (N, nX), and the failure (or None): all samples in
        one integrator call, written in place; after a failure, again in chunks up to it."""
        if progress is None:
            states = np.empty((n_total + 1, self.loop.n_states))
            states[0] = X0
            try:
                self._advance(X0, t0, n_total, out=states[1:])
                if np.isfinite(states).all():
                    return states, None
            except RuntimeError:
                pass
        blocks = [np.asarray(X0)[:, None]]
        done, X, failure = 0, X0, None
        while done < n_total:
            n = min(self.chunk_steps, n_total - done)
            tc = t0 + done * self.dt
            try:
                chunk = self._advance(X, tc, n)
            except RuntimeError as exc:
                # Keep every sample up to the failing one; if one step of the unguarded vector
                # field from there crosses a strict guard, no step could stay inside (the law has
                # lost authority): that sample is kept, and the run's check names the constraint.
                good, X, tc = self._sample_by_sample(X, tc, n)
                blocks.extend(good)
                crossing = self._unguarded_step(X, tc) if self.method != "rk4" else None
                if crossing is not None:
                    blocks.append(crossing)
                said = re.search(r"(?:CVODES|dopri5): at t = ([-+0-9.eE]+) s", str(exc))
                failure = (float(said.group(1)) if said else tc, X, str(exc), tc)
                break
            finite = np.all(np.isfinite(chunk), axis=0)
            if not np.all(finite):
                bad = int(np.argmin(finite))
                blocks.append(chunk[:, :bad])
                last_good = chunk[:, bad - 1] if bad else X
                failure = (
                    tc + (bad + 1) * self.dt,
                    last_good,
                    "the state became NaN or Inf",
                    tc + bad * self.dt,
                )
                break
            blocks.append(chunk)
            X = chunk[:, -1]
            done += n
            if progress is not None:
                progress(done / n_total)
        return np.hstack(blocks).T, failure

    def _unguarded_step(self, X: np.ndarray, t: float) -> np.ndarray | None:
        """The state one sample after ``(X, t)`` under the plain (unguarded) vector field, shape
        (nX, 1), if that step succeeds and leaves a strict guard; else None."""
        try:
            after = self._advance(X, t, 1, guarded=False)
        except RuntimeError:
            return None
        guards = np.asarray(
            self.loop.signals.call({"X": after[:, -1], "t": t + self.dt})["guards"], float
        ).reshape(-1)
        strict = self.loop.strict_indices()
        return after if strict and not np.all(guards[strict] < 0) else None

    def _sample_by_sample(
        self, X: np.ndarray, tc: float, n: int
    ) -> tuple[list[np.ndarray], np.ndarray, float]:
        """Advance one sample at a time from ``(X, tc)`` until a step fails (at most ``n``): the
        samples that succeeded, the last good state and its time."""
        good = []
        for _ in range(n):
            try:
                step = self._advance(X, tc, 1)
            except RuntimeError:
                break
            good.append(step)
            X, tc = step[:, -1], tc + self.dt
        return good, X, tc


_STDERR_FILES: list[Any] = []  # one temporary file per process, emptied for each call


class _CapturedStderr:
    """Redirect the process's C-level stderr (fd 2) to a temporary file for one call."""

    def __enter__(self) -> _CapturedStderr:
        if not _STDERR_FILES:
            _STDERR_FILES.append(tempfile.TemporaryFile(mode="w+b"))
            atexit.register(_STDERR_FILES[0].close)
        self._file = _STDERR_FILES[0]
        if self._file.tell() or os.fstat(self._file.fileno()).st_size:
            self._file.seek(0)
            self._file.truncate()
        sys.stderr.flush()
        self._saved = os.dup(2)
        os.dup2(self._file.fileno(), 2)
        return self

    def __exit__(self, *exc: Any) -> None:
        os.dup2(self._saved, 2)
        os.close(self._saved)

    def text(self) -> str:
        """What was written, stripped."""
        self._file.seek(0)
        return self._file.read().decode(errors="replace").strip()


def _shift_times(text: str, t0: float) -> str:
    """``At t = 0.08, ...`` on a chunk's clock -> the run's clock (first line only)."""
    line = text.splitlines()[0] if text else ""
    match = re.match(r"At t = ([-+0-9.eE]+)(.*)", line)
    if match:
        return f"at t = {t0 + float(match.group(1)):.6g} s{match.group(2)}"
    return line
