"""Target-system coefficients: poles or characteristic coefficients, checked Hurwitz."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ConfigurationError

__all__ = ["companion", "hurwitz_coefficients"]


def hurwitz_coefficients(order: int, poles: Any = None, coefficients: Any = None) -> np.ndarray:
    """Coefficients ``a = (a_0, ..., a_{k-1})`` of ``s^k + a_{k-1} s^{k-1} + ... + a_0``.

    Parameters
    ----------
    order : int
        ``k``.
    poles : array_like, shape (k,), optional
        Roots (1/s), complex ones in conjugate pairs; all real parts < 0.
    coefficients : array_like, shape (k,), optional
        ``(a_0, ..., a_{k-1})`` directly (theory M6: ``a_i`` multiplies ``eta_i``).

    Raises
    ------
    ConfigurationError
        Wrong count, both or neither given, or a polynomial that is not Hurwitz.
    """
    if (poles is None) == (coefficients is None):
        raise ConfigurationError("give exactly one of `poles` or `coefficients`")
    if poles is not None:
        poles = np.atleast_1d(np.asarray(poles, dtype=complex))
        if poles.size != order:
            raise ConfigurationError(
                f"need {order} poles for flat order {order}, got {poles.size}: {poles.tolist()}"
            )
        poly = np.poly(poles)
        if np.max(np.abs(poly.imag)) > 1e-9 * np.max(np.abs(poly)):
            raise ConfigurationError(
                f"complex poles must come in conjugate pairs: {poles.tolist()}"
            )
        a = poly.real[1:][::-1]
    else:
        a = np.atleast_1d(np.asarray(coefficients, dtype=float))
        if a.size != order:
            raise ConfigurationError(
                f"need {order} coefficients for flat order {order}, got {a.size}"
            )
    if not np.all(np.isfinite(a)):
        raise ConfigurationError(f"target-system coefficients must be finite, got {a.tolist()}")
    roots = np.roots(np.r_[1.0, a[::-1]])
    if roots.size and np.max(roots.real) >= 0:
        raise ConfigurationError(
            "the target system is not Hurwitz: pole(s) "
            f"{[complex(np.round(r, 6)) for r in roots if r.real >= 0]} have real part >= 0 "
            f"(coefficients a_0..a_{order - 1} = {np.round(a, 6).tolist()})"
        )
    return a


def companion(a: np.ndarray) -> np.ndarray:
    """Companion matrix ``Hhat`` (k, k): ones on the superdiagonal, last row ``-a`` (M6)."""
    k = a.size
    hhat = np.zeros((k, k))
    hhat[:-1, 1:] = np.eye(k - 1)
    hhat[-1, :] = -a
    return hhat
