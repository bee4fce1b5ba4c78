"""Environment inference: window features, E' as a hull, the estimator, its file, the monitor."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog

from percorr.contracts import PairDataset, make_estimator
from percorr.contracts.environment import (
    ENV_FIELDS,
    FEATURE_NAMES,
    EnvironmentConfig,
    EnvironmentEstimate,
    EnvironmentEstimator,
    EnvironmentRegion,
    contract_env_estimate,
    contract_env_samples,
    dataset_windows,
    fit_on_dataset,
    load_environment_estimator,
    window_features,
)
from percorr.errors import ConfigError, NotFittedError
from percorr.rng import make_rng
from percorr.runtime.environment import EnvironmentMonitor
from percorr.types import NO_LEAD_DISTANCE

CUBE = np.array([[f, r, a] for f in (0.0, 100.0) for r in (0.0, 100.0) for a in (-90.0, 90.0)])


def _feature(F: np.ndarray, name: str) -> np.ndarray:
    return F[:, FEATURE_NAMES.index(name)]


# -- features ----------------------------------------------------------------------------------
def test_window_features_of_known_windows() -> None:
    k = 10
    steady = np.zeros((1, k, 3))
    steady[0, :, 2] = 30.0
    blind = np.zeros((1, k, 3))
    blind[0, :, 2] = NO_LEAD_DISTANCE
    flicker = np.zeros((1, k, 3))
    flicker[0, :, 2] = np.where(np.arange(k) % 2 == 0, 30.0, NO_LEAD_DISTANCE)
    jitter = np.zeros((1, k, 3))
    jitter[0, :, 1] = 0.5 * (-1.0) ** np.arange(k)  # d_L alternates +-0.5 m
    jitter[0, :, 2] = np.linspace(20.0, 29.0, k)  # a lead closing in steadily (no curvature)
    F = window_features(np.concatenate([steady, blind, flicker, jitter]))
    assert F.shape == (4, len(FEATURE_NAMES))
    np.testing.assert_allclose(_feature(F, "no_lead"), [0.0, 1.0, 0.5, 0.0])
    np.testing.assert_allclose(_feature(F, "flicker"), [0.0, 0.0, 1.0, 0.0])
    np.testing.assert_allclose(_feature(F, "seen_triples"), [1.0, 0.0, 0.0, 1.0])
    # no jitter: the log floors; an alternating +-0.5 m offset has second differences of 2 m
    assert _feature(F, "ln_med_d_L")[0] == pytest.approx(math.log(1e-3))
    assert _feature(F, "ln_med_d_L")[3] == pytest.approx(math.log(2.0 + 1e-3))
    assert _feature(F, "jump_d_L")[3] == 1.0 and _feature(F, "jump_d_L")[0] == 0.0
    # a linear approach has zero second difference; no seen triple gives the floor as well
    assert _feature(F, "ln_med_d_F")[3] == pytest.approx(math.log(1e-2))
    assert _feature(F, "ln_med_d_F")[1] == pytest.approx(math.log(1e-2))
    np.testing.assert_allclose(_feature(F, "max_d_F"), [0.3, 0.0, 0.3, 0.29])
    np.testing.assert_allclose(_feature(F, "mean_d_F")[:2], [0.3, 1.0])
    with pytest.raises(ConfigError, match="K >= 4"):
        window_features(np.zeros((2, 3, 3)))


# -- E' ----------------------------------------------------------------------------------------
def test_region_of_a_cube_contains_and_separates() -> None:
    region = EnvironmentRegion(CUBE)
    inside = np.array([[50.0, 50.0, 0.0], [0.0, 0.0, -90.0]])
    assert region.contains(inside).tolist() == [True, True]
    assert region.hull_distance(inside)[0] == pytest.approx(-0.5)  # 0.5 from every face
    # 10 points of fog beyond the top face, normalised by 100
    assert region.hull_distance(np.array([[110.0, 50.0, 0.0]]))[0] == pytest.approx(0.1)
    lo = np.array([[105.0, 0.0, 0.0], [95.0, 0.0, 0.0]])
    hi = np.array([[120.0, 10.0, 10.0], [120.0, 10.0, 10.0]])
    assert region.box_outside(lo, hi).tolist() == [True, False]
    assert region.nearest(np.array([[0.0, 0.0, 0.0]]))[0] == pytest.approx(1.0)  # alt 90/90
    with pytest.raises(ConfigError, match="not all in one plane"):
        EnvironmentRegion(CUBE[CUBE[:, 2] == 90.0])  # a square: no volume


def test_box_test_agrees_with_a_linear_program() -> None:
    rng = make_rng(3)
    pts = rng.uniform([0, 0, -60], [95, 100, 85], size=(20, 3))
    region = EnvironmentRegion(pts)
    V = region.points.T
    for _ in range(300):
        c = rng.uniform([-40, -40, -120], [140, 140, 120])
        half = rng.uniform(0, [30, 30, 40])
        lo, hi = c - half, c + half
        # feasible iff some convex combination of the points lies in the box
        res = linprog(
            np.zeros(V.shape[1]),
            A_ub=np.vstack([V, -V]),
            b_ub=np.concatenate([hi, -lo]),
            A_eq=np.ones((1, V.shape[1])),
            b_eq=[1.0],
            bounds=(0, None),
            method="highs",
        )
        assert region.box_outside(lo[None], hi[None])[0] == (res.status == 2)


# -- the estimator on synthetic windows --------------------------------------------------------
def _synthetic_windows(
    envs: np.ndarray, per_env: int, k: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Windows whose d_L jitter grows with fog and whose detections drop out with rain."""
    rng = make_rng(seed)
    Ys, Es, gs = [], [], []
    for g, e in enumerate(envs):
        fog, rain = e[0] / 100.0, e[1] / 100.0
        for _ in range(per_env):
            y = np.zeros((k, 3))
            y[:, 0] = rng.normal(0.0, 0.005 + 0.05 * fog, k)
            y[:, 1] = 0.2 + rng.normal(0.0, 0.02 + 0.5 * fog, k)
            y[:, 2] = np.where(rng.random(k) < 0.6 * rain, NO_LEAD_DISTANCE, 40.0)
            Ys.append(y)
            Es.append(e)
            gs.append(g)
    return np.stack(Ys), np.stack(Es), np.asarray(gs)


