"""Falsification: search a space of scenarios for runs of the closed loop that become unsafe.

A **search space** (a TOML file, :func:`load_search_space`; an example ships as
``percorr/data/falsify/example.toml``) names, for the weather, the lead's behaviour, the start,
the track and the controller, which fields are fixed and which are searched, each over a range
``[low, high]`` or a list of choices. A candidate is a point ``u`` of the unit cube
``[0, 1]^d``, one coordinate per searched field (a choice field takes the ``floor(u k)``-th of
its ``k`` choices); :meth:`SearchSpace.scenario` turns it into a :class:`~percorr.sim.scenario.
Scenario` whose weather (and generated track) are written as TOML files.

**Objective.** Every run is scored by its robustness ``rho`` (:mod:`percorr.search.
robustness`): the smallest margin to the unsafe set over the episode, in metres, ``<= 0``
exactly when the run was unsafe. Samplers minimise ``rho``.

**Samplers** share one small interface (:class:`Sampler`: ``ask(n)`` points, ``tell(rho)``):

* ``random``: uniform sampling of the cube (the baseline, numpy, no extra package);
* ``ce``, ``sa``, ``mab``, ``bo``: VerifAI's cross-entropy, simulated-annealing, multi-armed
  bandit and Bayesian-optimisation samplers (:class:`VerifaiSampler`;
  ``pip install -e ".[falsify]"``, and ``".[falsify-bo]"`` for ``bo``, which needs GPyOpt).

Each round asks every sampler for ``batch`` candidates, runs each sampler's candidates as one
lockstep batch (through an execution backend, :mod:`percorr.search.backends`, so rounds
resume and can run on Ray) and tells every sampler its robustness values; the samplers learn
between rounds, not within one. All samplers get the same budget in the same run.

**Distinct failures.** Two failures are the same failure when their candidates lie close
together: a failure counts as *distinct* when its root-mean-square distance to every earlier
distinct failure of the same sampler, over the coordinates of the unit cube, is at least
``delta`` (default 0.1, a tenth of every range on average). A choice coordinate is taken at its
choice's centre (so two candidates with the same choice differ by 0 there), and the coordinates
of a generated track count only for candidates on a generated track (0.5 otherwise).

**Replay.** Every failure found is written to ``failures.toml`` (``[[scenario]]`` tables, their
weather and track files beside it) and replayed at once exactly as
``percorr evaluate --scenario-file failures.toml`` replays it: the file's scenarios as one batch
with the same observer and seed. A scene's noise depends on its batch-mates (see
:mod:`percorr.search.backends`), so a failure found inside a search batch may pass in the
replay batch; such scenarios are dropped and the replay repeated until every scenario of the
file fails. What ``percorr evaluate`` then prints is, bit for bit, what ``replay/results.csv``
holds.

Output folder::

    space.toml                 the search space that was used
    scenarios/                 weather (and track) files of every candidate
    batches/                   one checkpoint per finished batch (a restart resumes from them)
    evaluations.parquet, .csv  every evaluated candidate: sampler, order, robustness, outcome,
                               parameters, unit-cube coordinates, failure and distinct flags
    failures.toml              the failures, replayable with percorr evaluate
    replay/results.csv         the replay's results (what percorr evaluate writes)
    summary.json, comparison.md  per sampler: failures, distinct failures, simulations to the
                               first failure, and the ratios against uniform random sampling
    failures_vs_simulations.png
"""

from __future__ import annotations

import contextlib
import csv
import math
import random
import tomllib
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Final, Protocol

import numpy as np

from percorr.errors import ConfigError
from percorr.experiment.scenario_files import scenarios_toml, track_toml, weather_toml
from percorr.rng import child_seed, make_rng
from percorr.search.backends import (
    Backend,
    BatchJob,
    BatchResult,
    ObserverSpec,
    run_sweep,
)
from percorr.sim.lead import LeadEvent, LeadProfile
from percorr.sim.scenario import Scenario
from percorr.sim.track import Segment, Track
from percorr.sim.weather import WEATHER_FIELDS, Weather
from percorr.types import MAX_CURVATURE, FloatArray
from percorr.util.files import write_json, write_text_atomic

