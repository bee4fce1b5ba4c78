"""Geometry of h: inverse perspective mapping, lane fit and depth ranging."""

from __future__ import annotations

import numpy as np
import pytest

from percorr.perception.data import DataConfig, iter_frames
from percorr.perception.geometry import (
    LANE_BOTH,
    LANE_LEFT_ONLY,
    LANE_NONE,
    LANE_RIGHT_ONLY,
    GeometryParams,
    fit_lanes,
    lane_polylines,
    lead_distance,
)
from percorr.perception.lanes import LanePoints, lane_points
from percorr.sim.camera import CameraConfig
from percorr.types import LANE_WIDTH, NO_LEAD_DISTANCE

CAM = CameraConfig()
GP = GeometryParams()


def _points_of_lines(
    offsets: np.ndarray, heading: np.ndarray, curvature: float = 0.0, drop: tuple[int, ...] = ()
) -> LanePoints:
    """Image points of both lane boundaries for an ego at lateral offset d (left positive) and
    heading theta relative to a lane of constant curvature (vehicle frame, exact projection)."""
    b = offsets.size
    rows = np.arange(40, 80) + 0.5
    u = np.full((b, 2, rows.size), np.nan)
    w = np.zeros((b, 2, rows.size))
    s = np.linspace(-5.0, 60.0, 6501)
    for i in range(b):
        for k, side in enumerate((0.5, -0.5)):
            if k in drop:
                continue
            # boundary in the lane frame, then in the vehicle frame
            lat = side * LANE_WIDTH
            xl = s - np.sin(curvature * s) * lat if curvature else s
            yl = (
                0.5 * curvature * s * s + lat * np.cos(curvature * s)
                if curvature
                else np.full_like(s, lat)
            )
            c, sn = np.cos(heading[i]), np.sin(heading[i])
            rx, ry = xl, yl - offsets[i]
            xv, yv = c * rx + sn * ry, -sn * rx + c * ry
            pu, pv, z = CAM.project(np.stack([xv, yv, np.zeros_like(xv)], axis=1))
            ok = (z > 0) & np.isfinite(pv)
            order = np.argsort(pv[ok])
            u[i, k] = np.interp(rows, pv[ok][order], pu[ok][order], left=np.nan, right=np.nan)
            w[i, k] = np.where(np.isfinite(u[i, k]), 1.0, 0.0)
    return LanePoints(u=u, v=rows, weight=w)


def test_ipm_inverts_projection() -> None:
    pts = np.array([[8.0, 1.2, 0.0], [20.0, -2.0, 0.0], [35.0, 0.3, 0.0]])
    u, v, _ = CAM.project(pts)
    x, y = CAM.ground_point(u, v)
    np.testing.assert_allclose(x, pts[:, 0], atol=1e-9)
    np.testing.assert_allclose(y, pts[:, 1], atol=1e-9)


def test_straight_lane_recovers_offset_and_heading_exactly() -> None:
    d = np.array([0.0, 0.8, -1.1, 0.4])
    th = np.array([0.0, 0.05, -0.08, 0.12])
    fit = fit_lanes(_points_of_lines(d, th), CAM, GP)
    assert np.all(fit.status == LANE_BOTH)
    np.testing.assert_allclose(fit.theta, th, atol=1e-6)
    np.testing.assert_allclose(fit.d_L, d, atol=1e-6)


def test_curved_lane_quadratic_fit() -> None:
    d = np.array([0.5, -0.5])
    th = np.array([0.03, -0.03])
    fit = fit_lanes(_points_of_lines(d, th, curvature=1.0 / 150.0), CAM, GP)
    np.testing.assert_allclose(fit.theta, th, atol=np.radians(0.1))
    np.testing.assert_allclose(fit.d_L, d, atol=0.02)


