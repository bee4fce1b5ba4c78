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

Code layout: this module holds the camera model (:class:`CameraConfig`) and the rendered
:class:`Frame`; :mod:`percorr.sim.scene` the scene description (:class:`Scene`,
:func:`make_scene`); :mod:`percorr.sim.render` the renderer (:class:`Renderer`, with the lead car
in :mod:`~percorr.sim.render_lead_shading` and the lens and sensor effects in
:mod:`~percorr.sim.render_screen`). Every name is importable from here; the renderer is loaded on
first use.

Performance: rendering works on chunks of scenes with preallocated float32 buffers, so a
:class:`Renderer` is not safe to share between threads.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from percorr.errors import ConfigError
from percorr.sim.scene import Scene, make_scene
from percorr.types import BoolArray, Float32Array, FloatArray, UInt8Array

if TYPE_CHECKING:  # loaded on first use, see __getattr__
    from percorr.sim.render import Renderer

__all__ = [
    "CameraConfig",
    "Frame",
    "Renderer",
    "Scene",
    "make_scene",
]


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


# The renderer imports the camera model, so this module loads it on first use.
_LAZY: dict[str, str] = dict.fromkeys(
    ("Renderer", "DASH_PAINT", "DASH_PERIOD", "LINE_WIDTH", "SHOULDER", "SKY_DISTANCE"),
    "percorr.sim.render",
)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'percorr.sim.camera' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
