"""Checks of constructor arguments shared by :mod:`usv_nav.map_config` and :mod:`usv_nav.env` (private).

Each check returns the value as a plain Python number (or tuple of numbers) or raises ``ValueError`` naming the
argument, its value and what is allowed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np


def check_count(name: str, value: Any, minimum: int) -> int:
    """An integer (not a bool) ``>= minimum``, as a Python ``int``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}={value!r} must be an integer >= {minimum}")
    if value < minimum:
        raise ValueError(f"{name}={value!r} must be an integer >= {minimum}")
    return int(value)


def check_real(name: str, value: Any, minimum: float | None = None, strict: bool = False) -> float:
    """A finite real number (not a bool), ``>= minimum`` (``> minimum`` if ``strict``), as a Python ``float``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}={value!r} must be a real number")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name}={value!r} must be finite")
    if minimum is not None and (number <= minimum if strict else number < minimum):
        relation = ">" if strict else ">="
        raise ValueError(f"{name}={value!r} must be {relation} {minimum}")
    return number


def check_range(name: str, value: Any) -> tuple[float, float]:
    """A pair ``(low, high)`` with ``0 < low <= high``, as a tuple of two floats."""
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)) or len(value) != 2:
        raise ValueError(f"{name}={value!r} must be a pair (low, high) with 0 < low <= high")
    low = check_real(f"{name}[0]", value[0], minimum=0.0, strict=True)
    high = check_real(f"{name}[1]", value[1], minimum=0.0, strict=True)
    if low > high:
        raise ValueError(f"{name}={value!r} must be a pair (low, high) with 0 < low <= high")
    return (low, high)
