import numpy as np
import pytest
import torch

from percorr.contracts import (
    ESTIMATORS,
    BNNEstimator,
    _nets,
    conformance,
    load_contract,
    make_estimator,
    save_contract,
)
from percorr.errors import ConfigError, NotFittedError
from percorr.rng import make_rng
from percorr.studies.synthetic import make_synthetic_dataset

COLS = ("theta", "d_L", "d_F")


@pytest.fixture(scope="module")
def data():
    ds = make_synthetic_dataset(1600, make_rng(0)).select_state(COLS)
    return ds.split((0.5, 0.25, 0.25), make_rng(1))


@pytest.fixture(scope="module")
def fitted(data):
    train, cal, _ = data
    out = {}
    for m in ESTIMATORS:
        est = make_estimator(m, "fast", epochs=8)
        est.fit(
            train.Y,
            train.X,
            train.E,
            rng=make_rng(2),
            y_names=train.y_names,
            x_names=train.x_names,
            e_names=train.e_names,
        )
        est.conformalize(cal.Y, cal.X, confidence_level=0.9)
        out[m] = est
    return out


def test_lifecycle_refuses_calls_out_of_order(data):
    train, cal, test = data
    est = make_estimator("cqr", "fast", epochs=1)
    with pytest.raises(NotFittedError, match="fit"):
        est.conformalize(cal.Y, cal.X)
    with pytest.raises(NotFittedError, match="fit"):
        est.predict_set(test.Y, calibrated=False)
    assert est.fit(train.Y, train.X, rng=make_rng(0)) is est
    with pytest.raises(NotFittedError, match="conformalize"):
        est.predict_set(test.Y)
    assert est.predict_set(test.Y, calibrated=False).calibrated is False
    assert est.conformalize(cal.Y, cal.X) is est
    assert est.predict_set(test.Y).calibrated is True
    est.fit(train.Y, train.X, rng=make_rng(0))  # refitting drops the calibration
    with pytest.raises(NotFittedError):
        est.predict_set(test.Y)


def test_bad_inputs_and_configs():
    with pytest.raises(ConfigError, match="unknown method"):
        make_estimator("gp")
    with pytest.raises(ConfigError, match="unknown bnn preset"):
        BNNEstimator.preset("huge")
    with pytest.raises(ConfigError, match="prior_sigma"):
        BNNEstimator.preset("paper", prior_sigma=0.0)
    est = make_estimator("bnn", "fast", epochs=1).fit(
        np.ones((4, 2)), np.ones((4, 1)), rng=make_rng(0)
    )
    with pytest.raises(ConfigError, match=r"shape \(B, 2\)"):
        est.predict_set(np.ones((3, 3)), calibrated=False)


def test_paper_preset_is_the_papers_network():
    c = BNNEstimator.preset("paper").config
    assert (c.hidden, c.prior_sigma, c.lr, c.epochs, c.batch_size) == (
        (32, 128, 16),
        0.3,
        0.01,
        3000,
        32,
    )
    assert c.predict_env and c.n_samples == 100


@pytest.mark.parametrize("method", list(ESTIMATORS))
def test_sets_hold_n_samples_and_calibration_moves_the_box_by_q(fitted, data, method):
    est = fitted[method]
    _, _, test = data
    raw = est.predict_set(test.Y, calibrated=False)
    cal = est.predict_set(test.Y)
    b = len(test)
    assert raw.samples.shape == (b, 100, 3) and raw.lower.shape == (b, 3)
    assert raw.names == COLS
    np.testing.assert_allclose(cal.lower, raw.lower - est.quantile * est.x_std, atol=1e-9)
    # upper faces move by q too, and open to 1000 m from the d_F cap on (the target transform)
    _, _, hi = est._raw_rows(est.features(test.Y))  # normalised, capped units
    hi_capped = (hi + est.quantile) * est.x_std + est.x_mean
    opened = hi_capped >= est.transform.target_caps_vector(COLS)
    assert opened[:, :2].sum() == 0  # only d_F is capped
    np.testing.assert_allclose(cal.upper[~opened], hi_capped[~opened], atol=1e-9)
    assert np.all(cal.upper[opened] >= 1000.0)
    # the raw hull contains its samples
    assert raw.contains(raw.samples).all()
    # deterministic: the same call gives the same sets, bit for bit
    np.testing.assert_array_equal(est.predict_set(test.Y).samples, cal.samples)
    rep = conformance(cal, test.X)
    assert rep.coverage > 0.8  # 400 held-out pairs at a 0.9 target: 0.8 is 7 std below


def test_same_seed_same_contract_bit_for_bit(data):
    train, _, test = data
    runs = [
        make_estimator("bnn", "fast", epochs=2).fit(train.Y, train.X, train.E, rng=make_rng(5))
        for _ in range(2)
    ]
    np.testing.assert_array_equal(runs[0]._mu, runs[1]._mu)
    a = runs[0].predict_set(test.Y, calibrated=False).samples
    np.testing.assert_array_equal(a, runs[1].predict_set(test.Y, calibrated=False).samples)
    other = make_estimator("bnn", "fast", epochs=2).fit(train.Y, train.X, train.E, rng=make_rng(6))
    assert not np.array_equal(other._mu, runs[0]._mu)


