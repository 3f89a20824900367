"""Anti-windup of the output layer: its target system slowed along undelivered flat inputs (M14).

While the input layer cannot deliver the nominal flat input ``v`` (a saturated turn rate, a
speed limit), the output layer's target system keeps asking for its full rate and the plant
overshoots once the limit lets go, as an integrator winds up behind a saturated actuator. An
:class:`AntiWindup` gives the output layer a state ``S`` (a symmetric ``m x m`` matrix, the
target's rate scale per flat-input direction) that contracts along the flat-input directions
not delivered and relaxes back to the identity once they are; the corrector of M7 uses the
target polynomial with its poles scaled by ``S``:

    v = -M^-1 [ sum_i a_i S^{k-i} eta_i + D0 eta_{k-1} ]

``S`` enters the corrector only (not the surrogate), so ``eta``, its predictor and ``M`` are
those of M7 / M11, and along the closed loop ``eta`` follows the *modified* target
``d eta_{k-1}/dt = -sum_i a_i S(t)^{k-i} eta_i`` whenever the nominal input is applied.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from ..configurable import Configurable, real
from ..errors import ConfigurationError

__all__ = ["AntiWindup"]


class AntiWindup(Configurable):
    """A target-rate scale ``S`` that contracts along the flat inputs the plant is not given (M14).

    With ``D = v - v_a`` the shortfall of the applied flat input ``v_a = d z_{k-1} / dt`` (the
    plant driven by the input actually applied, read through the closed loop's vector field) from
    the nominal one ``v``, and ``W = D D^T / (D^T D + (tol |v|)^2 + V0^2)`` (positive
    semi-definite, eigenvalues below 1; ``V0`` a small absolute floor),

        Sdot = r (I - S) - q (W S + S W) / 2,    q = r (1 - floor) / floor,

    ``S(0) = start I``. ``S`` stays symmetric with every eigenvalue in ``[min(floor, start), 1]``:
    along a direction whose shortfall is large it settles at ``floor``, and it returns to 1 at the
    rate ``recovery`` once the input is delivered. Along the nominal loop ``D = 0``, so
    ``S(t) = I - (1 - start) e^{-r t} I``.

    Parameters
    ----------
    floor : float
        The slowest scale of the target's poles, ``0 < floor < 1`` (dimensionless).
    recovery : float
        ``r`` (1/s): the rate at which the scale returns to 1.
    tolerance : float
        ``tol > 0``: the shortfall, relative to ``|v|``, at which ``W`` is half its limit
        (dimensionless).
    start : float
        The initial scale, ``0 < start <= 1`` (default 1: the plain target).
    directions : {"shortfall", "all", "request"}
        ``"shortfall"`` (default): ``W`` as above, the target slowed along the shortfall's
        direction only; ``"all"``: ``W = w I`` with ``w = D^T D / (D^T D + ...)``, every
        direction slowed alike while any is not delivered; ``"request"``:
        ``W = w v v^T / (v^T v + V0^2)``, the target slowed along the nominal request's own
        direction, as much as it is not delivered (docs/tuning.md, "The misaligned start").

    Raises
    ------
    ConfigurationError
        On construction or assignment, for a parameter that is not a real number or out of its
        range (the message names the parameter and the value).
    """

    DIRECTIONS = ("shortfall", "all", "request")

    def __init__(
        self,
        floor: float = 0.3,
        recovery: float = 2.0,
        tolerance: float = 0.2,
        start: float = 1.0,
        directions: str = "shortfall",
    ) -> None:
        self.floor, self.recovery = floor, recovery
        self.tolerance, self.start = tolerance, start
        self.directions = directions

    def __setattr__(self, name: str, value: Any) -> None:
        if name in ("floor", "recovery", "tolerance", "start"):
            value = real("AntiWindup", name, value)
            ok = {
                "floor": 0 < value < 1,
                "recovery": 0 < value < np.inf,
                "tolerance": 0 < value < np.inf,
                "start": 0 < value <= 1,
            }[name]
            if not ok:
                ranges = {
                    "floor": "in (0, 1)",
                    "recovery": "> 0 and finite",
                    "tolerance": "> 0 and finite",
                    "start": "in (0, 1]",
                }
                raise ConfigurationError(f"AntiWindup: {name} must be {ranges[name]}, got {value}")
        if name == "directions" and value not in self.DIRECTIONS:
            raise ConfigurationError(
                f"AntiWindup: directions must be one of {self.DIRECTIONS}, got {value!r}"
            )
        super().__setattr__(name, value)

    def size(self, system: Any) -> int:
        """``m * m`` entries: ``S`` stored column by column.

        Parameters
        ----------
        system : FlatSystem
            The plant (its input size ``m``).
        """
        return int(system.n_inputs) ** 2

    def labels(self, owner: str, system: Any) -> tuple[str, ...]:
        """``owner.S[i,j]`` per entry, column by column.

        Parameters
        ----------
        owner : str
            The layer's name.
        system : FlatSystem
            The plant.
        """
        m = int(system.n_inputs)
        return tuple(f"{owner}.S[{i},{j}]" for j in range(m) for i in range(m))

    def matrix(self, state: Any, system: Any) -> Any:
        """``S`` from its stored entries, shape (m, m).

        Parameters
        ----------
        state : casadi.SX, shape (m m, 1)
            The stored entries.
        system : FlatSystem
            The plant.
        """
        m = int(system.n_inputs)
        return ca.reshape(state, m, m)

    def correction(self, coefficients: np.ndarray, eta: list[Any], scale: Any) -> Any:
        """``sum_i a_i S^{k-i} eta_i``: the target polynomial with its poles scaled by ``S``.

        Parameters
        ----------
        coefficients : numpy.ndarray, shape (k,)
            ``a_0 .. a_{k-1}``.
        eta : list of casadi.SX, k entries of shape (m, 1)
            ``eta_0 .. eta_{k-1}``.
        scale : casadi.SX, shape (m, m)
            ``S``.
        """
        k = len(eta)
        total, power = 0, None
        for i in range(k - 1, -1, -1):  # S^{k-i}: one more factor S per step down
            power = scale if power is None else ca.mtimes(scale, power)
            total = total + float(coefficients[i]) * ca.mtimes(power, eta[i])
        return total

    def rate(self, state: Any, nominal: Any, applied: Any, floor_scale: float, system: Any) -> Any:
        """``Sdot`` (see the class), stored column by column, shape (m m, 1).

        Parameters
        ----------
        state : casadi.SX, shape (m m, 1)
            ``S``'s entries.
        nominal, applied : casadi.SX, shape (m, 1)
            The nominal flat input ``v`` and the applied one ``v_a`` (units of ``y`` / s^k).
        floor_scale : float
            ``V0`` (units of the flat input): the shortfall below which nothing contracts when
            ``v`` is near 0.
        system : FlatSystem
            The plant.
        """
        m = int(system.n_inputs)
        S = self.matrix(state, system)
        D = nominal - applied
        denom = ca.sumsqr(D) + self.tolerance**2 * ca.sumsqr(nominal) + floor_scale**2
        if self.directions == "all":
            W = ca.sumsqr(D) / denom * ca.DM.eye(m)
        elif self.directions == "request":
            # the request's own direction, as much as it is not delivered
            along = ca.mtimes(nominal, nominal.T) / (ca.sumsqr(nominal) + floor_scale**2)
            W = ca.sumsqr(D) / denom * along
        else:
            W = ca.mtimes(D, D.T) / denom
        q = self.recovery * (1.0 - self.floor) / self.floor
        Sdot = self.recovery * (ca.DM.eye(m) - S) - 0.5 * q * (ca.mtimes(W, S) + ca.mtimes(S, W))
        return ca.vec(Sdot)

    def initial(self, system: Any) -> Any:
        """``S(0) = start I``, stored column by column, shape (m m, 1).

        Parameters
        ----------
        system : FlatSystem
            The plant.
        """
        return ca.vec(self.start * ca.DM.eye(int(system.n_inputs)))

    def __repr__(self) -> str:
        return (
            f"AntiWindup(floor={self.floor:g}, recovery={self.recovery:g}, "
            f"tolerance={self.tolerance:g}, start={self.start:g}, directions={self.directions!r})"
        )
