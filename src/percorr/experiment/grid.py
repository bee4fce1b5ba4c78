"""The paper's evaluation grid: 3 tracks x 6 test weathers x 3 controllers = 54 scenarios.

Every scenario shares one lead profile, so that both longitudinal and lateral safety are
exercised on every track and the run ends with free driving: the ego starts at 16 m/s, 55 m
(centre to centre, about the RSS minimum gap at that speed) behind a lead at 16 m/s; its set
speed is 20 m/s.

* t = 0-3 s: the lead holds 16 m/s;
* t = 3 s: it slows to 8 m/s at 3 m/s^2, holds 2 s, then speeds up at 3 m/s^2;
* t = 9 s: it brakes hard, at 6.5 m/s^2, down to 2 m/s, holds 1 s;
* then it accelerates at 3 m/s^2 to 28 m/s, above the ego's set speed, and pulls away: from
  about t = 23 s to the finish (the last ~200 m) the ego drives free at its set speed, so its
  time to finish depends on its own driving, not on the lead's.

The profile stays within the invariant set's assumptions (lead braking <= 8 m/s^2, lead
acceleration <= 3.5 m/s^2, lead speed <= 30 m/s). The ego drives from station 0 to the track's
end; the time limit is 90 s. Names read ``T1-W3-C2`` (track, weather, controller).
"""

from __future__ import annotations

from collections.abc import Sequence

from percorr.errors import ConfigError
from percorr.sim.lead import LeadEvent, LeadProfile
from percorr.sim.scenario import Scenario

__all__ = [
    "GRID_CONTROLLERS",
    "GRID_LEAD",
    "GRID_LEAD_SPEED",
    "GRID_TRACKS",
    "GRID_WEATHERS",
    "grid_scenario",
    "scenario_grid",
    "select_scenarios",
]

GRID_TRACKS = ("T1", "T2", "T3")
GRID_WEATHERS = ("W1", "W2", "W3", "W4", "W5", "W6")
GRID_CONTROLLERS = ("C1", "C2", "C3")

GRID_LEAD = LeadProfile(
    cruise_speed=28.0,
    accel=3.0,
    events=(
        LeadEvent(start_time=0.0, target_speed=16.0, decel=3.0, hold=3.0),
        LeadEvent(start_time=3.0, target_speed=8.0, decel=3.0, hold=2.0),
        LeadEvent(start_time=9.0, target_speed=2.0, decel=6.5, hold=1.0),
    ),
)
GRID_LEAD_SPEED = 16.0  # [m/s] the lead's speed at t = 0


def grid_scenario(track: str, weather: str, controller: str, seed: int = 0) -> Scenario:
    """One grid scenario (any track/weather names, not only the built-in ones)."""
    return Scenario(
        name=f"{track}-{weather}-{controller}",
        track=track,
        weather=weather,
        controller=controller,
        lead=GRID_LEAD,
        lead_speed=GRID_LEAD_SPEED,
        ego_speed=16.0,
        gap=55.0,
        set_speed=20.0,
        timeout=90.0,
        seed=seed,
    )


def scenario_grid(
    tracks: Sequence[str] = GRID_TRACKS,
    weathers: Sequence[str] = GRID_WEATHERS,
    controllers: Sequence[str] = GRID_CONTROLLERS,
) -> list[Scenario]:
    """All combinations, ordered track, weather, controller (the paper's table order)."""
    return [
        grid_scenario(t, w, c, seed=i)
        for i, (t, w, c) in enumerate(
            (t, w, c) for t in tracks for w in weathers for c in controllers
        )
    ]


def select_scenarios(names: Sequence[str]) -> list[Scenario]:
    """Grid scenarios by name (``T1-W3-C2``); unknown names raise a clear error."""
    grid = {s.name: s for s in scenario_grid()}
    missing = [n for n in names if n not in grid]
    if missing:
        raise ConfigError(f"unknown scenario(s) {', '.join(missing)}; names look like T1-W3-C2")
    return [grid[n] for n in names]
