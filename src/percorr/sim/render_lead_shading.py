"""The lead car in the image: its box label, its shaded pixels and its tail-light glow.

A mixin of :class:`~percorr.sim.render.Renderer`. The label is the lead's projected body box
clipped to the image, ``(B, 4)`` [px]. Rays are cast only through the pixels inside a visible
lead's box (:func:`~percorr.sim.render_lead.raycast`); a hit pixel takes the lit colour of its
(face, material) from a per-scene palette (sun, ambient light, the ego headlights), then fog by
its own planar depth [m]. Lit tail lights add separable Gaussian splats: a glow, and on a wet road
a vertical streak below each light.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Final

import numpy as np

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
from percorr.sim.scene import Scene
from percorr.types import BoolArray, Float32Array, FloatArray, IntArray

if TYPE_CHECKING:
    from percorr.sim.camera import CameraConfig

__all__ = ["TAIL_LIT3", "LeadShading"]

_NEAR: Final = 0.05  # [m] corners nearer than this to the camera plane hide the lead

_ALBEDO: Final = np.zeros((5, 3))
_ALBEDO[MAT_BODY] = (0.16, 0.25, 0.48)
_ALBEDO[MAT_TRIM] = (0.045, 0.045, 0.05)
_ALBEDO[MAT_GLASS] = (0.05, 0.055, 0.065)
_ALBEDO[MAT_TAIL] = (0.42, 0.06, 0.05)
_ALBEDO[MAT_PLATE] = (0.80, 0.80, 0.72)
_TAIL_LIT: Final = np.array([1.0, 0.13, 0.09])
TAIL_LIT3: Final = _TAIL_LIT.astype(np.float32)[:, None, None]  # (3, 1, 1), splat colour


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


class LeadShading:
    """The lead-car part of :class:`~percorr.sim.render.Renderer`.

    Uses the renderer's camera ``config``, ``lead_geometry`` and the pixel rays ``_rays3``
    ``(3, H W) float32`` (vehicle frame, planar-depth scaled).
    """

    config: CameraConfig
    lead_geometry: LeadGeometry
    _rays3: Float32Array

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
