"""The corrected loop with a selectable corrector: assembly, no true state, records."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from percorr.contracts import BoundedErrorContract
from percorr.errors import ConfigError
from percorr.experiment.corrected import CorrectedObserver
from percorr.experiment.corrector_runs import (
    COMPARISON_COLUMNS,
    CORRECTORS,
    corrector_label,
    development_grid,
    monitor_rows,
    write_comparison,
)
from percorr.experiment.grid import select_scenarios
from percorr.experiment.loops import make_corrected_loop
from percorr.experiment.runner import run_closed_loop
from percorr.perception import LearnedObserver, load_perception
from percorr.rng import make_rng
from percorr.runtime.corrector import RuntimeCorrector
from percorr.runtime.invariant import load_invariant_set
from percorr.sim.weather import CONTRACT_WEATHERS
from percorr.sim.world import World


class BlindWorld:
    """Only what the car's own sensors report (render, odometry); anything else raises."""

    _allowed = frozenset({"render", "ego_speed", "camera", "batch"})

    def __init__(self, world: World) -> None:
        object.__setattr__(self, "_world", world)

    def __getattr__(self, name: str) -> Any:
        if name in BlindWorld._allowed:
            return getattr(object.__getattribute__(self, "_world"), name)
        raise AssertionError(f"the corrected loop read world.{name}")


NAMES = ["T1-W6-C1", "T3-W2-C3"]


@pytest.fixture(scope="module")
def perception() -> LearnedObserver:
    return LearnedObserver(load_perception())


def _contract() -> BoundedErrorContract:
    return BoundedErrorContract(
        ("theta", "d_L", "d_F"), (0, 1, 2), (-0.05, -0.6, -8.0), (0.05, 0.6, 8.0), 20, make_rng(0)
    )


def test_paper_without_monitor_is_the_corrected_observer(perception):
    loop = make_corrected_loop("paper", _contract(), perception=perception)
    assert type(loop.observer) is CorrectedObserver
    assert isinstance(loop.observer.corrector, RuntimeCorrector)
    assert loop.monitor is None


@pytest.mark.parametrize(
    ("choice", "monitor"),
    [(c, False) for c in CORRECTORS[1:]] + [("paper", True), ("robust", True)],
)
def test_every_choice_runs_without_reading_the_true_state(perception, choice, monitor):
    scenarios = select_scenarios(NAMES)
    loop = make_corrected_loop(choice, _contract(), perception=perception, monitor=monitor)
    world = World(scenarios)
    ctrl = loop.make_controller(scenarios)
    world.reset(0)
    loop.observer.reset(world.batch)
    mem = ctrl.init_memory(world.batch, world.set_speed)
    for _ in range(4):
        y, _ = loop.observer.observe(BlindWorld(world), False)
        u, mem = ctrl.act(y, world.ego_speed, mem, world.dt)
        loop.observer.after_control(u, mem, world.dt)
        world.step(u)
    rec = loop.observer.step_record()
    assert rec["set_lower"].shape == (2, 7) and rec["fallback"].shape == (2,)
    assert ("monitor_fired" in rec) == monitor
    assert np.all(np.isfinite(u))


def test_monitor_rows_count_firings_and_false_alarms(perception):
    scenarios = select_scenarios(NAMES)
    loop = make_corrected_loop("robust", _contract(), perception=perception, monitor=True)
    log = run_closed_loop(
        World(scenarios), loop.make_controller(scenarios), loop.observer, max_steps=30
    )
    rows = monitor_rows(scenarios, log, "robust", True)
    assert [r["scenario"] for r in rows] == NAMES
    for r in rows:
        assert 0.0 <= r["false_alarm_rate"] <= r["monitor_rate"] <= 1.0
        assert 0.0 <= r["raw_set_coverage"] <= 1.0
        assert r["steps"] == 30


def test_labels_grid_and_comparison_files(tmp_path: Path):
    assert corrector_label("robust", True, "default") == "corrected-robust-monitor"
    assert corrector_label("paper", False, "/x/y/cqr.pt") == "corrected-paper-cqr"
    grid = development_grid()
    assert len(grid) == 63 and {s.weather for s in grid} <= set(CONTRACT_WEATHERS)
    row = {c: 0 for c in COMPARISON_COLUMNS} | {"corrector": "x", "w6_time_increase_pct": 0.5}
    md, path = write_comparison([row], tmp_path / "t")
    assert md.read_text().count("|") > len(COMPARISON_COLUMNS)
    assert next(iter(csv.DictReader(path.open())))["corrector"] == "x"
    with pytest.raises(ConfigError):
        make_corrected_loop("best", _contract(), invariant_set=load_invariant_set())
