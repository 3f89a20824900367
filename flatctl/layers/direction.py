"""Direction-preserving request of the output layer: its tracking part scaled into the box (M15).

When the nominal input ``u = psi^-1(z, v)`` asks for more than the input box gives on one input
(a turn rate at its limit), the input layer cuts that input alone and delivers the others in
full: the direction of the applied request is not the one the target system chose, and the
delivered part (for a unicycle, braking along its heading) spends progress the plant cannot
recover later. A :class:`DirectionPreserving` scales the *tracking* part of the request (the
cost's share of the law, feedback and feed-forward) by one factor ``alpha`` so that the nominal
input stays near the box, keeping the barrier's part whole (the constraints keep their push):

    v = v_B + alpha v_T,    u_B = psi^-1(z, v_B),    du = psi^-1(z, v) - u_B,
    rho = || du_j / m_j ||_p,    m_j = margin of input j left by u_B,    alpha = 1 / smax(rho),

with ``smax(rho) = 1`` for ``rho <= onset`` (the law is then exactly M11 / M14) and
``smax(rho) >= rho`` everywhere (``= rho`` for ``rho >= onset + width`` with the defaults), a C^2
blend between. No state: ``alpha`` is a
function of the flat state and time.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from ..configurable import Configurable, real
from ..errors import ConfigurationError

__all__ = ["DirectionPreserving", "smooth_max_one"]


def smooth_max_one(rho: Any, onset: float, width: float) -> Any:
    """A C^2 ``max(1, rho)``-like function: 1 for ``rho <= onset``, ``rho - onset - width / 2 + 1``
    for ``rho >= onset + width`` (``rho`` itself when ``onset + width / 2 = 1``; never below
    ``rho`` when ``onset + width / 2 <= 1``).

    With ``x = rho - onset`` in ``[0, width]``: ``1 + x^3 / w^2 - x^4 / (2 w^3)`` (value, first and
    second derivative continuous at both ends), then ``1 + w / 2 + (x - w)``.

    Parameters
    ----------
    rho : casadi.SX
        The request's size relative to the box (dimensionless, >= 0).
    onset, width : float
        Where the blend starts and how long it is (dimensionless).
    """
    x = rho - onset
    blend = 1 + x**3 / width**2 - x**4 / (2 * width**3)
    tail = 1 + width / 2 + (x - width)
    return ca.if_else(x <= 0, 1, ca.if_else(x >= width, tail, blend))


class DirectionPreserving(Configurable):
    """Scale the tracking part of the output layer's request into the input box (M15).

    Parameters
    ----------
    limits : array_like, shape (m,), optional
        ``|u_j|`` the input box allows (units of each input). Default (None): the box of the input
        layer downstream (the smallest ``min(|lower|, |upper|)`` over the reference's span).
    onset : float
        ``rho`` below which nothing is scaled (dimensionless, ``> 0``; default 0.5: the request
        at half the box).
    width : float
        Length of the blend (dimensionless, ``> 0``, with ``onset + width / 2 <= 1`` so that the
        scaled request never leaves the box by the measure ``rho``; default 1).
    power : int
        ``p`` of the norm that measures the request (even, ``>= 2``; default 8: within 9 % of the
        largest ratio for two inputs).
    reach : float
        The request is scaled into ``reach`` times the box (dimensionless, ``> 0``; default 1): the
        input layer keeps its applied input off the box's edge, so a request at the edge is
        delivered short of it, and a request beyond it saturates that input alone.
    margin : float
        The smallest margin ``m_j``, as a fraction of ``|u_j|``, left to the tracking part when the
        barrier's part alone fills input ``j`` (``0 < margin < 1``; default 0.05).

    Raises
    ------
    ConfigurationError
        On construction or assignment, for a parameter out of its range (the message names the
        parameter and the value).
    """

    def __init__(
        self,
        limits: Any = None,
        onset: float = 0.5,
        width: float = 1.0,
        power: int = 8,
        margin: float = 0.05,
        reach: float = 1.0,
    ) -> None:
        self.limits = limits
        self.reach = reach
        self.onset, self.width, self.power, self.margin = onset, width, power, margin
        if self.onset + self.width / 2 > 1:
            raise ConfigurationError(
                "DirectionPreserving: onset + width / 2 must be <= 1 (the scaled request inside "
                f"the box), got onset={self.onset:g}, width={self.width:g}"
            )

    def __setattr__(self, name: str, value: Any) -> None:
        owner = "DirectionPreserving"
        if name == "limits" and value is not None:
            try:
                if isinstance(value, (str, bytes)):
                    raise TypeError
                value = np.asarray(value, float).reshape(-1)
            except (TypeError, ValueError):
                raise ConfigurationError(
                    f"{owner}: limits must be real numbers, got {value!r}"
                ) from None
            if value.size == 0 or not np.all(np.isfinite(value) & (value > 0)):
                raise ConfigurationError(
                    f"{owner}: limits must be positive and finite, got {value.tolist()}"
                )
        if name in ("onset", "width", "margin", "reach"):
            value = real(owner, name, value)
            ok = {
                "onset": 0 < value < np.inf,
                "width": 0 < value < np.inf,
                "margin": 0 < value < 1,
                "reach": 0 < value < np.inf,
            }
            if not ok[name]:
                raise ConfigurationError(f"{owner}: {name} out of range, got {value}")
        if name == "power":
            even = isinstance(value, (int, float, np.integer)) and not isinstance(value, bool)
            if not (even and value == int(value) and value >= 2 and int(value) % 2 == 0):
                raise ConfigurationError(
                    f"{owner}: power must be an even integer >= 2, got {value!r}"
                )
            value = int(value)
        super().__setattr__(name, value)

    def alpha(self, system: Any, z: Any, v_barrier: Any, v_tracking: Any, limits: Any) -> Any:
        """``alpha`` (dimensionless, in ``(0, 1]``), a function of the flat state and time.

        Parameters
        ----------
        system : FlatSystem
            The plant (its ``input_from_flat``).
        z : casadi.SX, shape (k m, 1)
            The flat state.
        v_barrier, v_tracking : casadi.SX, shape (m, 1)
            The barrier's and the tracking part of the flat input (units of ``y`` / s^k).
        limits : numpy.ndarray, shape (m,)
            ``|u_j|`` of the box.
        """
        u_b = system.input_from_flat(z, v_barrier)
        du = system.input_from_flat(z, v_barrier + v_tracking) - u_b
        lim = ca.DM(self.reach * np.asarray(limits, float).reshape(-1))
        small = self.margin * lim
        # the margin the barrier's part leaves, smooth in u_B, never below margin * |u_j|
        room = lim - ca.sqrt(u_b**2 + (1e-3 * lim) ** 2) - small
        width = 0.1 * lim
        margin = small + width * ca.log1p(ca.exp(room / width))
        p = self.power
        rho = ca.sum1((du / margin) ** p) ** (1.0 / p)
        return 1 / smooth_max_one(rho, self.onset, self.width)

    def limits_for(self, layer: Any, system: Any, found: Any) -> np.ndarray:
        """The box's ``|u_j|``: ``limits``, else ``found`` (from the input layer downstream).

        Parameters
        ----------
        layer : OutputTVO
            The layer that asks (its name, for the message).
        system : FlatSystem
            The plant (its input size ``m``).
        found : numpy.ndarray or None, shape (m,)
            The input box's ``|u_j|`` read from the input layer downstream, if any.

        Returns
        -------
        numpy.ndarray, shape (m,)

        Raises
        ------
        ConfigurationError
            Neither is known, or the size is not ``m``.
        """
        values = self.limits if self.limits is not None else found
        if values is None:
            raise ConfigurationError(
                f"{layer.name}: DirectionPreserving needs the input box: give limits=[...] "
                "(|u| per input) or put an input layer with a box after the output layer"
            )
        values = np.broadcast_to(np.asarray(values, float).reshape(-1), (system.n_inputs,))
        return np.array(values)

    def __repr__(self) -> str:
        lim = None if self.limits is None else self.limits.tolist()
        return (
            f"DirectionPreserving(limits={lim}, onset={self.onset:g}, width={self.width:g}, "
            f"power={self.power}, margin={self.margin:g}, reach={self.reach:g})"
        )
