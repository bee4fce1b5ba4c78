"""The comparison on D and the rule that picks the shipped default (tiny budgets)."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from percorr.rng import make_rng
from percorr.studies.ppc_acc import choose_default, run_acc_comparison
from percorr.studies.synthetic import make_synthetic_dataset


def _row(name: str, cov: float, hi: float, size: float, calibrated: bool = True) -> dict:
    return {
        "estimator": name,
        "calibrated": calibrated,
        "coverage": cov,
        "ci_high": hi,
        "size_std": size,
    }


def test_rule_takes_the_smallest_set_not_significantly_below_the_level():
    rows = [
        _row("a", 0.93, 0.95, 2.0),
        _row("b", 0.90, 0.93, 1.5),
        _row("c", 0.89, 0.91, 1.2),  # below 0.9, but its interval contains it
        _row("e", 0.86, 0.89, 0.9),  # significantly below: out, however small
        _row("d", 0.99, 1.0, 0.1, calibrated=False),  # raw rows never count
    ]
    assert choose_default(rows, 0.9)["estimator"] == "c"
    assert choose_default(rows[:2], 0.9)["estimator"] == "b"
    with pytest.raises(ValueError, match="no calibrated contract"):
        choose_default([_row("b", 0.5, 0.6, 1.0)], 0.9)


def test_quick_comparison_on_a_data_file(tmp_path: Path) -> None:
    data = tmp_path / "D.parquet"
    make_synthetic_dataset(700, make_rng(0), no_lead_share=0.1).to_parquet(data)
    plan = (("bnn (paper)", "bnn", "paper"), ("cqr", "cqr", "fast"))
    rows, choice = run_acc_comparison(
        data, tmp_path, plan=plan, overrides={"epochs": 2}, log=lambda _: None
    )
    assert [(r["estimator"], r["calibrated"]) for r in rows] == [
        ("bnn (paper)", False),
        ("bnn (paper)", True),
        ("cqr", False),
        ("cqr", True),
    ]
    assert all(r["n_test"] == 70 for r in rows)
    assert rows[0]["dead_last_layer"].endswith("/16") and rows[2]["dead_last_layer"] == "-"
    assert choice["calibrated"] and choice in rows
    lines = list(csv.DictReader((tmp_path / "ppc_acc_comparison.csv").open()))
    assert len(lines) == 4 and "width_d_F_m" in lines[0]
    md = (tmp_path / "ppc_acc_comparison.md").read_text()
    assert "Shipped default" in md and "test 70 / calibration 105" in md