ENVS = np.array(
    [[f, r, a] for f in (0.0, 30.0, 60.0, 90.0) for r in (0.0, 50.0, 100.0) for a in (-40.0, 50.0)]
)


@pytest.fixture(scope="module")
def fitted() -> EnvironmentEstimator:
    Y, E, g = _synthetic_windows(ENVS, 15, 12, seed=0)
    return EnvironmentEstimator(EnvironmentConfig(window=12, ridge=1.0)).fit(Y, E, g)


def test_the_estimator_learns_fog_and_rain_and_covers_new_environments(
    fitted: EnvironmentEstimator,
) -> None:
    cv = fitted.cv
    assert cv["environments"] == 24
    # fog and rain leave a trace in y, sun altitude none: better than the constant, or not
    assert cv["mae"]["fog_density"] < 0.4 * cv["mae_constant"]["fog_density"]
    assert cv["mae"]["precipitation"] < 0.6 * cv["mae_constant"]["precipitation"]
    assert cv["mae"]["sun_altitude_angle"] > 0.8 * cv["mae_constant"]["sun_altitude_angle"]
    assert cv["box_coverage"] >= 0.9
    # fresh environments inside the training region: the box holds them at least ~90 % of the
    # time and the flag (box entirely outside E') stays off
    new = np.array([[45.0, 25.0, 0.0], [75.0, 75.0, 20.0], [15.0, 80.0, -20.0]])
    Y, E, _ = _synthetic_windows(new, 60, 12, seed=1)
    out = fitted.predict(Y)
    held = np.all((out.lower <= E) & (E <= out.upper), axis=1).mean()
    assert held >= 0.85
    assert not out.outside.any()
    fog_err = np.abs(out.mean[:, 0] - E[:, 0]).mean()
    assert fog_err < 15.0
    assert np.all(out.lower >= [0, 0, -90]) and np.all(out.upper <= [100, 100, 90])


