import json

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from percorr.contracts import (
    ContractTransform,
    conformance,
    load_contract,
    make_estimator,
    save_contract,
)
from percorr.errors import ConfigError
from percorr.rng import make_rng
from percorr.studies.synthetic import make_synthetic_dataset
from percorr.types import NO_LEAD_DISTANCE

COLS = ("theta", "d_L", "d_F")
Y_NAMES = ("y_theta", "y_d_L", "y_d_F")


@pytest.fixture(scope="module")
def data():
    ds = make_synthetic_dataset(1600, make_rng(3), no_lead_share=0.2).select_state(COLS)
    return ds.split((0.5, 0.25, 0.25), make_rng(4))


def test_auto_caps_the_distance_columns_and_is_identity_otherwise():
    tf = ContractTransform.auto(Y_NAMES, COLS)
    assert tf.input_caps == (("y_d_F", 100.0),) and tf.target_caps == (("d_F", 100.0),)
    assert tf.sentinel == NO_LEAD_DISTANCE
    assert ContractTransform.auto(("a", "b"), ("c",)) == ContractTransform.identity()


def test_features_cap_the_distance_and_add_the_seen_flag():
    tf = ContractTransform.auto(Y_NAMES, COLS)
    y = np.array([[0.1, 0.2, 35.0], [0.0, -0.3, NO_LEAD_DISTANCE], [0.0, 0.0, 99.0]])
    f = tf.features(y, Y_NAMES)
    np.testing.assert_array_equal(
        f, [[0.1, 0.2, 35.0, 1.0], [0.0, -0.3, 100.0, 0.0], [0, 0, 99, 1]]
    )
    assert tf.feature_names(Y_NAMES) == (*Y_NAMES, "y_d_F_seen")
    x = np.array([[0.0, 0.0, 20.0], [0.0, 0.0, 350.0]])
    np.testing.assert_array_equal(tf.target(x, COLS), [[0, 0, 20], [0, 0, 100]])
    up = np.array([[0.1, 1.0, 99.9], [0.1, 1.0, 100.0], [0.1, 1.0, 1200.0]])
    np.testing.assert_array_equal(
        tf.open_upper(up, COLS), [[0.1, 1.0, 99.9], [0.1, 1.0, 1000.0], [0.1, 1.0, 1200.0]]
    )


def test_bad_transforms_are_refused():
    with pytest.raises(ConfigError, match="below half the sentinel"):
        ContractTransform(input_caps=(("y_d_F", 600.0),))
    with pytest.raises(ConfigError, match="below the sentinel"):
        ContractTransform(target_caps=(("d_F", 1000.0),))
    with pytest.raises(ConfigError, match="listed twice"):
        ContractTransform(input_caps=(("a", 1.0), ("a", 2.0)))
    with pytest.raises(ConfigError, match="unknown transform field"):
        ContractTransform.from_dict({"caps": []})
    est = make_estimator("cqr", "fast", epochs=1)
    with pytest.raises(ConfigError, match=r"not in \['y0'"):
        est.fit(
            np.ones((4, 2)),
            np.ones((4, 1)),
            rng=make_rng(0),
            transform=ContractTransform(input_caps=(("y_d_F", 100.0),)),
        )


def test_no_lead_value_no_longer_sets_the_input_scale(data):
    train, _, _ = data
    assert (train.Y[:, 2] == NO_LEAD_DISTANCE).mean() > 0.15
    raw = make_estimator("cqr", "fast", epochs=1).fit(
        train.Y, train.X, rng=make_rng(0), transform=ContractTransform.identity()
    )
    capped = make_estimator("cqr", "fast", epochs=1).fit(
        train.Y, train.X, rng=make_rng(0), y_names=Y_NAMES, x_names=COLS
    )
    assert raw.y_std[2] > 300.0  # the 1000 m rows dominate the scale
    assert capped.y_std[2] < 40.0  # capped at 100 m: the real distances set it
    # flag column: mean = share of rows with a lead seen
    seen = (train.Y[:, 2] < 500).mean()
    assert capped.y_mean[3] == pytest.approx(seen)
    assert capped.x_std[2] < raw.x_std[2]  # the true gap, capped at 100 m, too


def test_fit_and_predict_apply_the_same_transform(data):
    """Raw data through the built-in transform == pre-transformed data with no transform."""
    train, _cal, test = data
    tf = ContractTransform.auto(Y_NAMES, COLS)
    a = make_estimator("bnn", "fast", epochs=3).fit(
        train.Y, train.X, train.E, rng=make_rng(7), y_names=Y_NAMES, x_names=COLS
    )
    b = make_estimator("bnn", "fast", epochs=3).fit(
        tf.features(train.Y, Y_NAMES),
        tf.target(train.X, COLS),
        train.E,
        rng=make_rng(7),
        y_names=tf.feature_names(Y_NAMES),
        x_names=COLS,
        transform=ContractTransform.identity(),
    )
    np.testing.assert_array_equal(a._mu, b._mu)
    pa = a.predict_set(test.Y, calibrated=False)
    pb = b.predict_set(tf.features(test.Y, Y_NAMES), calibrated=False)
    np.testing.assert_array_equal(pa.samples, pb.samples)
    np.testing.assert_array_equal(pa.lower, pb.lower)
    np.testing.assert_array_equal(pa.upper, tf.open_upper(pb.upper, COLS))


