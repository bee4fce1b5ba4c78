"""Pinhole camera, scene description and a fast batched renderer of the driving world.

Frames
------
Vehicle frame: x forward, y left, z up [m], origin at the ego body centre on the road. Camera
frame (OpenCV): x right, y down, z along the optical axis. The camera sits at
``(mount_x, mount_y, mount_z)`` pitched down by ``pitch_deg`` with no roll or yaw. Pixel ``(i, j)``
(row, column) covers ``u in [j, j+1), v in [i, i+1)``; its centre is ``(j + 0.5, i + 0.5)`` and the
principal point is the image centre ``(W/2, H/2)``. ``depth`` is planar depth: the distance along
the optical axis, as CARLA's depth camera reports it.

Road
----
In the lane frame (lateral offset ``d`` left positive, lane width ``L``): the ego lane is
``|d| <= L/2``; its right boundary (``d = -L/2``) is a solid white edge line; its left boundary
(``d = +L/2``) is a dashed white centre line (3 m paint, 6 m gap, phase from the station) towards
an adjacent lane ``L/2 <= d <= 3L/2`` closed by a solid edge line; 1 m of asphalt shoulder lies
beyond both edge lines, then grass. Lines are 0.15 m wide and anti-aliased. For a flat road and
a camera without roll, each pixel sees a fixed ground point in the vehicle frame; per scene the
renderer interpolates the lane centre at every image row's forward distance and gets the lane
coordinates of the row's pixels as affine functions of the column (a first-order lane frame,
exact on straight roads and accurate to millimetres on the curvature of ordinary roads).

Weather mapping (:class:`~percorr.sim.weather.Weather` field -> effect)
-----------------------------------------------------------------------
* ``sun_altitude_angle``: daylight rises from 0 at -7 deg to 1 at +5 deg; brightness grows with
  altitude up to 50 deg; below +8 deg the ego headlights fade in (a cone on the road, light on the
  lead's rear) and the lead's tail lights are lit; between 3 and 22 deg the light and the sky turn
  warm. Night adds sensor noise (standard deviation 0.006 by day, 0.038 at night, in [0, 1] units).
* ``sun_azimuth_angle`` with altitude 0..15 deg: glare -- a bloom around the sun's image position
  and a veil that lowers contrast, strongest with the sun on the optical axis, weakened by clouds.
  The azimuth is world-fixed when the scene gives ``ego_yaw`` and relative to the ego otherwise.
* ``cloudiness``: greyer, darker sky with a cloud layer covering that fraction of it; less light.
* ``fog_density``, ``fog_distance``, ``fog_falloff``, ``dust_storm``, ``precipitation``,
  ``scattering_intensity * mie_scattering_scale``: fog ``c = c0 t + c_fog (1 - t)`` with
  ``t = exp(-k max(depth - fog_distance, 0))`` and ``k`` from
  :func:`~percorr.sim.render_params.fog_coefficient`. The fog colour follows the light (grey by
  day, warm at dusk, almost black at night, where fog instead glows with scattered headlight;
  brown with dust). The sky is treated as 600 m away through fog whose density decays with height
  as ``exp(-0.2 fog_falloff z)``, so a larger falloff clears the upper sky.
* ``precipitation``: rain streaks (slanted by ``wind_intensity``) and lens droplets showing a
  blurred image, from precomputed banks picked and shifted with the generator; 15 % contrast loss
  at full rain; the road gets wet.
* ``wetness``, ``precipitation_deposits`` (and rain): darker asphalt and mirror reflections of the
  sky (Schlick-Fresnel weighted by grazing angle) and vertical streaks below lit tail lights;
  deposits make the road more mirror-like.
* ``rayleigh_scattering_scale``: how blue the clear sky is.

Performance: rendering works on chunks of scenes with preallocated float32 buffers, so a
:class:`Renderer` is not safe to share between threads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Final

import numpy as np
from numpy.typing import ArrayLike

from percorr.errors import ConfigError
from percorr.sim import render_params as rp
from percorr.sim.render_lead import (
    MAT_BODY,
    MAT_GLASS,
    MAT_PLATE,
    MAT_TAIL,
    MAT_TRIM,
    LeadGeometry,
    body_corners,
    face_normals,
    raycast,
)
from percorr.sim.render_textures import BLUR_BLOCK, blur_grid, build_textures
from percorr.sim.weather import Weather, WeatherBatch
from percorr.types import (
    LANE_WIDTH,
    VEHICLE_LENGTH,
    BoolArray,
    Float32Array,
    FloatArray,
    IntArray,
    UInt8Array,
)

__all__ = [
    "CameraConfig",
    "Frame",
    "Renderer",
    "Scene",
    "make_scene",
]

LINE_WIDTH: Final = 0.15  # [m] painted line width
DASH_PAINT: Final = 3.0  # [m] painted part of a centre-line dash period
DASH_PERIOD: Final = 9.0  # [m] paint + gap
SHOULDER: Final = 1.0  # [m] asphalt beyond each edge line
SKY_DISTANCE: Final = 600.0  # [m] distance of the sky seen through fog
_NEAR: Final = 0.05  # [m] corners nearer than this to the camera plane hide the lead


@dataclass(frozen=True)
class CameraConfig:
    """A forward-looking pinhole camera on the ego car (square pixels, no roll, no yaw).

    The defaults give ``fx = fy = 193.1 px``: a 2 m wide lead 60 m ahead spans about 6.8 px, the
    road is visible from 6.4 m ahead of the body centre and both ego-lane lines are in view from
    there on when the car is centred.
    """

    width: int = 160  # [px]
    height: int = 80  # [px]
    hfov_deg: float = 45.0  # [deg] horizontal field of view
    mount_x: float = 1.0  # [m] forward of the ego reference point (body centre)
    mount_y: float = 0.0  # [m] left of the ego centre line
    mount_z: float = 1.4  # [m] height above the road
    pitch_deg: float = 3.0  # [deg] positive = looking down
    max_depth: float = 120.0  # [m] depth reported for sky / far

    def __post_init__(self) -> None:
        for key in ("width", "height"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or not 8 <= v <= 4096:
                raise ConfigError(f"CameraConfig.{key} must be an integer in [8, 4096], got {v!r}")
            object.__setattr__(self, key, int(v))
        checks = {
            "hfov_deg": (1.0, 170.0),
            "mount_x": (-10.0, 10.0),
            "mount_y": (-5.0, 5.0),
            "mount_z": (0.05, 20.0),
            "pitch_deg": (-60.0, 60.0),
            "max_depth": (1.0, 1e5),
        }
        for key, (lo, hi) in checks.items():
            v = float(getattr(self, key))
            if not (lo <= v <= hi):
                raise ConfigError(f"CameraConfig.{key} = {v!r} is out of range [{lo:g}, {hi:g}]")
            object.__setattr__(self, key, v)

    @property
    def fx(self) -> float:
        """[px] horizontal focal length."""
        return 0.5 * self.width / math.tan(math.radians(0.5 * self.hfov_deg))

    @property
    def fy(self) -> float:
        """[px] vertical focal length (square pixels)."""
        return self.fx

    @property
    def cx(self) -> float:
        """[px] principal point column."""
        return 0.5 * self.width

    @property
    def cy(self) -> float:
        """[px] principal point row."""
        return 0.5 * self.height

    @property
    def K(self) -> FloatArray:
        """``(3, 3) float64`` intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def position(self) -> FloatArray:
        """``(3,)`` camera centre in the vehicle frame [m]."""
        return np.array([self.mount_x, self.mount_y, self.mount_z])

    @property
    def rotation(self) -> FloatArray:
        """``(3, 3)``: rows are the camera x (right), y (down), z (optical axis) axes expressed in
        the vehicle frame, so ``p_cam = rotation @ (p_vehicle - position)``."""
        p = math.radians(self.pitch_deg)
        sp, cp = math.sin(p), math.cos(p)
        return np.array([[0.0, -1.0, 0.0], [-sp, 0.0, -cp], [cp, 0.0, -sp]])

    @property
    def horizon_v(self) -> float:
        """[px] image row coordinate ``v`` of the horizon of a flat road."""
        return self.cy - self.fy * math.tan(math.radians(self.pitch_deg))

    def project(self, points_vehicle: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Project ``(N, 3)`` vehicle-frame points [m] to pixel coordinates.

        Returns ``(u, v, depth)``, each ``(N,) float64``: ``u``, ``v`` in pixels (NaN for points
        with ``depth <= 0``), ``depth`` the planar depth [m]. Any leading batch shape works.
        """
        p = np.asarray(points_vehicle, dtype=np.float64)
        r = p - self.position
        pc = r @ self.rotation.T
        z = pc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(z > 0, self.fx * pc[..., 0] / z + self.cx, np.nan)
            v = np.where(z > 0, self.fy * pc[..., 1] / z + self.cy, np.nan)
        return u, v, z

    def pixel_rays(self, u: ArrayLike, v: ArrayLike) -> FloatArray:
        """Ray directions ``(..., 3)`` in the vehicle frame through pixel coordinates ``(u, v)``,
        scaled so that ``position + t * ray`` has planar depth ``t``."""
        uu = (np.asarray(u, dtype=np.float64) - self.cx) / self.fx
        vv = (np.asarray(v, dtype=np.float64) - self.cy) / self.fy
        uu, vv = np.broadcast_arrays(uu, vv)
        rc = np.stack([uu, vv, np.ones_like(uu)], axis=-1)
        return np.asarray(rc @ self.rotation, dtype=np.float64)

    def ground_point(self, u: ArrayLike, v: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Inverse perspective mapping onto the flat road ``z = 0``.

        Returns vehicle-frame ``(x_fwd, y_left)`` [m] of the road point seen at pixel coordinates
        ``(u, v)`` (any broadcastable shapes); NaN for points at or above the horizon.
        """
        d = self.pixel_rays(u, v)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(d[..., 2] < -1e-12, -self.mount_z / d[..., 2], np.nan)
        return self.mount_x + t * d[..., 0], self.mount_y + t * d[..., 1]

    def ground_depth(self, v: ArrayLike) -> FloatArray:
        """Planar depth [m] of the road seen at row coordinate ``v`` (NaN at/above the horizon)."""
        d = self.pixel_rays(np.full(np.shape(v), self.cx), v)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(d[..., 2] < -1e-12, -self.mount_z / d[..., 2], np.nan)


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


@dataclass(frozen=True)
class Frame:
    """A rendered batch.

    Attributes:
        rgb: ``(B, H, W, 3) uint8``.
        depth: ``(B, H, W) float32`` [m] planar depth, ``max_depth`` for sky and beyond.
        lead_box: ``(B, 4) float32`` ``u_min, v_min, u_max, v_max`` [px] of the projected lead
            body box clipped to the image, NaN where not visible.
        lead_visible: ``(B,) bool`` the lead is geometrically visible: present, in front of the
            camera, within ``max_depth`` and at least 2 x 2 px in the image (fog plays no part).
        lane_mask: ``(B, H, W) uint8`` 0 none, 1 left and 2 right ego-lane boundary (the full
            line, dashes and gaps alike, where the road is visible up to ``max_depth``).
    """

    rgb: UInt8Array
    depth: Float32Array
    lead_box: Float32Array
    lead_visible: BoolArray
    lane_mask: UInt8Array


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


def _headlight_pattern(x: FloatArray, y: FloatArray) -> FloatArray:
    """Relative irradiance of the ego low beams on road points ``(x, y)`` [m] (vehicle frame)."""
    out = np.zeros(np.broadcast(x, y).shape)
    for y0 in (0.75, -0.75):
        dx = np.maximum(x - 2.3, 0.1)
        dy = y - y0
        r2 = dx * dx + dy * dy
        phi = np.arctan2(dy, dx)
        out += 0.5 * np.minimum(1.0, 160.0 / r2) * np.exp(-0.5 * (phi / 0.30) ** 2)
    return out


_ALBEDO: Final = np.zeros((5, 3))
_ALBEDO[MAT_BODY] = (0.16, 0.25, 0.48)
_ALBEDO[MAT_TRIM] = (0.045, 0.045, 0.05)
_ALBEDO[MAT_GLASS] = (0.05, 0.055, 0.065)
_ALBEDO[MAT_TAIL] = (0.42, 0.06, 0.05)
_ALBEDO[MAT_PLATE] = (0.80, 0.80, 0.72)
_TAIL_LIT: Final = np.array([1.0, 0.13, 0.09])
_TAIL_LIT3: Final = _TAIL_LIT.astype(np.float32)[:, None, None]
_HEADLIGHT32: Final = rp.HEADLIGHT.astype(np.float32)[None, :, None, None]


@dataclass(frozen=True)
class _RowTerms:
    """Per-scene, per-row render terms (float32, ``(B, Hg)`` unless noted).

    Lateral offset ``dd = a_dd + b_d j`` [m] from the dashed line; paint coverage
    ``clip(cov_a - cov_b dist, 0, cov_g)``; dash phase ``a_ph + b_ph j`` [periods] and filter width
    ``dash_w`` ``(B, n_far)``; lane-mask terms ``mask``; fog transmission ``trans`` ``(B, H)`` and
    in-scattered fog ``fog_add`` ``(B, 3, H)`` (``fog_rows`` is the float64 fog colour); sky
    ``(B, 3, Hs)`` with clouds ``clip(gain tex - off, 0, 1)`` blending towards
    ``sky + cloud_delta``; wet-road reflection ``refl`` ``(B, 3, Hg)``.
    """

    a_dd: Float32Array
    b_d: Float32Array
    cov_a: Float32Array
    cov_b: Float32Array
    cov_g: Float32Array
    a_ph: Float32Array
    b_ph: Float32Array
    dash_w: Float32Array
    mask: dict[str, Float32Array]
    trans: Float32Array
    fog_add: Float32Array
    fog_rows: FloatArray
    sky: Float32Array
    cloud_gain: float
    cloud_off: Float32Array
    cloud_delta: Float32Array
    refl: Float32Array


@dataclass(frozen=True)
class _Splats:
    """Separable Gaussian splats sorted by scene; ``rows``/``cols`` hold ``(start, stop,
    offset into gv/gu)`` of each splat's clipped window."""

    scene: IntArray  # (P,)
    rows: IntArray  # (P, 3)
    cols: IntArray  # (P, 3)
    gu: Float32Array  # (P, nu)
    gv: Float32Array  # (P, nv)

    @staticmethod
    def empty() -> _Splats:
        z = np.zeros((0, 3), dtype=np.int64)
        return _Splats(
            np.zeros(0, np.int64), z, z, np.zeros((0, 1), np.float32), np.zeros((0, 1), np.float32)
        )


class Renderer:
    """Batched numpy renderer: RGB, depth, the lead's box label and the ego-lane mask.

    Example::

        >>> from percorr.sim.weather import get_weather
        >>> r = Renderer()
        >>> scene = make_scene([get_weather("W6"), get_weather("W1")], lead_gap=20.0)
        >>> f = r.render(scene, np.random.default_rng(0))
        >>> f.rgb.shape, bool(f.lead_visible.all())
        ((2, 80, 160, 3), True)
    """

    def __init__(
        self,
        config: CameraConfig = CameraConfig(),
        lane_width: float = LANE_WIDTH,
        lead_length: float = VEHICLE_LENGTH,
        lead_width: float = 2.0,
        lead_height: float = 1.44,
        *,
        chunk: int = 6,
        texture_seed: int = 20240513,
    ) -> None:
        if not (np.isfinite(lane_width) and 1.0 <= lane_width <= 10.0):
            raise ConfigError(f"lane_width must be in [1, 10] m, got {lane_width!r}")
        if not (isinstance(chunk, int) and chunk >= 1):
            raise ConfigError(f"chunk must be a positive integer, got {chunk!r}")
        self.config = config
        self.lane_width = float(lane_width)
        self.lead_geometry = LeadGeometry(lead_length, lead_width, lead_height)
        self.chunk = chunk
        cfg = config
        h, w = cfg.height, cfg.width
        self._rays = cfg.pixel_rays(
            (np.arange(w) + 0.5)[None, :], (np.arange(h) + 0.5)[:, None]
        )  # (H, W, 3)
        dx_row, dz_row = self._rays[:, 0, 0], self._rays[:, 0, 2]
        ground = dz_row < -1e-9
        if not ground.any():
            raise ConfigError("the camera sees no road: pitch it down or lower the horizon")
        i0 = int(np.argmax(ground))
        self._i0 = i0
        t_row = -cfg.mount_z / dz_row[i0:]
        self._t_row = t_row
        # Ground rows at pixel centres, top edges and bottom edges: forward distance x and the
        # lateral y = y0 + y1 * column of the row's ground points (edge rows clamped at 5 km).
        vs = np.arange(i0, h, dtype=np.float64)
        geo = [self._ground_row(v) for v in (vs + 0.5, vs, vs + 1.0)]
        self._row_x = np.concatenate([g[0] for g in geo])  # (3 Hg,)
        self._row_y0 = np.concatenate([g[1] for g in geo])
        self._row_y1 = np.concatenate([g[2] for g in geo])
        self._x_row = geo[0][0]
        self._y0_row, self._y1_row = geo[0][1], geo[0][2]
        self._rays3 = np.ascontiguousarray(self._rays.reshape(-1, 3).T, dtype=np.float32)
        self._elev = np.arctan2(dz_row, np.hypot(dx_row, self._rays[:, w // 2, 1]))
        self._jj = np.arange(w, dtype=np.float32)
        yg = self._y0_row[:, None] + self._y1_row[:, None] * np.arange(w)[None, :]
        self._hl = _headlight_pattern(self._x_row[:, None], yg).astype(np.float32)
        depth_row = np.minimum(t_row, cfg.max_depth)
        self._depth_image = np.full((h, w), cfg.max_depth, dtype=np.float32)
        self._depth_image[i0:] = depth_row[:, None]
        self._in_range = t_row <= cfg.max_depth
        step = np.abs(np.gradient(self._x_row)) if t_row.size > 1 else np.zeros(1)
        self._n_far = int(np.sum(step > 0.15 * DASH_PERIOD))  # far rows come first
        self._tex = build_textures(h, w, texture_seed)
        self._axis = cfg.rotation[2]  # optical axis in the vehicle frame
        self._u = (np.arange(w) + 0.5).astype(np.float32)
        self._v = (np.arange(h) + 0.5).astype(np.float32)
        c, hg = chunk, h - i0
        self._buf_rgb = np.empty((c, 3, h, w), dtype=np.float32)
        self._buf_g3 = np.empty((c, 3, hg, w), dtype=np.float32)
        self._buf_g = [np.empty((c, hg, w), dtype=np.float32) for _ in range(8)]
        self._buf_b = [np.empty((c, hg, w), dtype=np.bool_) for _ in range(3)]
        self._buf_s = np.empty((c, max(i0, 1), w), dtype=np.float32)

    def _ground_row(self, v: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Forward distance ``x`` [m] and ``y = y0 + y1 * column`` [m] of the road seen along
        image rows at row coordinates ``v`` (pixel-centre columns)."""
        cfg = self.config
        d = cfg.pixel_rays(np.full(v.shape, cfg.cx), v)
        dz = np.minimum(d[:, 2], -cfg.mount_z / 5000.0)
        t = -cfg.mount_z / dz
        return cfg.mount_x + t * d[:, 0], cfg.mount_y - t * (0.5 - cfg.cx) / cfg.fx, -t / cfg.fx

    # ------------------------------------------------------------------ per-scene set-up
    def _lane_rows(self, scene: Scene) -> tuple[FloatArray, ...]:
        """Lane coordinates of the ground rows as affine functions of the column.

        Returns ``(a_d, b_d, a_s, b_s)``, each ``(B, 3 Hg)`` (pixel-centre rows, then top edges,
        then bottom edges): lateral offset ``d = a_d + b_d j`` and station ``s = a_s + b_s j``
        [m] at column ``j``, from the lane centre interpolated at the row's forward distance.
        """
        xs, ys = scene.road[:, :, 0], scene.road[:, :, 1]
        hs = np.unwrap(scene.road[:, :, 2], axis=1)
        ss = scene.road_s
        b, k = xs.shape
        xq = self._row_x
        # One searchsorted for all scenes: shift each scene's (monotone) samples apart.
        xm = np.maximum.accumulate(xs, axis=1)
        lo = min(float(xm.min()), float(xq.min())) - 1.0
        span = max(float(xm.max()), float(xq.max())) - lo + 1.0
        shift = np.arange(b)[:, None] * span
        pos = np.searchsorted(
            (xm - lo + shift).ravel(), (xq[None, :] - lo + shift).ravel(), "right"
        )
        idx = np.clip(pos.reshape(b, -1) - 1 - np.arange(b)[:, None] * k, 0, k - 2)
        x0 = np.take_along_axis(xs, idx, 1)
        x1 = np.take_along_axis(xs, idx + 1, 1)
        wgt = (xq[None, :] - x0) / np.maximum(x1 - x0, 1e-6)

        def lerp(a: FloatArray) -> FloatArray:
            a0 = np.take_along_axis(a, idx, 1)
            return np.asarray(a0 + wgt * (np.take_along_axis(a, idx + 1, 1) - a0))

        yc, psi, s0 = lerp(ys), lerp(hs), lerp(ss)
        c, s = np.cos(psi), np.sin(psi)
        e0 = self._row_y0[None, :] - yc
        e1 = self._row_y1[None, :]
        return c * e0, c * e1, s0 + s * e0, s * e1

    def _sky(self, lp: rp.LightParams, elev: FloatArray) -> FloatArray:
        """``(B, 3, n)`` clear-sky colour at elevations ``elev`` [rad] (before fog)."""
        m = np.clip(np.abs(elev) / 0.35, 0.0, 1.0) ** 0.6
        zen, hor = lp.sky_zenith[:, :, None], lp.sky_horizon[:, :, None]
        return np.asarray(hor + m[None, None, :] * (zen - hor))

    def _sky_transmission(self, lp: rp.LightParams, elev: FloatArray) -> FloatArray:
        """``(B, n)`` fog transmission of the sky at elevations ``elev`` [rad]."""
        se = np.maximum(np.sin(elev), 0.0)[None, :]
        f = lp.fog_falloff[:, None] * se
        dist = np.maximum(SKY_DISTANCE - lp.fog_start, 0.0)[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            eff = np.where(f > 1e-9, -np.expm1(-f * dist) / f, dist)
        return np.asarray(np.exp(-lp.fog_k[:, None] * eff))

    def _line_footprint(
        self, a_dd: FloatArray, b_d: FloatArray, da: FloatArray, db: FloatArray
    ) -> FloatArray:
        """``(B, Hg)`` range of the lateral offset ``d`` [m] over one pixel on the lane lines.

        Across a pixel ``d`` changes by ``|b_d|`` horizontally and by ``da + db j`` from its top
        to its bottom edge; for a linear ``d`` the range over the pixel is the sum of the two.
        The vertical part is taken where each line crosses the row (the largest over the
        visible lines), which matters where lines run nearly horizontally in the image.
        """
        w = self.config.width
        bd = np.where(np.abs(b_d) < 1e-9, 1e-9, b_d)
        vert = np.zeros_like(b_d)
        for line in (-self.lane_width, 0.0, self.lane_width):
            j = (line - a_dd) / bd - 0.5  # column coordinate of the crossing
            seen = (j > -1.0) & (j < w + 1.0)
            vert = np.maximum(vert, np.where(seen, np.abs(da + db * j), 0.0))
        return np.asarray(np.maximum(np.abs(b_d) + vert, 1e-6))

    def _mask_coefficients(self, a_d3: FloatArray, b_d3: FloatArray) -> dict[str, Float32Array]:
        """Per-row terms of the lane-mask test, ``(B, Hg)`` float32 each.

        ``base``: line half width plus half the pixel's horizontal range of ``d`` (``-1e9`` for
        rows beyond ``max_depth``); ``ta, tb`` / ``ba, bb``: ``d`` at the pixel's top / bottom
        edge minus ``d`` at its centre, as ``a + b j``.
        """
        hg = self.config.height - self._i0
        c_a, t_a, b_a = a_d3[:, :hg], a_d3[:, hg : 2 * hg], a_d3[:, 2 * hg :]
        c_b, t_b, b_b = b_d3[:, :hg], b_d3[:, hg : 2 * hg], b_d3[:, 2 * hg :]
        base = np.where(self._in_range[None, :], 0.5 * LINE_WIDTH + 0.5 * np.abs(c_b), -1e9)
        out = {"base": base, "ta": t_a - c_a, "tb": t_b - c_b, "ba": b_a - c_a, "bb": b_b - c_b}
        return {k: v.astype(np.float32) for k, v in out.items()}

    def _chunk_mask(
        self,
        out: UInt8Array,
        dd: Float32Array,
        dist: Float32Array,
        mk: dict[str, Float32Array],
        sl: slice,
        fbuf: tuple[Float32Array, ...],
        bbuf: tuple[np.ndarray, ...],
    ) -> None:
        """Lane-mask labels of a chunk's ground rows into ``out`` ``(n, Hg, W) uint8``.

        A pixel gets a label when its range of lateral offsets (between its top and bottom edge
        and half a column either side) overlaps the painted band of the left (1) or right (2)
        ego-lane boundary. Far rows, where perspective makes that range lopsided, use both edges;
        nearer rows the symmetric half range (exact to a few millimetres there).
        """
        ll = self.lane_width
        jj = self._jj[None, None, :]
        e_t, e_b, up, down = fbuf
        m1, m2 = bbuf
        nf = self._n_far
        base = mk["base"][sl, :, None]
        # near rows: |d - line| <= base + |d_bottom - d_top| / 2
        r = slice(nf, None)
        np.multiply(mk["bb"][sl, nf:, None] - mk["tb"][sl, nf:, None], jj, out=e_t[:, r])
        e_t[:, r] += mk["ba"][sl, nf:, None] - mk["ta"][sl, nf:, None]
        np.abs(e_t[:, r], out=e_t[:, r])
        e_t[:, r] *= 0.5
        e_t[:, r] += base[:, r]
        np.less_equal(dist[:, r], e_t[:, r], out=m1[:, r])
        np.less(dd[:, r], 0.5 * ll, out=m2[:, r])
        m1[:, r] &= m2[:, r]
        np.less(dd[:, r], -0.5 * ll, out=m2[:, r])
        m2[:, r] &= m1[:, r]
        np.add(m1[:, r], m2[:, r], out=out[:, r], dtype=np.uint8)
        if nf == 0:
            return
        # far rows: the range [d - base - down, d + base + up] must meet line -/+ 0
        r = slice(0, nf)
        np.multiply(mk["tb"][sl, :nf, None], jj, out=e_t[:, r])
        e_t[:, r] += mk["ta"][sl, :nf, None]
        np.multiply(mk["bb"][sl, :nf, None], jj, out=e_b[:, r])
        e_b[:, r] += mk["ba"][sl, :nf, None]
        np.maximum(e_t[:, r], e_b[:, r], out=up[:, r])
        np.maximum(up[:, r], 0.0, out=up[:, r])
        up[:, r] += base[:, r]
        np.minimum(e_t[:, r], e_b[:, r], out=down[:, r])
        np.minimum(down[:, r], 0.0, out=down[:, r])
        np.subtract(base[:, r], down[:, r], out=down[:, r])
        out[:, r] = 0
        for label, line in ((2, -ll), (1, 0.0)):
            np.subtract(dd[:, r], line, out=e_t[:, r])  # d - boundary
            np.less_equal(e_t[:, r], down[:, r], out=m1[:, r])
            np.negative(e_t[:, r], out=e_t[:, r])
            np.less_equal(e_t[:, r], up[:, r], out=m2[:, r])
            m1[:, r] &= m2[:, r]
            np.copyto(out[:, r], label, where=m1[:, r])

    @staticmethod
    def _dash_filtered(phase: Float32Array, width: Float32Array, out: Float32Array) -> None:
        """Fraction of painted dash within ``[phase - width/2, phase + width/2]`` (periods).

        Uses the cumulative paint ``F(x) = floor(x) duty + min(frac(x), duty)``.
        """
        duty = np.float32(DASH_PAINT / DASH_PERIOD)
        half = np.float32(0.5) * np.maximum(width, np.float32(1e-3))

        def cum(x: Float32Array) -> Float32Array:
            f = np.floor(x)
            return np.asarray(f * duty + np.minimum(x - f, duty))

        np.subtract(cum(phase + half), cum(phase - half), out=out)
        out /= 2.0 * half

    # ------------------------------------------------------------------ rendering
    def render(self, scene: Scene, rng: np.random.Generator) -> Frame:
        """Render ``B`` scenes; ``rng`` drives rain and sensor noise (same seed, same frame).

        The generator is advanced by the same amount whatever the weather.
        """
        if not isinstance(scene, Scene):
            raise ConfigError("render expects a Scene")
        cfg = self.config
        b = len(scene)
        h, w, i0 = cfg.height, cfg.width, self._i0
        if b == 0:
            return Frame(
                rgb=np.zeros((0, h, w, 3), np.uint8),
                depth=np.zeros((0, h, w), np.float32),
                lead_box=np.zeros((0, 4), np.float32),
                lead_visible=np.zeros(0, np.bool_),
                lane_mask=np.zeros((0, h, w), np.uint8),
            )
        draws = rng.integers(0, 2**31 - 1, size=(b, 10))
        yaw = np.zeros(b) if scene.ego_yaw is None else scene.ego_yaw
        lp = rp.light_params(scene.weather, yaw, self._axis)
        rows = self._row_terms(scene, lp)
        box, visible = self._lead_box(scene)
        car = self._lead_pixels(scene, lp, visible, box, rows.fog_rows)
        splats = self._splats(scene, lp, visible)
        glare_uv = self._sun_image(lp)

        rgb_out = np.empty((b, h, w, 3), dtype=np.uint8)
        depth = np.empty((b, h, w), dtype=np.float32)
        np.copyto(depth, self._depth_image[None])
        mask = np.zeros((b, h, w), dtype=np.uint8)
        for c0 in range(0, b, self.chunk):
            c1 = min(b, c0 + self.chunk)
            sl = slice(c0, c1)
            rgb = self._buf_rgb[: c1 - c0]
            self._chunk_ground(rgb[:, :, i0:], mask[sl, i0:], rows, lp, sl)
            if i0 > 0:
                self._chunk_sky(rgb[:, :, :i0], rows, sl)
            lo, hi = np.searchsorted(car[0], [c0, c1])
            if hi > lo:
                rgb[car[0][lo:hi] - c0, :, car[1][lo:hi], car[2][lo:hi]] = car[3][lo:hi]
            lo, hi = np.searchsorted(splats.scene, [c0, c1])
            for q in range(lo, hi):
                (ra, rb, ro), (ca, cb, co) = splats.rows[q], splats.cols[q]
                patch = (
                    splats.gv[q, ro : ro + rb - ra, None] * splats.gu[q, None, co : co + cb - ca]
                )
                rgb[splats.scene[q] - c0, :, ra:rb, ca:cb] += patch[None] * _TAIL_LIT3
            self._chunk_screen(rgb, lp, c0, draws, glare_uv)
            rgb *= 255.0
            rgb += 0.5
            np.clip(rgb, 0.0, 255.0, out=rgb)
            for ch in range(3):
                np.copyto(rgb_out[sl, :, :, ch], rgb[:, ch], casting="unsafe")
        if len(car[0]):
            depth[car[0], car[1], car[2]] = car[4]
            mask[car[0], car[1], car[2]] = 0
        return Frame(rgb=rgb_out, depth=depth, lead_box=box, lead_visible=visible, lane_mask=mask)

    def _row_terms(self, scene: Scene, lp: rp.LightParams) -> _RowTerms:
        """Everything per scene and image row: lane coordinates, line coverage, dash phase,
        fog, sky and reflections (see :class:`_RowTerms`)."""
        cfg = self.config
        h, i0 = cfg.height, self._i0
        hg = h - i0
        ll = self.lane_width
        f32 = np.float32
        a_d3, b_d3, a_s3, b_s3 = self._lane_rows(scene)
        a_d, b_d, a_s, b_s = a_d3[:, :hg], b_d3[:, :hg], a_s3[:, :hg], b_s3[:, :hg]
        a_dd = a_d - 0.5 * ll
        hw = 0.5 * LINE_WIDTH
        # Paint coverage: a box filter over the pixel's range of d (one width per row).
        da = a_d3[:, 2 * hg :] - a_d3[:, hg : 2 * hg]
        db = b_d3[:, 2 * hg :] - b_d3[:, hg : 2 * hg]
        fp = self._line_footprint(a_dd, b_d, da, db)
        a_ph = a_s / DASH_PERIOD
        # Far rows, where a pixel spans more than ~1.4 m of road lengthwise, box-filter dashes.
        dash_w = np.abs(a_s3[:, 2 * hg :] - a_s3[:, hg : 2 * hg]) / DASH_PERIOD

        elev = self._elev
        t_ground = np.exp(
            -lp.fog_k[:, None] * np.maximum(self._t_row[None, :] - lp.fog_start[:, None], 0.0)
        )
        trans = np.concatenate([self._sky_transmission(lp, elev[:i0]), t_ground], axis=1)
        # At night fog glows with scattered headlight, more towards the bottom of the image.
        rowpos = np.clip((self._v - cfg.horizon_v) / max(h - cfg.horizon_v, 1.0), 0.0, 1.0)
        glow = lp.fog_glow[:, None, None] * (0.10 + 0.28 * rowpos[None, None, :])
        fog_rows = lp.fog_colour[:, :, None] + glow * rp.HEADLIGHT[None, :, None]  # (B, 3, H)
        sky_rows = self._sky(lp, elev[:i0])  # (B, 3, Hs)
        mirror = -elev[i0:]  # elevation of the sky mirrored by each ground row
        t_m = self._sky_transmission(lp, mirror)[:, None, :]
        refl_sky = self._sky(lp, mirror) * t_m + (1.0 - t_m) * lp.fog_colour[:, :, None]
        fresnel = 0.02 + 0.98 * (1.0 - np.sin(mirror)) ** 5  # Schlick, n = 1.33
        cloud_gain = 12.5
        return _RowTerms(
            a_dd=a_dd.astype(f32),
            b_d=b_d.astype(f32),
            cov_a=((hw + 0.5 * fp) / fp).astype(f32),
            cov_b=(1.0 / fp).astype(f32),
            cov_g=np.minimum(1.0, 2.0 * hw / fp).astype(f32),
            a_ph=(a_ph - np.floor(a_ph)).astype(f32),
            b_ph=(b_s / DASH_PERIOD).astype(f32),
            dash_w=dash_w[:, : self._n_far].astype(f32),
            mask=self._mask_coefficients(a_d3, b_d3),
            trans=trans.astype(f32),
            fog_add=((1.0 - trans)[:, None, :] * fog_rows).astype(f32),
            fog_rows=fog_rows,
            sky=sky_rows.astype(f32),
            cloud_gain=cloud_gain,
            cloud_off=((1.0 - 1.1 * lp.cloud_cover) * cloud_gain).astype(f32),
            cloud_delta=(lp.cloud_colour[:, :, None] - sky_rows).astype(f32),
            refl=(lp.specular[:, None, None] * fresnel[None, None, :] * refl_sky).astype(f32),
        )

    def _chunk_ground(
        self,
        out: Float32Array,
        mask: UInt8Array,
        rows: _RowTerms,
        lp: rp.LightParams,
        sl: slice,
    ) -> None:
        """Road and verge colour ``out`` ``(n, 3, Hg, W)`` and lane mask ``(n, Hg, W)``."""
        n = out.shape[0]
        ll = self.lane_width
        nf = self._n_far
        dd, ad, dist, cov, tmp, flo, e1, e2 = (x[:n] for x in self._buf_g)
        m1, m2, m3 = (x[:n] for x in self._buf_b)
        g3 = self._buf_g3[:n]
        jj = self._jj[None, None, :]
        # Lateral offset dd = d - L/2 (dashed line at 0); distance to the nearest of the lines
        # at dd = -L, 0, +L; box-filtered paint coverage.
        np.multiply(rows.b_d[sl, :, None], jj, out=dd)
        dd += rows.a_dd[sl, :, None]
        np.abs(dd, out=ad)
        np.subtract(ad, ll, out=dist)
        np.abs(dist, out=dist)
        np.minimum(dist, ad, out=dist)
        np.multiply(dist, rows.cov_b[sl, :, None], out=cov)
        np.subtract(rows.cov_a[sl, :, None], cov, out=cov)
        np.clip(cov, 0.0, rows.cov_g[sl, :, None], out=cov)
        # Dashes of the centre line: filtered far away, on/off nearer.
        np.multiply(rows.b_ph[sl, :, None], jj, out=tmp)
        tmp += rows.a_ph[sl, :, None]
        np.less(ad, 0.5 * ll, out=m2)
        if nf:
            self._dash_filtered(tmp[:, :nf], rows.dash_w[sl, :, None], flo[:, :nf])
            np.copyto(cov[:, :nf], cov[:, :nf] * flo[:, :nf], where=m2[:, :nf])
        near = slice(nf, None)
        np.floor(tmp[:, near], out=flo[:, near])
        tmp[:, near] -= flo[:, near]
        np.greater_equal(tmp[:, near], DASH_PAINT / DASH_PERIOD, out=m1[:, near])
        m1[:, near] &= m2[:, near]
        np.copyto(cov[:, near], 0.0, where=m1[:, near])
        self._chunk_mask(mask, dd, dist, rows.mask, sl, (tmp, flo, e1, e2), (m1, m3))
        # Albedo: grass, asphalt up to the shoulder, paint.
        np.less_equal(ad, ll + SHOULDER, out=m2)
        d_ag = (lp.asphalt - lp.grass)[sl].astype(np.float32)[:, :, None, None]
        d_pa = (lp.paint - lp.asphalt)[sl].astype(np.float32)[:, :, None, None]
        np.multiply(m2[:, None], d_ag, out=g3)
        g3 += lp.grass[sl].astype(np.float32)[:, :, None, None]
        np.multiply(cov[:, None], d_pa, out=out)
        out += g3
        # Light: ambient plus the headlight cone.
        amb = lp.ambient[sl].astype(np.float32)[:, :, None, None]
        hl_w = lp.headlights[sl].astype(np.float32)
        if np.any(hl_w > 0):
            np.multiply(hl_w[:, None, None], self._hl[None], out=tmp)
            np.multiply(tmp[:, None], _HEADLIGHT32, out=g3)
            g3 += amb
            out *= g3
        else:
            out *= amb
        # Mirror reflections on the wet asphalt, then fog.
        if np.any(lp.specular[sl] > 0):
            np.multiply(m2[:, None], rows.refl[sl, :, :, None], out=g3)
            out += g3
        i0 = self._i0
        out *= rows.trans[sl, None, i0:, None]
        out += rows.fog_add[sl, :, i0:, None]

    def _chunk_sky(self, out: Float32Array, rows: _RowTerms, sl: slice) -> None:
        """Sky colour ``out`` ``(n, 3, Hs, W)``: gradient, clouds, fog."""
        i0 = self._i0
        alpha = self._buf_s[: out.shape[0]]
        np.multiply(self._tex.clouds[None, :i0], rows.cloud_gain, out=alpha)
        alpha -= rows.cloud_off[sl, None, None]
        np.clip(alpha, 0.0, 1.0, out=alpha)
        np.multiply(alpha[:, None], rows.cloud_delta[sl, :, :, None], out=out)
        out += rows.sky[sl, :, :, None]
        out *= rows.trans[sl, None, :i0, None]
        out += rows.fog_add[sl, :, :i0, None]

    def _chunk_screen(
        self,
        rgb: Float32Array,
        lp: rp.LightParams,
        c0: int,
        draws: np.ndarray,
        glare_uv: FloatArray,
    ) -> None:
        """Lens and sensor effects on a chunk: glare bloom, rain, veil, noise."""
        cfg = self.config
        h, w = cfg.height, cfg.width
        n = rgb.shape[0]
        sl = slice(c0, c0 + n)
        tex = self._tex
        for k in range(n):
            if lp.glare[c0 + k] > 0.002 and np.isfinite(glare_uv[c0 + k, 0]):
                self._bloom(rgb[k], float(lp.glare[c0 + k]), glare_uv[c0 + k])
        rainy = [k for k in range(n) if lp.rain[c0 + k] > 0]
        if rainy:
            self._rain(rgb, lp, c0, rainy, draws)
        veil = lp.veil[sl]
        if np.any(veil > 0):
            rgb *= (1.0 - veil).astype(np.float32)[:, None, None, None]
            rgb += (veil[:, None] * lp.veil_colour[sl]).astype(np.float32)[:, :, None, None]
        m = tex.noise.shape[0]
        for k in range(n):
            r = draws[c0 + k]
            oy, ox = r[7] % (tex.margin_v + 1), r[8] % (tex.margin_u + 1)
            noise = tex.noise[r[6] % m, :, oy : oy + h, ox : ox + w]
            rgb[k] += np.float32(lp.noise_sigma[c0 + k]) * noise

    # ------------------------------------------------------------------ lead car
    def _lead_box(self, scene: Scene) -> tuple[Float32Array, BoolArray]:
        cfg = self.config
        corners = body_corners(self.lead_geometry, scene.lead)
        u, v, z = cfg.project(corners)
        ok = scene.lead_present & np.all(z > _NEAR, axis=1) & (z.min(axis=1) <= cfg.max_depth)
        uu = np.where(ok[:, None], u, 0.0)
        vv = np.where(ok[:, None], v, 0.0)
        box = np.stack(
            [
                np.clip(uu.min(axis=1), 0.0, cfg.width),
                np.clip(vv.min(axis=1), 0.0, cfg.height),
                np.clip(uu.max(axis=1), 0.0, cfg.width),
                np.clip(vv.max(axis=1), 0.0, cfg.height),
            ],
            axis=1,
        )
        visible = ok & (box[:, 2] - box[:, 0] >= 2.0) & (box[:, 3] - box[:, 1] >= 2.0)
        box[~visible] = np.nan
        return box.astype(np.float32), visible

    def _lead_pixels(
        self,
        scene: Scene,
        lp: rp.LightParams,
        visible: BoolArray,
        box: Float32Array,
        fog_rows: FloatArray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, Float32Array, Float32Array]:
        """Car pixels as flat lists sorted by scene: scene, row, column, colour ``(M, 3)
        float32`` in [0, 1] and planar depth ``(M,) float32`` [m].

        Rays are cast only through the pixels inside each visible lead's box; a pixel's colour
        comes from a per-scene palette over (face, material), then fog by its own depth.
        """
        cfg = self.config
        idx = np.flatnonzero(visible)
        empty = np.zeros(0, dtype=np.int64)
        none = (empty, empty, empty, np.zeros((0, 3), np.float32), np.zeros(0, np.float32))
        if idx.size == 0:
            return none
        bx = box[idx].astype(np.float64)
        j_lo = np.ceil(bx[:, 0] - 0.5).astype(np.int64)
        j_hi = np.minimum(np.floor(bx[:, 2] - 0.5).astype(np.int64), cfg.width - 1)
        i_lo = np.ceil(bx[:, 1] - 0.5).astype(np.int64)
        i_hi = np.minimum(np.floor(bx[:, 3] - 0.5).astype(np.int64), cfg.height - 1)
        nj = np.maximum(j_hi - j_lo + 1, 0)
        ni = np.maximum(i_hi - i_lo + 1, 0)
        counts = nj * ni
        total = int(counts.sum())
        if total == 0:
            return none
        local = np.repeat(np.arange(idx.size), counts)
        k = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
        span = nj[local]
        ii = i_lo[local] + k // span
        jj = j_lo[local] + k % span
        rays = self._rays3[:, ii * cfg.width + jj]
        pose = scene.lead[idx]
        t, mat, face = raycast(self.lead_geometry, cfg.position, rays, pose, local)
        hit = np.isfinite(t)
        local, ii, jj, t, mat, face = local[hit], ii[hit], jj[hit], t[hit], mat[hit], face[hit]
        palette = self._lead_palette(scene, lp, idx).astype(np.float32)  # (n, 6, 5, 3)
        key = (local * 6 + face) * len(_ALBEDO) + mat
        col = np.take(palette.reshape(-1, 3), key, axis=0)
        sc = idx[local]
        k_fog, start = lp.fog_k.astype(np.float32), lp.fog_start.astype(np.float32)
        depth = t.astype(np.float32)
        tr = np.exp(-k_fog[sc] * np.maximum(depth - start[sc], np.float32(0.0)))[:, None]
        col *= tr
        fog_hw = np.ascontiguousarray(fog_rows.transpose(0, 2, 1), dtype=np.float32)
        col += (np.float32(1.0) - tr) * np.take(fog_hw.reshape(-1, 3), sc * cfg.height + ii, 0)
        np.minimum(depth, np.float32(cfg.max_depth), out=depth)
        return sc, ii, jj, col, depth

    def _lead_palette(self, scene: Scene, lp: rp.LightParams, idx: IntArray) -> FloatArray:
        """``(n, 6, 5, 3)`` lit colour of each (scene, face, material) before fog."""
        cfg = self.config
        pose = scene.lead[idx]
        normals = face_normals(pose)  # (n, 6, 3)
        sun = np.maximum(np.einsum("nfj,nj->nf", normals, lp.sun_dir[idx]), 0.0)
        top = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
        direct = (lp.day * (1.0 - 0.8 * lp.cloud_cover))[idx, None]
        face = 0.55 + 0.15 * top[None, :] + 0.35 * sun * direct  # (n, 6)
        # Ego low beams on the lead, evaluated at its rear centre.
        half = 0.5 * self.lead_geometry.length
        rear = pose[:, :2] - half * np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], axis=1)
        dx, dy = np.maximum(rear[:, 0] - 2.3, 0.1), rear[:, 1]
        beam = np.minimum(0.8, 150.0 / (dx * dx + dy * dy)) * np.exp(
            -0.5 * (np.arctan2(dy, dx) / 0.30) ** 2
        )
        view = np.concatenate([rear, np.full((idx.size, 1), 0.6)], axis=1) - cfg.position
        view /= np.linalg.norm(view, axis=1, keepdims=True)
        facing = np.maximum(-np.einsum("nfj,nj->nf", normals, view), 0.0)
        head = (lp.headlights[idx] * beam)[:, None] * facing  # (n, 6)
        light = lp.ambient[idx][:, None, :] * face[:, :, None] + (
            head[:, :, None] * rp.HEADLIGHT[None, None, :]
        )  # (n, 6, 3)
        pal = light[:, :, None, :] * _ALBEDO[None, None, :, :]
        pal[:, :, MAT_GLASS] += (0.22 * lp.sky_horizon[idx] * lp.day[idx, None] + 0.02)[:, None]
        level = self._tail_level(scene, lp)[idx]
        pal[:, :, MAT_TAIL] = np.maximum(
            pal[:, :, MAT_TAIL], (level[:, None] * _TAIL_LIT[None, :])[:, None, :]
        )
        return np.asarray(pal)

    def _tail_level(self, scene: Scene, lp: rp.LightParams) -> FloatArray:
        """``(B,)`` tail-light emission: 1 braking, 0.7 with headlights on, else 0."""
        return np.maximum(np.where(scene.lead_braking, 1.0, 0.0), 0.7 * lp.headlights)

    def _splats(self, scene: Scene, lp: rp.LightParams, visible: BoolArray) -> _Splats:
        """Gaussian glow of lit tail lights and their vertical streaks on a wet road."""
        cfg = self.config
        h, w = cfg.height, cfg.width
        level = self._tail_level(scene, lp)
        idx = np.flatnonzero(visible & (level > 0))
        if idx.size == 0:
            return _Splats.empty()
        geom = self.lead_geometry
        pose = scene.lead[idx]
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        lights = geom.tail_light_points()  # (2, 3)
        px = pose[:, None, 0] + c[:, None] * lights[None, :, 0] - s[:, None] * lights[None, :, 1]
        py = pose[:, None, 1] + s[:, None] * lights[None, :, 0] + c[:, None] * lights[None, :, 1]
        pz = np.broadcast_to(lights[None, :, 2], px.shape)
        pts = np.stack([px, py, pz], axis=-1)  # (n, 2, 3)
        to_cam = cfg.position - pts
        facing = -(c[:, None] * to_cam[..., 0] + s[:, None] * to_cam[..., 1])  # rear normal
        u, v, z = cfg.project(pts)
        um, vm, _ = cfg.project(pts * np.array([1.0, 1.0, -1.0]))  # mirror image in the road
        tr = np.exp(-lp.fog_k[idx, None] * np.maximum(z - lp.fog_start[idx, None], 0.0))
        lvl = level[idx, None]
        day = lp.day[idx, None]
        size = 0.22 * cfg.fx / np.maximum(z, 0.1)  # [px] projected size of a light
        # Glow: brighter at night, wider in fog.
        amp_g = 0.45 * lvl * (1.0 - 0.75 * day) * (0.3 + 0.7 * tr)
        sig_g = np.clip(size * (1.0 + 1.2 * (1.0 - tr)), 0.7, 3.5)
        amp_r = 0.8 * lp.specular[idx, None] * lvl * tr
        sig_ru = np.clip(0.5 * size, 0.5, 2.5)
        sig_rv = np.clip(0.6 * (vm - v), 0.8, 10.0)
        ok = (facing > 0) & np.isfinite(u) & np.isfinite(vm)
        # Columns: glow of the left and right light, then their reflections.
        uc = np.concatenate([u, um], axis=1)
        vc = np.concatenate([v, vm], axis=1)
        su = np.concatenate([sig_g, sig_ru], axis=1)
        sv = np.concatenate([sig_g, sig_rv], axis=1)
        amp = np.concatenate([amp_g, amp_r], axis=1)
        n_i, k_i = np.nonzero(np.concatenate([ok, ok], axis=1) & (amp > 1e-3))  # by scene
        if n_i.size == 0:
            return _Splats.empty()
        uc, vc = uc[n_i, k_i], vc[n_i, k_i]
        su, sv, amp = su[n_i, k_i], sv[n_i, k_i], amp[n_i, k_i]
        big_u, big_v = int(np.ceil(3.0 * su.max())), int(np.ceil(3.0 * sv.max()))
        cu, cv = np.floor(uc).astype(np.int64), np.floor(vc).astype(np.int64)
        off_u = np.arange(-big_u, big_u + 1)
        off_v = np.arange(-big_v, big_v + 1)
        gu = np.exp(-0.5 * ((cu[:, None] + off_u + 0.5 - uc[:, None]) / su[:, None]) ** 2)
        gv = np.exp(-0.5 * ((cv[:, None] + off_v + 0.5 - vc[:, None]) / sv[:, None]) ** 2)
        gv *= amp[:, None]
        ru, rv = np.ceil(3.0 * su).astype(np.int64), np.ceil(3.0 * sv).astype(np.int64)
        c0, c1 = np.maximum(cu - ru, 0), np.minimum(cu + ru + 1, w)
        r0, r1 = np.maximum(cv - rv, 0), np.minimum(cv + rv + 1, h)
        good = (c1 > c0) & (r1 > r0)
        return _Splats(
            scene=idx[n_i][good],
            rows=np.stack([r0, r1, r0 - (cv - big_v)], axis=1)[good],
            cols=np.stack([c0, c1, c0 - (cu - big_u)], axis=1)[good],
            gu=gu[good].astype(np.float32),
            gv=gv[good].astype(np.float32),
        )

    # ------------------------------------------------------------------ screen effects
    def _sun_image(self, lp: rp.LightParams) -> FloatArray:
        """``(B, 2)`` image position of the sun (NaN when behind the camera)."""
        cfg = self.config
        far = cfg.position[None, :] + 1e4 * lp.sun_dir
        u, v, _ = cfg.project(far)
        return np.stack([u, v], axis=1)

    def _bloom(self, img: Float32Array, amp: float, uv: FloatArray) -> None:
        w = self.config.width
        du = (self._u - np.float32(uv[0])) ** 2
        dv = (self._v - np.float32(uv[1])) ** 2
        r2 = dv[:, None] + du[None, :]
        s1 = np.float32(2.0 * (0.05 * w) ** 2)
        r0 = np.float32((0.22 * w) ** 2)
        bloom = np.float32(0.75 * amp) * np.exp(-r2 / s1) + np.float32(0.35 * amp) / (1.0 + r2 / r0)
        img += bloom[None] * np.asarray(rp.GLARE, dtype=np.float32)[:, None, None]

    def _rain(
        self, rgb: Float32Array, lp: rp.LightParams, c0: int, rainy: list[int], draws: np.ndarray
    ) -> None:
        """Lens droplets (a blurred, brightened view inside each drop) and rain streaks on the
        chunk ``rgb`` ``(n, 3, H, W)`` for its scenes ``rainy``, all in one gather/scatter."""
        cfg = self.config
        h, w = cfg.height, cfg.width
        n, size = rgb.shape[0], 3 * h * w
        tex = self._tex
        hb, wb = blur_grid(h, w)
        nb, blk = hb * wb, BLUR_BLOCK
        flat = rgb.reshape(-1)
        d_idx, d_alpha, d_cells, d_w, s_idx, s_val, s_col = [], [], [], [], [], [], []
        for k in rainy:
            bi, r = c0 + k, draws[c0 + k]
            drops = tex.drops[r[3] % len(tex.drops)]
            idx, alpha, cells, weights = drops.below(0.9 * float(lp.rain[bi]))
            d_idx.append(idx + k * size)
            d_alpha.append(alpha)
            d_cells.append(cells + k * nb)
            d_w.append(weights)
            streaks = tex.streaks[int(lp.slant[bi])]
            st = streaks[r[0] % len(streaks)]
            s_idx.append(st.index + k * size)
            s_val.append(np.float32(lp.streak_alpha[bi]) * st.value)
            s_col.append(
                np.repeat(lp.streak_colour[bi].astype(np.float32)[:, None], st.value.size, 1)
            )
        idx = np.concatenate(d_idx, axis=1)
        if idx.size:
            # Blur: block means of the image, read back bilinearly at the drop pixels.
            crop = rgb[:, :, : blk * hb, : blk * wb]
            small = crop.reshape(n, 3, hb, blk, blk * wb).sum(axis=3)
            small = small.reshape(n, 3, hb, wb, blk).sum(axis=4)
            small = small.transpose(1, 0, 2, 3).reshape(3, n * nb)
            cells = np.concatenate(d_cells, axis=1)
            target = np.einsum(
                "ckp,kp->cp", np.take(small, cells, axis=1), np.concatenate(d_w, axis=1)
            )
            target *= np.float32(0.85 / (blk * blk))
            target += np.float32(0.05)
            sub = np.take(flat, idx)
            target -= sub
            target *= np.concatenate(d_alpha)
            sub += target
            flat[idx.reshape(-1)] = sub.reshape(-1)
        idx = np.concatenate(s_idx, axis=1)
        if idx.size:
            sub = np.take(flat, idx)
            diff = np.concatenate(s_col, axis=1) - sub
            diff *= np.concatenate(s_val)
            sub += diff
            flat[idx.reshape(-1)] = sub.reshape(-1)