def test_far_outside_windows_are_flagged() -> None:
    # E' spans fog 0..40 only; windows in fog 95 (much noisier) must be flagged outside
    envs = np.array([[f, r, a] for f in (0.0, 20.0, 40.0) for r in (0.0, 100.0) for a in (0, 60)])
    Y, E, g = _synthetic_windows(envs, 20, 12, seed=2)
    est = EnvironmentEstimator(EnvironmentConfig(window=12, ridge=0.1)).fit(Y, E, g)
    inside = est.predict(_synthetic_windows(np.array([[20.0, 50.0, 30.0]]), 50, 12, 3)[0])
    far = est.predict(_synthetic_windows(np.array([[100.0, 50.0, 30.0]]), 50, 12, 4)[0])
    assert inside.outside.mean() < 0.1
    assert far.outside.mean() > 0.9
    assert np.all(far.hull_distance > 0)


def test_save_and_load_give_the_same_estimates(
    fitted: EnvironmentEstimator, tmp_path: Path
) -> None:
    Y, _, _ = _synthetic_windows(ENVS[:3], 4, 12, seed=5)
    path = fitted.save(tmp_path / "env.json")
    back = EnvironmentEstimator.load(path)
    a, b = fitted.predict(Y), back.predict(Y)
    for field in ("mean", "lower", "upper", "outside", "hull_distance"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    d = json.loads(path.read_text())
    d["quantile"] = [1.0, 2.0]
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(ConfigError, match="quantile"):
        EnvironmentEstimator.load(tmp_path / "bad.json")
    with pytest.raises(ConfigError, match="not found"):
        EnvironmentEstimator.load(tmp_path / "missing.json")
    with pytest.raises(NotFittedError):
        EnvironmentEstimator().predict(Y)


# -- windows from a data set and the online monitor ------------------------------------------------
def _pairs(n_ep: int, per: int, spacing: float) -> tuple[PairDataset, np.ndarray, np.ndarray]:
    rng = make_rng(7)
    n = n_ep * per
    episode = np.repeat(np.arange(n_ep), per)
    time = np.tile(np.arange(per) * spacing, n_ep)
    # weather = episode // 2 (two tracks each): fields from a fixed table
    weather = episode // 2
    table = np.array([[0, 0, 50], [50, 20, -30], [90, 90, 10], [20, 80, 60]], dtype=float)
    e = np.column_stack([table[weather], (episode % 2) + 1.0])
    ds = PairDataset(
        rng.normal(size=(n, 3)) + np.array([0.0, 0.0, 40.0]),
        rng.normal(size=(n, 2)),
        e,
        ("y_theta", "y_d_L", "y_d_F"),
        ("theta", "d_L"),
        (*ENV_FIELDS, "track_id"),
    )
    return ds, episode, time


def test_dataset_windows_follow_episodes_and_cut_at_gaps() -> None:
    ds, episode, time = _pairs(8, 10, 0.3)
    time = time.copy()
    time[episode == 0] = np.r_[np.arange(5) * 0.3, 5.0 + np.arange(5) * 0.3]  # a gap in episode 0
    win = dataset_windows(ds, episode, time, window=4, spacing=0.3)
    # 7 full episodes of 10 pairs give 7 windows each; episode 0 two runs of 5 give 2 each
    assert len(win) == 7 * 7 + 2 * 2
    assert set(np.unique(win.groups)) == {0, 1, 2, 3}  # 4 weathers, tracks not split apart
    first = win.take(win.episode == 1)
    np.testing.assert_array_equal(first.Y[0], ds.Y[10:14])
    with pytest.raises(ConfigError, match="no window"):
        dataset_windows(ds, episode, time, window=11, spacing=0.3)


def test_fit_on_dataset_holds_out_an_episode_per_weather() -> None:
    ds, episode, time = _pairs(8, 12, 0.3)
    est, train, test = fit_on_dataset(ds, episode, time, config=EnvironmentConfig(window=5))
    held = est.info["heldout_episodes"]
    assert len(held) == 4 and sorted({e // 2 for e in held}) == [0, 1, 2, 3]
    assert not set(train.episode) & set(test.episode)
    with pytest.raises(ConfigError, match=r"0\.5 s apart"):
        fit_on_dataset(ds, episode, time * 0.5 / 0.3, config=EnvironmentConfig(window=5))


def test_the_monitor_reads_the_same_windows_online(fitted: EnvironmentEstimator) -> None:
    rng = make_rng(11)
    dt, stride, k = 0.05, 6, fitted.window
    T, B = (k - 1) * stride + 1 + 14, 3
    ys = rng.normal(size=(T, B, 3)) * [0.02, 0.3, 1.0] + [0, 0, 40]
    mon = EnvironmentMonitor(fitted, dt)
    mon.reset(B)
    outs = [mon.update(ys[t]) for t in range(T)]
    first = (k - 1) * stride
    assert not outs[first - 1].valid.any() and np.isnan(outs[first - 1].mean).all()
    assert outs[first].valid.all()
    for t in (first, first + 7, T - 1):
        window = ys[t - stride * np.arange(k - 1, -1, -1)].transpose(1, 0, 2)
        np.testing.assert_array_equal(outs[t].mean, fitted.predict(window).mean)
    rec = outs[0].record()
    assert np.isnan(rec["env_outside"]).all() and rec["env_mean"].shape == (B, 3)
    with pytest.raises(ConfigError, match="not a multiple"):
        EnvironmentMonitor(fitted, 0.07)
    assert EnvironmentEstimate.empty(2).valid.tolist() == [False, False]


# -- the contract's e-head and the shipped estimator ---------------------------------------
def test_contract_env_head_reads_a_bnn_with_environment_outputs() -> None:
    ds, _, _ = _pairs(8, 10, 0.3)
    bnn = make_estimator("bnn", "fast", epochs=2, n_samples=8)
    bnn.fit(
        ds.Y,
        ds.X,
        ds.E,
        rng=make_rng(0),
        y_names=ds.y_names,
        x_names=ds.x_names,
        e_names=ds.e_names,
    )
    s, names = contract_env_samples(bnn, ds.Y[:5], n=4)
    assert s.shape == (5, 4, 4) and names == ds.e_names
    region = EnvironmentRegion(CUBE)
    est = contract_env_estimate(bnn, ds.Y[:20].reshape(4, 5, 3), region, n=3)
    assert est.mean.shape == (4, 3) and np.all(est.lower <= est.upper)
    cqr = make_estimator("cqr", "fast", epochs=1).fit(ds.Y, ds.X, rng=make_rng(0))
    with pytest.raises(ConfigError, match="no environment outputs"):
        contract_env_samples(cqr, ds.Y[:2])


def test_the_shipped_estimator_is_fitted_on_d() -> None:
    est = load_environment_estimator()
    assert est.window == 20 and est.spacing == pytest.approx(0.3)
    assert len(est.region.points) == 20  # CW01-CW20  # type: ignore[union-attr]
    cv = est.cv
    assert cv["environments"] == 20 and cv["box_coverage"] >= 0.9
    # fog is inferred far better than a constant guess; rain and sun barely (see the README)
    assert cv["mae"]["fog_density"] < 0.6 * cv["mae_constant"]["fog_density"]
    assert est.info["data_sha256"] and est.info["heldout_episodes"]
