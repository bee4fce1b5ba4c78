"""Lane network targets, loss and row-wise boundary points."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from percorr.perception.lanes import LANE_CLASS_WEIGHTS, lane_loss, lane_points, lane_targets


def test_targets_reduce_blocks() -> None:
    m = np.zeros((1, 4, 4), dtype=np.uint8)
    m[0, 0, 0] = 1  # block (0, 0): one left pixel
    m[0, 0, 2:4] = 2  # block (0, 1): right wins 2 : 1
    m[0, 1, 3] = 1
    m[0, 2, 0] = 1  # block (1, 0): tie goes left
    m[0, 3, 1] = 2
    out = lane_targets(m, 2)
    assert out.tolist() == [[[1, 2], [1, 0]]]


def test_points_are_probability_centroids() -> None:
    prob = np.zeros((1, 2, 3, 40))
    prob[0, 0, 0, 10:13] = [0.5, 1.0, 0.5]  # centroid column 11
    prob[0, 0, 0, 30] = 0.9  # a stray response outside the window is ignored
    prob[0, 1, 1, 20:22] = [0.6, 0.6]  # centroid 20.5
    prob[0, 1, 2, 5] = 0.1  # below min_prob: no point
    pts = lane_points(prob, stride=2, window=3)
    assert pts.u[0, 0, 0] == pytest.approx((11 + 0.5) * 2)
    assert pts.weight[0, 0, 0] == pytest.approx(2.0)
    assert pts.u[0, 1, 1] == pytest.approx((20.5 + 0.5) * 2)
    assert np.isnan(pts.u[0, 1, 2]) and pts.weight[0, 1, 2] == 0.0
    assert np.isnan(pts.u[0, 0, 1])
    np.testing.assert_allclose(pts.v, [1.0, 3.0, 5.0])


def test_flat_run_is_covered_whole() -> None:
    prob = np.zeros((1, 2, 1, 30))
    prob[0, 0, 0, 4:11] = 1.0  # seven pixels: window 3 covers them exactly
    pts = lane_points(prob, stride=1, window=3)
    assert pts.u[0, 0, 0] == pytest.approx(7.5)


def test_loss_weights_lane_pixels() -> None:
    logits = torch.zeros((1, 3, 1, 2))
    target = torch.tensor([[[0, 1]]])
    # uniform logits: each pixel costs log 3; weighted mean = log 3
    assert float(lane_loss(logits, target)) == pytest.approx(np.log(3.0), rel=1e-6)
    logits[0, 1, 0, 1] = 5.0  # the lane pixel now right, background still uniform
    w0, w1 = LANE_CLASS_WEIGHTS[0], LANE_CLASS_WEIGHTS[1]
    lane_term = -np.log(np.exp(5.0) / (np.exp(5.0) + 2.0))
    expected = (w0 * np.log(3.0) + w1 * lane_term) / (w0 + w1)
    assert float(lane_loss(logits, target)) == pytest.approx(expected, rel=1e-5)
