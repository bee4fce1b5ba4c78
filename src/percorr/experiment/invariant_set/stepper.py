"""The one-step map ``F`` of the closed loop under ``h*``, on the world as stepping engine.

:func:`consistent_start` completes states ``(N, 7)`` with chassis ``(N, 6)`` and controller
memory the same way every time; :class:`WorldStepper` (cached worlds, chunks of at most
16384 rows) and :func:`one_step` map states ``(N, 7)`` to next states ``(N, 7)`` one
``DT`` later under a lead acceleration [m/s^2], a PID integral [m] and optional pedal extremes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np

from percorr.control import ControllerMemory, make_controller
from percorr.control.lateral import add_curvature, steer_from_delta
from percorr.errors import ConfigError
from percorr.perception.perfect import perfect_observer
from percorr.sim.scenario import Scenario
from percorr.sim.track import Track
from percorr.sim.vehicle import MODEL3, VehicleParams
from percorr.sim.world import DT, World
from percorr.types import (
    BRAKE,
    D_F,
    D_L,
    P_E,
    P_F,
    STATE_DIM,
    THETA,
    THROTTLE,
    V_E,
    V_F,
    FloatArray,
    lead_seen,
)

_CHUNK: Final = 16384  # rows per world batch

Pedals = Literal["controller", "brake", "throttle"]


@dataclass(frozen=True)
class StartState:
    """What :func:`consistent_start` adds to states ``(N, 7)`` on one track."""

    ego: FloatArray  # (N, 6) chassis: x, y, yaw, v_x, v_y, yaw_rate
    memory: ControllerMemory
    delta: FloatArray  # (N,) [rad] road-wheel angle the controller will command


def consistent_start(
    x: FloatArray,
    controller: str,
    track: Track,
    integral: FloatArray | float = 0.0,
    vehicle: VehicleParams = MODEL3,
    dt: float = DT,
) -> StartState:
    """Chassis and controller memory consistent with states ``x (N, 7)`` (package docstring).

    ``integral`` ``(N,)`` or scalar [m] is the PID integral (a free disturbance).
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    ctrl = make_controller(controller)
    p = ctrl.params
    s, d, th = x[:, P_E], x[:, D_L], x[:, THETA]
    v = np.maximum(x[:, V_E], 0.0)
    kappa = track.curvature_at(s)
    delta = add_curvature(ctrl.lateral.steering_angle(th, d, v, p.wheelbase), kappa, p.wheelbase)
    delta = -steer_from_delta(delta, p.max_steer) * p.max_steer  # the steer clip, as applied
    tan_d = np.tan(delta)
    beta = np.arctan(vehicle.cg_to_rear * tan_d / vehicle.wheelbase)
    xw, yw = track.to_world(s, d)
    ego = np.empty((n, 6))
    ego[:, 0], ego[:, 1] = xw, yw
    ego[:, 2] = track.heading_at(s) + th
    ego[:, 3] = v * np.cos(beta)
    ego[:, 4] = v * np.sin(beta)
    ego[:, 5] = v * np.cos(beta) * tan_d / vehicle.wheelbase
    seen = lead_seen(perfect_observer(x))
    memory = ControllerMemory(
        set_speed=np.full(n, p.set_speed),
        curvature=kappa,
        prev_theta=th - v * dt * (tan_d / p.wheelbase - kappa),
        prev_delta=delta,
        speed_integral=np.broadcast_to(np.asarray(integral, dtype=np.float64), (n,)),
        prev_speed=v,
        prev_d_f=np.where(seen, x[:, D_F] - (x[:, V_F] - v) * dt, 0.0),
        lead_speed=np.where(seen, np.maximum(x[:, V_F], 0.0), v),
        lead_age=np.where(seen, 5, 0).astype(np.int64),
        steps=np.full(n, 5, dtype=np.int64),
    )
    return StartState(ego=ego, memory=memory, delta=delta)


