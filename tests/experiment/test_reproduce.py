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
