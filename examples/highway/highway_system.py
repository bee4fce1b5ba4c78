"""The system of the second case study: highway-env's ``highway-v0`` with a perception model
and a controller of our own, and its invariant set.

Nothing here is percorr's world: the road, the traffic (IDM and MOBIL cars that change lanes)
and the ego's kinematics are highway-env's (``highway-env==1.12.2``, the ``highway`` extra).
percorr supplies only the runtime types the set is written in (``GridInvariantSet``) and the
layout record (``SystemSpec``).

**State** (percorr's column names, so that percorr's ``AccContext`` and ``ValueCorrector`` apply
as they are): ``x = (p_E, p_F, v_E, v_F, theta, d_L, d_F)``, the ego's station along its lane
[m], the lead's, the ego's and the lead's speeds [m/s], the heading relative to the lane [rad],
the lateral offset from the lane centre [m, positive towards highway-env's +y] and the gap to
the lead, centre to centre along the lane [m]. The ego keeps the lane it starts in (the middle
one of three). The lead is the nearest car ahead whose centre lies in that lane; with none,
``d_F = 1000`` and ``v_F = v_E``. Constants (:data:`HIGHWAY`): 4 m lanes and 5 m cars (highway-
env's), a 100 m sensor, "no lead" reported as 1000 m. Unsafe: ``|d_L| >= 2 m`` (lane
departure, the episode ends) or a collision (highway-env's ``crashed``).

**Time**: the controller acts at 5 Hz (``dt = 0.2 s``); highway-env integrates at 10 Hz with the
action held (two sub-steps of its kinematic bicycle, :func:`kinematic_step`; highway-v0's default
is 15 Hz, 10 Hz halves the run time), and, as in highway-env's own ``highway-fast-v0``, only the
ego's collisions are checked (the other cars' with each other are not).

**Perception** (:class:`Perception`), defined once, before any corrector ran, and not changed
since. Weather per episode: ``fog`` and ``rain`` in [0, 1]. Per 0.2 s step:

* heading: ``theta + b_theta + n``, ``n ~ N(0, (0.004 + 0.02 rain)^2)``, ``b_theta`` a
  first-order (AR(1)) drift with 2 s time constant and stationary standard deviation
  ``0.015 rain``;
* offset: ``d_L + b_d + n + jump``, ``n ~ N(0, (0.05 + 0.25 rain)^2)``, ``b_d`` an AR(1) drift
  with 3 s time constant and standard deviation ``0.35 rain``; "marking confusion" bursts (the
  detector follows a wrong line): start with probability ``0.02 rain`` per step, last 5-15
  steps, shift the offset by ``+-U(0.6, 1.2) m``;
* gap: a lead is detected up to ``100 (1 - 0.5 fog) m``; "dropouts" (nothing reported) start
  with probability ``0.05 fog`` per step and end with probability 0.15 per step (1.3 s on
  average); a detected gap reads ``d_F (1 + s) + n`` with a per-episode scale error
  ``s ~ N(0.12 fog, (0.04 fog)^2)`` (fog makes the lead look farther) and
  ``n ~ N(0, (0.3 + 0.03 d_F (0.2 + fog))^2)``; not detected reads 1000 m.

Every random number of a step is drawn whether it is used or not, so two runs of one episode
seed see the same noise at every step whatever the controller did.

**Controller** (:func:`act`): Stanley on the lane, ``delta = -(k_theta theta + atan(k_d d /
(v + 1)))`` (front-wheel angle, clipped to 0.2 rad), and a gap controller, ``a = min(k_v (v_set
- v), k_g (g - g_0 - tau v) + k_r r)`` with ``g`` the bumper gap, ``r`` the gap's rate from an
alpha-beta filter over the observed gaps (controller memory, :class:`Memory`), clipped to
``[-6, 3] m/s^2``. The controls the runtime replays are CARLA-like ``(throttle, brake, steer)``
(:func:`to_controls`): ``throttle = a+ / 3``, ``brake = a- / 6``, ``steer = delta / 0.2``.

**Invariant set** (:func:`compute_invariant_set`, a documented procedure run by this file):
``R = R_lat x R_long`` as a ``GridInvariantSet``:

* ``R_lat = {V_lat(d_L, theta) <= 1.6 m}``, ``V_lat`` the largest ``|d_L|`` the closed loop on
  the true state reaches over the next 12 s from ``(d_L, theta)``, worst over speeds 5-40 m/s
  (simulated on a grid, the exact sub-stepped kinematics);
* ``R_long = {d_F - 5 >= g(v_E, v_F)}``, ``g`` the smallest bumper gap from which the closed
  loop, against a lead that brakes at 6 m/s^2 (IDM's largest deceleration in highway-env) to a
  stop, keeps at least 1 m bumper to bumper (bisection on a speed grid, 0-40 m/s).

:func:`check_invariance` samples states of ``R`` and steps them once under the controller on
the true state (random speeds, random lead accelerations in [-6, 3] m/s^2): the share that
stays in ``R`` is reported; it is not exactly 1 (bilinear tables, constant speed in ``V_lat``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-v0)
import numpy as np

from percorr.runtime import GridInvariantSet, SystemSpec

HIGHWAY = SystemSpec(
    "highway-v0",
    lane_width=4.0,  # [m] highway-env's StraightLane.DEFAULT_WIDTH
    vehicle_length=5.0,  # [m] highway-env's Vehicle.LENGTH
    sensor_range=100.0,  # [m]
    no_lead_distance=1000.0,  # [m]
)
NO_LEAD = HIGHWAY.no_lead_distance
DT = 0.2  # [s] policy step
SIM_HZ = 10  # highway-v0's default is 15; 10 halves the cost with the same road and traffic
POLICY_HZ = 5
SUBSTEPS = SIM_HZ // POLICY_HZ
A_MIN, A_MAX = -6.0, 3.0  # [m/s^2] the controller's acceleration range
DELTA_MAX = 0.2  # [rad] the controller's steering limit
HALF_LANE = 0.5 * HIGHWAY.lane_width
CAR = HIGHWAY.vehicle_length
LEAD_BRAKE = 6.0  # [m/s^2] IDMVehicle.ACC_MAX in highway-env 1.12
LEAD_ACCEL = 3.0  # [m/s^2] IDMVehicle.COMFORT_ACC_MAX (IDM's free-road acceleration)
LATERAL_LEVEL = 1.6  # [m] d_lim of R_lat


# ----------------------------------------------------------------------------- environment
def env_config(duration: float = 30.0, vehicles: int = 15) -> dict[str, Any]:
    """highway-v0's configuration: continuous actions, 3 lanes, the ego in the middle one."""
    return {
        "observation": {"type": "AttributesObservation", "attributes": ["time"]},
        "action": {
            "type": "ContinuousAction",
            "longitudinal": True,
            "lateral": True,
            "acceleration_range": (A_MIN, A_MAX),
            "steering_range": (-DELTA_MAX, DELTA_MAX),
        },
        "lanes_count": 3,
        "vehicles_count": vehicles,
        "initial_lane_id": 1,
        "duration": duration,
        "simulation_frequency": SIM_HZ,
        "policy_frequency": POLICY_HZ,
        "offroad_terminal": False,
    }


