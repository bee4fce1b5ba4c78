"""Calibration on correlated data: groups (episodes) in the data set, group-wise splits, a
cluster bootstrap beside Clopper-Pearson, and a per-column scaling of the conformity score."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pyarrow.parquet as pq
import pytest

from percorr.cli import run_app
from percorr.contracts import (
    D_SPLIT,
    ContractTransform,
    PairDataset,
    box_score,
    clopper_pearson,
    closed_loop_coverage,
    cluster_bootstrap,
    conformal_quantile,
    conformance_rows,
    contract_card,
    fit_on_split,
    load_contract,
    load_dataset,
    make_estimator,
    on_policy_rounds,
    per_column_inflation,
    save_contract,
    split_dataset,
)
from percorr.contracts.conformal import column_scores
from percorr.contracts.fitting import uses_environment
from percorr.errors import ConfigError
from percorr.rng import make_rng


def episodes(n_ep: int, per: int, seed: int = 0, bias: float = 1.0) -> PairDataset:
    """Pairs along episodes: each episode has its own offset of y from x (correlated pairs)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, (n_ep * per, 3)) * [0.2, 1.5, 1.0] + [0, 0, 40.0]
    off = np.repeat(rng.normal(0.0, bias, (n_ep, 3)) * [0.02, 0.2, 2.0], per, axis=0)
    y = x + off + rng.normal(0.0, 1.0, x.shape) * [0.01, 0.05, 0.5]
    g = np.repeat(np.arange(n_ep) * 3 + 7, per)  # ids need not be 0..n-1
    return PairDataset(
        y,
        x,
        np.zeros((len(x), 0)),
        ("y_theta", "y_d_L", "y_d_F"),
        ("theta", "d_L", "d_F"),
        groups=g,
    )


# ---------------------------------------------------------------------------- groups in D
def test_groups_travel_with_the_pairs_and_through_parquet(tmp_path) -> None:
    ds = episodes(10, 20)
    assert ds.n_groups == 10 and ds.groups is not None and ds.groups.dtype == np.int64
    sub = ds.subset([0, 1, 25])
    np.testing.assert_array_equal(sub.groups, [7, 7, 10])
    np.testing.assert_array_equal(ds.select_state(["d_F"]).groups, ds.groups)
    ds.to_parquet(tmp_path / "D.parquet")
    back = load_dataset(tmp_path / "D.parquet")
    np.testing.assert_array_equal(back.groups, ds.groups)
    meta = json.loads(pq.read_schema(tmp_path / "D.parquet").metadata[b"percorr.dataset"])
    assert meta["groups"] == "episode"
    # a file without the metadata entry but with an integer episode column (percorr collect)
    plain = ds.with_groups(None)
    plain.to_parquet(tmp_path / "C.parquet", extra={"episode": ds.groups})
    np.testing.assert_array_equal(load_dataset(tmp_path / "C.parquet").groups, ds.groups)
    plain.to_parquet(tmp_path / "N.parquet")
    assert load_dataset(tmp_path / "N.parquet").groups is None
    with pytest.raises(ConfigError, match="groups must have shape"):
        ds.with_groups([1, 2])
    with pytest.raises(ConfigError, match="integers"):
        ds.with_groups(np.full(len(ds), 0.5))
    with pytest.raises(ConfigError, match="clashes"):
        ds.to_parquet(tmp_path / "X.parquet", extra={"episode": ds.groups})
    # the metadata names a column that is not there
    table = pq.read_table(tmp_path / "D.parquet")
    kept = table.select([c for c in table.column_names if c != "episode"])
    pq.write_table(kept.replace_schema_metadata(table.schema.metadata), tmp_path / "bad.parquet")
    with pytest.raises(ConfigError, match="groups column 'episode', which is missing"):
        load_dataset(tmp_path / "bad.parquet")


def test_a_data_set_without_environment_columns_and_bad_groups() -> None:
    y = np.arange(12.0).reshape(6, 2)
    ds = PairDataset(y, y + 1.0, None, ("y_a", "y_b"), ("a", "b"), groups=[0, 0, 1, 1, 2, 2])
    assert ds.E.shape == (6, 0) and ds.e_names == () and ds.n_groups == 3
    with pytest.raises(ConfigError, match=r"groups must have shape \(6,\)"):
        PairDataset(y, y, None, ("y_a", "y_b"), ("a", "b"), groups=[0, 1])
    with pytest.raises(ConfigError, match="groups must be integers"):
        PairDataset(y, y, None, ("y_a", "y_b"), ("a", "b"), groups=np.linspace(0, 1, 6))
    with pytest.raises(ConfigError, match="needs groups"):
        PairDataset(y, y, None, ("y_a", "y_b"), ("a", "b")).split(
            (0.5, 0.5), make_rng(0), by="groups"
        )


