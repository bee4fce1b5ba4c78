"""Lens and sensor effects on rendered chunks: sun glare, rain on the lens, veil and noise.

A mixin of :class:`~percorr.sim.render.Renderer`, applied to float32 chunks ``(n, 3, H, W)`` in
[0, 1] after the scene is drawn: a bloom around the sun's image position [px], lens droplets
(a blurred, brightened view inside each drop) and rain streaks picked from the texture banks, a
veil that lowers contrast, and sensor noise. Bank entries and offsets come from the per-scene
draws made at the start of :meth:`~percorr.sim.render.Renderer.render`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from percorr.sim import render_params as rp
from percorr.sim.render_textures import BLUR_BLOCK, TextureBank, blur_grid
from percorr.types import Float32Array, FloatArray

if TYPE_CHECKING:
    from percorr.sim.camera import CameraConfig

__all__ = ["ScreenEffects"]


class ScreenEffects:
    """The lens and sensor part of :class:`~percorr.sim.render.Renderer`.

    Uses the renderer's camera ``config``, texture banks ``_tex`` and the pixel-centre column and
    row coordinates ``_u`` ``(W,)`` and ``_v`` ``(H,)`` [px] (float32).
    """

    config: CameraConfig
    _tex: TextureBank
    _u: Float32Array
    _v: Float32Array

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
