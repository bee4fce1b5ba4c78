"""Environment inference online: the weather estimated every step from h's last observations,
with the out-of-E' flag (:class:`~percorr.contracts.environment.EnvironmentEstimate`).

The estimator (:class:`~percorr.contracts.environment.EnvironmentEstimator`, fitted on D)
reaches the monitor through :class:`WindowEstimator`: its window length, its pair spacing and a
batched ``predict``. numpy only.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from percorr.contracts.environment.estimate import EnvironmentEstimate
from percorr.errors import ConfigError, NotFittedError
from percorr.types import FloatArray, IntArray

__all__ = ["EnvironmentMonitor", "WindowEstimator"]


class WindowEstimator(Protocol):
    """An environment estimator over windows of ``window`` observations ``spacing`` s apart."""

    @property
    def window(self) -> int: ...

    @property
    def spacing(self) -> float: ...

    @property
    def is_fitted(self) -> bool: ...

    def predict(self, windows: FloatArray) -> EnvironmentEstimate: ...


class EnvironmentMonitor:
    """Online inference for B scenes stepping every ``dt`` seconds.

    Keeps the last ``(window - 1) * stride + 1`` observations (``stride = spacing / dt`` steps,
    which must be a whole number) and, every step, estimates from the ``window`` observations
    ``stride`` steps apart that end at the newest one. Only reads the observations it is given.
    """

    def __init__(self, estimator: WindowEstimator, dt: float) -> None:
        if not estimator.is_fitted:
            raise NotFittedError("the monitor needs a fitted EnvironmentEstimator")
        stride = round(estimator.spacing / dt)
        if stride < 1 or abs(stride * dt - estimator.spacing) > 1e-6:
            raise ConfigError(
                f"the estimator's spacing {estimator.spacing} s is not a multiple of dt = {dt} s"
            )
        self.estimator = estimator
        self.dt = float(dt)
        self.stride = int(stride)
        self.length = (estimator.window - 1) * self.stride + 1
        self._buf = np.zeros((self.length, 0, 3))
        self._count = 0
        self.last = EnvironmentEstimate.empty(0)

    def reset(self, batch: int) -> None:
        self._buf = np.zeros((self.length, batch, 3))
        self._count = 0
        self.last = EnvironmentEstimate.empty(batch)

    def select(self, rows: IntArray) -> None:
        """Keep the scenes ``rows`` (in that order); the others leave the batch."""
        self._buf = self._buf[:, rows]
        self.last = self.last.take(rows)

    def update(self, y: FloatArray) -> EnvironmentEstimate:
        """Add this step's observations ``(B, 3)``; the estimate of the latest window."""
        y = np.asarray(y, dtype=np.float64)
        if y.ndim != 2 or y.shape[1] != 3:
            raise ConfigError(f"observations must be (B, 3), got {y.shape}")
        if self._buf.shape[1] != y.shape[0]:
            self.reset(y.shape[0])
        self._buf[self._count % self.length] = y
        self._count += 1
        if self._count < self.length:
            self.last = EnvironmentEstimate.empty(y.shape[0])
            return self.last
        newest = (self._count - 1) % self.length
        idx = (newest - self.stride * np.arange(self.estimator.window - 1, -1, -1)) % self.length
        self.last = self.estimator.predict(self._buf[idx].transpose(1, 0, 2))
        return self.last
