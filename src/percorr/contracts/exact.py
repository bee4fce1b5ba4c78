"""An exact preimage for perception with bounded additive error (no learning involved).

If ``y_j = h*_j(x) + e_j`` with ``e_j in [err_lower_j, err_upper_j]`` for the observed columns
``j``, the preimage of ``y`` restricted to the corresponding state columns is the box
``[y_j - err_upper_j, y_j - err_lower_j]``. This is the contract under which Theorem 1 is
checked (:mod:`percorr.studies.toy_gap`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from percorr.contracts.sets import SampleSet
from percorr.errors import ConfigError
from percorr.types import FloatArray

__all__ = ["BoundedErrorContract"]


class BoundedErrorContract:
    """``M^-1(y)`` for bounded additive observation error, as a :class:`SampleSet`.

    Args:
        x_names: the state columns covered, one per entry of ``y_columns``.
        y_columns: index in ``y`` of the observation of each covered state column.
        err_lower: lower error bound per covered column (same units as the column).
        err_upper: upper error bound per covered column.
        n_samples: N samples per set, a frozen uniform grid over the box drawn from ``rng``.
        rng: generator for the sample bank.
        rel_tol: outward widening by ``rel_tol * max(1, |y|)``, so that the box stays sound
            under floating-point rounding of ``y - e``.
    """

    def __init__(
        self,
        x_names: Sequence[str],
        y_columns: Sequence[int],
        err_lower: Sequence[float],
        err_upper: Sequence[float],
        n_samples: int,
        rng: np.random.Generator,
        rel_tol: float = 1e-9,
    ) -> None:
        self.x_names = tuple(x_names)
        self.y_columns = np.asarray(y_columns, dtype=np.int64)
        self.err_lower = np.asarray(err_lower, dtype=np.float64)
        self.err_upper = np.asarray(err_upper, dtype=np.float64)
        d = len(self.x_names)
        if not (self.y_columns.shape == self.err_lower.shape == self.err_upper.shape == (d,)):
            raise ConfigError("x_names, y_columns, err_lower and err_upper need equal lengths")
        if np.any(self.err_lower > self.err_upper):
            raise ConfigError("err_lower must not exceed err_upper")
        if n_samples < 1:
            raise ConfigError(f"n_samples must be >= 1, got {n_samples}")
        self.rel_tol = float(rel_tol)
        self._u = rng.random((n_samples, d))
        self._scale = np.maximum(self.err_upper - self.err_lower, 1e-12)

    def predict_set(self, Y: FloatArray, *, calibrated: bool = True) -> SampleSet:
        """``(B, dy)`` observations -> exact preimage boxes (``calibrated`` is ignored)."""
        yc = np.asarray(Y, dtype=np.float64)[:, self.y_columns]
        tol = self.rel_tol * np.maximum(1.0, np.abs(yc))
        lower = yc - self.err_upper - tol
        upper = yc - self.err_lower + tol
        samples = lower[:, None, :] + self._u * (upper - lower)[:, None, :]
        return SampleSet(samples, lower, upper, self.x_names, self._scale, 0.0, True)
