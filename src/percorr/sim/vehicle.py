"""Batched single-track vehicle models with CARLA-style controls (numpy only).

State, one row per vehicle, ``(B, 6) float64``:

====  ==========  ======================================================  =====
col   name        meaning                                                 unit
====  ==========  ======================================================  =====
0     x           world x of the centre of gravity (= the body centre)    m
1     y           world y of the centre of gravity                        m
2     yaw         body heading, counter-clockwise from +x                 rad
3     v_x         body-frame forward velocity of the centre of gravity    m/s
4     v_y         body-frame lateral velocity (left positive)             m/s
5     yaw_rate    d(yaw)/dt, counter-clockwise positive                   rad/s
====  ==========  ======================================================  =====

Controls ``(B, 3) float64``: throttle in [0, 1], brake in [0, 1], steer in [-1, 1]; values
outside are clipped. As in CARLA, **negative steer turns left**: the front road-wheel angle is
``delta = -steer * max_steer`` and positive ``delta`` turns counter-clockwise.

Models (both follow Althoff and Würsching, *CommonRoad: Vehicle Models*, 2020):

* **Dynamic** (:func:`step_dynamic`): the single-track model "ST" in the speed/side-slip form,
  with no load transfer (CommonRoad's ``h_s = 0``) and linear tyres whose per-axle cornering
  stiffnesses ``C_f, C_r`` [N/rad] are given directly. With speed ``v = |(v_x, v_y)|`` and
  side-slip ``beta = atan2(v_y, v_x)``::

      alpha_f = delta - beta - l_f r / v          F_yf = C_f alpha_f
      alpha_r =       - beta + l_r r / v          F_yr = C_r alpha_r
      dv/dt    = a                                 (a from longitudinal_accel)
      dbeta/dt = (F_yf + F_yr) / (m v) - r
      dr/dt    = (l_f F_yf - l_r F_yr) / I_z
      dx/dt = v cos(yaw + beta),  dy/dt = v sin(yaw + beta),  dyaw/dt = r

  With CommonRoad's normalised stiffnesses this is ``C_f = mu C_Sf m g l_r / l`` and
  ``C_r = mu C_Sr m g l_f / l``. One classical RK4 step per ``dt`` is taken on
  ``(x, y, yaw, v, beta, r)`` (more sub-steps only when ``dt`` is too long for the lateral modes
  at the blend speed, see :func:`dynamic_substeps`; for :data:`MODEL3` at 0.05 s it is one).
* **Kinematic** (:func:`step_kinematic`): CommonRoad's kinematic single-track model about the
  centre of gravity (``ks_cog``): ``beta = atan(l_r tan(delta) / l)``, the centre of gravity moves
  at speed ``v`` along ``yaw + beta`` and ``dyaw/dt = v cos(beta) tan(delta) / l``. With the inputs
  held over a step the path is a circle, so the step is integrated exactly (closed form). Its
  ``v_y`` and ``yaw_rate`` are the algebraic values ``v sin(beta)`` and
  ``v cos(beta) tan(delta) / l``.

Low-speed blend. The dynamic model is singular at ``v = 0`` (slip angles divide by ``v``) and its
lateral modes stiffen like ``1 / v``. Below ``blend_speed_low`` the dynamic step therefore uses the
kinematic step, above ``blend_speed_high`` the dynamic one, and in between the two results from
the same start state are mixed linearly in the start speed (yaw mixed through the wrapped
difference).

Longitudinal. The acceleration ``a`` along the direction of motion (:func:`longitudinal_accel`)
is evaluated from the speed at the start of each step and held over the step (zero-order hold,
like a controller sample): drive force ``throttle * min(F_max, P_max / v)``, brake deceleration
``brake * a_brake_max``, rolling resistance ``c_rr m g`` and aerodynamic drag
``rho c_d A v^2 / 2``. The car never rolls backwards: a row that would stop inside a step is
integrated only up to the stopping time and then held at rest, and at rest resistances and
brakes cannot push the car backwards.

Inputs are ``(B, 6)`` / ``(B, 3)``; a single vehicle is a batch of one. Stepping ``B = 54`` takes
about 0.15 ms with the dynamic model and 0.06 ms with the kinematic one on one CPU core.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Final, Literal

import numpy as np
from numpy.typing import ArrayLike

from percorr.errors import ConfigError
from percorr.types import BRAKE, DT, STEER, THROTTLE, VEHICLE_LENGTH, FloatArray, wrap_to_pi

__all__ = [
    "DEFAULT_DT",
    "MODEL3",
    "VEH_STATE_DIM",
    "VEH_STATE_NAMES",
    "VEH_VX",
    "VEH_VY",
    "VEH_X",
    "VEH_Y",
    "VEH_YAW",
    "VEH_YAW_RATE",
    "Chassis",
    "VehicleModel",
    "VehicleParams",
    "dynamic_substeps",
    "longitudinal_accel",
    "make_state",
    "road_wheel_angle",
    "speed",
    "steer_for_angle",
    "step",
    "step_dynamic",
    "step_kinematic",
]

GRAVITY: Final = 9.81  # [m/s^2]
DEFAULT_DT: Final = DT  # [s] 20 Hz, CARLA's usual fixed step (percorr.types.DT)

VEH_X: Final = 0
VEH_Y: Final = 1
VEH_YAW: Final = 2
VEH_VX: Final = 3
VEH_VY: Final = 4
VEH_YAW_RATE: Final = 5
VEH_STATE_DIM: Final = 6
VEH_STATE_NAMES: Final = ("x", "y", "yaw", "v_x", "v_y", "yaw_rate")

VehicleModel = Literal["dynamic", "kinematic"]

_V_GUARD: Final = 0.1  # [m/s] floor on v inside the dynamic right-hand side (rows there are unused)
_RK4_STABLE: Final = 2.5  # largest |lambda| h accepted for RK4 (its real-axis limit is 2.785)


@dataclass(frozen=True)
class VehicleParams:
    """Single-track parameters. Defaults: a Tesla-Model-3-like car (approximate public figures).

    Figures marked (pub) are rounded published values of the production car; the others are
    engineering estimates for a car of that size and mass. ``max_steer`` follows CARLA's Model 3
    (70 degrees at the front wheels for steer = 1) so that steering commands mean what they mean
    in CARLA; the production car's lock is roughly half of that.
    """

    wheelbase: float = 2.875  # [m] (pub)
    length: float = VEHICLE_LENGTH  # [m] bumper to bumper, as used for collision (d_F <= length)
    width: float = 2.0  # [m] body width used for rendering and gaps, mirrors excluded
    # (pub: about 1.85 m body, 2.09 m across the unfolded mirrors)
    height: float = 1.44  # [m] (pub)
    mass: float = 1845.0  # [kg] kerb mass plus driver, approximate
    cg_to_front: float = 1.495  # [m] l_f; 48 % of the weight on the front axle (l_f = 0.52 l)
    yaw_inertia: float = 3806.0  # [kg m^2] estimate, m l_f l_r (dynamic index one)
    cornering_stiffness_front: float = 95_000.0  # [N/rad] axle, ~10.9 per rad of static load
    cornering_stiffness_rear: float = 130_000.0  # [N/rad] axle, ~13.8 per rad (mild understeer)
    max_steer: float = math.radians(70.0)  # [rad] road-wheel angle at |steer| = 1 (CARLA)
    max_drive_force: float = 9_000.0  # [N] at the wheels, traction/torque limit
    max_drive_power: float = 200_000.0  # [W] at the wheels (RWD-like; 0-100 km/h in ~6 s)
    max_brake_decel: float = 8.5  # [m/s^2] deceleration at brake = 1 (dry road)
    drag_coefficient: float = 0.23  # [-] c_d (pub)
    frontal_area: float = 2.22  # [m^2] estimate
    air_density: float = 1.225  # [kg/m^3]
    rolling_resistance: float = 0.010  # [-] c_rr
    blend_speed_low: float = 3.0  # [m/s] at or below: kinematic model only
    blend_speed_high: float = 6.0  # [m/s] at or above: dynamic model only

    def __post_init__(self) -> None:
        positive = (
            "wheelbase",
            "length",
            "width",
            "height",
            "mass",
            "cg_to_front",
            "yaw_inertia",
            "cornering_stiffness_front",
            "cornering_stiffness_rear",
            "max_steer",
            "max_drive_force",
            "max_drive_power",
            "max_brake_decel",
            "air_density",
        )
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ConfigError(f"VehicleParams.{name} must be a positive number, got {value!r}")
        for name in ("drag_coefficient", "frontal_area", "rolling_resistance", "blend_speed_low"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"VehicleParams.{name} must be >= 0, got {value!r}")
        if not self.cg_to_front < self.wheelbase:
            raise ConfigError(
                f"VehicleParams.cg_to_front ({self.cg_to_front}) must be below the wheelbase "
                f"({self.wheelbase})"
            )
        if self.length < self.wheelbase:
            raise ConfigError("VehicleParams.length must be at least the wheelbase")
        if self.max_steer >= 0.5 * math.pi:
            raise ConfigError("VehicleParams.max_steer must be below pi/2 rad")
        if not (
            math.isfinite(self.blend_speed_high) and self.blend_speed_high > self.blend_speed_low
        ):
            raise ConfigError("VehicleParams.blend_speed_high must exceed blend_speed_low")
        if self.blend_speed_low < _V_GUARD:
            raise ConfigError(f"VehicleParams.blend_speed_low must be at least {_V_GUARD} m/s")

    @property
    def cg_to_rear(self) -> float:
        """``l_r = wheelbase - l_f`` [m]."""
        return self.wheelbase - self.cg_to_front

    @property
    def understeer_gradient(self) -> float:
        """``K = m / l (l_r / C_f - l_f / C_r)`` [rad/(m/s^2)]; steady ``delta = l/R + K a_y``."""
        m, l_ = self.mass, self.wheelbase
        return (
            m
            / l_
            * (
                self.cg_to_rear / self.cornering_stiffness_front
                - self.cg_to_front / self.cornering_stiffness_rear
            )
        )


MODEL3: Final = VehicleParams()


# ---------------------------------------------------------------------- helpers
def _check(state: ArrayLike, controls: ArrayLike, dt: float) -> tuple[FloatArray, FloatArray]:
    s = np.asarray(state, dtype=np.float64)
    u = np.asarray(controls, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != VEH_STATE_DIM:
        raise ValueError(f"state must have shape (B, {VEH_STATE_DIM}), got {s.shape}")
    if u.shape != (s.shape[0], 3):
        raise ValueError(f"controls must have shape ({s.shape[0]}, 3), got {u.shape}")
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
    return s, u


def road_wheel_angle(steer: ArrayLike, params: VehicleParams) -> FloatArray:
    """Front road-wheel angle ``delta = -clip(steer, -1, 1) * max_steer`` [rad], left positive."""
    return -np.clip(np.asarray(steer, dtype=np.float64), -1.0, 1.0) * params.max_steer


def steer_for_angle(delta: ArrayLike, params: VehicleParams) -> FloatArray:
    """The CARLA steer command in [-1, 1] that asks for road-wheel angle ``delta`` [rad]."""
    return np.clip(-np.asarray(delta, dtype=np.float64) / params.max_steer, -1.0, 1.0)


def speed(state: ArrayLike) -> FloatArray:
    """``(B,) float64 [m/s]``: speed of the centre of gravity, ``hypot(v_x, v_y)``."""
    s = np.asarray(state, dtype=np.float64)
    return np.hypot(s[..., VEH_VX], s[..., VEH_VY])


def make_state(x: ArrayLike, y: ArrayLike, yaw: ArrayLike, v: ArrayLike) -> FloatArray:
    """``(B, 6) float64``: vehicles at ``(x, y)`` [m] heading ``yaw`` [rad], driving straight at
    ``v`` [m/s] (no side-slip, no yaw rate). Inputs broadcast to ``(B,)``."""
    xa, ya, yawa, va = np.broadcast_arrays(
        *(np.atleast_1d(np.asarray(a, dtype=np.float64)) for a in (x, y, yaw, v))
    )
    zero = np.zeros_like(xa)
    return np.stack([xa, ya, yawa, va, zero, zero], axis=-1)


def longitudinal_accel(controls: ArrayLike, v_x: ArrayLike, params: VehicleParams) -> FloatArray:
    """Acceleration along the direction of motion ``(B,) float64 [m/s^2]``.

    ``controls`` is ``(B, 3)`` (throttle, brake, steer; clipped), ``v_x`` the forward speed
    ``(B,)`` [m/s] (negative values count as zero). At rest the result is never negative: brakes
    and resistances hold the car but do not push it backwards.
    """
    u = np.asarray(controls, dtype=np.float64)
    throttle = np.clip(u[..., THROTTLE], 0.0, 1.0)
    brake = np.clip(u[..., BRAKE], 0.0, 1.0)
    v = np.maximum(np.asarray(v_x, dtype=np.float64), 0.0)
    p = params
    drive_cap = np.minimum(p.max_drive_force, p.max_drive_power / np.maximum(v, 1e-9))
    resist = p.rolling_resistance * p.mass * GRAVITY + (
        0.5 * p.air_density * p.drag_coefficient * p.frontal_area
    ) * (v * v)
    force = throttle * drive_cap - brake * (p.mass * p.max_brake_decel) - resist
    force = np.where(v > 0.0, force, np.maximum(force, 0.0))
    return force / p.mass


def _lateral_rate(params: VehicleParams, v: float) -> float:
    """Largest |eigenvalue| [1/s] of the dynamic model's (beta, r) dynamics at speed ``v``."""
    p = params
    cf, cr, lf, lr = (
        p.cornering_stiffness_front,
        p.cornering_stiffness_rear,
        p.cg_to_front,
        p.cg_to_rear,
    )
    a11 = -(cf + cr) / (p.mass * v)
    a12 = (cr * lr - cf * lf) / (p.mass * v * v) - 1.0
    a21 = (cr * lr - cf * lf) / p.yaw_inertia
    a22 = -(cf * lf * lf + cr * lr * lr) / (p.yaw_inertia * v)
    return float(np.max(np.abs(np.linalg.eigvals(np.array([[a11, a12], [a21, a22]])))))


