"""Scenario validation and TOML loading."""

from __future__ import annotations

from pathlib import Path

import pytest

from percorr.errors import ConfigError
from percorr.sim.scenario import Scenario, load_scenarios_toml

GOOD = """
[[scenario]]
name = "a"
track = "T1"
weather = "W3"
controller = "C2"
gap = 30.0
[scenario.lead]
cruise_speed = 15.0
events = [{start_time = 8.0, target_speed = 0.0, decel = 6.0, hold = 3.0}]

[[scenario]]
name = "b"
track = "my_track.toml"
"""


def test_load_good_file(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text(GOOD)
    a, b = load_scenarios_toml(p)
    assert (a.name, a.track, a.weather, a.controller, a.gap) == ("a", "T1", "W3", "C2", 30.0)
    assert a.lead.cruise_speed == 15.0
    assert a.lead.events[0].decel == 6.0
    assert b.track == str(tmp_path / "my_track.toml")


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[[scenario]]\nname = 'x'\ngapp = 3\n", "unknown scenario key"),
        ("[[scenario]]\nname = 'x'\ngap = 1.0\n", "gap must be in"),
        ("[[scenario]\nname = 'x'\n", "malformed TOML"),
        ("title = 'nothing'\n", "expected one or more"),
        ("[[scenario]]\ntrack = 'T1'\n", "needs a name"),
        ("[[scenario]]\nname='x'\n[scenario.lead]\nspeed = 3\n", "unknown lead key"),
        ("[[scenario]]\nname='x'\n[[scenario]]\nname='x'\n", "unique"),
    ],
)
def test_bad_files_name_the_problem(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_scenarios_toml(p)


def test_missing_file() -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_scenarios_toml("/nonexistent/s.toml")


def test_out_of_range_offset() -> None:
    with pytest.raises(ConfigError, match="ego_offset"):
        Scenario(name="x", ego_offset=2.0)
