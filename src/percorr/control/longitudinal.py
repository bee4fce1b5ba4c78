"""Longitudinal control pieces: RSS safe distance, speed PID, lead-speed estimator, pedal map.

All functions are pure and batched over a leading axis ``B``; speeds are ``[m/s]``, gaps ``[m]``,
accelerations ``[m/s^2]`` and the PID command is a desired acceleration ``[m/s^2]``.

The RSS safe longitudinal distance (Shalev-Shwartz, Shammah and Shashua, 2017, Definition 1) is
the bumper-to-bumper gap a rear car needs so that, if the front car brakes at up to
``a_brake_max`` and the rear car keeps accelerating at up to ``a_accel`` for the response time
``rho`` and then brakes at least at ``a_brake_min``, the two never touch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from percorr.control._checks import check_number, is_finite_number
from percorr.errors import ConfigError
from percorr.types import BoolArray, FloatArray, IntArray

__all__ = [
    "LeadEstimate",
    "LeadEstimatorParams",
    "PIDParams",
    "PIDStep",
    "RSSParams",
    "estimate_lead_speed",
    "pedals_from_acceleration",
    "pid_step",
    "rss_braking",
    "rss_max_speed",
    "rss_min_gap",
]

_AGE_CAP = 1 << 40  # lead-track ages saturate here (never reached in practice)


def _check(name: str, value: float, *, positive: bool = True) -> None:
    check_number(name, value, positive=positive)


@dataclass(frozen=True)
class RSSParams:
    """Parameters of the RSS safe longitudinal distance (common values from the RSS paper)."""

    response_time: float = 1.0  # [s] rho, the rear car's response time
    a_accel: float = 3.5  # [m/s^2] worst acceleration of the rear car during rho
    a_brake_min: float = 4.0  # [m/s^2] braking the rear car is sure to apply after rho
    a_brake_max: float = 8.0  # [m/s^2] hardest braking of the front car

    def __post_init__(self) -> None:
        _check("response_time", self.response_time, positive=False)
        _check("a_accel", self.a_accel, positive=False)
        _check("a_brake_min", self.a_brake_min)
        _check("a_brake_max", self.a_brake_max)


def rss_min_gap(
    v_rear: FloatArray | float, v_front: FloatArray | float, params: RSSParams | None = None
) -> FloatArray:
    """RSS minimum safe bumper-to-bumper gap ``(B,) [m]`` for speeds ``(B,) [m/s]``.

    ``max(0, v_r rho + a_acc rho^2 / 2 + (v_r + rho a_acc)^2 / (2 a_brake_min)
    - v_f^2 / (2 a_brake_max))``. Negative speeds are treated as zero.
    """
    p = params or RSSParams()
    v_r = np.maximum(np.asarray(v_rear, dtype=np.float64), 0.0)
    v_f = np.maximum(np.asarray(v_front, dtype=np.float64), 0.0)
    rho = p.response_time
    gap = (
        v_r * rho
        + 0.5 * p.a_accel * rho**2
        + (v_r + rho * p.a_accel) ** 2 / (2.0 * p.a_brake_min)
        - v_f**2 / (2.0 * p.a_brake_max)
    )
    return np.asarray(np.maximum(gap, 0.0))


def rss_max_speed(
    gap: FloatArray | float, v_front: FloatArray | float, params: RSSParams | None = None
) -> FloatArray:
    """Largest rear speed ``(B,) [m/s]`` whose RSS minimum gap does not exceed ``gap`` (B,) [m].

    Inverts :func:`rss_min_gap` in ``v_r``: with ``w = v_r + rho a_acc`` the condition is the
    quadratic ``w^2 / (2 a_brake_min) + rho w = G``, ``G = gap + a_acc rho^2 / 2
    + v_f^2 / (2 a_brake_max)``, so ``w = a_brake_min (sqrt(rho^2 + 2 G / a_brake_min) - rho)``
    and the speed is ``max(0, w - rho a_acc)`` (zero for a negative gap).
    """
    p = params or RSSParams()
    g = np.asarray(gap, dtype=np.float64)
    v_f = np.maximum(np.asarray(v_front, dtype=np.float64), 0.0)
    rho, b = p.response_time, p.a_brake_min
    big_g = g + 0.5 * p.a_accel * rho**2 + v_f**2 / (2.0 * p.a_brake_max)
    w = b * (np.sqrt(np.maximum(rho**2 + 2.0 * big_g / b, 0.0)) - rho)
    return np.asarray(np.where(g >= 0.0, np.maximum(w - rho * p.a_accel, 0.0), 0.0))


def rss_braking(
    gap: FloatArray,
    v_rear: FloatArray,
    v_front: FloatArray,
    params: RSSParams,
    stop_margin: float,
) -> tuple[BoolArray, FloatArray]:
    """RSS proper response: ``(active (B,) bool, deceleration (B,) [m/s^2])``.

    ``active`` is ``gap < rss_min_gap(v_rear, v_front)``: the safe distance is violated and the
    rear car must brake. The deceleration is at least ``a_brake_min``, and more if needed to stop
    ``stop_margin`` short of where the front car would stop braking at ``a_brake_max``:
    ``v_r^2 / (2 (gap - stop_margin + v_f^2 / (2 a_brake_max)))`` (infinite if no room is left).
    """
    gap = np.asarray(gap, dtype=np.float64)
    v_r = np.maximum(np.asarray(v_rear, dtype=np.float64), 0.0)
    v_f = np.maximum(np.asarray(v_front, dtype=np.float64), 0.0)
    active = np.asarray(gap < rss_min_gap(v_r, v_f, params))
    room = gap - stop_margin + v_f**2 / (2.0 * params.a_brake_max)
    safe_room = np.where(room > 0.0, room, 1.0)
    needed = np.where(room > 0.0, v_r**2 / (2.0 * safe_room), np.inf)
    return active, np.asarray(np.maximum(needed, params.a_brake_min))


@dataclass(frozen=True)
class PIDParams:
    """Speed PID producing a desired acceleration ``u = kp e + ki I - kd dv/dt``, clipped.

    ``e`` is the speed error [m/s], ``I`` its integral [m], and the derivative acts on the
    measured speed (no kick when the target speed jumps). Anti-windup: the integral is frozen
    while the output is saturated in the direction the error pushes, and clamped to
    ``+-integral_limit``.
    """

    kp: float = 1.0  # [1/s]
    ki: float = 0.2  # [1/s^2]
    kd: float = 0.1  # [-] (acceleration feedback)
    u_min: float = -5.0  # [m/s^2] strongest braking the PID may ask for
    u_max: float = 3.0  # [m/s^2] strongest acceleration the PID may ask for
    integral_limit: float = 10.0  # [m] bound on |I|

    def __post_init__(self) -> None:
        _check("kp", self.kp, positive=False)
        _check("ki", self.ki, positive=False)
        _check("kd", self.kd, positive=False)
        _check("integral_limit", self.integral_limit, positive=False)
        finite = is_finite_number(self.u_min) and is_finite_number(self.u_max)
        if not (finite and self.u_min < self.u_max):
            raise ConfigError(f"need finite u_min < u_max, got {self.u_min!r}, {self.u_max!r}")


class PIDStep(NamedTuple):
    """:func:`pid_step` result: clipped command ``(B,) [m/s^2]``, new integral ``(B,) [m]``."""

    command: FloatArray
    integral: FloatArray


def pid_step(
    error: FloatArray,
    speed: FloatArray,
    prev_speed: FloatArray,
    has_prev: BoolArray,
    integral: FloatArray,
    dt: float,
    params: PIDParams,
    hold: BoolArray | None = None,
) -> PIDStep:
    """One PID step on the speed error ``(B,) [m/s]``.

    ``speed``/``prev_speed`` (B,) [m/s] give the derivative term where ``has_prev`` (B,) is true
    (zero elsewhere). ``hold`` (B,) bool freezes the integral where another law overrides the
    output (e.g. RSS braking). The integral is updated with ``I + e dt`` unless that would push
    a saturated output further into saturation.
    """
    error = np.asarray(error, dtype=np.float64)
    accel = np.where(has_prev, (speed - prev_speed) / dt, 0.0)
    candidate = np.clip(integral + error * dt, -params.integral_limit, params.integral_limit)
    raw = params.kp * error + params.ki * candidate - params.kd * accel
    winding = ((raw > params.u_max) & (error > 0.0)) | ((raw < params.u_min) & (error < 0.0))
    if hold is not None:
        winding = winding | hold
    new_integral = np.where(winding, integral, candidate)
    command = params.kp * error + params.ki * new_integral - params.kd * accel
    return PIDStep(np.asarray(np.clip(command, params.u_min, params.u_max)), new_integral)


def pedals_from_acceleration(
    accel: FloatArray, max_accel: float, max_brake_decel: float
) -> tuple[FloatArray, FloatArray]:
    """Throttle and brake ``(B,)`` in [0, 1] for desired accelerations ``(B,) [m/s^2]``.

    ``throttle = a / max_accel`` for ``a > 0``, ``brake = -a / max_brake_decel`` for ``a < 0``.
    """
    accel = np.asarray(accel, dtype=np.float64)
    throttle = np.clip(accel / max_accel, 0.0, 1.0) + 0.0  # + 0.0 turns -0.0 into 0.0
    brake = np.clip(-accel / max_brake_decel, 0.0, 1.0) + 0.0
    return np.asarray(throttle), np.asarray(brake)


@dataclass(frozen=True)
class LeadEstimatorParams:
    """Lead-speed estimator: finite difference of ``d_F`` plus ego speed, low-pass filtered."""

    time_constant: float = 0.25  # [s] first-order low-pass time constant
    max_jump: float = 5.0  # [m] a larger change of d_F in one step starts a new track

    def __post_init__(self) -> None:
        _check("time_constant", self.time_constant, positive=False)
        _check("max_jump", self.max_jump)


class LeadEstimate(NamedTuple):
    """Result of :func:`estimate_lead_speed`, all ``(B,)``."""

    speed: FloatArray  # [m/s] lead-speed estimate (ego speed where no lead is tracked)
    age: IntArray  # steps the current lead has been tracked, 0 = no lead
    prev_d_f: FloatArray  # [m] d_F to difference against next step


def estimate_lead_speed(
    d_f: FloatArray,
    seen: BoolArray,
    v_e: FloatArray,
    prev_d_f: FloatArray,
    prev_speed: FloatArray,
    age: IntArray,
    dt: float,
    params: LeadEstimatorParams,
) -> LeadEstimate:
    """Update the lead-speed estimate from ``d_F`` (B,) [m] and the ego speed ``v_e`` (B,) [m/s].

    The raw estimate is ``v_e + (d_f - prev_d_f) / dt``. A track (re)starts when a lead is seen
    after none was, or when ``d_F`` jumps by more than ``max_jump``: the first step assumes the
    lead moves at ego speed, the second takes the raw estimate as is, and later steps filter it,
    ``v <- v + beta (raw - v)`` with ``beta = dt / (time_constant + dt)``. Estimates are clipped
    at zero (leads do not reverse). Where no lead is seen the estimate is the ego speed.
    """
    d_f = np.asarray(d_f, dtype=np.float64)
    tracked = seen & (age > 0) & (np.abs(d_f - prev_d_f) <= params.max_jump)
    raw = v_e + (d_f - prev_d_f) / dt
    beta = dt / (params.time_constant + dt)
    filtered = np.where(age == 1, raw, prev_speed + beta * (raw - prev_speed))
    speed = np.where(tracked, filtered, v_e)
    new_age = np.where(tracked, np.minimum(age + 1, _AGE_CAP), np.where(seen, 1, 0))
    new_prev = np.where(seen, d_f, 0.0)
    return LeadEstimate(
        np.asarray(np.maximum(speed, 0.0)), new_age.astype(np.int64), np.asarray(new_prev)
    )