__all__ = [
    "DEFAULT_DELTA",
    "EXAMPLE_SPACE",
    "MAX_CURVATURE",
    "SAMPLERS",
    "Dim",
    "FalsifyConfig",
    "FalsifyRun",
    "GeneratedTracks",
    "Sampler",
    "SamplerSummary",
    "SearchSpace",
    "UniformSampler",
    "VerifaiSampler",
    "distinct_flags",
    "example_space_path",
    "falsify",
    "load_search_space",
    "make_sampler",
    "plot_failures",
    "summarise",
]

SAMPLERS: Final = ("random", "ce", "sa", "mab", "bo")
VERIFAI_SAMPLERS: Final = ("ce", "sa", "mab", "bo")
DEFAULT_DELTA: Final = 0.1
EXAMPLE_SPACE: Final = "data/falsify/example.toml"  # inside the package

# Sampler settings used when the space file gives none (rho is in metres).
DEFAULT_SAMPLER_PARAMS: Final[dict[str, dict[str, float]]] = {
    # cross-entropy: 5 buckets per coordinate; a run closer than 0.9 m to the unsafe set moves
    # the bucket distribution towards it (smoothing alpha)
    "ce": {"alpha": 0.9, "thres": 0.9, "buckets": 5},
    # bandit: per coordinate, the bucket with the highest UCB score of "rho < thres"
    "mab": {"alpha": 0.9, "thres": 0.9, "buckets": 5},
    # annealing: initial temperature [m], proposal width decay per step, steps per epoch
    "sa": {"T": 0.5, "decay_rate": 0.9, "iterations": 20},
    # Bayesian optimisation: random points before the Gaussian process takes over
    "bo": {"init_num": 10},
}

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


# ----------------------------------------------------------------------------- the space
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
    """Fixed and searched fields of candidate scenarios (see the module docstring)."""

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
        """``(d,)`` coordinates for distinct-failure distances (see the module docstring)."""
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


# ----------------------------------------------------------------------------- samplers
class Sampler(Protocol):
    """Proposes points of the unit cube and learns from their robustness."""

    name: str

    def ask(self, n: int) -> FloatArray:
        """``(n, d)`` points in ``[0, 1]``."""
        ...

    def tell(self, rho: FloatArray) -> None:
        """Robustness ``(n,)`` [m] of the points of the last :meth:`ask`, in order."""
        ...


@dataclass
class UniformSampler:
    """Uniform random points of the cube (the baseline)."""

    dimension: int
    rng: np.random.Generator
    name: str = "random"

    def ask(self, n: int) -> FloatArray:
        return self.rng.random((n, self.dimension))

    def tell(self, rho: FloatArray) -> None:
        del rho


def _import_verifai() -> Any:
    try:
        with warnings.catch_warnings():  # Scenic, imported by VerifAI, warns about sys.excepthook
            warnings.simplefilter("ignore", UserWarning)
            from dotmap import DotMap
            from verifai.features import Box, Feature, FeatureSpace
            from verifai.samplers import FeatureSampler
    except ImportError as exc:
        raise ConfigError(
            f"VerifAI's samplers need the falsify extra: pip install -c constraints.txt -e "
            f'".[falsify]" ({exc})'
        ) from None
    return DotMap, Box, Feature, FeatureSpace, FeatureSampler


