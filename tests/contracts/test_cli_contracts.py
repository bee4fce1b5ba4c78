import json

import pytest

from percorr.cli import run_app
from percorr.contracts import load_contract
from percorr.rng import make_rng
from percorr.studies.synthetic import make_synthetic_dataset


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    make_synthetic_dataset(600, make_rng(0)).to_parquet(d / "train.parquet")
    make_synthetic_dataset(400, make_rng(1)).to_parquet(d / "test.parquet")
    return d


def test_fit_then_conformance(files, capsys):
    out = files / "c.pt"
    code = run_app(
        [
            "fit-ppc",
            str(files / "train.parquet"),
            "--method",
            "bnn",
            "--preset",
            "fast",
            "--epochs",
            "3",
            "--state",
            "theta,d_L,d_F",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    assert "calibrated on 120 pairs" in capsys.readouterr().out
    est = load_contract(out)
    assert est.x_names == ("theta", "d_L", "d_F") and est.confidence_level == 0.9
    assert est.e_names == ("fog_density", "precipitation", "sun_altitude_angle")
    assert run_app(["conformance", str(out), str(files / "test.parquet"), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["n"] == 400 and 0 <= rep["ci_low"] <= rep["coverage"] <= rep["ci_high"] <= 1
    assert set(rep["per_dim_coverage"]) == {"theta", "d_L", "d_F"}
    assert run_app(["conformance", str(out), str(files / "test.parquet")]) == 0
    text = capsys.readouterr().out
    assert "coverage" in text and "mean size" in text and "d_F" in text


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("error: ")
    return err[0]


def test_errors_are_one_line_with_exit_code_2(files, capsys):
    args = ["fit-ppc", str(files / "train.parquet"), "--out", str(files / "x.pt")]
    assert run_app([*args, "--method", "gp"]) == 2
    assert _one_line_error(capsys).startswith("error: unknown method 'gp'")
    assert run_app([*args, "--state", "speed"]) == 2
    assert "unknown state column" in _one_line_error(capsys)
    assert run_app(["conformance", str(files / "nope.pt"), str(files / "test.parquet")]) == 2
    assert "contract file not found" in _one_line_error(capsys)
    garbage = files / "garbage.pt"
    garbage.write_bytes(b"\x00" * 64)
    assert run_app(["conformance", str(garbage), str(files / "test.parquet")]) == 2
    assert "not a readable contract file" in _one_line_error(capsys)
    raw = files / "raw.pt"
    assert (
        run_app(
            [
                *args[:2],
                "--out",
                str(raw),
                "--method",
                "cqr",
                "--preset",
                "fast",
                "--epochs",
                "1",
                "--cal-fraction",
                "0",
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert run_app(["conformance", str(raw), str(files / "test.parquet")]) == 2
    assert "not calibrated" in _one_line_error(capsys)
    assert run_app(["conformance", str(raw), str(files / "test.parquet"), "--raw"]) == 0


def test_bench_group_reports_the_latency_keys():
    from percorr.bench import contracts as bench_contracts

    res = bench_contracts.run(True)
    for key in (
        "correction_latency_p50_ms",
        "correction_latency_p99_ms",
        "correction_latency_peer_p50_ms",
        "correction_latency_peer_p99_ms",
        "correction_latency_peer_ratio",
    ):
        assert res[key] > 0
    assert res["correction_latency_p99_ms"] >= res["correction_latency_p50_ms"]
    assert res["correction_latency_peer_ratio"] == pytest.approx(
        res["correction_latency_peer_p50_ms"] / res["correction_latency_p50_ms"], rel=0.01
    )
