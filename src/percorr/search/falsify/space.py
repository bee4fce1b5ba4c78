"""The search space: which scenario fields are fixed and which are searched, read from TOML.

A :class:`SearchSpace` holds the searched coordinates (:class:`Dim`: a range ``[low, high]`` or
a list of choices), the fixed fields and, optionally, :class:`GeneratedTracks` (arcs within
``|kappa| <= 1/150`` 1/m). A point ``u (d,)`` of the unit cube becomes a scenario whose weather
(and generated track) files are written beside it. :func:`load_search_space` parses and checks a
TOML file (:func:`search_space_from_dict` a parsed mapping).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Final

import numpy as np

from percorr.errors import ConfigError
from percorr.experiment.scenario_files import track_toml, weather_toml
from percorr.search.falsify.samplers import DEFAULT_SAMPLER_PARAMS, VERIFAI_SAMPLERS
from percorr.sim.lead import LeadEvent, LeadProfile
from percorr.sim.scenario import Scenario
from percorr.sim.track import Segment, Track
from percorr.sim.weather import WEATHER_FIELDS, Weather
from percorr.types import MAX_CURVATURE, FloatArray
from percorr.util.files import write_text_atomic

EXAMPLE_SPACE: Final = "data/falsify/example.toml"  # inside the package

_WEATHER_BASE: Final[dict[str, float]] = {  # as the presets set them (percorr.sim.weather)
    "scattering_intensity": 1.0,
    "mie_scattering_scale": 0.03,
    "rayleigh_scattering_scale": 0.0331,
    "fog_falloff": 0.2,
}
_LEAD_KEYS: Final = ("speed", "brake_time", "decel", "target_speed", "hold", "accel")
_LEAD_DEFAULTS: Final[dict[str, float]] = {
    "speed": 16.0,
    "brake_time": 6.0,
    "decel": 4.0,
    "target_speed": 4.0,
    "hold": 2.0,
    "accel": 2.0,
}
_START_KEYS: Final = ("gap", "ego_offset", "ego_heading", "ego_speed", "ego_start")
_RUN_KEYS: Final = ("set_speed", "timeout", "finish")
_TOP_KEYS: Final = ("name", "run", "weather", "lead", "start", "track", "controller", "samplers")
_GEN_KEYS: Final = ("arcs", "curvature", "arc_length", "transition", "run_in", "run_out")


@dataclass(frozen=True)
class Dim:
    """One searched coordinate: a range ``[low, high]`` or, with ``choices``, a choice."""

    name: str  # "weather.fog_density", "lead.decel", "track", "track.curvature_1", ...
    low: float = 0.0
    high: float = 1.0
    choices: tuple[str, ...] = ()

    def value(self, u: float) -> float | str:
        """The field's value at coordinate ``u`` in ``[0, 1]``."""
        if self.choices:
            return self.choices[min(int(u * len(self.choices)), len(self.choices) - 1)]
        return float(self.low + (self.high - self.low) * u)

    def centre(self, u: float) -> float:
        """The coordinate used for distances: a choice's centre, else ``u`` itself."""
        if self.choices:
            k = len(self.choices)
            return (min(int(u * k), k - 1) + 0.5) / k
        return float(u)


