"""The perfect observer h*: the observation read straight off the true state.

It exists for comparison (the paper's Assumption 1) and inside the corrector, which applies h* to
the chosen riskiest state. It never sees images.
"""

from __future__ import annotations

from percorr.types import SENSOR_RANGE, FloatArray, observation_from_state

__all__ = ["perfect_observer"]


def perfect_observer(x: FloatArray, sensor_range: float = SENSOR_RANGE) -> FloatArray:
    """``h*(x)``: states ``(B, 7)`` -> observations ``(B, 3)`` = (theta, d_L, d_F).

    A lead farther than ``sensor_range`` (centre to centre) is reported as not seen
    (``d_F = NO_LEAD_DISTANCE``), as a range-limited sensor would.
    """
    return observation_from_state(x, sensor_range)
