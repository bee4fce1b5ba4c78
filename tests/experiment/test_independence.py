"""A scene's run is a property of its scenario and seed: the same bit for bit alone, inside a
larger batch, inside a shuffled sub-batch and on one or two threads, for every observer."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch
from threadpoolctl import threadpool_limits

from percorr.contracts import load_default_contract
from percorr.control import make_batch_controller
from percorr.experiment.grid import scenario_grid, select_scenarios
from percorr.experiment.loops import make_corrected_loop
from percorr.experiment.observers import make_observer
from percorr.experiment.runner import EpisodeLog, run_closed_loop
from percorr.perception import LearnedObserver, load_perception
from percorr.sim.scenario import Scenario
from percorr.sim.world import World

STEPS = 40
# h fails within seconds in W1 (so the batch shrinks during the run), not in W6
NAMES = [
    "T1-W1-C1",
    "T2-W6-C2",
    "T3-W3-C3",
    "T1-W4-C2",
    "T2-W1-C3",
    "T3-W6-C1",
    "T1-W2-C3",
    "T2-W5-C1",
    "T3-W4-C2",
]
TARGET = "T3-W3-C3"
GRID = [s.name for s in scenario_grid()]

Loop = Callable[[], tuple[object, Callable[[list[Scenario]], object]]]


def _plain(name: str) -> Loop:
    def build() -> tuple[object, Callable[[list[Scenario]], object]]:
        return make_observer(name), lambda scs: make_batch_controller([s.controller for s in scs])

    return build


def _corrected(choice: str, monitor: bool) -> Loop:
    def build() -> tuple[object, Callable[[list[Scenario]], object]]:
        loop = make_corrected_loop(
            choice,
            load_default_contract("default"),
            perception=LearnedObserver(load_perception()),
            monitor=monitor,
        )
        return loop.observer, loop.make_controller

    return build


LOOPS = {
    "perfect": _plain("perfect"),
    "learned": _plain("learned"),
    "corrected": _plain("corrected"),
    "paper + monitor": _corrected("paper", True),
    "channelwise": _corrected("channelwise", False),
    "robust + monitor": _corrected("robust", True),
}


def _run(build: Loop, names: list[str], seed: int = 0) -> tuple[EpisodeLog, list[str]]:
    scenarios = select_scenarios(names) if names != GRID else scenario_grid()
    observer, make_controller = build()
    log = run_closed_loop(
        World(scenarios), make_controller(scenarios), observer, seed=seed, max_steps=STEPS
    )
    return log, names


def _trajectory(log: EpisodeLog, names: list[str], scene: str) -> dict[str, np.ndarray]:
    """The scene's states, observations and controls over the steps it ran."""
    i = names.index(scene)
    n = int(log.running[:, i].sum())
    return {
        "x": log.x[: n + 1, i],
        "y": log.y[:n, i],
        "u": log.u[:n, i],
        "outcome": log.outcome[i : i + 1],
    }


def _same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


@pytest.mark.parametrize("which", list(LOOPS))
def test_a_scene_runs_the_same_alone_in_a_batch_shuffled_and_on_two_threads(which: str) -> None:
    build = LOOPS[which]
    alone = _trajectory(*_run(build, [TARGET]), TARGET)
    full = _trajectory(*_run(build, GRID), TARGET)  # the 54-scenario batch
    order = list(np.random.default_rng(5).permutation([n for n in NAMES if n != TARGET])[:4])
    order.insert(2, TARGET)
    shuffled = _trajectory(*_run(build, order), TARGET)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        with threadpool_limits(limits=2, user_api="blas"):
            two = _trajectory(*_run(build, NAMES[::-1]), TARGET)
    finally:
        torch.set_num_threads(before)
    _same(alone, full)
    _same(alone, shuffled)
    _same(alone, two)


def test_another_seed_gives_another_run_and_seeds_can_share_a_batch() -> None:
    """The render noise is drawn from the seed: another seed moves h's observations; and
    several seeds in one batch give each seed's own run."""
    build = LOOPS["learned"]
    a = _trajectory(*_run(build, [TARGET], seed=0), TARGET)
    b = _trajectory(*_run(build, [TARGET], seed=1), TARGET)
    assert not np.array_equal(a["y"], b["y"])
    scenarios = select_scenarios([TARGET, TARGET])
    observer, make_controller = build()
    log = run_closed_loop(
        World(scenarios), make_controller(scenarios), observer, seed=[0, 1], max_steps=STEPS
    )
    _same(a, _trajectory(log, ["s0", "s1"], "s0"))
    _same(b, _trajectory(log, ["s0", "s1"], "s1"))


def test_ended_scenes_leave_the_batch() -> None:
    """Once a scene has ended it is neither rendered nor observed: its rows of the log are NaN
    from then on, and the observer is asked about the running scenes only."""
    seen: list[int] = []
    observer = make_observer("learned")
    inner = observer.observe

    def counting(world: object, need_frame: bool) -> tuple[np.ndarray, object]:
        seen.append(int(world.batch))  # type: ignore[attr-defined]
        return inner(world, need_frame)  # type: ignore[arg-type]

    observer.observe = counting  # type: ignore[method-assign]
    scenarios = select_scenarios(["T1-W1-C1", "T2-W6-C2"])
    log = run_closed_loop(
        World(scenarios), make_batch_controller(["C1", "C2"]), observer, max_steps=120
    )
    ended = int(log.running[:, 0].sum())  # h leaves the lane in W1 within seconds
    assert ended < 120 and log.running[:, 1].all()
    assert seen[:ended] == [2] * ended and set(seen[ended:]) == {1}
    assert np.isnan(log.y[ended:, 0]).all() and not np.isnan(log.y[:, 1]).any()
