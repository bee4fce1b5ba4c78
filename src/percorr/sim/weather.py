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

import dataclasses
import math
import tomllib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np

from percorr.errors import ConfigError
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


def _w(name: str, **kw: float) -> Weather:
    # Scattering defaults follow CARLA's built-in presets (not the bare constructor).
    base: dict[str, float] = {
        "scattering_intensity": 1.0,
        "mie_scattering_scale": 0.03,
        "rayleigh_scattering_scale": 0.0331,
        "fog_falloff": 0.2,
    }
    base.update(kw)
    return Weather(name=name, **base)


_TEST: Final[tuple[Weather, ...]] = (
    # Night, very dense fog, torrential rain, flooded road.
    _w(
        "W1",
        cloudiness=90,
        precipitation=100,
        precipitation_deposits=70,
        wind_intensity=60,
        sun_azimuth_angle=30,
        sun_altitude_angle=-40,
        fog_density=90,
        fog_distance=0,
        wetness=95,
        fog_falloff=0.5,
    ),
    # Twilight just after sunset, very dense fog and heavy rain.
    _w(
        "W2",
        cloudiness=85,
        precipitation=85,
        precipitation_deposits=55,
        wind_intensity=45,
        sun_azimuth_angle=200,
        sun_altitude_angle=-1.5,
        fog_density=80,
        fog_distance=2,
        wetness=85,
        fog_falloff=0.4,
    ),
    # Overcast day, dense fog, heavy rain.
    _w(
        "W3",
        cloudiness=100,
        precipitation=80,
        precipitation_deposits=45,
        wind_intensity=35,
        sun_azimuth_angle=120,
        sun_altitude_angle=30,
        fog_density=75,
        fog_distance=0,
        wetness=75,
        fog_falloff=0.3,
    ),
    # Night, dense fog and heavy rain.
    _w(
        "W4",
        cloudiness=60,
        precipitation=75,
        precipitation_deposits=30,
        wind_intensity=25,
        sun_azimuth_angle=300,
        sun_altitude_angle=-25,
        fog_density=70,
        fog_distance=3,
        wetness=65,
        fog_falloff=0.3,
    ),
    # Dusk with the low sun ahead (glare), dense fog and rain.
    _w(
        "W5",
        cloudiness=25,
        precipitation=70,
        precipitation_deposits=15,
        wind_intensity=20,
        sun_azimuth_angle=5,
        sun_altitude_angle=7,
        fog_density=65,
        fog_distance=5,
        wetness=50,
        fog_falloff=0.2,
    ),
    # Clear noon.
    _w(
        "W6",
        cloudiness=5,
        precipitation=0,
        precipitation_deposits=0,
        wind_intensity=10,
        sun_azimuth_angle=45,
        sun_altitude_angle=75,
        fog_density=2,
        fog_distance=0.75,
        wetness=0,
        fog_falloff=0.1,
    ),
)

