"""``percorr train-perception`` and ``percorr perception-report``."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from percorr.cli import run_app
from percorr.experiment.perception_report import REPORT_COLUMNS
from percorr.perception import load_weights


def test_report_writes_csv_and_figures(tmp_path: Path) -> None:
    out = tmp_path / "rep"
    code = run_app(
        ["perception-report", "--out", str(out), "--frames", "24", "--weathers", "W6,TR03"]
    )
    assert code == 0
    with (out / "perception_accuracy.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["weather"] for r in rows] == ["W6", "TR03"]
    assert tuple(rows[0]) == REPORT_COLUMNS
    assert float(rows[0]["frames"]) == 24
    for name in ("accuracy_W6.png", "accuracy_TR03.png", "accuracy_summary.png", "frames.npz"):
        assert (out / name).stat().st_size > 0


def test_train_command_writes_loadable_weights(tmp_path: Path) -> None:
    target = tmp_path / "w.pt"
    args = ["train-perception", "--out", str(target), "--n-train", "16", "--n-val", "8"]
    assert run_app([*args, "--epochs", "1", "--batch-size", "8", "--seed", "2"]) == 0
    _, meta = load_weights(target)
    assert meta["seed"] == 2 and meta["n_train"] == 16


def test_bad_weights_path_is_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00" * 64)
    code = run_app(["perception-report", "--out", str(tmp_path), "--weights", str(bad)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "corrupt" in err[0]