def test_concat_keeps_episodes_apart() -> None:
    a, b = episodes(3, 5, 0), episodes(2, 5, 1)
    both = a.concat(b)
    assert len(both) == 25 and both.n_groups == 5
    with pytest.raises(ConfigError, match="both have groups"):
        a.concat(b.with_groups(None))


def test_group_split_never_shares_an_episode() -> None:
    ds = episodes(40, 25)
    parts = ds.split((0.6, 0.2, 0.2), make_rng(0), by="groups")
    sets = [set(p.groups.tolist()) for p in parts]  # type: ignore[union-attr]
    assert all(not (sets[i] & sets[j]) for i in range(3) for j in range(i + 1, 3))
    assert sum(len(p) for p in parts) == len(ds)
    assert [len(p) for p in parts] == [600, 200, 200]  # equal episodes: exact fractions
    # the row-wise split shares almost every episode between the parts
    rows = ds.split((0.6, 0.2, 0.2), make_rng(0))
    shared = set(rows[0].groups.tolist()) & set(rows[2].groups.tolist())  # type: ignore[union-attr]
    assert len(shared) > 30
    with pytest.raises(ConfigError, match="too few for 3 parts"):
        episodes(2, 10).split((0.6, 0.2, 0.2), make_rng(0), by="groups")
    with pytest.raises(ConfigError, match="needs groups"):
        ds.with_groups(None).split((0.5, 0.5), make_rng(0), by="groups")
    parts4 = split_dataset(ds, D_SPLIT, 0, by="groups")
    assert parts4.by == "groups" and sum(parts4.group_counts().values()) == 40  # type: ignore[union-attr]


# ---------------------------------------------------------------------------- intervals
def test_cluster_bootstrap_is_wider_than_clopper_pearson_for_correlated_pairs() -> None:
    rng = np.random.default_rng(1)
    # 40 episodes of 50 pairs; an episode is covered or missed mostly as a whole
    ep_rate = rng.choice([0.98, 0.6], size=40, p=[0.8, 0.2])
    covered = np.concatenate([rng.random(50) < r for r in ep_rate])
    groups = np.repeat(np.arange(40), 50)
    k, n = int(covered.sum()), covered.size
    cp = clopper_pearson(k, n)
    cb = cluster_bootstrap(covered, groups)
    assert cb[0] <= k / n <= cb[1]
    assert (cb[1] - cb[0]) > 2.0 * (cp[1] - cp[0])
    assert cluster_bootstrap(covered, groups) == cb  # seeded
    # one pair per group: about as wide as Clopper-Pearson
    single = cluster_bootstrap(covered, np.arange(n))
    assert (single[1] - single[0]) == pytest.approx(cp[1] - cp[0], rel=0.25)
    with pytest.raises(ConfigError, match="at least 2 groups"):
        cluster_bootstrap(covered, np.zeros(n))


def test_conformance_rows_add_the_cluster_interval_only_when_asked() -> None:
    ds = episodes(30, 20)
    est = make_estimator("cqr", "fast", epochs=3)
    est.fit(ds.Y, ds.X, rng=make_rng(0), y_names=ds.y_names, x_names=ds.x_names)
    est.conformalize(ds.Y, ds.X)
    plain = conformance_rows(est, {"D": ds})
    assert plain[0].groups is None and "cluster_low" not in plain[0].as_dict()
    rows = conformance_rows(est, {"D": ds}, cluster=True)
    assert rows[0].groups == 30 and rows[0].cluster_low is not None
    assert rows[0].cluster_low <= rows[0].coverage <= rows[0].cluster_high  # type: ignore[operator]


