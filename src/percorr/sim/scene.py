"""The scenes handed to the renderer: road ahead, lead pose and weather, in the ego frame.

A :class:`Scene` holds ``B`` scenes batch first: lane-centre samples ``(B, K, 3)`` (x forward,
y left [m], heading relative to the ego [rad]) with their absolute stations ``(B, K)`` [m], the
lead's body-centre pose ``(B, 3)`` (x, y [m], yaw [rad]), its presence and brake lights ``(B,)``,
the weathers and the time ``(B,)`` [s]. :func:`make_scene` builds scenes on a constant-curvature
road in closed form (tests and benchmarks); :class:`~percorr.sim.world.World` builds them from its
tracks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from percorr.errors import ConfigError
from percorr.sim.weather import Weather, WeatherBatch
from percorr.types import BoolArray, FloatArray

__all__ = ["Scene", "make_scene"]


def _as(x: ArrayLike, dtype: type, shape: tuple[int, ...], name: str) -> np.ndarray:
    a: np.ndarray = np.asarray(x, dtype=dtype)
    if a.shape != shape:
        raise ConfigError(f"Scene.{name} has shape {a.shape}, expected {shape}")
    return a


@dataclass(frozen=True)
class Scene:
    """``B`` scenes to render, all in the ego vehicle frame.

    Attributes:
        road: ``(B, K, 3) float64`` lane-centre samples at increasing stations: x forward [m],
            y left [m], heading relative to the ego [rad] (continuous). Samples should cover the
            view (from behind the camera to ``max_depth``) at a spacing of about 2 m or less.
        road_s: ``(B, K) float64`` absolute station of each sample [m] (dash phase).
        lead: ``(B, 3) float64`` lead body-centre pose: x, y [m], yaw relative to the ego [rad].
        lead_present: ``(B,) bool``.
        lead_braking: ``(B,) bool`` brake lights on.
        weather: ``(B,)`` weathers.
        time: ``(B,) float64`` [s] simulation time (kept for callers; rain uses the generator).
        ego_yaw: optional ``(B,) float64`` [rad] ego world yaw, making the sun azimuth
            world-fixed; ``None`` reads the azimuth relative to the ego heading.
    """

    road: FloatArray
    road_s: FloatArray
    lead: FloatArray
    lead_present: BoolArray
    lead_braking: BoolArray
    weather: WeatherBatch
    time: FloatArray
    ego_yaw: FloatArray | None = field(default=None)

    def __post_init__(self) -> None:
        road = np.asarray(self.road, dtype=np.float64)
        if road.ndim != 3 or road.shape[2] != 3 or road.shape[1] < 2:
            raise ConfigError(f"Scene.road must be (B, K>=2, 3), got shape {road.shape}")
        b, k = road.shape[:2]
        object.__setattr__(self, "road", road)
        object.__setattr__(self, "road_s", _as(self.road_s, np.float64, (b, k), "road_s"))
        object.__setattr__(self, "lead", _as(self.lead, np.float64, (b, 3), "lead"))
        object.__setattr__(
            self, "lead_present", _as(self.lead_present, np.bool_, (b,), "lead_present")
        )
        object.__setattr__(
            self, "lead_braking", _as(self.lead_braking, np.bool_, (b,), "lead_braking")
        )
        object.__setattr__(self, "time", _as(self.time, np.float64, (b,), "time"))
        if self.ego_yaw is not None:
            object.__setattr__(self, "ego_yaw", _as(self.ego_yaw, np.float64, (b,), "ego_yaw"))
        if not isinstance(self.weather, WeatherBatch) or len(self.weather) != b:
            raise ConfigError(f"Scene.weather must be a WeatherBatch of length {b}")

    def __len__(self) -> int:
        return int(self.road.shape[0])


def make_scene(
    weather: Weather | WeatherBatch | list[Weather] | tuple[Weather, ...],
    *,
    curvature: ArrayLike = 0.0,
    offset: ArrayLike = 0.0,
    heading: ArrayLike = 0.0,
    station: ArrayLike = 0.0,
    lead_gap: ArrayLike = np.nan,
    lead_offset: ArrayLike = 0.0,
    lead_heading: ArrayLike = 0.0,
    lead_braking: ArrayLike = False,
    time: ArrayLike = 0.0,
    ego_yaw: ArrayLike | None = None,
    behind: float = 10.0,
    ahead: float = 160.0,
    spacing: float = 1.0,
) -> Scene:
    """Build scenes on a constant-curvature road analytically (straight road: ``curvature=0``).

    Every argument broadcasts to ``(B,)``; ``B`` comes from the weathers (a single
    :class:`Weather` is repeated) or, for one weather, from the other arguments.

    Args:
        weather: the weather(s).
        curvature: [1/m] road curvature, positive turning left.
        offset: [m] ego lateral offset from the lane centre ``d_L`` (left positive).
        heading: [rad] ego heading relative to the lane ``theta``.
        station: [m] absolute ego station ``p_E``.
        lead_gap: [m] lead minus ego station along the lane centre ``d_F``; NaN means no lead.
        lead_offset: [m] lead lateral offset from the lane centre.
        lead_heading: [rad] lead heading relative to the lane.
        lead_braking: brake lights on.
        time: [s] simulation time.
        ego_yaw: [rad] optional ego world yaw.
        behind, ahead, spacing: [m] extent and spacing of the road samples.
    """
    wl: list[Weather] = [weather] if isinstance(weather, Weather) else list(weather)
    try:
        arrays = _broadcast_scene_args(
            wl,
            curvature,
            offset,
            heading,
            station,
            lead_gap,
            lead_offset,
            lead_heading,
            lead_braking,
            time,
            ego_yaw,
        )
    except ValueError as exc:
        raise ConfigError(f"make_scene: arguments do not broadcast to one batch ({exc})") from exc
    b = arrays[0].shape[0]
    if len(wl) == 1:
        wl = wl * b
    kap, d_l, theta, s_e, gap, d_f, psi_f, brake, tm, yaw, _ = arrays
    sig = np.arange(-behind, ahead + 0.5 * spacing, spacing)

    def centre(sg: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        # Lane-centre point at arc length sg from the ego's foot point, in the lane frame there.
        k = kap[:, None] if sg.ndim == 2 else kap
        small = np.abs(k * sg) < 1e-9
        ks = np.where(np.abs(k) < 1e-12, 1e-12, k)
        x = np.where(small, sg, np.sin(k * sg) / ks)
        y = np.where(small, 0.5 * k * sg * sg, (1.0 - np.cos(k * sg)) / ks)
        return x, y, k * sg

    def to_ego(x: FloatArray, y: FloatArray, h: FloatArray) -> tuple[FloatArray, ...]:
        th = theta[:, None] if x.ndim == 2 else theta
        dl = d_l[:, None] if x.ndim == 2 else d_l
        c, s = np.cos(th), np.sin(th)
        rx, ry = x, y - dl
        return c * rx + s * ry, -s * rx + c * ry, h - th

    cx, cy, ch = centre(np.broadcast_to(sig, (b, sig.size)).copy())
    ex, ey, eh = to_ego(cx, cy, ch)
    road = np.stack([ex, ey, eh], axis=-1)
    road_s = s_e[:, None] + sig[None, :]
    present = np.isfinite(gap)
    g = np.where(present, gap, 0.0)
    lx, ly, lh = centre(g)
    lx, ly = lx - np.sin(lh) * d_f, ly + np.cos(lh) * d_f
    px, py, ph = to_ego(lx, ly, lh + psi_f)
    return Scene(
        road=road,
        road_s=road_s,
        lead=np.stack([px, py, ph], axis=-1),
        lead_present=present,
        lead_braking=brake > 0.5,
        weather=WeatherBatch.from_weathers(wl),
        time=tm,
        ego_yaw=None if ego_yaw is None else yaw,
    )


def _broadcast_scene_args(wl: list[Weather], *args: ArrayLike | None) -> list[FloatArray]:
    """Broadcast scalar-or-``(B,)`` arguments (``None`` as 0) with the weather count."""
    arrays = [np.atleast_1d(np.asarray(0.0 if a is None else a, dtype=np.float64)) for a in args]
    n = np.zeros(len(wl)) if len(wl) > 1 else np.zeros(1)
    out = np.broadcast_arrays(*arrays, n)
    if out[0].ndim != 1:
        raise ValueError("arguments must be scalars or 1-D")
    return [np.array(a) for a in out]
