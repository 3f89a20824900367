"""The hand tunings that the bundled scenarios replaced with ones found by ``flatctl tune``
(``tests/data/*_hand.toml``; not shipped). Tests of a mechanism that needs a sharp tuning, or of
text that only the hand tuning has (a ``c = "..."`` expression, ``c0 = 2.0``), read these, so
that retuning a bundled scenario does not silently empty them."""

from __future__ import annotations

from pathlib import Path

DATA = Path(__file__).resolve().parent / "data"

__all__ = ["hand_scenario"]


def hand_scenario(name: str) -> Path:
    """Path of the hand tuning of the bundled scenario ``name`` (``"wmr_paper"``, ...)."""
    path = DATA / f"{name}_hand.toml"
    if not path.is_file():
        known = sorted(p.stem.removesuffix("_hand") for p in DATA.glob("*_hand.toml"))
        raise FileNotFoundError(f"no hand tuning of {name!r} in {DATA}; known: {known}")
    return path
