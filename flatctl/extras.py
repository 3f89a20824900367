"""The optional dependencies: which extra brings which module, imported when a feature needs it.

The core install (``pip install flatctl``) runs, checks, compares and exports controllers. Two
groups of features need more and import it lazily, through :func:`import_extra`, so that a missing
package is a :class:`~flatctl.errors.MissingExtraError` naming the extra to install:

- ``flatctl[sweep]``: Dask distributed (local clusters, a scheduler address), bokeh (the Dask
  dashboard) and tqdm (progress bars) for :func:`flatctl.sweep` on more than one worker,
  ``flatctl campaign --workers N`` and the sweep bench cases;
- ``flatctl[tune]``: Optuna (the study, its TPE sampler and SQLite storage), tqdm and tomli-w (a
  tuned scenario written afresh) for ``flatctl tune``.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from .errors import MissingExtraError

__all__ = ["EXTRAS", "import_extra"]

#: The modules each extra brings (import names, not distribution names).
EXTRAS: dict[str, tuple[str, ...]] = {
    "sweep": ("dask", "distributed", "bokeh", "tqdm"),
    "tune": ("optuna", "tqdm", "tomli_w"),
}


def import_extra(module: str, extra: str, purpose: str) -> ModuleType:
    """Import ``module`` of the optional dependencies ``flatctl[extra]``.

    Parameters
    ----------
    module : str
        Import name (``"distributed"``, ``"optuna"``, ...); one of ``EXTRAS[extra]``.
    extra : str
        ``"sweep"`` or ``"tune"``.
    purpose : str
        What needs it, for the message (``"flatctl tune"``).

    Returns
    -------
    module
        The imported module.

    Raises
    ------
    MissingExtraError
        The module is not installed (names the module, the extra and the ``pip install`` line).
    """
    if module not in EXTRAS.get(extra, ()):
        raise ValueError(f"import_extra: {module!r} is not a module of flatctl[{extra}]")
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        if exc.name is not None and exc.name.split(".")[0] != module.split(".")[0]:
            raise  # the module is there but one of its own imports failed: not ours to rename
        raise MissingExtraError(module, extra, purpose) from exc
