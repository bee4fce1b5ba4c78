import hashlib
import json

import numpy as np
import pytest

from percorr.cli import run_app
from percorr.contracts import D_SPLIT, ContractSplit, load_contract, split_dataset
from percorr.errors import ConfigError
from percorr.rng import make_rng
from percorr.studies.synthetic import make_synthetic_dataset


def test_documented_split_of_d():
    ds = make_synthetic_dataset(5000, make_rng(0))
    parts = split_dataset(ds, D_SPLIT, seed=0)
    assert parts.counts() == {"train": 3000, "val": 750, "cal": 750, "test": 500}
    assert len(parts.train) / (len(parts.train) + len(parts.val)) == 0.8  # the paper's 80/20
    rows = [tuple(r) for p in (parts.train, parts.val, parts.cal, parts.test) for r in p.Y]
    assert len(set(rows)) == 5000  # disjoint, and together all of D
    again = split_dataset(ds, D_SPLIT, seed=0)
    np.testing.assert_array_equal(again.test.Y, parts.test.Y)
    assert not np.array_equal(split_dataset(ds, D_SPLIT, seed=1).test.Y, parts.test.Y)


def test_split_parsing():
    assert ContractSplit.parse("test=0.1,cal=0.15,val=0.15") == D_SPLIT
    assert ContractSplit.parse("test=0.2") == ContractSplit(test=0.2)
    assert ContractSplit.parse("test=0.2").train == pytest.approx(0.5)
    for bad, msg in (("test=0.5,cal=0.3,val=0.2", "leave pairs"), ("foo=1", "bad split item")):
        with pytest.raises(ConfigError, match=msg):
            ContractSplit.parse(bad)
    with pytest.raises(ConfigError, match="in \\(0, 1\\)"):
        ContractSplit(cal=0.0)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("fit")
    make_synthetic_dataset(800, make_rng(0), no_lead_share=0.1).to_parquet(d / "D.parquet")
    make_synthetic_dataset(300, make_rng(9), no_lead_share=0.1).to_parquet(d / "test_W1.parquet")
    make_synthetic_dataset(300, make_rng(8), no_lead_share=0.1).to_parquet(d / "test_W2.parquet")
    return d


def _fit(files, out, card):
    return run_app(
        [
            "fit-ppc",
            str(files / "D.parquet"),
            "--method",
            "cqr",
            "--preset",
            "fast",
            "--epochs",
            "4",
            "--state",
            "theta,d_L,d_F",
            "--split",
            "default",
            "--out",
            str(out),
            "--card",
            str(card),
        ]
    )


def test_fit_with_split_writes_a_matching_card_and_rebuilds_bit_for_bit(files, capsys):
    out, card = files / "c.pt", files / "c.json"
    assert _fit(files, out, card) == 0
    text = capsys.readouterr().out
    assert "held-out test: coverage" in text
    body = json.loads(card.read_text())
    digest = hashlib.sha256((files / "D.parquet").read_bytes()).hexdigest()
    assert body["data_sha256"] == digest and body["n_pairs"] == 800
    assert body["file_sha256"] == hashlib.sha256(out.read_bytes()).hexdigest()
    assert body["split"]["counts"] == {"train": 480, "val": 120, "cal": 120, "test": 80}
    assert body["split"]["order"] == ["test", "cal", "train", "val"]
    assert body["method"] == "cqr" and body["confidence_level"] == 0.9 and body["seed"] == 0
    h = body["heldout"]
    assert h["n"] == 80 and h["ci95"][0] <= h["coverage"] <= h["ci95"][1]
    assert set(h["per_dim_coverage"]) == {"theta", "d_L", "d_F"}
    assert body["command"].startswith("percorr fit-ppc D.parquet --method cqr --preset fast")
    assert "--split default" in body["command"] and "--card" in body["command"]
    est = load_contract(out)
    assert est.transform.to_dict() == body["transform"] and est.quantile == body["quantile"]
    # the same command again gives the same file, byte for byte (torch names the archive's
    # entries after the file, so the same name in another folder)
    (files / "again").mkdir()
    assert _fit(files, files / "again" / "c.pt", files / "again" / "c.json") == 0
    assert (files / "again" / "c.pt").read_bytes() == out.read_bytes()


def test_conformance_report_command(files, capsys, tmp_path):
    out, card = files / "r.pt", files / "r.json"
    assert _fit(files, out, card) == 0
    capsys.readouterr()
    code = run_app(
        [
            "conformance-report",
            "--contract",
            str(out),
            "--heldout",
            str(files / "D.parquet"),
            "--data",
            str(files / "test_W1.parquet"),
            str(files / "test_W2.parquet"),
            "--out",
            str(tmp_path / "rep"),
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "| D (held-out test) | 80 |" in printed and "| W1 | 300 |" in printed
    assert "| W2 | 300 |" in printed
    rows = (tmp_path / "rep.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 * 4
    # the card's held-out numbers are what the report measures on the same pairs
    body = json.loads(card.read_text())
    first = rows[1].split(",")
    assert float(first[4]) == pytest.approx(body["heldout"]["coverage"], abs=1e-6)
    # another D than the card's is refused: its "held-out" pairs would not be held out
    assert (
        run_app(
            [
                "conformance-report",
                "--contract",
                str(out),
                "--heldout",
                str(files / "test_W1.parquet"),
            ]
        )
        == 2
    )
    assert "not the D this contract was fitted on" in capsys.readouterr().err
    assert (
        run_app(["fit-ppc", str(files / "D.parquet"), "--out", str(out), "--card", "x.json"]) == 2
    )
    assert "--card needs --split" in capsys.readouterr().err
