"""Collecting D: plan, excitation and coverage, h on every step, schema, metadata, determinism."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

import percorr
import percorr.perception as perception_pkg
from percorr.cli._app import run_app
from percorr.contracts import load_dataset
from percorr.control.longitudinal import rss_min_gap
from percorr.errors import ConfigError
from percorr.experiment.collect import (
    E_COLUMNS,
    CollectConfig,
    Collection,
    collect_run,
    coverage,
    observation_errors,
    plan_scenes,
    track_ids,
    write_collection,
)
from percorr.perception.learned import CONFIDENCE_COLUMNS, LearnedObserver
from percorr.perception.perfect import perfect_observer
from percorr.rng import make_rng
from percorr.runtime.lane_filter import FILTERED_Y_COLUMNS
from percorr.sim.weather import CONTRACT_WEATHERS, WEATHER_FIELDS
from percorr.sim.world import World, WorldView
from percorr.types import STATE_NAMES, FloatArray

SMALL = CollectConfig(duration=1.0)  # 20 steps per episode
SMALL_W = ("CW20", "CW01")  # dense fog and rain at night; clear day


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread() -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


class _TruthObserver:
    """Stands in for h where only the true states matter: no rendering, h*(x)."""

    name = "truth"

    def __init__(self, *args: object, **kwargs: object) -> None:
        del args, kwargs

    def reset(self, batch: int) -> None:
        del batch

    def select(self, rows: np.ndarray) -> None:
        del rows

    def observe(self, world: World, need_frame: bool) -> tuple[FloatArray, None]:
        del need_frame
        return perfect_observer(world.x), None


def _truth_only(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(perception_pkg, "LearnedObserver", _TruthObserver)
    monkeypatch.setattr(perception_pkg, "load_perception", lambda **kw: None)


@pytest.fixture(scope="module")
def small() -> Collection:
    return collect_run(60, SMALL_W, ("T3",), seed=3, progress=False, config=SMALL)


GRID = ("W1", "W2", "W3", "W4", "W5", "W6")


def test_plan_sizes_kinds_and_safe_starts() -> None:
    plans = plan_scenes(CONTRACT_WEATHERS, ("T1", "T2", "T3"), 5000, make_rng(0))
    # just enough scenes for >= 4 logged steps per pair: 5000 * 4 / 250 steps per scene
    assert len(plans) == 80
    kinds = [p.kind for p in plans]
    assert (kinds.count("follow"), kinds.count("approach"), kinds.count("free")) == (40, 20, 20)
    for w in CONTRACT_WEATHERS:  # every weather: 4 scenes, all three tracks, all three kinds
        mine = [p for p in plans if p.scenario.weather == w]
        assert len(mine) == 4
        assert {p.scenario.track for p in mine} == {"T1", "T2", "T3"}
        assert {p.kind for p in mine} == {"follow", "approach", "free"}
    assert {p.scenario.controller for p in plans} == {"C1", "C2", "C3"}
    for p in plans:
        sc = p.scenario
        gap = sc.gap - 4.79
        margin = float(p.controller.split(":")[1])
        assert gap >= rss_min_gap(sc.ego_speed, sc.initial_lead_speed) + margin - 1e-9
        if p.kind == "free":
            assert sc.gap > 100.0 and sc.lead.cruise_speed > sc.set_speed
    assert len(plan_scenes(("W3",), ("T1", "T2", "T3"), 1000, make_rng(1))) == 16
    # at least one scene per weather, however few the pairs
    assert len(plan_scenes(CONTRACT_WEATHERS, ("T1",), 10, make_rng(1))) == 20
    assert track_ids(("T3", "T1", "my.toml")) == {"T3": 3, "T1": 1, "my.toml": 102}


def test_grid_plan_is_every_weather_and_track_repeated() -> None:
    """The plan the test-weather pairs keep: 1,800 pairs in W1-W6 on T1-T3 are two rounds of
    the 18 weather x track cells (36 scenes), kinds rotating; the compact plan needs 29."""
    grid = plan_scenes(GRID, ("T1", "T2", "T3"), 1800, make_rng(1), CollectConfig(plan="grid"))
    assert len(grid) == 36
    cells = [(p.scenario.weather, p.scenario.track) for p in grid]
    assert cells[:18] == [(w, t) for w in GRID for t in ("T1", "T2", "T3")] == cells[18:]
    assert len(plan_scenes(GRID, ("T1", "T2", "T3"), 1800, make_rng(1))) == 29
    with pytest.raises(ConfigError, match="plan"):
        CollectConfig(plan="random")


def test_coverage_numbers() -> None:
    x = np.zeros((4, 7))
    x[:, 5] = [-1.5, 0.2, 1.45, 0.0]
    x[:, 4] = [0.1, -0.13, 0.0, 0.02]
    x[:, 6] = [10.0, 14.9, 150.0, 40.0]
    cov = coverage(x)
    assert (cov["d_L_min"], cov["d_L_max"]) == (-1.5, 1.45)
    assert (cov["theta_min"], cov["theta_max"]) == (-0.13, 0.1)
    assert cov["share_d_F_below_15"] == 0.5 and cov["share_no_lead"] == 0.25


def test_default_run_covers_the_state_space_and_stays_safe(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The true states do not depend on h (h* drives), so h is left out here to keep this fast.
    _truth_only(monkeypatch)
    run = collect_run(progress=False, confidence=False)
    cov = run.dataset.info["coverage"]
    assert run.stats["unsafe_episodes"] == 0
    assert run.stats["valid_steps"] == 80 * 250
    assert cov["d_L_min"] <= -1.4 and cov["d_L_max"] >= 1.4
    assert cov["theta_min"] <= -0.12 and cov["theta_max"] >= 0.12
    assert cov["share_d_F_below_15"] >= 0.10
    assert 0.0 < cov["share_no_lead"] < 0.5
    assert cov["d_F_min"] > 4.79  # close, never a collision
    x = run.dataset.X
    assert np.all(np.abs(x[:, 5]) < 1.75)


def test_schema_metadata_and_extra_columns(small: Collection, tmp_path: Path) -> None:
    ds = small.dataset
    assert len(ds) == 60
    assert ds.y_names == ("y_theta", "y_d_L", "y_d_F", *CONFIDENCE_COLUMNS)  # by default
    assert ds.x_names == STATE_NAMES
    assert ds.e_names == (*WEATHER_FIELDS, "track_id") == E_COLUMNS
    path = write_collection(small, tmp_path / "D.parquet")
    back = load_dataset(path)
    np.testing.assert_array_equal(back.Y, ds.Y)
    np.testing.assert_array_equal(back.X, ds.X)
    np.testing.assert_array_equal(back.E, ds.E)
    info = back.info
    assert info["weathers"] == list(SMALL_W) and info["tracks"] == ["T3"]
    assert info["seed"] == 3 and info["n_pairs"] == 60
    assert info["percorr_version"] == percorr.__version__
    assert info["track_ids"] == {"3": "T3"}
    assert info["weather_params"]["CW20"]["fog_density"] == 95.0
    assert set(np.unique(back.E[:, -1])) == {3.0}
    fog = back.E[:, list(back.e_names).index("fog_density")]
    table = pq.read_table(path)
    w_idx = table.column("weather_index").to_numpy()
    np.testing.assert_array_equal(fog, np.where(w_idx == 0, 95.0, 0.0))
    assert table.column("time").to_numpy().max() <= 1.0
    assert table.column("episode").to_numpy().max() < small.stats["scenes"]


def test_y_comes_from_h_on_every_step(small: Collection, monkeypatch: pytest.MonkeyPatch) -> None:
    err = small.errors()
    # In dense fog h's lane estimate is far off; in clear weather it is close to h*.
    assert err["CW20"]["mae_d_L"] > 0.5
    assert err["CW01"]["mae_d_L"] < 0.3
    assert not np.array_equal(small.dataset.Y, perfect_observer(small.dataset.X))
    # h runs on every step of the run (not only the logged ones), as in the closed loop.
    calls: list[int] = []
    original = LearnedObserver.observe

    def counting(self: LearnedObserver, world: WorldView, need_frame: bool) -> tuple:
        calls.append(world.world.steps)  # a view of the scenes still running
        return original(self, world, need_frame)

    monkeypatch.setattr(LearnedObserver, "observe", counting)
    run = collect_run(10, ("CW01",), ("T3",), seed=0, progress=False, config=SMALL)
    assert calls == list(range(20)) and len(run.dataset) == 10


def test_same_seed_same_arrays_and_truth_independent_of_h(
    small: Collection, monkeypatch: pytest.MonkeyPatch
) -> None:
    again = collect_run(60, SMALL_W, ("T3",), seed=3, progress=False, config=SMALL)
    for a, b in ((small.dataset.Y, again.dataset.Y), (small.dataset.X, again.dataset.X)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(small.episode, again.episode)
    other = collect_run(60, SMALL_W, ("T3",), seed=4, progress=False, config=SMALL)
    assert not np.array_equal(other.dataset.X, small.dataset.X)
    _truth_only(monkeypatch)
    truth = collect_run(
        60, SMALL_W, ("T3",), seed=3, progress=False, config=SMALL, confidence=False
    )
    np.testing.assert_array_equal(truth.dataset.X, small.dataset.X)


def test_observation_errors_counts_missed_and_ghost_leads() -> None:
    x = np.zeros((4, 7))
    x[:, 6] = [20.0, 30.0, 200.0, 200.0]
    y = perfect_observer(x)
    y[0, 2] = 1000.0  # missed
    y[2, 2] = 50.0  # ghost
    y[:, 1] += 0.5
    e = observation_errors(y, x, np.zeros(4, dtype=np.int64), ["a"])["a"]
    assert e["missed"] == 0.5 and e["ghost"] == 0.5
    assert e["mae_d_L"] == 0.5 and e["mae_d_F"] == 0.0 and e["n"] == 4


def test_bad_arguments() -> None:
    with pytest.raises(ConfigError, match="positive"):
        collect_run(0, progress=False)
    with pytest.raises(ConfigError, match="unknown weather"):
        collect_run(10, ("CW99",), progress=False)
    with pytest.raises(ConfigError, match="repeat"):
        collect_run(10, ("CW01", "CW01"), progress=False)
    with pytest.raises(ConfigError, match="oversample"):
        CollectConfig(oversample=0.5)
    with pytest.raises(ConfigError, match="bias_std"):
        CollectConfig(bias_std=-1.0)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--weathers", "CW01,NOPE"], "unknown weather"),
        (["--tracks", "T9"], "unknown track"),
        (["--pairs", "0"], "--pairs"),
        (["--pairs", "-5"], "--pairs"),
        (["--duration", "0"], "duration"),
        (["--draw-weathers", "-1"], "--draw-weathers"),
        (["--reach", "1.5"], "--reach"),
        (["--out-is-dir"], "directory"),
        (["--out-missing-folder"], "does not exist"),
    ],
)
def test_cli_errors_are_one_line_and_exit_2(
    args: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "D.parquet"
    if args == ["--out-is-dir"]:
        out, args = tmp_path, []
    elif args == ["--out-missing-folder"]:
        out, args = tmp_path / "no" / "D.parquet", []
    code = run_app(["collect", "--out", str(out), *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("error: ") and needle in err[0]
    assert not out.is_file()


def test_cli_writes_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "D.parquet"
    args = ["--pairs", "20", "--weathers", "CW05", "--tracks", "T1", "--duration", "1"]
    code = run_app(["collect", "--out", str(out), *args, "--no-progress", "--seed", "2"])
    text = capsys.readouterr().out
    assert code == 0 and out.is_file()
    ds = load_dataset(out)
    assert len(ds) == 20 and ds.info["seed"] == 2 and ds.info["weathers"] == ["CW05"]
    assert "20 pairs" in text and "CW05" in text and f"wrote {out}" in text
    assert not list(tmp_path.glob(".*.tmp"))
    filtered = tmp_path / "Df.parquet"
    code = run_app(["collect", "--out", str(filtered), *args, "--no-progress", "--lane-filter"])
    assert code == 0 and load_dataset(filtered).y_names == FILTERED_Y_COLUMNS + CONFIDENCE_COLUMNS
    plain = tmp_path / "Dy.parquet"
    code = run_app(["collect", "--out", str(plain), *args, "--no-progress", "--no-confidence"])
    assert code == 0 and load_dataset(plain).y_names == ("y_theta", "y_d_L", "y_d_F")
    assert ds.y_names == load_dataset(plain).y_names + CONFIDENCE_COLUMNS


def test_cli_draws_scenes_as_files_and_collects_in_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "D.parquet"
    args = ["--pairs", "20", "--weathers", "CW05", "--tracks", "T1", "--duration", "1"]
    extra = ["--draw-weathers", "1", "--draw-tracks", "1", "--reach", "0.5", "--no-progress"]
    assert run_app(["collect", "--out", str(out), *args, *extra]) == 0
    assert "drew 1 weathers and 1 tracks" in capsys.readouterr().out
    folder = tmp_path / "D_scenes"
    w_files = sorted((folder / "weathers").glob("*.toml"))
    t_files = sorted((folder / "tracks").glob("*.toml"))
    assert len(w_files) == 1 and len(t_files) == 1
    info = load_dataset(out).info
    assert info["weathers"] == ["CW05", "DW000"] and len(info["tracks"]) == 2


def test_bench_group_reports_pairs_per_second() -> None:
    from percorr.bench import GROUPS
    from percorr.bench import collect as bench_collect

    assert "collect" in GROUPS
    res = bench_collect.run(True)
    assert set(res) == {
        "collect_pairs_per_s",
        "collect_pairs_per_cpu_s",
        "collect_scene_steps_per_s",
    }
    assert all(v > 0 for v in res.values())


def test_lane_filter_collection_writes_the_filtered_columns_and_the_same_truth(
    small: Collection, tmp_path: Path
) -> None:
    run = collect_run(60, SMALL_W, ("T3",), seed=3, progress=False, config=SMALL, lane_filter=True)
    ds = run.dataset
    names = FILTERED_Y_COLUMNS + CONFIDENCE_COLUMNS
    assert ds.y_names == names and ds.Y.shape == (60, len(names))
    conf = ", with h's confidence columns"
    assert ds.info["perception"] == "h + lane filter" + conf
    assert small.dataset.info["perception"] == "h" + conf
    np.testing.assert_array_equal(ds.X, small.dataset.X)  # the truth does not depend on h
    np.testing.assert_array_equal(ds.Y[:, 2], small.dataset.Y[:, 2])  # d_F passes through
    assert np.all(ds.Y[:, 3 : len(FILTERED_Y_COLUMNS)] > 0.0)
    # filtering helps most where h errs most (dense fog at night)
    fog = run.weather_index == list(SMALL_W).index("CW20")
    raw = np.abs(small.dataset.Y[fog, 1] - ds.X[fog, STATE_NAMES.index("d_L")]).mean()
    filt = np.abs(ds.Y[fog, 1] - ds.X[fog, STATE_NAMES.index("d_L")]).mean()
    assert filt < raw
    path = write_collection(run, tmp_path / "Df.parquet")
    assert load_dataset(path).y_names == names


def test_confidence_columns_add_columns_and_change_no_pair() -> None:
    """The confidence columns are extra y columns: the pairs themselves stay bit for bit, so a
    y-only contract measured on a data set with them gives what it gave without."""
    plain = collect_run(40, ("CW05",), ("T1",), seed=3, progress=False, confidence=False)
    conf = collect_run(40, ("CW05",), ("T1",), seed=3, progress=False)  # logged by default
    assert conf.dataset.y_names == plain.dataset.y_names + CONFIDENCE_COLUMNS
    assert np.array_equal(conf.dataset.Y[:, :3], plain.dataset.Y)
    assert np.array_equal(conf.dataset.X, plain.dataset.X)
    c = conf.dataset.Y[:, 3:]
    assert np.all(np.isfinite(c)) and np.all(c[:, CONFIDENCE_COLUMNS.index("c_img_contrast")] > 0)
    assert conf.dataset.select_y(plain.dataset.y_names).Y.tolist() == plain.dataset.Y.tolist()