class VerifaiSampler:
    """One of VerifAI's samplers over the unit cube, behind :class:`Sampler`.

    VerifAI draws from numpy's and Python's global generators; each sampler here keeps states of
    its own, seeded from ``seed``, and swaps them in only while it works, so samplers do not
    disturb each other or the rest of the program, and the same seed gives the same points.

    Batches: ``ask(n)`` draws ``n`` samples before any feedback, ``tell`` feeds them back in
    order. Two workarounds of VerifAI 2.2.0 behaviour, both in this adapter only:

    * ``sa``: the simulated-annealing sampler clears its "first sample" flag only on feedback
      ``None``, which its own assertion then rejects, so through the sampling API it would draw
      every point uniformly. The adapter clears the flag after the first point, so that later
      points are proposals around the current one (width shrinking by ``decay_rate`` per step)
      accepted by the Metropolis rule at temperature ``T``.
    * ``bo``: a batch from one Gaussian-process fit would be ``n`` near-copies of one point.
      Within a batch the adapter feeds each suggestion back with a "constant liar" value (the
      mean robustness seen so far) before asking for the next, and replaces the lies by the
      true values at ``tell``.
    """

    def __init__(self, kind: str, dimension: int, seed: int, params: Mapping[str, float]) -> None:
        if kind not in VERIFAI_SAMPLERS:
            raise ConfigError(f"unknown VerifAI sampler {kind!r}; known: {VERIFAI_SAMPLERS}")
        dotmap, box, feature, feature_space, feature_sampler = _import_verifai()
        self.name = kind
        self.kind = kind
        self.dimension = dimension
        self._np_state = np.random.RandomState(seed % 2**32).get_state()
        self._py_state = random.Random(seed).getstate()
        space = feature_space({"u": feature(box(*[(0.0, 1.0)] * dimension))})
        p = dict(params)
        with self._own_random():
            if kind == "ce":
                self._s = feature_sampler.crossEntropySamplerFor(space, self._bucket_params(p))
            elif kind == "mab":
                self._s = feature_sampler.multiArmedBanditSamplerFor(space, self._bucket_params(p))
            elif kind == "sa":
                sa = dotmap(
                    T=float(p["T"]),
                    decay_rate=float(p["decay_rate"]),
                    iterations=int(p["iterations"]),
                    num_epoch=10**9,  # never run out (its end raises a NameError in 2.2.0)
                )
                self._s = feature_sampler.simulatedAnnealingSamplerFor(space, sa)
            else:
                try:
                    import GPyOpt  # noqa: F401  (VerifAI's BayesOptSampler imports it lazily)
                except Exception as exc:  # ImportError, or pkg_resources missing in GPyOpt
                    raise ConfigError(
                        "the bo sampler needs GPyOpt and GPy: pip install -c constraints.txt "
                        f'-e ".[falsify-bo]" ({type(exc).__name__}: {exc})'
                    ) from None
                bo = dotmap(init_num=int(p["init_num"]))
                self._s = feature_sampler.bayesianOptimizationSamplerFor(space, BO_params=bo)
        self._pending: list[tuple[Any, Any]] = []
        self._dotmap = dotmap
        self._rho_seen: list[float] = []
        self._lies = 0

    def _bucket_params(self, p: Mapping[str, float]) -> Any:
        dm = _import_verifai()[0]
        return dm(
            alpha=float(p["alpha"]),
            thres=float(p["thres"]),
            cont=dm(buckets=int(p["buckets"]), dist=None),
            disc=dm(dist=None),
        )

    @contextlib.contextmanager
    def _own_random(self) -> Iterator[None]:
        # VerifAI draws from the legacy global generators: swap this sampler's states in.
        saved_np, saved_py = np.random.get_state(), random.getstate()  # noqa: NPY002
        np.random.set_state(self._np_state)  # noqa: NPY002
        random.setstate(self._py_state)
        try:
            yield
        finally:
            self._np_state, self._py_state = np.random.get_state(), random.getstate()  # noqa: NPY002
            np.random.set_state(saved_np)  # noqa: NPY002
            random.setstate(saved_py)

    def _inner(self) -> Any:
        """The box sampler inside VerifAI's wrappers (simulated annealing, BO)."""
        return self._s.domainSampler.samplers[0]

    def ask(self, n: int) -> FloatArray:
        if self._pending:
            raise RuntimeError("tell() the robustness of the last batch before asking again")
        out = np.empty((n, self.dimension))
        with self._own_random():
            inner: Any = self._inner() if self.kind in ("sa", "bo") else None
            lie_ok = self.kind == "bo" and len(inner.X) >= inner.init_num
            for j in range(n):
                sample, info = self._s.getSample()
                if self.kind == "sa" and inner.is_first_sample:
                    inner.is_first_sample = False  # see the class docstring
                self._pending.append((sample, info))
                out[j] = np.clip(np.asarray(sample.u, dtype=np.float64), 0.0, 1.0)
                if lie_ok and j < n - 1:
                    lie = float(np.mean(self._rho_seen)) if self._rho_seen else 0.0
                    self._s.update(sample, info, lie)
                    self._lies += 1
        return out

    def tell(self, rho: FloatArray) -> None:
        rho = np.asarray(rho, dtype=np.float64)
        if rho.shape != (len(self._pending),):
            raise ValueError(f"expected {len(self._pending)} robustness values, got {rho.shape}")
        with self._own_random():
            if self._lies:
                inner = self._inner()
                keep = len(inner.X) - self._lies
                inner.X, inner.Y = inner.X[:keep], inner.Y[:keep]
                self._lies = 0
            for (sample, info), r in zip(self._pending, rho, strict=True):
                self._s.update(sample, info, float(r))
        self._rho_seen.extend(float(r) for r in rho)
        self._pending = []