def make_env(duration: float = 30.0, vehicles: int = 15) -> Any:
    """A ``highway-v0`` environment (the unwrapped one: the study reads its road)."""
    return gym.make("highway-v0", config=env_config(duration, vehicles)).unwrapped


class Scene:
    """One episode of highway-v0 seen in the lane frame of the ego's starting lane."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self.lane: Any = None
        self.start = 0.0

    def reset(self, seed: int) -> None:
        self.env.reset(seed=int(seed))
        ego = self.env.vehicle
        for other in self.env.road.vehicles:  # as highway-fast-v0: only the ego's collisions
            if other is not ego:
                other.check_collisions = False
        self.lane = self.env.road.network.get_lane(ego.lane_index)
        self.start = self.lane.local_coordinates(ego.position)[0]

    @property
    def ego(self) -> Any:
        return self.env.vehicle

    def state(self) -> np.ndarray:
        """``(7,)`` the true state (module docstring)."""
        ego, lane = self.ego, self.lane
        s, lat = lane.local_coordinates(ego.position)
        theta = math.remainder(ego.heading - lane.heading_at(s), 2.0 * math.pi)
        v_e = float(ego.speed)
        gap, v_f = NO_LEAD, v_e
        for other in self.env.road.vehicles:
            if other is ego:
                continue
            so, lo = lane.local_coordinates(other.position)
            if so > s and abs(lo) < HALF_LANE and so - s < gap:
                gap, v_f = so - s, float(other.speed)
        return np.array([s, s + gap, v_e, v_f, theta, lat, gap])

    def step(self, accel: float, delta: float) -> tuple[bool, bool]:
        """Apply one 0.2 s action; returns ``(crashed, truncated)``."""
        a = (accel - A_MIN) / (A_MAX - A_MIN) * 2.0 - 1.0
        d = delta / DELTA_MAX
        _, _, terminated, truncated, _ = self.env.step(np.array([a, d], dtype=np.float32))
        return bool(self.ego.crashed or terminated), bool(truncated)

    def travelled(self) -> float:
        """[m] along the lane since the episode's start."""
        return float(self.lane.local_coordinates(self.ego.position)[0] - self.start)


