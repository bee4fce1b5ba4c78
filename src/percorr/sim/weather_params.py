"""The fourteen parameters of a weather, as ``carla.WeatherParameters`` names and bounds them
(:class:`Weather`); the presets are in :mod:`percorr.sim.weather_presets`, and
:mod:`percorr.sim.weather` gathers both with the loaders and the batched form."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Final

from percorr.errors import ConfigError

__all__ = ["WEATHER_FIELDS", "WEATHER_RANGES", "Weather"]

_INF = math.inf

# Field name -> (low, high), both inclusive; the ranges of carla.WeatherParameters.
WEATHER_RANGES: Final[dict[str, tuple[float, float]]] = {
    "cloudiness": (0.0, 100.0),
    "precipitation": (0.0, 100.0),
    "precipitation_deposits": (0.0, 100.0),
    "wind_intensity": (0.0, 100.0),
    "sun_azimuth_angle": (0.0, 360.0),
    "sun_altitude_angle": (-90.0, 90.0),
    "fog_density": (0.0, 100.0),
    "fog_distance": (0.0, _INF),
    "fog_falloff": (0.0, _INF),
    "wetness": (0.0, 100.0),
    "scattering_intensity": (0.0, _INF),
    "mie_scattering_scale": (0.0, _INF),
    "rayleigh_scattering_scale": (0.0, _INF),
    "dust_storm": (0.0, 100.0),
}
WEATHER_FIELDS: Final[tuple[str, ...]] = tuple(WEATHER_RANGES)


@dataclass(frozen=True)
class Weather:
    """One weather, in CARLA's ``WeatherParameters`` terms (percentages are 0..100).

    ``sun_azimuth_angle`` is measured counter-clockwise from the world +x axis (this project's
    yaw convention, not Unreal's); when a scene gives no ego yaw the renderer reads it relative to
    the ego heading, so 0 means the sun is straight ahead.
    """

    name: str = "custom"
    cloudiness: float = 0.0  # [%] cloud cover, 0 clear .. 100 overcast
    precipitation: float = 0.0  # [%] rain intensity
    precipitation_deposits: float = 0.0  # [%] puddles / standing water on the road
    wind_intensity: float = 0.0  # [%] wind (slants the rain)
    sun_azimuth_angle: float = 0.0  # [deg] 0..360
    sun_altitude_angle: float = 0.0  # [deg] -90 (midnight) .. 90 (zenith)
    fog_density: float = 0.0  # [%] fog thickness
    fog_distance: float = 0.0  # [m] distance at which fog starts
    fog_falloff: float = 0.0  # [-] decay of fog density with height (0 = uniform)
    wetness: float = 0.0  # [%] road wetness
    scattering_intensity: float = 0.0  # [-] strength of atmospheric light scattering
    mie_scattering_scale: float = 0.0  # [-] aerosol (haze) scattering
    rayleigh_scattering_scale: float = 0.0331  # [-] molecular scattering (blue sky)
    dust_storm: float = 0.0  # [%] dust in the air

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError("Weather.name must be a non-empty string")
        for key, (lo, hi) in WEATHER_RANGES.items():
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(f"Weather.{key} must be a number, got {value!r}")
            v = float(value)
            if not (lo <= v <= hi) or math.isnan(v):
                raise ConfigError(f"Weather.{key} = {v!r} is out of range [{_fmt(lo)}, {_fmt(hi)}]")
            object.__setattr__(self, key, v)

    def params(self) -> tuple[float, ...]:
        """The fourteen parameter values in :data:`WEATHER_FIELDS` order (no name)."""
        return tuple(float(getattr(self, k)) for k in WEATHER_FIELDS)

    def replace(self, **changes: object) -> Weather:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]


def _fmt(x: float) -> str:
    return "inf" if math.isinf(x) else f"{x:g}"
