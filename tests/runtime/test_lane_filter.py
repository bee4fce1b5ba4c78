"""The lane filter: tracks the true lane state through noise, never reads it, and belongs to its
own contracts."""

from __future__ import annotations

import numpy as np
import pytest

from percorr.control import make_batch_controller
from percorr.errors import ConfigError
from percorr.experiment.perceived import FilteredObserver, perception_for
from percorr.perception.perfect import perfect_observer
from percorr.rng import make_rng
from percorr.runtime.lane_filter import (
    FILTERED_Y_COLUMNS,
    LaneFilter,
    LaneFilterConfig,
    uses_lane_filter,
)
from percorr.sim.scenario import Scenario
from percorr.sim.vehicle import Chassis
from percorr.sim.world import World
from percorr.types import D_L, THETA, Y_D_F, Y_D_L, Y_THETA, FloatArray


def _drive(noise_d: float, noise_theta: float, seed: int = 0, steps: int = 400) -> tuple:
    """Drive T1 (its curve) and T3 on h* with a noisy copy of h* filtered; returns the true
    states, the raw noisy observations and the filtered ones, ``(T, B, ...)``."""
    scenarios = [
        Scenario(name=f"{t}-{c}", track=t, weather="W6", controller=c, ego_offset=0.4)
        for t in ("T1", "T3")
        for c in ("C1", "C3")
    ]
    world = World(scenarios)
    world.reset(seed)
    ctrl = make_batch_controller([s.controller for s in scenarios])
    memory = ctrl.init_memory(world.batch, world.set_speed)
    rng = make_rng(seed)
    filt = LaneFilter(Chassis())
    filt.reset(world.batch)
    xs, raw, out = [], [], []
    for _ in range(steps):
        if world.all_done:
            break
        x = world.x
        y = perfect_observer(x)
        y[:, Y_D_L] += noise_d * rng.standard_normal(world.batch)
        y[:, Y_THETA] += noise_theta * rng.standard_normal(world.batch)
        yf = filt.update(y, world.ego_speed)
        u, memory = ctrl.act(perfect_observer(x), world.ego_speed, memory, world.dt)
        filt.control(u)
        world.step(u)
        xs.append(x)
        raw.append(y)
        out.append(yf)
    return np.stack(xs), np.stack(raw), np.stack(out)


def test_filter_cuts_the_error_of_independent_noise_on_a_curve_and_a_straight() -> None:
    x, raw, filt = _drive(noise_d=0.8, noise_theta=0.1)
    late = slice(60, None)  # after 3 s
    e_raw = np.abs(raw[late, :, Y_D_L] - x[late, :, D_L]).mean()
    e_filt = np.abs(filt[late, :, Y_D_L] - x[late, :, D_L]).mean()
    assert e_filt < 0.4 * e_raw, (e_raw, e_filt)
    t_raw = np.abs(raw[late, :, Y_THETA] - x[late, :, THETA]).mean()
    t_filt = np.abs(filt[late, :, Y_THETA] - x[late, :, THETA]).mean()
    assert t_filt < 0.4 * t_raw, (t_raw, t_filt)
    np.testing.assert_array_equal(filt[..., Y_D_F], raw[..., Y_D_F])  # d_F passes through


def test_exact_measurements_are_followed_closely_and_runs_repeat_bit_for_bit() -> None:
    x, _, filt = _drive(noise_d=0.0, noise_theta=0.0, steps=300)
    settled = slice(20, None)  # the filter starts from its prior on the centre line; 1 s later
    assert np.abs(filt[settled, :, Y_D_L] - x[settled, :, D_L]).max() < 0.08  # r_min: 0.1 m
    assert np.abs(filt[settled, :, Y_THETA] - x[settled, :, THETA]).max() < 0.02  # r_min
    again = _drive(noise_d=0.0, noise_theta=0.0, steps=300)[2]
    np.testing.assert_array_equal(filt, again)


def _run(cfg: LaneFilterConfig, d: float, seen: bool = True, steps: int = 5) -> FloatArray:
    f = LaneFilter(Chassis(), cfg)
    f.reset(1)
    for _ in range(steps):
        out = f.update(np.array([[0.0, d, 50.0]]), np.array([10.0]), np.array([seen]))
        f.control(np.array([[0.3, 0.0, 0.0]]))
    assert np.all(f.std > 0.0)
    return out


