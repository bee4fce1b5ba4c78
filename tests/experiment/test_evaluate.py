"""The 54-scenario grid under the perfect observer (the paper's Assumption 1); the table."""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from percorr.control import make_batch_controller
from percorr.experiment.evaluate import ScenarioResult, evaluate, safety_table
from percorr.experiment.grid import scenario_grid, select_scenarios
from percorr.experiment.runner import PerfectObs
from percorr.sim.lead import LeadProfile
from percorr.sim.scenario import Scenario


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


def _result(name: str, track: str, weather: str, controller: str, violation: str) -> ScenarioResult:
    finished = violation == "none"
    return ScenarioResult(
        scenario=name,
        track=track,
        weather=weather,
        controller=controller,
        observer="perfect",
        seed=0,
        safe=violation in ("none", "timeout"),
        finished=finished,
        violation=violation,
        time_to_finish=30.0 if finished else float("nan"),
        min_gap=20.0,
        max_abs_d_L=0.1,
        end_time=30.0,
        no_lead_rate=0.0,
        steps=600,
    )


def _columns(line: str) -> list[tuple[int, str]]:
    """(start, text) of each cell of a table line; cells are separated by two or more spaces."""
    return [(m.start(), m.group()) for m in re.finditer(r"\S+(?: \S+)*", line)]


def test_safety_table_shows_every_scenario_of_a_shared_cell() -> None:
    # Two scenarios in the same (track, weather, controller) cell: a normal run, and a lead
    # standing 6 m ahead of an ego at 30 m/s, which collides in the first step.
    scenarios = [
        Scenario("follow", track="T3", weather="W6", controller="C1"),
        Scenario(
            "rear-end",
            track="T3",
            weather="W6",
            controller="C1",
            gap=6.0,
            ego_speed=30.0,
            lead_speed=0.0,
            lead=LeadProfile(cruise_speed=0.0),
        ),
    ]
    rows, _ = evaluate(
        scenarios, PerfectObs(), lambda scs: make_batch_controller([s.controller for s in scs])
    )
    assert [(r.finished, r.violation) for r in rows] == [(True, "none"), (False, "collision")]
    lines = safety_table(rows).splitlines()
    assert [[c for _, c in _columns(line)] for line in lines[:3]] == [
        ["scenario", "track", "weather", "ctrl", "outcome"],
        ["follow", "T3", "W6", "C1", "ok"],
        ["rear-end", "T3", "W6", "C1", "COL"],
    ]
    assert lines[-1] == "safe and finished: 1/2"
    assert len(lines) == 4


def test_safety_table_grid_only_for_a_full_product() -> None:
    grid = [_result(s.name, s.track, s.weather, s.controller, "none") for s in scenario_grid()]
    grid[5] = replace(grid[5], violation="lane_departure", safe=False, finished=False)
    lines = safety_table(grid).splitlines()
    assert _columns(lines[0]) == [(0, "weather"), (9, "ctrl"), (17, "T1"), (21, "T2"), (25, "T3")]
    assert len(lines) == 1 + 18 + 1 and lines[-1] == "safe and finished: 53/54"
    assert grid[5].scenario == "T1-W2-C3"
    assert [c for _, c in _columns(lines[6])] == ["W2", "C3", "LANE", "ok", "ok"]
    # One cell missing: no longer a product, so one row per scenario.
    lines = safety_table(grid[1:]).splitlines()
    assert lines[0].split() == ["scenario", "track", "weather", "ctrl", "outcome"]
    assert len(lines) == 1 + 53 + 1


def test_safety_table_uses_the_names_inside_toml_files_and_fits_them(tmp_path: Path) -> None:
    track_file = tmp_path / "HT-S.toml"
    track_file.write_text(
        'name = "highway_s_curve_with_a_long_name"\n'
        '[[segments]]\nkind = "straight"\nlength = 200.0\n',
        encoding="utf-8",
    )
    weather_file = tmp_path / "wx.toml"
    weather_file.write_text('name = "night_thunderstorm"\nprecipitation = 80.0\n', "utf-8")
    track, weather = str(track_file), str(weather_file)
    rows = [
        _result("a-scenario-with-a-long-name", track, weather, "C1", "none"),
        _result("short", track, weather, "C1", "collision"),
        _result("other-track", "T1", "W3", "C2", "timeout"),
    ]
    lines = safety_table(rows).splitlines()
    cells = [_columns(line) for line in lines[:-1]]
    assert [c for _, c in cells[1]] == [
        "a-scenario-with-a-long-name",
        "highway_s_curve_with_a_long_name",
        "night_thunderstorm",
        "C1",
        "ok",
    ]
    assert [c for _, c in cells[3]] == ["other-track", "T1", "W3", "C2", "TIME"]
    assert "HT-S" not in "\n".join(lines) and "wx" not in "\n".join(lines)
    # Every line has five cells, and each column starts at the same place on every line.
    assert all(len(c) == 5 for c in cells)
    assert len({tuple(start for start, _ in c) for c in cells}) == 1
    assert lines[-1] == "safe and finished: 1/3"
    # A single scenario is a full 1 x 1 x 1 product: the grid layout, headed by the track's name.
    grid = safety_table(rows[:1]).splitlines()
    assert [c for _, c in _columns(grid[0])] == [
        "weather",
        "ctrl",
        "highway_s_curve_with_a_long_name",
    ]
    assert _columns(grid[1])[0] == (0, "night_thunderstorm")
    assert _columns(grid[1])[-1][0] + 2 == len(grid[0])


def test_safety_table_keeps_tracks_apart_whose_files_share_a_name(tmp_path: Path) -> None:
    paths = []
    for stem, length in (("a", 200.0), ("b", 300.0)):
        path = tmp_path / f"{stem}.toml"
        path.write_text(
            f'name = "same"\n[[segments]]\nkind = "straight"\nlength = {length}\n', "utf-8"
        )
        paths.append(str(path))
    rows = [_result(f"run-{i}", p, "W6", "C1", "none") for i, p in enumerate(paths)]
    # Two tracks x one weather x one controller: the grid, with a column per file.
    header, first, footer = safety_table(rows).splitlines()
    assert [c for _, c in _columns(header)] == ["weather", "ctrl", paths[0], paths[1]]
    assert [c for _, c in _columns(first)] == ["W6", "C1", "ok", "ok"]
    assert footer == "safe and finished: 2/2"


def test_evaluate_batch_takes_the_observers_own_controllers() -> None:
    """The scenarios' own controllers by default; a corrected loop passes its own factory."""
    from percorr.experiment.evaluate import evaluate_batch
    from percorr.experiment.observers import make_loop, scenario_controllers

    scenarios = [s.with_(timeout=2.0) for s in select_scenarios(["T1-W6-C1", "T2-W6-C3"])]
    built: list[list[str]] = []

    def factory(scs: Sequence[Scenario]) -> object:
        built.append([s.name for s in scs])
        return scenario_controllers(scs)

    default = evaluate_batch(scenarios, PerfectObs(), progress=False)
    given = evaluate_batch(scenarios, PerfectObs(), progress=False, make_controller=factory)
    assert repr(given) == repr(default)  # NaN set columns: compare the text
    assert built == [["T1-W6-C1", "T2-W6-C3"]]
    loop = make_loop("perfect")
    assert loop.label == "perfect" and loop.make_controller is scenario_controllers
