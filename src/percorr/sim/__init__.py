"""The driving world that plays CARLA's part: tracks, vehicles, lead profiles, weather, camera.

numpy and scipy only (no torch). Batch first: B scenes are stepped and rendered in lockstep.
"""

from percorr.sim.camera import CameraConfig, Frame, Renderer, Scene, make_scene
from percorr.sim.lead import LeadEvent, LeadProfile
from percorr.sim.scenario import Scenario, load_scenarios_toml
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
