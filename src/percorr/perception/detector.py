"""Single-class grid detector: box encoding, training loss, decoding and non-maximum suppression.

Encoding (YOLOv5-style, on the stride-``s`` grid of :data:`~percorr.perception.networks.DET_STRIDE`
pixels). For a box with centre ``(cu, cv)`` and size ``(bw, bh)`` [px], the cell ``(i, j)``
predicts

* ``conf = sigmoid(o0)``: the probability that the cell holds the lead's box centre;
* centre ``cu = s * (j + 2 sigmoid(o1) - 0.5)``, ``cv = s * (i + 2 sigmoid(o2) - 0.5)``, so a
  cell can place a centre up to half a cell beyond its borders;
* size ``bw = s * exp(o3)``, ``bh = s * exp(o4)``.

A labelled box is assigned to the cell holding its centre and to the horizontal and vertical
neighbours on the side the centre leans to (three positive cells, as in YOLOv5), so a small
shift of the car does not flip the responsible cell. Detections are the cells whose confidence
reaches the threshold, boxes decoded, then greedy non-maximum suppression; the lead is the most
confident surviving box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from percorr.errors import ConfigError
from percorr.perception.networks import DET_STRIDE
from percorr.types import BoolArray, FloatArray

__all__ = [
    "Detections",
    "DetectorParams",
    "box_iou",
    "decode_detections",
    "detection_loss",
    "detection_targets",
    "nms",
]

_MAX_LOG_SIZE = 6.0  # exp(6) * 8 px = 3.2k px: clamp of the log-size outputs


@dataclass(frozen=True)
class DetectorParams:
    """Post-processing of the detector outputs."""

    conf_threshold: float = 0.5  # [-] minimum confidence of a detection
    nms_iou: float = 0.45  # [-] boxes overlapping a more confident one by more are dropped
    max_candidates: int = 20  # [-] most confident cells kept per image before NMS

    def __post_init__(self) -> None:
        if not 0.0 < self.conf_threshold < 1.0:
            raise ConfigError(f"conf_threshold must be in (0, 1), got {self.conf_threshold}")
        if not 0.0 < self.nms_iou <= 1.0:
            raise ConfigError(f"nms_iou must be in (0, 1], got {self.nms_iou}")
        if self.max_candidates < 1:
            raise ConfigError(f"max_candidates must be >= 1, got {self.max_candidates}")


@dataclass(frozen=True)
class Detections:
    """Detector result for a batch.

    Attributes:
        box: ``(B, 4) float64`` [px] ``u_min, v_min, u_max, v_max`` of the lead (the most
            confident box after NMS), NaN where nothing was detected.
        conf: ``(B,) float64`` its confidence, 0 where nothing was detected.
        found: ``(B,) bool``.
        all_boxes: per image, ``(K, 5) float64`` every box kept by NMS with its confidence.
    """

    box: FloatArray
    conf: FloatArray
    found: BoolArray
    all_boxes: list[FloatArray]


def detection_targets(
    boxes: FloatArray, visible: BoolArray, grid: tuple[int, int], stride: int = DET_STRIDE
) -> tuple[torch.Tensor, torch.Tensor]:
    """Training targets for labelled boxes.

    Args:
        boxes: ``(B, 4)`` [px] ``u_min, v_min, u_max, v_max`` (ignored where not visible).
        visible: ``(B,) bool``.
        grid: ``(rows, cols)`` of the detector grid.

    Returns:
        ``(positive, target)``: ``(B, rows, cols) bool`` positive cells and
        ``(B, 4, rows, cols) float32`` box targets ``(cu/s - j, cv/s - i, log(bw/s), log(bh/s))``
        (meaningful only at positive cells).
    """
    gh, gw = grid
    b = boxes.shape[0]
    pos = np.zeros((b, gh, gw), dtype=bool)
    tgt = np.zeros((b, 4, gh, gw), dtype=np.float32)
    idx = np.flatnonzero(visible)
    if idx.size:
        bx = np.asarray(boxes[idx], dtype=np.float64)
        cu = 0.5 * (bx[:, 0] + bx[:, 2]) / stride
        cv = 0.5 * (bx[:, 1] + bx[:, 3]) / stride
        lw = np.log(np.maximum(bx[:, 2] - bx[:, 0], 1.0) / stride)
        lh = np.log(np.maximum(bx[:, 3] - bx[:, 1], 1.0) / stride)
        j0 = np.clip(np.floor(cu).astype(np.int64), 0, gw - 1)
        i0 = np.clip(np.floor(cv).astype(np.int64), 0, gh - 1)
        fu, fv = cu - j0, cv - i0
        dj = np.where(fu < 0.5, -1, 1)
        di = np.where(fv < 0.5, -1, 1)
        for ii, jj in ((i0, j0), (i0, j0 + dj), (i0 + di, j0)):
            ok = (ii >= 0) & (ii < gh) & (jj >= 0) & (jj < gw)
            r, ci, cj = idx[ok], ii[ok], jj[ok]
            pos[r, ci, cj] = True
            tgt[r, 0, ci, cj] = cu[ok] - cj
            tgt[r, 1, ci, cj] = cv[ok] - ci
            tgt[r, 2, ci, cj] = lw[ok]
            tgt[r, 3, ci, cj] = lh[ok]
    return torch.from_numpy(pos), torch.from_numpy(tgt)


def _decode_raw(det: torch.Tensor, stride: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Raw outputs ``(B, 5, gh, gw)`` -> confidences ``(B, gh, gw)``, boxes ``(B, 4, gh, gw)``
    in pixels (u_min, v_min, u_max, v_max)."""
    _, _, gh, gw = det.shape
    jj = torch.arange(gw, dtype=det.dtype, device=det.device)[None, None, :]
    ii = torch.arange(gh, dtype=det.dtype, device=det.device)[None, :, None]
    conf = torch.sigmoid(det[:, 0])
    cu = (jj + 2.0 * torch.sigmoid(det[:, 1]) - 0.5) * stride
    cv = (ii + 2.0 * torch.sigmoid(det[:, 2]) - 0.5) * stride
    bw = torch.exp(det[:, 3].clamp(-_MAX_LOG_SIZE, _MAX_LOG_SIZE)) * stride
    bh = torch.exp(det[:, 4].clamp(-_MAX_LOG_SIZE, _MAX_LOG_SIZE)) * stride
    box = torch.stack([cu - 0.5 * bw, cv - 0.5 * bh, cu + 0.5 * bw, cv + 0.5 * bh], dim=1)
    return conf, box


