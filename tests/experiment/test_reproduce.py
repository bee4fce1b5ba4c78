"""The stage scheduling of ``percorr reproduce`` (the stages themselves have their own tests)."""

from __future__ import annotations

import itertools
import math

import pytest

from percorr.errors import ConfigError
from percorr.experiment.reproduce import _SideStages


@pytest.mark.parametrize("jobs", [1, 2])
def test_side_stages_return_results_and_lines_in_submission_order(jobs: int) -> None:
    with _SideStages(jobs) as side:
        assert side.inline == (jobs == 1)
        side.lines(itertools.repeat, "a", 2)
        value = side.submit(math.factorial, 5)
        side.lines(itertools.repeat, "b", 1)
        assert value.result() == 120
        assert list(side.ready(wait=True)) == ["a", "a", "b"]
        assert list(side.ready(wait=True)) == []


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_failing_side_stage_raises_in_the_caller(jobs: int) -> None:
    with pytest.raises(ValueError, match="negative"), _SideStages(jobs) as side:
        side.submit(math.factorial, -1).result()


def test_jobs_must_be_positive() -> None:
    with pytest.raises(ConfigError, match="jobs"):
        _SideStages(0)


def test_the_summary_shows_held_out_and_closed_loop_coverage_beside_each_other() -> None:
    """The printed summary and the report's headline table give the contract's coverage on
    held-out pairs of D, on the test weathers and on the corrected loop's own steps (fails if
    one of the three is dropped or read from the wrong key)."""
    from percorr.experiment.report import summary_rows
    from percorr.experiment.reproduce import summary_lines
    from percorr.experiment.tables import PAPER_SUMMARY

    s = {
        "scenarios": 54,
        "unsafe_with_h": 45,
        "recovered": 28,
        "regressions": 0,
        "mean_time_increase_pct": 1.5,
        "mean_fallback_rate_corrected": 0.01,
        "mean_set_coverage_corrected": 0.8766,
        "unrecovered": [],
        "paper": dict(PAPER_SUMMARY),
        "conformance": {
            "test_weathers": {"coverage": 0.875, "ci_low": 0.859, "ci_high": 0.890, "n": 1800},
            "held_out_D": {"coverage": 0.912, "ci_low": 0.884, "ci_high": 0.935, "n": 500},
        },
    }
    lines = list(summary_lines(s))
    assert (
        "coverage: held-out D 0.912; closed loop (steps of the corrected runs with the true "
        "state in the set) 0.877"
    ) in lines
    _, rows = summary_rows({"default": s})
    table = {r[0]: r[1] for r in rows}
    assert table["coverage on held-out pairs of D [95% CI]"] == "0.912 [0.884, 0.935]"
    assert table["conformance on the test weathers [95% CI]"] == "0.875 [0.859, 0.890]"
    key = "closed-loop coverage (steps of the corrected runs with the true state in the set)"
    assert table[key] == "0.877"