_TRAIN: Final[tuple[Weather, ...]] = (
    _w("TR01", cloudiness=0, sun_azimuth_angle=120, sun_altitude_angle=60, wind_intensity=5),
    _w("TR02", cloudiness=40, sun_azimuth_angle=90, sun_altitude_angle=25, wind_intensity=15),
    _w("TR03", cloudiness=80, sun_azimuth_angle=160, sun_altitude_angle=55, wind_intensity=20),
    _w(
        "TR04",
        cloudiness=60,
        sun_azimuth_angle=250,
        sun_altitude_angle=40,
        wetness=80,
        precipitation_deposits=40,
        wind_intensity=10,
    ),
    _w(
        "TR05",
        cloudiness=70,
        precipitation=20,
        sun_azimuth_angle=30,
        sun_altitude_angle=45,
        wetness=50,
        precipitation_deposits=10,
        wind_intensity=20,
    ),
    _w(
        "TR06",
        cloudiness=85,
        precipitation=45,
        fog_density=10,
        sun_azimuth_angle=70,
        sun_altitude_angle=35,
        wetness=70,
        precipitation_deposits=30,
        wind_intensity=40,
    ),
    _w(
        "TR07",
        cloudiness=30,
        fog_density=20,
        fog_distance=5,
        sun_azimuth_angle=200,
        sun_altitude_angle=15,
    ),
    _w(
        "TR08",
        cloudiness=60,
        fog_density=40,
        fog_distance=2,
        sun_azimuth_angle=330,
        sun_altitude_angle=40,
        fog_falloff=0.3,
    ),
    _w("TR09", cloudiness=15, sun_azimuth_angle=180, sun_altitude_angle=6),
    _w("TR10", cloudiness=35, sun_azimuth_angle=20, sun_altitude_angle=12, wind_intensity=10),
    _w(
        "TR11",
        cloudiness=60,
        precipitation=25,
        sun_azimuth_angle=260,
        sun_altitude_angle=3,
        wetness=50,
        precipitation_deposits=15,
        wind_intensity=25,
    ),
    _w("TR12", cloudiness=10, sun_azimuth_angle=0, sun_altitude_angle=-30),
    _w(
        "TR13",
        cloudiness=70,
        sun_azimuth_angle=90,
        sun_altitude_angle=-35,
        wetness=60,
        precipitation_deposits=25,
    ),
    _w(
        "TR14",
        cloudiness=80,
        precipitation=25,
        sun_azimuth_angle=140,
        sun_altitude_angle=-20,
        wetness=60,
        precipitation_deposits=20,
        wind_intensity=30,
    ),
    _w(
        "TR15",
        cloudiness=40,
        fog_density=20,
        fog_distance=3,
        sun_azimuth_angle=220,
        sun_altitude_angle=-40,
    ),
    _w(
        "TR16",
        cloudiness=95,
        precipitation=80,
        fog_density=15,
        sun_azimuth_angle=300,
        sun_altitude_angle=30,
        wetness=90,
        precipitation_deposits=60,
        wind_intensity=70,
    ),
    _w(
        "TR17",
        cloudiness=70,
        fog_density=65,
        fog_distance=0,
        sun_azimuth_angle=100,
        sun_altitude_angle=50,
        fog_falloff=0.4,
    ),
    _w("TR18", cloudiness=20, sun_azimuth_angle=270, sun_altitude_angle=-3),
    _w(
        "TR19",
        cloudiness=20,
        dust_storm=30,
        sun_azimuth_angle=60,
        sun_altitude_angle=35,
        scattering_intensity=2.0,
        mie_scattering_scale=0.08,
        wind_intensity=50,
    ),
    _w(
        "TR20",
        cloudiness=50,
        precipitation=5,
        sun_azimuth_angle=10,
        sun_altitude_angle=65,
        wetness=20,
        wind_intensity=80,
    ),
)

