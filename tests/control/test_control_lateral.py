"""Lateral laws: closed-form steering angles, sign conventions, linearisations, estimator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from percorr.control import (
    CurvatureEstimatorParams,
    KinematicParams,
    PurePursuitParams,
    StanleyParams,
    add_curvature,
    estimate_lane_curvature,
    kinematic_steering,
    lookahead_distance,
    pure_pursuit,
    stanley,
    steer_from_delta,
)
from percorr.errors import ConfigError

L = 2.875  # [m] wheelbase
PP = PurePursuitParams(k_v=0.35, l_min=4.0, l_max=20.0)
ST = StanleyParams(k=1.0, k_soft=1.0, front_axle=1.44, k_heading=0.5)
KN = KinematicParams(preview=22.0)
LAWS = {
    "pure_pursuit": lambda th, d, v: pure_pursuit(th, d, v, L, PP),
    "stanley": lambda th, d, v: stanley(th, d, v, ST),
    "kinematic": lambda th, d, v: kinematic_steering(th, d, L, KN),
}


def a(*values: float) -> np.ndarray:
    return np.array(values, dtype=np.float64)


def test_lookahead_is_clipped_linear_in_speed() -> None:
    got = lookahead_distance(a(0.0, 10.0, 20.0, 100.0), PP)
    np.testing.assert_allclose(got, [4.0, 7.5, 11.0, 20.0])


def test_pure_pursuit_offset_only() -> None:
    # theta = 0, d = 1 m left, v = 10 m/s: l_d = 7.5, target at (7.5, -1) in the vehicle frame,
    # sin(alpha) = -1/chord, so delta = atan(-2 L / chord^2) with chord^2 = 7.5^2 + 1.
    got = pure_pursuit(a(0.0), a(1.0), a(10.0), L, PP)
    np.testing.assert_allclose(got, [math.atan(-2 * L / (7.5**2 + 1.0))], rtol=1e-12)


def test_pure_pursuit_heading_only() -> None:
    # d = 0: the target sits at bearing -theta, distance l_d = 11 m (v = 20 m/s).
    theta = 0.1
    got = pure_pursuit(a(theta), a(0.0), a(20.0), L, PP)
    np.testing.assert_allclose(got, [math.atan(-2 * L * math.sin(theta) / 11.0)], rtol=1e-12)


def test_stanley_closed_form() -> None:
    # e = -(d + l_f sin(theta)); delta = -k_h theta + atan(k e / (k_soft + v))
    got = stanley(a(0.0, 0.1, 0.2), a(0.5, 0.0, -0.3), a(20.0, 20.0, 0.0), ST)
    want = [
        math.atan(-0.5 / 21.0),
        -0.05 + math.atan(-1.44 * math.sin(0.1) / 21.0),
        -0.1 + math.atan(-(-0.3 + 1.44 * math.sin(0.2)) / 1.0),
    ]
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_kinematic_closed_form() -> None:
    # Cubic rejoining the centre line at l = 22 m: a = -(3 d + 2 l t) / l^2, kappa = 2a/(1+t^2)^1.5.
    t = math.tan(0.1)
    got = kinematic_steering(a(0.0, 0.1), a(1.0, 0.0), L, KN)
    want = [
        math.atan(L * 2 * (-3.0 / 22.0**2)),
        math.atan(L * 2 * (-2 * 22.0 * t / 22.0**2) / (1 + t * t) ** 1.5),
    ]
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_kinematic_path_is_the_tangent_cubic() -> None:
    # Rebuild the cubic from the law's curvature and check it meets the centre line flat at l.
    d, theta, l_p = 0.7, -0.08, KN.preview
    t = math.tan(theta)
    kappa = math.tan(float(kinematic_steering(a(theta), a(d), L, KN)[0])) / L
    a2 = 0.5 * kappa * (1 + t * t) ** 1.5
    b3 = -(d + t * l_p + a2 * l_p**2) / l_p**3
    assert abs(t + 2 * a2 * l_p + 3 * b3 * l_p**2) < 1e-12


@pytest.mark.parametrize("law", sorted(LAWS))
def test_sign_conventions(law: str) -> None:
    f = LAWS[law]
    v = a(20.0)
    right_of_centre = steer_from_delta(f(a(0.0), a(-0.8), v), 1.2217)
    left_of_centre = steer_from_delta(f(a(0.0), a(0.8), v), 1.2217)
    pointing_right = steer_from_delta(f(a(-0.1), a(0.0), v), 1.2217)
    pointing_left = steer_from_delta(f(a(0.1), a(0.0), v), 1.2217)
    assert right_of_centre[0] < 0.0 and pointing_right[0] < 0.0  # negative steer = left
    assert left_of_centre[0] > 0.0 and pointing_left[0] > 0.0


@pytest.mark.parametrize("law", sorted(LAWS))
def test_mirror_symmetry(law: str) -> None:
    rng = np.random.default_rng(3)
    th, d, v = rng.uniform(-0.5, 0.5, 50), rng.uniform(-2, 2, 50), rng.uniform(0, 30, 50)
    f = LAWS[law]
    np.testing.assert_allclose(f(-th, -d, v), -f(th, d, v), atol=1e-15)
    np.testing.assert_array_equal(f(np.zeros(3), np.zeros(3), a(0.0, 10.0, 20.0)), 0.0)


@pytest.mark.parametrize("v", [15.0, 20.0, 25.0])
def test_linearisations_match_documented_gains(v: float) -> None:
    eps = 1e-7
    zero = a(0.0)
    l_d = min(0.35 * v + 4.0, 20.0)
    expected = {  # (d delta / d d, d delta / d theta)
        "pure_pursuit": (-2 * L / l_d**2, -2 * L / l_d),
        "stanley": (-1.0 / (1.0 + v), -(0.5 + 1.44 / (1.0 + v))),
        "kinematic": (-6 * L / 22.0**2, -4 * L / 22.0),
    }
    for name, f in LAWS.items():
        vv = a(v)
        g_d = (f(zero, a(eps), vv) - f(zero, a(-eps), vv))[0] / (2 * eps)
        g_t = (f(a(eps), zero, vv) - f(a(-eps), zero, vv))[0] / (2 * eps)
        np.testing.assert_allclose([g_d, g_t], expected[name], rtol=1e-6, err_msg=name)


def test_no_nan_at_standstill_and_extreme_inputs() -> None:
    th = a(0.0, np.pi, -np.pi, 1.5, -3.0, 0.0)
    d = a(0.0, 0.0, 5.0, -20.0, 1e3, 0.0)
    v = a(0.0, 0.0, 0.0, 30.0, 0.0, -2.0)
    for name, f in LAWS.items():
        out = f(th, d, v)
        assert np.all(np.isfinite(out)), name


def test_steer_from_delta_maps_and_clips() -> None:
    max_steer = 1.2217
    got = steer_from_delta(a(0.0, 0.5 * max_steer, -0.25 * max_steer, 3.0, -3.0), max_steer)
    np.testing.assert_allclose(got, [0.0, -0.5, 0.25, -1.0, 1.0])
    assert not np.signbit(got[0])


def test_add_curvature() -> None:
    np.testing.assert_allclose(add_curvature(a(0.0), a(1 / 130), L), [math.atan(L / 130)])
    np.testing.assert_allclose(add_curvature(a(0.2), a(0.0), L), [0.2])


def test_curvature_estimator_on_constant_arc() -> None:
    # Heading sequence from the same Euler lane kinematics: every raw estimate is exactly kappa,
    # so the filtered one is kappa * (1 - (1 - beta)^n).
    kappa, v, dt, delta = 1 / 130, 20.0, 0.05, 0.03
    params = CurvatureEstimatorParams(time_constant=1.0)
    beta = dt / (1.0 + dt)
    est, theta = a(0.0), a(0.0)
    for n in range(1, 41):
        new_theta = theta + dt * v * (math.tan(delta) / L - kappa)
        est = estimate_lane_curvature(
            est, new_theta, theta, a(delta), a(v), np.array([True]), dt, L, params
        )
        theta = new_theta
        np.testing.assert_allclose(est, [kappa * (1 - (1 - beta) ** n)], rtol=1e-9)


def test_curvature_estimator_holds_and_disables() -> None:
    params = CurvatureEstimatorParams()
    est = a(0.004, 0.004)
    # row 0: no previous sample, row 1: below min_speed -> both held
    out = estimate_lane_curvature(
        est,
        a(0.3, 0.3),
        a(0.0, 0.0),
        a(0.1, 0.1),
        a(20.0, 1.0),
        np.array([False, True]),
        0.05,
        L,
        params,
    )
    np.testing.assert_array_equal(out, est)
    off = CurvatureEstimatorParams(enabled=False)
    out = estimate_lane_curvature(
        est,
        a(0.3, 0.3),
        a(0.0, 0.0),
        a(0.1, 0.1),
        a(20.0, 20.0),
        np.array([True, True]),
        0.05,
        L,
        off,
    )
    np.testing.assert_array_equal(out, 0.0)
    # a huge heading jump is clipped to max_curvature before filtering
    out = estimate_lane_curvature(
        a(0.0), a(-1.0), a(0.0), a(0.0), a(20.0), np.array([True]), 0.05, L, params
    )
    np.testing.assert_allclose(out, [params.max_curvature * 0.05 / 1.05])


@pytest.mark.parametrize(
    ("cls", "kwargs"),
    [
        (PurePursuitParams, {"l_min": 0.0}),
        (PurePursuitParams, {"l_min": 10.0, "l_max": 5.0}),
        (PurePursuitParams, {"k_v": -1.0}),
        (StanleyParams, {"k": 0.0}),
        (StanleyParams, {"k_soft": float("nan")}),
        (KinematicParams, {"preview": -3.0}),
        (CurvatureEstimatorParams, {"time_constant": 0.0}),
    ],
)
def test_params_validated(cls: type, kwargs: dict[str, float]) -> None:
    with pytest.raises(ConfigError):
        cls(**kwargs)