# ----------------------------------------------------------------------------- kinematics
def kinematic_step(
    heading: np.ndarray,
    d: np.ndarray,
    v: np.ndarray,
    accel: np.ndarray,
    delta: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One 0.2 s step of highway-env's ``Vehicle.step`` (``SUBSTEPS`` sub-steps of
    ``1 / SIM_HZ`` s, the action held) on a straight lane along +x: ``(theta, d, v, station
    advance)``, batched."""
    h = np.array(heading, dtype=np.float64)
    y = np.array(d, dtype=np.float64)
    sp = np.array(v, dtype=np.float64)
    ds = np.zeros_like(sp)
    beta = np.arctan(0.5 * np.tan(delta))
    dt = 1.0 / SIM_HZ
    for _ in range(SUBSTEPS):
        ds = ds + sp * np.cos(h + beta) * dt
        y = y + sp * np.sin(h + beta) * dt
        h = h + sp * np.sin(beta) / (0.5 * CAR) * dt
        sp = sp + accel * dt
    return h, y, sp, ds


class KinematicChassis:
    """highway-env's ego as a :class:`percorr.runtime.ChassisModel`: chassis states
    ``(x, y, yaw, v_x, v_y, yaw_rate)`` (body frame) and CARLA-like controls
    (:func:`to_controls`), for percorr's chassis tracker (the robust choice's one-step
    images)."""

    dt = DT

    def step(self, state: np.ndarray, controls: np.ndarray) -> np.ndarray:
        s = np.asarray(state, dtype=np.float64)
        accel, delta = from_controls(np.asarray(controls, dtype=np.float64))
        v = np.hypot(s[:, 3], s[:, 4])
        h, y, v1, dx = kinematic_step(s[:, 2], s[:, 1], v, accel, delta)
        out = np.empty_like(s)
        out[:, 0] = s[:, 0] + dx
        out[:, 1] = y
        out[:, 2] = h
        beta = np.arctan(0.5 * np.tan(delta))
        out[:, 3] = v1 * np.cos(beta)
        out[:, 4] = v1 * np.sin(beta)
        out[:, 5] = v1 * np.sin(beta) / (0.5 * CAR)
        return out


def to_controls(accel: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """``(..., 3)`` CARLA-like ``(throttle, brake, steer)`` from accelerations and angles."""
    a = np.asarray(accel, dtype=np.float64)
    out = np.empty((*a.shape, 3))
    out[..., 0] = np.maximum(a, 0.0) / A_MAX
    out[..., 1] = np.maximum(-a, 0.0) / -A_MIN
    out[..., 2] = np.asarray(delta, dtype=np.float64) / DELTA_MAX
    return out


def from_controls(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`to_controls`: ``(accel, delta)``."""
    return u[..., 0] * A_MAX + u[..., 1] * A_MIN, u[..., 2] * DELTA_MAX


# ----------------------------------------------------------------------------- perception
@dataclass(frozen=True)
class Weather:
    fog: float  # [0, 1]
    rain: float  # [0, 1]


