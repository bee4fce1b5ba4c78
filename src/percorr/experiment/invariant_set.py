"""The invariant set ``R`` of the ACC closed loop under the perfect observer ``h*``.

``R`` is computed by simulation-based reachability on grids, stored as plain arrays, and checked
by stepping the world. It is one set for the three controllers C1-C3 (the worst case over them
is taken at every step).

Shape of R, and the columns it reads
------------------------------------
``R = R_lat x R_long``; ``p_E`` and ``p_F`` are free. :meth:`GridInvariantSet.contains` reads
the columns ``v_E, v_F, theta, d_L, d_F`` of ``(N, 7)`` states and nothing else:

* ``R_lat = {(d_L, theta): V_lat(d_L, theta) <= d_lim}``. ``V_lat`` is the worst future value
  of ``max(|d_L|, |theta| d_lim / theta_lim)``, so from a state of ``R_lat`` the offset stays
  within ``d_lim = 1.70 m`` (< L/2) and the heading within ``theta_lim = 0.4 rad`` whatever the
  speed, curvature, pedals and controller do. ``V_lat`` is a ``(d_L, theta)`` table read
  bilinearly.
* ``R_long = {0 <= v_E <= 24, 0 <= v_F <= 30 m/s, d_F - W >= g(v_E, v_F)}``. The required bumper
  gap ``g`` is a ``(v_E, v_F)`` table read bilinearly; from a state of ``R_long`` the bumper gap
  stays ``>= min_gap = 0.5 m`` for any lead braking at up to 8 m/s^2.

The one-step map F
------------------
A row of ``x`` does not fix everything its next state depends on. ``F`` completes it the same way
every time (:func:`consistent_start`):

* chassis: the steady turn of the road-wheel angle ``delta`` the controller commands at ``x``
  (kinematic single-track values: side-slip ``atan(l_r tan(delta) / l)``, yaw rate
  ``v cos(beta) tan(delta) / l``), as if the car had been steering that way;
* controller memory consistent with the state: curvature estimate = the lane's curvature at
  ``p_E``, with the previous heading and steering chosen so that the estimator's next value is
  that curvature again; lead-speed estimate = ``v_F`` (a lead tracked for several steps, the
  previous ``d_F`` one step of relative motion back); previous speed = ``v_E``;
* bounded disturbances: the PID integral in ``[-I_max, I_max]`` (the controller's own clamp),
  the lead's acceleration in ``[-8, 3.5] m/s^2`` (RSS's ``a_brake_max`` and ``a_accel``) with its
  speed in ``[0, v_F_max]``, the lane curvature in ``[-1/150, 1/150] 1/m`` (T1-T3) and, for the
  lateral part, any ego speed in ``[0.5, 24] m/s`` and full brake or full throttle.

Lateral part: robust dynamic programming
----------------------------------------
Every node of the ``(d_L, theta)`` grid is stepped once through the world for every sampled
disturbance (controller x curvature x speed x pedal extreme): its sampled one-step reach set.
``V_lat`` is the least fixed point of ``V(n) = max(phi(n), max_w V(F_w(n)))`` with ``V`` read
bilinearly between nodes (a semi-Lagrangian Hamilton-Jacobi / viability-kernel iteration;
images off the grid count as unsafe). At the nodes ``{V <= d_lim}`` is invariant by construction
(to the iteration's tolerance); between nodes the bilinear reading is what the checks measure.
The interpolation's numerical diffusion can only raise ``V``: ``R_lat`` errs on the small side.

Longitudinal part: DryVR-style traces, closed under one step
------------------------------------------------------------
For each ``(v_E, v_F)`` node, traces of ``F`` (memory completed at every step) are simulated
from a ladder of start gaps under the extreme disturbance: the lead brakes at 8 m/s^2 to a stop,
the PID integral sits at ``+I_max`` (most throttle, least brake) and the ego's station advances
1.2 % faster than its travel (the largest effect of ``|d_L| <= L/2`` on a 150 m radius). A trace
counts if its gap stays ``>= min_gap`` and it ends with the lead at rest and an ego that full
braking stops ``min_gap`` short of it. ``g`` is the smallest start gap above which every ladder
gap counts, refined by bisection (12.5 mm). The other disturbances are covered by monotonicity:
a faster lead, more gap, a slower ego and a smaller integral each leave the ego better off (the
checks draw them at random). A trace from a node passes between nodes, where the bilinear table
can lie above it (the boundary has a kink near ``v_E = v_F``); the table is therefore closed
under one step: each node is raised until its one-step image under the extreme disturbance lies
in the interpolated set, keeping ``g`` non-decreasing in ``v_E`` and non-increasing in ``v_F``.

Why not the union of a DryVR reach tube
---------------------------------------
A reach tube's boxes over-approximate the states reached by traces from an initial set; a point
of a box that no trace visits has no guarantee, and in ``(d_L, theta)`` no axis-aligned box (nor
union of them) is invariant: ``d_L`` grows by ``v sin(theta) dt`` on a box's outer ``d_L`` face
wherever ``theta`` points outward. The level sets used here have no such faces.

What the checks show, and what they do not
------------------------------------------
:func:`check_one_step` samples fresh states uniformly in ``R`` (gap up to 100 m), draws the
track, station, lead acceleration and PID integral at random, steps the world once per
controller and reports the share of next states in ``R`` and in ``R`` grown by ``slack = 0.02 m``
(of lateral value and of gap: the documented tolerance); ``near=`` samples the edge of ``R`` and
``extreme=True`` applies the extreme disturbance, as stress tests. :func:`check_closed_loop`
runs the real closed loop (memory and chassis evolving, not completed) from states in ``R``;
:func:`check_scenarios` runs the 54 grid scenarios. The guarantee is statistical, in DryVR's
sense: it covers the sampled disturbances and the interpolation between samples. Leads braking
harder than 8 m/s^2, set speeds other than the controllers' 20 m/s and other tracks than the
150 m radius family are outside what ``R`` was computed for.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
import scipy.sparse as sparse
from scipy.stats import binomtest

from percorr.control import ControllerMemory, make_batch_controller, make_controller
from percorr.control.lateral import add_curvature, steer_from_delta
from percorr.errors import ConfigError
from percorr.experiment.grid import scenario_grid
from percorr.experiment.runner import PerfectObs, run_closed_loop
from percorr.perception.perfect import perfect_observer
from percorr.rng import make_rng
from percorr.runtime.invariant import (
    DEFAULT_INVARIANT_PATH,
    FORMAT_VERSION,
    GridInvariantSet,
    interpolate_grid,
    load_invariant_set,
    multilinear_stencil,
    save_invariant_set,
)
from percorr.sim.lead import LeadEvent, LeadProfile
from percorr.sim.scenario import Scenario
from percorr.sim.track import Track, resolve_track
from percorr.sim.vehicle import MODEL3, VehicleParams
from percorr.sim.world import COLLISION, DT, LANE_DEPARTURE, OUTCOMES, World
from percorr.types import (
    BRAKE,
    D_F,
    D_L,
    LANE_WIDTH,
    MAX_CURVATURE,
    NO_LEAD_DISTANCE,
    P_E,
    P_F,
    STATE_DIM,
    THETA,
    THROTTLE,
    V_E,
    V_F,
    FloatArray,
    IntArray,
    lead_seen,
)
from percorr.util.files import to_jsonable, write_json

__all__ = [
    "DEFAULT_INVARIANT_PATH",
    "FORMAT_VERSION",
    "GridInvariantSet",
    "InvarianceReport",
    "InvariantConfig",
    "InvariantResult",
    "StartState",
    "WorldStepper",
    "boundary_traces",
    "build_invariant_set",
    "check_closed_loop",
    "check_one_step",
    "check_scenarios",
    "compute_invariant_set",
    "consistent_start",
    "f_traces",
    "load_invariant_set",
    "one_step",
    "plot_invariant_set",
    "sample_in_set",
    "save_invariant_set",
]


# InvariantConfig().station_excess for the built-in tracks (radius 150 m): 1.18 %.
_STATION_RATE_EXCESS: Final = 1.0 / (1.0 - 0.5 * LANE_WIDTH * MAX_CURVATURE) - 1.0
_OUT_OF_GRID: Final = 1.0e3  # value given to one-step images that leave the lateral grid
_CHUNK: Final = 16384  # rows per world batch
_CLOSURE_TOL: Final = 1e-5  # [m] largest deficit left by the one-step closure of the gap table
_CLOSURE_MAX_ITER: Final = 500

Progress = Callable[[str, int, int], None]
Pedals = Literal["controller", "brake", "throttle"]


# ---------------------------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class InvariantConfig:
    """Grids, bounds and disturbances of the computation. SI units, radians.

    ``quick()`` gives a coarse version (seconds instead of a minute) for tests and smoke runs.
    """

    # lateral grid and bounds
    d_max: float = 1.75  # [m] lateral grid half-width (the lane half-width)
    d_nodes: int = 101  # nodes along d_L
    theta_max: float = 0.45  # [rad] heading grid half-width
    theta_nodes: int = 111  # nodes along theta
    theta_limit: float = 0.4  # [rad] theta_lim, the largest |theta| allowed in R
    d_limit: float = 1.70  # [m] d_lim, the largest |d_L| allowed in R (< L/2)
    lateral_speeds: tuple[float, ...] = (
        0.5,
        1.0,
        2.0,
        4.0,
        7.0,
        10.0,
        13.0,
        16.0,
        19.0,
        22.0,
        24.0,
    )
    lateral_pedals: tuple[str, ...] = ("brake", "throttle")  # pedal extremes per lateral sample
    dp_tol: float = 1e-4  # [m] stop when no node value moves more than this
    dp_max_iter: int = 2000
    # longitudinal grid and bounds
    v_e_max: float = 24.0  # [m/s]
    v_e_nodes: int = 25
    v_f_max: float = 30.0  # [m/s]
    v_f_nodes: int = 31
    min_gap: float = 0.5  # [m] smallest bumper gap R allows (R is inside d_F > W)
    gap_search_max: float = 100.0  # [m] largest start gap tried for g(v_E, v_F)
    gap_ladder: int = 21  # start gaps per round of the search
    gap_rounds: int = 3  # rounds (each divides the bracket by gap_ladder - 1)
    horizon: float = 12.0  # [s] length of the longitudinal traces
    # disturbances
    lead_brake: float = 8.0  # [m/s^2] hardest lead braking (RSS a_brake_max)
    lead_accel: float = 3.5  # [m/s^2] strongest lead acceleration (RSS a_accel)
    tracks: tuple[str, ...] = ("T2", "T3", "T1")  # lanes whose curvature the lateral part samples
    controllers: tuple[str, ...] = ("C1", "C2", "C3")

    def __post_init__(self) -> None:
        pos = ("d_max", "theta_max", "d_limit", "theta_limit", "v_e_max", "v_f_max")
        for name in (*pos, "gap_search_max", "horizon", "dp_tol", "lead_brake", "lead_accel"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"InvariantConfig.{name} must be positive, got {value!r}")
        for name in ("d_nodes", "theta_nodes", "v_e_nodes", "v_f_nodes", "gap_ladder"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 3):
                raise ConfigError(f"InvariantConfig.{name} must be an integer >= 3, got {value!r}")
        if not (isinstance(self.dp_max_iter, int) and self.dp_max_iter >= 1):
            raise ConfigError("InvariantConfig.dp_max_iter must be a positive integer")
        if not (isinstance(self.gap_rounds, int) and self.gap_rounds >= 1):
            raise ConfigError("InvariantConfig.gap_rounds must be a positive integer")
        if not self.d_limit < min(self.d_max, 0.5 * LANE_WIDTH):
            raise ConfigError(
                f"d_limit ({self.d_limit}) must be below d_max ({self.d_max}) and L/2"
            )
        if not self.theta_limit <= self.theta_max < 0.5 * math.pi:
            raise ConfigError(
                f"need theta_limit ({self.theta_limit}) <= theta_max ({self.theta_max}) < pi/2"
            )
        if not (math.isfinite(self.min_gap) and self.min_gap >= 0.0):
            raise ConfigError(f"min_gap must be >= 0, got {self.min_gap!r}")
        if not self.lateral_speeds or any(
            not (math.isfinite(v) and 0.0 < v <= self.v_e_max) for v in self.lateral_speeds
        ):
            raise ConfigError("lateral_speeds must be non-empty and in (0, v_e_max]")
        bad = set(self.lateral_pedals) - {"controller", "brake", "throttle"}
        if not self.lateral_pedals or bad:
            raise ConfigError(f"lateral_pedals must be from controller, brake, throttle: {bad}")
        if not self.controllers:
            raise ConfigError("need at least one controller")
        if not self.tracks:
            raise ConfigError("need at least one track")
        for name in self.tracks:
            resolve_track(name)  # raises ConfigError for unknown names

    @classmethod
    def quick(cls) -> InvariantConfig:
        """A coarse configuration (a few seconds): for tests and smoke runs."""
        return cls(
            d_nodes=41,
            theta_nodes=41,
            lateral_speeds=(1.0, 4.0, 10.0, 16.0, 24.0),
            lateral_pedals=("controller",),
            v_e_nodes=9,
            v_f_nodes=7,
            gap_ladder=11,
            gap_rounds=2,
            dp_tol=1e-3,
        )

    @property
    def station_excess(self) -> float:
        """Largest relative excess of the ego's station rate over its speed on ``tracks``.

        ``ds/dt = v cos(theta) / (1 - kappa d) <= v / (1 - kappa_max L / 2)``.
        """
        k_max = max(resolve_track(t).max_abs_curvature for t in self.tracks)
        return 1.0 / (1.0 - 0.5 * LANE_WIDTH * k_max) - 1.0

    def axes(self) -> dict[str, FloatArray]:
        """The four grid axes: ``d``, ``theta``, ``v_e``, ``v_f``."""
        return {
            "d": np.linspace(-self.d_max, self.d_max, self.d_nodes),
            "theta": np.linspace(-self.theta_max, self.theta_max, self.theta_nodes),
            "v_e": np.linspace(0.0, self.v_e_max, self.v_e_nodes),
            "v_f": np.linspace(0.0, self.v_f_max, self.v_f_nodes),
        }


# ---------------------------------------------------------------------------------------------
# the one-step map F
# ---------------------------------------------------------------------------------------------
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
    """Chassis and controller memory consistent with states ``x (N, 7)`` (module docstring).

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

    Worlds are cached per track and batch size (powers of two up to ``_CHUNK`` rows); any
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


