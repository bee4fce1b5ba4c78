"""Vehicle models: CommonRoad reference models, closed forms, conventions, low-speed blend."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest
from vehiclemodels.utils.vehicle_dynamics_ks_cog import vehicle_dynamics_ks_cog
from vehiclemodels.vehicle_dynamics_ks import vehicle_dynamics_ks
from vehiclemodels.vehicle_dynamics_st import vehicle_dynamics_st

from percorr.errors import ConfigError
from percorr.sim.vehicle import (
    DEFAULT_DT,
    MODEL3,
    VehicleParams,
    dynamic_substeps,
    longitudinal_accel,
    make_state,
    road_wheel_angle,
    speed,
    steer_for_angle,
    step,
    step_dynamic,
    step_kinematic,
)

G = 9.81
NO_RESIST = dataclasses.replace(MODEL3, drag_coefficient=0.0, rolling_resistance=0.0)


def neutral(p: VehicleParams) -> VehicleParams:
    """``p`` with C_f / C_r = l_r / l_f (same total): CommonRoad's ST model uses one normalised
    cornering stiffness for both axles, which is exactly this case."""
    k = (p.cornering_stiffness_front + p.cornering_stiffness_rear) / p.wheelbase
    return dataclasses.replace(
        p, cornering_stiffness_front=k * p.cg_to_rear, cornering_stiffness_rear=k * p.cg_to_front
    )


def commonroad_params(p: VehicleParams) -> SimpleNamespace:
    """A hand-made CommonRoad parameter object carrying our values, no load transfer (h_s = 0),
    friction mu = 1 and C_S chosen so that mu C_S m g l_r / l equals our front stiffness."""
    l_ = p.wheelbase
    c_s = p.cornering_stiffness_front * l_ / (p.mass * G * p.cg_to_rear)
    c_s_rear = p.cornering_stiffness_rear * l_ / (p.mass * G * p.cg_to_front)
    assert c_s == pytest.approx(c_s_rear, rel=1e-12)
    big = 1e6
    return SimpleNamespace(
        a=p.cg_to_front,
        b=p.cg_to_rear,
        h_s=0.0,
        m=p.mass,
        I_z=p.yaw_inertia,
        tire=SimpleNamespace(p_dy1=1.0, p_ky1=-c_s),
        steering=SimpleNamespace(min=-1.5, max=1.5, v_min=-big, v_max=big),
        longitudinal=SimpleNamespace(v_min=-big, v_max=big, v_switch=big, a_max=big),
    )


def rk4(f, x: np.ndarray, u: list[float], p: object, h: float) -> np.ndarray:
    def rhs(z: np.ndarray) -> np.ndarray:
        return np.asarray(f(list(z), u, p), dtype=np.float64)

    k1 = rhs(x)
    k2 = rhs(x + 0.5 * h * k1)
    k3 = rhs(x + 0.5 * h * k2)
    k4 = rhs(x + h * k3)
    return x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def ours_from_st(z: np.ndarray) -> np.ndarray:
    """CommonRoad ST state (x, y, delta, v, yaw, r, beta) -> our (x, y, yaw, v_x, v_y, r)."""
    return np.array(
        [z[0], z[1], z[4], z[3] * math.cos(z[6]), z[3] * math.sin(z[6]), z[5]], dtype=np.float64
    )


def steer_sequence(n: int) -> np.ndarray:
    t = DEFAULT_DT * np.arange(n)
    return -0.04 * np.sin(1.3 * t) + 0.015 * np.cos(0.4 * t)


@pytest.mark.parametrize("throttle,brake", [(0.0, 0.0), (0.4, 0.0), (0.0, 0.3)])
def test_dynamic_one_step_matches_commonroad_st(throttle: float, brake: float) -> None:
    p = neutral(MODEL3)
    crp = commonroad_params(p)
    st = np.array([3.0, -2.0, 0.3, 19.0, 0.6, 0.08, 0.012])  # x y delta v yaw r beta
    ours = ours_from_st(st)[None, :]
    steer = -0.05
    u = np.array([[throttle, brake, steer]])
    a = float(longitudinal_accel(u, np.array([st[3]]), p)[0])
    st[2] = float(road_wheel_angle(steer, p))
    ref = ours_from_st(rk4(vehicle_dynamics_st, st, [0.0, a], crp, DEFAULT_DT))
    got = step_dynamic(ours, u, p)[0]
    np.testing.assert_allclose(got, ref, rtol=0.0, atol=1e-12)


def test_dynamic_trajectory_matches_commonroad_st_for_4s() -> None:
    p = neutral(MODEL3)
    crp = commonroad_params(p)
    n = 80
    steer = steer_sequence(n)
    throttle = np.where(np.arange(n) < 40, 0.5, 0.0)
    brake = np.where(np.arange(n) >= 60, 0.4, 0.0)
    st = np.array([0.0, 0.0, 0.0, 18.0, 0.2, 0.0, 0.0])
    ours = ours_from_st(st)[None, :]
    max_yaw_rate = 0.0
    for k in range(n):
        u = np.array([[throttle[k], brake[k], steer[k]]])
        v = np.array([st[3]])
        a = float(longitudinal_accel(u, v, p)[0])
        st[2] = float(road_wheel_angle(steer[k], p))
        st = rk4(vehicle_dynamics_st, st, [0.0, a], crp, DEFAULT_DT)
        ours = step_dynamic(ours, u, p)
        max_yaw_rate = max(max_yaw_rate, abs(st[5]))
    ref = ours_from_st(st)
    assert max_yaw_rate > 0.1  # the trajectory really turns
    np.testing.assert_allclose(ours[0, :2], ref[:2], rtol=0.0, atol=1e-10)
    np.testing.assert_allclose(ours[0, 3:], ref[3:], rtol=0.0, atol=1e-12)
    assert abs(math.remainder(ours[0, 2] - ref[2], 2 * math.pi)) < 1e-11


def test_kinematic_matches_commonroad_ks_and_ks_cog_for_5s() -> None:
    p = MODEL3
    crp = commonroad_params(neutral(p))
    n = 100
    steer = 3.0 * steer_sequence(n)
    throttle = np.where(np.arange(n) < 50, 0.6, 0.0)
    brake = np.where(np.arange(n) >= 70, 0.2, 0.0)
    ours = make_state(1.0, 2.0, -0.4, 12.0)
    cog = np.array([1.0, 2.0, 0.0, 12.0, -0.4])  # ks_cog: x y delta v yaw (v at the CoG)
    lr = p.cg_to_rear
    rear = np.array([1.0 - lr * math.cos(-0.4), 2.0 - lr * math.sin(-0.4), 0.0, 12.0, -0.4])
    sub = 20  # the reference integrates the held inputs with fine RK4 steps
    for k in range(n):
        u = np.array([[throttle[k], brake[k], steer[k]]])
        a = float(longitudinal_accel(u, np.array([cog[3]]), p)[0])
        delta = float(road_wheel_angle(steer[k], p))
        beta = math.atan(lr * math.tan(delta) / p.wheelbase)
        # Same rigid-body motion: the rear-axle speed is v cos(beta), so its rate is a cos(beta).
        cog[2] = rear[2] = delta
        rear[3] = cog[3] * math.cos(beta)
        for _ in range(sub):
            cog = rk4(vehicle_dynamics_ks_cog, cog, [0.0, a], crp, DEFAULT_DT / sub)
            rear = rk4(vehicle_dynamics_ks, rear, [0.0, a * math.cos(beta)], crp, DEFAULT_DT / sub)
        ours = step_kinematic(ours, u, p)
    np.testing.assert_allclose(ours[0, :2], cog[:2], rtol=0.0, atol=1e-10)
    np.testing.assert_allclose(speed(ours)[0], cog[3], rtol=0.0, atol=1e-11)
    back = ours[0, :2] - lr * np.array([math.cos(ours[0, 2]), math.sin(ours[0, 2])])
    np.testing.assert_allclose(back, rear[:2], rtol=0.0, atol=1e-10)
    assert abs(math.remainder(ours[0, 2] - rear[4], 2 * math.pi)) < 1e-11
    assert abs(ours[0, 2] - (-0.4)) > 0.1  # the trajectory really turns


@pytest.mark.parametrize("model", ["dynamic", "kinematic"])
def test_straight_20_m_s_for_2_s_is_40_m(model: str) -> None:
    x = make_state([0.0, 5.0], [0.0, -3.0], [0.0, 0.7], 20.0)
    for _ in range(40):
        x = step(x, np.zeros((2, 3)), NO_RESIST, model=model)  # type: ignore[arg-type]
    np.testing.assert_allclose(
        np.hypot(x[:, 0] - [0.0, 5.0], x[:, 1] - [0.0, -3.0]), 40.0, atol=1e-12
    )
    np.testing.assert_allclose(x[:, 2], [0.0, 0.7], atol=1e-15)
    np.testing.assert_allclose(speed(x), 20.0, atol=1e-12)


def test_kinematic_circle_radius_is_wheelbase_over_tan_delta() -> None:
    steer = np.array([-0.02, 0.05, -0.3])
    delta = road_wheel_angle(steer, MODEL3)
    n = len(steer)
    x = make_state(np.zeros(n), np.zeros(n), np.zeros(n), 8.0)
    l_, lr = MODEL3.wheelbase, MODEL3.cg_to_rear
    radius = l_ / np.tan(delta)  # signed: positive = centre to the left
    centre = np.stack([-lr * np.ones(n), radius], axis=1)  # rear axle starts at (-l_r, 0)
    u = np.stack([np.zeros(n), np.zeros(n), steer], axis=1)
    for _ in range(200):
        x = step_kinematic(x, u, NO_RESIST)
        rear = x[:, :2] - lr * np.stack([np.cos(x[:, 2]), np.sin(x[:, 2])], axis=1)
        np.testing.assert_allclose(np.hypot(*(rear - centre).T), np.abs(radius), rtol=1e-12)
    np.testing.assert_allclose(
        x[:, 5], 8.0 * np.cos(np.arctan(lr * np.tan(delta) / l_)) * np.tan(delta) / l_, rtol=1e-12
    )


def test_dynamic_steady_yaw_rate_matches_understeer_closed_form() -> None:
    # Constant speed (no drive, no resistance) and constant steer: the linear bicycle settles at
    # r = v delta / (l + K v^2) with K the understeer gradient (MODEL3 understeers, K > 0).
    p = NO_RESIST
    v = np.array([10.0, 20.0, 30.0])
    steer = np.array([-0.02, 0.015, -0.01])
    delta = road_wheel_angle(steer, p)
    x = make_state(0.0, 0.0, 0.0, v)
    u = np.stack([np.zeros(3), np.zeros(3), steer], axis=1)
    for _ in range(400):
        x = step_dynamic(x, u, p)
    k_us = p.understeer_gradient
    assert k_us == pytest.approx(0.0019421, rel=1e-4)
    np.testing.assert_allclose(x[:, 5], v * delta / (p.wheelbase + k_us * v**2), rtol=1e-10)
    np.testing.assert_allclose(speed(x), v, rtol=1e-13)
    # The steady lateral acceleration v r is what the driver feels.
    np.testing.assert_array_less(1.5, np.abs(v * x[:, 5])[1:])


@pytest.mark.parametrize("model", ["dynamic", "kinematic"])
def test_braking_distance_is_v2_over_2a_and_car_stays_stopped(model: str) -> None:
    v0 = np.array([20.0, 13.7, 3.3, 0.2])
    x = make_state(np.zeros(4), np.zeros(4), np.zeros(4), v0)
    u = np.tile([0.0, 1.0, 0.0], (4, 1))
    for _ in range(80):
        x = step(x, u, NO_RESIST, model=model)  # type: ignore[arg-type]
    a = NO_RESIST.max_brake_decel
    np.testing.assert_allclose(x[:, 0], v0**2 / (2.0 * a), rtol=1e-12)
    np.testing.assert_array_equal(x[:, 3:], 0.0)
    # At rest with rolling resistance and drag and no pedal, nothing moves backwards.
    held = x.copy()
    for _ in range(20):
        x = step(x, np.zeros((4, 3)), MODEL3, model=model)  # type: ignore[arg-type]
    np.testing.assert_array_equal(x, held)


def test_coasting_never_rolls_backwards() -> None:
    x = make_state(0.0, 0.0, 0.0, 1.0)
    xs = []
    for _ in range(400):
        x = step_dynamic(x, np.zeros((1, 3)), MODEL3)
        xs.append(x[0, 0])
    assert np.all(np.diff(xs) >= 0.0)
    assert x[0, 3] == 0.0
    # Rolling resistance alone: 0.01 g, so 1 m/s stops in 1 / 0.0981 s over 5.097 m (drag ~0).
    assert xs[-1] == pytest.approx(1.0 / (2 * 0.0981), rel=2e-3)


@pytest.mark.parametrize("model", ["dynamic", "kinematic"])
def test_negative_steer_turns_left(model: str) -> None:
    x = make_state([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [15.0, 2.0])
    u = np.array([[0.0, 0.0, -0.1], [0.0, 0.0, -0.1]])
    for _ in range(20):
        x = step(x, u, MODEL3, model=model)  # type: ignore[arg-type]
    assert np.all(x[:, 2] > 0.0) and np.all(x[:, 1] > 0.0) and np.all(x[:, 5] > 0.0)
    assert road_wheel_angle(-1.0, MODEL3) == pytest.approx(math.radians(70.0))
    assert steer_for_angle(road_wheel_angle(-0.3, MODEL3), MODEL3) == pytest.approx(-0.3)


def test_low_speed_blend() -> None:
    p = MODEL3
    u = np.array([[0.2, 0.0, -0.2]])
    base = np.array([[1.0, 2.0, 0.3, 0.0, 0.05, 0.1]])
    lo, hi = p.blend_speed_low, p.blend_speed_high
    slow, mid, fast = base.copy(), base.copy(), base.copy()
    slow[0, 3], mid[0, 3], fast[0, 3] = 0.8 * lo, 0.5 * (lo + hi), 1.5 * hi
    np.testing.assert_array_equal(step_dynamic(slow, u, p), step_kinematic(slow, u, p))
    from percorr.sim.vehicle import _dynamic  # the unblended dynamic step

    a = longitudinal_accel(u, speed(fast), p)
    d = road_wheel_angle(u[:, 2], p)
    np.testing.assert_array_equal(step_dynamic(fast, u, p), _dynamic(fast, d, a, p, DEFAULT_DT))
    a = longitudinal_accel(u, speed(mid), p)
    kin, dyn = step_kinematic(mid, u, p), _dynamic(mid, d, a, p, DEFAULT_DT)
    w = (speed(mid)[0] - lo) / (hi - lo)
    assert 0.4 < w < 0.6
    np.testing.assert_allclose(step_dynamic(mid, u, p), kin + w * (dyn - kin), rtol=0, atol=1e-14)
    # A batch mixing regimes gives the same rows as stepping each alone.
    batch = np.concatenate([slow, mid, fast])
    each = np.concatenate([step_dynamic(r[None], u, p) for r in batch])
    np.testing.assert_array_equal(step_dynamic(batch, np.repeat(u, 3, axis=0), p), each)


def test_longitudinal_accel_closed_forms() -> None:
    p = MODEL3
    u = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0, 0, 0]])
    v = np.array([10.0, 30.0, 20.0, 0.0, 0.0])
    drag = 0.5 * 1.225 * 0.23 * 2.22
    roll = 0.01 * p.mass * G
    expect = np.array(
        [
            (9000.0 - roll - drag * 100.0) / p.mass,  # force-limited
            (200_000.0 / 30.0 - roll - drag * 900.0) / p.mass,  # power-limited
            -8.5 - (roll + drag * 400.0) / p.mass,
            0.0,  # braking at rest holds, does not push backwards
            0.0,
        ]
    )
    np.testing.assert_allclose(longitudinal_accel(u, v, p), expect, rtol=1e-13)
    # Out-of-range controls are clipped.
    wild = np.array([[3.0, -1.0, 0.0], [-2.0, 7.0, 0.0]])
    tame = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    np.testing.assert_array_equal(
        longitudinal_accel(wild, v[:2], p), longitudinal_accel(tame, v[:2], p)
    )
    x = make_state([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [12.0, 12.0])
    big = np.array([[2.0, -1.0, -5.0], [1.0, 0.0, -1.0]])
    out = step_dynamic(x, big, p)
    np.testing.assert_array_equal(out[0], out[1])


def test_substeps_keep_long_steps_stable() -> None:
    assert dynamic_substeps(MODEL3, DEFAULT_DT) == 1
    assert dynamic_substeps(MODEL3, 0.2) == 4
    x = make_state(0.0, 0.0, 0.0, MODEL3.blend_speed_high + 0.5)
    u = np.array([[0.05, 0.0, -0.05]])
    for _ in range(50):
        x = step_dynamic(x, u, NO_RESIST, dt=0.2)
    r_ss = (
        speed(x)
        * road_wheel_angle(-0.05, MODEL3)
        / (MODEL3.wheelbase + MODEL3.understeer_gradient * speed(x) ** 2)
    )
    assert np.all(np.isfinite(x))
    np.testing.assert_allclose(x[:, 5], r_ss, rtol=0.02)


def test_params_validation_and_unknown_model() -> None:
    assert MODEL3.cg_to_front / MODEL3.wheelbase == pytest.approx(0.52)
    for bad in (
        {"mass": -1.0},
        {"cg_to_front": 3.0},
        {"max_steer": 2.0},
        {"blend_speed_high": 1.0},
        {"rolling_resistance": -0.1},
        {"wheelbase": float("nan")},
    ):
        with pytest.raises(ConfigError, match="VehicleParams"):
            dataclasses.replace(MODEL3, **bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="known models"):
        step(make_state(0, 0, 0, 1), np.zeros((1, 3)), MODEL3, model="bicycle")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="shape"):
        step(np.zeros((2, 5)), np.zeros((2, 3)), MODEL3)


def test_deterministic_and_batch_independent() -> None:
    rng = np.random.default_rng(7)
    b = 54
    x = make_state(
        rng.normal(size=b), rng.normal(size=b), rng.uniform(-3, 3, b), rng.uniform(0, 25, b)
    )
    u = np.stack([rng.uniform(0, 1, b), rng.uniform(0, 0.2, b), rng.uniform(-0.2, 0.2, b)], axis=1)
    a = step(x, u, MODEL3)
    np.testing.assert_array_equal(a, step(x.copy(), u.copy(), MODEL3))
    np.testing.assert_array_equal(a[10:20], step(x[10:20], u[10:20], MODEL3))
    assert a.dtype == np.float64 and a.shape == (b, 6)