def make_sampler(
    kind: str, dimension: int, seed: int, params: Mapping[str, Mapping[str, float]] | None = None
) -> Sampler:
    """A sampler by name (:data:`SAMPLERS`), seeded."""
    if kind == "random":
        return UniformSampler(dimension, make_rng(seed))
    if kind in VERIFAI_SAMPLERS:
        p = (params or DEFAULT_SAMPLER_PARAMS).get(kind, DEFAULT_SAMPLER_PARAMS[kind])
        return VerifaiSampler(kind, dimension, seed, p)
    raise ConfigError(f"unknown sampler {kind!r}; known: {', '.join(SAMPLERS)}")


# ----------------------------------------------------------------------------- the search
@dataclass(frozen=True)
class FalsifyConfig:
    """One falsification run."""

    samplers: tuple[str, ...] = ("random", "ce", "sa", "mab")
    budget: int = 160  # simulations per sampler
    batch: int = 16  # candidates per sampler per round (one lockstep batch)
    seed: int = 0  # sampler seeds and the worlds' render seed
    delta: float = DEFAULT_DELTA  # RMS distance that separates distinct failures

    def __post_init__(self) -> None:
        if not self.samplers:
            raise ConfigError("give at least one sampler")
        unknown = [s for s in self.samplers if s not in SAMPLERS]
        if unknown:
            raise ConfigError(f"unknown sampler(s) {unknown}; known: {', '.join(SAMPLERS)}")
        if len(set(self.samplers)) != len(self.samplers):
            raise ConfigError("each sampler may be named once")
        if self.budget < 1 or self.batch < 1:
            raise ConfigError(f"budget and batch must be >= 1, got {self.budget}, {self.batch}")
        if not self.delta >= 0.0:
            raise ConfigError(f"delta must be >= 0, got {self.delta}")


@dataclass(frozen=True)
class SamplerSummary:
    """One sampler's results (simulations count from 1)."""

    sampler: str
    simulations: int
    failures: int
    distinct_failures: int
    first_failure: int | None  # simulations spent up to and including the first failure
    best_robustness: float  # [m]
    failures_start_in_R: int  # failures whose start lay in R


@dataclass
class FalsifyRun:
    """What :func:`falsify` produced (the files are in ``out``)."""

    out: Path
    records: list[dict[str, Any]]
    summaries: list[SamplerSummary]
    comparison: dict[str, Any]
    replay: dict[str, Any]


