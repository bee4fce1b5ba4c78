"""From weather parameters to per-scene lighting and effect strengths (private).

All arrays are batch-first ``float64``; colours are display-space RGB in [0, 1]. The mapping
(documented for users in :mod:`percorr.sim.camera`) is deliberately simple and monotone so that
each weather field has a predictable effect on the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from percorr.sim.render_textures import N_SLANTS
from percorr.sim.weather import WeatherBatch
from percorr.types import FloatArray, IntArray

__all__ = ["GLARE", "HEADLIGHT", "LightParams", "fog_coefficient", "light_params", "smoothstep"]

# Albedos (display space) under unit white light.
ASPHALT = np.array([0.34, 0.34, 0.355])
GRASS = np.array([0.27, 0.42, 0.17])
PAINT = np.array([0.90, 0.90, 0.86])
HEADLIGHT = np.array([1.0, 0.95, 0.82])  # colour of the ego headlights

_FOG_DAY = np.array([0.80, 0.81, 0.83])
_FOG_DUSK = np.array([0.86, 0.70, 0.56])
_FOG_NIGHT = np.array([0.030, 0.032, 0.040])
_DUST = np.array([0.62, 0.47, 0.30])
_SKY_ZENITH = np.array([0.28, 0.48, 0.88])
_SKY_HORIZON = np.array([0.68, 0.79, 0.95])
_DUSK_ZENITH = np.array([0.30, 0.34, 0.58])
_DUSK_HORIZON = np.array([0.98, 0.62, 0.34])
_NIGHT_ZENITH = np.array([0.008, 0.012, 0.035])
_NIGHT_HORIZON = np.array([0.030, 0.035, 0.060])
_OVERCAST = np.array([0.62, 0.64, 0.67])
_CLOUD = np.array([0.92, 0.92, 0.93])
_CLOUD_NIGHT = np.array([0.02, 0.022, 0.03])
GLARE = np.array([1.0, 0.92, 0.78])  # colour of sun glare


def smoothstep(lo: float, hi: float, x: FloatArray) -> FloatArray:
    """Cubic Hermite step from 0 at ``lo`` to 1 at ``hi`` (``lo > hi`` gives a falling step)."""
    t = np.clip((np.asarray(x, dtype=np.float64) - lo) / (hi - lo), 0.0, 1.0)
    return np.asarray(t * t * (3.0 - 2.0 * t), dtype=np.float64)


def fog_coefficient(w: WeatherBatch) -> FloatArray:
    """Extinction coefficient ``k`` [1/m] of ``exp(-k * depth)``, ``(B,)``.

    ``0.18 * (fog_density/100)**1.6`` (visibility ``3/k`` of about 17 m at density 100, 40 m at
    70, 180 m at 30), plus rain ``0.012 * precipitation/100``, dust ``0.08 * dust_storm/100`` and
    a faint aerosol haze ``0.0005 * scattering_intensity * mie_scattering_scale / 0.03``.
    """
    fog = 0.18 * (w.fog_density / 100.0) ** 1.6
    rain = 0.012 * w.precipitation / 100.0
    dust = 0.08 * w.dust_storm / 100.0
    haze = 0.0005 * w.scattering_intensity * w.mie_scattering_scale / 0.03
    return np.asarray(fog + rain + dust + np.minimum(haze, 0.01), dtype=np.float64)


def _lerp(a: FloatArray, b: FloatArray, t: FloatArray) -> FloatArray:
    """``a + (b - a) t`` for colours ``a, b`` broadcastable to ``(B, 3)`` and ``t`` ``(B,)``."""
    return np.asarray(a + (b - a) * t[:, None], dtype=np.float64)


@dataclass(frozen=True)
class LightParams:
    """Per-scene render parameters derived from a :class:`WeatherBatch` (all ``(B,)`` or
    ``(B, 3)`` float64, colours in [0, 1])."""

    day: FloatArray  # 0 at night .. 1 in daylight
    ambient: FloatArray  # (B, 3) light colour falling on the scene
    headlights: FloatArray  # weight of the ego headlight cone
    sky_zenith: FloatArray  # (B, 3)
    sky_horizon: FloatArray  # (B, 3)
    cloud_cover: FloatArray  # fraction of the sky covered
    cloud_colour: FloatArray  # (B, 3)
    fog_k: FloatArray  # [1/m]
    fog_start: FloatArray  # [m]
    fog_falloff: FloatArray  # [1/m] decay of fog density with height
    fog_colour: FloatArray  # (B, 3)
    fog_glow: FloatArray  # headlight light scattered back by fog at night
    asphalt: FloatArray  # (B, 3) albedo after wetness
    grass: FloatArray  # (B, 3)
    paint: FloatArray  # (B, 3)
    specular: FloatArray  # strength of mirror reflections on the wet road
    rain: FloatArray  # precipitation / 100
    streak_alpha: FloatArray
    streak_colour: FloatArray  # (B, 3)
    slant: IntArray  # (B,) rain slant class in [0, N_SLANTS)
    veil: FloatArray  # contrast loss (rain + glare)
    veil_colour: FloatArray  # (B, 3)
    glare: FloatArray  # bloom amplitude
    sun_dir: FloatArray  # (B, 3) unit vector to the sun in the vehicle frame
    noise_sigma: FloatArray  # sensor noise standard deviation (display units)


def light_params(w: WeatherBatch, ego_yaw: FloatArray, axis: FloatArray) -> LightParams:
    """Derive :class:`LightParams`.

    Args:
        w: ``(B,)`` weathers.
        ego_yaw: ``(B,) float64 [rad]`` ego world yaw (zeros: azimuth relative to the ego).
        axis: ``(3,)`` camera optical axis in the vehicle frame (for glare).
    """
    alt = w.sun_altitude_angle
    cloud = w.cloudiness / 100.0
    rain = w.precipitation / 100.0
    day = smoothstep(-7.0, 5.0, alt)
    elev = smoothstep(0.0, 50.0, alt)
    lum = 0.025 + 0.975 * day * (0.55 + 0.45 * elev) * (1.0 - 0.4 * cloud) * (1.0 - 0.2 * rain)
    warm = day * (1.0 - smoothstep(3.0, 22.0, alt)) * (1.0 - 0.7 * cloud)
    tint = np.stack([np.ones_like(warm), 1.0 - 0.16 * warm, 1.0 - 0.36 * warm], axis=-1)
    tint = _lerp(np.array([0.80, 0.88, 1.10]), tint, day)  # moonlight is bluish
    ambient = lum[:, None] * tint
    headlights = 1.0 - smoothstep(-2.0, 8.0, alt)

    # Sky: clear gradient, reddened at low sun, greyed by clouds, darkened at night.
    blue = np.clip(w.rayleigh_scattering_scale / 0.0331, 0.0, 1.0)
    zen = _lerp(_lerp(_SKY_HORIZON, _SKY_ZENITH, blue), _DUSK_ZENITH, warm)
    hor = _lerp(_SKY_HORIZON, _DUSK_HORIZON, warm)
    overcast = _OVERCAST[None, :] * (1.0 - 0.35 * rain)[:, None]
    zen = _lerp(zen, overcast, 0.65 * cloud)
    hor = _lerp(hor, overcast, 0.65 * cloud)
    bright = (0.35 + 0.65 * elev)[:, None]
    zen = _lerp(_NIGHT_ZENITH, zen * np.maximum(bright, 0.6), day)
    hor = _lerp(_NIGHT_HORIZON, hor * np.maximum(bright, 0.75), day)
    cloud_day = _CLOUD * (1.0 - 0.45 * cloud - 0.25 * rain)[:, None] * tint * bright
    cloud_colour = _lerp(_CLOUD_NIGHT, np.clip(cloud_day, 0.0, 1.0), day)

    # Fog colour follows the light; dust tints it brown.
    fog_k = fog_coefficient(w)
    fog_day = _lerp(_FOG_DAY, _FOG_DUSK, warm) * (0.45 + 0.55 * lum)[:, None]
    fog_col = _lerp(_FOG_NIGHT, fog_day, day)
    dust_share = np.where(fog_k > 0, 0.08 * w.dust_storm / 100.0 / np.maximum(fog_k, 1e-12), 0.0)
    fog_col = _lerp(fog_col, _DUST[None, :] * (0.3 + 0.7 * lum)[:, None], dust_share)
    fog_glow = headlights * (1.0 - np.exp(-fog_k * 25.0))

    # Wet road: darker, reflective.
    wet = np.clip(
        np.maximum(np.maximum(w.wetness, w.precipitation_deposits), 70.0 * rain) / 100.0, 0.0, 1.0
    )
    asphalt = ASPHALT[None, :] * (1.0 - 0.5 * wet)[:, None]
    grass = GRASS[None, :] * (1.0 - 0.2 * wet)[:, None]
    paint = PAINT[None, :] * (1.0 - 0.15 * wet)[:, None]
    specular = wet * (0.35 + 0.45 * w.precipitation_deposits / 100.0)

    # Rain on the lens and in the air.
    streak_alpha = 0.5 * rain
    streak_colour = np.clip(0.35 + 0.6 * lum, 0.0, 1.0)[:, None] * np.array([0.95, 0.97, 1.0])
    streak_colour = streak_colour + 0.25 * headlights[:, None] * HEADLIGHT[None, :]
    slant = np.clip(np.round(w.wind_intensity / 100.0 * (N_SLANTS - 1)), 0, N_SLANTS - 1)

    # Sun direction in the vehicle frame; glare when low (0..15 deg) and near the axis.
    bearing = np.deg2rad(w.sun_azimuth_angle) - ego_yaw
    a = np.deg2rad(alt)
    sun_dir = np.stack([np.cos(a) * np.cos(bearing), np.cos(a) * np.sin(bearing), np.sin(a)], -1)
    low = smoothstep(-1.0, 2.0, alt) * (1.0 - smoothstep(12.0, 18.0, alt))
    ahead = np.exp(-(1.0 - sun_dir @ axis) / 0.12)
    glare = low * (1.0 - cloud) ** 1.5 * ahead
    veil_rain = 0.15 * rain
    veil_glare = 0.45 * glare
    veil = veil_rain + veil_glare
    share = np.where(veil > 0, veil_glare / np.maximum(veil, 1e-12), 0.0)
    veil_colour = _lerp(fog_col, GLARE, share)

    noise_sigma = 0.006 + 0.032 * (1.0 - day) + 0.006 * rain
    return LightParams(
        day=day,
        ambient=ambient,
        headlights=headlights,
        sky_zenith=zen,
        sky_horizon=hor,
        cloud_cover=cloud,
        cloud_colour=cloud_colour,
        fog_k=fog_k,
        fog_start=w.fog_distance.copy(),
        fog_falloff=0.2 * w.fog_falloff,
        fog_colour=fog_col,
        fog_glow=fog_glow,
        asphalt=asphalt,
        grass=grass,
        paint=paint,
        specular=specular,
        rain=rain,
        streak_alpha=streak_alpha,
        streak_colour=np.clip(streak_colour, 0.0, 1.0),
        slant=slant.astype(np.int64),
        veil=veil,
        veil_colour=veil_colour,
        glare=1.2 * glare,
        sun_dir=sun_dir,
        noise_sigma=noise_sigma,
    )
