"""What the car knows about its own motion, and sets of states moved through it by one step.

The chassis of the ego (body-frame speeds ``v_x, v_y`` and yaw rate) evolves from the applied
controls alone: on a flat road it does not depend on where the car is on the lane. A
:class:`ChassisTracker` therefore replays a vehicle model from the start of the episode, when the
car drives straight (``v_y = 0``, yaw rate 0, speed from odometry), with the controls the
controller applied, and rescales its speed to odometry after every step. It plays the part of a
yaw-rate gyro: the displacement ``(dx, dy)`` and the yaw change ``dpsi`` of one step, in the body
frame at the step's start, for the applied controls or for any candidate controls. It never
reads the true state.

The vehicle model reaches the runtime through the small :class:`ChassisModel` protocol: a time
step ``dt`` and a batched ``step(state, controls)`` on the 6-column chassis state ``(x, y, yaw,
v_x, v_y, yaw_rate)`` (metres, radians, m/s, rad/s; body-frame speeds) with CARLA controls
``(throttle, brake, steer)``. percorr's own world supplies
:class:`percorr.sim.vehicle.Chassis`; a user brings the model of their car.

What one step does to lane-frame coordinates (:func:`lane_step`), for a car at offset ``d`` and
relative heading ``theta`` on a lane of curvature ``kappa``:

* ``theta' = theta + dpsi - kappa ds``, ``ds ~ (dx cos theta - dy sin theta) / (1 - kappa d)``
  the station advance;
* ``d' = d + dx sin theta + dy cos theta - kappa X^2 / 2`` to second order, ``X`` the
  displacement along the lane.

The curvature is not known to the car; it lies in ``[-kappa_max, kappa_max]`` (the bound ``R``
was computed for, ``1/150 1/m`` on T1-T3). :func:`propagate_box` moves a box of
``(theta, d_L, d_F)`` through one step for every curvature in that range, every lead speed in
``[0, v_F_max]`` and every lead acceleration in ``[-8, 3.5] m/s^2`` (R's assumptions), so that
if the true state was in the box before the step it is in the propagated box after it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from percorr.errors import ConfigError
from percorr.types import LANE_WIDTH, MAX_CURVATURE, FloatArray, IntArray

__all__ = ["ChassisModel", "ChassisTracker", "MotionBounds", "lane_step", "propagate_box"]


@dataclass(frozen=True)
class MotionBounds:
    """What the car assumes about the road and the lead (the invariant set's assumptions)."""

    kappa_max: float = MAX_CURVATURE  # [1/m] largest |lane curvature| (R's tracks T1-T3)
    lead_brake: float = 8.0  # [m/s^2] hardest lead braking (RSS a_brake_max, as in R)
    lead_accel: float = 3.5  # [m/s^2] strongest lead acceleration (RSS a_accel, as in R)
    lead_speed_max: float = 30.0  # [m/s] fastest lead (R's v_F bound)
    lane_width: float = LANE_WIDTH  # [m]
    slack: float = 1e-3  # [m] and [rad]: rounding and the neglected third-order terms

    def __post_init__(self) -> None:
        for name in ("kappa_max", "lead_brake", "lead_accel", "lead_speed_max", "slack"):
            if not getattr(self, name) >= 0.0:
                raise ConfigError(f"MotionBounds.{name} must be >= 0")
        if self.kappa_max * 0.5 * self.lane_width >= 1.0:
            raise ConfigError("kappa_max * L / 2 must be below 1")

    @property
    def station_factor(self) -> float:
        """``1 / (1 - kappa_max L / 2)``: the largest station rate per unit of travel."""
        return 1.0 / (1.0 - self.kappa_max * 0.5 * self.lane_width)


class ChassisModel(Protocol):
    """A vehicle model the runtime can replay (see the module docstring).

    ``step`` maps chassis states ``(N, 6)`` ``(x, y, yaw, v_x, v_y, yaw_rate)`` and controls
    ``(N, 3)`` ``(throttle, brake, steer)`` to the states ``dt`` seconds later, ``(N, 6)``.
    """

    @property
    def dt(self) -> float: ...

    def step(self, state: FloatArray, controls: FloatArray) -> FloatArray: ...


@dataclass
class ChassisTracker:
    """Replays the ego chassis from the applied controls (see the module docstring).

    ``model`` is the car's :class:`ChassisModel`; ``state`` is ``(B, 6)`` in its layout, with
    position and yaw kept at 0 (only the body-frame motion matters).
    """

    model: ChassisModel
    state: FloatArray = field(default_factory=lambda: np.zeros((0, 6)))

    @property
    def dt(self) -> float:
        """[s] the model's time step."""
        return float(self.model.dt)

    def reset(self, v_e: FloatArray) -> None:
        """Start ``B`` cars driving straight at the odometry speeds ``v_e (B,)`` [m/s]."""
        v = np.asarray(v_e, dtype=np.float64)
        self.state = np.zeros((v.shape[0], 6))
        self.state[:, 3] = np.maximum(v, 0.0)

    @property
    def batch(self) -> int:
        return int(self.state.shape[0])

    def select(self, rows: IntArray) -> None:
        """Keep the scenes ``rows`` (in that order); the others leave the batch."""
        if self.state.shape[0]:
            self.state = self.state[rows]

    def displacement(self, controls: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(dx, dy, dpsi)`` of one step for controls ``(B, 3)`` or ``(B, K, 3)``, each
        ``(B,)`` or ``(B, K)`` [m, m, rad], in the body frame at the step's start; the tracker
        does not advance."""
        u = np.asarray(controls, dtype=np.float64)
        if u.shape[0] != self.batch or u.shape[-1] != 3:
            raise ConfigError(f"controls must have {self.batch} rows of 3, got {u.shape}")
        lead = u.shape[:-1]
        s = np.broadcast_to(
            self.state.reshape((self.batch,) + (1,) * (u.ndim - 2) + (6,)), (*lead, 6)
        ).reshape(-1, 6)
        nxt = self.model.step(s, u.reshape(-1, 3))
        return (
            nxt[:, 0].reshape(lead),
            nxt[:, 1].reshape(lead),
            nxt[:, 2].reshape(lead),
        )

    def advance(self, controls: FloatArray, v_e: FloatArray | None = None) -> None:
        """Step the chassis with the applied controls ``(B, 3)``; with ``v_e (B,)`` (odometry
        after the step) the speed is rescaled to it."""
        nxt = self.model.step(self.state, np.asarray(controls, dtype=np.float64))
        nxt[:, :3] = 0.0
        if v_e is not None:
            v = np.hypot(nxt[:, 3], nxt[:, 4])
            target = np.maximum(np.asarray(v_e, dtype=np.float64), 0.0)
            scale = np.where(v > 1e-9, target / np.maximum(v, 1e-9), 0.0)
            nxt[:, 3] = np.where(v > 1e-9, nxt[:, 3] * scale, target)
            nxt[:, 4] *= scale
            nxt[:, 5] *= scale
        self.state = nxt


def lane_step(
    theta: FloatArray,
    d: FloatArray,
    dx: FloatArray,
    dy: FloatArray,
    dpsi: FloatArray,
    kappa: float | FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Lane-frame ``(theta', d')`` after one step (module docstring); broadcasts."""
    ct, st = np.cos(theta), np.sin(theta)
    along = dx * ct - dy * st
    lateral = dx * st + dy * ct
    kap = np.asarray(kappa, dtype=np.float64)
    ds = along / (1.0 - kap * d)
    return theta + dpsi - kap * ds, d + lateral - 0.5 * kap * along * along


def propagate_box(
    lower: FloatArray,
    upper: FloatArray,
    dx: FloatArray,
    dy: FloatArray,
    dpsi: FloatArray,
    dt: float,
    bounds: MotionBounds = MotionBounds(),
) -> tuple[FloatArray, FloatArray]:
    """Move boxes over ``(theta, d_L, d_F)`` through one step: ``(B, 3)`` corners in and out.

    ``dx, dy, dpsi (B,)`` are the ego's motion over the step (:class:`ChassisTracker`). The
    result contains every ``lane_step`` image of the box for curvatures in
    ``[-kappa_max, kappa_max]`` (up to ``bounds.slack``), and every gap the lead can produce:
    ``d_F' = d_F + lead travel - ego station advance`` with lead travel in
    ``[0, v_F_max dt + a_accel dt^2 / 2]``.
    """
    lo = np.asarray(lower, dtype=np.float64)
    hi = np.asarray(upper, dtype=np.float64)
    k = bounds.kappa_max
    fac = bounds.station_factor
    travel = (np.abs(dx) + np.abs(dy)) * fac
    out_lo = np.empty_like(lo)
    out_hi = np.empty_like(hi)
    # heading: monotone in theta; the curvature term is bounded by k * travel
    out_lo[:, 0] = lo[:, 0] + dpsi - k * travel - bounds.slack
    out_hi[:, 0] = hi[:, 0] + dpsi + k * travel + bounds.slack
    # offset: d + dx sin(theta) + dy cos(theta), extreme at the theta ends for |theta| < pi/2
    lat_a = dx * np.sin(lo[:, 0]) + dy * np.cos(lo[:, 0])
    lat_b = dx * np.sin(hi[:, 0]) + dy * np.cos(hi[:, 0])
    bend = 0.5 * k * travel * travel + bounds.slack
    out_lo[:, 1] = lo[:, 1] + np.minimum(lat_a, lat_b) - bend
    out_hi[:, 1] = hi[:, 1] + np.maximum(lat_a, lat_b) + bend
    # gap: the lead travels between 0 and v_max dt + a dt^2 / 2; the ego advances its station
    ego_min = np.maximum(dx * np.cos(np.maximum(np.abs(lo[:, 0]), np.abs(hi[:, 0]))), 0.0) / (
        1.0 + k * 0.5 * bounds.lane_width
    ) - np.abs(dy)
    ego_max = travel
    lead_max = bounds.lead_speed_max * dt + 0.5 * bounds.lead_accel * dt * dt
    out_lo[:, 2] = lo[:, 2] - ego_max - bounds.slack
    out_hi[:, 2] = hi[:, 2] + lead_max - np.maximum(ego_min, 0.0) + bounds.slack
    return out_lo, out_hi
