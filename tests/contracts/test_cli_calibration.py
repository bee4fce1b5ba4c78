"""fit-ppc's input and calibration options: --inputs, --score, --groups, --cluster-level."""

from __future__ import annotations

import json

import numpy as np
import pytest

from percorr.cli import run_app
from percorr.contracts import load_contract
from percorr.rng import make_rng
from percorr.studies.synthetic import make_synthetic_dataset


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("cal")
    ds = make_synthetic_dataset(2000, make_rng(0))
    ds.with_groups(np.arange(len(ds)) // 20).to_parquet(d / "D.parquet")  # 100 episodes
    return d


def _fit(data, *extra: str) -> int:
    args = ["fit-ppc", str(data / "D.parquet"), "--method", "cqr", "--preset", "fast"]
    args += ["--epochs", "3", "--state", "theta,d_L,d_F", "--split", "default", *extra]
    return run_app(args)


def test_inputs_score_and_episode_level_calibration_reach_the_file_and_card(data, capsys):
    out, card = data / "c.pt", data / "c.json"
    extra = ["--inputs", "y_theta,y_d_L", "--column-scale", "per-column"]
    extra += ["--score", "normalized", "--cluster-level", "0.8"]
    assert _fit(data, *extra, "--out", str(out), "--card", str(card)) == 0
    est = load_contract(out)
    assert est.y_names == ("y_theta", "y_d_L")
    cal = est.calibration
    assert cal is not None and cal.score == "normalized" and cal.cluster_level == 0.8
    body = json.loads(card.read_text())
    assert body["calibration"]["cluster_level"] == 0.8 and body["y"] == ["y_theta", "y_d_L"]
    cmd = body["command"]
    assert "--inputs y_theta,y_d_L" in cmd and "--cluster-level 0.8" in cmd
    assert "--score normalized" in cmd
    capsys.readouterr()


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--inputs", "y_nope"], "--inputs: D has no y columns ['y_nope']"),
        (["--score", "ratio"], "--score must be additive or normalized"),
        (["--groups", "0"], "--groups must be >= 1"),
        (["--cluster-level", "1.5"], "--cluster-level must be in [0, 1)"),
        (["--groups", "3"], "need --column-scale per-column"),
    ],
)
def test_bad_calibration_options_are_one_line_errors(data, capsys, extra, needle) -> None:
    code = _fit(data, *extra, "--out", str(data / "bad.pt"))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and needle in err[0]
