"""The paper's controllers C1-C3: one lateral law each, a shared PID + RSS longitudinal part.

A controller sees only the observation ``y = (theta, d_L, d_F)`` (B, 3) and the ego speed from
odometry (B,), plus its own memory, and returns CARLA controls ``(B, 3) = (throttle, brake,
steer)``. Memory is an explicit immutable value: ``act`` returns a new one.

Lateral: ``tan(delta) = tan(delta_law) + L kappa_hat``, the law's angle plus the feed-forward of
the lane curvature estimated from the heading rate (see
:class:`~percorr.control.lateral.CurvatureEstimatorParams`), then ``steer = -delta / max_steer``.

Longitudinal logic per row, with ``gap = d_F - vehicle_length`` the bumper-to-bumper gap:

1. Target speed: the set speed, or, when a lead is seen, ``min(set speed, v_follow)`` where
   ``v_follow = rss_max_speed(gap - gap_margin, v_F_hat)`` is the fastest speed whose RSS
   safe distance still leaves ``gap_margin`` spare. Following at it keeps the ego
   ``gap_margin`` behind the RSS boundary instead of riding on it.
2. A PID on ``target - v_E`` gives a desired acceleration, mapped to the pedals.
3. RSS proper response: when ``gap < rss_min_gap(v_E, v_F_hat)`` the throttle is cut and the
   brake is at least the RSS deceleration (>= ``a_brake_min``) over ``max_brake_decel``. The
   PID integral is frozen meanwhile.

Example::

    >>> import numpy as np
    >>> c1 = make_controller("C1")
    >>> mem = c1.init_memory(2)
    >>> y = np.array([[0.0, 0.5, 1000.0], [0.0, -0.5, 40.0]])
    >>> u, mem = c1.act(y, np.array([20.0, 20.0]), mem, 0.05)
    >>> u.shape
    (2, 3)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from percorr.control._checks import check_number
from percorr.control.lateral import (
    CurvatureEstimatorParams,
    KinematicParams,
    LateralLaw,
    PurePursuitParams,
    StanleyParams,
    add_curvature,
    estimate_lane_curvature,
    steer_from_delta,
)
from percorr.control.longitudinal import (
    LeadEstimatorParams,
    PIDParams,
    RSSParams,
    estimate_lead_speed,
    pedals_from_acceleration,
    pid_step,
    rss_braking,
    rss_max_speed,
)
from percorr.errors import ConfigError
from percorr.types import (
    BRAKE,
    OBS_DIM,
    STEER,
    THROTTLE,
    VEHICLE_LENGTH,
    Y_D_F,
    Y_D_L,
    Y_THETA,
    BoolArray,
    FloatArray,
    IntArray,
    lead_seen,
)

__all__ = [
    "CONTROLLERS",
    "BatchController",
    "Controller",
    "ControllerMemory",
    "ControllerParams",
    "LaneKeepingController",
    "make_batch_controller",
    "make_controller",
    "select_memory",
]

CONTROLLERS = ("C1", "C2", "C3")

_LATERAL_DEFAULTS: dict[str, type[PurePursuitParams | StanleyParams | KinematicParams]] = {
    "C1": PurePursuitParams,
    "C2": StanleyParams,
    "C3": KinematicParams,
}


@dataclass(frozen=True)
class ControllerMemory:
    """Controller memory, one entry per row; every field is a read-only ``(B,)`` array.

    ``set_speed`` is per row so that scenarios can ask different rows for different speeds.
    """

    set_speed: FloatArray  # [m/s] cruise speed when no lead constrains the ego
    curvature: FloatArray  # [1/m] lane-curvature estimate (steering feed-forward)
    prev_theta: FloatArray  # [rad] heading observed at the previous step
    prev_delta: FloatArray  # [rad] road-wheel angle sent at the previous step (after clipping)
    speed_integral: FloatArray  # [m] PID integral of the speed error
    prev_speed: FloatArray  # [m/s] ego speed at the previous step (for the D term)
    prev_d_f: FloatArray  # [m] d_F at the previous step (valid where lead_age > 0)
    lead_speed: FloatArray  # [m/s] low-pass lead-speed estimate
    lead_age: IntArray  # steps the current lead has been tracked, 0 = no lead
    steps: IntArray  # act() calls so far

    def __post_init__(self) -> None:
        batch = None
        for f in dataclasses.fields(self):
            dtype = np.int64 if f.name in ("lead_age", "steps") else np.float64
            arr = np.array(getattr(self, f.name), dtype=dtype)  # always a private copy
            if arr.ndim != 1:
                raise ConfigError(f"memory field {f.name} must be 1-D, got shape {arr.shape}")
            if batch is None:
                batch = arr.shape[0]
            elif arr.shape[0] != batch:
                raise ConfigError(f"memory field {f.name} has {arr.shape[0]} rows, not {batch}")
            arr.setflags(write=False)
            object.__setattr__(self, f.name, arr)

    @property
    def batch(self) -> int:
        """Number of rows ``B``."""
        return int(self.steps.shape[0])

    @property
    def lead_tracked(self) -> BoolArray:
        """``(B,) bool``: whether a lead was seen at the last step."""
        return np.asarray(self.lead_age > 0)

    @classmethod
    def initial(cls, batch: int, set_speed: float | FloatArray) -> ControllerMemory:
        """Fresh memory for ``batch`` rows cruising at ``set_speed`` (scalar or (B,)) [m/s]."""
        if batch < 0:
            raise ConfigError(f"batch must be >= 0, got {batch}")
        speed = np.broadcast_to(np.asarray(set_speed, dtype=np.float64), (batch,))
        if not np.all(np.isfinite(speed) & (speed >= 0.0)):
            raise ConfigError("set_speed must be finite and non-negative")
        zeros = np.zeros(batch)
        counts = np.zeros(batch, dtype=np.int64)
        return cls(
            set_speed=speed,
            curvature=zeros,
            prev_theta=zeros,
            prev_delta=zeros,
            speed_integral=zeros,
            prev_speed=zeros,
            prev_d_f=zeros,
            lead_speed=zeros,
            lead_age=counts,
            steps=counts,
        )


def select_memory(memory: ControllerMemory, index: Any) -> ControllerMemory:
    """Sub-batch of ``memory``: any 1-D numpy index (slice, int array, bool mask)."""
    parts: dict[str, Any] = {}
    for f in dataclasses.fields(memory):
        arr = getattr(memory, f.name)[index]
        parts[f.name] = np.atleast_1d(arr)
    return ControllerMemory(**parts)


class Controller(Protocol):
    """A batched controller ``g``: observation and ego speed to CARLA controls."""

    @property
    def name(self) -> str:
        """Short name, e.g. ``"C1"``."""
        ...

    def init_memory(
        self, batch: int, set_speed: float | FloatArray | None = None
    ) -> ControllerMemory:
        """Fresh memory for ``batch`` rows (``set_speed`` (B,) or scalar overrides the default)."""
        ...

    def act(
        self, y: FloatArray, v_e: FloatArray, memory: ControllerMemory, dt: float
    ) -> tuple[FloatArray, ControllerMemory]:
        """Controls ``(B, 3)`` (throttle, brake, steer) from ``y`` (B, 3) and ``v_e`` (B,) [m/s]."""
        ...


@dataclass(frozen=True)
class ControllerParams:
    """Vehicle and longitudinal parameters shared by C1-C3 (vehicle: Tesla-Model-3-like).

    The vehicle figures are approximate public values, not manufacturer data.
    """

    wheelbase: float = 2.875  # [m]
    max_steer: float = 1.2217  # [rad] road-wheel angle at |steer| = 1 (70 deg)
    vehicle_length: float = VEHICLE_LENGTH  # [m] turns centre-to-centre d_F into a bumper gap
    set_speed: float = 20.0  # [m/s] default cruise speed
    gap_margin: float = 5.0  # [m] spare gap kept beyond the RSS safe distance when following
    stop_margin: float = 1.0  # [m] RSS emergency braking aims to stop this far short
    max_accel: float = 3.5  # [m/s^2] acceleration taken to mean full throttle
    max_brake_decel: float = 8.5  # [m/s^2] deceleration at full brake (brake = a / this)
    pid: PIDParams = field(default_factory=PIDParams)
    rss: RSSParams = field(default_factory=RSSParams)
    lead: LeadEstimatorParams = field(default_factory=LeadEstimatorParams)
    curvature: CurvatureEstimatorParams = field(default_factory=CurvatureEstimatorParams)

    def __post_init__(self) -> None:
        for name in ("wheelbase", "max_steer", "vehicle_length", "max_accel", "max_brake_decel"):
            check_number(name, getattr(self, name), positive=True)
        for name in ("set_speed", "gap_margin", "stop_margin"):
            check_number(name, getattr(self, name), positive=False)
        kinds: tuple[tuple[str, type], ...] = (
            ("pid", PIDParams),
            ("rss", RSSParams),
            ("lead", LeadEstimatorParams),
            ("curvature", CurvatureEstimatorParams),
        )
        for name, kind in kinds:
            if not isinstance(getattr(self, name), kind):
                raise ConfigError(f"{name} must be a {kind.__name__}")


def _check_inputs(
    y: FloatArray, v_e: FloatArray, batch: int, dt: float
) -> tuple[FloatArray, FloatArray]:
    y = np.asarray(y, dtype=np.float64)
    v_e = np.asarray(v_e, dtype=np.float64)
    if y.shape != (batch, OBS_DIM):
        raise ConfigError(f"y must have shape ({batch}, {OBS_DIM}), got {y.shape}")
    if v_e.shape != (batch,):
        raise ConfigError(f"v_e must have shape ({batch},), got {v_e.shape}")
    if not (np.isfinite(dt) and dt > 0.0):
        raise ConfigError(f"dt must be a positive finite number, got {dt!r}")
    return y, v_e


@dataclass(frozen=True)
class LaneKeepingController:
    """Lateral law + speed PID + RSS: the structure shared by C1, C2 and C3."""

    name: str
    lateral: LateralLaw
    params: ControllerParams = field(default_factory=ControllerParams)

    def init_memory(
        self, batch: int, set_speed: float | FloatArray | None = None
    ) -> ControllerMemory:
        """Fresh memory; ``set_speed`` defaults to ``params.set_speed``."""
        speed = self.params.set_speed if set_speed is None else set_speed
        return ControllerMemory.initial(batch, speed)

    def act(
        self, y: FloatArray, v_e: FloatArray, memory: ControllerMemory, dt: float
    ) -> tuple[FloatArray, ControllerMemory]:
        """Controls ``(B, 3) float64`` and the new memory; inputs are not modified."""
        y, v_e = _check_inputs(y, v_e, memory.batch, dt)
        p = self.params
        v = np.maximum(v_e, 0.0)
        d_l = y[:, Y_D_L]
        theta = y[:, Y_THETA]
        kappa = estimate_lane_curvature(
            memory.curvature,
            theta,
            memory.prev_theta,
            memory.prev_delta,
            v,
            memory.steps > 0,
            dt,
            p.wheelbase,
            p.curvature,
        )
        delta = self.lateral.steering_angle(theta, d_l, v, p.wheelbase)
        delta = add_curvature(delta, kappa, p.wheelbase)

        seen = lead_seen(y)
        d_f = y[:, Y_D_F]
        lead = estimate_lead_speed(
            d_f, seen, v, memory.prev_d_f, memory.lead_speed, memory.lead_age, dt, p.lead
        )
        gap = d_f - p.vehicle_length
        v_follow = rss_max_speed(gap - p.gap_margin, lead.speed, p.rss)
        target = np.where(seen, np.minimum(memory.set_speed, v_follow), memory.set_speed)
        danger, decel = rss_braking(gap, v, lead.speed, p.rss, p.stop_margin)
        danger = danger & seen

        pid = pid_step(
            target - v,
            v,
            memory.prev_speed,
            memory.steps > 0,
            memory.speed_integral,
            dt,
            p.pid,
            hold=danger,
        )
        throttle, brake = pedals_from_acceleration(pid.command, p.max_accel, p.max_brake_decel)
        rss_brake = np.minimum(decel / p.max_brake_decel, 1.0)
        brake = np.where(danger, np.maximum(brake, rss_brake), brake)
        throttle = np.where(danger, 0.0, throttle)

        controls = np.empty((memory.batch, 3))
        controls[:, THROTTLE] = throttle
        controls[:, BRAKE] = brake
        steer = steer_from_delta(delta, p.max_steer)
        controls[:, STEER] = steer
        new_memory = ControllerMemory(
            set_speed=memory.set_speed,
            curvature=kappa,
            prev_theta=theta,
            prev_delta=-steer * p.max_steer,
            speed_integral=pid.integral,
            prev_speed=v,
            prev_d_f=lead.prev_d_f,
            lead_speed=lead.speed,
            lead_age=lead.age,
            steps=memory.steps + 1,
        )
        return controls, new_memory


def make_controller(name: str, **overrides: Any) -> LaneKeepingController:
    """Controller ``"C1"`` (pure pursuit), ``"C2"`` (Stanley) or ``"C3"`` (kinematic law).

    ``overrides`` may name any field of :class:`ControllerParams` (``set_speed=18.0``,
    ``pid=PIDParams(...)``) or of the controller's lateral parameters (``l_max=12.0`` for C1,
    ``k=1.5`` for C2, ``preview=20.0`` for C3), or pass ``lateral=`` a whole parameter object.
    """
    key = name.strip().upper()
    if key not in _LATERAL_DEFAULTS:
        raise ConfigError(f"unknown controller {name!r}; choose from {', '.join(CONTROLLERS)}")
    lateral_cls = _LATERAL_DEFAULTS[key]
    lateral_fields = {f.name for f in dataclasses.fields(lateral_cls)}
    param_fields = {f.name for f in dataclasses.fields(ControllerParams)}
    lateral_over = {k: v for k, v in overrides.items() if k in lateral_fields}
    param_over = {k: v for k, v in overrides.items() if k in param_fields}
    lateral_obj = overrides.get("lateral")
    unknown = set(overrides) - lateral_fields - param_fields - {"lateral"}
    if unknown:
        valid = ", ".join(sorted(lateral_fields | param_fields | {"lateral"}))
        raise ConfigError(f"unknown {key} option(s) {sorted(unknown)}; valid: {valid}")
    if lateral_obj is not None and lateral_over:
        raise ConfigError("pass either lateral= or individual lateral fields, not both")
    if lateral_obj is not None and not isinstance(lateral_obj, lateral_cls):
        raise ConfigError(f"{key} needs lateral={lateral_cls.__name__}(...)")
    try:
        if lateral_obj is None:
            lateral_obj = lateral_cls(**lateral_over)
        params = ControllerParams(**param_over)
    except TypeError as exc:  # e.g. a string where a number belongs
        raise ConfigError(f"bad {key} option: {exc}") from exc
    return LaneKeepingController(name=key, lateral=lateral_obj, params=params)


@dataclass(frozen=True)
class BatchController:
    """Runs a different controller on each row: ``controllers[names[i]]`` drives row ``i``.

    All controllers must use :class:`ControllerMemory`; the memory is split by row, each
    controller acts on its rows, and the results are stitched back in row order.
    """

    names: tuple[str, ...]
    controllers: Mapping[str, Controller]
    name: str = "batch"

    def __post_init__(self) -> None:
        object.__setattr__(self, "names", tuple(self.names))
        missing = sorted(set(self.names) - set(self.controllers))
        if missing:
            raise ConfigError(f"no controller given for row tag(s) {missing}")

    def select(self, rows: IntArray) -> BatchController:
        """The controller of the rows ``rows`` (in that order)."""
        return BatchController(tuple(self.names[int(i)] for i in rows), self.controllers, self.name)

    def _rows(self) -> dict[str, np.ndarray]:
        tags = np.asarray(self.names, dtype=object)
        return {n: np.flatnonzero(tags == n) for n in dict.fromkeys(self.names)}

    def init_memory(
        self, batch: int, set_speed: float | FloatArray | None = None
    ) -> ControllerMemory:
        """Fresh memory; each row takes its own controller's default set speed unless given."""
        if batch != len(self.names):
            raise ConfigError(f"batch {batch} does not match {len(self.names)} tagged rows")
        rows = self._rows()
        parts = {n: self.controllers[n].init_memory(len(i)) for n, i in rows.items()}
        memory = _stitch(parts, rows, batch)
        if set_speed is not None:
            speed = ControllerMemory.initial(batch, set_speed).set_speed
            memory = dataclasses.replace(memory, set_speed=speed)
        return memory

    def act(
        self, y: FloatArray, v_e: FloatArray, memory: ControllerMemory, dt: float
    ) -> tuple[FloatArray, ControllerMemory]:
        """Controls ``(B, 3)`` and new memory, each row computed by its tagged controller."""
        y, v_e = _check_inputs(y, v_e, memory.batch, dt)
        if memory.batch != len(self.names):
            raise ConfigError(f"memory has {memory.batch} rows, controller {len(self.names)}")
        controls = np.empty((memory.batch, 3))
        parts: dict[str, ControllerMemory] = {}
        for tag, rows in self._rows().items():
            u, parts[tag] = self.controllers[tag].act(
                y[rows], v_e[rows], select_memory(memory, rows), dt
            )
            controls[rows] = u
        return controls, _stitch(parts, self._rows(), memory.batch)