@lru_cache(maxsize=64)
def dynamic_substeps(params: VehicleParams, dt: float) -> int:
    """RK4 sub-steps per ``dt`` [s] for the dynamic model: the fewest that keep
    ``|lambda| dt / n <= 2.5`` for the lateral modes at ``blend_speed_low`` (where they are
    stiffest among the speeds that use the dynamic model). ``MODEL3`` at 0.05 s: 1."""
    lam = _lateral_rate(params, params.blend_speed_low)
    return max(1, math.ceil(lam * dt / _RK4_STABLE - 1e-12))


def _hold_time(v: FloatArray, a: FloatArray, dt: float) -> FloatArray:
    """Per-row integration time: ``dt``, or the stopping time if the car stops inside the step."""
    stops = (a < 0.0) & (v + a * dt <= 0.0)
    t_stop = np.where(stops, v / np.where(stops, -a, 1.0), dt)
    return np.minimum(t_stop, dt)


# ---------------------------------------------------------------------- kinematic model
def _kinematic(
    s: FloatArray, delta: FloatArray, a: FloatArray, params: VehicleParams, dt: float
) -> FloatArray:
    v0 = np.hypot(s[:, VEH_VX], s[:, VEH_VY])
    h = _hold_time(v0, a, dt)
    l_ = params.wheelbase
    tan_d = np.tan(delta)
    beta = np.arctan(params.cg_to_rear * tan_d / l_)
    kappa = np.cos(beta) * tan_d / l_  # [1/m] curvature of the centre of gravity's path
    dist = h * (v0 + 0.5 * a * h)
    half = 0.5 * kappa * dist
    chord = dist * np.sinc(half / np.pi)
    course = s[:, VEH_YAW] + beta + half
    v1 = np.where(h < dt, 0.0, v0 + a * h)
    out = np.empty_like(s)
    out[:, VEH_X] = s[:, VEH_X] + chord * np.cos(course)
    out[:, VEH_Y] = s[:, VEH_Y] + chord * np.sin(course)
    out[:, VEH_YAW] = wrap_to_pi(s[:, VEH_YAW] + 2.0 * half)
    out[:, VEH_VX] = v1 * np.cos(beta)
    out[:, VEH_VY] = v1 * np.sin(beta)
    out[:, VEH_YAW_RATE] = v1 * kappa
    return out


