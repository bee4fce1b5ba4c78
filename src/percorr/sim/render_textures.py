"""Precomputed texture banks for the renderer (private).

Everything stochastic about a frame is cheap at render time because the randomness lives in
banks built once per :class:`~percorr.sim.camera.Renderer` from a fixed seed: a frame only picks
bank entries and offsets with the caller's generator. Sparse effects (rain streaks, lens drops)
are stored as precut image-sized windows listing their non-zero pixels; sensor noise is a dense
bank larger than the image, read through a window (a view, never a copy).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from percorr.types import Float32Array, IntArray

__all__ = ["BLUR_BLOCK", "N_SLANTS", "Sparse", "TextureBank", "blur_grid", "build_textures"]

N_SLANTS = 5  # rain slant classes, 0 .. MAX_SLANT
MAX_SLANT = 0.6  # [rad] slant of rain streaks at full wind
_N_STREAK_VARIANTS = 3
_N_DROP_VARIANTS = 4
_N_NOISE_VARIANTS = 4


@dataclass(frozen=True)
class Sparse:
    """The non-zero texels of one image-sized window of a bank texture, sorted by ``rank``.

    ``index[c]`` is the flat index ``c * H * W + row * W + col`` of a texel in channel ``c`` of a
    ``(3, H, W)`` image, so one 1-D gather/scatter touches all three channels.
    """

    index: IntArray  # (3, P)
    value: Float32Array  # (P,) intensity / opacity in [0, 1]
    rank: Float32Array  # (P,) per-droplet rank in [0, 1), ascending (zeros for streaks)
    cells: IntArray  # (4, P) bilinear neighbours in the BLUR_BLOCK-downsampled image
    weights: Float32Array  # (4, P) their bilinear weights

    @classmethod
    def window(
        cls, value: Float32Array, rank: Float32Array, oy: int, ox: int, height: int, width: int
    ) -> Sparse:
        v = value[oy : oy + height, ox : ox + width]
        rk = rank[oy : oy + height, ox : ox + width]
        r, c = np.nonzero(v > 1e-3)
        order = np.argsort(rk[r, c], kind="stable")
        r, c = r[order], c[order]
        flat = (r * width + c).astype(np.int64)
        index = flat[None, :] + (height * width) * np.arange(3)[:, None]
        cells, weights = _bilinear(r, c, height, width)
        return cls(index, v[r, c].astype(np.float32), rk[r, c], cells, weights)

    def below(self, level: float) -> tuple[IntArray, Float32Array, IntArray, Float32Array]:
        """Indices ``(3, n)``, values ``(n,)``, cells ``(4, n)`` and weights ``(4, n)`` of the
        texels with rank below ``level`` (views)."""
        n = int(np.searchsorted(self.rank, level))
        return self.index[:, :n], self.value[:n], self.cells[:, :n], self.weights[:, :n]


BLUR_BLOCK = 8  # [px] block size of the downsampled image seen through lens drops


def blur_grid(height: int, width: int) -> tuple[int, int]:
    """Rows and columns of the ``BLUR_BLOCK``-downsampled image."""
    return max(height // BLUR_BLOCK, 1), max(width // BLUR_BLOCK, 1)


def _bilinear(
    rows: IntArray, cols: IntArray, height: int, width: int
) -> tuple[IntArray, Float32Array]:
    hb, wb = blur_grid(height, width)
    fy = np.clip((rows + 0.5) / BLUR_BLOCK - 0.5, 0.0, hb - 1.0)
    fx = np.clip((cols + 0.5) / BLUR_BLOCK - 0.5, 0.0, wb - 1.0)
    y0 = np.minimum(np.floor(fy).astype(np.int64), max(hb - 2, 0))
    x0 = np.minimum(np.floor(fx).astype(np.int64), max(wb - 2, 0))
    wy, wx = np.clip(fy - y0, 0.0, 1.0), np.clip(fx - x0, 0.0, 1.0)
    y1, x1 = np.minimum(y0 + 1, hb - 1), np.minimum(x0 + 1, wb - 1)
    cells = np.stack([y0 * wb + x0, y0 * wb + x1, y1 * wb + x0, y1 * wb + x1])
    weights = np.stack([(1 - wy) * (1 - wx), (1 - wy) * wx, wy * (1 - wx), wy * wx])
    return cells, weights.astype(np.float32)


@dataclass(frozen=True)
class TextureBank:
    """Texture banks for an ``H x W`` image.

    * ``streaks[slant]``: windows of rain streak intensity in [0, 1].
    * ``drops``: windows of lens droplet opacity in [0, 1] with a per-droplet uniform rank; a
      frame shows the drops whose rank is below its rain level.
    * ``noise``: ``(n, 3, H + margin_v, W + margin_u) float32`` standard normal sensor noise, read
      through a window at offsets up to the margins.
    * ``clouds``: ``(H, W) float32`` smooth cloud field, uniformly distributed in [0, 1].
    """

    margin_v: int
    margin_u: int
    streaks: tuple[tuple[Sparse, ...], ...]
    drops: tuple[Sparse, ...]
    noise: Float32Array
    clouds: Float32Array


def _streaks(rng: np.random.Generator, hb: int, wb: int, scale: float) -> Float32Array:
    out = np.zeros((N_SLANTS, _N_STREAK_VARIANTS, hb, wb), dtype=np.float32)
    n = int(0.012 * hb * wb)
    for k in range(N_SLANTS):
        slope = np.tan(MAX_SLANT * k / (N_SLANTS - 1))
        for m in range(_N_STREAK_VARIANTS):
            r0 = rng.integers(-8, hb, size=n)
            c0 = rng.uniform(-8.0, wb, size=n)
            length = np.maximum(2, np.round(rng.uniform(3.0, 9.0, size=n) * scale)).astype(int)
            amp = rng.uniform(0.35, 1.0, size=n)
            steps = np.arange(int(length.max()))
            rr = r0[:, None] + steps[None, :]
            cc = c0[:, None] + slope * steps[None, :]
            # Fade along the streak (bright head, faint tail) and split across two columns.
            fade = (1.0 - steps[None, :] / length[:, None]) * amp[:, None]
            valid = steps[None, :] < length[:, None]
            c_lo = np.floor(cc).astype(int)
            frac = cc - c_lo
            img = out[k, m]
            for col, wgt in ((c_lo, 1.0 - frac), (c_lo + 1, frac)):
                ok = valid & (rr >= 0) & (rr < hb) & (col >= 0) & (col < wb)
                np.add.at(img, (rr[ok], col[ok]), (fade * wgt)[ok].astype(np.float32))
            np.clip(img, 0.0, 1.0, out=img)
    return out


def _drops(
    rng: np.random.Generator, hb: int, wb: int, scale: float
) -> tuple[Float32Array, Float32Array]:
    alpha = np.zeros((_N_DROP_VARIANTS, hb, wb), dtype=np.float32)
    rank = np.ones((_N_DROP_VARIANTS, hb, wb), dtype=np.float32)
    yy, xx = np.mgrid[0:hb, 0:wb].astype(np.float64)
    n = max(4, int(0.003 * hb * wb))
    for m in range(_N_DROP_VARIANTS):
        cy = rng.uniform(0, hb, size=n)
        cx = rng.uniform(0, wb, size=n)
        rad = rng.uniform(1.2, 4.5, size=n) * scale
        rk = rng.uniform(0.0, 1.0, size=n)
        squash = rng.uniform(0.75, 1.0, size=n)  # drops are slightly taller than wide
        for y0, x0, r, q, rnk in zip(cy, cx, rad, squash, rk, strict=True):
            y_lo, y_hi = max(0, int(y0 - r - 2)), min(hb, int(y0 + r + 3))
            x_lo, x_hi = max(0, int(x0 - r - 2)), min(wb, int(x0 + r + 3))
            if y_lo >= y_hi or x_lo >= x_hi:
                continue
            dy = (yy[y_lo:y_hi, x_lo:x_hi] + 0.5 - y0) * q
            dx = xx[y_lo:y_hi, x_lo:x_hi] + 0.5 - x0
            a = np.clip((r - np.hypot(dx, dy)) / 0.9, 0.0, 1.0) * 0.9
            sub_a = alpha[m, y_lo:y_hi, x_lo:x_hi]
            sub_r = rank[m, y_lo:y_hi, x_lo:x_hi]
            take = a > sub_a
            sub_a[take] = a[take]
            sub_r[take] = rnk
    return alpha, rank


def _clouds(rng: np.random.Generator, h: int, w: int) -> Float32Array:
    field = np.zeros((h, w), dtype=np.float64)
    for sigma, weight in ((w / 6.0, 1.0), (w / 14.0, 0.55), (w / 30.0, 0.3)):
        white = rng.standard_normal((h, w))
        # Clouds are stretched horizontally (flattened by perspective).
        smooth = ndimage.gaussian_filter(white, sigma=(sigma * 0.35, sigma), mode="wrap")
        field += weight * smooth / (smooth.std() + 1e-12)
    ranks = np.argsort(np.argsort(field, axis=None)).reshape(h, w)
    return ((ranks + 0.5) / ranks.size).astype(np.float32)


def build_textures(height: int, width: int, seed: int, windows: int = 12) -> TextureBank:
    """Build all banks for an image of ``height x width`` pixels from an integer seed; each bank
    texture contributes ``windows`` image-sized windows at random offsets."""
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, height, width])))
    mv, mu = max(8, height // 2), max(8, width // 2)
    hb, wb = height + mv, width + mu
    scale = height / 80.0
    streaks = _streaks(rng, hb, wb, scale)
    drop_alpha, drop_rank = _drops(rng, hb, wb, scale)
    noise = rng.standard_normal((_N_NOISE_VARIANTS, 3, hb, wb)).astype(np.float32)
    clouds = _clouds(rng, height, width)
    zeros = np.zeros((hb, wb), dtype=np.float32)

    def cut(value: Float32Array, rank: Float32Array) -> list[Sparse]:
        oy = rng.integers(0, mv + 1, size=windows)
        ox = rng.integers(0, mu + 1, size=windows)
        return [
            Sparse.window(value, rank, int(y), int(x), height, width)
            for y, x in zip(oy, ox, strict=True)
        ]

    return TextureBank(
        margin_v=mv,
        margin_u=mu,
        streaks=tuple(
            tuple(sp for tex in per_slant for sp in cut(tex, zeros)) for per_slant in streaks
        ),
        drops=tuple(sp for a, r in zip(drop_alpha, drop_rank, strict=True) for sp in cut(a, r)),
        noise=noise,
        clouds=clouds,
    )
