"""Group-conditional calibration: coverage holds in every group where a shared threshold leaves
the hard group short, the normalised score follows the raw set's size, and the record survives
the contract file."""

from __future__ import annotations

import numpy as np
import pytest

from percorr.contracts import load_contract, make_estimator, save_contract
from percorr.contracts.groupwise import GroupCalibration, calibrate_groups, set_size
from percorr.errors import ConfigError
from percorr.rng import make_rng
from percorr.studies.synthetic import make_synthetic_dataset

LEVEL = 0.9


def _hetero(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw unit boxes around zero; the target's spread is 0.2 on easy rows and 3 on hard ones,
    and the estimator already says which is which by a wider box on the hard rows."""
    hard = rng.random(n) < 0.3
    half = np.where(hard, 1.5, 0.5)[:, None] * np.ones((1, 2))
    spread = np.where(hard, 3.0, 0.2)[:, None]
    x = rng.normal(size=(n, 2)) * spread
    return -half, half, x


def _covered(cal: GroupCalibration, lo, hi, x) -> np.ndarray:
    q = cal.inflation(lo, hi)
    return np.all((x >= lo - q) & (x <= hi + q), axis=1)


def _scale_rows(n: int, seed: int) -> np.ndarray:
    rows = np.zeros(n, dtype=bool)
    rows[make_rng(seed).permutation(n)[: n // 3]] = True
    return rows


def test_each_group_reaches_the_level_where_one_threshold_does_not() -> None:
    """Kills: the per-group threshold replaced by the pooled one (``thresholds[:] = t_all``)."""
    lo, hi, x = _hetero(6000, make_rng(0))
    sel = _scale_rows(6000, 1)
    grouped = calibrate_groups(lo, hi, x, LEVEL, sel, n_groups=2, score="additive")
    pooled = calibrate_groups(lo, hi, x, LEVEL, sel, n_groups=1, score="additive")
    tlo, thi, tx = _hetero(20000, make_rng(2))
    hard = set_size(tlo, thi) > 1.0
    assert np.array_equal(grouped.group_of(tlo, thi) == 1, hard)
    cov_g, cov_p = _covered(grouped, tlo, thi, tx), _covered(pooled, tlo, thi, tx)
    assert cov_g[hard].mean() >= LEVEL - 0.015 and cov_g[~hard].mean() >= LEVEL - 0.015
    assert cov_p[hard].mean() < LEVEL - 0.05  # the hard rows pay for the pooled level
    assert cov_g.mean() >= LEVEL - 0.01
    # the easy group's sets are narrower than the pooled ones: size follows difficulty
    assert grouped.inflation(tlo, thi)[~hard].mean() < pooled.inflation(tlo, thi)[~hard].mean()


def test_normalised_inflation_is_proportional_to_the_half_width() -> None:
    """Kills: the normalised score's division by the half-width dropped."""
    lo, hi, x = _hetero(3000, make_rng(3))
    cal = calibrate_groups(lo, hi, x, LEVEL, _scale_rows(3000, 4), n_groups=1, score="normalized")
    q = cal.inflation(lo, hi)
    hard = hi[:, 0] > 1.0
    assert q[hard][0] == pytest.approx(3.0 * q[~hard][0])  # half-widths 1.5 and 0.5
    tlo, thi, tx = _hetero(20000, make_rng(5))
    assert _covered(cal, tlo, thi, tx).mean() >= LEVEL - 0.01


def test_bad_inputs_say_what_is_wrong() -> None:
    lo, hi, x = _hetero(200, make_rng(6))
    sel = _scale_rows(200, 7)
    with pytest.raises(ConfigError, match=r"group \d+ of 20: .* too few"):
        calibrate_groups(lo, hi, x, LEVEL, sel, n_groups=20)
    with pytest.raises(ConfigError, match="n_groups"):
        calibrate_groups(lo, hi, x, LEVEL, sel, n_groups=0)
    with pytest.raises(ConfigError, match="score"):
        calibrate_groups(lo, hi, x, LEVEL, sel, score="ratio")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"\(n, D\)"):
        calibrate_groups(lo, hi, x[:, :1], LEVEL, sel)
    with pytest.raises(ConfigError, match="malformed"):
        GroupCalibration.from_dict({"score": "additive"}, 2)
    good = calibrate_groups(lo, hi, x, LEVEL, sel, n_groups=2).to_dict()
    with pytest.raises(ConfigError, match="does not fit 3 state columns"):
        GroupCalibration.from_dict(good, 3)


