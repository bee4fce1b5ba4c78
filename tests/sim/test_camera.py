"""Camera geometry and the batched renderer, checked against closed-form geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from percorr.errors import ConfigError
from percorr.sim.camera import CameraConfig, Frame, Renderer, Scene, make_scene
from percorr.sim.weather import Weather, WeatherBatch, get_weather
from percorr.types import LANE_WIDTH

CFG = CameraConfig()
LENGTH, WIDTH, HEIGHT = 4.79, 2.0, 1.44
CLEAR = Weather(name="clear", sun_altitude_angle=60.0, cloudiness=0.0)


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer(CFG, LANE_WIDTH, LENGTH, WIDTH, HEIGHT)


def render(r: Renderer, scene: Scene, seed: int = 0) -> Frame:
    return r.render(scene, np.random.default_rng(seed))


def luminance(rgb: np.ndarray) -> np.ndarray:
    return np.asarray(rgb, dtype=np.float64) @ np.array([0.299, 0.587, 0.114])


# ---------------------------------------------------------------- camera model
def test_intrinsics_and_lead_size_at_60_m() -> None:
    f = 80.0 / math.tan(math.radians(22.5))
    np.testing.assert_allclose(CFG.K, [[f, 0, 80.0], [0, f, 40.0], [0, 0, 1]])
    assert f >= 180.0
    # A 2 m wide car whose centre is 60 m ahead: its rear is 57.6 m from the body centre.
    u, _, _ = CFG.project(np.array([[57.6, 1.0, 0.7], [57.6, -1.0, 0.7]]))
    assert u[1] - u[0] >= 6.0


def test_project_optical_axis_and_behind() -> None:
    p = math.radians(CFG.pitch_deg)
    axis_point = CFG.position + 10.0 * np.array([math.cos(p), 0.0, -math.sin(p)])
    u, v, depth = CFG.project(axis_point[None])
    np.testing.assert_allclose([u[0], v[0], depth[0]], [80.0, 40.0, 10.0], atol=1e-9)
    u, v, depth = CFG.project(np.array([[-5.0, 0.0, 1.0]]))
    assert np.isnan(u[0]) and np.isnan(v[0]) and depth[0] < 0


def test_ground_point_inverts_project() -> None:
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(7, 110, 200), rng.uniform(-6, 6, 200), np.zeros(200)])
    u, v, _ = CFG.project(pts)
    x, y = CFG.ground_point(u, v)
    np.testing.assert_allclose(x, pts[:, 0], rtol=1e-10)
    np.testing.assert_allclose(y, pts[:, 1], atol=1e-9)
    # and the other way round, for pixel coordinates below the horizon
    uu, vv = rng.uniform(0, 160, 100), rng.uniform(CFG.horizon_v + 0.5, 80, 100)
    x, y = CFG.ground_point(uu, vv)
    u2, v2, _ = CFG.project(np.column_stack([x, y, np.zeros_like(x)]))
    np.testing.assert_allclose(u2, uu, atol=1e-8)
    np.testing.assert_allclose(v2, vv, atol=1e-8)


def test_ground_point_above_horizon_is_nan() -> None:
    x, y = CFG.ground_point(np.array([80.0, 10.0]), np.array([CFG.horizon_v - 0.1, 0.0]))
    assert np.isnan(x).all() and np.isnan(y).all()


def test_both_ego_lane_lines_in_view_from_7_m() -> None:
    u, v, _ = CFG.project(np.array([[7.0, 1.75, 0.0], [7.0, -1.75, 0.0]]))
    assert np.all((u > 0) & (u < CFG.width) & (v < CFG.height))


def test_camera_config_validation() -> None:
    with pytest.raises(ConfigError, match="width"):
        CameraConfig(width=4)
    with pytest.raises(ConfigError, match="hfov_deg"):
        CameraConfig(hfov_deg=180.0)
    with pytest.raises(ConfigError, match="road"):
        Renderer(CameraConfig(pitch_deg=-40.0, hfov_deg=30.0))


# ---------------------------------------------------------------- scenes
def test_make_scene_straight_road_in_ego_frame() -> None:
    sc = make_scene(CLEAR, offset=0.5, station=100.0)
    road = sc.road[0]
    np.testing.assert_allclose(road[:, 1], -0.5)
    np.testing.assert_allclose(road[:, 2], 0.0)
    np.testing.assert_allclose(sc.road_s[0], 100.0 + road[:, 0])
    assert not sc.lead_present[0]


def test_make_scene_arc_lead_pose() -> None:
    k, gap = 1.0 / 80.0, 30.0
    sc = make_scene(CLEAR, curvature=k, lead_gap=gap, lead_offset=0.5)
    x, y, yaw = sc.lead[0]
    # Lead centre on a circle of radius 1/k - 0.5 around (0, 1/k), at arc angle k * gap.
    r = 1.0 / k - 0.5
    np.testing.assert_allclose([x, y], [r * math.sin(k * gap), 1 / k - r * math.cos(k * gap)])
    np.testing.assert_allclose(yaw, k * gap)


def test_make_scene_batch_mismatch() -> None:
    with pytest.raises(ConfigError, match="broadcast"):
        make_scene([CLEAR, CLEAR], lead_gap=[10.0, 20.0, 30.0])
    assert len(make_scene(CLEAR, lead_gap=[10.0, 20.0, 30.0])) == 3


def test_scene_validation() -> None:
    sc = make_scene([CLEAR, CLEAR])
    with pytest.raises(ConfigError, match="lead"):
        Scene(
            sc.road,
            sc.road_s,
            np.zeros((3, 3)),
            sc.lead_present,
            sc.lead_braking,
            sc.weather,
            sc.time,
        )
    with pytest.raises(ConfigError, match="weather"):
        Scene(
            sc.road,
            sc.road_s,
            sc.lead,
            sc.lead_present,
            sc.lead_braking,
            WeatherBatch.from_weathers([CLEAR]),
            sc.time,
        )


# ---------------------------------------------------------------- frames
def test_frame_shapes_and_dtypes(renderer: Renderer) -> None:
    f = render(renderer, make_scene([CLEAR, get_weather("W1"), get_weather("W5")], lead_gap=25.0))
    assert f.rgb.shape == (3, 80, 160, 3) and f.rgb.dtype == np.uint8
    assert f.depth.shape == (3, 80, 160) and f.depth.dtype == np.float32
    assert f.lane_mask.shape == (3, 80, 160) and f.lane_mask.dtype == np.uint8
    assert f.lead_box.shape == (3, 4) and f.lead_box.dtype == np.float32
    assert f.lead_visible.dtype == np.bool_ and f.lead_visible.all()
    assert set(np.unique(f.lane_mask)) == {0, 1, 2}


def test_road_depth_is_analytic_planar_depth(renderer: Renderer) -> None:
    f = render(renderer, make_scene(CLEAR))
    p = math.radians(CFG.pitch_deg)
    rows = np.arange(80)
    vn = (rows + 0.5 - CFG.cy) / CFG.fy
    denom = math.sin(p) + vn * math.cos(p)  # downward slope of each row's rays
    with np.errstate(divide="ignore"):
        expected = np.where(denom > 0, np.minimum(CFG.mount_z / denom, 120.0), 120.0)
    np.testing.assert_allclose(f.depth[0], np.repeat(expected[:, None], 160, 1), rtol=1e-6)
    # cross-check one pixel with project(): planar depth of the ground point it sees
    x, y = CFG.ground_point(40.5, 70.5)
    _, _, d = CFG.project(np.array([[x, y, 0.0]]))
    assert f.depth[0, 70, 40] == pytest.approx(d[0], rel=1e-6)


def _line_point(
    s: np.ndarray, kappa: float, offset: float, heading: float, d_line: float
) -> tuple[np.ndarray, np.ndarray]:
    """Ego-frame point of the lane-frame line at lateral offset ``d_line``, arc length ``s``."""
    if abs(kappa) < 1e-12:
        cx, cy, h = s, np.zeros_like(s), np.zeros_like(s)
    else:
        cx, cy, h = np.sin(kappa * s) / kappa, (1 - np.cos(kappa * s)) / kappa, kappa * s
    lx, ly = cx - np.sin(h) * d_line, cy + np.cos(h) * d_line
    c, sn = math.cos(heading), math.sin(heading)
    return c * lx + sn * (ly - offset), -sn * lx + c * (ly - offset)


def _boundary_crossings(
    kappa: float, offset: float, heading: float, d_line: float
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (row, col) where the lane-frame line at lateral offset ``d_line`` crosses each
    image row's centre (6 to 100 m ahead), found by bisection on the exact curve."""
    rows, cols = [], []
    grid = np.linspace(-5.0, 150.0, 3101)
    ex_grid, _ = _line_point(grid, kappa, offset, heading, d_line)
    for i in range(math.ceil(CFG.horizon_v), CFG.height):
        x_row, _ = CFG.ground_point(80.0, i + 0.5)
        if not 6.0 < x_row < 100.0:
            continue
        k = np.flatnonzero(np.diff(np.sign(ex_grid - x_row)))[0]
        lo, hi = np.array([grid[k]]), np.array([grid[k + 1]])
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            below = _line_point(mid, kappa, offset, heading, d_line)[0] < x_row
            lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
        _, y = _line_point(lo, kappa, offset, heading, d_line)
        u, v, _ = CFG.project(np.array([[x_row, y[0], 0.0]]))
        assert abs(v[0] - (i + 0.5)) < 1e-6
        if 0 <= u[0] < CFG.width:
            rows.append(i)
            cols.append(int(u[0]))
    return np.array(rows), np.array(cols)