def test_far_and_unseen_leads_are_covered_through_the_opened_face(data):
    train, cal, test = data
    est = make_estimator("cqr", "fast", epochs=30).fit(
        train.Y, train.X, rng=make_rng(1), y_names=Y_NAMES, x_names=COLS
    )
    est.conformalize(cal.Y, cal.X, confidence_level=0.9)
    pset = est.predict_set(test.Y)
    far = test.X[:, 2] > 100.0  # true gaps the capped target never saw
    assert far.sum() > 50
    inside = pset.contains(test.X)
    assert inside[far].mean() > 0.8
    assert np.all(pset.upper[far & inside, 2] == NO_LEAD_DISTANCE)
    rep = conformance(pset, test.X, transform=est.transform)
    assert rep.coverage > 0.8 and 0.1 < rep.open_share[2] < 0.9 and rep.open_share[0] == 0
    assert rep.mean_width_bounded[2] < 100.0 < rep.mean_width[2]


@settings(max_examples=200, deadline=None)
@given(
    st.floats(0.0, 150.0),
    st.floats(0.0, 150.0),
    st.floats(0.0, 999.0),
)
def test_capped_coverage_implies_true_coverage(lo, hi, t):
    """min(t, cap) in [lo, hi]  =>  t in [lo, opened hi], for every true value up to 1000 m."""
    tf = ContractTransform(target_caps=(("d_F", 100.0),))
    c = min(t, 100.0)
    opened = float(tf.open_upper(np.array([[hi]]), ("d_F",))[0, 0])
    if lo <= c <= hi:
        assert lo <= t <= opened


def test_transform_survives_the_file_and_old_files_read_as_identity(data, tmp_path):
    train, cal, test = data
    est = make_estimator("mc_dropout", "fast", epochs=2).fit(
        train.Y, train.X, rng=make_rng(0), y_names=Y_NAMES, x_names=COLS
    )
    est.conformalize(cal.Y, cal.X)
    save_contract(est, tmp_path / "c.pt")
    back = load_contract(tmp_path / "c.pt")
    assert back.transform == est.transform and back.feature_names == est.feature_names
    np.testing.assert_array_equal(back.predict_set(test.Y).upper, est.predict_set(test.Y).upper)
    # a schema-1 file: no transform in the metadata, y columns normalised as they are
    plain = make_estimator("mc_dropout", "fast", epochs=2).fit(
        train.Y, train.X, rng=make_rng(0), transform=ContractTransform.identity()
    )
    save_contract(plain, tmp_path / "p.pt")
    blob = torch.load(tmp_path / "p.pt", weights_only=True)
    meta = json.loads(blob["meta"])
    del meta["transform"]
    torch.save({**blob, "schema_version": 1, "meta": json.dumps(meta)}, tmp_path / "v1.pt")
    old = load_contract(tmp_path / "v1.pt")
    assert old.transform == ContractTransform.identity()
    np.testing.assert_array_equal(
        old.predict_set(test.Y, calibrated=False).lower,
        plain.predict_set(test.Y, calibrated=False).lower,
    )
    # a transform naming a column the contract does not have is refused on load
    blob = torch.load(tmp_path / "c.pt", weights_only=True)
    meta = json.loads(blob["meta"])
    meta["transform"]["input_caps"] = [["speed", 100.0]]
    torch.save({**blob, "meta": json.dumps(meta)}, tmp_path / "bad.pt")
    with pytest.raises(ConfigError, match="speed"):
        load_contract(tmp_path / "bad.pt")


def test_the_caps_vector_is_a_fresh_copy_each_time() -> None:
    """``target_caps_vector`` hands out a copy of the cached vector: writing into it changes
    neither the next call nor how sets are opened."""
    tf = ContractTransform(target_caps=(("d_F", 100.0),))
    v = tf.target_caps_vector(("theta", "d_F"))
    assert v.tolist() == [np.inf, 100.0]
    v[1] = 1.0
    assert tf.target_caps_vector(("theta", "d_F")).tolist() == [np.inf, 100.0]
    up = tf.open_upper(np.array([[0.1, 150.0], [0.2, 50.0]]), ("theta", "d_F"))
    assert up.tolist() == [[0.1, tf.sentinel], [0.2, 50.0]]