def distinct_flags(points: FloatArray, failed: np.ndarray, delta: float) -> np.ndarray:
    """``(n,) bool``: which failures are distinct, greedily in order (module docstring).

    ``points (n, d)``: distance coordinates; ``failed (n,) bool``.
    """
    pts = np.asarray(points, dtype=np.float64)
    out = np.zeros(len(pts), dtype=bool)
    kept: list[FloatArray] = []
    for i in np.flatnonzero(failed):
        if all(np.sqrt(np.mean((pts[i] - k) ** 2)) >= delta for k in kept):
            out[i] = True
            kept.append(pts[i])
    return out


def _record(
    sampler: str,
    order: int,
    round_: int,
    sc: Scenario,
    params: Mapping[str, float | str],
    u: FloatArray,
    result: BatchResult,
    j: int,
    space: SearchSpace,
) -> dict[str, Any]:
    row, m = result.rows[j], result.margins[j]
    rec: dict[str, Any] = {
        "sampler": sampler,
        "simulation": order,
        "round": round_,
        "scenario": sc.name,
        "failure": not row.safe,
        "violation": row.violation,
        "robustness": m.robustness,
        "margin_lateral": m.lateral,
        "margin_gap": m.gap,
        "robustness_time": m.time,
        "end_time": row.end_time,
        "start_in_R": m.start_in_R,
    }
    for key in sorted(params):
        rec[key] = params[key]
    for d, x in zip(space.dims, u, strict=True):
        rec[f"u.{d.name}"] = float(x)
    return rec


def falsify(
    space: SearchSpace,
    config: FalsifyConfig,
    observer: ObserverSpec,
    backend: Backend,
    out: Path,
    on_batch: Callable[[int, int, bool], None] | None = None,
) -> FalsifyRun:
    """Search ``space`` with every sampler of ``config``; write the outputs under ``out``.

    ``on_batch(done, total, resumed)`` is called after every batch (progress display).
    """
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "space.toml", space.text or f'name = "{space.name}"\n')
    folder = out / "scenarios"
    samplers = [
        make_sampler(kind, space.dimension, child_seed(config.seed, k), space.sampler_params)
        for k, kind in enumerate(config.samplers)
    ]
    k_samplers = len(samplers)
    rounds = math.ceil(config.budget / config.batch)
    records: list[dict[str, Any]] = []
    scenarios: dict[str, Scenario] = {}
    done = 0
    for r in range(rounds):
        n = min(config.batch, config.budget - r * config.batch)
        jobs, asked = [], []
        for k, s in enumerate(samplers):
            u = s.ask(n)
            cands = []
            for j in range(n):
                order = r * config.batch + j + 1
                name = f"{s.name}-{order:04d}"
                sc, params = space.scenario(u[j], name, k * 1_000_000 + order, folder)
                cands.append((sc, params, order))
                scenarios[name] = sc
            asked.append((s, u, cands))
            jobs.append(BatchJob.of(r * k_samplers + k, [c[0] for c in cands]))

        def progress(result: BatchResult, resumed: bool) -> None:
            nonlocal done
            done += 1
            if on_batch is not None:
                on_batch(done, rounds * k_samplers, resumed)

        results = run_sweep(
            jobs, observer, config.seed, backend, out / "batches", on_result=progress
        )
        for (s, u, cands), res in zip(asked, results, strict=True):
            s.tell(np.array([m.robustness for m in res.margins]))
            for j, (sc, params, order) in enumerate(cands):
                records.append(_record(s.name, order, r, sc, params, u[j], res, j, space))
    _mark_distinct(records, space, config.delta)
    summaries = summarise(records, config.samplers)
    comparison = compare_to_random(summaries, config)
    _write_evaluations(records, out)
    failures = [scenarios[rec["scenario"]] for rec in records if rec["failure"]]
    notes = {
        rec["scenario"]: (
            f"{rec['sampler']} simulation {rec['simulation']}: {rec['violation']}, "
            f"robustness {rec['robustness']!r} m in the search batch"
            + (", distinct" if rec["distinct"] else "")
        )
        for rec in records
        if rec["failure"]
    }
    replay = replay_failures(failures, observer, config.seed, out, notes)
    summary = {
        "space": space.name,
        "observer": observer.identity(),
        "config": {
            "samplers": list(config.samplers),
            "budget": config.budget,
            "batch": config.batch,
            "seed": config.seed,
            "delta": config.delta,
        },
        "samplers": [s.__dict__ for s in summaries],
        "comparison": comparison,
        "replay": replay,
    }
    write_json(out / "summary.json", summary, indent=2)
    write_text_atomic(out / "comparison.md", comparison_markdown(summaries, comparison, config))
    plot_failures(out / "evaluations.parquet", out / "failures_vs_simulations.png")
    return FalsifyRun(out, records, summaries, comparison, replay)