def test_measurements_off_the_road_and_repeated_lanes_are_dropped_or_clipped() -> None:
    cfg = LaneFilterConfig(clip_d=2.0)
    blind = _run(cfg, 0.5, seen=False)  # no lane fitted: predicted only, stays at the prior
    assert blind[0, Y_D_L] == 0.0
    np.testing.assert_array_equal(_run(cfg, 9.0), blind)  # off the road: dropped
    assert 0.0 < _run(cfg, 0.5)[0, Y_D_L] <= 0.5  # a plausible one is used
    clip = LaneFilterConfig(clip_d=2.0, reject=False)
    np.testing.assert_array_equal(_run(clip, 9.0), _run(clip, 2.0))  # or clipped
    assert _run(clip, 9.0)[0, Y_D_L] > 0.0


def test_config_and_pipeline_checks() -> None:
    with pytest.raises(ConfigError, match="q_d"):
        LaneFilterConfig(q_d=0.0)
    with pytest.raises(ConfigError, match="innovation_ema"):
        LaneFilterConfig(innovation_ema=1.5)
    with pytest.raises(ConfigError, match="r_min"):
        LaneFilterConfig(r_min=(0.0, 1.0))
    assert uses_lane_filter(FILTERED_Y_COLUMNS)
    assert not uses_lane_filter(("y_theta", "y_d_L", "y_d_F"))
    # h's confidence columns follow either pipeline's columns and do not change the choice
    assert uses_lane_filter((*FILTERED_Y_COLUMNS, "c_lane_mass", "c_det_conf"))
    assert not uses_lane_filter(("y_theta", "y_d_L", "y_d_F", "c_lane_mass"))
    with pytest.raises(ConfigError, match="mix"):
        uses_lane_filter(("yf_theta", "y_d_L", "y_d_F"))


class _FakeH:
    """Stands in for h: returns fixed observations, counts resets."""

    def __init__(self, y: FloatArray) -> None:
        self.y = y
        self.resets = 0
        self.last_boxes = np.zeros((0, 4))
        self.last_conf = np.zeros(0)
        self.last_lanes: list[list[FloatArray]] = []

    def reset(self, batch: int) -> None:
        del batch
        self.resets += 1

    def observe(self, world: object, need_frame: bool) -> tuple[FloatArray, None]:
        del world, need_frame
        return self.y.copy(), None


class _Odometry:
    ego_speed = np.array([10.0, 10.0])


def test_filtered_observer_records_the_raw_output_and_perception_for_picks_the_pipeline() -> None:
    y = np.array([[0.02, 0.5, 30.0], [-0.01, -0.3, 1000.0]])
    h = _FakeH(y)
    obs = FilteredObserver(h)  # type: ignore[arg-type]
    obs.reset(2)
    out, frame = obs.observe(_Odometry(), False)  # type: ignore[arg-type]
    assert frame is None and h.resets == 1
    np.testing.assert_array_equal(obs.step_record()["y_raw"], y)
    # from the prior on the centre line towards the measurement, d_F untouched
    assert np.all(np.abs(out[:, Y_D_L]) < np.abs(y[:, Y_D_L]))
    assert np.all(np.sign(out[:, Y_D_L]) == np.sign(y[:, Y_D_L]))
    np.testing.assert_array_equal(out[:, Y_D_F], y[:, Y_D_F])
    assert obs.features.shape == (2, len(FILTERED_Y_COLUMNS))
    obs.after_control(np.zeros((2, 3)), None, 0.05)  # type: ignore[arg-type]
    out2, _ = obs.observe(_Odometry(), False)  # type: ignore[arg-type]
    assert out2.shape == (2, 3)
    assert perception_for(h, FILTERED_Y_COLUMNS).__class__ is FilteredObserver  # type: ignore[arg-type]
    assert perception_for(h, ("y_theta", "y_d_L", "y_d_F")) is h  # type: ignore[arg-type]
    assert perception_for(obs, FILTERED_Y_COLUMNS) is obs
    with pytest.raises(ConfigError, match="raw outputs"):
        perception_for(obs, ("y_theta", "y_d_L", "y_d_F"))


def test_observer_factory_builds_the_filtered_ablation() -> None:
    from percorr.experiment.observers import OBSERVERS, make_observer

    assert "filtered" in OBSERVERS
    obs = make_observer("filtered")
    assert isinstance(obs, FilteredObserver) and obs.name == "filtered"
    corrected = make_observer("corrected")  # the shipped default contract reads h's raw y
    assert not isinstance(corrected.perception, FilteredObserver)  # type: ignore[attr-defined]
