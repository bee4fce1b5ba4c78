"""Drawn weathers and tracks: inside the contract box, away from the test presets, continuous,
reproducible from the generator, and written as files every command reads back."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from percorr.errors import ConfigError
from percorr.rng import make_rng
from percorr.sim.draw import (
    CONTRACT_BOX,
    MIN_RADIUS,
    TRACK_LENGTH,
    draw_tracks,
    draw_weathers,
    write_track_toml,
    write_weather_toml,
)
from percorr.sim.track import load_track_toml
from percorr.sim.weather import (
    CONTRACT_MARGIN,
    TEST_WEATHERS,
    get_weather,
    load_weather_toml,
    weather_distance,
)


def test_weathers_lie_in_the_box_and_keep_their_distance_from_every_test_preset() -> None:
    ws = draw_weathers(40, make_rng(3))
    assert [w.name for w in ws[:2]] == ["DW000", "DW001"]
    tests = [get_weather(t) for t in TEST_WEATHERS]
    for w in ws:
        for key, (lo, hi) in CONTRACT_BOX.items():
            assert lo <= getattr(w, key) <= hi, (w.name, key)
        assert w.wetness >= w.precipitation - 1e-9
        assert w.precipitation_deposits <= w.precipitation + 1e-9
        assert min(weather_distance(w, t) for t in tests) >= CONTRACT_MARGIN
    fog = np.array([w.fog_density for w in ws])
    assert fog.max() - fog.min() > 40.0  # spread over the box, not one corner


def test_reach_caps_fog_and_rain() -> None:
    ws = draw_weathers(30, make_rng(1), reach=0.5)
    assert max(w.fog_density for w in ws) <= 0.5 * CONTRACT_BOX["fog_density"][1]
    assert max(w.precipitation for w in ws) <= 50.0
    full = draw_weathers(30, make_rng(1))
    assert max(w.fog_density for w in full) > 0.5 * CONTRACT_BOX["fog_density"][1]


def test_same_generator_same_draw_another_seed_another() -> None:
    assert draw_weathers(5, make_rng(7)) == draw_weathers(5, make_rng(7))
    assert draw_weathers(5, make_rng(7)) != draw_weathers(5, make_rng(8))
    a, b = draw_tracks(3, make_rng(7)), draw_tracks(3, make_rng(7))
    assert [t.segments for t in a] == [t.segments for t in b]
    c = draw_tracks(3, make_rng(8))
    assert [t.segments for t in a] != [t.segments for t in c]


def test_tracks_have_the_length_bounded_curvature_and_no_jumps() -> None:
    tracks = draw_tracks(25, make_rng(2))
    bent = 0
    for t in tracks:
        assert t.length == pytest.approx(TRACK_LENGTH, abs=1e-6)
        segs = t.segments
        for s in segs:
            assert abs(s.curvature_start) <= 1.0 / MIN_RADIUS + 1e-12
            assert abs(s.curvature_end) <= 1.0 / MIN_RADIUS + 1e-12
        for s0, s1 in itertools.pairwise(segs):
            assert s1.curvature_start == pytest.approx(s0.curvature_end, abs=1e-12)
        assert segs[0].kind == "straight"
        bent += any(s.kind == "arc" for s in segs)
    assert bent >= 20  # nearly every drawn road bends


def test_written_files_read_back_equal(tmp_path) -> None:
    w = draw_weathers(1, make_rng(0))[0]
    t = draw_tracks(1, make_rng(0))[0]
    assert load_weather_toml(write_weather_toml(w, tmp_path / "w.toml")) == w
    back = load_track_toml(write_track_toml(t, tmp_path / "t.toml"))
    assert back.name == t.name and back.segments == t.segments


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: draw_weathers(-1, make_rng(0)), "integer >= 0"),
        (lambda: draw_weathers(2, make_rng(0), reach=0.0), "reach"),
        (lambda: draw_tracks(2, make_rng(0), length=20.0), "track length"),
        (lambda: draw_weathers(3, make_rng(0), margin=1e9), "could not draw"),
    ],
)
def test_bad_arguments_are_config_errors(call, match) -> None:
    with pytest.raises(ConfigError, match=match):
        call()
