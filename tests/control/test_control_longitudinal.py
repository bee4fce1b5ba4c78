"""Longitudinal pieces: RSS distances by hand, PID step response and anti-windup, estimator."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from percorr.control import (
    LeadEstimatorParams,
    PIDParams,
    RSSParams,
    estimate_lead_speed,
    pedals_from_acceleration,
    pid_step,
    rss_braking,
    rss_max_speed,
    rss_min_gap,
)
from percorr.errors import ConfigError

DT = 0.05
RSS = RSSParams()


def a(*values: float) -> np.ndarray:
    return np.array(values, dtype=np.float64)


def test_rss_min_gap_by_hand() -> None:
    # rho = 1, a_acc = 3.5, a_min = 4, a_max = 8:
    # (20, 20): 20 + 1.75 + 23.5^2 / 8 - 400 / 16 = 65.78125
    # (10, 20): 10 + 1.75 + 13.5^2 / 8 - 400 / 16 = 9.53125
    # (0, 0): 1.75 + 3.5^2 / 8 = 3.28125
    # (5, 30): 5 + 1.75 + 8.5^2 / 8 - 900 / 16 < 0 -> 0
    got = rss_min_gap(a(20.0, 10.0, 0.0, 5.0), a(20.0, 20.0, 0.0, 30.0), RSS)
    np.testing.assert_allclose(got, [65.78125, 9.53125, 3.28125, 0.0], rtol=1e-14)


def test_rss_min_gap_other_parameters() -> None:
    p = RSSParams(response_time=0.5, a_accel=2.0, a_brake_min=5.0, a_brake_max=10.0)
    # 15 * 0.5 + 0.5 * 2 * 0.25 + 16^2 / 10 - 10^2 / 20 = 7.5 + 0.25 + 25.6 - 5
    np.testing.assert_allclose(rss_min_gap(15.0, 10.0, p), 28.35, rtol=1e-14)


def test_rss_max_speed_inverts_min_gap() -> None:
    rng = np.random.default_rng(0)
    gap = rng.uniform(-5.0, 150.0, 500)
    v_f = rng.uniform(0.0, 30.0, 500)
    v = rss_max_speed(gap, v_f, RSS)
    pos = v > 0
    np.testing.assert_allclose(rss_min_gap(v[pos], v_f[pos], RSS), gap[pos], rtol=1e-10)
    assert np.all(rss_min_gap(0.0, v_f[~pos], RSS) >= gap[~pos] - 1e-9)
    assert np.all(v[gap < 0] == 0.0) and pos.sum() > 400
    np.testing.assert_allclose(rss_max_speed(65.78125, 20.0, RSS), 20.0, rtol=1e-12)


def test_rss_braking_triggers_exactly_at_min_gap() -> None:
    v_r, v_f = a(20.0, 20.0), a(15.0, 15.0)
    d_min = float(rss_min_gap(20.0, 15.0, RSS))
    active, decel = rss_braking(a(d_min + 1e-9, d_min - 1e-9), v_r, v_f, RSS, 1.0)
    assert active.tolist() == [False, True]
    # Room to stop: gap - 1 + 15^2 / 16 is large, so the minimum braking applies.
    np.testing.assert_allclose(decel, [4.0, 4.0])


def test_rss_braking_escalates_when_room_is_short() -> None:
    # gap 10 m, lead stopped, ego at 15 m/s: needs 15^2 / (2 * 9) = 12.5 m/s^2.
    active, decel = rss_braking(a(10.0, 0.5), a(15.0, 15.0), a(0.0, 0.0), RSS, 1.0)
    assert active.all()
    np.testing.assert_allclose(decel[0], 12.5)
    assert np.isinf(decel[1])


def _simulate_pid(
    v0: float,
    target: float,
    k: float,
    drag: float,
    seconds: float,
    params: PIDParams,
    naive: bool = False,
) -> np.ndarray:
    """First-order plant v' = k u - drag driven by the PID; returns the speed trace."""
    v, integral, prev = a(v0), a(0.0), a(v0)
    has_prev = np.array([False])
    out = []
    for _ in range(round(seconds / DT)):
        if naive:  # textbook PID without anti-windup, for comparison
            e = target - v
            integral = integral + e * DT
            acc = np.where(has_prev, (v - prev) / DT, 0.0)
            u = np.clip(
                params.kp * e + params.ki * integral - params.kd * acc, params.u_min, params.u_max
            )
        else:
            step = pid_step(target - v, v, prev, has_prev, integral, DT, params)
            u, integral = step.command, step.integral
        prev, has_prev = v, np.array([True])
        v = v + DT * (k * u - drag)
        out.append(v[0])
    return np.array(out)


