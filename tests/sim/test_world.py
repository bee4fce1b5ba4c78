"""The batched world: ground truth, safety checks, termination, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from percorr.errors import ConfigError
from percorr.sim.lead import LeadProfile
from percorr.sim.scenario import Scenario
from percorr.sim.world import (
    COLLISION,
    FINISHED,
    LANE_DEPARTURE,
    OUTCOMES,
    RUNNING,
    TIMEOUT,
    World,
    unsafe_kind,
)
from percorr.types import D_F, D_L, P_E, P_F, THETA, V_E


def _coast(world: World, throttle: float = 0.0, steer: float = 0.0, steps: int = 1) -> None:
    u = np.tile([[throttle, 0.0, steer]], (world.batch, 1))
    for _ in range(steps):
        world.step(u)


def test_initial_ground_truth_matches_scenario() -> None:
    sc = Scenario(
        name="a",
        track="T1",
        ego_start=20.0,
        ego_offset=0.4,
        ego_heading=0.02,
        gap=40.0,
        ego_speed=12.0,
    )
    w = World([sc])
    x = w.x[0]
    assert x[P_E] == pytest.approx(20.0, abs=1e-9)
    assert x[D_L] == pytest.approx(0.4, abs=1e-9)
    assert x[THETA] == pytest.approx(0.02, abs=1e-12)
    assert x[V_E] == pytest.approx(12.0)
    assert x[P_F] == pytest.approx(60.0)
    assert x[D_F] == pytest.approx(40.0, abs=1e-9)


def test_straight_cruise_distance_is_closed_form() -> None:
    # No throttle on a straight: the ego decelerates only by drag and rolling resistance, the lead
    # (no events) cruises at 16 m/s: after 2 s it has gained exactly 32 m.
    sc = Scenario(
        name="a", track="T3", gap=30.0, ego_speed=16.0, lead=LeadProfile(cruise_speed=16.0)
    )
    w = World([sc])
    _coast(w, steps=40)
    x = w.x[0]
    assert x[P_F] == pytest.approx(30.0 + 32.0, abs=1e-9)
    assert 16.0 * 2.0 - 1.0 < x[P_E] < 16.0 * 2.0
    assert x[D_L] == pytest.approx(0.0, abs=1e-9)


def test_collision_ends_the_episode_and_freezes_the_scene() -> None:
    stopped = LeadProfile(cruise_speed=0.0)
    sc = Scenario(name="c", track="T3", gap=12.0, ego_speed=15.0, lead=stopped)
    free = Scenario(name="f", track="T3", gap=60.0, ego_speed=10.0)
    w = World([sc, free])
    for _ in range(40):
        w.step(np.array([[0.5, 0.0, 0.0], [0.2, 0.0, 0.0]]))
    assert OUTCOMES[w.outcome[0]] == "collision"
    assert w.outcome[1] == RUNNING
    frozen = w.x[0].copy()
    _coast(w, throttle=1.0, steps=5)
    np.testing.assert_array_equal(w.x[0], frozen)
    assert w.x[0, D_F] <= w.vehicle.length
    assert w.end_time[0] == pytest.approx(round(w.end_time[0] / 0.05) * 0.05)


def test_lane_departure_and_timeout() -> None:
    a = Scenario(name="a", track="T3", ego_offset=1.0, ego_heading=0.1, gap=80.0)
    b = Scenario(name="b", track="T3", gap=80.0, timeout=1.0)
    w = World([a, b])
    _coast(w, throttle=0.2, steps=30)
    assert w.outcome[0] == LANE_DEPARTURE
    assert abs(w.x[0, D_L]) >= 1.75
    assert w.outcome[1] == TIMEOUT
    assert w.end_time[1] == pytest.approx(1.0)


def test_finish_line() -> None:
    sc = Scenario(name="a", track="T3", ego_start=440.0, gap=100.0, ego_speed=20.0)
    w = World([sc])
    stations = [w.x[0, P_E]]
    for _ in range(20):
        if w.all_done:
            break
        w.step(np.zeros((1, 3)))
        stations.append(w.x[0, P_E])
    assert w.outcome[0] == FINISHED
    assert w.end_time[0] == pytest.approx(0.5, abs=0.051)
    # the crossing is interpolated within the last step, not rounded to it
    s0, s1 = stations[-2], stations[-1]
    t1 = (len(stations) - 1) * 0.05
    assert s0 < 450.0 <= s1
    assert w.end_time[0] == pytest.approx(t1 - 0.05 * (s1 - 450.0) / (s1 - s0), abs=1e-12)


def test_unsafe_kind_precedence_and_boundaries() -> None:
    x = np.zeros((4, 7))
    x[:, D_F] = [4.79, 4.80, 4.0, 50.0]
    x[:, D_L] = [0.0, 1.75, 1.80, -1.7499]
    np.testing.assert_array_equal(
        unsafe_kind(x, vehicle_length=4.79), [COLLISION, LANE_DEPARTURE, COLLISION, RUNNING]
    )
    with pytest.raises(ConfigError):
        Scenario(name="bad", gap=2.0)


def test_mixed_tracks_in_one_batch_and_render_shapes() -> None:
    scs = [
        Scenario(name=t, track=t, weather=w) for t, w in (("T1", "W6"), ("T2", "W1"), ("T3", "W3"))
    ]
    w = World(scs)
    frame = w.render()
    h, wd = w.camera.height, w.camera.width
    assert frame.rgb.shape == (3, h, wd, 3)
    assert frame.depth.shape == (3, h, wd)
    assert frame.lead_visible.all()


def test_same_seed_same_frames_and_states() -> None:
    scs = [Scenario(name="a", track="T1", weather="W2")]

    def run(seed: int) -> tuple[np.ndarray, np.ndarray]:
        w = World(scs)
        w.reset(seed)
        _coast(w, throttle=0.3, steer=-0.01, steps=10)
        return w.x, w.render().rgb

    x1, f1 = run(3)
    x2, f2 = run(3)
    _, f3 = run(4)
    np.testing.assert_array_equal(x1, x2)
    np.testing.assert_array_equal(f1, f2)
    assert not np.array_equal(f1, f3)


def test_bad_controls_are_rejected() -> None:
    w = World([Scenario(name="a")])
    with pytest.raises(ConfigError, match="shape"):
        w.step(np.zeros((2, 3)))
    with pytest.raises(ConfigError, match="finite"):
        w.step(np.array([[np.nan, 0.0, 0.0]]))


def test_unknown_track_or_weather() -> None:
    with pytest.raises(ConfigError):
        World([Scenario(name="a", track="T9")])
    with pytest.raises(ConfigError):
        World([Scenario(name="a", weather="W9")])
