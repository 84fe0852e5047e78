"""Checks of user-supplied numbers, shared by every config: each raises
:class:`~recon.errors.InputError` naming the setting, what it expects and what it got.

``bool`` is an ``int`` subclass in Python; a flag given where a count belongs is a
mistake, not 1, so none of these accepts one as a number.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .errors import InputError

__all__ = ["is_int", "is_number", "is_finite_number", "check_int", "check_interval", "check_bool", "positive"]


def is_int(value: Any) -> bool:
    """A Python or numpy integer, not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def is_number(value: Any) -> bool:
    """A Python or numpy real number (inf and NaN included), not a bool."""
    return is_int(value) or isinstance(value, (float, np.floating))


def is_finite_number(value: Any) -> bool:
    return is_number(value) and math.isfinite(float(value))


def check_int(name: str, value: Any, minimum: int, optional: bool = False) -> None:
    """``value`` is an integer >= ``minimum`` (or None, when ``optional``)."""
    if value is None and optional:
        return
    if not is_int(value) or value < minimum:
        expected = f"an integer >= {minimum}" + (" or None (off)" if optional else "")
        raise InputError(f"{name} must be {expected}; got {value!r}")


def check_interval(name: str, value: Any, lo: float, hi: float, *, lo_open: bool, hi_open: bool,
                   optional: bool = False) -> None:
    """``value`` is a finite number in the interval from ``lo`` to ``hi``, each end
    open or closed (or None, when ``optional``)."""
    if value is None and optional:
        return
    ok = is_finite_number(value) and (lo < value if lo_open else lo <= value) and (value < hi if hi_open else value <= hi)
    if not ok:
        interval = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        kind = "the open interval " if lo_open and hi_open else ""
        raise InputError(f"{name} must be a number in {kind}{interval}" + (" or None (off)" if optional else "")
                         + f"; got {value!r}")


def check_bool(name: str, value: Any) -> None:
    if not isinstance(value, (bool, np.bool_)):
        raise InputError(f"{name} must be True or False; got {value!r}")


def positive(name: str, value: Any) -> float:
    """``value`` as a float, which must be finite and > 0."""
    if not is_number(value) or not (math.isfinite(float(value)) and value > 0):
        raise InputError(f"{name}: expected a positive finite number, got {value}")
    return float(value)
