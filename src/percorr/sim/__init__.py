"""The driving world that plays CARLA's part: tracks, vehicles, lead profiles, weather, camera.

numpy and scipy only (no torch). Batch first: B scenes are stepped and rendered in lockstep.

Names are loaded on first use, so that ``import percorr.sim.vehicle`` (the vehicle model, all
that the invariant-set computation needs) loads neither scipy nor the camera and renderer.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the names below, for type checkers and IDEs
    from percorr.sim.camera import CameraConfig, Frame
    from percorr.sim.lead import LeadEvent, LeadProfile
    from percorr.sim.render import Renderer
    from percorr.sim.scenario import Scenario, load_scenarios_toml
    from percorr.sim.scene import Scene, make_scene
    from percorr.sim.track import (
        BUILTIN_TRACKS,
        Segment,
        Track,
        builtin_track,
        load_track_toml,
        resolve_track,
    )
    from percorr.sim.vehicle import MODEL3, VehicleParams, step, step_dynamic, step_kinematic
    from percorr.sim.weather import (
        CONTRACT_WEATHERS,
        TEST_WEATHERS,
        TRAIN_WEATHERS,
        Weather,
        WeatherBatch,
        get_weather,
        load_weather_toml,
        resolve_weather,
    )
    from percorr.sim.world import OUTCOMES, World

_HOME: dict[str, str] = {
    **dict.fromkeys(("CameraConfig", "Frame"), "camera"),
    **dict.fromkeys(("LeadEvent", "LeadProfile"), "lead"),
    "Renderer": "render",
    **dict.fromkeys(("Scenario", "load_scenarios_toml"), "scenario"),
    **dict.fromkeys(("Scene", "make_scene"), "scene"),
    **dict.fromkeys(
        (
            "BUILTIN_TRACKS",
            "Segment",
            "Track",
            "builtin_track",
            "load_track_toml",
            "resolve_track",
        ),
        "track",
    ),
    **dict.fromkeys(
        ("MODEL3", "VehicleParams", "step", "step_dynamic", "step_kinematic"), "vehicle"
    ),
    **dict.fromkeys(
        (
            "CONTRACT_WEATHERS",
            "TEST_WEATHERS",
            "TRAIN_WEATHERS",
            "Weather",
            "WeatherBatch",
            "get_weather",
            "load_weather_toml",
            "resolve_weather",
        ),
        "weather",
    ),
    **dict.fromkeys(("OUTCOMES", "World"), "world"),
}

__all__ = [
    "BUILTIN_TRACKS",
    "CONTRACT_WEATHERS",
    "MODEL3",
    "OUTCOMES",
    "TEST_WEATHERS",
    "TRAIN_WEATHERS",
    "CameraConfig",
    "Frame",
    "LeadEvent",
    "LeadProfile",
    "Renderer",
    "Scenario",
    "Scene",
    "Segment",
    "Track",
    "VehicleParams",
    "Weather",
    "WeatherBatch",
    "World",
    "builtin_track",
    "get_weather",
    "load_scenarios_toml",
    "load_track_toml",
    "load_weather_toml",
    "make_scene",
    "resolve_track",
    "resolve_weather",
    "step",
    "step_dynamic",
    "step_kinematic",
]


def __getattr__(name: str) -> Any:
    if name in _HOME:
        return getattr(importlib.import_module(f"percorr.sim.{_HOME[name]}"), name)
    raise AttributeError(f"module 'percorr.sim' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
