"""The contract's domain: the range of inputs its data covered, and a check against it at run time.

A contract's coverage is claimed for observations like those of its data set D (collected on the
environments E'). When h reports something D never held (an offset, a gap, or a confidence
signal such as the frame's contrast beyond every value seen in D), the observation comes from
outside E' as far as the car can tell, and the guarantee says nothing about it.
:class:`InputDomain` keeps, per input column of the contract, the range of D's training pairs,
widened by a ``margin`` share of that range on both sides, and :meth:`InputDomain.outside` says
which observations leave it. The monitor (:class:`~percorr.runtime.monitor.ConsistencyMonitor`,
``domain=``) then puts the car in its fallback mode for as long as they do, and for its ``hold``
time after, and records each such step (``monitor_outside``).

Columns whose values in D are all one (a flag that never changed) are not checked: a new value
there says only that D lacked variety, and checking it would fire on every frame.

Example::

    >>> import numpy as np
    >>> dom = InputDomain.from_data(np.array([[0.0, 10.0], [1.0, 30.0]]), ("a", "b"))
    >>> dom.outside(np.array([[0.5, 20.0], [0.5, 35.0]])).tolist()
    [False, True]
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from percorr.errors import ConfigError
from percorr.types import BoolArray, FloatArray

__all__ = ["InputDomain"]


@dataclass(frozen=True, eq=False)
class InputDomain:
    """Per input column, the interval ``[lower, upper]`` an observation must lie in.

    Attributes:
        names: the contract's input columns, in its order.
        lower, upper: ``(D,)`` bounds (``-inf``/``inf`` where a column is not checked).
    """

    names: tuple[str, ...]
    lower: FloatArray
    upper: FloatArray

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.lower, dtype=np.float64), np.asarray(self.upper, dtype=np.float64)
        d = len(self.names)
        if lo.shape != (d,) or hi.shape != (d,) or np.any(np.isnan(lo)) or np.any(lo > hi):
            raise ConfigError(
                f"an input domain needs lower <= upper, one per column of {list(self.names)}"
            )
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    @classmethod
    def from_data(cls, Y: FloatArray, names: Sequence[str], *, margin: float = 0.05) -> InputDomain:
        """The range of ``Y (n, D)`` per column, widened by ``margin`` times its width on each
        side; constant columns are left unchecked (module docstring)."""
        y = np.asarray(Y, dtype=np.float64)
        if y.ndim != 2 or y.shape[1] != len(names) or y.shape[0] == 0:
            raise ConfigError(f"Y must be (n, {len(names)}) with n >= 1, got {y.shape}")
        if not np.all(np.isfinite(y)):
            raise ConfigError("Y must be finite to define an input domain")
        if not margin >= 0.0:
            raise ConfigError(f"margin must be >= 0, got {margin!r}")
        lo, hi = y.min(axis=0), y.max(axis=0)
        pad = margin * (hi - lo)
        const = hi == lo
        return cls(
            tuple(names),
            np.where(const, -np.inf, lo - pad),
            np.where(const, np.inf, hi + pad),
        )

    def outside(self, Y: FloatArray) -> BoolArray:
        """``(B,)`` observations ``Y (B, D)`` with some column outside its interval."""
        y = np.asarray(Y, dtype=np.float64)
        if y.ndim != 2 or y.shape[1] != len(self.names):
            raise ConfigError(
                f"observations must be (B, {len(self.names)}) over {list(self.names)}, "
                f"got {y.shape}"
            )
        return np.asarray(np.any((y < self.lower) | (y > self.upper), axis=1))

    def to_dict(self) -> dict[str, Any]:
        return {
            "names": list(self.names),
            "lower": [float(v) for v in self.lower],
            "upper": [float(v) for v in self.upper],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> InputDomain:
        try:
            return cls(tuple(d["names"]), np.asarray(d["lower"]), np.asarray(d["upper"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"malformed input domain record ({exc})") from exc