# ---------------------------------------------------------------------------- per-column scaling
def test_per_column_inflation_keeps_joint_coverage_and_evens_out_the_columns() -> None:
    rng = np.random.default_rng(2)

    def scores(n: int) -> np.ndarray:
        # three columns on different footings: a tight one, a loose one, a heavy-tailed one
        return np.stack(
            [rng.normal(-1.0, 0.1, n), rng.normal(-3.0, 0.5, n), rng.standard_t(3, n) * 0.3],
            axis=1,
        )

    cal, test = scores(3000), scores(20000)
    q_shared = conformal_quantile(cal.max(axis=1), 0.9)
    shared = test <= q_shared
    rows = np.zeros(3000, dtype=bool)
    rows[rng.permutation(3000)[:1000]] = True
    q, record = per_column_inflation(cal, 0.9, rows)
    per = test <= q
    assert per.all(axis=1).mean() == pytest.approx(0.9, abs=0.02)
    assert shared.all(axis=1).mean() == pytest.approx(0.9, abs=0.02)
    # one shared inflation over-covers the tight columns to pay for the heavy-tailed one
    assert shared.mean(axis=0)[2] == pytest.approx(shared.all(axis=1).mean(), abs=1e-3)
    assert shared.mean(axis=0)[:2].min() > 0.999
    spread = per.mean(axis=0).max() - per.mean(axis=0).min()
    assert spread < 0.05 and per.mean(axis=0).min() > 0.93
    assert record["scale_rows"] == 1000 and record["calibration_rows"] == 2000
    with pytest.raises(ConfigError, match="scale rows"):
        per_column_inflation(cal, 0.9, np.zeros(3000, dtype=bool))


def test_per_column_calibration_of_an_estimator_saves_and_loads(tmp_path) -> None:
    ds = episodes(30, 20)
    est = make_estimator("cqr", "fast", epochs=3)
    est.fit(ds.Y, ds.X, rng=make_rng(0), y_names=ds.y_names, x_names=ds.x_names)
    # shared (the default) is the joint box score's quantile, as before
    est.conformalize(ds.Y, ds.X)
    pset = est.predict_set(ds.Y, calibrated=False)
    sd, mu = est.x_std, est.x_mean
    lo, hi = (pset.lower - mu) / sd, (pset.upper - mu) / sd
    tn = (ds.X - mu) / sd
    assert est.quantile == pytest.approx(
        conformal_quantile(box_score(lo, hi, tn, np.ones(3)), 0.9), rel=1e-9, abs=1e-12
    )
    assert est.column_quantiles is None
    save_contract(est, tmp_path / "shared.pt")
    blob_meta = load_contract(tmp_path / "shared.pt")
    assert blob_meta.column_quantiles is None
    # per column
    est.conformalize(ds.Y, ds.X, column_scale="per_column", rng=make_rng(3))
    q = est.column_quantiles
    assert q is not None and q.shape == (3,) and est.quantile == q.max()
    cal = est.predict_set(ds.Y)
    np.testing.assert_allclose(cal.lower, (lo - q) * sd + mu)
    assert cal.quantile == q.min()
    save_contract(est, tmp_path / "per.pt")
    back = load_contract(tmp_path / "per.pt")
    np.testing.assert_array_equal(back.column_quantiles, q)
    np.testing.assert_array_equal(back.predict_set(ds.Y).lower, cal.lower)
    assert back.column_scaling is not None and back.column_scaling["mode"] == "per_column"
    r = column_scores(lo, hi, tn)
    assert r.shape == (len(ds), 3)
    with pytest.raises(ConfigError, match="needs rng="):
        est.conformalize(ds.Y, ds.X, column_scale="per_column")
    with pytest.raises(ConfigError, match="'shared' or 'per_column'"):
        est.conformalize(ds.Y, ds.X, column_scale="columns")


# ---------------------------------------------------------------------------- fitting end to end
def test_fit_on_an_episode_split_reports_the_cluster_interval_in_the_card() -> None:
    ds = episodes(40, 25)
    parts = split_dataset(ds, D_SPLIT, 0, by="groups")
    fitted = fit_on_split(parts, "cqr", "fast", overrides={"epochs": 3}, column_scale="per_column")
    assert fitted.heldout_cluster_ci is not None
    card = contract_card(
        fitted,
        name="c",
        data_name="D.parquet",
        data_sha256="0" * 64,
        n_pairs=len(ds),
        command="x",
        system={"name": "mine", "lane_width": 4.0},
    )
    assert card["split"]["by"] == "groups" and sum(card["split"]["group_counts"].values()) == 40
    assert card["heldout"]["groups"] == parts.test.n_groups
    assert len(card["heldout"]["ci95_cluster_bootstrap"]) == 2
    assert card["system"]["lane_width"] == 4.0
    assert set(card["column_quantiles"]) == {"theta", "d_L", "d_F"}
    # a row-wise fit's card reads as it always did
    rows = fit_on_split(split_dataset(ds, D_SPLIT, 0), "cqr", "fast", overrides={"epochs": 3})
    card = contract_card(
        rows, name="c", data_name="D", data_sha256="0" * 64, n_pairs=len(ds), command="x"
    )
    assert "by" not in card["split"] and "system" not in card and "column_quantiles" not in card


