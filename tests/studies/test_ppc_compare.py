"""Smoke test of the contract comparison pipeline (tiny budgets; the real run is benchmarks/)."""

from __future__ import annotations

import csv
from pathlib import Path

from percorr.studies.ppc_compare import run_comparison


def test_quick_comparison_writes_all_tables(tmp_path: Path) -> None:
    tables = run_comparison(tmp_path, n=600, seed=0, quick=True, torchbnn=False, log=lambda _: None)
    assert set(tables) == {"comparison", "torchbnn", "theorem1"}
    rows = list(csv.DictReader((tmp_path / "ppc_comparison.csv").open()))
    names = {r["estimator"] for r in rows}
    assert {"bnn (paper)", "mc_dropout", "ensemble", "cqr"} <= names
    assert {r["calibrated"] for r in rows} == {"True", "False"}
    for r in rows:
        assert 0.0 <= float(r["coverage"]) <= 1.0
        assert float(r["ci_low"]) <= float(r["coverage"]) <= float(r["ci_high"])
    assert (tmp_path / "ppc_comparison.md").read_text().startswith("#")
    assert (tmp_path / "ppc_theorem1.csv").exists()
