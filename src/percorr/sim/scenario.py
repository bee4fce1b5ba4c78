"""Scenarios: everything that defines one closed-loop run, and their TOML form.

A scenario names a track (built-in name or TOML path), a weather (preset name or TOML path), the
lead's speed profile, initial conditions, the controller that drives the ego, and a seed.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from percorr.errors import ConfigError
from percorr.sim.lead import LeadEvent, LeadProfile

__all__ = ["Scenario", "load_scenarios_toml", "scenario_from_dict"]


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run. Units SI; see :mod:`percorr.types` for the lane-frame conventions."""

    name: str
    track: str = "T3"  # built-in track name or path to a track TOML
    weather: str = "W6"  # weather preset name or path to a weather TOML
    controller: str = "C1"  # controller name (C1, C2, C3)
    lead: LeadProfile = field(default_factory=LeadProfile)
    ego_speed: float = 16.0  # [m/s] initial ego speed
    lead_speed: float | None = None  # [m/s] initial lead speed (default: lead cruise speed)
    gap: float = 35.0  # [m] initial centre-to-centre distance along the lane
    ego_start: float = 0.0  # [m] initial ego station
    ego_offset: float = 0.0  # [m] initial lateral offset d_L (left positive)
    ego_heading: float = 0.0  # [rad] initial heading relative to the lane
    set_speed: float = 20.0  # [m/s] the ego's cruise set speed
    timeout: float = 90.0  # [s] episode time limit
    finish: float | None = None  # [m] finish-line station (default: track end)
    seed: int = 0  # per-scenario seed (mixed with the world's reset seed)

    def __post_init__(self) -> None:
        if not self.name:
            raise ConfigError("scenario name must not be empty")
        checks = {
            "ego_speed": (0.0, 50.0),
            "gap": (5.0, 300.0),
            "ego_offset": (-1.5, 1.5),
            "ego_heading": (-0.5, 0.5),
            "set_speed": (1.0, 40.0),
            "timeout": (1.0, 3600.0),
        }
        for key, (lo, hi) in checks.items():
            value = getattr(self, key)
            if not (np.isfinite(value) and lo <= value <= hi):
                raise ConfigError(
                    f"scenario {self.name!r}: {key} must be in [{lo}, {hi}], got {value}"
                )
        if self.lead_speed is not None and not 0.0 <= self.lead_speed <= 60.0:
            raise ConfigError(
                f"scenario {self.name!r}: lead_speed must be in [0, 60], got {self.lead_speed}"
            )

    @property
    def initial_lead_speed(self) -> float:
        """[m/s] the lead's speed at t = 0."""
        return self.lead.cruise_speed if self.lead_speed is None else self.lead_speed

    def with_(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)


_SCENARIO_KEYS = {f.name for f in fields(Scenario)}
_EVENT_KEYS = {f.name for f in fields(LeadEvent)}
_LEAD_KEYS = {"cruise_speed", "accel", "events"}


def scenario_from_dict(data: dict[str, Any], source: str = "<dict>") -> Scenario:
    """Build a scenario from a plain mapping (as read from TOML), naming bad keys clearly."""
    unknown = set(data) - _SCENARIO_KEYS
    if unknown:
        raise ConfigError(
            f"{source}: unknown scenario key(s) {sorted(unknown)}; known: {sorted(_SCENARIO_KEYS)}"
        )
    if "name" not in data:
        raise ConfigError(f"{source}: every scenario needs a name")
    kwargs = dict(data)
    lead = kwargs.pop("lead", None)
    if lead is not None:
        if not isinstance(lead, dict):
            raise ConfigError(f"{source}: scenario {data['name']!r}: lead must be a table")
        bad = set(lead) - _LEAD_KEYS
        if bad:
            raise ConfigError(
                f"{source}: unknown lead key(s) {sorted(bad)}; known: {sorted(_LEAD_KEYS)}"
            )
        events = []
        for ev in lead.get("events", []):
            bad_ev = set(ev) - _EVENT_KEYS
            if bad_ev:
                raise ConfigError(
                    f"{source}: unknown lead event key(s) {sorted(bad_ev)}; "
                    f"known: {sorted(_EVENT_KEYS)}"
                )
            try:
                events.append(LeadEvent(**{k: float(v) for k, v in ev.items()}))
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"{source}: bad lead event {ev}: {exc}") from None
        lead_kwargs = {k: float(v) for k, v in lead.items() if k != "events"}
        kwargs["lead"] = LeadProfile(events=tuple(events), **lead_kwargs)
    try:
        for key in ("track", "weather", "controller", "name"):
            if key in kwargs and not isinstance(kwargs[key], str):
                raise ConfigError(f"{source}: scenario key {key!r} must be a string")
        return Scenario(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load_scenarios_toml(path: str | Path) -> list[Scenario]:
    """Read ``[[scenario]]`` tables from a TOML file.

    Relative ``track`` / ``weather`` paths are resolved against the file's folder. Example::

        [[scenario]]
        name = "my-run"
        track = "T1"
        weather = "W3"
        controller = "C2"
        gap = 30.0
        [scenario.lead]
        cruise_speed = 15.0
        events = [{start_time = 8.0, target_speed = 0.0, decel = 6.0, hold = 3.0}]
    """
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"scenario file not found: {p}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: malformed TOML: {exc}") from None
    items = data.get("scenario")
    if not isinstance(items, list) or not items:
        raise ConfigError(f"{p}: expected one or more [[scenario]] tables")
    out = []
    for item in items:
        sc = scenario_from_dict(item, source=str(p))
        for key in ("track", "weather"):
            value = getattr(sc, key)
            if value.endswith(".toml") and not Path(value).is_absolute():
                sc = sc.with_(**{key: str(p.parent / value)})
        out.append(sc)
    names = [s.name for s in out]
    if len(set(names)) != len(names):
        raise ConfigError(f"{p}: scenario names must be unique")
    return out