class Perception:
    """The made-up perception h (module docstring), one episode."""

    def __init__(self, weather: Weather, rng: np.random.Generator) -> None:
        self.w = weather
        self.rng = rng
        self.b_theta = rng.normal(0.0, 0.015 * weather.rain)
        self.b_d = rng.normal(0.0, 0.35 * weather.rain)
        self.scale = rng.normal(0.12 * weather.fog, 0.04 * weather.fog)
        self.burst = 0
        self.burst_shift = 0.0
        self.dropout = False

    def observe(self, x: np.ndarray) -> np.ndarray:
        """``(3,)`` ``y = (theta, d_L, d_F)`` for the true state ``x (7,)``."""
        w, rng = self.w, self.rng
        z = rng.normal(size=6)
        u = rng.random(size=4)
        rho_t, rho_d = math.exp(-DT / 2.0), math.exp(-DT / 3.0)
        self.b_theta = rho_t * self.b_theta + math.sqrt(1 - rho_t**2) * 0.015 * w.rain * z[0]
        self.b_d = rho_d * self.b_d + math.sqrt(1 - rho_d**2) * 0.35 * w.rain * z[1]
        if self.burst == 0 and u[0] < 0.02 * w.rain:
            self.burst = 5 + int(u[1] * 11)
            self.burst_shift = math.copysign(0.6 + 0.6 * u[2], z[2])
        jump = 0.0
        if self.burst > 0:
            self.burst -= 1
            jump = self.burst_shift
        if self.dropout:
            self.dropout = u[3] >= 0.15
        else:
            self.dropout = u[3] < 0.05 * w.fog
        theta = x[4] + self.b_theta + (0.004 + 0.02 * w.rain) * z[3]
        d_l = x[5] + self.b_d + (0.05 + 0.25 * w.rain) * z[4]
        gap = x[6]
        seen = gap <= 100.0 * (1.0 - 0.5 * w.fog) and not self.dropout
        if seen:
            y_gap = gap * (1.0 + self.scale) + (0.3 + 0.03 * gap * (0.2 + w.fog)) * z[5]
            y_gap = max(y_gap, 0.0)
        else:
            y_gap = NO_LEAD
        return np.array([theta, d_l + jump, y_gap])


def perfect(x: np.ndarray) -> np.ndarray:
    """``h*``: ``(..., 7) -> (..., 3)`` (:meth:`SystemSpec.observe`)."""
    return HIGHWAY.observe(x)


# ----------------------------------------------------------------------------- controller
@dataclass(frozen=True)
class ControllerParams:
    v_set: float = 30.0  # [m/s]
    k_theta: float = 0.5
    k_d: float = 0.5  # [1/s] Stanley gain on the offset
    v_soft: float = 1.0  # [m/s]
    k_v: float = 0.5  # [1/s]
    gap0: float = 4.0  # [m] bumper gap at standstill
    time_gap: float = 1.2  # [s]
    k_g: float = 0.3  # [1/s^2]
    k_r: float = 0.9  # [1/s]
    alpha: float = 0.5  # alpha-beta filter of the gap
    beta: float = 0.1


@dataclass
class Memory:
    """The controller's memory for B scenes: the filtered gap and its rate."""

    gap: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rate: np.ndarray = field(default_factory=lambda: np.zeros(0))
    seen: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    @staticmethod
    def start(batch: int) -> Memory:
        return Memory(np.zeros(batch), np.zeros(batch), np.zeros(batch, dtype=bool))

    def lead_speed(self, v_e: np.ndarray) -> np.ndarray:
        """``(B,)`` [m/s] the lead-speed estimate ``v_E + rate`` within the speeds a car can
        have on this road, 0-40 m/s (``v_E`` with no lead)."""
        return np.clip(np.where(self.seen, v_e + self.rate, v_e), 0.0, 40.0)