@pytest.mark.parametrize(
    ("kappa", "offset", "heading"), [(0.0, 0.0, 0.0), (0.0, 0.4, 0.03), (1 / 150, -0.3, -0.02)]
)
def test_lane_mask_lies_on_projected_boundaries(
    renderer: Renderer, kappa: float, offset: float, heading: float
) -> None:
    f = render(renderer, make_scene(CLEAR, curvature=kappa, offset=offset, heading=heading))
    mask = f.lane_mask[0]
    for d_line, label in ((LANE_WIDTH / 2, 1), (-LANE_WIDTH / 2, 2)):
        rows, cols = _boundary_crossings(kappa, offset, heading, d_line)
        assert rows.size > 15
        np.testing.assert_array_equal(mask[rows, cols], label)
    # the outer edge of the adjacent lane is not an ego-lane boundary
    rows, cols = _boundary_crossings(kappa, offset, heading, 1.5 * LANE_WIDTH)
    assert np.all(mask[rows, cols] == 0)
    # and every labelled pixel within 70 m overlaps its painted line (0.15 m wide), up to 2 cm
    near = np.array([CFG.ground_point(80.0, i + 0.5)[0] for i in range(80)]) < 70.0
    for label, d_line in ((1, LANE_WIDTH / 2), (2, -LANE_WIDTH / 2)):
        ii, jj = np.nonzero((mask == label) & near[:, None])
        corners = [(jj + du, ii + dv) for du in (0.0, 1.0) for dv in (0.0, 1.0)]
        d = np.stack(
            [_lane_offset(*CFG.ground_point(u, v), kappa, offset, heading) for u, v in corners]
        )
        assert np.all(d.max(axis=0) >= d_line - 0.075 - 0.02)
        assert np.all(d.min(axis=0) <= d_line + 0.075 + 0.02)


