"""h in the closed loop: the shipped weights, finite observations over a long W1 run."""

from __future__ import annotations

import numpy as np
import pytest

from percorr.control import make_batch_controller
from percorr.experiment.grid import grid_scenario
from percorr.perception import LearnedObserver, LearnedPerception, load_perception
from percorr.sim.world import World
from percorr.types import NO_LEAD_DISTANCE


@pytest.fixture(scope="module")
def h() -> LearnedPerception:
    return load_perception()


def test_shipped_weights_load_with_metadata(h: LearnedPerception) -> None:
    assert h.meta["weathers"] == [f"TR{i:02d}" for i in range(1, 21)]
    assert h.meta["seconds"] < 30 * 60


def test_no_nan_over_a_long_w1_run(h: LearnedPerception) -> None:
    scenarios = [grid_scenario(t, "W1", "C1", seed=i) for i, t in enumerate(("T1", "T2", "T3"))]
    world = World(scenarios)
    world.reset(0)
    obs = LearnedObserver(h)
    obs.reset(world.batch)
    ctrl = make_batch_controller([s.controller for s in scenarios])
    memory = ctrl.init_memory(world.batch, world.set_speed)
    for _ in range(400):
        y, frame = obs.observe(world, False)
        assert frame is None
        assert y.shape == (3, 3) and np.all(np.isfinite(y))
        assert np.all((y[:, 2] > 0) & (y[:, 2] <= NO_LEAD_DISTANCE))
        assert obs.last_boxes.shape == (3, 4) and obs.last_conf.shape == (3,)
        u, memory = ctrl.act(y, world.ego_speed, memory, world.dt)
        world.step(u)
    assert len(obs.last_lanes) == 3


def test_clear_weather_sees_the_lead_and_the_lane(h: LearnedPerception) -> None:
    world = World([grid_scenario(t, "W6", "C1") for t in ("T1", "T2", "T3")])
    world.reset(0)
    obs = LearnedObserver(h)
    obs.reset(world.batch)
    y, frame = obs.observe(world, True)
    assert frame is not None
    x = world.x
    np.testing.assert_allclose(y[:, 2], x[:, 6], atol=1.0)  # lead 30 m ahead
    np.testing.assert_allclose(y[:, 1], x[:, 5], atol=0.25)
    assert np.all(obs.last_conf > 0.5)
    assert all(len(lines) == 2 for lines in obs.last_lanes)