class WorldStepper:
    """The world used as a stepping engine for :func:`one_step`.

    Worlds are cached per track and batch size (powers of two up to 16384 rows); any
    number of states is stepped in chunks.
    """

    def __init__(self, vehicle: VehicleParams = MODEL3, dt: float = DT) -> None:
        self.vehicle = vehicle
        self.dt = dt
        self._cache: dict[tuple[str, int], World] = {}

    def world(self, track: str, rows: int = _CHUNK) -> World:
        """A cached world on ``track`` with at least ``min(rows, _CHUNK)`` rows."""
        size = min(_CHUNK, max(64, 1 << max(0, int(rows) - 1).bit_length()))
        key = (track, size)
        if key not in self._cache:
            sc = Scenario(name="invariant", track=track)
            self._cache[key] = World([sc] * size, vehicle=self.vehicle, dt=self.dt)
        return self._cache[key]

    def step(
        self,
        x: FloatArray,
        controller: str,
        track: str,
        *,
        lead_accel: FloatArray | float = 0.0,
        integral: FloatArray | float = 0.0,
        pedals: Pedals = "controller",
        v_f_max: float = math.inf,
    ) -> FloatArray:
        """See :func:`one_step`."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != STATE_DIM:
            raise ConfigError(f"states must have shape (N, {STATE_DIM}), got {x.shape}")
        if pedals not in ("controller", "brake", "throttle"):
            raise ConfigError(f"pedals must be controller, brake or throttle, got {pedals!r}")
        n = x.shape[0]
        dt = self.dt
        world = self.world(track, n)
        size = world.batch
        trk = world.tracks[0]
        ctrl = make_controller(controller)
        acc = np.broadcast_to(np.asarray(lead_accel, dtype=np.float64), (n,))
        integ = np.broadcast_to(np.asarray(integral, dtype=np.float64), (n,))
        out = np.empty_like(x)
        for lo in range(0, n, size):
            hi = min(n, lo + size)
            rows = np.arange(lo, hi)
            pad = np.concatenate([rows, np.full(size - rows.size, lo, dtype=np.int64)])
            xs = x[pad]
            start = consistent_start(xs, controller, trk, integ[pad], self.vehicle, dt)
            world.reset(0)
            world.ego = start.ego
            world.lead_s = xs[:, P_E] + xs[:, D_F]
            world.lead_v = xs[:, V_F].copy()
            v_e = np.maximum(xs[:, V_E], 0.0)
            u, _ = ctrl.act(perfect_observer(xs), v_e, start.memory, dt)
            if pedals == "brake":
                u[:, THROTTLE], u[:, BRAKE] = 0.0, 1.0
            elif pedals == "throttle":
                u[:, THROTTLE], u[:, BRAKE] = 1.0, 0.0
            world.step(u)
            xn = world.x
            v0 = xs[:, V_F]
            v1 = np.minimum(np.maximum(v0 + acc[pad] * dt, 0.0), np.maximum(v_f_max, v0))
            lead_s = xs[:, P_E] + xs[:, D_F] + 0.5 * (v0 + v1) * dt
            xn[:, P_F] = lead_s
            xn[:, V_F] = v1
            xn[:, D_F] = lead_s - xn[:, P_E]
            out[lo:hi] = xn[: hi - lo]
        return out


def one_step(
    x: FloatArray,
    controller: str,
    track: str,
    *,
    lead_accel: FloatArray | float = 0.0,
    integral: FloatArray | float = 0.0,
    pedals: Pedals = "controller",
    v_f_max: float = math.inf,
    stepper: WorldStepper | None = None,
) -> FloatArray:
    """The one-step map ``F``: states ``(N, 7)`` -> next states ``(N, 7)`` under ``h*``.

    Each row is completed by :func:`consistent_start` (PID integral ``integral`` (N,) [m]),
    ``controller`` acts on ``h*(x)``, the world steps the ego on ``track`` (dynamic single-track
    model) and the lead moves along the lane with acceleration ``lead_accel`` (N,) [m/s^2], its
    speed kept in ``[0, v_f_max]`` and its station advanced by the trapezoid, as the world moves
    its lead. ``d_F`` is authoritative: the lead starts at ``p_E + d_F``. ``pedals="brake"`` or
    ``"throttle"`` replaces the controller's pedals by full brake or full throttle (the steering
    stays the controller's). Pass a :class:`WorldStepper` to reuse its worlds across calls.
    """
    engine = stepper if stepper is not None else WorldStepper()
    return engine.step(
        x,
        controller,
        track,
        lead_accel=lead_accel,
        integral=integral,
        pedals=pedals,
        v_f_max=v_f_max,
    )