def _lane_offset(
    x: np.ndarray, y: np.ndarray, kappa: float, offset: float, heading: float
) -> np.ndarray:
    """Exact lateral offset from the lane centre of ego-frame road points."""
    c, s = math.cos(heading), math.sin(heading)
    lx, ly = c * x - s * y, s * x + c * y + offset
    if abs(kappa) < 1e-12:
        return ly
    r = 1.0 / kappa
    return r - np.sign(r) * np.hypot(lx, r - ly)


def test_centre_line_dashes_follow_station(renderer: Renderer) -> None:
    station = 4.0
    f = render(renderer, make_scene(CLEAR, station=station))
    gray = luminance(f.rgb[0])
    rows, cols = _boundary_crossings(0.0, 0.0, 0.0, LANE_WIDTH / 2)
    near = rows >= 50  # rows within ~20 m, where dashes are resolved
    paint, gap = [], []
    for i, j in zip(rows[near], cols[near], strict=True):
        x_row, _ = CFG.ground_point(80.0, i + 0.5)
        phase = ((station + x_row) / 9.0) % 1.0
        if 0.04 < phase < 0.29:
            paint.append(gray[i, j])
        elif 0.40 < phase < 0.96:
            gap.append(gray[i, j])
    assert len(paint) >= 3 and len(gap) >= 5
    assert min(paint) > 150 and max(gap) < 110