# ---------------------------------------------------------------------- dynamic model
def _dynamic_rhs(
    z: FloatArray, delta: FloatArray, a: FloatArray, params: VehicleParams
) -> FloatArray:
    """Right-hand side on ``z = (x, y, yaw, v, beta, r)``, shape ``(6, B)``."""
    p = params
    cf, cr = p.cornering_stiffness_front, p.cornering_stiffness_rear
    lf, lr = p.cg_to_front, p.cg_to_rear
    yaw, v, beta, r = z[2], z[3], z[4], z[5]
    vs = np.maximum(v, _V_GUARD)
    f_yf = cf * (delta - beta - lf * r / vs)
    f_yr = cr * (lr * r / vs - beta)
    course = yaw + beta
    return np.stack(
        [
            v * np.cos(course),
            v * np.sin(course),
            r,
            a,
            (f_yf + f_yr) / (p.mass * vs) - r,
            (lf * f_yf - lr * f_yr) / p.yaw_inertia,
        ]
    )


def _dynamic(
    s: FloatArray, delta: FloatArray, a: FloatArray, params: VehicleParams, dt: float
) -> FloatArray:
    vx = np.maximum(s[:, VEH_VX], 0.0)
    vy = s[:, VEH_VY]
    v0 = np.hypot(vx, vy)
    z = np.stack([s[:, VEH_X], s[:, VEH_Y], s[:, VEH_YAW], v0, np.arctan2(vy, vx), s[:, 5]])
    h_total = _hold_time(v0, a, dt)
    n = dynamic_substeps(params, dt)
    h = h_total / n
    for _ in range(n):
        k1 = _dynamic_rhs(z, delta, a, params)
        k2 = _dynamic_rhs(z + (0.5 * h) * k1, delta, a, params)
        k3 = _dynamic_rhs(z + (0.5 * h) * k2, delta, a, params)
        k4 = _dynamic_rhs(z + h * k3, delta, a, params)
        z = z + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    stopped = h_total < dt
    v1 = np.where(stopped, 0.0, z[3])
    beta1 = np.where(stopped, 0.0, z[4])
    out = np.empty_like(s)
    out[:, VEH_X] = z[0]
    out[:, VEH_Y] = z[1]
    out[:, VEH_YAW] = wrap_to_pi(z[2])
    out[:, VEH_VX] = v1 * np.cos(beta1)
    out[:, VEH_VY] = v1 * np.sin(beta1)
    out[:, VEH_YAW_RATE] = np.where(stopped, 0.0, z[5])
    return out


