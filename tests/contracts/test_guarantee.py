"""The split-conformal guarantee, checked statistically over repeated calibration splits."""

import math

import numpy as np
import pytest

from percorr.contracts import box_score, conformal_quantile, conformance, make_estimator
from percorr.rng import make_rng
from percorr.studies.synthetic import make_synthetic_dataset

COLS = ("theta", "d_L", "d_F")


@pytest.fixture(scope="module")
def setup():
    train = make_synthetic_dataset(1000, make_rng(10)).select_state(COLS)
    pool = make_synthetic_dataset(6000, make_rng(11)).select_state(COLS)
    est = make_estimator("bnn", "fast", epochs=10)
    est.fit(train.Y, train.X, train.E, rng=make_rng(12), x_names=COLS)
    raw = est.predict_set(pool.Y, calibrated=False)
    # signed joint scores of every pool pair (normalised units), computed once
    scores = box_score(
        (raw.lower - est.x_mean) / est.x_std,
        (raw.upper - est.x_mean) / est.x_std,
        (pool.X - est.x_mean) / est.x_std,
        np.ones(3),
    )
    return est, pool, raw, scores


def test_calibrated_box_membership_is_score_below_quantile(setup):
    est, pool, _, scores = setup
    idx = np.arange(500)
    est.conformalize(pool.Y[idx], pool.X[idx], confidence_level=0.9)
    assert est.quantile == pytest.approx(conformal_quantile(scores[idx], 0.9), abs=1e-9)
    inside = est.predict_set(pool.Y[500:]).contains(pool.X[500:])
    np.testing.assert_array_equal(inside, scores[500:] <= est.quantile + 1e-12)


@pytest.mark.parametrize("level", [0.8, 0.9])
def test_heldout_coverage_meets_the_finite_sample_guarantee(setup, level):
    """Over 300 random splits (n_cal = 500), held-out coverage averages k / (n + 1) >= level.

    ``conformalize`` equals ``conformal_quantile`` of these scores and membership equals
    ``score <= q`` (previous test), so the loop works on the precomputed scores.
    """
    _, pool, _, scores = setup
    rng = make_rng(13)
    n_cal, n_test, reps = 500, 2000, 300
    covs = np.empty(reps)
    for r in range(reps):
        perm = rng.permutation(len(pool))
        cal, test = perm[:n_cal], perm[n_cal : n_cal + n_test]
        covs[r] = np.mean(scores[test] <= conformal_quantile(scores[cal], level))
    k = math.ceil((n_cal + 1) * level)
    exact = k / (n_cal + 1)  # expected coverage for continuous scores, >= level
    se = covs.std(ddof=1) / math.sqrt(reps)
    assert exact >= level
    assert covs.mean() >= level - 3 * se
    assert abs(covs.mean() - exact) <= 4 * se
    # per split, coverage given the calibration set is Beta(k, n + 1 - k): sd ~ 0.013 / 0.018
    beta_sd = math.sqrt(exact * (1 - exact) / (n_cal + 2))
    binom_sd = math.sqrt(exact * (1 - exact) / n_test)
    assert covs.std() == pytest.approx(math.hypot(beta_sd, binom_sd), rel=0.25)


def test_uncalibrated_bnn_coverage_is_far_below_target(setup):
    """The raw hull of N = 100 BNN samples captures epistemic spread only; on data with
    heteroscedastic, multi-modal errors it covers the true state much less than 90%."""
    _, pool, raw, _ = setup
    rep = conformance(raw, pool.X)
    assert rep.ci_high < 0.5
    assert rep.n == 6000
