import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from percorr.contracts import PairDataset, load_dataset
from percorr.contracts.dataset import DATASET_METADATA_KEY
from percorr.errors import ConfigError
from percorr.rng import make_rng
from percorr.studies.synthetic import make_synthetic_dataset


def _small() -> PairDataset:
    y = np.array([[0.1, 0.2, 30.0], [0.0, -0.1, 12.5], [-0.2, 0.3, 1000.0]])
    x = np.array([[0.11, 0.25, 29.0], [0.01, -0.05, 12.0], [-0.19, 0.31, 150.0]])
    e = np.array([[10.0], [50.0], [90.0]])
    return PairDataset(
        y,
        x,
        e,
        ("y_theta", "y_d_L", "y_d_F"),
        ("theta", "d_L", "d_F"),
        ("fog_density",),
        {"d_F": "m"},
    )


def _write(tmp_path, cols: dict, meta: dict | None):
    table = pa.table(cols)
    if meta is not None:
        table = table.replace_schema_metadata({DATASET_METADATA_KEY: json.dumps(meta)})
    path = tmp_path / "d.parquet"
    pq.write_table(table, path)
    return path


META = {"schema_version": 1, "y": ["ya"], "x": ["xa"], "e": []}


def test_roundtrip_preserves_values_names_units(tmp_path):
    ds = _small()
    ds.to_parquet(tmp_path / "d.parquet")
    back = load_dataset(tmp_path / "d.parquet")
    np.testing.assert_array_equal(back.Y, ds.Y)
    np.testing.assert_array_equal(back.X, ds.X)
    np.testing.assert_array_equal(back.E, ds.E)
    assert back.y_names == ds.y_names and back.x_names == ds.x_names
    assert back.e_names == ("fog_density",)
    assert back.units == {"d_F": "m"}


def test_float32_columns_and_extra_columns_are_accepted(tmp_path):
    cols = {"ya": pa.array([1.5, 2.0], pa.float32()), "xa": [1.0, 2.0], "episode": [3, 4]}
    ds = load_dataset(_write(tmp_path, cols, META))
    assert ds.Y.dtype == np.float64 and ds.Y[:, 0].tolist() == [1.5, 2.0]


@pytest.mark.parametrize(
    ("cols", "meta", "message"),
    [
        ({"ya": [1.0], "xa": [1.0]}, None, "no 'percorr.dataset' metadata"),
        ({"ya": [1.0]}, META, "missing x column 'xa'"),
        (
            {"ya": [1.0, float("nan")], "xa": [1.0, 2.0]},
            META,
            "column 'ya' has 1 NaN/infinite value(s), first at row 1",
        ),
        (
            {"ya": [1, 2], "xa": [1.0, 2.0]},
            META,
            "column 'ya' has dtype int64, expected float32 or float64",
        ),
        ({"ya": [1.0, None], "xa": [1.0, 2.0]}, META, "column 'ya' has 1 null value(s)"),
        (
            {"ya": [1.0], "xa": [1.0]},
            {**META, "schema_version": 7},
            "schema_version 7 is not supported",
        ),
        ({"ya": [1.0], "xa": [1.0]}, {**META, "x": "xa"}, "'x' must be a list of column names"),
    ],
)
def test_bad_files_say_what_is_wrong(tmp_path, cols, meta, message):
    with pytest.raises(ConfigError) as err:
        load_dataset(_write(tmp_path, cols, meta))
    assert message in str(err.value)


def test_not_parquet_and_missing_file(tmp_path):
    p = tmp_path / "junk.parquet"
    p.write_bytes(b"definitely not parquet")
    with pytest.raises(ConfigError, match="not a readable Parquet file"):
        load_dataset(p)
    with pytest.raises(ConfigError, match="not found"):
        load_dataset(tmp_path / "absent.parquet")


def test_split_is_a_seeded_partition():
    ds = make_synthetic_dataset(101, make_rng(0))
    a, b, c = ds.split((0.6, 0.2, 0.2), make_rng(3))
    assert (len(a), len(b), len(c)) == (60, 20, 21)
    rows = np.concatenate([a.X, b.X, c.X])
    # every original row appears exactly once
    order = np.lexsort(rows.T[::-1])
    ref = np.lexsort(ds.X.T[::-1])
    np.testing.assert_array_equal(rows[order], ds.X[ref])
    a2, _, _ = ds.split((0.6, 0.2, 0.2), make_rng(3))
    np.testing.assert_array_equal(a.Y, a2.Y)
    with pytest.raises(ConfigError, match="sum to 1"):
        ds.split((0.5, 0.2), make_rng(0))


def test_select_state_and_constructor_checks():
    ds = _small()
    sel = ds.select_state(["d_F", "theta"])
    np.testing.assert_array_equal(sel.X, ds.X[:, [2, 0]])
    with pytest.raises(ConfigError, match="unknown state column"):
        ds.select_state(["v_E"])
    with pytest.raises(ConfigError, match="NaN"):
        PairDataset(np.array([[np.nan]]), np.ones((1, 1)), np.zeros((1, 0)), ("a",), ("b",))
    with pytest.raises(ConfigError, match="unique"):
        PairDataset(np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 0)), ("a",), ("a",))


def test_synthetic_errors_follow_the_documented_model():
    ds = make_synthetic_dataset(40000, make_rng(1))
    x, y, e = ds.X, ds.Y, ds.E
    np.testing.assert_allclose(x[:, 1] - x[:, 0], x[:, 6])  # p_F - p_E = d_F
    fog = e[:, 0] / 100.0
    ratio = y[:, 2] / x[:, 6]
    missized = np.isclose(ratio, 1.25, atol=1e-12)
    # mis-sized detections happen with probability 0.1 + 0.4 * darkness: mean over U(-90, 90)
    # of the darkness is 0.25, so the overall rate is 0.2
    assert abs(missized.mean() - 0.2) < 0.01
    shift = y[:, 1] - x[:, 5]
    # the lane-line swap (+-0.6 m) occurs at rate 0.05 + 0.3 * mean(r) = 0.2
    clear = fog < 0.2  # Gaussian part has std <= 0.1 m here, far from 0.6
    assert abs((np.abs(shift[clear]) > 0.45).mean() - 0.2) < 0.02
    # theta error std grows with fog: 0.01 + 0.04 f
    err = y[:, 0] - x[:, 4]
    assert abs(err[fog < 0.1].std() - 0.012) < 0.001
    assert abs(err[fog > 0.9].std() - 0.048) < 0.003


def test_info_and_extra_columns_roundtrip(tmp_path):
    ds = _small()
    ds = PairDataset(
        ds.Y, ds.X, ds.E, ds.y_names, ds.x_names, ds.e_names, ds.units, {"seed": 3, "w": ["CW01"]}
    )
    path = tmp_path / "d.parquet"
    ds.to_parquet(path, extra={"episode": np.array([0, 0, 1])})
    back = load_dataset(path)
    assert back.info == {"seed": 3, "w": ["CW01"]}
    assert back.subset([2, 0]).info == back.info
    assert pq.read_table(path).column("episode").to_pylist() == [0, 0, 1]
    assert load_dataset(_write(tmp_path, {"ya": [1.0], "xa": [2.0]}, META)).info == {}
    with pytest.raises(ConfigError, match="clashes"):
        ds.to_parquet(path, extra={"d_L": np.zeros(3)})
    with pytest.raises(ConfigError, match="shape"):
        ds.to_parquet(path, extra={"episode": np.zeros(2)})
