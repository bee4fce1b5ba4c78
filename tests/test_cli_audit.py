"""``percorr audit-risk``, ``theorem1-lane`` and ``evaluate-correctors``: errors and outputs."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from percorr.cli._app import run_app


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["audit-risk", "--pairs", "0"], "--pairs"),
        (["audit-risk", "--controllers", "C1,C9"], "unknown controller"),
        (["theorem1-lane", "--runs", "3"], "--runs"),
        (["evaluate-correctors", "--correctors", "paper,best"], "unknown corrector"),
        (["evaluate-correctors", "--grid", "moon"], "--grid"),
    ],
)
def test_user_errors_are_one_line_and_exit_2(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code = run_app([*argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1, err
    assert err[0].startswith("error: ") and needle in err[0]


def test_theorem1_lane_writes_the_table(tmp_path: Path) -> None:
    stem = tmp_path / "lane"
    assert run_app(["theorem1-lane", "--runs", "14", "--steps", "5", "--out", str(stem)]) == 0
    rows = list(csv.DictReader(stem.with_suffix(".csv").open()))
    assert {r["choice"] for r in rows} >= {"h alone", "robust"}
    assert "Theorem 1 on lane keeping" in stem.with_suffix(".md").read_text()


def test_audit_risk_writes_csv_and_markdown(tmp_path: Path) -> None:
    out = tmp_path / "audit"
    code = run_app(["audit-risk", "--pairs", "20", "--controllers", "C3", "--out", str(out)])
    assert code == 0
    rows = list(csv.DictReader((out / "audit.csv").open()))
    assert len(rows) == 3 * 4  # three kinds of pairs, four choices
    assert (out / "audit.md").read_text().startswith("| pairs |")
