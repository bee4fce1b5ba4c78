"""The scenes of a collection run (:func:`plan_scenes`): which weather, track, traffic and
controller each scene gets, and its initial state. :mod:`percorr.experiment.collect` runs them.

Each scene draws its own initial offset, heading, gap and speeds, and one of three kinds of
traffic (``follow``, ``approach``, ``free``; see :mod:`percorr.experiment.collect`), from the
run's generator, so that a plan depends on the run's weathers, tracks, size and seed only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np

from percorr.control.longitudinal import rss_max_speed
from percorr.errors import ConfigError
from percorr.sim.lead import LeadEvent, LeadProfile
from percorr.sim.scenario import Scenario
from percorr.sim.track import BUILTIN_TRACKS, resolve_track
from percorr.sim.weather import Weather, resolve_weather
from percorr.sim.world import DT
from percorr.types import VEHICLE_LENGTH

__all__ = [
    "COLLECT_TRACKS",
    "SCENE_KINDS",
    "CollectConfig",
    "ScenePlan",
    "plan_scenes",
    "resolve_names",
    "track_ids",
]

COLLECT_TRACKS: Final = ("T1", "T2", "T3")
SCENE_KINDS: Final = ("follow", "approach", "free")
_KIND_CYCLE: Final = ("follow", "approach", "follow", "free")  # half the scenes follow
_CONTROLLERS: Final = ("C1", "C2", "C3")
_GAP_MARGINS: Final = (1.0, 2.0, 3.5)  # [m] controller's spare gap in ``follow`` scenes


@dataclass(frozen=True)
class CollectConfig:
    """How D is collected: episode length, oversampling and the excitation (SI units)."""

    duration: float = 12.5  # [s] length of every episode
    oversample: float = 4.0  # >= 1: at least this many run steps per requested pair
    # "compact": as few scenes as give the steps; "grid": every weather x track, repeated (the
    # plan before 2026-12-22, kept for the test-weather pairs so their numbers stay as they were)
    plan: str = "compact"
    bias_std: float = 0.8  # [m] stationary std of the lateral bias added to the seen d_L
    bias_length: float = 25.0  # [m] correlation length of the bias along the road
    bias_max: float = 1.45  # [m] the bias is clipped to +-bias_max
    guard: float = 1.5  # [m] true |d_L| beyond which a bias pushing outwards is cut back
    steer_std: float = 0.015  # [-] stationary std of the steering disturbance (steer units)
    steer_tau: float = 1.0  # [s] correlation time of the steering disturbance
    max_offset: float = 1.1  # [m] largest initial |d_L|
    max_heading: float = 0.16  # [rad] largest initial |theta|
    min_set_speed: float = 9.0  # [m/s]
    max_set_speed: float = 20.0  # [m/s]

    def __post_init__(self) -> None:
        positive = ("duration", "oversample", "bias_length", "steer_tau", "min_set_speed", "guard")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"CollectConfig.{name} must be positive, got {value}")
        for name in ("bias_std", "bias_max", "steer_std", "max_offset", "max_heading"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"CollectConfig.{name} must be >= 0, got {value}")
        if self.oversample < 1.0:
            raise ConfigError(f"CollectConfig.oversample must be >= 1, got {self.oversample}")
        if self.plan not in ("compact", "grid"):
            raise ConfigError(f"CollectConfig.plan must be 'compact' or 'grid', got {self.plan!r}")
        if not 1.0 <= self.duration <= 600.0:
            raise ConfigError(f"CollectConfig.duration must be in [1, 600] s, got {self.duration}")
        if self.max_offset > 1.5 or self.max_heading > 0.5:
            raise ConfigError("CollectConfig: max_offset <= 1.5 m and max_heading <= 0.5 rad")
        if not self.min_set_speed <= self.max_set_speed <= 40.0:
            raise ConfigError("CollectConfig: need min_set_speed <= max_set_speed <= 40 m/s")


@dataclass(frozen=True)
class ScenePlan:
    """One scene of a collection run: its scenario, controller tag, kind and index labels."""

    scenario: Scenario
    controller: str  # tag of the BatchController row, e.g. "C2:2.5"
    kind: str  # one of SCENE_KINDS
    weather_index: int  # into the run's weather list
    track_id: int  # numeric id of the track (see track_ids)


def track_ids(tracks: Sequence[str]) -> dict[str, int]:
    """Numeric id per track name: built-ins keep their number (T1 -> 1), others follow from 100."""
    out: dict[str, int] = {}
    for i, t in enumerate(tracks):
        key = t.strip().upper()
        out[t] = BUILTIN_TRACKS.index(key) + 1 if key in BUILTIN_TRACKS else 100 + i
    return out


def resolve_names(
    weathers: Sequence[str], tracks: Sequence[str]
) -> tuple[list[Weather], list[float]]:
    """The run's weathers and its tracks' lengths [m]; :class:`ConfigError` for none, repeats
    or unknown names."""
    if not weathers:
        raise ConfigError("collect needs at least one weather")
    if not tracks:
        raise ConfigError("collect needs at least one track")
    if len(set(weathers)) != len(weathers) or len(set(tracks)) != len(tracks):
        raise ConfigError("weathers and tracks must not repeat")
    ws = [resolve_weather(w) for w in weathers]
    lengths = [resolve_track(t).length for t in tracks]
    return ws, lengths


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _safe_speed(v: float, gap: float, v_lead: float, margin: float) -> float:
    """``v`` capped so that the initial bumper gap keeps the RSS distance plus ``margin``."""
    cap = float(rss_max_speed(gap - VEHICLE_LENGTH - margin, v_lead))
    return float(np.clip(min(v, cap), 0.0, 50.0))


def _lead_and_gap(
    kind: str, rng: np.random.Generator, set_speed: float, duration: float
) -> tuple[LeadProfile, float, float, float, float]:
    """Lead profile, initial gap [m], lead speed [m/s], ego speed [m/s], gap margin [m]."""
    events: tuple[LeadEvent, ...]
    if kind == "follow":
        cruise = _u(rng, 6.0, 14.0)
        v_lead = _u(rng, 4.0, cruise)
        gap = _u(rng, 12.0, 40.0)
        margin = float(rng.choice(_GAP_MARGINS))
        t1 = _u(rng, 1.0, 3.5)
        e1 = LeadEvent(t1, _u(rng, 0.0, 1.0), _u(rng, 4.0, 8.0), _u(rng, 3.0, 6.0))
        t2 = t1 + cruise / e1.decel + e1.hold + _u(rng, 2.0, 4.0)
        e2 = LeadEvent(t2, _u(rng, 0.0, 2.0), _u(rng, 3.0, 8.0), _u(rng, 2.0, 4.0))
        events = (e1, e2) if t2 < duration else (e1,)
        ego = _u(rng, max(0.0, v_lead - 3.0), v_lead + 2.0)
    elif kind == "approach":
        cruise = _u(rng, 4.0, 12.0)
        v_lead = cruise
        gap = _u(rng, 45.0, 95.0)
        margin = 5.0
        ev = LeadEvent(_u(rng, 3.0, 8.0), _u(rng, 0.0, 3.0), _u(rng, 3.0, 8.0), _u(rng, 1.5, 4.0))
        events = (ev,)
        ego = _u(rng, 10.0, 18.0)
    else:
        cruise = _u(rng, min(set_speed + 4.0, 29.0), 30.0)
        v_lead = cruise
        gap = _u(rng, 110.0, 260.0)
        margin = 5.0
        if rng.random() < 0.5:  # slows late and comes into view from afar
            events = (LeadEvent(_u(rng, 4.0, 9.0), _u(rng, 4.0, 9.0), _u(rng, 2.0, 5.0), 600.0),)
        else:
            events = ()
        ego = _u(rng, 6.0, set_speed)
    lead = LeadProfile(cruise_speed=cruise, events=events, accel=_u(rng, 1.5, 3.0))
    return lead, gap, v_lead, _safe_speed(ego, gap, v_lead, margin), margin


def _scene_cells(
    n_weathers: int, n_tracks: int, n_pairs: int, config: CollectConfig
) -> list[tuple[int, int, str]]:
    """``(weather index, track index, kind)`` of every scene of a run, in order."""
    steps = max(round(config.duration / DT), 1)
    if config.plan == "grid":
        combos = n_weathers * n_tracks
        replicas = max(1, math.ceil(config.oversample * n_pairs / (combos * steps)))
        return [
            (wi, ti, _KIND_CYCLE[(wi * n_tracks + ti + rep) % len(_KIND_CYCLE)])
            for rep in range(replicas)
            for wi in range(n_weathers)
            for ti in range(n_tracks)
        ]
    n_scenes = max(n_weathers, math.ceil(config.oversample * n_pairs / steps))
    cells = []
    for k in range(n_scenes):
        wi, rep = k % n_weathers, k // n_weathers
        cells.append((wi, (wi + rep) % n_tracks, _KIND_CYCLE[(wi + rep) % len(_KIND_CYCLE)]))
    return cells


def plan_scenes(
    weathers: Sequence[str],
    tracks: Sequence[str],
    n_pairs: int,
    rng: np.random.Generator,
    config: CollectConfig = CollectConfig(),
) -> list[ScenePlan]:
    """The scenes of one run: as many as give ``config.oversample * n_pairs`` steps (at least
    one per weather), weathers in turn; each weather's scenes go through the tracks in turn and
    through the kinds (half ``follow``), so that every weather gets every track and kind as soon
    as it has enough scenes. With ``config.plan == "grid"``: every weather x track, repeated
    until there are enough steps, kinds rotating (the plan before 2026-12-22)."""
    ws, lengths = resolve_names(weathers, tracks)
    ids = track_ids(tracks)
    plans: list[ScenePlan] = []
    for k, (wi, ti, kind) in enumerate(_scene_cells(len(ws), len(tracks), n_pairs, config)):
        w_name, t_name = weathers[wi], tracks[ti]
        set_speed = _u(rng, config.min_set_speed, config.max_set_speed)
        lead, gap, v_lead, ego, margin = _lead_and_gap(kind, rng, set_speed, config.duration)
        heading = _u(rng, -config.max_heading, config.max_heading)
        offset = _u(rng, -config.max_offset, config.max_offset)
        if offset * heading > 0:  # heading outwards: start nearer the centre
            offset *= 0.3
        room = lengths[ti] - config.duration * max(set_speed, ego) - 10.0
        start = _u(rng, 0.0, max(room, 0.0))
        ctrl = _CONTROLLERS[int(rng.integers(len(_CONTROLLERS)))]
        sc = Scenario(
            name=f"collect-{k:04d}-{Path(w_name).stem}-{Path(t_name).stem}-{kind}",
            track=t_name,
            weather=w_name,
            controller=ctrl,
            lead=lead,
            ego_speed=ego,
            lead_speed=v_lead,
            gap=gap,
            ego_start=start,
            ego_offset=offset,
            ego_heading=heading,
            set_speed=set_speed,
            timeout=config.duration,
            seed=k,
        )
        plans.append(ScenePlan(sc, f"{ctrl}:{margin:g}", kind, wi, ids[t_name]))
    return plans
