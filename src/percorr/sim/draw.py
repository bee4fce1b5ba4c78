"""Weathers and tracks drawn at random, for contract data broader than the fixed presets.

A contract is claimed on ``E'``, the environments of its data. The twenty contract presets
(``CW01`` .. ``CW20``) and the three built-in tracks are twenty points and three roads of that
space; a car meets the ones in between. :func:`draw_weathers` draws weathers uniformly from the
box the contract presets span, field by field (:data:`CONTRACT_BOX`), and keeps only those at
least :data:`~percorr.sim.weather.CONTRACT_MARGIN` from every test preset (W1-W6), so that data
in a test weather stays data not in ``D``. ``reach`` caps fog and rain, to measure how far into
dense fog and rain ``E'`` must reach. :func:`draw_tracks` draws roads of straights, clothoids and
arcs with curvature radii from :data:`MIN_RADIUS` to 1 km, single bends and S-curves, 450 m like
the built-ins.

Both are pure functions of the generator. :func:`write_weather_toml` and :func:`write_track_toml`
write them in the TOML formats that every command reads (``--weathers``, ``--tracks``), so a
collection over drawn content is replayed, inspected and shared as files.

Example::

    >>> from percorr.rng import make_rng
    >>> ws = draw_weathers(3, make_rng(0))
    >>> [w.name for w in ws]
    ['DW000', 'DW001', 'DW002']
    >>> t = draw_tracks(1, make_rng(0))[0]
    >>> round(t.length)
    450
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Final

import numpy as np

from percorr.errors import ConfigError
from percorr.sim.track import Segment, Track
from percorr.sim.weather import (
    CONTRACT_MARGIN,
    TEST_WEATHERS,
    WEATHER_FIELDS,
    Weather,
    get_weather,
    weather_distance,
)

__all__ = [
    "CONTRACT_BOX",
    "MIN_RADIUS",
    "TRACK_LENGTH",
    "draw_tracks",
    "draw_weathers",
    "write_track_toml",
    "write_weather_toml",
]

# Per field, the range the contract presets CW01-CW20 span (rayleigh is one value in all).
CONTRACT_BOX: Final[dict[str, tuple[float, float]]] = {
    "cloudiness": (0.0, 100.0),
    "precipitation": (0.0, 100.0),
    "precipitation_deposits": (0.0, 80.0),
    "wind_intensity": (0.0, 75.0),
    "sun_azimuth_angle": (0.0, 360.0),
    "sun_altitude_angle": (-60.0, 85.0),
    "fog_density": (0.0, 95.0),
    "fog_distance": (0.0, 5.0),
    "fog_falloff": (0.2, 0.5),
    "wetness": (0.0, 100.0),
    "scattering_intensity": (1.0, 2.0),
    "mie_scattering_scale": (0.03, 0.1),
    "rayleigh_scattering_scale": (0.0331, 0.0331),
    "dust_storm": (0.0, 40.0),
}
MIN_RADIUS: Final = 90.0  # [m] tightest bend of a drawn track
TRACK_LENGTH: Final = 450.0  # [m] as the built-in tracks
_MAX_TRIES: Final = 10_000


def _check_count(n: int, what: str) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise ConfigError(f"the number of {what} must be an integer >= 0, got {n!r}")
    return int(n)


def draw_weathers(
    n: int,
    rng: np.random.Generator,
    *,
    reach: float = 1.0,
    margin: float = CONTRACT_MARGIN,
    prefix: str = "DW",
) -> list[Weather]:
    """``n`` weathers uniform in :data:`CONTRACT_BOX`, each at least ``margin`` from every test
    preset (:func:`~percorr.sim.weather.weather_distance`), named ``<prefix>000``, ...

    ``reach`` in ``(0, 1]`` scales the upper end of fog density and precipitation (1: the
    presets' 95 and 100). Road wetness and standing water follow the rain: wetness is drawn at
    least as high as the rain, deposits at most as high (both clipped to their ranges).
    """
    n = _check_count(n, "weathers")
    if not (math.isfinite(reach) and 0.0 < reach <= 1.0):
        raise ConfigError(f"reach must be in (0, 1], got {reach!r}")
    tests = [get_weather(w) for w in TEST_WEATHERS]
    box = dict(CONTRACT_BOX)
    for key in ("fog_density", "precipitation"):
        lo, hi = box[key]
        box[key] = (lo, lo + reach * (hi - lo))
    out: list[Weather] = []
    tries = 0
    while len(out) < n:
        tries += 1
        if tries > _MAX_TRIES:
            raise ConfigError(f"could not draw {n} weathers {margin} from the test presets")
        v = {k: float(rng.uniform(lo, hi)) if hi > lo else lo for k, (lo, hi) in box.items()}
        rain = v["precipitation"]
        v["wetness"] = float(rng.uniform(rain, 100.0))
        v["precipitation_deposits"] = float(rng.uniform(0.0, min(rain, 80.0)))
        v["dust_storm"] = v["dust_storm"] if rng.random() < 0.2 else 0.0
        v = {k: round(x, 4) for k, x in v.items()}
        w = Weather(name=f"{prefix}{len(out):03d}", **v)
        if min(weather_distance(w, t) for t in tests) >= margin:
            out.append(w)
    return out


def _bend(rng: np.random.Generator, k_from: float, k_to: float) -> list[Segment]:
    """A clothoid from curvature ``k_from`` to ``k_to`` and an arc at ``k_to``."""
    return [
        Segment.clothoid(float(rng.uniform(20.0, 60.0)), k_from, k_to),
        Segment.arc(float(rng.uniform(20.0, 120.0)), k_to),
    ]


def _curvature(rng: np.random.Generator, sign: float) -> float:
    """A signed curvature with radius log-uniform in [MIN_RADIUS, 1000 m]."""
    radius = math.exp(float(rng.uniform(math.log(MIN_RADIUS), math.log(1000.0))))
    return sign / radius


def draw_tracks(
    n: int, rng: np.random.Generator, *, length: float = TRACK_LENGTH, prefix: str = "DT"
) -> list[Track]:
    """``n`` roads of about ``length`` m, named ``<prefix>000``, ...

    Each starts with a straight of 20-80 m, then bends (a clothoid into an arc of radius
    log-uniform in 90 m .. 1 km, either sign) until ``length``: after a bend the road goes
    straight again (a clothoid back to zero and a straight of up to 80 m) or, two times in five,
    reverses straight into a bend of the other sign (an S-curve). The last segment is cut or a
    straight added so the road is ``length`` long; curvature stays continuous.
    """
    n = _check_count(n, "tracks")
    if not (math.isfinite(length) and 100.0 <= length <= 5000.0):
        raise ConfigError(f"track length must be in [100, 5000] m, got {length!r}")
    out: list[Track] = []
    for i in range(n):
        segs: list[Segment] = [Segment.straight(float(rng.uniform(20.0, 80.0)))]
        k = 0.0
        sign = 1.0 if rng.random() < 0.5 else -1.0
        while sum(s.length for s in segs) < length:
            k_new = _curvature(rng, sign)
            segs += _bend(rng, k, k_new)
            k = k_new
            if rng.random() < 0.4:  # S-curve: reverse into the other side
                sign = -sign
                continue
            segs.append(Segment.clothoid(float(rng.uniform(20.0, 60.0)), k, 0.0))
            k = 0.0
            segs.append(Segment.straight(float(rng.uniform(1.0, 80.0))))
            sign = 1.0 if rng.random() < 0.5 else -1.0
        out.append(Track(name=f"{prefix}{i:03d}", segments=_fit_length(segs, length)))
    return out


def _fit_length(segs: Sequence[Segment], length: float) -> tuple[Segment, ...]:
    """The segments cut at ``length``; a segment cut short keeps its curvature law (a clothoid
    cut part-way ends at the curvature it reached there)."""
    out: list[Segment] = []
    s = 0.0
    for g in segs:
        if s + g.length <= length:
            out.append(g)
            s += g.length
            continue
        rest = length - s
        if rest > 1e-6:
            if g.kind == "clothoid":
                k1 = g.curvature_start + (g.curvature_end - g.curvature_start) * rest / g.length
                out.append(Segment.clothoid(rest, g.curvature_start, k1))
            else:
                out.append(Segment(g.kind, rest, g.curvature_start, g.curvature_end))
        break
    return tuple(out)


def write_weather_toml(weather: Weather, path: str | Path) -> Path:
    """Write ``weather`` as a TOML file that :func:`~percorr.sim.weather.load_weather_toml`
    reads back equal."""
    p = Path(path)
    lines = [f'name = "{weather.name}"']
    lines += [f"{k} = {float(getattr(weather, k))!r}" for k in WEATHER_FIELDS]
    p.write_text("\n".join(lines) + "\n")
    return p


def write_track_toml(track: Track, path: str | Path) -> Path:
    """Write ``track`` as a TOML file that :func:`~percorr.sim.track.load_track_toml` reads
    back equal."""
    p = Path(path)
    lines = [
        f'name = "{track.name}"',
        f"lane_width = {float(track.lane_width)!r}",
        f"start = [{float(track.x0)!r}, {float(track.y0)!r}, {float(track.yaw0)!r}]",
    ]
    for g in track.segments:
        lines += ["", "[[segments]]", f'kind = "{g.kind}"', f"length = {float(g.length)!r}"]
        if g.kind == "arc":
            lines.append(f"curvature = {float(g.curvature_start)!r}")
        elif g.kind == "clothoid":
            lines.append(f"curvature_start = {float(g.curvature_start)!r}")
            lines.append(f"curvature_end = {float(g.curvature_end)!r}")
    p.write_text("\n".join(lines) + "\n")
    return p