def _mark_distinct(records: list[dict[str, Any]], space: SearchSpace, delta: float) -> None:
    by_sampler: dict[str, list[dict[str, Any]]] = {}
    for rec in records:
        by_sampler.setdefault(rec["sampler"], []).append(rec)
    for recs in by_sampler.values():
        recs.sort(key=lambda r: r["simulation"])
        pts = np.array(
            [space.distance_coords(np.array([r[f"u.{d}"] for d in space.names])) for r in recs]
        )
        failed = np.array([r["failure"] for r in recs], dtype=bool)
        flags = distinct_flags(pts, failed, delta)
        for r, f in zip(recs, flags, strict=True):
            r["distinct"] = bool(f)
    rank = {kind: i for i, kind in enumerate(by_sampler)}
    records.sort(key=lambda r: (rank[r["sampler"]], r["simulation"]))


def summarise(
    records: Sequence[Mapping[str, Any]], samplers: Sequence[str]
) -> list[SamplerSummary]:
    """Per sampler (in the given order), counts from the evaluation records."""
    out = []
    for kind in samplers:
        recs = sorted((r for r in records if r["sampler"] == kind), key=lambda r: r["simulation"])
        fails = [r for r in recs if r["failure"]]
        out.append(
            SamplerSummary(
                sampler=kind,
                simulations=len(recs),
                failures=len(fails),
                distinct_failures=sum(bool(r["distinct"]) for r in recs),
                first_failure=int(fails[0]["simulation"]) if fails else None,
                best_robustness=min((float(r["robustness"]) for r in recs), default=math.nan),
                failures_start_in_R=sum(bool(r["start_in_R"]) for r in fails),
            )
        )
    return out