@pytest.fixture(scope="module")
def fitted_cqr():
    ds = make_synthetic_dataset(2400, make_rng(0)).select_state(("theta", "d_L", "d_F"))
    train, cal, test = ds.split((0.5, 0.3, 0.2), make_rng(1))
    est = make_estimator("cqr", "fast", epochs=8)
    est.fit(train.Y, train.X, rng=make_rng(2), y_names=train.y_names, x_names=train.x_names)
    return est, cal, test


def test_estimator_calibrates_by_group_and_the_file_keeps_it(fitted_cqr, tmp_path) -> None:
    est, cal, test = fitted_cqr
    est.conformalize(
        cal.Y, cal.X, column_scale="per_column", rng=make_rng(3), groups=3, score="normalized"
    )
    assert est.calibration is not None and est.calibration.n_groups == 3
    a = est.predict_set(test.Y)
    save_contract(est, tmp_path / "c.pt")
    back = load_contract(tmp_path / "c.pt")
    b = back.predict_set(test.Y)
    assert np.array_equal(a.lower, b.lower) and np.array_equal(a.upper, b.upper)
    assert back.calibration is not None
    assert np.array_equal(back.calibration.thresholds, est.calibration.thresholds)
    raw = est.predict_set(test.Y, calibrated=False)
    assert not np.array_equal(raw.lower, a.lower)
    est.conformalize(cal.Y, cal.X, confidence_level=0.9)  # back to one shared inflation
    assert est.calibration is None


def test_grouped_calibration_needs_per_column_scaling(fitted_cqr) -> None:
    est, cal, _ = fitted_cqr
    with pytest.raises(ConfigError, match="column_scale='per_column'"):
        est.conformalize(cal.Y, cal.X, groups=3)
    with pytest.raises(ConfigError, match="rng="):
        est.conformalize(cal.Y, cal.X, column_scale="per_column", groups=3)


def _clustered(n_clusters: int, per: int, rng: np.random.Generator):
    """Unit boxes; each cluster (episode) shifts its targets by its own offset, as a weather
    shifts h's errors for a whole episode: a quarter of them far (the harsh weathers)."""
    ids = np.repeat(np.arange(n_clusters), per)
    hard = rng.random(n_clusters) < 0.25
    shift = (rng.normal(size=(n_clusters, 2)) * np.where(hard, 1.5, 0.2)[:, None])[ids]
    x = shift + rng.normal(scale=0.3, size=(ids.size, 2))
    half = np.full((ids.size, 2), 0.5)
    return -half, half, x, ids


def _cluster_coverage(cal: GroupCalibration, lo, hi, x, ids) -> np.ndarray:
    inside = _covered(cal, lo, hi, x)
    return np.array([inside[ids == c].mean() for c in np.unique(ids)])


def test_episode_level_calibration_covers_each_new_episode_at_the_level() -> None:
    """Kills: the per-cluster quantiles replaced by the pooled scores (pair-level calibration),
    or the cluster level ignored."""
    lo, hi, x, ids = _clustered(1200, 20, make_rng(0))
    sel = np.isin(ids, make_rng(10).permutation(1200)[:400])
    pairs = calibrate_groups(lo, hi, x, LEVEL, sel, n_groups=1, score="additive")
    episodes = calibrate_groups(
        lo, hi, x, LEVEL, sel, n_groups=1, score="additive", clusters=ids, cluster_level=0.9
    )
    assert episodes.cluster_level == 0.9 and int(episodes.counts[0]) == 800
    tlo, thi, tx, tids = _clustered(1000, 20, make_rng(100))
    share_pairs = (_cluster_coverage(pairs, tlo, thi, tx, tids) >= LEVEL).mean()
    share_eps = (_cluster_coverage(episodes, tlo, thi, tx, tids) >= LEVEL).mean()
    assert share_eps >= 0.9 - 0.015  # nine in ten new episodes reach the level
    assert share_pairs < share_eps - 0.02  # over pairs: the level on average only
    back = GroupCalibration.from_dict(episodes.to_dict(), 2)
    assert back.cluster_level == 0.9 and np.array_equal(back.thresholds, episodes.thresholds)


def test_episode_level_calibration_needs_both_arguments_and_enough_episodes() -> None:
    lo, hi, x, ids = _clustered(20, 40, make_rng(3))
    sel = ids < 5
    with pytest.raises(ConfigError, match="together"):
        calibrate_groups(lo, hi, x, LEVEL, sel, clusters=ids)
    with pytest.raises(ConfigError, match="too few"):
        calibrate_groups(lo, hi, x, LEVEL, sel, n_groups=1, clusters=ids, cluster_level=0.95)
