"""Argument checks shared by the physics functions (errors name the argument)."""

from __future__ import annotations

import math


def finite(name: str, value: float) -> float:
    """``value`` as a float, or ``ValueError("name: must be finite")``."""
    if not math.isfinite(value):
        raise ValueError(f"{name}: must be finite")
    return float(value)


def positive(name: str, value: float) -> float:
    """``value`` as a float, or ``ValueError("name: must be > 0")``."""
    if finite(name, value) <= 0.0:
        raise ValueError(f"{name}: must be > 0")
    return float(value)
