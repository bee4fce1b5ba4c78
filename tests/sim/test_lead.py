"""The lead's scripted speed profile, checked against hand-computed speeds."""

from __future__ import annotations

import numpy as np
import pytest

from percorr.errors import ConfigError
from percorr.sim.lead import LeadEvent, LeadProfile, lead_commands, stack_profiles, step_lead_speed


def _simulate(profile: LeadProfile, t_end: float, dt: float = 0.05) -> np.ndarray:
    stacked = stack_profiles([profile])
    v = np.array([profile.cruise_speed])
    out = []
    for k in range(round(t_end / dt)):
        v_cmd, rate, _ = lead_commands(stacked, k * dt)
        v = step_lead_speed(v, v_cmd, rate, dt)
        out.append(v[0])
    return np.array(out)


def test_cruise_without_events_holds_speed() -> None:
    v = _simulate(LeadProfile(cruise_speed=12.0), 5.0)
    assert np.all(v == 12.0)


def test_slow_down_hold_resume_matches_closed_form() -> None:
    prof = LeadProfile(cruise_speed=16.0, accel=2.0, events=(LeadEvent(2.0, 8.0, 4.0, hold=1.0),))
    v = _simulate(prof, 12.0)
    t = 0.05 * np.arange(1, v.size + 1)
    # 16 m/s until 2 s; 4 m/s^2 down to 8 m/s by 4 s; hold until 5 s; 2 m/s^2 back to 16 by 9 s.
    assert v[t <= 2.0 + 1e-9].max() == pytest.approx(16.0)
    assert v[np.isclose(t, 3.0)][0] == pytest.approx(12.0)
    assert v[(t > 4.0 + 1e-9) & (t <= 5.0)] == pytest.approx(8.0)
    assert v[np.isclose(t, 7.0)][0] == pytest.approx(12.0)
    assert v[t >= 9.0] == pytest.approx(16.0)
    assert prof.event_end_times() == [pytest.approx(5.0)]


def test_hard_brake_to_stop_never_negative() -> None:
    prof = LeadProfile(cruise_speed=10.0, events=(LeadEvent(0.0, 0.0, 9.0, hold=3.0),))
    v = _simulate(prof, 3.0)
    assert v.min() == 0.0
    assert np.all(v >= 0.0)


def test_batched_profiles_are_independent() -> None:
    a = LeadProfile(cruise_speed=10.0)
    b = LeadProfile(cruise_speed=20.0, events=(LeadEvent(0.0, 5.0, 5.0),))
    v_cmd, rate, braking = lead_commands(stack_profiles([a, b]), 1.0)
    np.testing.assert_array_equal(v_cmd, [10.0, 5.0])
    np.testing.assert_array_equal(rate, [a.accel, 5.0])
    np.testing.assert_array_equal(braking, [False, True])


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(start_time=-1.0, target_speed=5.0, decel=2.0),
        dict(start_time=0.0, target_speed=5.0, decel=0.0),
    ],
)
def test_bad_events_are_rejected(kwargs: dict[str, float]) -> None:
    with pytest.raises(ConfigError):
        LeadEvent(**kwargs)


def test_events_must_be_ordered() -> None:
    with pytest.raises(ConfigError, match="ordered"):
        LeadProfile(events=(LeadEvent(5.0, 1.0, 2.0), LeadEvent(1.0, 1.0, 2.0)))
