"""Weather parameters: CARLA names and ranges, presets, TOML files, struct-of-arrays batches."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from percorr.errors import ConfigError
from percorr.sim.weather import (
    CONTRACT_MARGIN,
    CONTRACT_WEATHERS,
    TEST_WEATHERS,
    TRAIN_MARGIN,
    TRAIN_WEATHERS,
    WEATHER_FIELDS,
    WEATHER_RANGES,
    Weather,
    WeatherBatch,
    get_weather,
    load_weather_toml,
    preset_names,
    resolve_weather,
    weather_distance,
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


def test_contract_preset_names() -> None:
    assert CONTRACT_WEATHERS == tuple(f"CW{i:02d}" for i in range(1, 21))
    assert preset_names() == (*TEST_WEATHERS, *TRAIN_WEATHERS, *CONTRACT_WEATHERS)
    assert get_weather("cw07").name == "CW07"


def test_weather_distance_normalisation_and_glare_band() -> None:
    base = Weather()
    assert weather_distance(base, base) == 0.0
    assert weather_distance(base, base.replace(fog_density=100)) == pytest.approx(1.0)
    assert weather_distance(base, base.replace(precipitation=30)) == pytest.approx(0.3)
    assert weather_distance(base, base.replace(sun_altitude_angle=-45)) == pytest.approx(0.5)
    both = base.replace(fog_density=30, precipitation=40)
    assert weather_distance(base, both) == pytest.approx(0.5)
    assert weather_distance(both, base) == weather_distance(base, both)
    # The azimuth counts only when both suns are in the glare band (0..15 deg), wrapped at 360.
    low = base.replace(sun_altitude_angle=5, sun_azimuth_angle=350)
    assert weather_distance(low, low.replace(sun_azimuth_angle=80)) == pytest.approx(0.5)
    high = base.replace(sun_altitude_angle=60, sun_azimuth_angle=350)
    assert weather_distance(high, high.replace(sun_azimuth_angle=80)) == 0.0


@pytest.mark.parametrize("name", CONTRACT_WEATHERS)
def test_contract_presets_keep_a_margin_from_test_and_training(name: str) -> None:
    cw = get_weather(name)
    for w in TEST_WEATHERS:
        d = weather_distance(cw, get_weather(w))
        assert d >= CONTRACT_MARGIN, f"{name} is only {d:.3f} from {w}"
    for w in TRAIN_WEATHERS:
        assert cw.params() != get_weather(w).params()
        d = weather_distance(cw, get_weather(w))
        assert d >= TRAIN_MARGIN, f"{name} is only {d:.3f} from {w}"
    others = [get_weather(c).params() for c in CONTRACT_WEATHERS if c != name]
    assert cw.params() not in others


def test_contract_presets_span_the_test_weathers() -> None:
    cws = [get_weather(n) for n in CONTRACT_WEATHERS]
    fog = np.array([w.fog_density for w in cws])
    rain = np.array([w.precipitation for w in cws])
    alt = np.array([w.sun_altitude_angle for w in cws])
    az = np.array([w.sun_azimuth_angle for w in cws])
    assert fog.min() == 0 and fog.max() >= 90
    assert rain.min() == 0 and rain.max() == 100
    assert (alt >= 30).sum() >= 5  # day
    low = (alt >= 0) & (alt <= 15)
    assert low.sum() >= 3  # dusk, glare band
    ahead = np.abs((az + 180.0) % 360.0 - 180.0) <= 20.0
    assert (low & ahead).sum() >= 2  # low sun ahead
    assert ((alt < 0) & (alt >= -7)).sum() >= 2  # twilight
    assert (alt < -7).sum() >= 4  # night
    # Every test weather lies inside the range the contract presets span, field by field.
    for w in (get_weather(n) for n in TEST_WEATHERS):
        assert fog.min() <= w.fog_density <= fog.max()
        assert rain.min() <= w.precipitation <= rain.max()
        assert alt.min() <= w.sun_altitude_angle <= alt.max()
    # Severe fog and rain come by day and by night.
    severe = (fog >= 80) & (rain >= 60)
    assert (severe & (alt > 15)).any() and (severe & (alt < -7)).any()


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
