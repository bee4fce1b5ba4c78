"""The conformance monitor: agreement, firing, coasting, the fallback mode and its policy."""

from __future__ import annotations

import numpy as np
import pytest

from percorr.contracts import SampleSet
from percorr.control import ControllerMemory
from percorr.errors import ConfigError
from percorr.runtime.monitor import (
    ConsistencyMonitor,
    FallbackPolicy,
    MonitorConfig,
)
from percorr.runtime.motion import ChassisTracker
from percorr.sim.vehicle import Chassis

NAMES = ("theta", "d_L", "d_F")


def _set(lo: np.ndarray, hi: np.ndarray) -> SampleSet:
    samples = np.repeat(0.5 * (lo + hi)[:, None, :], 4, axis=1)
    return SampleSet(samples, lo, hi, NAMES, np.ones(3), 0.0, True)


def _straight(monitor: ConsistencyMonitor, v: float, b: int) -> np.ndarray:
    monitor.begin_step(np.full(b, v))
    return np.zeros((b, 3))  # coasting, straight wheels


def _box(centre: tuple[float, float, float], half: tuple[float, float, float], b: int):
    c, h = np.asarray(centre), np.asarray(half)
    return np.tile(c - h, (b, 1)), np.tile(c + h, (b, 1))


def test_agreeing_sets_never_fire_and_the_default_uses_the_new_set():
    mon = ConsistencyMonitor(MonitorConfig(), ChassisTracker(Chassis()))
    for t in range(30):
        u = _straight(mon, 10.0, 2)
        lo, hi = _box((0.0, 0.1, 40.0), (0.05, 0.3, 3.0), 2)
        used = mon.filter(_set(lo, hi))
        assert not mon.fired.any() and not mon.fallback.any(), t
        np.testing.assert_array_equal(used.lower, lo)
        mon.end_step(u)


def test_tightening_intersects_with_the_propagated_set():
    mon = ConsistencyMonitor(MonitorConfig(tighten="all"), ChassisTracker(Chassis()))
    u = _straight(mon, 10.0, 1)
    mon.filter(_set(*_box((0.0, 0.0, 40.0), (0.05, 0.3, 3.0), 1)))
    mon.end_step(u)
    mon.begin_step(np.full(1, 10.0))
    used = mon.filter(_set(*_box((0.0, 0.2, 40.0), (0.05, 0.3, 3.0), 1)))
    # d_L: the new set is [-0.1, 0.5], the propagated one about [-0.3, 0.3] plus the heading
    # motion (10 m/s * 0.05 s * sin(0.05) = 0.025 m) and the curvature bound
    assert used.upper[0, 1] < 0.5 and used.lower[0, 1] == pytest.approx(-0.1)
    assert not mon.fired.any()


def test_vote_overrules_one_stray_set_in_either_direction():
    """Five sets, one of which may miss: four agreeing sets tighten the box below any single
    one's width, and a stray new set (too far right) is out-voted rather than trusted.
    Headings are known to 5 mrad so that the propagation barely widens the old sets."""
    mon = ConsistencyMonitor(
        MonitorConfig(tighten="vote", vote_window=5, vote_misses=1), ChassisTracker(Chassis())
    )
    centres = [0.0, 0.1, -0.1, 0.05]  # d_L centres of four agreeing sets, 0.6 m wide each
    for c in centres:
        u = _straight(mon, 10.0, 1)
        used = mon.filter(_set(*_box((0.0, c, 40.0), (0.005, 0.3, 3.0), 1)))
        mon.end_step(u)
    assert used.upper[0, 1] - used.lower[0, 1] < 0.6  # tighter than one set
    lo_before, hi_before = used.lower[0, 1], used.upper[0, 1]
    mon.begin_step(np.full(1, 10.0))
    stray = mon.filter(_set(*_box((0.0, -1.0, 40.0), (0.005, 0.3, 3.0), 1)))
    # the stray set [-1.3, -0.7] is out-voted: the box stays about where the others put it
    assert stray.lower[0, 1] > -0.7 and stray.upper[0, 1] > 0.2
    assert abs(stray.upper[0, 1] - hi_before) < 0.2 and lo_before - stray.lower[0, 1] < 0.3


