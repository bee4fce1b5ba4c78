"""The paper's evaluation grid: 3 tracks x 6 test weathers x 3 controllers = 54 scenarios.

Every scenario shares one lead profile so that both longitudinal and lateral safety are
exercised on every track: the ego starts at 16 m/s, 55 m (centre to centre, about the RSS
minimum gap at that speed) behind a lead cruising at 16 m/s; its set speed is 20 m/s, so it
closes in and must hold a safe gap.

* t = 8 s: the lead slows to 8 m/s at 3 m/s^2, holds 3 s, then resumes 16 m/s at 1.5 m/s^2;
* t = 20 s: the lead brakes hard, at 6.5 m/s^2, down to 2 m/s, holds 2 s, and resumes.

The ego drives from station 0 to the track's end; the time limit is 90 s.
Names read ``T1-W3-C2`` (track, weather, controller).
"""

from __future__ import annotations

from collections.abc import Sequence

from percorr.errors import ConfigError
from percorr.sim.lead import LeadEvent, LeadProfile
from percorr.sim.scenario import Scenario

__all__ = [
    "GRID_CONTROLLERS",
    "GRID_LEAD",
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
    cruise_speed=16.0,
    accel=1.5,
    events=(
        LeadEvent(start_time=8.0, target_speed=8.0, decel=3.0, hold=3.0),
        LeadEvent(start_time=20.0, target_speed=2.0, decel=6.5, hold=2.0),
    ),
)


def grid_scenario(track: str, weather: str, controller: str, seed: int = 0) -> Scenario:
    """One grid scenario (any track/weather names, not only the built-in ones)."""
    return Scenario(
        name=f"{track}-{weather}-{controller}",
        track=track,
        weather=weather,
        controller=controller,
        lead=GRID_LEAD,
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
