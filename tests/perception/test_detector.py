"""Grid detector: target encoding, decoding, NMS, IoU."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from percorr.perception.detector import (
    DetectorParams,
    box_iou,
    decode_detections,
    detection_loss,
    detection_targets,
    nms,
)
from percorr.perception.networks import DET_STRIDE, NetConfig

GRID = NetConfig().grid


def _logit(p: np.ndarray | float) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    return np.log(p / (1.0 - p))


def _raw_from_targets(pos: torch.Tensor, tgt: torch.Tensor, conf: float = 0.9) -> torch.Tensor:
    """Raw outputs that decode exactly to the encoded targets at positive cells."""
    b, gh, gw = pos.shape
    raw = np.full((b, 5, gh, gw), -10.0)
    t = tgt.numpy()
    p = pos.numpy()
    raw[:, 0][p] = _logit(conf)
    for k in (0, 1):
        off = np.clip((t[:, k] + 0.5) / 2.0, 1e-9, 1 - 1e-9)
        raw[:, 1 + k] = np.where(p, _logit(off), 0.0)
    raw[:, 3] = np.where(p, t[:, 2], 0.0)
    raw[:, 4] = np.where(p, t[:, 3], 0.0)
    return torch.from_numpy(raw).float()


def test_iou_closed_form() -> None:
    a = np.array([[0.0, 0.0, 10.0, 10.0]])
    b = np.array([[5.0, 0.0, 15.0, 10.0], [20.0, 20.0, 30.0, 30.0], [0.0, 0.0, 10.0, 10.0]])
    np.testing.assert_allclose(box_iou(a, b), [[50.0 / 150.0, 0.0, 1.0]])


def test_targets_positive_cells() -> None:
    boxes = np.array([[60.0, 30.0, 76.0, 42.0], [np.nan] * 4])  # centre (68, 36)
    pos, tgt = detection_targets(boxes, np.array([True, False]), GRID)
    assert pos.shape == (2, *GRID) and not pos[1].any()
    cells = sorted(zip(*np.nonzero(pos[0].numpy()), strict=True))
    # centre cell (4, 8): fractional position (0.5, 0.5) leans right and down
    assert cells == [(4, 8), (4, 9), (5, 8)]
    assert tgt[0, 0, 4, 8] == pytest.approx(68.0 / 8 - 8)
    assert tgt[0, 0, 4, 9] == pytest.approx(68.0 / 8 - 9)
    assert tgt[0, 1, 5, 8] == pytest.approx(36.0 / 8 - 5)
    assert tgt[0, 2, 4, 8] == pytest.approx(np.log(16.0 / DET_STRIDE))
    assert tgt[0, 3, 4, 8] == pytest.approx(np.log(12.0 / DET_STRIDE))


def test_encode_decode_round_trip_and_nms() -> None:
    boxes = np.array([[60.0, 30.0, 76.0, 42.0], [3.0, 20.0, 150.0, 79.0], [0.0] * 4])
    vis = np.array([True, True, False])
    pos, tgt = detection_targets(boxes, vis, GRID)
    dets = decode_detections(_raw_from_targets(pos, tgt), (80, 160))
    np.testing.assert_allclose(dets.box[:2], boxes[:2], atol=1e-3)
    np.testing.assert_allclose(dets.conf[:2], 0.9, atol=1e-6)
    assert dets.found.tolist() == [True, True, False]
    assert np.isnan(dets.box[2]).all() and dets.conf[2] == 0.0
    # the three positive cells give the same box: NMS keeps one
    assert all(len(a) == 1 for a in dets.all_boxes[:2])


def test_threshold_drops_weak_detections() -> None:
    boxes = np.array([[60.0, 30.0, 76.0, 42.0]])
    pos, tgt = detection_targets(boxes, np.array([True]), GRID)
    raw = _raw_from_targets(pos, tgt, conf=0.4)
    assert not decode_detections(raw, (80, 160)).found[0]
    assert decode_detections(raw, (80, 160), DetectorParams(conf_threshold=0.3)).found[0]


def test_nms_greedy() -> None:
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [20, 20, 30, 30], [0, 0, 9, 10]], float)
    scores = np.array([0.8, 0.9, 0.5, 0.7])
    keep = nms(boxes, scores, 0.5)
    assert keep.tolist() == [1, 2]
    assert nms(boxes, scores, 0.95).tolist() == [1, 0, 3, 2]


def test_loss_is_zero_ish_at_the_targets() -> None:
    boxes = np.array([[60.0, 30.0, 76.0, 42.0], [0.0] * 4])
    pos, tgt = detection_targets(boxes, np.array([True, False]), GRID)
    good = _raw_from_targets(pos, tgt, conf=0.999)
    obj, box = detection_loss(good, pos, tgt)
    assert float(box) < 1e-6
    bad = good.clone()
    bad[:, 3:5] += 0.5
    _, box_bad = detection_loss(bad, pos, tgt)
    # smooth L1 with beta 0.1: 0.5 - 0.05 per coordinate, two size coordinates per cell
    assert float(box_bad) == pytest.approx(2 * 0.45, rel=1e-5)
    n_cells = GRID[0] * GRID[1]
    expected = (-3 * np.log(0.999) + (2 * n_cells - 3) * np.log1p(np.exp(-10.0))) / 2
    assert float(obj) == pytest.approx(expected, rel=0.01)  # float32 log1p near 1