def test_pid_small_step_matches_linear_theory() -> None:
    # Unsaturated, the loop is k (kp s + ki) / ((1 + k kd) s^2 + k kp s + k ki).
    p, k = PIDParams(), 1.0
    trace = np.concatenate([[19.5], _simulate_pid(19.5, 20.0, k, 0.0, 40.0, p)])
    t = DT * np.arange(trace.size)
    lti = signal.lti([k * p.kp, k * p.ki], [1 + k * p.kd, k * p.kp, k * p.ki])
    _, ref = signal.step(lti, T=t)
    np.testing.assert_allclose((trace - 19.5) / 0.5, ref, atol=0.03)


@pytest.mark.parametrize("k", [0.5, 1.0, 1.5])
def test_pid_step_response_settles_without_steady_state_error(k: float) -> None:
    p = PIDParams()
    trace = _simulate_pid(15.0, 20.0, k, 0.3, 60.0, p)  # constant drag 0.3 m/s^2
    assert abs(trace[-1] - 20.0) < 1e-3
    assert np.all(np.abs(trace[-200:] - 20.0) < 0.01)  # last 10 s
    lti = signal.lti([k * p.kp, k * p.ki], [1 + k * p.kd, k * p.kp, k * p.ki])
    _, ref = signal.step(lti, T=np.linspace(0, 60, 6001))
    linear_overshoot = ref.max() - 1.0
    assert (trace.max() - 20.0) / 5.0 <= linear_overshoot


def test_anti_windup_limits_overshoot_after_saturation() -> None:
    p = PIDParams()
    guarded = _simulate_pid(10.0, 20.0, 1.0, 0.0, 60.0, p)
    naive = _simulate_pid(10.0, 20.0, 1.0, 0.0, 60.0, p, naive=True)
    over_guarded = guarded.max() - 20.0
    over_naive = naive.max() - 20.0
    assert over_guarded < 0.5 * over_naive
    assert abs(guarded[-1] - 20.0) < 1e-3


def test_integral_frozen_while_saturated_and_when_held() -> None:
    p = PIDParams()
    z, f = a(0.0), np.array([False])
    big = pid_step(a(10.0), a(10.0), a(10.0), f, a(2.0), DT, p)
    assert big.command[0] == p.u_max and big.integral[0] == 2.0
    # error of the other sign unwinds even while the output is saturated high
    back = pid_step(a(-1.0), z, z, f, a(9.0), DT, PIDParams(kp=0.0, ki=1.0, u_max=3.0))
    assert back.integral[0] == pytest.approx(9.0 - DT)
    held = pid_step(a(1.0), z, z, f, a(2.0), DT, p, hold=np.array([True]))
    assert held.integral[0] == 2.0
    clamp = pid_step(a(1.0), z, z, f, a(9.99), DT, PIDParams(kp=0.0, ki=0.01, integral_limit=10))
    assert clamp.integral[0] == 10.0


def test_pid_derivative_on_measurement() -> None:
    p = PIDParams(kp=0.0, ki=0.0, kd=0.5)
    out = pid_step(a(0.0), a(10.1), a(10.0), np.array([True]), a(0.0), DT, p)
    np.testing.assert_allclose(out.command, [-0.5 * 0.1 / DT])


