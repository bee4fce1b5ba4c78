"""Weather parameters with CARLA's names, ranges and defaults, presets, and TOML loading.

(This module is long because it holds the 46 presets, about 430 of its lines, as data beside the
code that defines and checks them.)

:class:`Weather` mirrors ``carla.WeatherParameters`` field for field, so a CARLA user can carry a
weather over unchanged (defaults are those of CARLA's client-side constructor). The renderer
(:mod:`percorr.sim.camera`) documents how each field changes the image.

Presets:

* ``W1`` .. ``W6``: the six *test* weathers. ``W1``-``W5`` are extreme, with fog and rain
  decreasing from ``W1`` to ``W5`` and poor light among them (night, twilight, dusk glare);
  ``W6`` is a clear noon.
* ``TR01`` .. ``TR20``: twenty *training* weathers spanning day, dusk and night, dry and wet, fog
  and rain from none to heavy, leaning benign to moderate. None equals a test preset.
* ``CW01`` .. ``CW20``: twenty *contract* weathers, the environments in which the data set ``D``
  of a perception contract is collected. Together they span the environment space ``E'`` on
  which a contract is claimed: clear to as severe as the test weathers (fog up to 95, rain up to
  100), by day, at dusk with the low sun ahead, beside or behind, in twilight and at night.

A contract fitted on data from ``CW01`` .. ``CW20`` makes its claim for ``E'`` only: for weathers
inside the region these presets span. Its conformance in the test weathers measures how well it
carries over to environments it did not see; it says nothing about weathers outside ``E'``
(snow, a sun at other angles with glare, fog beyond 95, ...).

Separation. :func:`weather_distance` measures how far apart two weathers are in the fields that
change the image most (fog, rain, sun)::

    d(a, b) = sqrt((dfog / 100)^2 + (drain / 100)^2 + (dalt / 90)^2 + (g * daz / 180)^2)

with ``dfog``, ``drain`` the differences of ``fog_density`` and ``precipitation`` [%], ``dalt``
of ``sun_altitude_angle`` [deg], ``daz`` the wrapped difference of ``sun_azimuth_angle`` [deg]
and ``g = 1`` when both suns are in the renderer's glare band (altitude 0..15 deg), else 0 (the
azimuth changes nothing else in the image). Every contract preset is at least
:data:`CONTRACT_MARGIN` (0.15, e.g. 15 points of fog or 13.5 degrees of sun altitude) from every
test preset, and at least :data:`TRAIN_MARGIN` (0.05) from every training preset, so that data
in a test weather is data not in ``D``.

Example::

    >>> w = get_weather("W6")
    >>> batch = WeatherBatch.from_weathers([w, get_weather("W1")])
    >>> batch.fog_density
    array([ 2., 70.])
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np

from percorr.errors import ConfigError
from percorr.sim.weather_params import WEATHER_FIELDS, WEATHER_RANGES, Weather
from percorr.sim.weather_presets import CONTRACT_WEATHERS, PRESETS, TEST_WEATHERS, TRAIN_WEATHERS
from percorr.types import WEATHER_SCALE, FloatArray, IntArray

__all__ = [
    "CONTRACT_MARGIN",
    "CONTRACT_WEATHERS",
    "TEST_WEATHERS",
    "TRAIN_MARGIN",
    "TRAIN_WEATHERS",
    "WEATHER_FIELDS",
    "WEATHER_RANGES",
    "Weather",
    "WeatherBatch",
    "get_weather",
    "load_weather_toml",
    "preset_names",
    "resolve_weather",
    "weather_distance",
]

CONTRACT_MARGIN: Final = 0.15  # least weather_distance from a contract preset to a test preset
TRAIN_MARGIN: Final = 0.05  # least weather_distance from a contract preset to a training preset
_GLARE_BAND: Final = (0.0, 15.0)  # [deg] sun altitudes at which the azimuth shows (glare)


def weather_distance(a: Weather, b: Weather) -> float:
    """Normalised distance of two weathers in fog, rain and sun (see the module docstring).

    0 for equal fog, rain and sun; 1 is, e.g., no fog against full fog. Dimensionless.
    """
    lo, hi = _GLARE_BAND
    daz = abs((a.sun_azimuth_angle - b.sun_azimuth_angle + 180.0) % 360.0 - 180.0)
    glare = all(lo <= w.sun_altitude_angle <= hi for w in (a, b))
    scale = WEATHER_SCALE
    terms = (
        (a.fog_density - b.fog_density) / scale["fog_density"],
        (a.precipitation - b.precipitation) / scale["precipitation"],
        (a.sun_altitude_angle - b.sun_altitude_angle) / scale["sun_altitude_angle"],
        daz / scale["sun_azimuth_angle"] if glare else 0.0,
    )
    return math.sqrt(sum(t * t for t in terms))


def preset_names() -> tuple[str, ...]:
    """All preset names: test presets first, then training and contract presets."""
    return (*TEST_WEATHERS, *TRAIN_WEATHERS, *CONTRACT_WEATHERS)


def get_weather(name: str) -> Weather:
    """The preset called ``name`` (case-insensitive); :class:`ConfigError` listing names if none."""
    key = name.strip().upper()
    if key in PRESETS:
        return PRESETS[key]
    raise ConfigError(f"unknown weather {name!r}; known presets: {', '.join(preset_names())}")


def load_weather_toml(path: str | Path) -> Weather:
    """Read a weather from a TOML file whose top level is a table of :class:`Weather` fields.

    ``name`` is optional (default: the file's stem). Unknown keys, non-numbers and out-of-range
    values raise :class:`ConfigError` naming the file.
    """
    p = Path(path)
    try:
        with p.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError as exc:
        raise ConfigError(f"{p}: weather file not found") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from exc
    allowed = {"name", *WEATHER_FIELDS}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(
            f"{p}: unknown weather key(s) {', '.join(unknown)}; "
            f"allowed: {', '.join(sorted(allowed))}"
        )
    data.setdefault("name", p.stem)
    try:
        return Weather(**data)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from exc


def resolve_weather(name_or_path: str | Path) -> Weather:
    """A preset name (``"W3"``, ``"tr07"``) or the path of a TOML weather file."""
    text = str(name_or_path)
    if text.strip().upper() in PRESETS:
        return PRESETS[text.strip().upper()]
    p = Path(text)
    if p.suffix.lower() == ".toml" or p.exists():
        return load_weather_toml(p)
    raise ConfigError(
        f"unknown weather {text!r}: not a preset ({', '.join(preset_names())}) and not a .toml file"
    )


@dataclass(frozen=True)
class WeatherBatch:
    """Struct of arrays: one ``(B,) float64`` array per :class:`Weather` field, plus names.

    Build with :meth:`from_weathers`; :meth:`take` selects rows, :meth:`weather` rebuilds one.
    """

    names: tuple[str, ...]
    cloudiness: FloatArray
    precipitation: FloatArray
    precipitation_deposits: FloatArray
    wind_intensity: FloatArray
    sun_azimuth_angle: FloatArray
    sun_altitude_angle: FloatArray
    fog_density: FloatArray
    fog_distance: FloatArray
    fog_falloff: FloatArray
    wetness: FloatArray
    scattering_intensity: FloatArray
    mie_scattering_scale: FloatArray
    rayleigh_scattering_scale: FloatArray
    dust_storm: FloatArray

    def __post_init__(self) -> None:
        n = len(self.names)
        for key in WEATHER_FIELDS:
            arr = np.asarray(getattr(self, key), dtype=np.float64)
            if arr.shape != (n,):
                raise ConfigError(
                    f"WeatherBatch.{key} has shape {arr.shape}, expected ({n},) like names"
                )
            object.__setattr__(self, key, arr)

    @classmethod
    def from_weathers(cls, weathers: Sequence[Weather] | Weather) -> WeatherBatch:
        """Stack weathers (a single :class:`Weather` gives a batch of one)."""
        ws = [weathers] if isinstance(weathers, Weather) else list(weathers)
        for w in ws:
            if not isinstance(w, Weather):
                raise ConfigError(f"WeatherBatch.from_weathers expects Weather items, got {w!r}")
        cols = {
            k: np.array([getattr(w, k) for w in ws], dtype=np.float64).reshape(len(ws))
            for k in WEATHER_FIELDS
        }
        return cls(names=tuple(w.name for w in ws), **cols)

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self) -> Iterator[Weather]:
        return (self.weather(i) for i in range(len(self)))

    def weather(self, i: int) -> Weather:
        """Row ``i`` as a :class:`Weather`."""
        kw = {k: float(getattr(self, k)[i]) for k in WEATHER_FIELDS}
        return Weather(name=self.names[i], **kw)

    def take(self, index: IntArray | Sequence[int]) -> WeatherBatch:
        """Rows ``index`` (any integer index array, repetition allowed)."""
        idx = np.asarray(index, dtype=np.int64).reshape(-1)
        cols = {k: getattr(self, k)[idx] for k in WEATHER_FIELDS}
        return WeatherBatch(names=tuple(self.names[int(i)] for i in idx), **cols)
