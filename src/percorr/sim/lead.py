"""The lead vehicle: it follows the lane centre with a scripted speed profile.

A profile is a cruise speed and a list of speed events. During an event the lead slows towards the
event's target speed at the event's deceleration, holds it, then resumes the cruise speed at the
profile's acceleration. A target of 0 with a large deceleration is a hard-brake-to-stop event.

Example (the shape used by the evaluation grid)::

    LeadProfile(cruise_speed=16.0, events=(
        LeadEvent(start_time=6.0, target_speed=8.0, decel=2.5, hold=3.0),    # slow-down
        LeadEvent(start_time=18.0, target_speed=2.0, decel=7.0, hold=2.0),   # hard brake
    ))
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from percorr.errors import ConfigError
from percorr.types import BoolArray, FloatArray

__all__ = ["LeadEvent", "LeadProfile", "lead_commands", "stack_profiles"]


@dataclass(frozen=True)
class LeadEvent:
    """One slow-down or brake event of the lead."""

    start_time: float  # [s] since episode start
    target_speed: float  # [m/s] speed to slow to
    decel: float  # [m/s^2] deceleration magnitude while slowing
    hold: float = 2.0  # [s] time spent at the target speed before resuming

    def __post_init__(self) -> None:
        if not np.isfinite(self.start_time) or self.start_time < 0:
            raise ConfigError(f"lead event start_time must be >= 0 s, got {self.start_time}")
        if not 0.0 <= self.target_speed <= 60.0:
            raise ConfigError(
                f"lead event target_speed must be in [0, 60] m/s, got {self.target_speed}"
            )
        if not 0.1 <= self.decel <= 10.0:
            raise ConfigError(f"lead event decel must be in [0.1, 10] m/s^2, got {self.decel}")
        if not 0.0 <= self.hold <= 600.0:
            raise ConfigError(f"lead event hold must be in [0, 600] s, got {self.hold}")


@dataclass(frozen=True)
class LeadProfile:
    """Cruise speed plus ordered speed events (see module docstring)."""

    cruise_speed: float = 16.0  # [m/s]
    events: tuple[LeadEvent, ...] = field(default_factory=tuple)
    accel: float = 1.5  # [m/s^2] acceleration when resuming cruise

    def __post_init__(self) -> None:
        if not 0.0 <= self.cruise_speed <= 60.0:
            raise ConfigError(f"lead cruise_speed must be in [0, 60] m/s, got {self.cruise_speed}")
        if not 0.1 <= self.accel <= 6.0:
            raise ConfigError(f"lead accel must be in [0.1, 6] m/s^2, got {self.accel}")
        starts = [e.start_time for e in self.events]
        if starts != sorted(starts):
            raise ConfigError("lead events must be ordered by start_time")

    def event_end_times(self, initial_speed: float | None = None) -> list[float]:
        """When each event stops holding [s], assuming it starts from the cruise speed."""
        v0 = self.cruise_speed if initial_speed is None else initial_speed
        return [
            e.start_time + max(0.0, v0 - e.target_speed) / e.decel + e.hold for e in self.events
        ]


@dataclass(frozen=True)
class _StackedProfiles:
    cruise: FloatArray  # (B,)
    accel: FloatArray  # (B,)
    start: FloatArray  # (B, E)
    end: FloatArray  # (B, E)
    target: FloatArray  # (B, E)
    decel: FloatArray  # (B, E)


def stack_profiles(profiles: Sequence[LeadProfile]) -> _StackedProfiles:
    """Pad a batch of profiles into arrays (events that do not exist never activate)."""
    b = len(profiles)
    e = max([len(p.events) for p in profiles] + [1])
    start = np.full((b, e), np.inf)
    end = np.full((b, e), -np.inf)
    target = np.zeros((b, e))
    decel = np.ones((b, e))
    for i, p in enumerate(profiles):
        for j, (ev, t_end) in enumerate(zip(p.events, p.event_end_times(), strict=True)):
            start[i, j], end[i, j] = ev.start_time, t_end
            target[i, j], decel[i, j] = ev.target_speed, ev.decel
    return _StackedProfiles(
        cruise=np.array([p.cruise_speed for p in profiles], dtype=np.float64),
        accel=np.array([p.accel for p in profiles], dtype=np.float64),
        start=start,
        end=end,
        target=target,
        decel=decel,
    )


def lead_commands(
    profiles: _StackedProfiles, t: float | FloatArray
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Commanded speed, rate limit and braking flag of each lead at time ``t``.

    Returns ``(v_cmd (B,) [m/s], rate (B,) [m/s^2], braking (B,) bool)``: the lead moves its speed
    towards ``v_cmd`` by at most ``rate * dt`` per step; ``braking`` is true while an event is
    active (brake lights).
    """
    t_arr = np.broadcast_to(np.asarray(t, dtype=np.float64), profiles.cruise.shape)[:, None]
    active = (t_arr >= profiles.start) & (t_arr < profiles.end)
    any_active = active.any(axis=1)
    # The latest active event wins.
    last = np.where(active, np.arange(active.shape[1])[None, :], -1).max(axis=1)
    idx = np.clip(last, 0, None)
    rows = np.arange(len(idx))
    v_cmd = np.where(any_active, profiles.target[rows, idx], profiles.cruise)
    rate = np.where(any_active, profiles.decel[rows, idx], profiles.accel)
    return v_cmd, rate, np.asarray(any_active, dtype=bool)


def step_lead_speed(v: FloatArray, v_cmd: FloatArray, rate: FloatArray, dt: float) -> FloatArray:
    """Move speeds ``(B,)`` towards ``v_cmd`` by at most ``rate * dt``; never negative."""
    dv = np.clip(v_cmd - v, -rate * dt, rate * dt)
    return np.maximum(v + dv, 0.0)