def _body_corners(pose: np.ndarray) -> np.ndarray:
    x, y, yaw = pose
    loc = np.array(
        [
            [sx * LENGTH / 2, sy * WIDTH / 2, z]
            for sx in (-1, 1)
            for sy in (-1, 1)
            for z in (0.0, HEIGHT)
        ]
    )
    c, s = math.cos(yaw), math.sin(yaw)
    return np.column_stack(
        [x + c * loc[:, 0] - s * loc[:, 1], y + s * loc[:, 0] + c * loc[:, 1], loc[:, 2]]
    )


def test_lead_box_matches_projected_corners_and_silhouette(renderer: Renderer) -> None:
    sc = make_scene(
        CLEAR,
        curvature=[0.0, 0.0, 1 / 100, -1 / 120, 0.0],
        lead_gap=[12.0, 40.0, 25.0, 60.0, 7.0],
        lead_offset=[0.0, 0.8, -0.5, 0.3, 1.6],
        lead_heading=[0.0, 0.2, -0.1, 0.0, 0.4],
    )
    f = render(renderer, sc)
    empty = render(renderer, make_scene([CLEAR] * 5, curvature=[0, 0, 1 / 100, -1 / 120, 0]))
    for b in range(5):
        u, v, _ = CFG.project(_body_corners(sc.lead[b]))
        expect = [max(u.min(), 0), max(v.min(), 0), min(u.max(), 160), min(v.max(), 80)]
        assert f.lead_visible[b]
        np.testing.assert_allclose(f.lead_box[b], expect, atol=0.5)
        # Car pixels (depth changed) lie inside the box and reach its sides.
        ii, jj = np.nonzero(f.depth[b] < empty.depth[b] - 1e-3)
        u0, v0, u1, v1 = f.lead_box[b]
        assert np.all((jj + 0.5 >= u0) & (jj + 0.5 <= u1) & (ii + 0.5 >= v0) & (ii + 0.5 <= v1))
        assert jj.min() + 0.5 - u0 < 1.0 and u1 - (jj.max() + 0.5) < 1.0
        assert v1 - (ii.max() + 0.5) < 1.0  # the bottom of the body touches the road
        assert np.all(f.lane_mask[b, ii, jj] == 0)  # the car occludes the lines


def test_lead_depth_is_rear_face_planar_depth(renderer: Renderer) -> None:
    gap = 20.0
    f = render(renderer, make_scene(CLEAR, lead_gap=gap))
    x_rear = gap - LENGTH / 2
    u, v, d = CFG.project(np.array([[x_rear, 0.1, 0.5]]))
    i, j = int(v[0]), int(u[0])
    ray = CFG.pixel_rays(j + 0.5, i + 0.5)
    t = (x_rear - CFG.mount_x) / ray[0]  # where the pixel's ray meets the plane x = x_rear
    assert f.depth[0, i, j] == pytest.approx(t, rel=1e-5)
    assert abs(t - d[0]) < 0.05


def test_lead_visibility_flags(renderer: Renderer) -> None:
    sc = make_scene(CLEAR, lead_gap=[np.nan, -20.0, 200.0, 110.0, 8.0])
    f = render(renderer, sc)
    np.testing.assert_array_equal(f.lead_visible, [False, False, False, True, True])
    assert np.isnan(f.lead_box[:3]).all() and np.isfinite(f.lead_box[3:]).all()
    # fog does not change the label
    foggy = render(renderer, make_scene(get_weather("W1"), lead_gap=[110.0, 8.0]))
    np.testing.assert_array_equal(foggy.lead_box, f.lead_box[3:])


