"""Tables I-II and the summary from evaluation rows."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest

from percorr.errors import ConfigError
from percorr.experiment.evaluate import ScenarioResult, read_results, write_results_csv
from percorr.experiment.tables import compare, summary, table1, table2, write_table


def _row(
    name: str, observer: str, ok: bool, ttf: float = 30.0, seed: int = 0, **kw: float
) -> ScenarioResult:
    track, weather, ctrl = name.split("-")
    return ScenarioResult(
        scenario=name,
        track=track,
        weather=weather,
        controller=ctrl,
        observer=observer,
        seed=seed,
        safe=ok,
        finished=ok,
        violation="none" if ok else "lane_departure",
        time_to_finish=ttf if ok else math.nan,
        min_gap=20.0,
        max_abs_d_L=0.3 if ok else 1.8,
        end_time=ttf if ok else 4.0,
        no_lead_rate=0.0,
        steps=100,
        **kw,
    )


NAMES = ["T1-W1-C1", "T1-W1-C2", "T2-W1-C1", "T2-W1-C2", "T1-W6-C1", "T1-W6-C2"]


def _runs() -> tuple[list[ScenarioResult], list[ScenarioResult], list[ScenarioResult]]:
    perfect = [_row(n, "perfect", True, 30.0) for n in NAMES]
    learned = [_row(n, "learned", "W6" in n) for n in NAMES]
    corrected = [
        _row("T1-W1-C1", "corrected", True, 31.5, set_coverage=1.0),  # recovered, +5 %
        _row("T1-W1-C2", "corrected", False, first_set_miss=2.5, set_coverage=0.6),
        _row("T2-W1-C1", "corrected", True, 30.3, set_coverage=0.95),  # recovered, +1 %
        _row("T2-W1-C2", "corrected", False, set_coverage=1.0),  # failed inside its sets
        _row("T1-W6-C1", "corrected", True, 30.0),
        _row("T1-W6-C2", "corrected", False, first_set_miss=1.0),  # a regression
    ]
    return perfect, learned, corrected


def test_table1_marks_each_run() -> None:
    header, body = table1(compare(*_runs()))
    assert header == ["weather", "controller", "T1 h", "T1 M^-1", "T2 h", "T2 M^-1"]
    assert body[0] == ["W1", "C1", "✗", "✓", "✗", "✓"]
    assert body[1] == ["W1", "C2", "✗", "✗", "✗", "✗"]
    assert body[2] == ["W6", "C1", "✓", "✓", "-", "-"]


def test_table2_percent_increase_and_failures() -> None:
    _, body = table2(compare(*_runs()))
    assert body[0] == ["W1", "C1", "+5.0%", "+1.0%"]
    assert body[1] == ["W1", "C2", "✗", "✗"]
    assert body[3] == ["W6", "C2", "✗", "-"]


def test_summary_counts_recoveries_regressions_and_non_conformance() -> None:
    s = summary(compare(*_runs()), conformance={"coverage": 0.9})
    assert s["unsafe_with_h"] == 4
    assert s["recovered"] == 2 and s["recovered_share"] == pytest.approx(0.5)
    assert s["regressions"] == 1 and s["regression_scenarios"] == ["T1-W6-C2"]
    assert s["mean_time_increase_pct"] == pytest.approx(3.0)
    unrec = {u["scenario"]: u for u in s["unrecovered"]}
    assert set(unrec) == {"T1-W1-C2", "T2-W1-C2"}
    assert unrec["T1-W1-C2"]["miss_before_violation_s"] == pytest.approx(1.5)
    assert math.isnan(unrec["T2-W1-C2"]["first_set_miss"])
    assert s["unrecovered_with_set_miss_before_violation"] == 1
    assert s["conformance"] == {"coverage": 0.9}
    assert s["paper"]["recovered"] == 33


def test_runs_must_cover_the_same_scenarios() -> None:
    perfect, learned, corrected = _runs()
    with pytest.raises(ConfigError, match="same scenarios"):
        compare(perfect, learned, corrected[:-1])


def test_tables_rebuild_from_saved_results(tmp_path: Path) -> None:
    perfect, learned, corrected = _runs()
    paths = [
        write_results_csv(rows, tmp_path / f"{k}.csv")
        for k, rows in (("p", perfect), ("l", learned), ("c", corrected))
    ]
    again = compare(*(read_results(p) for p in paths))
    assert table1(again) == table1(compare(perfect, learned, corrected))
    assert replace(again[0].corrected, set_coverage=1.0) == again[0].corrected
    md, csv_path = write_table(*table2(again), tmp_path / "tables" / "table2")
    assert md.read_text(encoding="utf-8").startswith("| weather | controller | T1 | T2 |")
    assert csv_path.read_text(encoding="utf-8").splitlines()[1] == "W1,C1,+5.0%,+1.0%"
