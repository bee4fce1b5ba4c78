"""The batched closed-loop world: B scenarios stepped in lockstep.

Each scene has an ego car (single-track dynamics driven by throttle/brake/steer) and a lead car
that follows the lane centre with its scripted speed profile. The world computes the paper's
ground-truth state ``x`` (see :mod:`percorr.types`), checks safety, and renders the ego camera.

An episode of a scene ends at the first of: the ego's body centre crossing the finish line
(``finished``, timed where the line was crossed within the step), an unsafe state
(``collision``: d_F <= vehicle length; ``lane_departure``: |d_L| >= L/2), or the scenario's
timeout (``timeout``). Ended scenes are frozen; the batch keeps stepping until every scene has
ended.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np

from percorr.errors import ConfigError
from percorr.rng import make_rng
from percorr.sim.camera import CameraConfig, Frame, Renderer, Scene
from percorr.sim.lead import lead_commands, stack_profiles, step_lead_speed
from percorr.sim.scenario import Scenario
from percorr.sim.track import Track, resolve_track
from percorr.sim.vehicle import MODEL3, VehicleParams, speed, step
from percorr.sim.weather import Weather, WeatherBatch, resolve_weather
from percorr.types import (
    D_F,
    D_L,
    DT,
    LANE_WIDTH,
    P_E,
    P_F,
    STATE_DIM,
    THETA,
    V_E,
    V_F,
    BoolArray,
    FloatArray,
    IntArray,
    wrap_to_pi,
)

__all__ = [
    "COLLISION",
    "FINISHED",
    "LANE_DEPARTURE",
    "OUTCOMES",
    "RUNNING",
    "TIMEOUT",
    "StepResult",
    "World",
    "WorldView",
    "road_stations",
    "scene_key",
    "unsafe_kind",
]

RUNNING: Final = 0
FINISHED: Final = 1
COLLISION: Final = 2
LANE_DEPARTURE: Final = 3
TIMEOUT: Final = 4
OUTCOMES: Final = ("running", "finished", "collision", "lane_departure", "timeout")


# Stations of the lane-centre samples handed to the renderer, relative to the ego [m]:
# dense near the car where lines sweep fast across the image, sparse far away.
_ROAD_OFFSETS: Final = np.concatenate(
    [np.arange(-6.0, 30.0, 1.5), np.arange(30.0, 70.0, 4.0), np.arange(70.0, 161.0, 10.0)]
)


def road_stations() -> FloatArray:
    """``(K,)`` station offsets [m] of the road samples given to the renderer."""
    return _ROAD_OFFSETS.copy()


def unsafe_kind(x: FloatArray, vehicle_length: float, lane_width: float = LANE_WIDTH) -> IntArray:
    """``(B,)`` outcome code for states ``(B, 7)``: COLLISION, LANE_DEPARTURE or RUNNING (safe).

    A collision takes precedence when both hold.
    """
    collision = x[:, D_F] <= vehicle_length
    departure = np.abs(x[:, D_L]) >= 0.5 * lane_width
    return np.where(collision, COLLISION, np.where(departure, LANE_DEPARTURE, RUNNING)).astype(
        np.int64
    )


@dataclass(frozen=True)
class StepResult:
    """What one world step reports (all arrays over the batch)."""

    x: FloatArray  # (B, 7) ground-truth state after the step
    outcome: IntArray  # (B,) outcome code (RUNNING while the episode goes on)
    just_ended: BoolArray  # (B,) episodes that ended on this step
    time: float  # [s] world time after the step


class World:
    """B scenarios in lockstep. ``reset(seed)`` then ``step(controls)`` until ``all_done``.

    Parameters
    ----------
    scenarios:
        the batch; tracks and weathers may differ per scene.
    vehicle:
        parameters of both cars (ego dynamics, lead body size).
    model:
        ``"dynamic"`` (single track, linear tyres) or ``"kinematic"``.
    camera:
        camera configuration; ``None`` uses the default.
    """

    def __init__(
        self,
        scenarios: Sequence[Scenario],
        vehicle: VehicleParams = MODEL3,
        model: Literal["dynamic", "kinematic"] = "dynamic",
        camera: CameraConfig | None = None,
        dt: float = DT,
    ) -> None:
        if not scenarios:
            raise ConfigError("a world needs at least one scenario")
        if model not in ("dynamic", "kinematic"):
            raise ConfigError(f"unknown vehicle model {model!r}; known: dynamic, kinematic")
        if not 0.001 <= dt <= 0.2:
            raise ConfigError(f"dt must be in [0.001, 0.2] s, got {dt}")
        self.scenarios: tuple[Scenario, ...] = tuple(scenarios)
        self.vehicle = vehicle
        self.model: Literal["dynamic", "kinematic"] = model
        self.dt = float(dt)
        self.batch = len(self.scenarios)
        # Resolve tracks and weathers once; group scenes by track for batched geometry.
        cache: dict[str, Track] = {}
        self.tracks: list[Track] = []
        for sc in self.scenarios:
            if sc.track not in cache:
                cache[sc.track] = resolve_track(sc.track)
            self.tracks.append(cache[sc.track])
        self.weathers: list[Weather] = [resolve_weather(sc.weather) for sc in self.scenarios]
        self.weather_batch = WeatherBatch.from_weathers(self.weathers)
        self._groups: list[tuple[Track, IntArray]] = []
        for key, trk in cache.items():
            idx = np.array(
                [i for i, sc in enumerate(self.scenarios) if sc.track == key], dtype=np.int64
            )
            self._groups.append((trk, idx))
        self.finish = np.array(
            [
                sc.finish if sc.finish is not None else t.length
                for sc, t in zip(self.scenarios, self.tracks, strict=True)
            ]
        )
        self.timeout = np.array([sc.timeout for sc in self.scenarios], dtype=np.float64)
        self.set_speed = np.array([sc.set_speed for sc in self.scenarios], dtype=np.float64)
        self._profiles = stack_profiles([sc.lead for sc in self.scenarios])
        self.camera = camera if camera is not None else CameraConfig()
        self._renderer: Renderer | None = None
        self.keys = [
            scene_key(sc, trk, w)
            for sc, trk, w in zip(self.scenarios, self.tracks, self.weathers, strict=True)
        ]
        self.rngs: list[np.random.Generator] = []
        self.seeds: list[int] = []
        self.reset(0)

    # ------------------------------------------------------------------ state
    def reset(self, seed: int | Sequence[int] | None = None) -> FloatArray:
        """Put every scene at its initial condition; returns the ground truth ``(B, 7)``.

        Each scene gets its own render generator, seeded from the run's seed and the scene's
        content (:func:`scene_key`), so a scene's frames depend on the seed and its scenario
        only: the same bit for bit alone or in any batch, at any position. ``seed``: one seed
        for every scene, or one per scene (``B`` of them), to run several seeds in one batch.
        """
        seeds = self.run_seeds(seed)
        self.seeds = seeds
        self.rngs = [
            make_rng(np.random.SeedSequence([s, *key]))
            for s, key in zip(seeds, self.keys, strict=True)
        ]
        b = self.batch
        s0 = np.array([sc.ego_start for sc in self.scenarios], dtype=np.float64)
        d0 = np.array([sc.ego_offset for sc in self.scenarios], dtype=np.float64)
        th0 = np.array([sc.ego_heading for sc in self.scenarios], dtype=np.float64)
        v0 = np.array([sc.ego_speed for sc in self.scenarios], dtype=np.float64)
        ego = np.zeros((b, 6))
        for trk, idx in self._groups:
            xw, yw = trk.to_world(s0[idx], d0[idx])
            _, _, yaw = trk.pose_at(s0[idx])
            ego[idx, 0], ego[idx, 1], ego[idx, 2] = xw, yw, yaw + th0[idx]
        ego[:, 3] = v0
        self.ego = ego
        gap = np.array([sc.gap for sc in self.scenarios], dtype=np.float64)
        self.lead_s = s0 + gap
        self.lead_v = np.array([sc.initial_lead_speed for sc in self.scenarios], dtype=np.float64)
        self.lead_braking = np.zeros(b, dtype=bool)
        self.time = 0.0
        self.steps = 0
        self.outcome = np.zeros(b, dtype=np.int64)
        self.end_time = np.full(b, np.nan)
        self.last_controls = np.zeros((b, 3))
        self._x = self._ground_truth()
        self._check_end(np.ones(b, dtype=bool))
        return self._x.copy()

    def run_seeds(self, seed: int | Sequence[int] | None) -> list[int]:
        """The run seed of every scene: ``seed`` for all (0 for ``None``), or one per scene."""
        if seed is None or isinstance(seed, int | np.integer):
            return [0 if seed is None else int(seed)] * self.batch
        seeds = [int(s) for s in seed]
        if len(seeds) != self.batch:
            raise ConfigError(f"need one seed per scene ({self.batch}), got {len(seeds)}")
        return seeds

    @property
    def x(self) -> FloatArray:
        """``(B, 7)`` current ground-truth state (a copy)."""
        return self._x.copy()

    @property
    def ego_speed(self) -> FloatArray:
        """``(B,)`` [m/s] the ego's speed as odometry reports it (exact)."""
        return np.asarray(self._x[:, V_E].copy())

    @property
    def done(self) -> BoolArray:
        """``(B,)`` episodes that have ended."""
        return np.asarray(self.outcome != RUNNING)

    @property
    def all_done(self) -> bool:
        return bool(np.all(self.outcome != RUNNING))

    def _ground_truth(self) -> FloatArray:
        x = np.zeros((self.batch, STATE_DIM))
        for trk, idx in self._groups:
            s, d = trk.to_lane(self.ego[idx, 0], self.ego[idx, 1])
            x[idx, P_E] = s
            x[idx, D_L] = d
            x[idx, THETA] = trk.heading_error(s, self.ego[idx, 2])
        x[:, P_F] = self.lead_s
        x[:, V_E] = speed(self.ego)
        x[:, V_F] = self.lead_v
        x[:, D_F] = self.lead_s - x[:, P_E]
        return x

    def _check_end(self, active: BoolArray, prev_station: FloatArray | None = None) -> BoolArray:
        """End the scenes that finished, became unsafe or timed out at this step.

        A finish is timed where the body centre crossed the line, interpolated linearly within
        the step from ``prev_station`` (so times to finish resolve differences below ``dt``);
        violations and timeouts are timed at the step.
        """
        kind = unsafe_kind(self._x, self.vehicle.length)
        station = self._x[:, P_E]
        finished = station >= self.finish
        timed_out = self.time >= self.timeout - 1e-9
        new = np.where(
            kind != RUNNING,
            kind,
            np.where(finished, FINISHED, np.where(timed_out, TIMEOUT, RUNNING)),
        )
        ended = active & (self.outcome == RUNNING) & (new != RUNNING)
        when = np.full(self.batch, self.time)
        if prev_station is not None:
            moved = station - prev_station
            frac = np.clip((self.finish - prev_station) / np.where(moved > 0, moved, 1.0), 0, 1)
            crossed = (new == FINISHED) & (moved > 0)
            when = np.where(crossed, self.time - self.dt * (1.0 - frac), when)
        self.outcome = np.where(ended, new, self.outcome)
        self.end_time = np.where(ended, when, self.end_time)
        return np.asarray(ended)

    # ------------------------------------------------------------------ dynamics
    def step(self, controls: FloatArray) -> StepResult:
        """Advance every running scene by ``dt`` with controls ``(B, 3)`` (throttle, brake, steer).

        Ended scenes ignore their controls and stay frozen.
        """
        u = np.asarray(controls, dtype=np.float64)
        if u.shape != (self.batch, 3):
            raise ConfigError(f"controls must have shape ({self.batch}, 3), got {u.shape}")
        if not np.all(np.isfinite(u)):
            raise ConfigError("controls must be finite")
        running = self.outcome == RUNNING
        u = np.clip(u, [0.0, 0.0, -1.0], [1.0, 1.0, 1.0])
        new_ego = step(self.ego, u, self.vehicle, self.dt, model=self.model)
        self.ego = np.where(running[:, None], new_ego, self.ego)
        v_cmd, rate, braking = lead_commands(self._profiles, self.time)
        v_new = step_lead_speed(self.lead_v, v_cmd, rate, self.dt)
        s_new = self.lead_s + 0.5 * (self.lead_v + v_new) * self.dt
        self.lead_s = np.where(running, s_new, self.lead_s)
        self.lead_v = np.where(running, v_new, self.lead_v)
        self.lead_braking = np.where(
            running, braking | (v_new < self.lead_v - 1e-9), self.lead_braking
        )
        self.last_controls = np.where(running[:, None], u, self.last_controls)
        self.time += self.dt
        self.steps += 1
        prev_station = self._x[:, P_E].copy()
        x = self._ground_truth()
        self._x = np.where(running[:, None], x, self._x)
        ended = self._check_end(running, prev_station)
        return StepResult(
            x=self._x.copy(), outcome=self.outcome.copy(), just_ended=ended, time=self.time
        )

    # ------------------------------------------------------------------ camera
    def scene(self, rows: IntArray | None = None) -> Scene:
        """The renderer's view of the current state: road samples and lead in the ego frame,
        for every scene or for the scenes ``rows`` (in that order)."""
        sel = np.arange(self.batch) if rows is None else np.asarray(rows, dtype=np.int64)
        b = sel.size
        offsets = _ROAD_OFFSETS
        k = offsets.size
        road = np.zeros((b, k, 3))
        road_s = self._x[sel, P_E][:, None] + offsets[None, :]
        lead = np.zeros((b, 3))
        ex, ey, eyaw = self.ego[sel, 0], self.ego[sel, 1], self.ego[sel, 2]
        lead_s = self.lead_s[sel]
        for trk, group in self._groups:
            idx = np.flatnonzero(np.isin(sel, group))
            if idx.size == 0:
                continue
            px, py, pyaw = trk.pose_at(road_s[idx].ravel())
            px, py, pyaw = (a.reshape(idx.size, k) for a in (px, py, pyaw))
            road[idx] = _to_vehicle_frame(
                px, py, pyaw, ex[idx, None], ey[idx, None], eyaw[idx, None]
            )
            lx, ly, lyaw = trk.pose_at(lead_s[idx])
            lead[idx] = _to_vehicle_frame(lx, ly, lyaw, ex[idx], ey[idx], eyaw[idx])
        return Scene(
            road=road,
            road_s=road_s,
            lead=lead,
            lead_present=np.ones(b, dtype=bool),
            lead_braking=self.lead_braking[sel].copy(),
            weather=self.weather_batch if rows is None else self.weather_batch.take(sel),
            time=np.full(b, self.time),
            ego_yaw=eyaw.copy(),
        )

    @property
    def renderer(self) -> Renderer:
        if self._renderer is None:
            self._renderer = Renderer(
                self.camera,
                lane_width=LANE_WIDTH,
                lead_length=self.vehicle.length,
                lead_width=self.vehicle.width,
                lead_height=self.vehicle.height,
            )
        return self._renderer

    def render(self, rows: IntArray | None = None) -> Frame:
        """Render the ego camera (RGB, depth and labels) for every scene, or for the scenes
        ``rows`` only (in that order; the others' generators are not advanced)."""
        sel = range(self.batch) if rows is None else [int(i) for i in rows]
        return self.renderer.render(self.scene(rows), [self.rngs[i] for i in sel])

    def view(self, rows: IntArray) -> WorldView:
        """The scenes ``rows`` as the car's sensors see them (for observers that run only the
        scenes still running)."""
        return WorldView(self, np.asarray(rows, dtype=np.int64))

    def lead_pose_world(self) -> FloatArray:
        """``(B, 3)`` lead body-centre pose in the world frame: x, y, yaw."""
        out = np.zeros((self.batch, 3))
        for trk, idx in self._groups:
            out[idx] = np.stack(trk.pose_at(self.lead_s[idx]), axis=-1)
        return out


