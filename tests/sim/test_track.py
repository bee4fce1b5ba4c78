"""Track geometry: closed forms, lane-frame round trips, joints, mirror, TOML files."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.special import fresnel

from percorr.errors import ConfigError
from percorr.sim.track import (
    BUILTIN_TRACKS,
    Segment,
    Track,
    builtin_track,
    load_track_toml,
    resolve_track,
)

EXAMPLE = (
    Path(__file__).resolve().parents[2] / "src" / "percorr" / "data" / "tracks" / "s_curve.toml"
)
R = 150.0


def clothoid_heavy() -> Track:
    """Clothoids between non-zero curvatures, a reversal and a start pose off the origin."""
    return Track(
        "wiggle",
        (
            Segment.clothoid(30.0, 0.0, 1 / 40),
            Segment.clothoid(60.0, 1 / 40, -1 / 50),
            Segment.arc(20.0, -1 / 50),
            Segment.clothoid(45.0, -1 / 50, 1 / 90),
            Segment.straight(10.0),
            Segment.clothoid(25.0, 0.0, -1 / 60),
            Segment.clothoid(25.0, -1 / 60, 0.0),
        ),
        x0=-12.0,
        y0=40.0,
        yaw0=2.5,
    )


ALL_TRACKS = [*(builtin_track(n) for n in BUILTIN_TRACKS), clothoid_heavy()]


def test_builtin_layout_numbers() -> None:
    assert BUILTIN_TRACKS == ("T1", "T2", "T3")
    for name in BUILTIN_TRACKS:
        assert builtin_track(name).length == pytest.approx(450.0, abs=1e-12)
    t1 = builtin_track("T1")
    np.testing.assert_allclose(
        t1.segment_starts,
        [0, 80, 130, 130 + (math.pi / 2 - 1 / 3) * R, 180 + (math.pi / 2 - 1 / 3) * R],
        atol=1e-12,
    )
    assert t1.heading_at(450.0) == pytest.approx(math.pi / 2, abs=1e-15)
    assert builtin_track("t2").heading_at(450.0) == pytest.approx(-math.pi / 2, abs=1e-15)
    assert builtin_track("T3").max_abs_curvature == 0.0


@pytest.mark.parametrize("track", ALL_TRACKS, ids=lambda t: t.name)
def test_lane_frame_round_trip(track: Track) -> None:
    rng = np.random.default_rng(3)
    s = rng.uniform(-60.0, track.length + 60.0, size=(40, 50))
    d = rng.uniform(-6.0, 6.0, size=(40, 50))
    s[0, :3] = [0.0, track.length, track.segment_starts[-1]]  # joints and ends exactly
    x, y = track.to_world(s, d)
    s2, d2 = track.to_lane(x, y)
    assert s2.shape == s.shape and s2.dtype == np.float64
    np.testing.assert_allclose(s2, s, rtol=0.0, atol=1e-6)
    np.testing.assert_allclose(d2, d, rtol=0.0, atol=1e-6)


def test_projection_is_the_nearest_point() -> None:
    # Brute force over a 1 mm sampling of the centreline near the answer.
    t = clothoid_heavy()
    rng = np.random.default_rng(5)
    qx = rng.uniform(-80.0, 60.0, 25)
    qy = rng.uniform(30.0, 170.0, 25)
    s, d = t.to_lane(qx, qy)
    for i in range(25):
        grid = s[i] + np.linspace(-2.0, 2.0, 4001)
        cx, cy, _ = t.pose_at(grid)
        dist = np.hypot(cx - qx[i], cy - qy[i])
        assert abs(d[i]) <= dist.min() + 1e-9
        assert abs(grid[np.argmin(dist)] - s[i]) <= 1.5e-3


def test_arc_closed_form() -> None:
    t = builtin_track("T1")
    s_arc = t.segment_starts[2]
    xa, ya, yaw_a = t.pose_at(s_arc)
    cx, cy = xa - R * math.sin(yaw_a), ya + R * math.cos(yaw_a)  # centre R to the left
    s = np.linspace(s_arc, t.segment_starts[3], 57)
    d = np.linspace(-5.0, 5.0, 57)
    x, y = t.to_world(s, d)
    np.testing.assert_allclose(np.hypot(x - cx, y - cy), R - d, rtol=0.0, atol=1e-9)
    ang = np.unwrap(np.arctan2(y - cy, x - cx) - np.arctan2(ya - cy, xa - cx))
    np.testing.assert_allclose(ang, (s - s_arc) / R, rtol=0.0, atol=1e-12)
    # A point at radius r from the centre projects to d = R - r, at the station of its angle.
    phi = 0.4
    r = R - 2.25
    s_p, d_p = t.to_lane(cx + r * math.sin(yaw_a + phi), cy - r * math.cos(yaw_a + phi))
    assert d_p == pytest.approx(2.25, abs=1e-12)
    assert s_p == pytest.approx(s_arc + R * phi, abs=1e-10)
    np.testing.assert_allclose(t.curvature_at(s[1:-1]), 1.0 / R, rtol=1e-15)


def test_clothoid_matches_fresnel_and_quadrature() -> None:
    t = builtin_track("T1")
    u = np.linspace(0.0, 50.0, 1001)
    x, y, yaw = t.pose_at(80.0 + u)
    c = 1.0 / (R * 50.0)  # curvature rate [1/m^2]
    fs, fc = fresnel(u * math.sqrt(c / math.pi))
    scale = math.sqrt(math.pi / c)
    np.testing.assert_allclose(x, 80.0 + scale * fc, rtol=0.0, atol=1e-7)
    np.testing.assert_allclose(y, scale * fs, rtol=0.0, atol=1e-7)
    np.testing.assert_allclose(yaw, 0.5 * c * u**2, rtol=0.0, atol=1e-15)
    # A clothoid between two non-zero curvatures, against adaptive quadrature.
    w = clothoid_heavy()
    x1, y1, psi1 = w.pose_at(30.0)
    for uu in (0.3, 17.0, 41.7, 60.0):
        k0, k1 = 1 / 40, -1 / 50

        def psi(v: float, k0: float = k0, k1: float = k1) -> float:
            return float(psi1) + k0 * v + 0.5 * (k1 - k0) / 60.0 * v * v

        rx = x1 + quad(lambda v: math.cos(psi(v)), 0.0, uu, epsabs=1e-13)[0]
        ry = y1 + quad(lambda v: math.sin(psi(v)), 0.0, uu, epsabs=1e-13)[0]
        px, py, _ = w.pose_at(30.0 + uu)
        assert math.hypot(px - rx, py - ry) < 1e-7


@pytest.mark.parametrize("track", ALL_TRACKS, ids=lambda t: t.name)
def test_joints_are_continuous(track: Track) -> None:
    joints = np.append(track.segment_starts, track.length)
    eps = 1e-7
    xa, ya, ha = track.pose_at(joints - eps)
    xb, yb, hb = track.pose_at(joints + eps)
    np.testing.assert_allclose(np.hypot(xb - xa, yb - ya), 2 * eps, rtol=1e-6)
    np.testing.assert_allclose(hb - ha, 0.0, atol=1e-8)
    # Heading integrates curvature: compare with the sum of segment turns.
    turns = np.concatenate([[0.0], np.cumsum([g.turn for g in track.segments])])
    np.testing.assert_allclose(track.heading_at(joints) - track.yaw0, turns, atol=1e-12)


def test_curvature_values_and_extensions() -> None:
    t1, t2 = builtin_track("T1"), builtin_track("T2")
    s = np.array([-30.0, 40.0, 105.0, 200.0, 315.619449 + 25.0, 420.0, 500.0])
    expect = np.array([0.0, 0.0, 0.5 / R, 1.0 / R, 0.5 / R, 0.0, 0.0])
    np.testing.assert_allclose(t1.curvature_at(s), expect, rtol=1e-6, atol=1e-15)
    np.testing.assert_allclose(t2.curvature_at(s), -expect, rtol=1e-6, atol=1e-15)
    # Run-in and run-out continue straight along the end headings.
    x, y, yaw = t1.pose_at(np.array([-25.0, 475.0]))
    xe, ye, _ = t1.pose_at(450.0)
    np.testing.assert_allclose([x[0], y[0], yaw[0]], [-25.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose([x[1], y[1], yaw[1]], [xe, ye + 25.0, math.pi / 2], atol=1e-12)
    # Far beyond the end: still an exact projection onto the run-out line.
    s_far, d_far = t1.to_lane(xe - 1.0, ye + 300.0)
    assert s_far == pytest.approx(750.0, abs=1e-9) and d_far == pytest.approx(1.0, abs=1e-9)


def test_t2_mirrors_t1() -> None:
    t1, t2 = builtin_track("T1"), builtin_track("T2")
    s = np.linspace(-40.0, 490.0, 777)
    x1, y1, h1 = t1.pose_at(s)
    x2, y2, h2 = t2.pose_at(s)
    np.testing.assert_allclose(x2, x1, atol=1e-12)
    np.testing.assert_allclose(y2, -y1, atol=1e-12)
    np.testing.assert_allclose(h2, -h1, atol=1e-15)
    sp, dp = t2.to_lane(*t1.to_world(s, 1.3 * np.ones_like(s)) * np.array([[1.0], [-1.0]]))
    np.testing.assert_allclose(sp, s, atol=1e-9)
    np.testing.assert_allclose(dp, -1.3, atol=1e-9)


def test_heading_error_wraps() -> None:
    t = builtin_track("T1")
    s = np.array([10.0, 200.0, 460.0])
    lane = t.heading_at(s)
    np.testing.assert_allclose(t.heading_error(s, lane + 0.1 + 2 * math.pi), 0.1, atol=1e-12)
    np.testing.assert_allclose(t.heading_error(s, lane - 0.2 - 4 * math.pi), -0.2, atol=1e-12)
    assert float(t.heading_error(0.0, math.pi)) == pytest.approx(math.pi)


def test_track_validation() -> None:
    with pytest.raises(ConfigError, match=r"segments\[1\].*exceeds"):
        Track("tight", (Segment.straight(10.0), Segment.arc(5.0, 1 / 5.0)))
    with pytest.raises(ConfigError, match="lane_width"):
        Track("w", (Segment.straight(10.0),), lane_width=0.0)
    with pytest.raises(ConfigError, match="positive"):
        Segment.straight(-1.0)
    with pytest.raises(ConfigError, match="clothoid"):
        Segment.clothoid(10.0, 0.01, 0.01)
    with pytest.raises(ConfigError, match="known tracks: T1, T2, T3"):
        builtin_track("T4")


def test_example_toml_and_resolve() -> None:
    t = load_track_toml(EXAMPLE)
    assert t.name == "s_curve" and t.length == pytest.approx(390.0)
    assert [g.kind for g in t.segments] == [
        "straight",
        "clothoid",
        "arc",
        "clothoid",
        "arc",
        "clothoid",
        "straight",
    ]
    assert t.heading_at(t.length) == pytest.approx(0.0, abs=1e-12)
    assert resolve_track(str(EXAMPLE)) == t
    assert resolve_track("t3") == builtin_track("T3")


GOOD = """
name = "x"
start = [1.0, 2.0, 0.5]
[[segments]]
kind = "straight"
length = 10.0
[[segments]]
kind = "arc"
length = 20.0
curvature = 0.01
"""


@pytest.mark.parametrize(
    "text,field",
    [
        ("name = 'x'\n[[segments]\n", "malformed TOML"),
        ("colour = 'red'\n" + GOOD, "bad.toml: colour: unknown key"),
        (GOOD.replace('name = "x"', ""), "name: missing"),
        (GOOD.replace("length = 10.0", ""), "segments[0].length: missing"),
        (GOOD.replace("length = 10.0", "length = -3.0"), "segments[0].length: must be positive"),
        (GOOD.replace("length = 20.0", "length = 'long'"), "segments[1].length: expected a finite"),
        (GOOD.replace("length = 20.0", "length = true"), "segments[1].length: expected a finite"),
        (GOOD.replace("curvature = 0.01", "radius = 100.0"), "segments[1].radius: unknown key"),
        (GOOD.replace("curvature = 0.01", "curvature = 0.0"), "segments[1].curvature: an arc"),
        (GOOD.replace("curvature = 0.01", "curvature = 0.5"), "segments[1] |curvature|"),
        (GOOD.replace('kind = "arc"', 'kind = "spiral"'), "segments[1].kind: expected one of"),
        (GOOD.replace("start = [1.0, 2.0, 0.5]", "start = [1.0, 2.0]"), "start: expected [x, y"),
        ('name = "x"\n', "segments: missing"),
        ("lane_width = -1.0\n" + GOOD, "bad.toml: lane_width: must be positive"),
    ],
)
def test_toml_errors_name_file_and_field(tmp_path: Path, text: str, field: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_track_toml(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(str(path))
    assert field in msg


def test_toml_good_and_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "good.toml"
    path.write_text(GOOD, encoding="utf-8")
    t = load_track_toml(path)
    assert (t.x0, t.y0, t.yaw0, t.lane_width) == (1.0, 2.0, 0.5, 3.5)
    x, y, yaw = t.pose_at(30.0)
    # 10 m straight then a 20 m arc of radius 100 m turning 0.2 rad.
    px, py = 1.0 + 10 * math.cos(0.5), 2.0 + 10 * math.sin(0.5)
    chord = 200.0 * math.sin(0.1)
    assert math.hypot(x - (px + chord * math.cos(0.6)), y - (py + chord * math.sin(0.6))) < 1e-12
    assert yaw == pytest.approx(0.7)
    with pytest.raises(ConfigError, match="cannot read track file"):
        resolve_track(str(tmp_path / "nope.toml"))