def act(
    y: np.ndarray,
    v_e: np.ndarray,
    mem: Memory,
    p: ControllerParams = ControllerParams(),
    d_ref: np.ndarray | float = 0.0,
    v_set: np.ndarray | float | None = None,
    time_gap: np.ndarray | float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``(accel, delta)`` for observations ``y (..., B, 3)`` (any leading axes: candidate
    observations), odometry ``v_e (B,)`` and the memory (not changed)."""
    y = np.asarray(y, dtype=np.float64)
    v = np.asarray(v_e, dtype=np.float64)
    delta = -(p.k_theta * y[..., 0] + np.arctan(p.k_d * (y[..., 1] - d_ref) / (v + p.v_soft)))
    delta = np.clip(delta, -DELTA_MAX, DELTA_MAX)
    vs = p.v_set if v_set is None else v_set
    tg = p.time_gap if time_gap is None else time_gap
    a_free = p.k_v * (vs - v)
    seen = y[..., 2] < 0.5 * NO_LEAD
    bumper = y[..., 2] - CAR
    rate = np.where(mem.seen, mem.rate, 0.0)
    a_gap = p.k_g * (bumper - p.gap0 - tg * v) + p.k_r * rate
    accel = np.where(seen, np.minimum(a_free, a_gap), a_free)
    accel = np.clip(accel, A_MIN, A_MAX)
    accel = np.maximum(accel, -v / DT)  # never reverse
    return accel, delta


def update(mem: Memory, y: np.ndarray, p: ControllerParams = ControllerParams()) -> Memory:
    """The memory after observing ``y (B, 3)`` (the gap the controller acted on)."""
    gap = np.asarray(y, dtype=np.float64)[:, 2]
    seen = gap < 0.5 * NO_LEAD
    pred = mem.gap + mem.rate * DT
    res = gap - pred
    track = seen & mem.seen & (np.abs(res) < 10.0)
    new_gap = np.where(track, pred + p.alpha * res, gap)
    new_rate = np.where(track, mem.rate + p.beta / DT * res, 0.0)
    return replace(mem, gap=new_gap, rate=new_rate, seen=seen)


# ----------------------------------------------------------------------------- R
def lateral_table(
    d_axis: np.ndarray,
    theta_axis: np.ndarray,
    speeds: tuple[float, ...] = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0),
    horizon: float = 12.0,
    p: ControllerParams = ControllerParams(),
) -> np.ndarray:
    """``(nd, nt)`` ``V_lat``: the largest ``|d|`` over ``horizon`` seconds from each node,
    worst over ``speeds`` (constant speed, the true state observed)."""
    dd, tt = np.meshgrid(d_axis, theta_axis, indexing="ij")
    worst = np.abs(dd)
    mem = Memory.start(dd.size)
    for v in speeds:
        h, y = tt.ravel().copy(), dd.ravel().copy()
        vv = np.full(h.shape, v)
        peak = np.abs(y)
        for _ in range(round(horizon / DT)):
            obs = np.stack([h, y, np.full(h.shape, NO_LEAD)], axis=1)
            _, delta = act(obs, vv, mem, p)
            h, y, _, _ = kinematic_step(h, y, vv, np.zeros_like(vv), delta)
            peak = np.maximum(peak, np.abs(y))
        worst = np.maximum(worst, peak.reshape(dd.shape))
    return np.asarray(worst)


def gap_table(
    v_axis: np.ndarray,
    horizon: float = 20.0,
    margin: float = 1.0,
    p: ControllerParams = ControllerParams(),
    iterations: int = 30,
) -> np.ndarray:
    """``(nv, nv)`` ``g(v_E, v_F)``: the smallest bumper gap [m] from which the closed loop
    keeps ``margin`` metres against a lead braking at ``LEAD_BRAKE`` to a stop (bisection)."""
    ve, vf = np.meshgrid(v_axis, v_axis, indexing="ij")
    ve, vf = ve.ravel(), vf.ravel()
    lo = np.zeros(ve.shape)
    hi = np.full(ve.shape, 300.0)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        ok = _gap_safe(mid, ve, vf, horizon, margin, p)
        hi = np.where(ok, mid, hi)
        lo = np.where(ok, lo, mid)
    return np.asarray(hi.reshape(len(v_axis), len(v_axis)))


def _gap_safe(
    gap: np.ndarray,
    v_e: np.ndarray,
    v_f: np.ndarray,
    horizon: float,
    margin: float,
    p: ControllerParams,
) -> np.ndarray:
    """Whether the bumper gap stays above ``margin`` from ``(gap, v_e, v_f)`` with the lead
    braking at ``LEAD_BRAKE`` (the controller sees the true gap and relative speed)."""
    g, ve, vf = gap.copy(), v_e.copy(), v_f.copy()
    ok = g >= margin
    mem = Memory.start(g.size)
    for _ in range(round(horizon / DT)):
        mem = Memory(g + CAR, vf - ve, np.ones(g.size, dtype=bool))
        obs = np.stack([np.zeros_like(g), np.zeros_like(g), g + CAR], axis=1)
        accel, _ = act(obs, ve, mem, p)
        dt = 1.0 / SIM_HZ
        for _ in range(SUBSTEPS):
            a_f = np.where(vf > 0.0, -LEAD_BRAKE, 0.0)
            g = g + (vf - ve) * dt
            ve = np.maximum(ve + accel * dt, 0.0)
            vf = np.maximum(vf + a_f * dt, 0.0)
            ok &= g >= margin
    return ok


def compute_invariant_set(
    d_step: float = 0.05,
    theta_step: float = 0.01,
    v_step: float = 2.0,
    p: ControllerParams = ControllerParams(),
) -> GridInvariantSet:
    """``R`` for this system (module docstring); a few seconds at the default resolution."""
    d_axis = np.round(np.arange(-2.0, 2.0 + 1e-9, d_step), 9)
    theta_axis = np.round(np.arange(-0.3, 0.3 + 1e-9, theta_step), 9)
    v_axis = np.round(np.arange(0.0, 40.0 + 1e-9, v_step), 9)
    lat = lateral_table(d_axis, theta_axis, p=p)
    gap = gap_table(v_axis, p=p)
    return GridInvariantSet(
        d_axis,
        theta_axis,
        lat,
        LATERAL_LEVEL,
        v_axis,
        v_axis,
        gap,
        0.0,
        CAR,
        {"system": HIGHWAY.to_dict(), "procedure": "examples/highway/highway_system.py"},
        lane_width=HIGHWAY.lane_width,
    )


def check_invariance(
    rset: GridInvariantSet, n: int, seed: int, p: ControllerParams = ControllerParams()
) -> dict[str, float]:
    """Share of ``n`` states drawn in ``R`` whose successor (one step, the controller on the
    true state, a random lead acceleration) is in ``R``, per factor."""
    rng = np.random.default_rng(seed)
    out: dict[str, float] = {}
    # lateral: states drawn over the grid, kept where inside R_lat
    d = rng.uniform(-2.0, 2.0, 8 * n)
    th = rng.uniform(-0.3, 0.3, 8 * n)
    v = rng.uniform(5.0, 40.0, 8 * n)
    inside = rset.lateral(d, th) <= rset.lateral_level
    d, th, v = d[inside][:n], th[inside][:n], v[inside][:n]
    obs = np.stack([th, d, np.full(d.shape, NO_LEAD)], axis=1)
    _, delta = act(obs, v, Memory.start(d.size), p)
    h1, d1, _, _ = kinematic_step(th, d, v, np.zeros_like(v), delta)
    out["lateral"] = float(np.mean(rset.lateral(d1, h1) <= rset.lateral_level))
    out["lateral_states"] = float(d.size)
    # longitudinal: gaps within 15 m of the required one
    ve = rng.uniform(0.0, 38.0, n)
    vf = rng.uniform(0.0, 38.0, n)
    need = rset.required_gap(ve, vf)
    g = need + rng.uniform(0.0, 15.0, n)
    a_f = rng.uniform(-LEAD_BRAKE, LEAD_ACCEL, n)
    mem = Memory(g + CAR, vf - ve, np.ones(n, dtype=bool))
    obs = np.stack([np.zeros(n), np.zeros(n), g + CAR], axis=1)
    accel, _ = act(obs, ve, mem, p)
    dt = 1.0 / SIM_HZ
    for _ in range(SUBSTEPS):
        g = g + (vf - ve) * dt
        ve = np.maximum(ve + accel * dt, 0.0)
        vf = np.maximum(vf + a_f * dt, 0.0)
    out["longitudinal"] = float(np.mean(g >= rset.required_gap(ve, vf)))
    return out
