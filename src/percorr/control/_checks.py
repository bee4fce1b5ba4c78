"""Validation helpers for the control parameter dataclasses."""

from __future__ import annotations

import math

import numpy as np

from percorr.errors import ConfigError


def is_finite_number(value: object) -> bool:
    """True for a finite real number (``bool`` excluded)."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        return False
    return math.isfinite(float(value))


def check_number(name: str, value: object, *, positive: bool) -> None:
    """Raise :class:`ConfigError` unless ``value`` is finite and > 0 (or >= 0)."""
    ok = is_finite_number(value)
    if ok:
        x = float(value)  # type: ignore[arg-type]
        ok = x > 0.0 if positive else x >= 0.0
    if not ok:
        kind = "positive" if positive else "non-negative"
        raise ConfigError(f"{name} must be a {kind} finite number, got {value!r}")