@dataclass(frozen=True)
class GeneratedTracks:
    """Tracks made of ``arcs`` circular arcs within R's curvature assumption.

    A generated track: ``run_in`` m straight, then for each arc a clothoid of ``transition`` m to
    its curvature and the arc itself, a clothoid back to straight and ``run_out`` m of straight.
    Each arc's curvature [1/m] and length [m] are searched over ``curvature`` and ``arc_length``.
    """

    arcs: int = 2
    curvature: tuple[float, float] = (-MAX_CURVATURE, MAX_CURVATURE)
    arc_length: tuple[float, float] = (50.0, 150.0)
    transition: float = 40.0  # [m]
    run_in: float = 50.0  # [m]
    run_out: float = 100.0  # [m]

    def __post_init__(self) -> None:
        if not 1 <= self.arcs <= 8:
            raise ConfigError(f"generated tracks: arcs must be 1..8, got {self.arcs}")
        lo, hi = self.curvature
        if not (lo < hi and max(abs(lo), abs(hi)) <= MAX_CURVATURE * (1 + 1e-9)):
            raise ConfigError(
                f"generated tracks: curvature range [{lo}, {hi}] must lie within "
                f"+-1/150 1/m, the curvature the invariant set R assumes"
            )
        lo, hi = self.arc_length
        if not 0.0 < lo < hi:
            raise ConfigError(f"generated tracks: arc_length must be 0 < low < high, got {lo, hi}")
        for key in ("transition", "run_in", "run_out"):
            if not getattr(self, key) > 0.0:
                raise ConfigError(f"generated tracks: {key} must be > 0 m")

    def dims(self) -> list[Dim]:
        out = []
        for i in range(1, self.arcs + 1):
            out.append(Dim(f"track.curvature_{i}", *self.curvature))
            out.append(Dim(f"track.arc_length_{i}", *self.arc_length))
        return out

    def track(self, name: str, params: Mapping[str, float | str]) -> Track:
        segs = [Segment.straight(self.run_in)]
        prev = 0.0
        for i in range(1, self.arcs + 1):
            k = float(params[f"track.curvature_{i}"])
            length = float(params[f"track.arc_length_{i}"])
            if k != prev:
                segs.append(Segment.clothoid(self.transition, prev, k))
            segs.append(Segment.arc(length, k) if k != 0.0 else Segment.straight(length))
            prev = k
        if prev != 0.0:
            segs.append(Segment.clothoid(self.transition, prev, 0.0))
        segs.append(Segment.straight(self.run_out))
        return Track(name, tuple(segs))


@dataclass(frozen=True)
class SearchSpace:
    """Fixed and searched fields of candidate scenarios (see the package docstring)."""

    name: str
    dims: tuple[Dim, ...]
    fixed: Mapping[str, float | str]  # values of the fields that are not searched
    generated: GeneratedTracks | None = None
    sampler_params: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    text: str = ""  # the TOML it was read from

    @property
    def dimension(self) -> int:
        return len(self.dims)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(d.name for d in self.dims)

    def parameters(self, u: FloatArray) -> dict[str, float | str]:
        """Every field's value (fixed and searched) at the point ``u (d,)``."""
        u = np.asarray(u, dtype=np.float64)
        if u.shape != (self.dimension,):
            raise ConfigError(f"expected a point of {self.dimension} coordinates, got {u.shape}")
        params: dict[str, float | str] = dict(self.fixed)
        for d, x in zip(self.dims, u, strict=True):
            params[d.name] = d.value(float(x))
        return params

    def distance_coords(self, u: FloatArray) -> FloatArray:
        """``(d,)`` coordinates for distinct-failure distances (see the package docstring)."""
        params = self.parameters(u)
        on_generated = params.get("track") == "generated"
        out = np.empty(self.dimension)
        for j, (d, x) in enumerate(zip(self.dims, u, strict=True)):
            if d.name.startswith("track.") and not on_generated:
                out[j] = 0.5
            else:
                out[j] = d.centre(float(x))
        return out

    def weather(self, name: str, params: Mapping[str, float | str]) -> Weather:
        kw = dict(_WEATHER_BASE)
        kw.update({k[8:]: float(v) for k, v in params.items() if k.startswith("weather.")})
        return Weather(name=name, **kw)

    def scenario(
        self, u: FloatArray, name: str, seed: int, folder: Path
    ) -> tuple[Scenario, dict[str, float | str]]:
        """The candidate at ``u``: its scenario (weather and generated track written under
        ``folder``) and its parameters."""
        params = self.parameters(u)
        weather_path = folder / "weathers" / f"{name}.toml"
        write_text_atomic(
            weather_path, weather_toml(self.weather(name, params), f"candidate {name}")
        )
        track = str(params["track"])
        if track == "generated":
            if self.generated is None:
                raise ConfigError(f"{self.name}: track 'generated' needs a [track.generated] table")
            path = folder / "tracks" / f"{name}.toml"
            write_text_atomic(path, track_toml(self.generated.track(name, params), f"{name}"))
            track = str(path)
        lead = LeadProfile(
            cruise_speed=float(params["lead.speed"]),
            accel=float(params["lead.accel"]),
            events=(
                LeadEvent(
                    start_time=float(params["lead.brake_time"]),
                    target_speed=float(params["lead.target_speed"]),
                    decel=float(params["lead.decel"]),
                    hold=float(params["lead.hold"]),
                ),
            ),
        )
        kw: dict[str, Any] = {
            k.split(".", 1)[1]: float(v)
            for k, v in params.items()
            if k.startswith(("start.", "run."))
        }
        sc = Scenario(
            name=name,
            track=track,
            weather=str(weather_path),
            controller=str(params["controller"]),
            lead=lead,
            lead_speed=float(params["lead.speed"]),
            seed=int(seed),
            **kw,
        )
        return sc, params


