"""h in the closed loop: the shipped weights, finite observations over a long W1 run."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from percorr.control import make_batch_controller
from percorr.errors import ConfigError
from percorr.experiment.grid import grid_scenario
from percorr.perception import LearnedObserver, LearnedPerception, load_perception
from percorr.perception.learned import CONFIDENCE_COLUMNS, LEAD_MEMORY, image_statistics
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


def test_image_statistics_are_exact_and_per_frame() -> None:
    flat = np.full((1, 4, 5, 3), 200, dtype=np.uint8)
    stripes = np.zeros((1, 4, 5, 3), dtype=np.uint8)
    stripes[:, :, ::2] = 255  # columns 0, 2, 4 white: luminance 255, the others 0
    stats = image_statistics(np.concatenate([flat, stripes]))
    lum_flat = (77 * 200 + 150 * 200 + 29 * 200) >> 8
    np.testing.assert_array_equal(stats[0], [lum_flat, 0.0, 0.0])
    assert stats[1, 0] == pytest.approx(255 * 3 / 5)
    assert stats[1, 1] == pytest.approx(255 * np.sqrt(0.6 * 0.4))
    assert stats[1, 2] == pytest.approx(255.0)  # every horizontal neighbour differs by 255
    rng = np.random.default_rng(0)
    batch = rng.integers(0, 256, size=(6, 8, 9, 3), dtype=np.uint8)
    alone = np.concatenate([image_statistics(batch[i : i + 1]) for i in range(6)])
    assert np.array_equal(alone, image_statistics(batch))
    with pytest.raises(ConfigError, match="uint8"):
        image_statistics(batch.astype(np.float32))


def test_confidence_tells_a_clear_frame_from_a_foggy_one(h: LearnedPerception) -> None:
    """The confidence columns come from the image: fog (W3) lowers the lane mass and the
    contrast and raises the lane fit's residual against clear weather (W6) on the same road."""
    out = {}
    for w in ("W6", "W3"):
        world = World([grid_scenario(t, w, "C1") for t in ("T1", "T2", "T3")])
        world.reset(0)
        obs = LearnedObserver(h)
        obs.reset(world.batch)
        obs.observe(world, False)
        c = obs.confidence
        assert c.shape == (3, len(CONFIDENCE_COLUMNS)) and np.all(np.isfinite(c))
        out[w] = dict(zip(CONFIDENCE_COLUMNS, c.mean(axis=0), strict=True))
        if w == "W6":  # the lead 30 m ahead is seen now: no frames since, its gap remembered
            y = obs.last_result.y if obs.last_result is not None else None
            assert y is not None
            np.testing.assert_array_equal(c[:, -2], 0.0)
            np.testing.assert_array_equal(c[:, -1], np.minimum(y[:, 2], 100.0))
    for name in ("c_lane_mass", "c_img_contrast"):
        assert out["W3"][name] < out["W6"][name], name
    assert out["W3"]["c_lane_residual"] > 10 * out["W6"]["c_lane_residual"]
    obs.reset(3)
    assert obs.confidence.shape == (0, len(CONFIDENCE_COLUMNS))


def test_lead_history_counts_frames_since_the_lead_was_reported(h: LearnedPerception) -> None:
    """Kills: the frame counter never reset on a sighting, or never advanced without one."""
    obs = LearnedObserver(h)
    obs.reset(2)
    lead = obs._lead
    np.testing.assert_array_equal(lead, [[LEAD_MEMORY, 100.0]] * 2)
    world = World([grid_scenario("T1", "W6", "C1")] * 2)
    world.reset(0)
    obs.observe(world, False)
    assert np.all(obs.confidence[:, -2] == 0.0) and np.all(obs.confidence[:, -1] < 100.0)
    y = obs.last_result.y.copy() if obs.last_result is not None else None
    assert y is not None
    # the same frames with the lead's report removed from the second scene, twice
    for k in (1, 2):
        res = obs.last_result
        assert res is not None
        y_cut = res.y.copy()
        y_cut[1, 2] = 1000.0
        obs._hold(dataclasses.replace(res, y=y_cut))
        c = obs.confidence
        assert c[0, -2] == 0.0 and c[1, -2] == float(k)
        assert c[1, -1] == pytest.approx(min(y[1, 2], 100.0))
