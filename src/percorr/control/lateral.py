"""Lateral (steering) laws: pure, batched functions of the lane-frame observation.

Every law maps the relative heading ``theta`` (B,) [rad] (positive: pointing left of the lane),
the lateral offset ``d_l`` (B,) [m] (positive: left of the lane centre) and the speed ``v`` (B,)
[m/s] to a road-wheel angle ``delta`` (B,) [rad] with the ISO sign (positive turns *left*). The
lane is taken as locally straight: the observation carries no curvature, so on an arc each law
alone settles off-centre, towards the outside of the bend (offsets given per law below). The
controllers add :func:`estimate_lane_curvature` as a feed-forward, which removes that offset.

Default gains favour damping over stiffness: on a dynamic single-track car the yaw and tyre lag
leave less damping than the kinematic figures quoted below (roughly 0.45-0.6 at 20 m/s for a
Model-3-like car), so the laws are kept soft and the curve is handled by the feed-forward.

The offset and heading are those of the vehicle's reference point, which the laws treat as the
rear axle (pure pursuit and the kinematic law) or as the point ``front_axle`` behind the front
axle (Stanley). :func:`steer_from_delta` turns ``delta`` into CARLA's steer command
(negative = left).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from percorr.control._checks import check_number
from percorr.errors import ConfigError
from percorr.types import BoolArray, FloatArray, wrap_to_pi

__all__ = [
    "CurvatureEstimatorParams",
    "KinematicParams",
    "LateralLaw",
    "PurePursuitParams",
    "StanleyParams",
    "add_curvature",
    "estimate_lane_curvature",
    "kinematic_steering",
    "lookahead_distance",
    "pure_pursuit",
    "stanley",
    "steer_from_delta",
]

# The cubic of the kinematic law is a function of station: headings beyond this are clipped.
_MAX_CUBIC_HEADING = np.pi / 3.0  # [rad]


def _positive(name: str, value: float) -> None:
    check_number(name, value, positive=True)


def _non_negative(name: str, value: float) -> None:
    check_number(name, value, positive=False)


class LateralLaw(Protocol):
    """A steering law with its parameters: ``steering_angle(theta, d_l, v, wheelbase) -> delta``."""

    @property
    def law(self) -> str: ...

    def steering_angle(
        self, theta: FloatArray, d_l: FloatArray, v: FloatArray, wheelbase: float
    ) -> FloatArray: ...


@dataclass(frozen=True)
class PurePursuitParams:
    """Pure pursuit with a speed-scheduled lookahead ``l_d = clip(k_v v + l_min, l_min, l_max)``.

    Linearised about the centre line the closed loop of the kinematic car is
    ``d'' + (2 v / l_d) d' + (2 v^2 / l_d^2) d = 0``: damping ratio 1/sqrt(2) for any lookahead,
    natural frequency ``sqrt(2) v / l_d``. On an arc of curvature ``kappa`` it settles near
    ``d = -kappa l_d^2 / 2`` (0.47 m at 20 m/s, ``l_d = 11 m``, on a 130 m radius).
    """

    k_v: float = 0.35  # [s] lookahead growth with speed
    l_min: float = 4.0  # [m] lookahead at standstill
    l_max: float = 20.0  # [m] longest lookahead

    def __post_init__(self) -> None:
        _non_negative("k_v", self.k_v)
        _positive("l_min", self.l_min)
        _positive("l_max", self.l_max)
        if self.l_max < self.l_min:
            raise ConfigError(f"l_max ({self.l_max}) must be >= l_min ({self.l_min})")

    @property
    def law(self) -> str:
        return "pure_pursuit"

    def steering_angle(
        self, theta: FloatArray, d_l: FloatArray, v: FloatArray, wheelbase: float
    ) -> FloatArray:
        return pure_pursuit(theta, d_l, v, wheelbase, self)


@dataclass(frozen=True)
class StanleyParams:
    """Stanley: heading alignment plus ``atan(k e / (k_soft + v))`` on the front-axle error.

    ``k_heading`` < 1 softens the heading term, whose unit gain makes the original law too stiff
    at highway speed. Linearised (kinematic car, small angles) the closed loop is
    ``d'' + (v/L)(k_heading + k l_f / (k_soft + v)) d' + (v^2/L) k / (k_soft + v) d = 0``; at
    20 m/s with the defaults the damping ratio is 0.77 and the settled offset on a 130 m radius
    is ``-L (k_soft + v) kappa / k`` = -0.46 m.
    """

    k: float = 1.0  # [m/s per m] gain on the cross-track error
    k_soft: float = 1.0  # [m/s] softening speed (keeps the law finite at standstill)
    front_axle: float = 1.44  # [m] from the reference point forward to the front axle
    k_heading: float = 0.5  # [-] weight of the heading term (1 in the original law)

    def __post_init__(self) -> None:
        _positive("k", self.k)
        _non_negative("k_heading", self.k_heading)
        _positive("k_soft", self.k_soft)
        _non_negative("front_axle", self.front_axle)

    @property
    def law(self) -> str:
        return "stanley"

    def steering_angle(
        self, theta: FloatArray, d_l: FloatArray, v: FloatArray, wheelbase: float
    ) -> FloatArray:
        return stanley(theta, d_l, v, self)


@dataclass(frozen=True)
class KinematicParams:
    """Kinematic law: follow the cubic that rejoins the centre line tangentially at ``preview``.

    Linearised the closed loop is ``d'' + (4 v / l) d' + (6 v^2 / l^2) d = 0``: damping ratio
    ``2 / sqrt(6)`` = 0.82, natural frequency ``sqrt(6) v / l``. On an arc it settles at
    ``d = -kappa l^2 / 6`` (-0.62 m for the default preview on a 130 m radius).
    """

    preview: float = 22.0  # [m] station ahead at which the path rejoins the centre line

    def __post_init__(self) -> None:
        _positive("preview", self.preview)

    @property
    def law(self) -> str:
        return "kinematic"

    def steering_angle(
        self, theta: FloatArray, d_l: FloatArray, v: FloatArray, wheelbase: float
    ) -> FloatArray:
        return kinematic_steering(theta, d_l, wheelbase, self)


def lookahead_distance(v: FloatArray, params: PurePursuitParams) -> FloatArray:
    """``(B,) [m]``: ``clip(k_v * v + l_min, l_min, l_max)`` for speeds ``v`` (B,) [m/s]."""
    v = np.asarray(v, dtype=np.float64)
    return np.asarray(np.clip(params.k_v * v + params.l_min, params.l_min, params.l_max))


def pure_pursuit(
    theta: FloatArray, d_l: FloatArray, v: FloatArray, wheelbase: float, params: PurePursuitParams
) -> FloatArray:
    """Pure pursuit road-wheel angle ``(B,) [rad]`` (positive = left).

    The target is the lane-centre point ``l_d`` ahead of the vehicle's station; relative to the
    vehicle it lies at ``(l_d, -d_l)`` in the lane frame, rotated by ``-theta`` into the vehicle
    frame. With ``alpha`` the bearing of the target and ``chord = hypot(l_d, d_l)`` its distance,
    the arc through it from the rear axle has curvature ``2 sin(alpha) / chord``, so
    ``delta = atan(2 L sin(alpha) / chord)`` (the chord equals ``l_d`` up to second order).
    """
    theta = wrap_to_pi(theta)
    d_l = np.asarray(d_l, dtype=np.float64)
    l_d = lookahead_distance(v, params)
    x_t = l_d * np.cos(theta) - d_l * np.sin(theta)
    y_t = -l_d * np.sin(theta) - d_l * np.cos(theta)
    alpha = np.arctan2(y_t, x_t)
    chord = np.hypot(l_d, d_l)
    return np.asarray(np.arctan(2.0 * wheelbase * np.sin(alpha) / chord))


def stanley(theta: FloatArray, d_l: FloatArray, v: FloatArray, params: StanleyParams) -> FloatArray:
    """Stanley road-wheel angle ``(B,) [rad]``: ``delta = -theta + atan(k e / (k_soft + v))``.

    ``e = -(d_l + front_axle * sin(theta))`` is the cross-track error of the front axle, signed
    so that ``e > 0`` when the axle is right of the centre line (and the car must turn left).
    Speeds below zero are treated as zero.
    """
    theta = wrap_to_pi(theta)
    d_l = np.asarray(d_l, dtype=np.float64)
    v = np.maximum(np.asarray(v, dtype=np.float64), 0.0)
    e = -(d_l + params.front_axle * np.sin(theta))
    return np.asarray(-params.k_heading * theta + np.arctan(params.k * e / (params.k_soft + v)))


def kinematic_steering(
    theta: FloatArray, d_l: FloatArray, wheelbase: float, params: KinematicParams
) -> FloatArray:
    """Kinematic (geometric) road-wheel angle ``(B,) [rad]``, independent of speed.

    In the lane frame (station ``s`` ahead of the car, lateral ``y``) take the cubic
    ``y(s) = d + t s + a s^2 + b s^3`` with ``t = tan(theta)`` that starts at the car with its
    heading and meets the centre line with zero slope at ``s = l`` (the preview):
    ``a = -(3 d + 2 l t) / l^2``. The car steers onto the curvature of that cubic at ``s = 0``,
    ``kappa = 2 a / (1 + t^2)^(3/2)``, so ``delta = atan(L kappa)``. Headings are clipped to
    ``+-60 deg`` first (the cubic cannot describe a car pointing across the lane).
    """
    theta = np.clip(wrap_to_pi(theta), -_MAX_CUBIC_HEADING, _MAX_CUBIC_HEADING)
    d_l = np.asarray(d_l, dtype=np.float64)
    t = np.tan(theta)
    length = params.preview
    a = -(3.0 * d_l + 2.0 * length * t) / length**2
    kappa = 2.0 * a / (1.0 + t * t) ** 1.5
    return np.asarray(np.arctan(wheelbase * kappa))


def steer_from_delta(delta: FloatArray, max_steer: float) -> FloatArray:
    """CARLA steer ``(B,)`` in [-1, 1] from road-wheel angles ``(B,) [rad]``: ``-delta/max_steer``.

    Negative steer turns left, so a positive (leftward) ``delta`` gives a negative command.
    """
    delta = np.asarray(delta, dtype=np.float64)
    return np.asarray(np.clip(-delta / max_steer, -1.0, 1.0) + 0.0)


@dataclass(frozen=True)
class CurvatureEstimatorParams:
    """Lane-curvature estimate from the heading balance, added to any law as a feed-forward.

    The laws read the lane as straight; on an arc they would settle off-centre. Lane-frame
    kinematics ``theta' = v tan(delta) / L - v kappa`` tell the curvature from the heading rate
    and the steering angle applied, and steering with ``tan(delta) = tan(delta_law) + L kappa``
    makes each law work relative to the arc (for pure pursuit: the target placed on the arc, to
    first order). In steady state the law's own term then vanishes.
    """

    enabled: bool = True
    time_constant: float = 1.0  # [s] low-pass time constant of the estimate
    max_curvature: float = 0.02  # [1/m] bound on |raw| and |estimate| (radius 50 m)
    min_speed: float = 3.0  # [m/s] below this speed the estimate is held

    def __post_init__(self) -> None:
        _positive("time_constant", self.time_constant)
        _non_negative("max_curvature", self.max_curvature)
        _positive("min_speed", self.min_speed)


def estimate_lane_curvature(
    estimate: FloatArray,
    theta: FloatArray,
    prev_theta: FloatArray,
    prev_delta: FloatArray,
    v: FloatArray,
    has_prev: BoolArray,
    dt: float,
    wheelbase: float,
    params: CurvatureEstimatorParams,
) -> FloatArray:
    """Updated lane-curvature estimate ``(B,) [1/m]`` (positive: lane turns left).

    ``raw = tan(prev_delta) / L - wrap(theta - prev_theta) / (v dt)`` from the road-wheel angle
    applied over the last step ``prev_delta`` (B,) [rad], the headings ``theta``, ``prev_theta``
    (B,) [rad] and the speed ``v`` (B,) [m/s]; clipped to ``+-max_curvature`` and low-pass
    filtered, ``k <- k + beta (raw - k)``, ``beta = dt / (time_constant + dt)``. Held where
    ``has_prev`` is false or ``v < min_speed``; zero when the estimator is disabled.
    """
    estimate = np.asarray(estimate, dtype=np.float64)
    if not params.enabled:
        return np.zeros_like(estimate)
    v = np.asarray(v, dtype=np.float64)
    ok = np.asarray(has_prev, dtype=bool) & (v >= params.min_speed)
    v_safe = np.where(ok, v, 1.0)
    raw = np.tan(prev_delta) / wheelbase - wrap_to_pi(theta - prev_theta) / (v_safe * dt)
    raw = np.clip(raw, -params.max_curvature, params.max_curvature)
    beta = dt / (params.time_constant + dt)
    new = np.where(ok, estimate + beta * (raw - estimate), estimate)
    return np.asarray(np.clip(new, -params.max_curvature, params.max_curvature))


def add_curvature(delta: FloatArray, kappa: FloatArray, wheelbase: float) -> FloatArray:
    """Road-wheel angle ``(B,) [rad]`` whose kinematic curvature is ``tan(delta) / L + kappa``."""
    delta = np.asarray(delta, dtype=np.float64)
    return np.asarray(np.arctan(np.tan(delta) + wheelbase * np.asarray(kappa, dtype=np.float64)))