class WorldView:
    """Some scenes of a :class:`World`, rows ``rows`` in that order: what an observer may read
    of them (``render``, ``ego_speed``, ``camera``, ``batch``) and, for the perfect observer and
    for recording, their true state ``x``. Reads go to the world at the time of the call."""

    def __init__(self, world: World, rows: IntArray) -> None:
        self.world = world
        self.rows = rows
        self.batch = int(rows.size)
        self.camera = world.camera
        self.dt = world.dt

    @property
    def time(self) -> float:
        return self.world.time

    @property
    def x(self) -> FloatArray:
        """``(A, 7)`` true states of the rows (a copy)."""
        return np.asarray(self.world._x[self.rows].copy())

    @property
    def ego_speed(self) -> FloatArray:
        """``(A,)`` [m/s] odometry of the rows."""
        return np.asarray(self.world._x[self.rows, V_E].copy())

    @property
    def weathers(self) -> list[Weather]:
        return [self.world.weathers[int(i)] for i in self.rows]

    @property
    def scenarios(self) -> tuple[Scenario, ...]:
        return tuple(self.world.scenarios[int(i)] for i in self.rows)

    def render(self, rows: IntArray | None = None) -> Frame:
        """Render the view's ego cameras, or those of its rows ``rows`` (positions in the view);
        the other scenes' generators are not advanced."""
        return self.world.render(self.rows if rows is None else self.rows[rows])


def scene_key(scenario: Scenario, track: Track, weather: Weather) -> tuple[int, ...]:
    """Eight 32-bit words that identify a scene by its content: every field of the scenario
    with its track and weather resolved to their contents (so the same scene read from
    another file path, or given another name, has the same key), hashed with SHA-256. Seeds
    the scene's own random streams, with the run's seed."""
    fields = dataclasses.asdict(scenario)
    del fields["name"]
    fields["track"] = repr(track)
    fields["weather"] = repr({k: v for k, v in dataclasses.asdict(weather).items() if k != "name"})
    digest = hashlib.sha256(repr(sorted(fields.items())).encode()).digest()
    return tuple(int.from_bytes(digest[i : i + 4], "little") for i in range(0, 32, 4))


def _to_vehicle_frame(
    px: FloatArray,
    py: FloatArray,
    pyaw: FloatArray,
    ex: FloatArray,
    ey: FloatArray,
    eyaw: FloatArray,
) -> FloatArray:
    """World poses -> the ego vehicle frame (x forward, y left, yaw relative). Broadcasts."""
    dx, dy = px - ex, py - ey
    c, s = np.cos(eyaw), np.sin(eyaw)
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_to_pi(pyaw - eyaw)], axis=-1)
