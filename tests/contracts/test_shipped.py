"""The contracts shipped as package data: they load, match their cards, and fail clearly."""

import hashlib

import numpy as np
import pytest

from percorr.contracts import (
    SHIPPED_CONTRACTS,
    ContractTransform,
    PairDataset,
    io,
    load_contract_card,
    load_default_contract,
    shipped_contract_path,
)
from percorr.contracts.shipped import SHIPPED_FILES, is_default_contract, shipped_name
from percorr.errors import ConfigError
from percorr.perception.learned import CONFIDENCE_COLUMNS
from percorr.types import NO_LEAD_DISTANCE

# the confidence columns of a clear frame (W6, T1, the lead 30 m ahead seen now)
CLEAR_FRAME = (5.1, 40.0, 1.0, 0.02, 1.0, 123.0, 44.0, 2.3, 0.0, 30.0)


@pytest.mark.parametrize("name", SHIPPED_FILES)
def test_shipped_contract_loads_and_matches_its_card(name):
    path = shipped_contract_path(name)
    est = load_default_contract(name)
    card = load_contract_card(name)
    assert card["name"] == name
    assert card["file_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert card["method"] == est.kind and card["config"] == est.config_dict()
    assert card["confidence_level"] == est.confidence_level == 0.9
    assert card["quantile"] == est.quantile
    assert card["state"] == ["theta", "d_L", "d_F"] == list(est.x_names)
    assert card["y"] == list(est.y_names) and card["y"][:3] == ["y_theta", "y_d_L", "y_d_F"]
    assert set(card["y"][3:]) <= set(CONFIDENCE_COLUMNS)
    assert ContractTransform.from_dict(card["transform"]) == est.transform
    assert est.transform == ContractTransform.auto(est.y_names, est.x_names)
    assert len(card["data_sha256"]) == 64 and card["n_pairs"] == sum(
        card["split"]["counts"].values()
    )
    assert card["split"]["counts"]["test"] == card["heldout"]["n"]
    h = card["heldout"]
    assert h["ci95"][0] <= h["coverage"] <= h["ci95"][1]
    assert card["command"].startswith(f"percorr fit-ppc {card['data']} ")
    assert f"--out src/percorr/data/contracts/{name}.pt" in card["command"]
    assert path.stat().st_size < 400_000  # small package data
    # it predicts sets for raw observations, the no-lead encoding included
    y = np.array([[0.0, 0.1, 25.0], [0.02, -0.4, NO_LEAD_DISTANCE]])
    if len(est.y_names) > 3:  # h's confidence columns, at a clear frame's values
        clear = dict(zip(CONFIDENCE_COLUMNS, CLEAR_FRAME, strict=True))
        c = np.array([[clear[n] for n in est.y_names[3:]]] * 2)
        y = np.hstack([y, c])
    pset = est.predict_set(y)
    assert pset.samples.shape == (2, 100, 3) and np.all(pset.lower <= pset.upper)


def test_default_reads_confidence_and_the_y_only_contracts_keep_their_names():
    """The default is the CQR chosen by benchmarks/selection_rule.md (y and h's ten confidence
    columns, calibrated over episodes, 20,000 pairs); the BNN that was the default before is
    ``bnn``; ``confidence`` names the default too."""
    card = load_contract_card("default")
    assert (card["method"], card["n_pairs"]) == ("cqr", 20_000)
    assert card["y"][3:] == list(CONFIDENCE_COLUMNS)
    assert card["calibration"]["cluster_level"] == 0.8
    assert load_contract_card("confidence") == card
    assert shipped_contract_path("confidence") == shipped_contract_path("default")
    bnn = load_contract_card("bnn")
    assert (bnn["method"], bnn["preset"], bnn["y"]) == ("bnn", "default", card["y"][:3])
    paper = load_contract_card("paper_bnn")
    assert (paper["method"], paper["preset"], paper["config"]["epochs"]) == ("bnn", "paper", 3000)
    assert set(SHIPPED_CONTRACTS) == {*SHIPPED_FILES, "confidence"}
    assert [shipped_name(n) for n in SHIPPED_CONTRACTS] == [*SHIPPED_FILES, "default"]
    assert [is_default_contract(n) for n in (None, "default", "confidence", "bnn", "x.pt")] == [
        True,
        True,
        True,
        False,
        False,
    ]


def test_a_contract_reads_its_own_columns_of_a_data_set_that_logs_more():
    """A y-only contract on a data set with h's confidence columns reads y; the default on a
    data set without them fails and says how to collect them."""
    rng = np.random.default_rng(0)
    names = ("y_theta", "y_d_L", "y_d_F", *CONFIDENCE_COLUMNS)
    full = PairDataset(
        rng.normal(size=(6, 13)),
        rng.normal(size=(6, 3)),
        np.zeros((6, 0)),
        names,
        ("theta", "d_L", "d_F"),
        (),
    )
    view = full.contract_view(load_default_contract("bnn").y_names)
    assert view.y_names == names[:3] and np.array_equal(view.Y, full.Y[:, :3])
    assert full.contract_view(names) is full
    assert full.observation_only().y_names == names[:3]
    with pytest.raises(ConfigError, match=r"lacks the contract's y columns.*--no-confidence"):
        view.contract_view(load_default_contract("default").y_names)


def test_missing_corrupt_and_unknown_shipped_contracts(tmp_path, monkeypatch):
    with pytest.raises(ConfigError, match="unknown shipped contract 'nope'"):
        load_default_contract("nope")
    fake = tmp_path / "default.pt"
    monkeypatch.setattr(io, "shipped_contract_path", lambda name="default": fake)
    with pytest.raises(ConfigError, match="is missing"):
        load_default_contract("default")
    fake.write_bytes(b"not a zip")
    with pytest.raises(ConfigError, match="not a readable contract file"):
        load_default_contract("default")
    real = shipped_contract_path("default")
    fake.write_bytes(real.read_bytes())
    with pytest.raises(ConfigError, match="card of the shipped contract"):
        load_default_contract("default")  # no card beside it
    (tmp_path / "default.json").write_text('{"method": "cqr"}')
    with pytest.raises(ConfigError, match="card lacks"):
        load_default_contract("default")
