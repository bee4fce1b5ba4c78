"""The BNN presets: ``paper`` stays the paper's recipe, ``default`` trains where it collapses."""

import numpy as np
import pytest

from percorr.contracts import BNNEstimator, conformance, make_estimator
from percorr.errors import ConfigError
from percorr.rng import make_rng
from percorr.studies.bnn_diagnosis import layer_stats
from percorr.studies.synthetic import make_synthetic_dataset

COLS = ("theta", "d_L", "d_F")


@pytest.fixture(scope="module")
def data():
    ds = make_synthetic_dataset(1200, make_rng(11)).select_state(COLS)
    return ds.split((0.5, 0.25, 0.25), make_rng(12))


def _mean_mse(est: BNNEstimator, ds) -> float:
    """Training MSE of the posterior-mean network on the state columns (normalised units)."""
    from percorr.contracts import _nets

    lay, _ = _nets.layout(est._sizes())
    out = _nets.mlp_forward_np(est.features(ds.Y), _nets.unflatten(est._mu, lay))
    t = (est.transform.target(ds.X, est.x_names) - est.x_mean) / est.x_std
    return float(np.mean((out[:, :3] - t) ** 2))


def test_paper_preset_is_unchanged_and_default_is_its_own_recipe():
    p = BNNEstimator.preset("paper").config
    assert (p.hidden, p.prior_sigma, p.lr, p.epochs, p.batch_size, p.kl_weight) == (
        (32, 128, 16),
        0.3,
        0.01,
        3000,
        32,
        0.01,
    )
    assert p.init_sigma is None and p.kl_scaling == "mean" and p.likelihood == "mse"
    assert p.predict_env and not p.keep_best
    d = make_estimator("bnn", "default").config
    assert d == BNNEstimator.preset("default").config != p
    assert (d.hidden, d.prior_sigma, d.batch_size, d.predict_env) == ((32, 128, 16), 0.3, 32, False)
    assert d.init_sigma == 1e-3 and d.kl_scaling == "elbo" and d.kl_weight == 1.0
    assert d.likelihood == "gaussian" and d.keep_best
    with pytest.raises(ConfigError, match="kl_scaling"):
        BNNEstimator.preset("paper", kl_scaling="sum")
    with pytest.raises(ConfigError, match="likelihood"):
        BNNEstimator.preset("paper", likelihood="laplace")
    with pytest.raises(ConfigError, match="init_sigma"):
        BNNEstimator.preset("paper", init_sigma=0.0)


def test_default_trains_where_the_paper_recipe_collapses(data):
    """Same network, data, seed and 25 epochs: the paper recipe kills its last hidden layer and
    predicts the mean; the default recipe fits and its raw samples cover."""
    train, _cal, test = data
    runs = {}
    for preset in ("paper", "default"):
        est = make_estimator("bnn", preset, epochs=25)
        est.fit(train.Y, train.X, train.E, rng=make_rng(3), x_names=COLS, y_names=train.y_names)
        stats = layer_stats(est._mu, est._log_sigma, est._sizes(), est.features(train.Y[:300]))
        raw = conformance(est.predict_set(test.Y, calibrated=False), test.X)
        runs[preset] = (_mean_mse(est, train), stats[-1]["dead"], raw.coverage)
    mse, dead, cov = runs["paper"]
    assert mse > 0.9 and dead >= 14 and cov < 0.2
    mse, dead, cov = runs["default"]
    assert mse < 0.3 and dead < 12 and cov > 0.8


def test_validation_is_monitored_without_changing_training(data):
    train, cal, _test = data
    a = make_estimator("bnn", "fast", epochs=20).fit(train.Y, train.X, rng=make_rng(5))
    b = make_estimator("bnn", "fast", epochs=20).fit(
        train.Y, train.X, rng=make_rng(5), validation=(cal.Y, cal.X, None)
    )
    np.testing.assert_array_equal(a._mu, b._mu)  # monitoring draws no training randomness
    assert a.val_loss == [] and [e for e, _ in b.val_loss] == [10, 20]
    assert b.best_epoch in (10, 20)
    c = make_estimator("bnn", "fast", epochs=20, keep_best=True).fit(
        train.Y, train.X, rng=make_rng(5), validation=(cal.Y, cal.X, None)
    )
    if c.best_epoch == 20:
        np.testing.assert_array_equal(c._mu, b._mu)
    else:
        assert not np.array_equal(c._mu, b._mu)
    assert min(v for _, v in c.val_loss) == dict(c.val_loss)[c.best_epoch]


def test_gaussian_likelihood_samples_add_the_predicted_noise(data):
    train, _, test = data
    est = make_estimator("bnn", "default", epochs=5).fit(
        train.Y, train.X, rng=make_rng(2), x_names=COLS
    )
    assert est._noise.shape == (100, 3) and est._sizes()[-1] == 6  # mean + variance per column
    s = est.predict_set(test.Y[:4], calibrated=False).samples
    # the spread of the samples is mostly the predicted noise, not the (small) weight noise
    assert np.all(s.std(axis=1) > 0.05 * est.x_std)
    fresh = est.sample_fresh(test.Y[:4], 200, __import__("torch").Generator().manual_seed(0))
    np.testing.assert_allclose(fresh.std(axis=1), s.std(axis=1), rtol=0.35)


def test_layer_stats_counts_dead_units_exactly():
    from percorr.contracts import _nets

    sizes = [2, 3, 1]
    _lay, total = _nets.layout(sizes)
    mu = np.zeros(total)
    # layer 1: W (3, 2) then b (3,); unit 0 = x0, unit 1 = -1 (dead), unit 2 = -x0 (half)
    w1 = np.array([[1.0, 0.0], [0.0, 0.0], [-1.0, 0.0]])
    mu[0:6] = w1.ravel()
    mu[6:9] = [0.0, -1.0, 0.0]
    ls = np.full(total, np.log(1e-3))
    F = np.stack([np.linspace(-1, 1, 101), np.zeros(101)], axis=1)
    st = layer_stats(mu, ls, sizes, F)
    assert st[0]["units"] == 3 and st[0]["dead"] == 1
    assert st[0]["sigma"] == pytest.approx(1e-3)
