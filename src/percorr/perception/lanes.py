"""Lane network targets and loss, and lane-boundary points read off its output.

The lane network classifies every output pixel as background (0), left ego-lane boundary (1) or
right ego-lane boundary (2). Training targets come from the renderer's ``lane_mask`` reduced to
the output resolution; the loss is a class-weighted cross-entropy (lane pixels are rare, so they
weigh more, as in LaneNet's bounded inverse class weighting).

From class probabilities to points: in every image row and for each boundary class, the
window of ``2 * window + 1`` columns holding the most probability is found and the
probability-weighted centroid of its columns gives the boundary's sub-pixel column. Rows whose
windowed probability mass is too small carry no point. The result is a set of
``(u, v, weight)`` image points per boundary, which :mod:`percorr.perception.geometry` maps onto
the road.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from percorr.errors import ConfigError
from percorr.types import FloatArray, UInt8Array

__all__ = ["LANE_CLASS_WEIGHTS", "LanePoints", "lane_loss", "lane_points", "lane_targets"]

LANE_CLASS_WEIGHTS = (1.0, 5.0, 5.0)  # background, left, right


def lane_targets(mask: UInt8Array, stride: int) -> UInt8Array:
    """Reduce a full-resolution ``lane_mask (B, H, W) uint8`` to ``(B, H/s, W/s) uint8``.

    A ``s x s`` block is a boundary pixel when it holds any boundary pixel; when it holds both
    boundaries the one with more pixels wins (ties go to the left).
    """
    m = np.asarray(mask)
    b, h, w = m.shape
    if h % stride or w % stride:
        raise ConfigError(f"mask size {h}x{w} is not a multiple of the stride {stride}")
    blocks = m.reshape(b, h // stride, stride, w // stride, stride)
    n1 = (blocks == 1).sum(axis=(2, 4))
    n2 = (blocks == 2).sum(axis=(2, 4))
    out = np.where(n1 + n2 == 0, 0, np.where(n1 >= n2, 1, 2))
    return out.astype(np.uint8)


def lane_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Class-weighted cross-entropy of ``logits (B, 3, h, w)`` against ``target (B, h, w)``."""
    weight = torch.tensor(LANE_CLASS_WEIGHTS, dtype=logits.dtype, device=logits.device)
    return F.cross_entropy(logits, target.long(), weight=weight)


@dataclass(frozen=True)
class LanePoints:
    """Boundary points in full-resolution pixel coordinates.

    Attributes:
        u: ``(B, 2, R) float64`` [px] column of the left (index 0) and right (index 1) boundary
            in each of ``R`` rows (NaN where the row has no point).
        v: ``(R,) float64`` [px] row coordinate of each row (pixel centres).
        weight: ``(B, 2, R) float64`` windowed probability mass, 0 where there is no point.
    """

    u: FloatArray
    v: FloatArray
    weight: FloatArray


def lane_points(
    prob: np.ndarray,
    stride: int,
    window: int = 3,
    min_mass: float = 0.5,
    min_prob: float = 0.2,
    rows: tuple[int, int] | None = None,
) -> LanePoints:
    """Row-wise boundary points from class probabilities.

    Args:
        prob: ``(B, 2, R, C)`` probabilities of the left and right boundary classes at an output
            resolution of ``stride`` input pixels per output pixel (a one-hot mask of the
            full-resolution labels with ``stride=1`` works too).
        stride: input pixels per output pixel.
        window: half-width [output px] of the window placed on each row's strongest response
            (wider than half a line's width, narrower than the gap between the boundaries).
        min_mass: smallest windowed probability mass that makes a point.
        min_prob: probabilities below this count as zero (removes diffuse background mass).
        rows: optional ``(first, stop)`` output rows to read (the others carry no point).

    Returns:
        :class:`LanePoints` with the rows read (all ``R`` by default).
    """
    if np.ndim(prob) != 4 or np.shape(prob)[1] != 2:
        raise ConfigError(f"lane probabilities must be (B, 2, R, C), got {np.shape(prob)}")
    r0, r1 = (0, np.shape(prob)[2]) if rows is None else rows
    p = np.asarray(prob[:, :, r0:r1])
    if not np.issubdtype(p.dtype, np.floating):
        p = p.astype(np.float32)
    b, _, r, c = p.shape
    q = np.where(p >= min_prob, p, 0.0)
    cols = np.arange(c, dtype=q.dtype)
    zero = np.zeros((b, 2, r, 1), dtype=q.dtype)
    cs = np.concatenate([zero, np.cumsum(q, axis=3)], axis=3)
    csu = np.concatenate([zero, np.cumsum(q * cols, axis=3)], axis=3)
    # the window position holding the most mass (a flat run is then covered whole)
    starts = np.clip(np.arange(c) - window, 0, c)
    ends = np.clip(np.arange(c) + window + 1, 0, c)
    peak = np.argmax(cs[..., ends] - cs[..., starts], axis=3)  # (B, 2, R)
    lo = np.clip(peak - window, 0, c)[..., None]
    hi = np.clip(peak + window + 1, 0, c)[..., None]
    mass = (np.take_along_axis(cs, hi, 3) - np.take_along_axis(cs, lo, 3))[..., 0]
    mom = (np.take_along_axis(csu, hi, 3) - np.take_along_axis(csu, lo, 3))[..., 0]
    ok = mass >= min_mass
    with np.errstate(invalid="ignore", divide="ignore"):
        col = np.where(ok, mom / np.where(ok, mass, 1.0), np.nan)
    u = (col.astype(np.float64) + 0.5) * stride
    v = (np.arange(r0, r0 + r, dtype=np.float64) + 0.5) * stride
    return LanePoints(u=u, v=v, weight=np.where(ok, mass, 0.0).astype(np.float64))
