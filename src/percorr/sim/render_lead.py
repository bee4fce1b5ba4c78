"""The lead car's 3-D body: geometry, ray casting and surface materials (private).

The body is two axis-aligned boxes in the car frame (x forward, y left, z up, origin at the body
centre on the road): a lower body ``[-l/2, l/2] x [-w/2, w/2] x [0, belt]`` and a narrower, shorter
cabin on top reaching the full height. Rays are cast with the slab method, one ray per pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from percorr.errors import ConfigError
from percorr.types import VEHICLE_LENGTH, Float32Array, FloatArray, IntArray

__all__ = [
    "MAT_BODY",
    "MAT_GLASS",
    "MAT_PLATE",
    "MAT_TAIL",
    "MAT_TRIM",
    "LeadGeometry",
    "body_corners",
    "face_normals",
    "raycast",
]

MAT_BODY, MAT_TRIM, MAT_GLASS, MAT_TAIL, MAT_PLATE = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class LeadGeometry:
    """Body dimensions of the lead car (defaults: approximately a Tesla Model 3)."""

    length: float = VEHICLE_LENGTH  # [m]
    width: float = 2.0  # [m] body width without mirrors (approximate)
    height: float = 1.44  # [m]

    def __post_init__(self) -> None:
        for key in ("length", "width", "height"):
            v = float(getattr(self, key))
            if not (np.isfinite(v) and v > 0.0):
                raise ConfigError(f"lead {key} must be a positive number of metres, got {v!r}")
            object.__setattr__(self, key, v)

    @property
    def belt(self) -> float:
        """[m] height of the lower body (belt line)."""
        return 0.63 * self.height

    @property
    def cabin_x(self) -> tuple[float, float]:
        """[m] rear and front x of the cabin."""
        return -0.5 * self.length + 0.12 * self.length, 0.5 * self.length - 0.30 * self.length

    @property
    def cabin_half_width(self) -> float:
        """[m]"""
        return 0.41 * self.width

    def tail_light_points(self) -> FloatArray:
        """``(2, 3)`` centres of the left and right tail lights in the car frame [m]."""
        x = -0.5 * self.length
        y = 0.385 * self.width
        z = 0.55 * self.height
        return np.array([[x, y, z], [x, -y, z]])


def body_corners(geom: LeadGeometry, pose: FloatArray) -> FloatArray:
    """``(B, 8, 3)`` corners of the body's bounding box in the ego vehicle frame [m].

    ``pose`` is ``(B, 3)``: body-centre ``x, y`` [m] and yaw relative to the ego [rad].
    """
    hl, hw = 0.5 * geom.length, 0.5 * geom.width
    local = np.array(
        [[sx * hl, sy * hw, z] for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, geom.height)]
    )
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    x = pose[:, None, 0] + c[:, None] * local[None, :, 0] - s[:, None] * local[None, :, 1]
    y = pose[:, None, 1] + s[:, None] * local[None, :, 0] + c[:, None] * local[None, :, 1]
    z = np.broadcast_to(local[None, :, 2], x.shape)
    return np.stack([x, y, z], axis=-1)


def _slab(
    oinv: tuple[Float32Array, ...],
    inv: tuple[Float32Array, ...],
    code: tuple[IntArray, ...],
    lo: tuple[float, ...],
    hi: tuple[float, ...],
) -> tuple[Float32Array, IntArray]:
    """Entry parameter (``inf`` on a miss) and entry face of rays ``o + t d`` into a box, given
    ``inv = 1/d``, ``oinv = o/d`` per axis and the face code of entering along each axis."""
    m = oinv[0].shape
    tnear = np.full(m, -np.inf, dtype=np.float32)
    tfar = np.full(m, np.inf, dtype=np.float32)
    face = np.zeros(m, dtype=np.int64)
    tmin = np.empty(m, dtype=np.float32)
    tmax = np.empty(m, dtype=np.float32)
    later = np.empty(m, dtype=np.bool_)
    for k in range(3):
        t1 = np.float32(lo[k]) * inv[k] - oinv[k]
        t2 = np.float32(hi[k]) * inv[k] - oinv[k]
        np.minimum(t1, t2, out=tmin)
        np.maximum(t1, t2, out=tmax)
        np.minimum(tfar, tmax, out=tfar)
        np.greater(tmin, tnear, out=later)
        np.copyto(face, code[k], where=later)
        np.maximum(tnear, tmin, out=tnear)
    hit = (tnear <= tfar) & (tnear > 1e-6)
    return np.where(hit, tnear, np.float32(np.inf)), face


def face_normals(pose: FloatArray) -> FloatArray:
    """``(B, 6, 3)`` outward unit normals of the six face directions in the ego vehicle frame.

    Face ``f`` has normal ``+/- e_axis`` in the car frame with ``axis = f // 2`` and sign ``+`` for
    odd ``f`` (so 0 is the rear, 1 the front, 2 the right, 3 the left, 4 the bottom, 5 the top).
    """
    local = np.zeros((6, 3))
    for f in range(6):
        local[f, f // 2] = 1.0 if f % 2 else -1.0
    c, s = np.cos(pose[:, 2])[:, None], np.sin(pose[:, 2])[:, None]
    x = c * local[None, :, 0] - s * local[None, :, 1]
    y = s * local[None, :, 0] + c * local[None, :, 1]
    return np.stack([x, y, np.broadcast_to(local[None, :, 2], x.shape)], axis=-1)


def raycast(
    geom: LeadGeometry,
    origin: FloatArray,
    dirs: Float32Array | FloatArray,
    pose: FloatArray,
    which: IntArray,
) -> tuple[FloatArray, IntArray, IntArray]:
    """Cast rays at the lead body.

    Args:
        geom: body dimensions.
        origin: ``(3,)`` ray origin (camera centre) in the ego vehicle frame [m].
        dirs: ``(3, M)`` ray directions in the ego vehicle frame (components first), scaled so
            that the ray parameter equals planar depth.
        pose: ``(n, 3)`` lead poses: x, y [m], yaw [rad].
        which: ``(M,)`` index into ``pose`` of each ray.

    Returns:
        ``t`` ``(M,)`` planar depth of the hit (``inf`` for a miss), ``material`` ``(M,) int64``
        (``MAT_*``) and ``face`` ``(M,) int64`` (see :func:`face_normals`).
    """
    cs, sn = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    rx, ry = origin[0] - pose[:, 0], origin[1] - pose[:, 1]
    f32 = np.float32
    c, s = cs.astype(f32)[which], sn.astype(f32)[which]
    o = (
        (cs * rx + sn * ry).astype(f32)[which],
        (-sn * rx + cs * ry).astype(f32)[which],
        np.full(c.shape, origin[2], dtype=f32),
    )
    dx, dy = dirs[0].astype(f32), dirs[1].astype(f32)
    d = [c * dx + s * dy, c * dy - s * dx, dirs[2].astype(f32)]
    for k in range(3):
        d[k][np.abs(d[k]) < 1e-12] = f32(1e-12)
    inv = tuple(f32(1.0) / dk for dk in d)
    oinv = tuple(o[k] * inv[k] for k in range(3))
    # Entering along axis k through the face whose outward normal opposes the ray.
    code = tuple(2 * k + (d[k] < 0) for k in range(3))
    hl, hw = 0.5 * geom.length, 0.5 * geom.width
    cx0, cx1 = geom.cabin_x
    chw = geom.cabin_half_width
    t_low, f_low = _slab(oinv, inv, code, (-hl, -hw, 0.0), (hl, hw, geom.belt))
    t_cab, f_cab = _slab(oinv, inv, code, (cx0, -chw, geom.belt), (cx1, chw, geom.height))
    cabin = t_cab < t_low
    t = np.where(cabin, t_cab, t_low)
    face = np.where(cabin, f_cab, f_low)
    tt = np.where(np.isfinite(t), t, f32(0.0))
    p = tuple(o[k] + tt * d[k] for k in range(3))
    mat = _materials(geom, p, face, cabin)
    return t.astype(np.float64), mat, face


def _materials(
    geom: LeadGeometry, p: tuple[Float32Array, ...], face: IntArray, cabin: np.ndarray
) -> IntArray:
    x, y, z = p
    ay = np.abs(y)
    h, w = geom.height, geom.width
    cx0, cx1 = geom.cabin_x
    mat = np.full(len(x), MAT_BODY, dtype=np.int64)
    rear = face == 0
    front = face == 1
    side = (face == 2) | (face == 3)
    top = face == 5
    low = ~cabin
    # Lower body, rear and front faces.
    mat[low & (rear | front) & (z < 0.22 * h)] = MAT_TRIM
    tail = low & rear & (z > 0.50 * h) & (z < 0.60 * h) & (ay > 0.30 * w) & (ay < 0.47 * w)
    mat[tail] = MAT_TAIL
    plate = low & rear & (ay < 0.13 * w) & (z > 0.26 * h) & (z < 0.36 * h)
    mat[plate] = MAT_PLATE
    # Lower body sides: skirt and wheels.
    wheel_r = 0.23 * h
    axle = 0.30 * geom.length
    near_wheel = np.minimum(np.abs(x - axle), np.abs(x + axle))
    dz = z - wheel_r
    wheel = near_wheel * near_wheel + dz * dz < wheel_r * wheel_r
    mat[low & side & ((z < 0.08 * h) | wheel)] = MAT_TRIM
    # Cabin: windows on the rear, front and sides; dark glass roof.
    band = (z > geom.belt + 0.05 * h) & (z < h - 0.04 * h)
    mat[cabin & (rear | front) & band & (ay < 0.36 * w)] = MAT_GLASS
    mat[cabin & side & band & (x > cx0 + 0.04 * geom.length) & (x < cx1 - 0.02 * geom.length)] = (
        MAT_GLASS
    )
    mat[cabin & top & (ay < 0.33 * w)] = MAT_GLASS
    return mat
