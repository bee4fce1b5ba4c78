"""The batched renderer: road, verge, sky and fog row by row, composed with the lead car and
the lens effects into a :class:`~percorr.sim.camera.Frame`.

:meth:`Renderer.render` turns a :class:`~percorr.sim.scene.Scene` of ``B`` scenes into
``(B, H, W, 3) uint8`` RGB, ``(B, H, W) float32`` planar depth [m], the lead's box label
``(B, 4)`` [px] and the ego-lane mask ``(B, H, W) uint8``. This module draws the ground rows
(lane coordinates affine in the column, anti-aliased paint, dashes, headlights, wet reflections)
and the sky (gradient, clouds), both under fog; the lead car comes from
:mod:`percorr.sim.render_lead_shading`, glare, rain, veil and noise from
:mod:`percorr.sim.render_screen`. The road model and the weather mapping are described in
:mod:`percorr.sim.camera`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np

from percorr.errors import ConfigError
from percorr.sim import render_params as rp
from percorr.sim.camera import CameraConfig, Frame
from percorr.sim.render_lead import LeadGeometry
from percorr.sim.render_lead_shading import TAIL_LIT3, LeadShading
from percorr.sim.render_screen import ScreenEffects
from percorr.sim.render_textures import build_textures
from percorr.sim.scene import Scene
from percorr.types import LANE_WIDTH, VEHICLE_LENGTH, Float32Array, FloatArray, UInt8Array

__all__ = ["DASH_PAINT", "DASH_PERIOD", "LINE_WIDTH", "SHOULDER", "SKY_DISTANCE", "Renderer"]

LINE_WIDTH: Final = 0.15  # [m] painted line width
DASH_PAINT: Final = 3.0  # [m] painted part of a centre-line dash period
DASH_PERIOD: Final = 9.0  # [m] paint + gap
SHOULDER: Final = 1.0  # [m] asphalt beyond each edge line
SKY_DISTANCE: Final = 600.0  # [m] distance of the sky seen through fog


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


class Renderer(LeadShading, ScreenEffects):
    """Batched numpy renderer: RGB, depth, the lead's box label and the ego-lane mask.

    Example::

        >>> from percorr.sim.scene import make_scene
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
    def render(
        self, scene: Scene, rng: np.random.Generator | Sequence[np.random.Generator]
    ) -> Frame:
        """Render ``B`` scenes; ``rng`` drives rain and sensor noise (same seed, same frame):
        one generator for the batch, or one per scene (``B`` of them), which makes each scene's
        frame a function of its own generator, whatever the other scenes of the batch.

        Each generator is advanced by the same amount whatever the weather.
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
        if isinstance(rng, np.random.Generator):
            draws = rng.integers(0, 2**31 - 1, size=(b, 10))
        else:
            if len(rng) != b:
                raise ConfigError(f"need one generator per scene ({b}), got {len(rng)}")
            draws = np.stack([g.integers(0, 2**31 - 1, size=10) for g in rng])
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
                rgb[splats.scene[q] - c0, :, ra:rb, ca:cb] += patch[None] * TAIL_LIT3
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
