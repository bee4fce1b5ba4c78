"""The features of a window of h's observations, and the constants of environment inference
(:data:`ENV_FIELDS`, their scales and ranges). numpy only."""

from __future__ import annotations

from typing import Final

import numpy as np

from percorr.errors import ConfigError
from percorr.types import NO_LEAD_DISTANCE, SENSOR_RANGE, WEATHER_SCALE, BoolArray, FloatArray

__all__ = [
    "ENVIRONMENT_FORMAT",
    "ENV_FIELDS",
    "ENV_LIMITS",
    "ENV_SCALE",
    "FEATURE_NAMES",
    "window_features",
]

ENV_FIELDS: Final = ("fog_density", "precipitation", "sun_altitude_angle")
ENV_SCALE: Final = np.array([WEATHER_SCALE[f] for f in ENV_FIELDS])  # [%, %, deg] per field
ENV_LIMITS: Final = np.array([[0.0, 100.0], [0.0, 100.0], [-90.0, 90.0]])  # ranges per field
ENVIRONMENT_FORMAT: Final = "percorr.environment"
_SCHEMA_VERSION: Final = 1
_SHIPPED: Final = "data/environment/environment.json"

FEATURE_NAMES: Final = (
    "no_lead",
    "flicker",
    "ln_med_theta",
    "ln_med_d_L",
    "ln_mean_theta",
    "ln_mean_d_L",
    "ln_p90_theta",
    "ln_p90_d_L",
    "jump_theta",
    "jump_d_L",
    "abs_theta",
    "abs_d_L",
    "ln_med_d_F",
    "seen_triples",
    "max_d_F",
    "mean_d_F",
)
_EPS_THETA: Final = 1e-4  # [rad] floor inside the logs of theta jitter
_EPS_D_L: Final = 1e-3  # [m] floor inside the logs of d_L jitter
_EPS_D_F: Final = 1e-2  # [m] floor inside the log of d_F jitter (also its value without data)
_JUMP_THETA: Final = 0.05  # [rad] second difference counted as a jump
_JUMP_D_L: Final = 0.3  # [m]


# -- features ----------------------------------------------------------------------------------
def _masked_median(values: FloatArray, mask: BoolArray, empty: float) -> FloatArray:
    """Row-wise median of ``values (B, n)`` over ``mask``; ``empty`` where a row has no entry."""
    v = np.sort(np.where(mask, values, np.inf), axis=1)
    n = mask.sum(axis=1)
    lo = np.take_along_axis(v, np.maximum((n - 1) // 2, 0)[:, None], axis=1)[:, 0]
    hi = np.take_along_axis(v, np.maximum(n // 2, 0)[:, None], axis=1)[:, 0]
    return np.asarray(np.where(n > 0, 0.5 * (lo + hi), empty))


def window_features(Y: FloatArray) -> FloatArray:
    """``(B, K, 3)`` windows of raw observations ``(theta, d_L, d_F)`` -> ``(B, F)`` features.

    ``K >= 4``; ``d_F >= NO_LEAD_DISTANCE / 2`` means "no lead" (the :func:`lead_seen` rule).
    Feature order: :data:`FEATURE_NAMES`.
    """
    Y = np.asarray(Y, dtype=np.float64)
    if Y.ndim != 3 or Y.shape[2] != 3 or Y.shape[1] < 4:
        raise ConfigError(f"windows must have shape (B, K >= 4, 3), got {Y.shape}")
    th, dl, df = Y[..., 0], Y[..., 1], Y[..., 2]
    seen = df < 0.5 * NO_LEAD_DISTANCE
    d2t = np.abs(np.diff(th, 2, axis=1))
    d2l = np.abs(np.diff(dl, 2, axis=1))
    dfc = np.minimum(df, SENSOR_RANGE)
    s3 = seen[:, 2:] & seen[:, 1:-1] & seen[:, :-2]
    d2f = np.abs(np.diff(dfc, 2, axis=1))
    med_f = _masked_median(d2f, s3, 0.0)
    cols = [
        1.0 - seen.mean(axis=1),
        (seen[:, 1:] != seen[:, :-1]).mean(axis=1),
        np.log(np.median(d2t, axis=1) + _EPS_THETA),
        np.log(np.median(d2l, axis=1) + _EPS_D_L),
        np.log(d2t.mean(axis=1) + _EPS_THETA),
        np.log(d2l.mean(axis=1) + _EPS_D_L),
        np.log(np.percentile(d2t, 90, axis=1) + _EPS_THETA),
        np.log(np.percentile(d2l, 90, axis=1) + _EPS_D_L),
        (d2t > _JUMP_THETA).mean(axis=1),
        (d2l > _JUMP_D_L).mean(axis=1),
        np.abs(th).mean(axis=1),
        np.abs(dl).mean(axis=1),
        np.log(med_f + _EPS_D_F),
        s3.mean(axis=1),
        np.where(seen, dfc, 0.0).max(axis=1) / SENSOR_RANGE,
        np.where(seen, dfc, SENSOR_RANGE).mean(axis=1) / SENSOR_RANGE,
    ]
    return np.stack(cols, axis=1)
