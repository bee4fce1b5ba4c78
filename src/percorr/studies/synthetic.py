"""A synthetic data set D with heteroscedastic, multi-modal perception errors.

Generative model (all draws independent per pair; CARLA weather names for e):

* State: ``p_E ~ U(0, 500)`` m, ``v_E, v_F ~ U(5, 25)`` m/s, ``d_F ~ U(6, 80)`` m,
  ``p_F = p_E + d_F``, ``theta ~ N(0, 0.05^2)`` clipped to +-0.3 rad, ``d_L ~ U(-1.2, 1.2)`` m.
* Environment: ``fog_density, precipitation ~ U(0, 100)`` [%], ``sun_altitude_angle ~
  U(-90, 90)`` [deg]; darkness ``k = clip(-sun_altitude_angle / 90, 0, 1)``, ``f = fog / 100``,
  ``r = precipitation / 100``.
* Observation ``y = h*(x) + error``:

  - ``theta``: ``N(0, (0.01 + 0.04 f)^2)`` rad (heteroscedastic in fog);
  - ``d_L``: with probability ``0.05 + 0.3 r`` the lane detector locks onto a wrong line and the
    offset is shifted by ``+-0.6`` m (sign fair), otherwise ``N(0, (0.05 + 0.25 f)^2)`` m - a
    bimodal error whose mixture weight grows with rain;
  - ``d_F``: with probability ``0.1 + 0.4 k`` a mis-sized detection reports ``1.25 d_F``,
    otherwise ``N(0, (0.02 d_F (1 + 3 f))^2)`` m - multiplicative, heavier in fog and at night.

Since e is not observed, ``x | y`` is heteroscedastic and multi-modal as well.

With ``no_lead_share = p > 0`` (default 0: the model above, bit for bit), "no lead seen" appears
as the learned perception reports it (``y_d_F = NO_LEAD_DISTANCE``): with probability ``p`` the
lead is out of range (true ``d_F ~ U(100, 400)`` m, ``p_F`` moved with it), and a lead in range
is missed with probability ``p f`` (more often in fog).
"""

from __future__ import annotations

import numpy as np

from percorr.contracts.dataset import PairDataset
from percorr.errors import ConfigError
from percorr.types import (
    D_F,
    D_L,
    NO_LEAD_DISTANCE,
    OBS_NAMES,
    P_E,
    P_F,
    STATE_DIM,
    STATE_NAMES,
    THETA,
    V_E,
    V_F,
)

__all__ = ["SYNTHETIC_ENV_NAMES", "make_synthetic_dataset"]

SYNTHETIC_ENV_NAMES = ("fog_density", "precipitation", "sun_altitude_angle")
_UNITS = {
    "p_E": "m",
    "p_F": "m",
    "v_E": "m/s",
    "v_F": "m/s",
    "theta": "rad",
    "d_L": "m",
    "d_F": "m",
    "y_theta": "rad",
    "y_d_L": "m",
    "y_d_F": "m",
    "fog_density": "%",
    "precipitation": "%",
    "sun_altitude_angle": "deg",
}


def make_synthetic_dataset(
    n: int, rng: np.random.Generator, *, no_lead_share: float = 0.0
) -> PairDataset:
    """``n`` pairs drawn from the model in the module docstring."""
    if n < 1:
        raise ConfigError(f"n must be >= 1, got {n}")
    if not 0.0 <= no_lead_share < 1.0:
        raise ConfigError(f"no_lead_share must be in [0, 1), got {no_lead_share}")
    x = np.zeros((n, STATE_DIM))
    x[:, P_E] = rng.uniform(0.0, 500.0, n)
    x[:, V_E] = rng.uniform(5.0, 25.0, n)
    x[:, V_F] = rng.uniform(5.0, 25.0, n)
    x[:, D_F] = rng.uniform(6.0, 80.0, n)
    x[:, P_F] = x[:, P_E] + x[:, D_F]
    x[:, THETA] = np.clip(rng.normal(0.0, 0.05, n), -0.3, 0.3)
    x[:, D_L] = rng.uniform(-1.2, 1.2, n)
    fog = rng.uniform(0.0, 100.0, n)
    rain = rng.uniform(0.0, 100.0, n)
    sun = rng.uniform(-90.0, 90.0, n)
    f, r, k = fog / 100.0, rain / 100.0, np.clip(-sun / 90.0, 0.0, 1.0)

    y = np.stack([x[:, THETA], x[:, D_L], x[:, D_F]], axis=1)
    y[:, 0] += rng.normal(0.0, 1.0, n) * (0.01 + 0.04 * f)
    swap = rng.random(n) < 0.05 + 0.3 * r
    sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    y[:, 1] += np.where(swap, 0.6 * sign, rng.normal(0.0, 1.0, n) * (0.05 + 0.25 * f))
    missized = rng.random(n) < 0.1 + 0.4 * k
    gauss = rng.normal(0.0, 1.0, n) * 0.02 * x[:, D_F] * (1.0 + 3.0 * f)
    y[:, 2] = np.where(missized, 1.25 * x[:, D_F], x[:, D_F] + gauss)
    if no_lead_share > 0.0:
        far = rng.random(n) < no_lead_share
        missed = ~far & (rng.random(n) < no_lead_share * f)
        x[far, D_F] = rng.uniform(100.0, 400.0, int(far.sum()))
        x[:, P_F] = x[:, P_E] + x[:, D_F]
        y[far | missed, 2] = NO_LEAD_DISTANCE
    e = np.stack([fog, rain, sun], axis=1)
    return PairDataset(
        y, x, e, tuple(f"y_{c}" for c in OBS_NAMES), STATE_NAMES, SYNTHETIC_ENV_NAMES, dict(_UNITS)
    )