def _arc_station(track: Track) -> float:
    """Station [m] in the middle of the track's longest arc (or of the track if it has none)."""
    best, station = -1.0, 0.5 * track.length
    for start, seg in zip(track.segment_starts, track.segments, strict=True):
        if seg.kind == "arc" and seg.length > best:
            best, station = seg.length, float(start + 0.5 * seg.length)
    return station


# ---------------------------------------------------------------------------------------------
# lateral part
# ---------------------------------------------------------------------------------------------
def _lateral_value(
    cfg: InvariantConfig, stepper: WorldStepper, progress: Progress | None
) -> tuple[FloatArray, dict[str, Any]]:
    """``V_lat`` on the grid by the robust fixed-point iteration, and statistics."""
    ax = cfg.axes()
    dd, tt = np.meshgrid(ax["d"], ax["theta"], indexing="ij")
    nodes = np.stack([dd.ravel(), tt.ravel()], axis=1)
    n = nodes.shape[0]
    speeds = np.asarray(cfg.lateral_speeds, dtype=np.float64)
    tracks = list(cfg.tracks)
    groups = [(c, t, ped) for c in cfg.controllers for t in tracks for ped in cfg.lateral_pedals]
    n_w = len(groups) * speeds.size
    images = np.empty((n, n_w, 2))
    x = np.zeros((speeds.size, n, STATE_DIM))
    x[:, :, V_E] = speeds[:, None]
    x[:, :, V_F] = speeds[:, None]
    x[:, :, THETA] = nodes[None, :, 1]
    x[:, :, D_L] = nodes[None, :, 0]
    x[:, :, D_F] = NO_LEAD_DISTANCE
    for k, (c, t, ped) in enumerate(groups):
        track = resolve_track(t)
        xk = x.copy()
        xk[:, :, P_E] = _arc_station(track)
        xk[:, :, P_F] = xk[:, :, P_E] + xk[:, :, D_F]
        pedals: Pedals = (
            "brake" if ped == "brake" else "throttle" if ped == "throttle" else "controller"
        )
        xn = stepper.step(xk.reshape(-1, STATE_DIM), c, t, pedals=pedals)
        xn = xn.reshape(speeds.size, n, STATE_DIM)
        cols = slice(k * speeds.size, (k + 1) * speeds.size)
        images[:, cols, 0] = xn[:, :, D_L].T
        images[:, cols, 1] = xn[:, :, THETA].T
        if progress is not None:
            progress("lateral one-step images", k + 1, len(groups))
    idx, wgt, inside = multilinear_stencil(images.reshape(-1, 2), (ax["d"], ax["theta"]))
    del images
    m, k = idx.shape
    indptr = np.arange(0, m * k + 1, k, dtype=np.int64)
    interp = sparse.csr_matrix((wgt.ravel(), idx.ravel().astype(np.int32), indptr), shape=(m, n))
    del idx, wgt
    off = ~inside
    phi = np.maximum(np.abs(nodes[:, 0]), np.abs(nodes[:, 1]) * cfg.d_limit / cfg.theta_limit)
    value = phi.copy()
    change = np.inf
    it = 0
    for it in range(1, cfg.dp_max_iter + 1):
        nxt = interp @ value
        nxt[off] = _OUT_OF_GRID
        new = np.maximum(phi, nxt.reshape(n, n_w).max(axis=1))
        change = float(np.max(np.abs(new - value)))
        value = new
        if progress is not None and it % 25 == 0:
            progress("lateral fixed point", it, cfg.dp_max_iter)
        if change < cfg.dp_tol:
            break
    final = interp @ value
    final[off] = _OUT_OF_GRID
    arg = final.reshape(n, n_w).argmax(axis=1)
    active = value <= cfg.d_limit
    counts = np.bincount(arg[active] // speeds.size, minlength=len(groups))
    speed_counts = np.bincount(arg[active] % speeds.size, minlength=speeds.size)
    stats = {
        "lateral_worst_case_by_group": {
            "/".join(g): int(k) for g, k in zip(groups, counts, strict=True)
        },
        "lateral_worst_case_by_speed": {
            f"{v:g}": int(k) for v, k in zip(speeds, speed_counts, strict=True)
        },
        "lateral_disturbances": n_w,
        "lateral_rows": n * n_w,
        "lateral_iterations": it,
        "lateral_last_change": change,
        "lateral_images_off_grid": int(off.sum()),
    }
    return value.reshape(cfg.d_nodes, cfg.theta_nodes), stats


# ---------------------------------------------------------------------------------------------
# longitudinal part
# ---------------------------------------------------------------------------------------------
def f_traces(
    v_e: FloatArray,
    v_f: FloatArray,
    gap: FloatArray,
    steps: int,
    *,
    lead_brake: float,
    integral: float,
    station_excess: float = _STATION_RATE_EXCESS,
    vehicle: VehicleParams = MODEL3,
    dt: float = DT,
    controller: str = "C1",
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Longitudinal traces of ``F`` on a straight under the extreme disturbance.

    Rows start at speeds ``v_e``, ``v_f`` (N,) [m/s] and bumper gap ``gap`` (N,) [m]; the lead
    brakes at ``lead_brake`` to a stop, the controller's memory is completed at every step with
    the PID integral ``integral`` and the ego's station advances ``1 + station_excess`` times its
    travel. Returns ``(v_E, v_F, gap)``, each ``(steps + 1, N)``; the straight is long enough
    for the traces (a row the world sees collide is frozen there, and fails anyway).
    """
    n = len(v_e)
    world = World([Scenario(name="invariant", track="T3")] * n, vehicle=vehicle, dt=dt)
    world.reset(0)
    ctrl = make_controller(controller)
    p = ctrl.params
    ego = np.zeros((n, 6))
    ego[:, 3] = v_e
    world.ego = ego
    lead_s = np.asarray(gap, dtype=np.float64) + vehicle.length
    lead_v = np.asarray(v_f, dtype=np.float64).copy()
    trace_ve = [np.asarray(v_e, dtype=np.float64)]
    trace_vf = [lead_v.copy()]
    trace_gap = [np.asarray(gap, dtype=np.float64)]
    s_ego = np.zeros(n)
    v = trace_ve[0].copy()
    i_row = np.full(n, integral)
    for _ in range(steps):
        x = np.zeros((n, STATE_DIM))
        x[:, P_E], x[:, P_F], x[:, V_E], x[:, V_F] = s_ego, lead_s, v, lead_v
        x[:, D_F] = lead_s - s_ego
        y = perfect_observer(x)
        seen = lead_seen(y)
        mem = ControllerMemory(
            set_speed=np.full(n, p.set_speed),
            curvature=np.zeros(n),
            prev_theta=np.zeros(n),
            prev_delta=np.zeros(n),
            speed_integral=i_row,
            prev_speed=v,
            prev_d_f=np.where(seen, x[:, D_F] - (lead_v - v) * dt, 0.0),
            lead_speed=np.where(seen, lead_v, v),
            lead_age=np.where(seen, 5, 0).astype(np.int64),
            steps=np.full(n, 5, dtype=np.int64),
        )
        u, _ = ctrl.act(y, v, mem, dt)
        world.lead_s, world.lead_v = lead_s, lead_v
        world.step(u)
        xn = world.x
        # the ego's station advances (1 + station_excess) times its travel: move the chassis on
        s_ego = s_ego + (xn[:, P_E] - s_ego) * (1.0 + station_excess)
        world.ego[:, 0] = s_ego
        v = xn[:, V_E]
        v1 = np.maximum(lead_v - lead_brake * dt, 0.0)
        lead_s = lead_s + 0.5 * (lead_v + v1) * dt
        lead_v = v1
        trace_ve.append(v.copy())
        trace_vf.append(lead_v.copy())
        trace_gap.append(lead_s - s_ego - vehicle.length)
    return np.stack(trace_ve), np.stack(trace_vf), np.stack(trace_gap)


def _required_gap(
    cfg: InvariantConfig, stepper: WorldStepper, progress: Progress | None
) -> tuple[FloatArray, FloatArray, dict[str, Any]]:
    """Required gap table: traced boundary, then closed under one-step consistency."""
    ax = cfg.axes()
    grid_e, grid_f = np.meshgrid(ax["v_e"], ax["v_f"], indexing="ij")
    ve, vf = grid_e.ravel(), grid_f.ravel()
    pairs = ve.size
    steps = round(cfg.horizon / DT)
    lo = np.full(pairs, 0.0)
    hi = np.full(pairs, cfg.gap_search_max)
    stats: dict[str, Any] = {"longitudinal_pairs": pairs, "longitudinal_steps": steps}
    params = make_controller(cfg.controllers[0]).params
    full_brake = min(params.max_brake_decel, stepper.vehicle.max_brake_decel)
    excess = cfg.station_excess
    non_monotone = 0
    unsettled = 0
    final_speed = 0.0
    for r in range(cfg.gap_rounds):
        ladder = np.linspace(0.0, 1.0, cfg.gap_ladder)
        gaps = lo[:, None] + (hi - lo)[:, None] * ladder[None, :]
        tv, tf, tg = f_traces(
            np.repeat(ve, cfg.gap_ladder),
            np.repeat(vf, cfg.gap_ladder),
            gaps.ravel(),
            steps,
            lead_brake=cfg.lead_brake,
            integral=params.pid.integral_limit,
            station_excess=excess,
            vehicle=stepper.vehicle,
            controller=cfg.controllers[0],
        )
        # a trace counts when its gap stays >= min_gap and it ends with the lead at rest and an
        # ego that full braking stops at least min_gap short of it (the RSS response brakes
        # at least that hard once it is needed; the station excess lengthens the stop)
        stop = (1.0 + excess) * tv[-1] ** 2 / (2.0 * full_brake)
        settled = (tf[-1] <= 0.0) & (tg[-1] - cfg.min_gap >= stop)
        kept = tg.min(axis=0) >= cfg.min_gap
        unsettled += int(np.sum(kept & ~settled))
        ok = (kept & settled).reshape(pairs, cfg.gap_ladder)
        if r == 0 and not ok[:, -1].all():
            bad = np.flatnonzero(~ok[:, -1])
            raise ConfigError(
                f"no start gap up to gap_search_max={cfg.gap_search_max} m keeps the ego safe at "
                f"v_E={ve[bad[0]]}, v_F={vf[bad[0]]} m/s; raise gap_search_max or lower v_e_max"
            )
        non_monotone += int(np.sum(np.any(np.diff(ok.astype(np.int8), axis=1) < 0, axis=1)))
        # smallest ladder gap from which every larger ladder gap is safe
        last_bad = np.where(~ok, np.arange(cfg.gap_ladder)[None, :], -1).max(axis=1)
        first_ok = np.minimum(last_bad + 1, cfg.gap_ladder - 1)
        new_hi = gaps[np.arange(pairs), first_ok]
        new_lo = np.where(first_ok > 0, gaps[np.arange(pairs), np.maximum(first_ok - 1, 0)], new_hi)
        lo, hi = new_lo, new_hi
        ok_rows = ok.ravel()
        final_speed = max(final_speed, float(tv[-1][ok_rows].max(initial=0.0)))
        if progress is not None:
            progress("longitudinal traces", r + 1, cfg.gap_rounds)
    traced = hi.reshape(cfg.v_e_nodes, cfg.v_f_nodes)
    table, closure = _close_gap_table(traced, cfg, stepper)
    stats.update(
        {
            "longitudinal_non_monotone_pairs": non_monotone,
            "longitudinal_unsettled_traces": unsettled,
            "longitudinal_max_final_speed_safe": final_speed,
            "gap_resolution": float(np.max(hi - lo)),
            **closure,
        }
    )
    return table, traced, stats


def _close_gap_table(
    traced: FloatArray, cfg: InvariantConfig, stepper: WorldStepper
) -> tuple[FloatArray, dict[str, Any]]:
    """Raise the traced table until every node's one-step image lies in the interpolated set.

    The node ``(v_E, v_F)`` on its boundary ``gap = g`` is stepped once under the extreme
    disturbance (lead braking at ``lead_brake``, integral ``+I_max``, station excess); where
    its image falls below the bilinear boundary at the image speeds, ``g`` is raised by twice
    the deficit (the node's own weight in the image's stencil is about one half). The table is
    kept non-decreasing in ``v_E`` and non-increasing in ``v_F`` (both only raise it). Iterated
    to a fixed point; returns the table and statistics.
    """
    ax = cfg.axes()
    grid_e, grid_f = np.meshgrid(ax["v_e"], ax["v_f"], indexing="ij")
    ve, vf = grid_e.ravel(), grid_f.ravel()
    i_max = make_controller(cfg.controllers[0]).params.pid.integral_limit
    w = stepper.vehicle.length
    table = _monotone(traced.copy())
    deficit_max = np.inf
    it = 0
    for it in range(1, _CLOSURE_MAX_ITER + 1):  # noqa: B007 (the count is reported)
        x = np.zeros((ve.size, STATE_DIM))
        x[:, P_E] = 100.0
        x[:, V_E], x[:, V_F] = ve, vf
        x[:, D_F] = table.ravel() + w
        x[:, P_F] = x[:, P_E] + x[:, D_F]
        xn = stepper.step(
            x,
            cfg.controllers[0],
            "T3",
            lead_accel=-cfg.lead_brake,
            integral=i_max,
            v_f_max=cfg.v_f_max,
        )
        gap_next = xn[:, D_F] - w - cfg.station_excess * (xn[:, P_E] - x[:, P_E])
        need, _ = interpolate_grid(table, (ax["v_e"], ax["v_f"]), xn[:, [V_E, V_F]])
        deficit = np.maximum(need - gap_next, 0.0)
        deficit_max = float(deficit.max())
        if deficit_max < _CLOSURE_TOL:
            break
        table = _monotone(table + 2.0 * deficit.reshape(table.shape))
    return table, {
        "closure_iterations": it,
        "closure_residual": deficit_max,
        "closure_max_raise": float(np.max(table - traced)),
    }


def _monotone(table: FloatArray) -> FloatArray:
    """Least table above ``table`` non-decreasing along axis 0 and non-increasing along 1."""
    out = np.maximum.accumulate(table, axis=0)
    return np.asarray(np.maximum.accumulate(out[:, ::-1], axis=1)[:, ::-1])


# ---------------------------------------------------------------------------------------------
# driver
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class InvariantResult:
    """:func:`compute_invariant_set` output: the set and how it was obtained."""

    invariant_set: GridInvariantSet
    config: InvariantConfig
    traced_gap: FloatArray  # (ne, nf) [m] required gap from the traces, before the closure
    stats: dict[str, Any] = field(default_factory=dict)


def compute_invariant_set(
    config: InvariantConfig | None = None,
    progress: Progress | None = None,
    vehicle: VehicleParams = MODEL3,
) -> InvariantResult:
    """Compute ``R`` (deterministic: no random numbers are drawn)."""
    cfg = config or InvariantConfig()
    params = {c: make_controller(c).params for c in cfg.controllers}
    if len({repr(p) for p in params.values()}) != 1:
        raise ConfigError("the longitudinal traces assume C1-C3 share ControllerParams")
    t0 = time.perf_counter()
    stepper = WorldStepper(vehicle, DT)
    lateral, lat_stats = _lateral_value(cfg, stepper, progress)
    t1 = time.perf_counter()
    table, traced, lon_stats = _required_gap(cfg, stepper, progress)
    t2 = time.perf_counter()
    ax = cfg.axes()
    stats = {**lat_stats, **lon_stats, "seconds_lateral": t1 - t0, "seconds_longitudinal": t2 - t1}
    meta = {
        "config": to_jsonable(asdict(cfg)),
        "stats": to_jsonable(stats),
        "columns": ["v_E", "v_F", "theta", "d_L", "d_F"],
    }
    rset = GridInvariantSet(
        ax["d"],
        ax["theta"],
        lateral,
        cfg.d_limit,
        ax["v_e"],
        ax["v_f"],
        table,
        0.0,
        vehicle.length,
        meta,
    )
    return InvariantResult(rset, cfg, traced, stats)


# ---------------------------------------------------------------------------------------------
# checks
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class InvarianceReport:
    """Share of next states inside ``R`` for one controller."""

    controller: str
    samples: int
    inside: int  # next states in R
    inside_slack: int  # next states in R grown by `slack`
    slack: float  # [m]
    worst_lateral: float  # [m] smallest lateral margin of a next state (< 0: left R_lat)
    worst_gap: float  # [m] smallest gap margin of a next state
    share_ci: tuple[float, float]  # 95 % Clopper-Pearson interval of inside / samples

    @property
    def share(self) -> float:
        return self.inside / self.samples if self.samples else float("nan")

    @property
    def share_slack(self) -> float:
        return self.inside_slack / self.samples if self.samples else float("nan")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["share"], d["share_slack"] = self.share, self.share_slack
        d["share_ci"] = list(self.share_ci)
        return d


def sample_in_set(
    invariant_set: GridInvariantSet,
    n: int,
    rng: np.random.Generator,
    gap_max: float = 100.0,
    near: Literal["lateral", "gap"] | None = None,
    shell: float = 0.05,
) -> FloatArray:
    """``(n, 7)`` states uniform in ``R`` with bumper gap <= ``gap_max`` [m] (rejection sampling).

    ``near="lateral"`` keeps only states whose lateral margin is below ``shell`` [m];
    ``near="gap"`` then redraws the gap uniformly within ``shell`` of the required gap (states on
    the edge of ``R``, for stress tests). ``p_E`` is 0 and ``p_F = d_F``.
    """
    if n < 1:
        raise ConfigError(f"need at least one sample, got {n}")
    lo, hi = invariant_set.bounding_box()
    lo[D_F] = invariant_set.vehicle_length
    hi[D_F] = invariant_set.vehicle_length + gap_max
    cols = list(GridInvariantSet.columns)
    out: list[FloatArray] = []
    have = 0
    for _ in range(10_000):
        x = np.zeros((max(4 * (n - have), 4096), STATE_DIM))
        x[:, cols] = rng.uniform(lo[cols], hi[cols], size=(x.shape[0], len(cols)))
        x[:, P_F] = x[:, D_F]
        lat, gap = invariant_set.margins(x)
        keep = (lat >= 0.0) & (gap >= 0.0)
        if near == "lateral":
            keep &= lat <= shell
        out.append(x[keep])
        have += int(keep.sum())
        if have >= n:
            break
    else:  # pragma: no cover - needs an almost empty set
        raise ConfigError("could not sample the invariant set (is it empty?)")
    x = np.concatenate(out)[:n]
    if near == "gap":
        need = invariant_set.required_gap(x[:, V_E], x[:, V_F])
        x[:, D_F] = invariant_set.vehicle_length + need + rng.uniform(0.0, shell, size=n)
        x[:, P_F] = x[:, D_F]
    return x


def check_one_step(
    invariant_set: GridInvariantSet,
    n: int = 10_000,
    seed: int = 0,
    controllers: Sequence[str] = ("C1", "C2", "C3"),
    slack: float = 0.02,
    lead_brake: float = 8.0,
    lead_accel: float = 3.5,
    tracks: Sequence[str] = ("T1", "T2", "T3"),
    near: Literal["lateral", "gap"] | None = None,
    extreme: bool = False,
    progress: Progress | None = None,
) -> tuple[dict[str, InvarianceReport], dict[str, FloatArray]]:
    """One-step invariance of ``R`` per controller on ``n`` fresh samples.

    Samples are uniform in ``R`` (or on its edge, see ``near`` in :func:`sample_in_set`). Each
    gets a random track among ``tracks``, a station uniform along it, a lead acceleration
    uniform in ``[-lead_brake, lead_accel]`` and a PID integral uniform in ``[-I_max, I_max]``
    (``extreme=True``: the lead brakes at ``lead_brake`` and the integral is ``+I_max`` for
    every row); the same draws serve every controller. Returns the reports and the arrays
    (``x``, ``track`` index, ``next_<C>`` per controller).
    """
    rng = make_rng(seed)
    x = sample_in_set(invariant_set, n, rng, near=near)
    track_idx = rng.integers(0, len(tracks), size=n)
    lengths = np.array([resolve_track(t).length for t in tracks])
    x[:, P_E] = rng.uniform(0.0, 1.0, size=n) * lengths[track_idx]
    x[:, P_F] = x[:, P_E] + x[:, D_F]
    i_max = make_controller(controllers[0]).params.pid.integral_limit
    acc = rng.uniform(-lead_brake, lead_accel, size=n)
    integral = rng.uniform(-i_max, i_max, size=n)
    if extreme:
        acc = np.full(n, -lead_brake)
        integral = np.full(n, i_max)
    v_f_max = float(invariant_set.v_f_axis[-1])
    reports: dict[str, InvarianceReport] = {}
    arrays: dict[str, FloatArray] = {"x": x, "track": track_idx.astype(np.float64)}
    stepper = WorldStepper(MODEL3, DT)
    for ci, c in enumerate(controllers):
        xn = np.empty_like(x)
        for ti, t in enumerate(tracks):
            rows = np.flatnonzero(track_idx == ti)
            if rows.size:
                xn[rows] = stepper.step(
                    x[rows], c, t, lead_accel=acc[rows], integral=integral[rows], v_f_max=v_f_max
                )
        reports[c] = _report(invariant_set, c, xn, slack)
        arrays[f"next_{c}"] = xn
        if progress is not None:
            progress("one-step check", ci + 1, len(controllers))
    return reports, arrays


def _report(
    invariant_set: GridInvariantSet, controller: str, xn: FloatArray, slack: float
) -> InvarianceReport:
    lat, gap = invariant_set.margins(xn)
    n = xn.shape[0]
    inside = int(np.sum((lat >= 0.0) & (gap >= 0.0)))
    inside_slack = int(np.sum((lat >= -slack) & (gap >= -slack)))
    ci_lo, ci_hi = binomtest(inside, n).proportion_ci(confidence_level=0.95)
    return InvarianceReport(
        controller=controller,
        samples=n,
        inside=inside,
        inside_slack=inside_slack,
        slack=slack,
        worst_lateral=float(lat.min()),
        worst_gap=float(gap.min()),
        share_ci=(float(ci_lo), float(ci_hi)),
    )


def check_closed_loop(
    invariant_set: GridInvariantSet,
    n: int = 300,
    seconds: float = 10.0,
    seed: int = 0,
    controllers: Sequence[str] = ("C1", "C2", "C3"),
    lead_brake: float = 8.0,
) -> tuple[dict[str, Any], dict[str, FloatArray]]:
    """Closed-loop runs from states in ``R`` with memory and chassis evolving freely.

    ``n`` states are drawn uniformly in ``R`` (gap <= 60 m) and completed once by
    :func:`consistent_start` (random PID integral); each row gets a random track, a start
    station in ``[0, 150]`` m and a lead that brakes once, at a random time in ``[0, 3]`` s and
    a random rate in ``[1, lead_brake]`` m/s^2, to a random speed, holds 3 s and resumes. The
    same rows run ``seconds`` under each controller. Reports per controller the share of runs
    that never leave ``R`` and the share of visited states in ``R``; returns the traces
    ``x_<C> (T+1, n, 7)``.
    """
    rng = make_rng(seed)
    x0 = sample_in_set(invariant_set, n, rng, gap_max=60.0)
    tracks = ("T1", "T2", "T3")
    track_idx = rng.integers(0, len(tracks), size=n)
    x0[:, P_E] = rng.uniform(0.0, 150.0, size=n)
    x0[:, P_F] = x0[:, P_E] + x0[:, D_F]
    i_max = make_controller(controllers[0]).params.pid.integral_limit
    integral = rng.uniform(-i_max, i_max, size=n)
    t_brake = rng.uniform(0.0, 3.0, size=n)
    decel = rng.uniform(1.0, lead_brake, size=n)
    target = rng.uniform(0.0, 1.0, size=n) * x0[:, V_F]
    cruise = np.minimum(x0[:, V_F], invariant_set.v_f_axis[-1])
    scenarios = [
        Scenario(
            name=f"r{i}",
            track=tracks[track_idx[i]],
            lead=LeadProfile(
                cruise_speed=float(cruise[i]),
                events=(LeadEvent(float(t_brake[i]), float(target[i]), float(decel[i]), 3.0),),
            ),
        )
        for i in range(n)
    ]
    steps = round(seconds / DT)
    summary: dict[str, Any] = {}
    arrays: dict[str, FloatArray] = {"x0": x0}
    for c in controllers:
        world = World(scenarios)
        world.reset(seed)
        ctrl = make_controller(c)
        ego = np.empty((n, 6))
        memory_parts = []
        for ti in range(len(tracks)):
            rows = np.flatnonzero(track_idx == ti)
            if rows.size == 0:
                continue
            start = consistent_start(x0[rows], c, world.tracks[rows[0]], integral[rows])
            ego[rows] = start.ego
            memory_parts.append((rows, start.memory))
        world.ego = ego
        world.lead_s = x0[:, P_E] + x0[:, D_F]
        world.lead_v = x0[:, V_F].copy()
        memory = _merge_memory(memory_parts, n)
        xs = [x0.copy()]
        alive = [np.ones(n, dtype=bool)]
        for _ in range(steps):
            x = xs[-1]
            u, memory = ctrl.act(perfect_observer(x), np.maximum(x[:, V_E], 0.0), memory, DT)
            running = ~world.done
            world.step(u)
            xs.append(world.x)
            alive.append(running & ~world.done)
        traj = np.stack(xs)
        live = np.stack(alive)
        inside = invariant_set.contains(traj)
        never_left = np.all(inside | ~live, axis=0)
        summary[c] = {
            "runs": n,
            "runs_never_left": int(never_left.sum()),
            "share_runs": float(never_left.mean()),
            "states": int(live.sum()),
            "states_inside": int((inside & live).sum()),
            "share_states": float((inside & live).sum() / live.sum()),
            "unsafe_runs": int(np.sum(np.isin(world.outcome, (COLLISION, LANE_DEPARTURE)))),
        }
        arrays[f"x_{c}"] = traj
        arrays[f"alive_{c}"] = live.astype(np.float64)
    return summary, arrays


def _merge_memory(parts: Sequence[tuple[IntArray, ControllerMemory]], n: int) -> ControllerMemory:
    fields_: dict[str, np.ndarray] = {}
    for name in ControllerMemory.__dataclass_fields__:
        dtype = np.int64 if name in ("lead_age", "steps") else np.float64
        arr = np.zeros(n, dtype=dtype)
        for rows, mem in parts:
            arr[rows] = getattr(mem, name)
        fields_[name] = arr
    return ControllerMemory(**fields_)


def check_scenarios(
    invariant_set: GridInvariantSet, seed: int = 0
) -> tuple[dict[str, Any], dict[str, FloatArray]]:
    """Run the 54 grid scenarios under ``h*`` and count visited states inside ``R``.

    Returns a summary (per controller: states, inside, worst margins, outcomes) and the traces
    ``x (T+1, 54, 7)`` with the ``running`` mask ``(T+1, 54)``.
    """
    scenarios = scenario_grid()
    world = World(scenarios)
    log = run_closed_loop(
        world, make_batch_controller([s.controller for s in scenarios]), PerfectObs(), seed=seed
    )
    alive = np.concatenate([np.ones((1, len(scenarios)), dtype=bool), log.running], axis=0)
    summary: dict[str, Any] = {}
    for c in sorted({s.controller for s in scenarios}):
        cols = [i for i, s in enumerate(scenarios) if s.controller == c]
        xs = log.x[:, cols][alive[:, cols]]
        lat, gap = invariant_set.margins(xs)
        summary[c] = {
            "states": int(xs.shape[0]),
            "inside": int(np.sum((lat >= 0) & (gap >= 0))),
            "worst_lateral": float(lat.min()),
            "worst_gap": float(gap.min()),
            "outcomes": sorted({OUTCOMES[int(log.outcome[i])] for i in cols}),
        }
    return summary, {"x": log.x, "alive": alive.astype(np.float64)}


# ---------------------------------------------------------------------------------------------
# figure
# ---------------------------------------------------------------------------------------------
def boundary_traces(
    invariant_set: GridInvariantSet,
    speeds: Sequence[tuple[float, float]] = ((24.0, 0.0), (20.0, 8.0), (16.0, 16.0), (12.0, 4.0)),
    seconds: float = 6.0,
    lead_brake: float = 8.0,
) -> tuple[FloatArray, FloatArray]:
    """Longitudinal traces of ``F`` from the boundary of ``R_long`` under the extreme lead.

    Starts at ``(v_E, v_F)`` pairs on the required gap; returns ``(v_E, gap)``, each
    ``(T + 1, K)``.
    """
    ve = np.array([a for a, _ in speeds], dtype=np.float64)
    vf = np.array([b for _, b in speeds], dtype=np.float64)
    gap = invariant_set.required_gap(ve, vf)
    i_max = make_controller("C1").params.pid.integral_limit
    tv, _, tg = f_traces(ve, vf, gap, round(seconds / DT), lead_brake=lead_brake, integral=i_max)
    return tv, tg


def plot_invariant_set(
    invariant_set: GridInvariantSet,
    path: str | Path,
    traces: dict[str, np.ndarray] | None = None,
) -> Path:
    """Projection figure of ``R`` with saved traces; returns the PNG path.

    Panels: ``R_lat`` in ``(d_L, theta)``; ``R_long`` as bumper gap over ``v_E`` for a few
    ``v_F``; the required gap over ``(v_F, v_E)``. ``traces`` may hold ``grid_x``/``grid_alive``
    (the 54 grid runs), ``loop_x``/``loop_alive`` (closed-loop runs from states in ``R``) and
    ``lon_ve``/``lon_gap`` (:func:`boundary_traces`).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    traces = traces or {}
    r = invariant_set
    fig, axes = plt.subplots(1, 3, figsize=(17, 5.4))
    ax = axes[0]
    val = np.where(r.lateral_value <= r.lateral_level, r.lateral_value, np.nan)
    cs = ax.contourf(r.d_axis, r.theta_axis, val.T, levels=12, cmap="Blues_r", alpha=0.9)
    fig.colorbar(cs, ax=ax, label="worst future lateral value $V_{lat}$ [m]")
    ax.contour(r.d_axis, r.theta_axis, r.lateral_value.T, levels=[r.lateral_level], colors="k")
    for key, colour, width in (("loop", "tab:orange", 0.7), ("grid", "tab:red", 0.9)):
        if f"{key}_x" in traces:
            xs, alive = traces[f"{key}_x"], traces[f"{key}_alive"].astype(bool)
            for b in range(xs.shape[1]):
                m = alive[:, b]
                ax.plot(xs[m, b, D_L], xs[m, b, THETA], color=colour, lw=width, alpha=0.7)
                if key == "loop":
                    ax.plot(xs[0, b, D_L], xs[0, b, THETA], "o", color=colour, ms=2.5)
    for side in (-0.5 * LANE_WIDTH, 0.5 * LANE_WIDTH):
        ax.axvline(side, color="gray", ls="--", lw=0.8)
    ax.set_xlim(-0.5 * LANE_WIDTH - 0.15, 0.5 * LANE_WIDTH + 0.15)
    ax.set_xlabel("$d_L$ [m] (dashed: lane edges)")
    ax.set_ylabel(r"$\theta$ [rad]")
    ax.set_title(
        "$R_{lat}$ (black: boundary). Orange: closed-loop runs from states in R;\n"
        "red: the 54 grid runs under h*",
        fontsize=9,
    )
    ax = axes[1]
    ve = np.linspace(0.0, r.v_e_axis[-1], 241)
    colours = ("tab:red", "tab:orange", "tab:green", "tab:blue")
    for vf, colour in zip((0.0, 8.0, 16.0, 24.0), colours, strict=True):
        if vf <= r.v_f_axis[-1]:
            need = r.required_gap(ve, np.full_like(ve, vf))
            ax.plot(ve, need, color=colour, label=f"boundary at $v_F$ = {vf:g} m/s")
    if "lon_ve" in traces:
        tv, tg = traces["lon_ve"], traces["lon_gap"]
        for k in range(tv.shape[1]):
            ax.plot(tv[:, k], tg[:, k], color="black", lw=0.9, ls=":")
        ax.plot([], [], color="black", ls=":", label="F from the boundary, lead braking 8 m/s$^2$")
    if "grid_x" in traces:
        xs, alive = traces["grid_x"], traces["grid_alive"].astype(bool)
        pts = xs[alive]
        ax.scatter(
            pts[:, V_E],
            pts[:, D_F] - r.vehicle_length,
            s=1,
            c="tab:purple",
            alpha=0.25,
            label="54 grid runs (any $v_F$)",
        )
    ax.set_xlabel("$v_E$ [m/s]")
    ax.set_ylabel("bumper gap $d_F - W$ [m]")
    ax.set_ylim(0.0, 60.0)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title("$R_{long}$: states above the curve of their $v_F$", fontsize=9)
    ax = axes[2]
    im = ax.pcolormesh(
        r.v_f_axis,
        r.v_e_axis,
        r.required_gap_table + r.gap_margin,
        shading="nearest",
        cmap="viridis",
    )
    fig.colorbar(im, ax=ax, label="required bumper gap g [m]")
    ax.set_xlabel("$v_F$ [m/s]")
    ax.set_ylabel("$v_E$ [m/s]")
    ax.set_title("$R_{long}$: required gap over the two speeds", fontsize=9)
    check = r.metadata.get("check", {}).get("one_step", {})
    if check:
        text = ", ".join(f"{c} {v['share'] * 100:.2f}%" for c, v in check.items())
        n = next(iter(check.values()))["samples"]
        fig.suptitle(f"One-step invariance on {n} fresh states uniform in R: {text}", fontsize=10)
    fig.tight_layout()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


# ---------------------------------------------------------------------------------------------
# everything, for the command line
# ---------------------------------------------------------------------------------------------
def build_invariant_set(
    out: str | Path,
    config: InvariantConfig | None = None,
    samples: int = 20_000,
    runs: int = 300,
    seed: int = 0,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Compute ``R``, check it, and write ``out/``: ``invariant_set.npz`` (the set, with the
    check results in its metadata), ``invariant_check.json``, ``invariant_traces.npz`` and
    ``invariant_set.png``. Returns the check results.
    """
    out_dir = Path(out)
    result = compute_invariant_set(config, progress)
    rset = result.invariant_set
    cfg = result.config
    lb, la, ctrls = cfg.lead_brake, cfg.lead_accel, cfg.controllers
    one, _ = check_one_step(
        rset,
        n=samples,
        seed=seed,
        controllers=ctrls,
        lead_brake=lb,
        lead_accel=la,
        progress=progress,
    )
    edges: dict[str, Any] = {}
    nears: tuple[Literal["lateral", "gap"], ...] = ("lateral", "gap")
    for near in nears:
        for extreme in (False, True):
            rep, _ = check_one_step(
                rset,
                n=max(samples // 4, 1),
                seed=seed + 1,
                controllers=ctrls,
                lead_brake=lb,
                lead_accel=la,
                near=near,
                extreme=extreme,
            )
            key = f"edge_{near}" + ("_extreme" if extreme else "")
            edges[key] = {c: r.to_dict() for c, r in rep.items()}
    if progress is not None:
        progress("edge checks", 1, 1)
    loop, loop_arrays = check_closed_loop(
        rset, n=runs, seed=seed, controllers=cfg.controllers, lead_brake=cfg.lead_brake
    )
    if progress is not None:
        progress("closed-loop runs", 1, 1)
    grid, grid_arrays = check_scenarios(rset, seed=seed)
    if progress is not None:
        progress("grid scenarios", 1, 1)
    checks: dict[str, Any] = {
        "one_step": {c: r.to_dict() for c, r in one.items()},
        **edges,
        "closed_loop": loop,
        "grid": grid,
        "seed": seed,
    }
    rset.metadata["check"] = to_jsonable(checks)
    save_invariant_set(rset, out_dir / "invariant_set.npz")
    write_json(
        out_dir / "invariant_check.json",
        {"stats": to_jsonable(result.stats), **rset.metadata["check"]},
        indent=2,
    )
    lon_ve, lon_gap = boundary_traces(rset, lead_brake=result.config.lead_brake)
    k = min(40, runs)
    traces = {
        "grid_x": grid_arrays["x"],
        "grid_alive": grid_arrays["alive"],
        "loop_x": loop_arrays["x_C1"][:, :k],
        "loop_alive": loop_arrays["alive_C1"][:, :k],
        "lon_ve": lon_ve,
        "lon_gap": lon_gap,
        "traced_gap": result.traced_gap,
    }
    with (out_dir / "invariant_traces.npz").open("wb") as fh:
        np.savez_compressed(fh, **traces)  # type: ignore[arg-type]
    plot_invariant_set(rset, out_dir / "invariant_set.png", traces)
    return checks