@pytest.mark.parametrize("lost, status", [(0, LANE_RIGHT_ONLY), (1, LANE_LEFT_ONLY)])
def test_one_boundary_lost_uses_lane_width(lost: int, status: int) -> None:
    d = np.array([0.3, -0.7])
    th = np.array([0.04, -0.02])
    fit = fit_lanes(_points_of_lines(d, th, drop=(lost,)), CAM, GP)
    assert np.all(fit.status == status)
    np.testing.assert_allclose(fit.theta, th, atol=1e-6)
    np.testing.assert_allclose(fit.d_L, d, atol=1e-6)
    # the missing boundary is placed a lane width away
    width = (fit.coeffs[:, 0, 0] - fit.coeffs[:, 1, 0]) / np.sqrt(1 + fit.coeffs[:, 0, 1] ** 2)
    np.testing.assert_allclose(width, LANE_WIDTH, atol=1e-9)


def test_both_lost_is_invalid_and_finite() -> None:
    fit = fit_lanes(_points_of_lines(np.zeros(2), np.zeros(2), drop=(0, 1)), CAM, GP)
    assert np.all(fit.status == LANE_NONE) and not fit.valid.any()
    assert np.all(fit.theta == 0.0) and np.all(fit.d_L == 0.0)


def test_implausible_width_keeps_stronger_boundary() -> None:
    pts = _points_of_lines(np.array([0.2]), np.array([0.0]))
    u = pts.u.copy()
    u[0, 0] -= 25.0  # left boundary detected far too far left
    w = pts.weight.copy()
    w[0, 0] *= 0.5
    fit = fit_lanes(LanePoints(u, pts.v, w), CAM, GP)
    assert fit.status[0] == LANE_RIGHT_ONLY
    np.testing.assert_allclose(fit.d_L, [0.2], atol=1e-6)


def test_polylines_lie_on_the_boundaries() -> None:
    pts = _points_of_lines(np.array([0.3]), np.array([0.02]))
    fit = fit_lanes(pts, CAM, GP)
    lines = lane_polylines(fit, CAM, GP)
    assert len(lines) == 1 and len(lines[0]) == 2
    for k, line in enumerate(lines[0]):
        assert line.shape[0] >= 8 and np.all(line[:, 1] <= CAM.height)
        inner = (line[:, 1] >= pts.v[0]) & (line[:, 1] <= pts.v[-1])
        u_ref = np.interp(line[inner, 1], pts.v, pts.u[0, k])
        np.testing.assert_allclose(line[inner, 0], u_ref, atol=0.05)


def test_exact_labels_of_rendered_frames_recover_y() -> None:
    """IPM of the renderer's own lane-mask pixels recovers d_L and theta; the true box with the
    depth image recovers d_F."""
    cfg = DataConfig(weathers=("TR01",), no_lead_share=0.0, gap_min=12.0, gap_max=60.0, chunk=96)
    frame, y, _ = next(iter_frames(cfg, 96, seed=11))
    m = frame.lane_mask
    prob = np.stack([m == 1, m == 2], axis=1).astype(np.float64)
    fit = fit_lanes(lane_points(prob, stride=1, window=5), CAM, GP)
    assert fit.valid.mean() > 0.95
    ok = fit.valid
    assert np.mean(np.abs(fit.d_L[ok] - y[ok, 1])) < 0.06
    assert np.degrees(np.mean(np.abs(fit.theta[ok] - y[ok, 0]))) < 0.6
    vis = frame.lead_visible
    d_f = lead_distance(frame.depth, frame.lead_box.astype(np.float64), vis, CAM, GP)
    assert vis.all()
    err = d_f - y[:, 2]
    assert np.median(np.abs(err)) < 0.15 and np.max(np.abs(err)) < 0.6


def test_lead_distance_closed_form_and_no_lead() -> None:
    h, w = CAM.height, CAM.width
    depth = np.full((3, h, w), CAM.max_depth, dtype=np.float32)
    depth[0, 30:50, 70:90] = 20.0
    box = np.array([[70.0, 30.0, 90.0, 50.0], [70.0, 30.0, 90.0, 50.0], [np.nan] * 4])
    found = np.array([True, True, False])
    d = lead_distance(depth, box, found, CAM, GP)
    ray = CAM.pixel_rays(80.0, 30.0 + 0.55 * 20.0)  # centre of the depth window
    p = CAM.position + 20.0 * ray
    assert d[0] == pytest.approx(np.hypot(p[0], p[1]) + 0.5 * 4.79, abs=1e-9)
    assert d[1] == NO_LEAD_DISTANCE  # only sky inside the box
    assert d[2] == NO_LEAD_DISTANCE