def detection_loss(
    det: torch.Tensor, positive: torch.Tensor, target: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(objectness_loss, box_loss)`` for raw outputs ``(B, 5, gh, gw)``.

    Objectness: binary cross-entropy over all cells, summed and divided by the batch size (one
    lead per image at most, so the positives are not drowned by the background). Box: smooth L1
    on the four encoded box numbers at the positive cells, mean over positives.
    """
    obj = F.binary_cross_entropy_with_logits(det[:, 0], positive.float(), reduction="sum")
    obj = obj / det.shape[0]
    if bool(positive.any()):
        off = 2.0 * torch.sigmoid(det[:, 1:3]) - 0.5
        pred = torch.cat([off, det[:, 3:5]], dim=1)  # (B, 4, gh, gw)
        m = positive[:, None].expand_as(pred)
        box = F.smooth_l1_loss(pred[m], target[m], beta=0.1, reduction="sum")
        box = box / positive.sum()
    else:
        box = det.sum() * 0.0
    return obj, box


def box_iou(a: FloatArray, b: FloatArray) -> FloatArray:
    """Intersection over union of boxes ``a (N, 4)`` and ``b (M, 4)`` -> ``(N, M)``."""
    a = np.asarray(a, dtype=np.float64)[:, None, :]
    b = np.asarray(b, dtype=np.float64)[None, :, :]
    iw = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0.0, None)
    ih = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0.0, None)
    inter = iw * ih
    area_a = (a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1])
    area_b = (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])
    union = area_a + area_b - inter
    return np.asarray(np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0))


def nms(boxes: FloatArray, scores: FloatArray, iou_threshold: float) -> np.ndarray:
    """Greedy non-maximum suppression; indices of the kept boxes, most confident first.

    ``boxes (N, 4)``, ``scores (N,)``. A box is dropped when it overlaps an already kept box by
    an IoU above ``iou_threshold``.
    """
    order = np.argsort(-np.asarray(scores), kind="stable")
    keep: list[int] = []
    iou = box_iou(boxes, boxes)
    suppressed = np.zeros(len(order), dtype=bool)
    for k in order:
        if suppressed[k]:
            continue
        keep.append(int(k))
        suppressed |= iou[k] > iou_threshold
    return np.asarray(keep, dtype=np.int64)


def decode_detections(
    det: torch.Tensor,
    image_size: tuple[int, int],
    params: DetectorParams | None = None,
    stride: int = DET_STRIDE,
) -> Detections:
    """Raw detector outputs ``(B, 5, gh, gw)`` -> :class:`Detections`.

    Boxes are clipped to the image ``(height, width)``.
    """
    p = params if params is not None else DetectorParams()
    h, w = image_size
    conf_t, box_t = _decode_raw(det.float(), stride)
    b = conf_t.shape[0]
    conf = conf_t.reshape(b, -1).cpu().numpy().astype(np.float64)
    boxes = box_t.reshape(b, 4, -1).permute(0, 2, 1).cpu().numpy().astype(np.float64)
    boxes[..., 0::2] = np.clip(boxes[..., 0::2], 0.0, w)
    boxes[..., 1::2] = np.clip(boxes[..., 1::2], 0.0, h)
    k = min(p.max_candidates, conf.shape[1])
    top = np.argsort(-conf, axis=1, kind="stable")[:, :k]
    out_box = np.full((b, 4), np.nan)
    out_conf = np.zeros(b)
    all_boxes: list[FloatArray] = []
    for r in range(b):
        cand = top[r][conf[r, top[r]] >= p.conf_threshold]
        if cand.size == 0:
            all_boxes.append(np.zeros((0, 5)))
            continue
        bx, sc = boxes[r, cand], conf[r, cand]
        kept = nms(bx, sc, p.nms_iou)
        all_boxes.append(np.concatenate([bx[kept], sc[kept, None]], axis=1))
        out_box[r] = bx[kept[0]]
        out_conf[r] = sc[kept[0]]
    return Detections(box=out_box, conf=out_conf, found=out_conf > 0.0, all_boxes=all_boxes)