def test_fit_ppc_splits_by_episode_when_d_has_them(tmp_path, capsys) -> None:
    ds = episodes(40, 25)
    ds.to_parquet(tmp_path / "D.parquet")
    args = ["fit-ppc", str(tmp_path / "D.parquet"), "--method", "cqr", "--preset", "fast"]
    args += ["--epochs", "3", "--split", "default", "--out", str(tmp_path / "c.pt")]
    assert run_app([*args, "--card", str(tmp_path / "c.json"), "--system", "acc"]) == 0
    out = capsys.readouterr()
    assert "splitting D by episode (40 episodes)" in out.err
    assert "test episodes [" in out.out
    card = json.loads((tmp_path / "c.json").read_text())
    assert card["split"]["by"] == "groups" and card["system"]["name"] == "acc"
    assert "--system acc" in card["command"]
    # rows, as the shipped contracts, on request
    rows = [*args[:-1], str(tmp_path / "r.pt"), "--card", str(tmp_path / "r.json")]
    assert run_app([*rows, "--split-by", "rows"]) == 0
    assert "by" not in json.loads((tmp_path / "r.json").read_text())["split"]
    assert "--split-by rows" in json.loads((tmp_path / "r.json").read_text())["command"]
    # conformance-report re-cuts the same held-out episodes from the card
    capsys.readouterr()
    rep = ["conformance-report", "--contract", str(tmp_path / "c.pt")]
    rep += ["--heldout", str(tmp_path / "D.parquet"), "--out", str(tmp_path / "rep")]
    assert run_app(rep) == 0
    printed = capsys.readouterr().out
    assert "cluster bootstrap over episodes" in printed and "episodes)" in printed
    body = json.loads((tmp_path / "c.json").read_text())
    first = (tmp_path / "rep.csv").read_text().splitlines()[1].split(",")
    assert float(first[4]) == pytest.approx(body["heldout"]["coverage"], abs=1e-6)
    assert run_app([*args, "--split-by", "sideways"]) == 2
    assert run_app([*args, "--column-scale", "wide"]) == 2


def test_conformance_command_reports_bounded_widths(tmp_path, capsys) -> None:
    """Was: the gap's mean width averaged the opened 1000 m faces (427.6 m)."""
    ds = episodes(20, 20)
    far = ds.X.copy()
    far[::3, 2] = 1000.0  # a third with no lead: y reports 1000 too
    y = ds.Y.copy()
    y[::3, 2] = 1000.0
    ds = PairDataset(y, far, ds.E, ds.y_names, ds.x_names, groups=ds.groups)
    est = make_estimator("cqr", "fast")
    est.fit(ds.Y, ds.X, rng=make_rng(0), y_names=ds.y_names, x_names=ds.x_names)
    est.conformalize(ds.Y, ds.X)
    save_contract(est, tmp_path / "c.pt")
    ds.to_parquet(tmp_path / "D.parquet")
    assert run_app(["conformance", str(tmp_path / "c.pt"), str(tmp_path / "D.parquet")]) == 0
    text = capsys.readouterr().out
    assert "over the sets not opened" in text and "opened to 'possibly out of view'" in text
    assert "cluster bootstrap" in text
    args = ["conformance", str(tmp_path / "c.pt"), str(tmp_path / "D.parquet"), "--json"]
    assert run_app(args) == 0
    body = json.loads(capsys.readouterr().out)
    assert body["mean_width_bounded"]["d_F"] < 100.0 < body["mean_width"]["d_F"]
    assert body["episodes"] == 20 and len(body["ci95_cluster_bootstrap"]) == 2