def test_pedals() -> None:
    thr, brk = pedals_from_acceleration(a(1.75, -4.25, 0.0, 10.0, -20.0), 3.5, 8.5)
    np.testing.assert_allclose(thr, [0.5, 0.0, 0.0, 1.0, 0.0])
    np.testing.assert_allclose(brk, [0.0, 0.5, 0.0, 0.0, 1.0])
    assert not np.signbit(brk[2]) and not np.signbit(thr[1])


def _run_estimator(d_f: np.ndarray, v_e: np.ndarray, seen: np.ndarray, params=None):
    params = params or LeadEstimatorParams()
    speed, age, prev = a(0.0), np.zeros(1, dtype=np.int64), a(0.0)
    out = []
    for k in range(d_f.size):
        est = estimate_lead_speed(
            d_f[k : k + 1], seen[k : k + 1], v_e[k : k + 1], prev, speed, age, DT, params
        )
        speed, age, prev = est.speed, est.age, est.prev_d_f
        out.append((speed[0], age[0]))
    return out


def test_lead_estimator_constant_speed_lead() -> None:
    # Ego 20 m/s, lead 15 m/s: d_F shrinks by 0.25 m per step.
    n = 40
    d_f = 60.0 - 0.25 * np.arange(n)
    out = _run_estimator(d_f, np.full(n, 20.0), np.ones(n, dtype=bool))
    assert out[0] == (20.0, 1)  # acquisition: assume ego speed
    for speed, _ in out[1:]:
        assert speed == pytest.approx(15.0, abs=1e-9)
    assert out[-1][1] == n


def test_lead_estimator_filters_a_speed_step() -> None:
    # Lead drops from 15 to 10 m/s at step 10; raw estimates are exact, so the filter output is
    # 10 + 5 (1 - beta)^m, beta = dt / (tau + dt).
    n, tau = 40, 0.25
    v_f = np.where(np.arange(n) <= 10, 15.0, 10.0)
    d_f = 60.0 + np.concatenate([[0.0], np.cumsum((v_f[1:] - 20.0) * DT)])
    out = _run_estimator(d_f, np.full(n, 20.0), np.ones(n, dtype=bool))
    beta = DT / (tau + DT)
    for m, (speed, _) in enumerate(out[11:], start=1):
        assert speed == pytest.approx(10.0 + 5.0 * (1 - beta) ** m, abs=1e-9)


def test_lead_estimator_resets_on_loss_and_jump() -> None:
    d_f = a(50.0, 49.75, 1000.0, 49.0, 48.75, 30.0, 29.75)
    seen = d_f < 500
    out = _run_estimator(d_f, np.full(7, 20.0), seen)
    ages = [age for _, age in out]
    assert ages == [1, 2, 0, 1, 2, 1, 2]
    speeds = [s for s, _ in out]
    assert speeds[2] == 20.0 and speeds[3] == 20.0 and speeds[5] == 20.0  # ego speed on reset
    assert speeds[4] == pytest.approx(15.0) and speeds[6] == pytest.approx(15.0)


def test_lead_estimate_never_negative() -> None:
    out = _run_estimator(a(30.0, 29.0, 28.0), np.zeros(3), np.ones(3, dtype=bool))
    assert min(s for s, _ in out) == 0.0


@pytest.mark.parametrize(
    ("cls", "kwargs"),
    [
        (RSSParams, {"a_brake_min": 0.0}),
        (RSSParams, {"response_time": -1.0}),
        (PIDParams, {"u_min": 1.0, "u_max": 0.5}),
        (PIDParams, {"kp": float("inf")}),
        (LeadEstimatorParams, {"max_jump": 0.0}),
    ],
)
def test_params_validated(cls: type, kwargs: dict[str, float]) -> None:
    with pytest.raises(ConfigError):
        cls(**kwargs)