def compare_to_random(summaries: Sequence[SamplerSummary], config: FalsifyConfig) -> dict[str, Any]:
    """Ratios of every sampler against ``random`` (first failure, distinct failures).

    ``first_failure_ratio = random's simulations to its first failure / the sampler's``; when
    random found none in the budget, it is a lower bound with random's count taken as
    ``budget + 1`` (``first_failure_ratio_is_lower_bound``). ``distinct_ratio = the sampler's
    distinct failures / random's`` (``inf`` when random found none and the sampler some).
    """
    base = next((s for s in summaries if s.sampler == "random"), None)
    out: dict[str, Any] = {"baseline": "random" if base else None, "per_sampler": {}}
    if base is None:
        return out
    best_first: tuple[float, str] | None = None
    best_distinct: tuple[float, str] | None = None
    for s in summaries:
        if s.sampler == "random":
            continue
        entry: dict[str, Any] = {}
        if s.first_failure is not None:
            ref = base.first_failure if base.first_failure is not None else config.budget + 1
            entry["first_failure_ratio"] = ref / s.first_failure
            entry["first_failure_ratio_is_lower_bound"] = base.first_failure is None
        else:
            entry["first_failure_ratio"] = None
            entry["first_failure_ratio_is_lower_bound"] = False
        if base.distinct_failures > 0:
            entry["distinct_ratio"] = s.distinct_failures / base.distinct_failures
        else:
            entry["distinct_ratio"] = math.inf if s.distinct_failures > 0 else None
        out["per_sampler"][s.sampler] = entry
        fr, dr = entry["first_failure_ratio"], entry["distinct_ratio"]
        if fr is not None and (best_first is None or fr > best_first[0]):
            best_first = (fr, s.sampler)
        if dr is not None and (best_distinct is None or dr > best_distinct[0]):
            best_distinct = (dr, s.sampler)
    out["best_first_failure"] = (
        {"sampler": best_first[1], "ratio": best_first[0]} if best_first else None
    )
    out["best_distinct"] = (
        {"sampler": best_distinct[1], "ratio": best_distinct[0]} if best_distinct else None
    )
    out["target_first_failure_10x"] = bool(best_first and best_first[0] >= 10.0)
    out["target_distinct_10x"] = bool(best_distinct and best_distinct[0] >= 10.0)
    return out


def _fmt_ratio(x: float | None, lower: bool = False) -> str:
    if x is None:
        return "–"
    if math.isinf(x):
        return "∞"
    return f"{'≥ ' if lower else ''}{x:.2f}×"