def _is_number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _range_or_fixed(group: str, key: str, value: object, where: str) -> tuple[Dim | None, float]:
    name = f"{group}.{key}"
    if _is_number(value):
        return None, float(value)  # type: ignore[arg-type]
    if (
        isinstance(value, list)
        and len(value) == 2
        and all(_is_number(v) for v in value)
        and float(value[0]) < float(value[1])
    ):
        return Dim(name, float(value[0]), float(value[1])), math.nan
    raise ConfigError(f"{where}: {name} must be a number or a range [low, high] with low < high")


def _choices(group: str, table: object, where: str) -> list[str]:
    if isinstance(table, str):
        return [table]
    if not isinstance(table, dict) or not isinstance(table.get("choices"), list):
        raise ConfigError(f"{where}: [{group}] needs choices = [...] (or a single name)")
    extra = set(table) - {"choices", "generated"}
    if extra:
        raise ConfigError(f"{where}: [{group}] unknown key(s) {sorted(extra)}")
    items = table["choices"]
    if not items or not all(isinstance(c, str) and c.strip() for c in items):
        raise ConfigError(f"{where}: [{group}] choices must be a non-empty list of names")
    if len(set(items)) != len(items):
        raise ConfigError(f"{where}: [{group}] choices must be unique")
    return [str(c) for c in items]


