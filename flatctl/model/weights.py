"""The one check of a weight matrix (tracking cost, input layer's cost, NMPC stage and terminal)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ConfigurationError

__all__ = ["weight_matrix"]


def weight_matrix(
    value: Any, m: int, owner: str, name: str = "weight", *, definite: bool = True
) -> np.ndarray:
    """A weight given as a scalar, a diagonal ``(m,)`` or a matrix ``(m, m)``, checked.

    Parameters
    ----------
    value : float or array_like, shape (m,) or (m, m)
        The weight (units of the quadratic form it weighs).
    m : int
        Size of the vector it weighs.
    owner, name : str
        Who holds it and under which name (``"Tracking"``, ``"weight"``), for the messages.
    definite : bool
        Require positive definite (default); otherwise positive semidefinite.

    Returns
    -------
    ndarray, shape (m, m)
        The symmetric matrix.

    Raises
    ------
    ConfigurationError
        A non-finite value, a shape other than scalar, ``(m,)`` or ``(m, m)``, an asymmetric
        matrix, or one that is not positive (semi)definite (with its smallest eigenvalue).
    """
    w = np.asarray(value, dtype=float)
    need = "positive definite" if definite else "positive semidefinite"
    if not np.all(np.isfinite(w)):
        raise ConfigurationError(f"{owner}: {name} must be finite, got {w.tolist()}")
    if w.ndim == 0:
        w = float(w) * np.eye(m)
    elif w.ndim == 1:
        w = np.diag(w)
    if w.shape != (m, m):
        raise ConfigurationError(
            f"{owner}: {name} must be symmetric {need} ({m}x{m}), a scalar or a diagonal, with "
            f"m = {m}; got shape {w.shape}"
        )
    if not np.allclose(w, w.T):
        raise ConfigurationError(
            f"{owner}: {name} must be symmetric {need} ({m}x{m}); it is not symmetric: {w.tolist()}"
        )
    eig = np.linalg.eigvalsh(w)
    if (definite and eig[0] <= 0) or eig[0] < -1e-12 * max(1.0, abs(eig[-1])):
        raise ConfigurationError(
            f"{owner}: {name} must be symmetric {need} ({m}x{m}); smallest eigenvalue {eig[0]:.3g}"
        )
    return w
