"""From image measurements to ``y = (theta, d_L, d_F)``: inverse perspective mapping and ranging.

Lanes. Boundary points ``(u, v)`` are mapped onto the flat road with the camera's intrinsics and
extrinsics (:meth:`~percorr.sim.camera.CameraConfig.ground_point`), giving vehicle-frame points
``(x, y)`` (x forward from the body centre, y left). Points with ``x_min <= x <= x_max`` are
fitted by robust weighted least squares (weights: the lane network's probability mass per row,
times Cauchy weights of the residual in pixels, a few reweighting passes) with two parallel
curves ``y = a_k + b x + c x**2`` (k = left, right, shared ``b`` and ``c``; the quadratic term
is dropped when the points span less than ``quadratic_span``; a boundary whose points span less
than ``min_span`` counts as lost, since its slope is unreliable). At
the ego's reference point ``x = 0`` the lane centre is ``a_C = (a_L + a_R) / 2`` with slope ``b``,
so

* ``theta = -atan(b)`` (the lane turns by ``b`` relative to the car, the car by ``-b`` to the lane),
* ``d_L = -a_C cos(atan b)`` (perpendicular offset of the body centre, left positive).

Lost boundaries: with one boundary only, the other is placed a lane width ``L`` away (parallel
curves offset by ``L`` perpendicularly, ``L sqrt(1 + b**2)`` in y); with both found but an
implausible width (``|width - L| > width_tolerance``) only the boundary with more support is
kept; with none, the lane estimate is marked invalid and reported as ``theta = d_L = 0`` (the
runtime observer holds its last valid estimate instead). No NaN is ever returned.

Lead. The depth pixels of the central part of the detected box (the rear face of the car) are
reduced to their median (robust to box pixels that spill onto road or sky); the box's central
pixel ray at that planar depth gives the rear point, whose horizontal distance from the body
centre plus half the lead length is ``d_F``. A box with no valid depth (all sky) or a distance
beyond the sensor range reports ``NO_LEAD_DISTANCE``, like no detection at all. The straight
distance is kept as the along-lane one: on a curve of radius ``R`` it is short by about
``s**3 / (24 R**2)`` (0.23 m at 50 m on the 150 m curves of T1/T2), an error of ``h`` that we
accept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from percorr.errors import ConfigError
from percorr.perception.lanes import LanePoints
from percorr.sim.camera import CameraConfig
from percorr.types import (
    LANE_WIDTH,
    NO_LEAD_DISTANCE,
    SENSOR_RANGE,
    VEHICLE_LENGTH,
    BoolArray,
    FloatArray,
    IntArray,
)

__all__ = [
    "LANE_BOTH",
    "LANE_LEFT_ONLY",
    "LANE_NONE",
    "LANE_RIGHT_ONLY",
    "GeometryParams",
    "LaneFit",
    "fit_lanes",
    "lane_polylines",
    "lead_distance",
]

LANE_BOTH, LANE_LEFT_ONLY, LANE_RIGHT_ONLY, LANE_NONE = 0, 1, 2, 3
RESIDUAL_NONE = 10.0  # [m] the fit residual reported when no lane was fitted


@dataclass(frozen=True)
class GeometryParams:
    """Parameters of the image-to-``y`` geometry."""

    x_min: float = 5.0  # [m] nearest ground point used in the lane fit (from the body centre)
    x_max: float = 30.0  # [m] farthest ground point used in the lane fit
    min_points: int = 4  # [-] rows a boundary needs to count as found
    min_span: float = 4.0  # [m] x-range a boundary's points must cover to count as found
    quadratic_span: float = 10.0  # [m] x-range of the points below which the fit is a line
    lane_width: float = LANE_WIDTH  # [m]
    width_tolerance: float = 1.0  # [m] largest accepted |measured width - lane_width|
    robust_scale: float = 2.0  # [px] scale of the Cauchy weights of the robust lane fit
    robust_iterations: int = 3  # [-] reweighting passes of the robust lane fit (0: plain LS)
    lead_length: float = VEHICLE_LENGTH  # [m] rear face to centre is half of it
    core_u: tuple[float, float] = (0.25, 0.75)  # [-] box-width fractions of the depth window
    core_v: tuple[float, float] = (0.30, 0.80)  # [-] box-height fractions of the depth window
    sensor_range: float = SENSOR_RANGE  # [m] farther leads are reported as not seen

    def __post_init__(self) -> None:
        if not 0.0 <= self.x_min < self.x_max:
            raise ConfigError(f"need 0 <= x_min < x_max, got {self.x_min}, {self.x_max}")
        if self.min_points < 2:
            raise ConfigError(f"min_points must be >= 2, got {self.min_points}")
        if not (self.lane_width > 0 and self.width_tolerance > 0 and self.lead_length > 0):
            raise ConfigError("lane_width, width_tolerance and lead_length must be positive")
        for name in ("core_u", "core_v"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo < hi <= 1.0:
                raise ConfigError(f"{name} must satisfy 0 <= lo < hi <= 1, got {(lo, hi)}")


@dataclass(frozen=True)
class LaneFit:
    """Result of :func:`fit_lanes` for ``B`` images.

    Attributes:
        theta: ``(B,) float64`` [rad] heading relative to the lane (0 where invalid).
        d_L: ``(B,) float64`` [m] lateral offset, left positive (0 where invalid).
        valid: ``(B,) bool`` a lane estimate exists.
        status: ``(B,) int64`` LANE_BOTH, LANE_LEFT_ONLY, LANE_RIGHT_ONLY or LANE_NONE.
        coeffs: ``(B, 2, 3) float64`` ``(a, b, c)`` of ``y = a + b x + c x**2`` [m] for the left
            and right boundary in the vehicle frame (the missing one placed a lane width away).
        measured: ``(B, 2) bool`` which boundaries were fitted from their own points.
        n_points: ``(B, 2) int64`` points of each boundary inside the fit range.
        mass: ``(B, 2) float64`` the lane network's probability mass of those points (the sum
            of their windowed weights): how much of each boundary the network saw.
        residual: ``(B,) float64`` [m] weighted RMS lateral distance of the fitted boundaries'
            points from the fit (``RESIDUAL_NONE`` where no lane was fitted).
    """

    theta: FloatArray
    d_L: FloatArray
    valid: BoolArray
    status: IntArray
    coeffs: FloatArray
    measured: BoolArray
    n_points: IntArray
    mass: FloatArray
    residual: FloatArray


def _solve(
    x: FloatArray, y: FloatArray, w: FloatArray, use: BoolArray, quad: BoolArray
) -> FloatArray:
    """Batched weighted least squares for ``y = a_k + b x + c x**2``; ``(B, 4)`` = aL, aR, b, c.

    ``x, y, w``: ``(B, 2, R)`` (w = 0 where no point); ``use (B, 2)`` boundaries to fit;
    ``quad (B,)`` whether to fit ``c``. Unused parameters are pinned to 0.
    """
    b = x.shape[0]
    ww = np.where(use[:, :, None], w, 0.0)
    xs = np.where(ww > 0, x, 0.0)
    ys = np.where(ww > 0, y, 0.0)
    feats = np.zeros((b, 2, x.shape[2], 4))
    feats[:, 0, :, 0] = 1.0
    feats[:, 1, :, 1] = 1.0
    feats[..., 2] = xs
    feats[..., 3] = xs * xs
    f = feats.reshape(b, -1, 4)
    wf = ww.reshape(b, -1)
    normal = np.einsum("bn,bni,bnj->bij", wf, f, f)
    rhs = np.einsum("bn,bni,bn->bi", wf, f, ys.reshape(b, -1))
    pin = np.stack([~use[:, 0], ~use[:, 1], np.zeros(b, dtype=bool), ~quad], axis=1)
    scale = np.maximum(np.einsum("bii->b", normal), 1.0)
    for k in range(4):
        p = pin[:, k]
        normal[p, k, :] = 0.0
        normal[p, :, k] = 0.0
        normal[p, k, k] = scale[p]
        rhs[p, k] = 0.0
    diag = np.einsum("bii->bi", normal)
    normal += (1e-10 * diag + 1e-12)[:, :, None] * np.eye(4)[None]
    return np.asarray(np.linalg.solve(normal, rhs[..., None])[..., 0])


def _robust_solve(
    x: FloatArray,
    y: FloatArray,
    w: FloatArray,
    use: BoolArray,
    quad: BoolArray,
    px_per_m: FloatArray,
    params: GeometryParams,
) -> FloatArray:
    """:func:`_solve` iteratively reweighted with Cauchy weights ``1 / (1 + (r / c)**2)`` of the
    image-space residual ``r`` [px] (``c = params.robust_scale``), so that stray rows of the lane
    output do not drag the fit."""
    sol = _solve(x, y, w, use, quad)
    for _ in range(params.robust_iterations):
        a = np.stack([sol[:, 0], sol[:, 1]], axis=1)[:, :, None]
        pred = a + sol[:, 2, None, None] * x + sol[:, 3, None, None] * x * x
        r = (y - pred) * px_per_m / params.robust_scale
        sol = _solve(x, y, w / (1.0 + r * r), use, quad)
    return sol


def fit_lanes(points: LanePoints, camera: CameraConfig, params: GeometryParams) -> LaneFit:
    """Fit both ego-lane boundaries on the road and read ``theta`` and ``d_L`` at ``x = 0``.

    ``points`` are full-resolution pixel coordinates (see
    :func:`~percorr.perception.lanes.lane_points`).
    """
    u, v, w = points.u, points.v, points.weight
    b = u.shape[0]
    vv = np.broadcast_to(v[None, None, :], u.shape)
    with np.errstate(invalid="ignore"):
        gx, gy = camera.ground_point(np.where(w > 0, u, camera.cx), vv)
    inside = (w > 0) & np.isfinite(gx) & np.isfinite(gy)
    inside &= (gx >= params.x_min) & (gx <= params.x_max)
    wt = np.where(inside, w, 0.0)
    gx = np.where(inside, gx, 0.0)
    gy = np.where(inside, gy, 0.0)
    n_pts = inside.sum(axis=2).astype(np.int64)
    far = np.where(inside, gx, -np.inf).max(axis=2)
    near = np.where(inside, gx, np.inf).min(axis=2)
    span = np.where(n_pts > 0, far - near, 0.0)  # (B, 2) [m]
    found = (n_pts >= params.min_points) & (span >= params.min_span)
    quad = np.max(np.where(found, span, 0.0), axis=1) >= params.quadratic_span

    # pixels per metre of lateral offset at each point's distance from the camera
    px_per_m = camera.fx / np.maximum(gx - camera.mount_x, 0.5)
    sol = _robust_solve(gx, gy, wt, found, quad, px_per_m, params)
    a_l, a_r, slope = sol[:, 0], sol[:, 1], sol[:, 2]
    sec = np.sqrt(1.0 + slope * slope)
    both = found[:, 0] & found[:, 1]
    width = (a_l - a_r) / sec
    bad = both & (np.abs(width - params.lane_width) > params.width_tolerance)
    use = found.copy()
    if bad.any():
        mass = wt.sum(axis=2)
        keep_left = mass[:, 0] >= mass[:, 1]
        use[bad, 0] = keep_left[bad]
        use[bad, 1] = ~keep_left[bad]
        sol = np.where(bad[:, None], _robust_solve(gx, gy, wt, use, quad, px_per_m, params), sol)
        a_l, a_r, slope = sol[:, 0], sol[:, 1], sol[:, 2]
        sec = np.sqrt(1.0 + slope * slope)
    half = 0.5 * params.lane_width * sec
    a_l = np.where(use[:, 0], a_l, a_r + 2.0 * half)
    a_r = np.where(use[:, 1], a_r, a_l - 2.0 * half)
    valid = use.any(axis=1)
    ok = valid & np.isfinite(sol).all(axis=1)
    centre = 0.5 * (a_l + a_r)
    theta = np.where(ok, -np.arctan(slope), 0.0)
    d_l = np.where(ok, -centre / sec, 0.0)
    status = np.where(
        ~ok,
        LANE_NONE,
        np.where(
            use[:, 0] & use[:, 1], LANE_BOTH, np.where(use[:, 0], LANE_LEFT_ONLY, LANE_RIGHT_ONLY)
        ),
    ).astype(np.int64)
    # how well the points of the boundaries used sit on the fit (lateral, in metres)
    fit_a = np.stack([sol[:, 0], sol[:, 1]], axis=1)[:, :, None]
    pred = fit_a + sol[:, 2, None, None] * gx + sol[:, 3, None, None] * gx * gx
    w_used = np.where(use[:, :, None], wt, 0.0)
    w_sum = w_used.sum(axis=(1, 2))
    with np.errstate(invalid="ignore"):
        r2 = np.sum(w_used * (gy - pred) ** 2, axis=(1, 2)) / np.where(w_sum > 0, w_sum, 1.0)
    residual = np.where(ok & (w_sum > 0) & np.isfinite(r2), np.sqrt(r2), RESIDUAL_NONE)
    coeffs = np.zeros((b, 2, 3))
    coeffs[:, 0, 0], coeffs[:, 1, 0] = a_l, a_r
    coeffs[:, :, 1] = slope[:, None]
    coeffs[:, :, 2] = sol[:, 3][:, None]
    coeffs[~ok] = 0.0
    return LaneFit(
        theta=theta,
        d_L=d_l,
        valid=ok,
        status=status,
        coeffs=coeffs,
        measured=use & ok[:, None],
        n_points=n_pts,
        mass=wt.sum(axis=2),
        residual=np.asarray(residual, dtype=np.float64),
    )


def lane_polylines(
    fit: LaneFit, camera: CameraConfig, params: GeometryParams, samples: int = 12
) -> list[list[FloatArray]]:
    """The fitted boundaries drawn back into the image: per image, one ``(M, 2)`` array of
    ``(u, v)`` [px] per boundary that was measured, over the fit range ``[x_min, x_max]``
    (points below the image bottom dropped)."""
    xs = np.linspace(max(params.x_min, camera.mount_x + 0.5), params.x_max, samples)
    out: list[list[FloatArray]] = []
    for i in range(fit.coeffs.shape[0]):
        lines: list[FloatArray] = []
        for k in range(2):
            if not fit.measured[i, k]:
                continue
            a, bb, c = fit.coeffs[i, k]
            pts = np.stack([xs, a + bb * xs + c * xs * xs, np.zeros_like(xs)], axis=1)
            pu, pv, _ = camera.project(pts)
            keep = np.isfinite(pu) & np.isfinite(pv) & (pv <= camera.height)
            lines.append(np.stack([pu[keep], pv[keep]], axis=1))
        out.append(lines)
    return out


def lead_distance(
    depth: FloatArray,
    box: FloatArray,
    found: BoolArray,
    camera: CameraConfig,
    params: GeometryParams,
) -> FloatArray:
    """``d_F (B,) float64`` [m] centre to centre, from planar depth inside the detected boxes.

    Args:
        depth: ``(B, H, W) float32`` [m] planar depth image.
        box: ``(B, 4)`` [px] ``u_min, v_min, u_max, v_max`` (ignored where not ``found``).
        found: ``(B,) bool`` a lead was detected.
    """
    dep = np.asarray(depth)
    bsz, h, w = dep.shape
    out = np.full(bsz, NO_LEAD_DISTANCE)
    far = 0.999 * camera.max_depth
    for i in np.flatnonzero(found):
        u0, v0, u1, v1 = (float(t) for t in box[i])
        if not np.isfinite([u0, v0, u1, v1]).all():
            continue
        bw, bh = u1 - u0, v1 - v0
        cu0, cu1 = u0 + params.core_u[0] * bw, u0 + params.core_u[1] * bw
        cv0, cv1 = v0 + params.core_v[0] * bh, v0 + params.core_v[1] * bh
        # pixels whose centres fall in the window; at least the one holding the window centre
        j0, j1 = int(np.ceil(cu0 - 0.5)), int(np.floor(cu1 - 0.5))
        i0, i1 = int(np.ceil(cv0 - 0.5)), int(np.floor(cv1 - 0.5))
        jc = int(np.clip(np.floor(0.5 * (cu0 + cu1)), 0, w - 1))
        ic = int(np.clip(np.floor(0.5 * (cv0 + cv1)), 0, h - 1))
        j0, j1 = max(min(j0, jc), 0), min(max(j1, jc), w - 1)
        i0, i1 = max(min(i0, ic), 0), min(max(i1, ic), h - 1)
        patch = dep[i, i0 : i1 + 1, j0 : j1 + 1].astype(np.float64).ravel()
        patch = patch[np.isfinite(patch) & (patch > 0.0) & (patch < far)]
        if patch.size == 0:
            continue
        z = float(np.median(patch))
        ray = camera.pixel_rays(0.5 * (cu0 + cu1), 0.5 * (cv0 + cv1))
        point = camera.position + z * ray
        dist = float(np.hypot(point[0], point[1])) + 0.5 * params.lead_length
        if dist <= params.sensor_range:
            out[i] = dist
    return out