def search_space_from_dict(data: Mapping[str, Any], where: str, text: str = "") -> SearchSpace:
    """A :class:`SearchSpace` from a parsed TOML mapping (see :func:`load_search_space`)."""
    unknown = set(data) - set(_TOP_KEYS)
    if unknown:
        raise ConfigError(f"{where}: unknown table(s) {sorted(unknown)}; known: {list(_TOP_KEYS)}")
    name = data.get("name", Path(where).stem)
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{where}: name must be a non-empty string")
    dims: list[Dim] = []
    fixed: dict[str, float | str] = {f"lead.{k}": v for k, v in _LEAD_DEFAULTS.items()}
    groups = {
        "weather": WEATHER_FIELDS,
        "lead": _LEAD_KEYS,
        "start": _START_KEYS,
        "run": _RUN_KEYS,
    }
    for group, allowed in groups.items():
        table = data.get(group, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: [{group}] must be a table")
        bad = set(table) - set(allowed)
        if bad:
            raise ConfigError(f"{where}: [{group}] unknown key(s) {sorted(bad)}; known: {allowed}")
        for key, value in table.items():
            dim, v = _range_or_fixed(group, key, value, where)
            if dim is not None:
                dims.append(dim)
                fixed.pop(dim.name, None)
            else:
                fixed[f"{group}.{key}"] = v
    generated = None
    for group in ("track", "controller"):
        table = data.get(group, "T3" if group == "track" else "C1")
        choices = _choices(group, table, where)
        if group == "track":  # track files relative to the space file
            choices = [_resolve(c, where) for c in choices]
        if group == "track" and "generated" in choices:
            gen = table.get("generated", {}) if isinstance(table, dict) else {}
            generated = _generated_from_dict(gen, where)
        if len(choices) == 1:
            fixed[group] = choices[0]
        else:
            dims.append(Dim(group, choices=tuple(choices)))
    if generated is not None:
        dims.extend(generated.dims())
    if not dims:
        raise ConfigError(f"{where}: nothing to search (give at least one range or choice)")
    params = _sampler_params(data.get("samplers", {}), where)
    space = SearchSpace(name, tuple(dims), fixed, generated, params, text)
    _check_corners(space, where)
    return space


def _resolve(name: str, where: str) -> str:
    if name.strip().lower().endswith(".toml") and not Path(name).is_absolute():
        return str(Path(where).parent / name)
    return name


def _generated_from_dict(table: object, where: str) -> GeneratedTracks:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: [track.generated] must be a table")
    bad = set(table) - set(_GEN_KEYS)
    if bad:
        raise ConfigError(f"{where}: [track.generated] unknown key(s) {sorted(bad)}")
    kw: dict[str, Any] = {}
    for key, value in table.items():
        if key == "arcs":
            if not isinstance(value, int) or isinstance(value, bool):
                raise ConfigError(f"{where}: [track.generated] arcs must be an integer")
            kw[key] = value
        elif key in ("curvature", "arc_length"):
            if not (isinstance(value, list) and len(value) == 2 and all(map(_is_number, value))):
                raise ConfigError(f"{where}: [track.generated] {key} must be [low, high]")
            kw[key] = (float(value[0]), float(value[1]))
        else:
            if not _is_number(value):
                raise ConfigError(f"{where}: [track.generated] {key} must be a number")
            kw[key] = float(value)
    try:
        return GeneratedTracks(**kw)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _sampler_params(table: object, where: str) -> dict[str, dict[str, float]]:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: [samplers] must be a table")
    out = {k: dict(v) for k, v in DEFAULT_SAMPLER_PARAMS.items()}
    for kind, params in table.items():
        if kind not in VERIFAI_SAMPLERS:
            raise ConfigError(f"{where}: [samplers.{kind}]: known: {', '.join(VERIFAI_SAMPLERS)}")
        if not isinstance(params, dict):
            raise ConfigError(f"{where}: [samplers.{kind}] must be a table")
        for key, value in params.items():
            if key not in out[kind]:
                raise ConfigError(
                    f"{where}: [samplers.{kind}] unknown key {key!r}; known: {sorted(out[kind])}"
                )
            if not _is_number(value):
                raise ConfigError(f"{where}: [samplers.{kind}] {key} must be a number")
            out[kind][key] = float(value)
    return out


def _check_corners(space: SearchSpace, where: str) -> None:
    """Build the candidates at the cube's corners and centre, so that a range outside what a
    scenario, weather, lead or track accepts fails now, naming the file."""
    import tempfile

    from percorr.control import make_batch_controller
    from percorr.sim.track import resolve_track

    for d in space.dims:
        for choice in d.choices:
            try:
                if d.name == "track" and choice != "generated":
                    resolve_track(choice)
                elif d.name == "controller":
                    make_batch_controller([choice])
            except ConfigError as exc:
                raise ConfigError(f"{where}: [{d.name}] {exc}") from None
    with tempfile.TemporaryDirectory() as tmp:
        for u in (0.0, 0.5, 1.0 - 1e-12):
            point = np.full(space.dimension, u)
            try:
                params = space.parameters(point)
                space.weather("check", params)
                if params.get("track") == "generated" and space.generated is not None:
                    space.generated.track("check", params)
                space.scenario(point, "check", 0, Path(tmp))
            except (ConfigError, KeyError, TypeError, ValueError) as exc:
                raise ConfigError(f"{where}: {exc}") from None


def example_space_path() -> Path:
    """The example search space shipped with the package."""
    ref = resources.files("percorr").joinpath(EXAMPLE_SPACE)
    return Path(str(ref))


def load_search_space(path: str | Path | None = None) -> SearchSpace:
    """Read a search space TOML file (default: the shipped example).

    Tables (a number fixes a field, ``[low, high]`` searches it uniformly)::

        name = "my-space"
        [run]        set_speed, timeout, finish
        [weather]    any field of percorr.sim.weather.Weather
        [lead]       speed (initial and cruise), brake_time, decel, target_speed, hold, accel
        [start]      gap, ego_offset, ego_heading, ego_speed, ego_start
        [track]      choices = ["T1", "T2", "T3", "generated"] (or one name / TOML path)
        [track.generated]  arcs, curvature = [lo, hi], arc_length = [lo, hi], transition,
                           run_in, run_out
        [controller] choices = ["C1", "C2", "C3"]
        [samplers.ce] alpha, thres, buckets   (also samplers.mab, samplers.sa, samplers.bo)
    """
    p = example_space_path() if path is None else Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read search space {p}: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: malformed TOML: {exc}") from None
    return search_space_from_dict(data, str(p), text)