def test_vote_needs_more_sets_than_misses_and_a_valid_count():
    with pytest.raises(ConfigError, match="vote_misses"):
        MonitorConfig(vote_window=3, vote_misses=3)
    mon = ConsistencyMonitor(
        MonitorConfig(tighten="vote", vote_misses=1), ChassisTracker(Chassis())
    )
    u = _straight(mon, 10.0, 1)
    lo, hi = _box((0.0, 0.4, 40.0), (0.05, 0.3, 3.0), 1)
    used = mon.filter(_set(lo, hi))  # one set so far: nothing to vote with, the new set is used
    np.testing.assert_array_equal(used.lower, lo)
    np.testing.assert_array_equal(used.upper, hi)
    mon.end_step(u)


def test_a_jump_fires_coasts_on_the_propagated_set_and_holds_the_fallback():
    cfg = MonitorConfig(hold=0.5)  # 10 steps of 0.05 s
    mon = ConsistencyMonitor(cfg, ChassisTracker(Chassis()))
    u = _straight(mon, 10.0, 1)
    mon.filter(_set(*_box((0.0, 0.0, 40.0), (0.02, 0.2, 3.0), 1)))
    mon.end_step(u)
    mon.begin_step(np.full(1, 10.0))
    used = mon.filter(_set(*_box((0.0, 1.2, 40.0), (0.02, 0.2, 3.0), 1)))  # d_L jumps 1.2 m
    assert mon.fired_lateral.all() and not mon.fired_gap.any() and mon.fallback.all()
    assert used.upper[0, 1] < 0.3  # the coasting set, not the new one
    assert used.lower[0, 2] == pytest.approx(37.0)  # the gap channel agreed: the new set
    mon.end_step(u)
    fallback = []
    for _ in range(12):
        u = _straight(mon, 10.0, 1)
        lo, hi = _box((0.0, 0.0, 40.0), (0.02, 0.3, 3.0), 1)
        mon.filter(_set(lo, hi))
        fallback.append(bool(mon.fallback[0]))
        mon.end_step(u)
    assert fallback == [True] * 9 + [False] * 3


@pytest.mark.parametrize("check_gap", [True, False])
def test_a_gap_jump_fires_only_when_the_gap_channel_is_checked(check_gap: bool) -> None:
    mon = ConsistencyMonitor(MonitorConfig(check_gap=check_gap), ChassisTracker(Chassis()))
    u = _straight(mon, 10.0, 1)
    mon.filter(_set(*_box((0.0, 0.0, 40.0), (0.02, 0.2, 3.0), 1)))
    mon.end_step(u)
    mon.begin_step(np.full(1, 10.0))
    used = mon.filter(_set(*_box((0.0, 0.0, 15.0), (0.02, 0.2, 2.0), 1)))  # a car cuts in
    assert not mon.fired_lateral.any()
    assert bool(mon.fired_gap[0]) is check_gap and bool(mon.fallback[0]) is check_gap
    if check_gap:  # coasting on the propagated gap (37 m less the ego's 0.5 m of travel)
        assert used.lower[0, 2] == pytest.approx(36.5, abs=0.01)
    else:  # the new set, as it is
        assert (used.lower[0, 2], used.upper[0, 2]) == (13.0, 17.0)


def test_fallback_policy_caps_the_set_speed_and_widens_the_gap():
    cfg = MonitorConfig(fallback_speed=9.0, gap_time=1.0)
    policy = FallbackPolicy(cfg)
    mem = ControllerMemory.initial(3, 20.0)
    rows = np.array([True, False, True])
    capped = policy.memory(mem, rows)
    np.testing.assert_array_equal(capped.set_speed, [9.0, 20.0, 9.0])
    y = np.array([[0.0, 0.0, 50.0], [0.0, 0.0, 50.0], [0.0, 0.0, 1000.0]])
    out = policy.observation(y, np.array([15.0, 15.0, 15.0]), rows)
    np.testing.assert_array_equal(out[:, 2], [35.0, 50.0, 1000.0])  # no lead stays no lead


def test_bad_monitor_settings_are_config_errors():
    with pytest.raises(ConfigError):
        MonitorConfig(tighten="some")  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        MonitorConfig(hold=-1.0)
