"""The 54-scenario grid under the perfect observer (the paper's Assumption 1)."""

from __future__ import annotations

import numpy as np

from percorr.control import make_batch_controller
from percorr.experiments.evaluate import evaluate, safety_table
from percorr.experiments.grid import scenario_grid, select_scenarios
from percorr.experiments.runner import PerfectObs


def test_grid_names_and_order() -> None:
    grid = scenario_grid()
    assert len(grid) == 54
    assert grid[0].name == "T1-W1-C1" and grid[-1].name == "T3-W6-C3"
    assert len({s.name for s in grid}) == 54
    assert [s.name for s in select_scenarios(["T2-W3-C2"])] == ["T2-W3-C2"]


def test_all_54_scenarios_are_safe_with_the_perfect_observer() -> None:
    scenarios = scenario_grid()
    rows, log = evaluate(
        scenarios, PerfectObs(), lambda scs: make_batch_controller([s.controller for s in scs])
    )
    assert all(r.safe and r.finished for r in rows), safety_table(rows)
    # The lead's hard brake is exercised: the gap shrinks well below its initial 55 m ...
    assert max(r.min_gap for r in rows) < 40.0
    # ... and the curves make the lane keepers work.
    curved = [r.max_abs_d_L for r in rows if r.track in ("T1", "T2")]
    assert min(curved) > 0.05
    assert np.all(log.x[..., 6] > 4.79)


def test_the_grid_ends_with_free_driving_so_times_measure_the_ego() -> None:
    scenarios = [s for s in scenario_grid() if s.weather == "W6"]
    rows, log = evaluate(
        scenarios, PerfectObs(), lambda scs: make_batch_controller([s.controller for s in scs])
    )
    assert all(r.finished for r in rows)
    last = log.x[-1]
    # the lead has pulled away (h* reports no lead beyond 100 m) and the ego cruises at 20 m/s
    assert np.all(last[:, 6] > 100.0)
    assert np.all(np.abs(last[:, 2] - 20.0) < 0.5)
    times = {r.scenario: r.time_to_finish for r in rows}
    # time to finish now depends on the ego's own path: curved tracks differ from the straight,
    # and the three lateral controllers differ from each other on a curve
    assert times["T1-W6-C1"] != times["T3-W6-C1"]
    assert len({times[f"T1-W6-{c}"] for c in ("C1", "C2", "C3")}) == 3