# ---------------------------------------------------------------------- public steps
def step_kinematic(
    state: ArrayLike, controls: ArrayLike, params: VehicleParams, dt: float = DEFAULT_DT
) -> FloatArray:
    """One step of the kinematic single-track model: ``(B, 6), (B, 3) -> (B, 6) float64``.

    Exact for inputs held over ``dt`` [s]. The incoming ``v_y`` and ``yaw_rate`` only enter
    through the speed ``hypot(v_x, v_y)``; the outgoing ones are the kinematic values.
    """
    s, u = _check(state, controls, dt)
    v0 = np.hypot(np.maximum(s[:, VEH_VX], 0.0), s[:, VEH_VY])
    a = longitudinal_accel(u, v0, params)
    return _kinematic(s, road_wheel_angle(u[:, STEER], params), a, params, dt)


def step_dynamic(
    state: ArrayLike, controls: ArrayLike, params: VehicleParams, dt: float = DEFAULT_DT
) -> FloatArray:
    """One step of the dynamic single-track model: ``(B, 6), (B, 3) -> (B, 6) float64``.

    RK4 over ``dt`` [s] with inputs held, blended into the kinematic step at low speed (see the
    module docstring). Yaw comes back wrapped to (-pi, pi].
    """
    s, u = _check(state, controls, dt)
    v0 = np.hypot(np.maximum(s[:, VEH_VX], 0.0), s[:, VEH_VY])
    a = longitudinal_accel(u, v0, params)
    delta = road_wheel_angle(u[:, STEER], params)
    p = params
    w = np.clip((v0 - p.blend_speed_low) / (p.blend_speed_high - p.blend_speed_low), 0.0, 1.0)
    if np.all(w >= 1.0):
        return _dynamic(s, delta, a, params, dt)
    kin = _kinematic(s, delta, a, params, dt)
    if np.all(w <= 0.0):
        return kin
    dyn = _dynamic(s, delta, a, params, dt)
    mixed = kin + w[:, None] * (dyn - kin)
    mixed[:, VEH_YAW] = wrap_to_pi(
        kin[:, VEH_YAW] + w * wrap_to_pi(dyn[:, VEH_YAW] - kin[:, VEH_YAW])
    )
    # Rows at either end take their model's result unchanged, so a row's result does not
    # depend on which other rows share the batch.
    out = np.where((w >= 1.0)[:, None], dyn, np.where((w <= 0.0)[:, None], kin, mixed))
    return np.asarray(out, dtype=np.float64)


def step(
    state: ArrayLike,
    controls: ArrayLike,
    params: VehicleParams,
    dt: float = DEFAULT_DT,
    model: VehicleModel = "dynamic",
) -> FloatArray:
    """One step of the chosen model (``"dynamic"`` or ``"kinematic"``), ``(B, 6) -> (B, 6)``."""
    if model == "dynamic":
        return step_dynamic(state, controls, params, dt)
    if model == "kinematic":
        return step_kinematic(state, controls, params, dt)
    raise ConfigError(f"unknown vehicle model {model!r}; known models: dynamic, kinematic")


@dataclass(frozen=True)
class Chassis:
    """The world's vehicle model as the runtime's
    :class:`~percorr.runtime.motion.ChassisModel`: one step of :func:`step` (dynamic model)
    with ``params`` and ``dt``."""

    params: VehicleParams = MODEL3
    dt: float = DEFAULT_DT  # [s]

    def step(self, state: FloatArray, controls: FloatArray) -> FloatArray:
        """``(N, 6)`` chassis states and ``(N, 3)`` controls -> ``(N, 6)`` one step later."""
        return step(state, controls, self.params, self.dt)
