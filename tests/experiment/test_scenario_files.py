"""Scenarios, weathers and tracks written as TOML read back to equal objects."""

from __future__ import annotations

from pathlib import Path

import pytest

from percorr.errors import ConfigError
from percorr.experiment.grid import grid_scenario
from percorr.experiment.scenario_files import (
    scenario_to_dict,
    scenarios_toml,
    toml_value,
    track_toml,
    weather_toml,
)
from percorr.sim.lead import LeadEvent, LeadProfile
from percorr.sim.scenario import Scenario, load_scenarios_toml
from percorr.sim.track import Segment, Track, builtin_track, load_track_toml
from percorr.sim.weather import get_weather, load_weather_toml
from percorr.util.files import write_text_atomic


def test_toml_values_are_exact_and_escaped() -> None:
    assert toml_value(0.1 + 0.2) == "0.30000000000000004"
    assert float(toml_value(1e-17)) == 1e-17
    assert toml_value('a "b" \\ c') == '"a \\"b\\" \\\\ c"'
    assert toml_value([1, 2.5, "x"]) == '[1, 2.5, "x"]'
    assert toml_value(float("inf")) == "inf" and toml_value(True) == "true"
    with pytest.raises(ConfigError, match="cannot write"):
        toml_value(object())


def test_scenarios_round_trip_through_their_toml_file(tmp_path: Path) -> None:
    weather = tmp_path / "w" / "fog.toml"
    write_text_atomic(
        weather, weather_toml(get_weather("W3").replace(name="fog", fog_density=1 / 3))
    )
    odd = Scenario(
        name="odd",
        track="T2",
        weather=str(weather),
        controller="C3",
        lead=LeadProfile(
            cruise_speed=13.0 + 1e-9,
            accel=2.5,
            events=(LeadEvent(start_time=0.1 + 0.2, target_speed=0.0, decel=7.7, hold=1.25),),
        ),
        lead_speed=12.345678901234567,
        gap=31.0 / 3.0,
        ego_offset=-0.123456789,
        ego_heading=0.01,
        timeout=12.5,
        finish=300.0,
        seed=7,
    )
    scenarios = [grid_scenario("T1", "W3", "C2", seed=3), odd]
    path = tmp_path / "scenarios.toml"
    path.write_text(scenarios_toml(scenarios, tmp_path, comments=["made by a test"]), "utf-8")
    text = path.read_text("utf-8")
    assert text.startswith("# made by a test") and 'weather = "w/fog.toml"' in text
    loaded = load_scenarios_toml(path)
    assert loaded[0] == scenarios[0]
    assert loaded[1] == odd.with_(weather=str(tmp_path / "w" / "fog.toml"))
    assert scenario_to_dict(loaded[1])["lead"]["events"][0]["start_time"] == 0.1 + 0.2


def test_weather_and_track_files_read_back_equal(tmp_path: Path) -> None:
    for name in ("W1", "W6", "CW05", "TR07"):
        w = get_weather(name)
        p = write_text_atomic(tmp_path / f"{name}.toml", weather_toml(w, comment="copy"))
        assert load_weather_toml(p) == w
    custom = Track(
        "bends",
        (
            Segment.straight(50.0),
            Segment.clothoid(40.0, 0.0, 1 / 150),
            Segment.arc(77.7, 1 / 150),
            Segment.clothoid(40.0, 1 / 150, -0.004),
            Segment.arc(60.0, -0.004),
        ),
        x0=1.5,
        yaw0=0.25,
    )
    for track in (builtin_track("T1"), custom):
        p = write_text_atomic(tmp_path / f"{track.name}.toml", track_toml(track))
        assert load_track_toml(p) == track
    # a write leaves no temporary file behind
    assert sorted(q.name for q in tmp_path.iterdir() if q.name.startswith(".")) == []