# ------------------------------------------------------------------- transform and warnings
def test_no_lead_for_any_column_name_and_a_warning_when_it_is_missing() -> None:
    tf = ContractTransform.no_lead("gap_seen", "gap", cap=80.0, sentinel=500.0)
    assert tf.input_caps == (("gap_seen", 80.0),) and tf.target_caps == (("gap", 80.0),)
    assert ContractTransform.no_lead("y_d_F", "d_F") == ContractTransform.auto(("y_d_F",), ("d_F",))
    rng = np.random.default_rng(0)
    gap = rng.uniform(5.0, 80.0, 300)
    y = np.stack([rng.normal(size=300), np.where(rng.random(300) < 0.1, 500.0, gap)], axis=1)
    x = np.stack([rng.normal(size=300), gap], axis=1)
    ident = ContractTransform.identity()
    assert ident.unhandled_sentinels(y, ("a", "gap_seen"), x, ("b", "gap")) == ["gap_seen"]
    assert tf.unhandled_sentinels(y, ("a", "gap_seen"), x, ("b", "gap")) == []
    est = make_estimator("cqr", "fast", epochs=1)
    with pytest.warns(UserWarning, match=r"\['gap_seen'\].*ContractTransform.no_lead"):
        est.fit(y, x, rng=make_rng(0), y_names=("a", "gap_seen"), x_names=("b", "gap"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        est.fit(
            y, x, rng=make_rng(0), y_names=("a", "gap_seen"), x_names=("b", "gap"), transform=tf
        )


def test_estimators_say_when_e_or_keep_best_do_nothing() -> None:
    ds = episodes(10, 20)
    e = np.random.default_rng(0).random((len(ds), 2))
    cqr = make_estimator("cqr", "default", epochs=1)
    with pytest.warns(UserWarning, match="does not use the environment columns E"):
        cqr.fit(ds.Y, ds.X, e, rng=make_rng(0), validation=(ds.Y, ds.X, e))
    with pytest.warns(UserWarning, match="no validation= pairs"):
        cqr.fit(ds.Y, ds.X, rng=make_rng(0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cqr.fit(ds.Y, ds.X, rng=make_rng(0), validation=(ds.Y, ds.X, None))


def test_fits_of_whole_data_sets_record_that_e_is_unused_instead_of_warning(
    tmp_path, capsys
) -> None:
    ds = episodes(20, 20)
    e = np.random.default_rng(1).random((len(ds), 2))
    ds = PairDataset(ds.Y, ds.X, e, ds.y_names, ds.x_names, ("fog", "rain"), groups=ds.groups)
    parts = split_dataset(ds, D_SPLIT, 0, by="groups")
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        cqr = fit_on_split(parts, "cqr", "default", overrides={"epochs": 2})
    card = contract_card(cqr, name="c", data_name="D", data_sha256="0", n_pairs=len(ds), command="")
    assert card["e"] == ["fog", "rain"] and card["uses_environment"] is False
    bnn = fit_on_split(parts, "bnn", "fast", overrides={"epochs": 2, "predict_env": True})
    assert uses_environment(bnn.estimator) and not uses_environment(cqr.estimator)
    # percorr fit-ppc without a split: one line on stderr for each fact, no warning
    ds.to_parquet(tmp_path / "D.parquet")
    args = ["fit-ppc", str(tmp_path / "D.parquet"), "--method", "cqr", "--epochs", "2"]
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        assert run_app([*args, "--out", str(tmp_path / "c.pt")]) == 0
    err = capsys.readouterr().err
    assert "e=['fog', 'rain'] not used: the set depends on y alone" in err
    assert "keep_best keeps the last epoch" in err


# ---------------------------------------------------------------------------- on-policy rounds
def test_on_policy_rounds_measure_each_contract_on_its_own_loop() -> None:
    initial = episodes(20, 20, seed=0, bias=0.3)
    seen: list[int] = []

    def fit(data: PairDataset, r: int):
        seen.append(len(data))
        est = make_estimator("cqr", "fast", epochs=3)
        est.fit(data.Y, data.X, rng=make_rng(r), y_names=data.y_names, x_names=data.x_names)
        return est.conformalize(data.Y, data.X)

    def deploy(contract, r: int) -> PairDataset:
        # the deployed loop visits other states: larger per-episode offsets
        return episodes(10, 20, seed=100 + r, bias=2.0)

    final, records = on_policy_rounds(initial, fit, deploy, 2)
    assert [r.round for r in records] == [1, 2, 3]
    assert seen == [400, 600, 800]  # each round's pairs join the data before the next fit
    assert records[-1].data_pairs is None and records[0].data_pairs == 600
    for rec in records:
        assert rec.pairs == 200 and rec.episodes == 10
        c = rec.closed_loop
        assert c.groups == 10 and c.cluster_low is not None
        assert c.ci_low <= c.coverage <= c.ci_high
    again = closed_loop_coverage(final, deploy(final, 3))
    assert again.as_dict() == records[-1].closed_loop.as_dict()
    with pytest.raises(ConfigError, match="rounds must be >= 0"):
        on_policy_rounds(initial, fit, deploy, -1)
