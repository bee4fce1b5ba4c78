"""What environment inference returns for B windows. numpy only."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from percorr.types import BoolArray, FloatArray, IntArray

__all__ = ["EnvironmentEstimate"]


@dataclass(frozen=True)
class EnvironmentEstimate:
    """Inferred environments of B windows (units of :data:`ENV_FIELDS`: %, %, deg).

    Attributes:
        mean, lower, upper: ``(B, 3)`` point estimate and interval per field (NaN if not valid).
        outside: ``(B,)`` the interval box lies entirely outside E' (False if not valid).
        hull_distance: ``(B,)`` signed facet distance of ``mean`` to E' (normalised; NaN if not
            valid). nearest: ``(B,)`` distance of ``mean`` to the nearest training environment.
        valid: ``(B,)`` a full window was available.
    """

    mean: FloatArray
    lower: FloatArray
    upper: FloatArray
    outside: BoolArray
    hull_distance: FloatArray
    nearest: FloatArray
    valid: BoolArray

    @staticmethod
    def empty(batch: int) -> EnvironmentEstimate:
        """An all-invalid estimate for ``batch`` scenes."""
        nan3 = np.full((batch, 3), np.nan)
        nan1 = np.full(batch, np.nan)
        no = np.zeros(batch, dtype=bool)
        return EnvironmentEstimate(nan3, nan3.copy(), nan3.copy(), no, nan1, nan1.copy(), no)

    def take(self, rows: IntArray) -> EnvironmentEstimate:
        """The estimates of the scenes ``rows``."""
        return EnvironmentEstimate(
            self.mean[rows],
            self.lower[rows],
            self.upper[rows],
            self.outside[rows],
            self.hull_distance[rows],
            self.nearest[rows],
            self.valid[rows],
        )

    def record(self) -> dict[str, FloatArray]:
        """Float arrays for a step record: ``env_mean``/``env_lower``/``env_upper`` ``(B, 3)``,
        ``env_outside`` ``(B,)`` (1.0 / 0.0, NaN if not valid) and ``env_hull_distance``."""
        outside = np.where(self.valid, self.outside.astype(np.float64), np.nan)
        return {
            "env_mean": self.mean,
            "env_lower": self.lower,
            "env_upper": self.upper,
            "env_outside": outside,
            "env_hull_distance": self.hull_distance,
        }
