"""The contracts shipped as package data: they load, match their cards, and fail clearly."""

import hashlib

import numpy as np
import pytest

from percorr.contracts import (
    SHIPPED_CONTRACTS,
    ContractTransform,
    io,
    load_contract_card,
    load_default_contract,
    shipped_contract_path,
)
from percorr.errors import ConfigError
from percorr.perception.learned import CONFIDENCE_COLUMNS
from percorr.types import NO_LEAD_DISTANCE

# the confidence columns of a clear frame (W6, T1, the lead 30 m ahead seen now)
CLEAR_FRAME = (5.1, 40.0, 1.0, 0.02, 1.0, 123.0, 44.0, 2.3, 0.0, 30.0)


@pytest.mark.parametrize("name", SHIPPED_CONTRACTS)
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


def test_default_is_not_the_paper_bnn():
    assert load_contract_card("default")["preset"] == "default"
    paper = load_contract_card("paper_bnn")
    assert (paper["method"], paper["preset"], paper["config"]["epochs"]) == ("bnn", "paper", 3000)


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
