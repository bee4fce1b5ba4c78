"""The invariant set ``R`` as seen by the corrector: anything with a batched ``contains``."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from percorr.errors import ConfigError
from percorr.types import BoolArray, FloatArray

__all__ = ["BoxInvariantSet", "InvariantSet"]


@runtime_checkable
class InvariantSet(Protocol):
    """A (control) invariant set ``R`` inside the safe states.

    ``contains(x)`` takes ``(N, S) float64`` states (S = 7 for the ACC layout of
    :mod:`percorr.types`) and returns ``(N,) bool``.
    """

    def contains(self, x: FloatArray) -> BoolArray: ...


class BoxInvariantSet:
    """``R = {x : lower <= x <= upper}`` (closed box; ``+-inf`` leaves a column free)."""

    def __init__(self, lower: Sequence[float] | FloatArray, upper: Sequence[float] | FloatArray):
        lo = np.asarray(lower, dtype=np.float64)
        hi = np.asarray(upper, dtype=np.float64)
        if lo.ndim != 1 or lo.shape != hi.shape or lo.size == 0:
            raise ConfigError(
                f"box bounds must be 1-D and of equal length, got {lo.shape}, {hi.shape}"
            )
        if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
            raise ConfigError("box bounds must satisfy lower <= upper (no NaN)")
        self.lower = lo
        self.upper = hi

    def contains(self, x: FloatArray) -> BoolArray:
        """``(N, S) -> (N,) bool`` (any leading shape works)."""
        x = np.asarray(x, dtype=np.float64)
        return np.asarray(np.all((x >= self.lower) & (x <= self.upper), axis=-1))

    def __repr__(self) -> str:
        return f"BoxInvariantSet(lower={self.lower.tolist()}, upper={self.upper.tolist()})"