def comparison_markdown(
    summaries: Sequence[SamplerSummary], comparison: Mapping[str, Any], config: FalsifyConfig
) -> str:
    """The per-sampler table of a run, with the ratios against random."""
    per = comparison.get("per_sampler", {})
    lines = [
        f"Budget {config.budget} simulations per sampler, batches of {config.batch}, seed "
        f"{config.seed}; distinct = RMS distance >= {config.delta} in the unit cube.",
        "",
        "| sampler | simulations | failures | distinct failures | simulations to first failure "
        "| best robustness [m] | first-failure ratio vs random | distinct ratio vs random |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in summaries:
        e = per.get(s.sampler, {})
        first = str(s.first_failure) if s.first_failure is not None else f"none in {s.simulations}"
        if s.sampler == "random":
            r_first = r_distinct = "1 (baseline)"
        else:
            lower = bool(e.get("first_failure_ratio_is_lower_bound", False))
            r_first = _fmt_ratio(e.get("first_failure_ratio"), lower)
            r_distinct = _fmt_ratio(e.get("distinct_ratio"))
        lines.append(
            f"| {s.sampler} | {s.simulations} | {s.failures} | {s.distinct_failures} | {first} "
            f"| {s.best_robustness:.3f} | {r_first} | {r_distinct} |"
        )
    return "\n".join(lines) + "\n"


def _write_evaluations(records: Sequence[Mapping[str, Any]], out: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not records:
        return
    columns = list(records[0])
    for rec in records:
        for key in rec:
            if key not in columns:
                columns.append(key)
    data = {c: [rec.get(c) for rec in records] for c in columns}
    table = pa.table(data)
    tmp = out / ".evaluations.parquet.tmp"
    pq.write_table(table, tmp)
    tmp.replace(out / "evaluations.parquet")
    lines: list[str] = []

    class _Sink:
        def write(self, s: str) -> int:
            lines.append(s)
            return len(s)

    w = csv.writer(_Sink(), lineterminator="\n")
    w.writerow(columns)
    for rec in records:
        w.writerow([repr(v) if isinstance(v, float) else v for v in (rec.get(c) for c in columns)])
    write_text_atomic(out / "evaluations.csv", "".join(lines))


def replay_failures(
    failures: Sequence[Scenario],
    observer: ObserverSpec,
    seed: int,
    out: Path,
    notes: Mapping[str, str] | None = None,
    max_rounds: int = 6,
) -> dict[str, Any]:
    """Write ``failures.toml`` and replay it as ``percorr evaluate`` would (the file's scenarios
    as one batch, same observer and seed), dropping scenarios that pass until every remaining
    one fails.

    Writes ``replay/results.csv`` (exactly what ``percorr evaluate`` writes for the file) and
    ``replay/robustness.csv``; replay batches are checkpointed under ``replay/batches``.
    Returns counts and the replay command.
    """
    from percorr.experiment.evaluate import write_results_csv
    from percorr.search.backends import LocalBackend, split_batches, sweep_rows
    from percorr.sim.scenario import load_scenarios_toml

    path = out / "failures.toml"
    command = _replay_command(observer, path, seed)
    info: dict[str, Any] = {"found": len(failures), "command": command}
    current = list(failures)
    rounds = 0
    while current and rounds < max_rounds:
        rounds += 1
        comments = [
            "Failures found by percorr falsify; every scenario below fails when the file is run",
            "as one batch with the same observer and seed:",
            f"  {command}",
        ]
        write_text_atomic(path, scenarios_toml(current, out, comments, notes))
        loaded = load_scenarios_toml(path)
        (result,) = run_sweep(
            split_batches(loaded), observer, seed, LocalBackend(), out / "replay" / "batches"
        )
        rows = sweep_rows([result])
        failing = [not r.safe for r in rows]
        if all(failing):
            write_results_csv(rows, out / "replay" / "results.csv")
            lines = ["scenario,violation,robustness"]
            lines += [
                f"{r.scenario},{r.violation},{m.robustness!r}"
                for r, m in zip(rows, result.margins, strict=True)
            ]
            write_text_atomic(out / "replay" / "robustness.csv", "\n".join(lines) + "\n")
            info.update(confirmed=len(current), rounds=rounds, file=str(path))
            return info
        current = [sc for sc, f in zip(current, failing, strict=True) if f]
    if path.exists():
        path.unlink()  # no file whose scenarios all fail: none that replays as it claims
    info.update(confirmed=0, rounds=rounds, file=None)
    return info


def _replay_command(observer: ObserverSpec, path: Path, seed: int) -> str:
    parts = ["percorr evaluate", f"--observer {observer.name}"]
    if observer.contract is not None:
        parts.append(f"--contract {observer.contract}")
    parts += [f"--scenario-file {path}", f"--seed {seed}"]
    return " ".join(parts)


def plot_failures(evaluations: Path, png: Path) -> Path:
    """Distinct failures (solid) and all failures (dashed) against simulations spent, per
    sampler, drawn from the saved ``evaluations.parquet``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pyarrow.parquet as pq

    table = pq.read_table(evaluations, columns=["sampler", "simulation", "failure", "distinct"])
    data = table.to_pydict()
    fig, ax = plt.subplots(figsize=(7.0, 4.2), dpi=120)
    order = list(dict.fromkeys(data["sampler"]))
    for i, kind in enumerate(order):
        idx = [j for j, s in enumerate(data["sampler"]) if s == kind]
        idx.sort(key=lambda j: data["simulation"][j])
        sims = np.array([data["simulation"][j] for j in idx])
        fails = np.cumsum([bool(data["failure"][j]) for j in idx])
        dist = np.cumsum([bool(data["distinct"][j]) for j in idx])
        color = f"C{i}"
        ax.step(sims, dist, where="post", color=color, lw=2.0, label=f"{kind}: distinct")
        ax.step(sims, fails, where="post", color=color, lw=1.0, ls="--", label=f"{kind}: all")
        if fails[-1] > 0:
            k = int(np.argmax(fails > 0))
            ax.plot(sims[k], 1, "o", color=color, ms=5)
    ax.set_xlabel("simulations spent (per sampler)")
    ax.set_ylabel("failures found")
    ax.set_title("Failures of the closed loop found per sampler (dot: first failure)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="upper left")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png)
    plt.close(fig)
    return png