def test_same_seed_same_frame_other_seed_other_rain(renderer: Renderer) -> None:
    sc = make_scene([get_weather("W2"), get_weather("TR12"), CLEAR], lead_gap=30.0)
    a, b, c = render(renderer, sc, 7), render(renderer, sc, 7), render(renderer, sc, 8)
    for x, y in ((a.rgb, b.rgb), (a.depth, b.depth), (a.lane_mask, b.lane_mask)):
        np.testing.assert_array_equal(x, y)
    for k in range(3):
        assert np.any(a.rgb[k] != c.rgb[k])
    np.testing.assert_array_equal(a.depth, c.depth)
    np.testing.assert_array_equal(a.lane_mask, c.lane_mask)


def test_chunking_does_not_change_frames(renderer: Renderer) -> None:
    ws = [get_weather(n) for n in ("W1", "W3", "W5", "W6", "TR12", "TR16", "TR19")]
    sc = make_scene(ws, lead_gap=np.linspace(9.0, 70.0, 7), curvature=0.004, lead_braking=True)
    single = Renderer(CFG, LANE_WIDTH, LENGTH, WIDTH, HEIGHT, chunk=1)
    a, b = render(renderer, sc, 3), render(single, sc, 3)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.lane_mask, b.lane_mask)


def test_fog_lowers_contrast_monotonically(renderer: Renderer) -> None:
    dens = [0.0, 20.0, 40.0, 60.0, 80.0]
    ws = [CLEAR.replace(fog_density=d) for d in dens]
    f = render(renderer, make_scene(ws, lead_gap=25.0))
    gray = luminance(f.rgb)
    # lead against the road beside it
    u0, v0, u1, v1 = f.lead_box[0].astype(int)
    lead = gray[:, v0 + 2 : v1 - 2, u0 + 2 : u1 - 2].mean(axis=(1, 2))
    road = gray[:, v1 - 3 : v1, u1 + 2 : u1 + 8].mean(axis=(1, 2))
    contrast = np.abs(lead - road)
    assert np.all(np.diff(contrast) < 0)
    assert contrast[-1] < 0.3 * contrast[0]
    # the solid right edge line against the asphalt next to it, about 30 m ahead
    rows, cols = _boundary_crossings(0.0, 0.0, 0.0, -LANE_WIDTH / 2)
    x_rows = np.array([CFG.ground_point(80.0, i + 0.5)[0] for i in rows])
    k = int(np.argmin(np.abs(x_rows - 30.0)))
    i, j = rows[k], cols[k]
    line = gray[:, i, j - 1 : j + 2].max(axis=1)
    asphalt = gray[:, i, j - 8 : j - 5].mean(axis=1)
    assert np.all(np.diff(line - asphalt) < 0)


def test_night_darker_than_noon_and_headlights_light_the_road(renderer: Renderer) -> None:
    f = render(renderer, make_scene([get_weather("W6"), get_weather("TR12")]))
    gray = luminance(f.rgb)
    assert gray[1].mean() < 0.3 * gray[0].mean()
    # at night the road right ahead (headlight cone) is brighter than the verge beside it
    assert gray[1, 60:70, 70:90].mean() > 1.5 * gray[1, 60:70, 0:10].mean()


def test_glare_when_low_sun_ahead(renderer: Renderer) -> None:
    low = Weather(name="low", sun_altitude_angle=6.0)
    f = render(
        renderer,
        make_scene([low.replace(sun_azimuth_angle=0.0), low.replace(sun_azimuth_angle=180.0)]),
    )
    gray = luminance(f.rgb)
    assert gray[0, :30].mean() > gray[1, :30].mean() + 30
    # with the ego yaw given the azimuth is world-fixed: facing away from the sun, no glare
    g = render(renderer, make_scene(low.replace(sun_azimuth_angle=0.0), ego_yaw=math.pi))
    np.testing.assert_allclose(luminance(g.rgb)[0].mean(), gray[1].mean(), atol=1.0)


def test_wet_road_darker_and_rain_adds_streaks(renderer: Renderer) -> None:
    ws = [CLEAR, CLEAR.replace(wetness=100.0), CLEAR.replace(precipitation=80.0)]
    f = render(renderer, make_scene(ws))
    gray = luminance(f.rgb)
    assert gray[1, 70:80, 70:90].mean() < 0.8 * gray[0, 70:80, 70:90].mean()
    changed = np.abs(gray[2] - gray[1]) > 10
    assert changed.mean() > 0.02