def _stitch(
    parts: Mapping[str, ControllerMemory], rows: Mapping[str, np.ndarray], batch: int
) -> ControllerMemory:
    """Reassemble per-tag memories into one of ``batch`` rows."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(ControllerMemory):
        dtype = np.int64 if f.name in ("lead_age", "steps") else np.float64
        arr = np.zeros(batch, dtype=dtype)
        for tag, idx in rows.items():
            arr[idx] = getattr(parts[tag], f.name)
        out[f.name] = arr
    return ControllerMemory(**out)


def make_batch_controller(names: Sequence[str], **overrides: Any) -> BatchController:
    """A :class:`BatchController` for rows tagged ``"C1"``/``"C2"``/``"C3"``.

    ``overrides`` go to every controller; options that only one law knows (``l_max``) apply to
    that law only.
    """
    tags = tuple(n.strip().upper() for n in names)
    controllers: dict[str, Controller] = {}
    param_fields = {f.name for f in dataclasses.fields(ControllerParams)}
    for tag in dict.fromkeys(tags):
        if tag not in _LATERAL_DEFAULTS:
            raise ConfigError(f"unknown controller {tag!r}; choose from {', '.join(CONTROLLERS)}")
        own = {f.name for f in dataclasses.fields(_LATERAL_DEFAULTS[tag])}
        mine = {k: v for k, v in overrides.items() if k in param_fields or k in own}
        controllers[tag] = make_controller(tag, **mine)
    all_lateral = {f.name for c in _LATERAL_DEFAULTS.values() for f in dataclasses.fields(c)}
    unknown = set(overrides) - param_fields - all_lateral
    if unknown:
        raise ConfigError(f"unknown controller option(s) {sorted(unknown)}")
    return BatchController(names=tags, controllers=controllers)