def test_bnn_batched_pass_matches_per_sample_reference(fitted, data):
    """The frozen-bank local-reparameterisation pass equals a plain loop over samples."""
    est = fitted["bnn"]
    yn = est.features(data[2].Y[:5])
    out = est.runtime.forward(yn)
    lay, _ = _nets.layout(est._sizes())
    means = _nets.unflatten(est._mu, lay)
    vars_ = _nets.unflatten(np.exp(2 * est._log_sigma), lay)
    d = len(est.x_names)
    for i in range(5):
        for n in (0, 17, 99):
            h = yn[i]
            for k, ((wm, bm), (wv, bv)) in enumerate(zip(means, vars_, strict=True)):
                a = h @ wm + bm + np.sqrt((h * h) @ wv + bv) * est._eps[k][n]
                h = np.maximum(a, 0) if k < len(lay) - 1 else a
            np.testing.assert_allclose(out[i, n], h[:d], rtol=2e-4, atol=2e-4)
    t = est.runtime.forward_torch(torch.from_numpy(yn)).numpy()
    np.testing.assert_allclose(t, out, rtol=1e-4, atol=1e-4)


def test_local_reparameterisation_has_the_weight_sampling_moments():
    """One layer: sampled pre-activations have mean h mu^T + b and variance h^2 s^2 + s_b^2."""
    lay, total = _nets.layout([2, 3])
    gen = torch.Generator().manual_seed(0)
    mu = torch.linspace(-1, 1, total)
    ls = torch.linspace(-2, -0.5, total)
    h = torch.tensor([[0.5, -2.0]]).repeat(200000, 1)
    out = _nets.bnn_forward_torch(h, mu, ls, lay, gen)
    w = mu[:6].view(3, 2)
    b = mu[6:9]
    sw = torch.exp(ls[:6]).view(3, 2)
    sb = torch.exp(ls[6:9])
    mean = h[0] @ w.T + b
    var = (h[0] ** 2) @ (sw**2).T + sb**2
    np.testing.assert_allclose(out.mean(0), mean, atol=4 * float(var.max().sqrt()) / 447)
    np.testing.assert_allclose(out.var(0), var, rtol=0.02)


def test_kl_matches_closed_form():
    mu = torch.tensor([0.0, 0.3])
    ls = torch.log(torch.tensor([0.3, 0.1]))
    # KL(N(0, .3^2) || N(0, .3^2)) = 0; KL(N(.3, .1^2) || N(0, .3^2)) = ln 3 + (.01 + .09)/.18 - .5
    expected = (0.0 + (np.log(3.0) + 0.1 / 0.18 - 0.5)) / 2
    assert float(_nets.gaussian_kl_mean(mu, ls, 0.3)) == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("method", list(ESTIMATORS))
def test_contract_file_roundtrip(fitted, data, tmp_path, method):
    est = fitted[method]
    path = tmp_path / f"{method}.pt"
    save_contract(est, path)
    back = load_contract(path)
    assert type(back) is type(est) and back.x_names == est.x_names
    assert back.quantile == est.quantile and back.confidence_level == 0.9
    y = data[2].Y[:50]
    a, b = est.predict_set(y), back.predict_set(y)
    np.testing.assert_array_equal(a.lower, b.lower)
    np.testing.assert_array_equal(a.samples, b.samples)
    # the file is a plain dict readable with weights_only=True
    blob = torch.load(path, weights_only=True)
    assert blob["format"] == "percorr.ppc" and blob["kind"] == method


def test_corrupt_or_mismatched_contract_files(fitted, tmp_path):
    est = fitted["bnn"]
    good = tmp_path / "good.pt"
    save_contract(est, good)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00garbage")
    with pytest.raises(ConfigError, match="not a readable contract file"):
        load_contract(junk)
    blob = torch.load(good, weights_only=True)
    cases = {
        "format": ({**blob, "format": "other"}, "not a percorr contract file"),
        "version": ({**blob, "schema_version": 99}, "schema_version 99 is not supported"),
        "kind": ({**blob, "kind": "gp"}, "unknown estimator kind 'gp'"),
        "meta": ({**blob, "meta": "{"}, "not valid JSON"),
        "tensor": (
            {**blob, "tensors": {k: v for k, v in blob["tensors"].items() if k != "mu"}},
            "lacks tensor 'mu'",
        ),
        "shape": (
            {**blob, "tensors": {**blob["tensors"], "x_mean": torch.zeros(5)}},
            "tensor 'x_mean' has shape",
        ),
        "fit": (
            {**blob, "tensors": {**blob["tensors"], "mu": torch.zeros(7)}},
            "do not fit its configuration",
        ),
    }
    for name, (bad, message) in cases.items():
        p = tmp_path / f"{name}.pt"
        torch.save(bad, p)
        with pytest.raises(ConfigError, match=message):
            load_contract(p)


def test_collapsed_posterior_runs_as_the_mean_network(fitted, data):
    """Variances below the floor become exact zeros: the pass is then the mean-weight MLP."""
    est = fitted["bnn"]
    saved = est._log_sigma
    try:
        est._log_sigma = np.full_like(saved, -46.0)  # variance 1e-40, denormal in float32
        est._build()
        assert all(not lyr[1].any() and not lyr[3].any() for lyr in est.runtime.layers)
        yn = est.features(data[2].Y[:7])
        out = est.runtime.forward(yn)
        lay, _ = _nets.layout(est._sizes())
        ref = _nets.mlp_forward_np(yn, _nets.unflatten(est._mu, lay))[:, : len(est.x_names)]
        np.testing.assert_allclose(
            out, np.broadcast_to(ref[:, None], out.shape), rtol=1e-4, atol=1e-5
        )
    finally:
        est._log_sigma = saved
        est._build()


def test_runtime_weights_flush_denormals_to_zero():
    a = np.array([[1e-42, -3e-39, 0.5], [2e-31, -1e-29, 0.0]])
    out = _nets.to_float32(a)
    assert out.dtype == np.float32 and out.flags.c_contiguous
    np.testing.assert_array_equal(out, np.array([[0, 0, 0.5], [0, -1e-29, 0]], dtype=np.float32))