# Contract weathers: the environment space E' of D (see the module docstring).
_CONTRACT: Final[tuple[Weather, ...]] = (
    # -- day
    _w("CW01", cloudiness=10, sun_azimuth_angle=150, sun_altitude_angle=50, wind_intensity=5),
    _w(
        "CW02",
        cloudiness=40,
        fog_density=25,
        fog_distance=4,
        sun_azimuth_angle=270,
        sun_altitude_angle=45,
        wind_intensity=10,
    ),
    _w(
        "CW03",
        cloudiness=70,
        precipitation=35,
        precipitation_deposits=15,
        fog_density=10,
        sun_azimuth_angle=60,
        sun_altitude_angle=40,
        wetness=45,
        wind_intensity=25,
    ),
    _w(
        "CW04",
        cloudiness=90,
        precipitation=90,
        precipitation_deposits=50,
        fog_density=40,
        fog_distance=2,
        sun_azimuth_angle=200,
        sun_altitude_angle=50,
        wetness=90,
        wind_intensity=55,
        fog_falloff=0.3,
    ),
    _w(
        "CW05",
        cloudiness=80,
        precipitation=20,
        fog_density=90,
        fog_distance=0,
        sun_azimuth_angle=330,
        sun_altitude_angle=55,
        wetness=40,
        wind_intensity=15,
        fog_falloff=0.5,
    ),
    _w(
        "CW06",
        cloudiness=100,
        precipitation=100,
        precipitation_deposits=80,
        fog_density=95,
        fog_distance=0,
        sun_azimuth_angle=100,
        sun_altitude_angle=60,
        wetness=100,
        wind_intensity=70,
        fog_falloff=0.4,
    ),
    _w(
        "CW07",
        cloudiness=50,
        precipitation=15,
        fog_density=15,
        sun_azimuth_angle=300,
        sun_altitude_angle=85,
        wetness=20,
        wind_intensity=30,
    ),
    _w(
        "CW08",
        cloudiness=100,
        fog_density=15,
        sun_azimuth_angle=30,
        sun_altitude_angle=20,
        wetness=80,
        precipitation_deposits=60,
        wind_intensity=20,
    ),
    _w(
        "CW09",
        cloudiness=30,
        dust_storm=40,
        fog_density=30,
        fog_distance=5,
        sun_azimuth_angle=100,
        sun_altitude_angle=30,
        scattering_intensity=2.0,
        mie_scattering_scale=0.1,
        wind_intensity=60,
    ),
    # -- low sun and dusk (glare band 0..15 deg)
    _w("CW10", cloudiness=10, fog_density=5, sun_azimuth_angle=355, sun_altitude_angle=4),
    _w(
        "CW11",
        cloudiness=40,
        precipitation=40,
        precipitation_deposits=10,
        fog_density=50,
        fog_distance=3,
        sun_azimuth_angle=15,
        sun_altitude_angle=10,
        wetness=50,
        wind_intensity=30,
    ),
    _w(
        "CW12",
        cloudiness=70,
        precipitation=60,
        precipitation_deposits=30,
        fog_density=80,
        fog_distance=1,
        sun_azimuth_angle=180,
        sun_altitude_angle=5,
        wetness=70,
        wind_intensity=40,
        fog_falloff=0.3,
    ),
    _w(
        "CW13",
        cloudiness=85,
        precipitation=95,
        precipitation_deposits=60,
        fog_density=30,
        sun_azimuth_angle=90,
        sun_altitude_angle=2,
        wetness=95,
        wind_intensity=75,
    ),
    # -- twilight
    _w(
        "CW14",
        cloudiness=30,
        fog_density=20,
        fog_distance=5,
        sun_azimuth_angle=250,
        sun_altitude_angle=-4,
        wind_intensity=5,
    ),
    _w(
        "CW15",
        cloudiness=60,
        precipitation=30,
        precipitation_deposits=15,
        fog_density=70,
        fog_distance=2,
        sun_azimuth_angle=120,
        sun_altitude_angle=-6,
        wetness=55,
        wind_intensity=20,
        fog_falloff=0.3,
    ),
    # -- night
    _w("CW16", cloudiness=0, sun_azimuth_angle=0, sun_altitude_angle=-45),
    _w(
        "CW17",
        cloudiness=70,
        precipitation=40,
        precipitation_deposits=20,
        fog_density=15,
        sun_azimuth_angle=60,
        sun_altitude_angle=-30,
        wetness=60,
        wind_intensity=35,
    ),
    _w(
        "CW18",
        cloudiness=50,
        precipitation=10,
        fog_density=60,
        fog_distance=1,
        sun_azimuth_angle=210,
        sun_altitude_angle=-50,
        wetness=30,
        fog_falloff=0.4,
    ),
    _w(
        "CW19",
        cloudiness=90,
        precipitation=90,
        precipitation_deposits=45,
        fog_density=50,
        fog_distance=2,
        sun_azimuth_angle=330,
        sun_altitude_angle=-15,
        wetness=85,
        wind_intensity=50,
        fog_falloff=0.3,
    ),
    _w(
        "CW20",
        cloudiness=100,
        precipitation=95,
        precipitation_deposits=75,
        fog_density=95,
        fog_distance=0,
        sun_azimuth_angle=150,
        sun_altitude_angle=-60,
        wetness=100,
        wind_intensity=65,
        fog_falloff=0.5,
    ),
)

_PRESETS: Final[dict[str, Weather]] = {w.name: w for w in (*_TEST, *_TRAIN, *_CONTRACT)}
TEST_WEATHERS: Final[tuple[str, ...]] = tuple(w.name for w in _TEST)
TRAIN_WEATHERS: Final[tuple[str, ...]] = tuple(w.name for w in _TRAIN)
CONTRACT_WEATHERS: Final[tuple[str, ...]] = tuple(w.name for w in _CONTRACT)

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
    if key in _PRESETS:
        return _PRESETS[key]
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
    if text.strip().upper() in _PRESETS:
        return _PRESETS[text.strip().upper()]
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
