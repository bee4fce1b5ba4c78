"""Weather parameters: CARLA names and ranges, presets, TOML files, struct-of-arrays batches."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from percorr.errors import ConfigError
from percorr.sim.weather import (
    TEST_WEATHERS,
    TRAIN_WEATHERS,
    WEATHER_FIELDS,
    WEATHER_RANGES,
    Weather,
    WeatherBatch,
    get_weather,
    load_weather_toml,
    resolve_weather,
)

STORM = Path(__file__).resolve().parents[2] / "src" / "percorr" / "data" / "weathers" / "storm.toml"


def test_fields_and_defaults_follow_carla() -> None:
    assert WEATHER_FIELDS == (
        "cloudiness",
        "precipitation",
        "precipitation_deposits",
        "wind_intensity",
        "sun_azimuth_angle",
        "sun_altitude_angle",
        "fog_density",
        "fog_distance",
        "fog_falloff",
        "wetness",
        "scattering_intensity",
        "mie_scattering_scale",
        "rayleigh_scattering_scale",
        "dust_storm",
    )
    w = Weather()
    assert w.params() == (0.0,) * 12 + (0.0331, 0.0)
    assert WEATHER_RANGES["sun_altitude_angle"] == (-90.0, 90.0)
    assert WEATHER_RANGES["sun_azimuth_angle"] == (0.0, 360.0)
    assert WEATHER_RANGES["fog_distance"] == (0.0, float("inf"))


@pytest.mark.parametrize(
    ("field", "bad", "range_text"),
    [
        ("cloudiness", 100.5, "[0, 100]"),
        ("precipitation", -1.0, "[0, 100]"),
        ("sun_azimuth_angle", 361.0, "[0, 360]"),
        ("sun_altitude_angle", -91.0, "[-90, 90]"),
        ("fog_distance", -0.1, "[0, inf]"),
        ("mie_scattering_scale", float("nan"), "[0, inf]"),
        ("dust_storm", 101.0, "[0, 100]"),
    ],
)
def test_out_of_range_names_field_and_range(field: str, bad: float, range_text: str) -> None:
    with pytest.raises(ConfigError) as err:
        Weather(**{field: bad})
    assert field in str(err.value)
    assert range_text in str(err.value)


def test_non_numbers_rejected() -> None:
    with pytest.raises(ConfigError, match="wetness"):
        Weather(wetness="wet")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="fog_density"):
        Weather(fog_density=True)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="name"):
        Weather(name="")


def test_range_edges_accepted() -> None:
    w = Weather(cloudiness=100, sun_altitude_angle=-90, sun_azimuth_angle=360, fog_distance=1e6)
    assert w.cloudiness == 100.0 and isinstance(w.cloudiness, float)


def test_preset_counts_and_names() -> None:
    assert TEST_WEATHERS == ("W1", "W2", "W3", "W4", "W5", "W6")
    assert TRAIN_WEATHERS == tuple(f"TR{i:02d}" for i in range(1, 21))


def test_training_presets_disjoint_from_test_presets() -> None:
    test_params = {get_weather(n).params() for n in TEST_WEATHERS}
    train_params = [get_weather(n).params() for n in TRAIN_WEATHERS]
    assert len(set(train_params)) == 20  # no two training presets alike either
    assert test_params.isdisjoint(train_params)


def test_test_presets_decrease_in_fog_and_rain_and_end_clear() -> None:
    fog = [get_weather(n).fog_density for n in TEST_WEATHERS]
    rain = [get_weather(n).precipitation for n in TEST_WEATHERS]
    assert all(a > b for a, b in itertools.pairwise(fog))
    assert all(a > b for a, b in itertools.pairwise(rain))
    w6 = get_weather("W6")
    assert w6.precipitation == 0 and w6.cloudiness <= 10 and w6.sun_altitude_angle >= 60
    assert get_weather("W1").sun_altitude_angle < 0  # night among the extreme ones
    assert 0 < get_weather("W5").sun_altitude_angle <= 15  # low sun: glare


def test_training_presets_span_the_space() -> None:
    train = [get_weather(n) for n in TRAIN_WEATHERS]
    alt = np.array([w.sun_altitude_angle for w in train])
    assert (alt < -5).sum() >= 3 and ((alt > -5) & (alt < 15)).sum() >= 3 and (alt > 30).sum() >= 5
    fog = np.array([w.fog_density for w in train])
    rain = np.array([w.precipitation for w in train])
    assert fog.max() >= 60 and rain.max() >= 75  # heavy cases exist
    assert np.median(fog) == 0 and np.median(rain) == 0  # but the bulk is benign
    assert (np.array([w.wetness for w in train]) > 0).sum() >= 5


def test_get_weather_case_insensitive_and_lists_names_on_typo() -> None:
    assert get_weather("w3") is get_weather("W3")
    with pytest.raises(ConfigError) as err:
        get_weather("W7")
    assert "W7" in str(err.value) and "W1" in str(err.value) and "TR20" in str(err.value)


def test_storm_toml_loads() -> None:
    w = load_weather_toml(STORM)
    assert w.name == "storm"
    assert w.precipitation == 85.0 and w.sun_altitude_angle == -15.0
    assert resolve_weather(str(STORM)) == w


def test_toml_name_defaults_to_stem(tmp_path: Path) -> None:
    p = tmp_path / "haze.toml"
    p.write_text("fog_density = 12\nsun_altitude_angle = 40\n")
    w = load_weather_toml(p)
    assert w.name == "haze" and w.fog_density == 12.0 and w.cloudiness == 0.0


def test_toml_unknown_key_names_file(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("fog = 12\n")
    with pytest.raises(ConfigError) as err:
        load_weather_toml(p)
    assert "bad.toml" in str(err.value) and "fog" in str(err.value)


def test_toml_out_of_range_names_file_and_field(tmp_path: Path) -> None:
    p = tmp_path / "hot.toml"
    p.write_text("sun_altitude_angle = 120\n")
    with pytest.raises(ConfigError) as err:
        load_weather_toml(p)
    msg = str(err.value)
    assert "hot.toml" in msg and "sun_altitude_angle" in msg and "[-90, 90]" in msg


def test_toml_malformed_and_missing(tmp_path: Path) -> None:
    p = tmp_path / "broken.toml"
    p.write_text("fog_density = \n")
    with pytest.raises(ConfigError, match=r"broken\.toml"):
        load_weather_toml(p)
    with pytest.raises(ConfigError, match="not found"):
        load_weather_toml(tmp_path / "absent.toml")


def test_resolve_weather() -> None:
    assert resolve_weather("tr05") is get_weather("TR05")
    with pytest.raises(ConfigError, match="not a preset"):
        resolve_weather("sunny")


def test_weather_batch_roundtrip() -> None:
    ws = [get_weather("W1"), get_weather("TR07"), Weather(name="x", fog_distance=3.5)]
    batch = WeatherBatch.from_weathers(ws)
    assert len(batch) == 3 and batch.names == ("W1", "TR07", "x")
    for key in WEATHER_FIELDS:
        col = getattr(batch, key)
        assert col.dtype == np.float64 and col.shape == (3,)
    np.testing.assert_array_equal(batch.fog_density, [90.0, 20.0, 0.0])
    assert list(batch) == ws
    sub = batch.take([2, 0, 0])
    assert sub.names == ("x", "W1", "W1") and sub.fog_distance[0] == 3.5
    assert len(WeatherBatch.from_weathers(get_weather("W6"))) == 1


def test_weather_batch_shape_checked() -> None:
    with pytest.raises(ConfigError, match="cloudiness"):
        WeatherBatch(
            names=("a", "b"), **{k: np.zeros(3 if k == "cloudiness" else 2) for k in WEATHER_FIELDS}
        )
