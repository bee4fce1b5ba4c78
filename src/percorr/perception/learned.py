"""The learned perception ``h``: camera RGB + depth image -> ``y = (theta, d_L, d_F)``.

:class:`LearnedPerception` runs the networks on a batch of images (one forward pass of the
batch-norm-folded copy, channels-last, under ``torch.inference_mode``), decodes the detector,
reads lane points off the lane network and applies the geometry of
:mod:`percorr.perception.geometry`. It sees only ``rgb`` and ``depth``: no label, no true state
and no synthetic noise enters ``y``.

:class:`LearnedObserver` puts it in the closed loop (the runner's ``Observer`` protocol). It
renders the world's camera, keeps the last detections and fitted lanes for drawing, and holds
the last valid lane estimate of a scene while both boundaries are lost (0, 0 before the first).

Example::

    >>> h = LearnedPerception.from_weights()          # the shipped weights
    >>> out = h.perceive(frame.rgb, frame.depth)      # doctest: +SKIP
    >>> out.y.shape                                   # doctest: +SKIP
    (54, 3)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from percorr.errors import ConfigError
from percorr.perception.detector import Detections, DetectorParams, decode_detections
from percorr.perception.geometry import (
    GeometryParams,
    LaneFit,
    fit_lanes,
    lane_polylines,
    lead_distance,
)
from percorr.perception.lanes import lane_points
from percorr.perception.networks import LANE_STRIDE, FusedPerceptionNet, PerceptionNet
from percorr.perception.weights import load_weights
from percorr.sim.camera import CameraConfig, Frame
from percorr.sim.world import World
from percorr.types import OBS_DIM, Y_D_F, Y_D_L, Y_THETA, BoolArray, FloatArray

__all__ = ["LearnedObserver", "LearnedPerception", "PerceptionResult"]


@dataclass(frozen=True)
class PerceptionResult:
    """What ``h`` produced for a batch of ``B`` images.

    Attributes:
        y: ``(B, 3) float64`` ``(theta [rad], d_L [m], d_F [m])``, ``d_F = NO_LEAD_DISTANCE``
            when no lead is seen; never NaN.
        detections: the detector's boxes and confidences (pixel coordinates).
        lanes: the lane fit (coefficients, which boundaries were found).
        lane_prob: ``(B, 2, H/2, W/2) float32`` left / right boundary probabilities.
    """

    y: FloatArray
    detections: Detections
    lanes: LaneFit
    lane_prob: np.ndarray


class LearnedPerception:
    """Networks + geometry for one camera. Build with :meth:`from_weights` or from a network.

    ``threads``: torch CPU threads for the forward pass (set for the call, then restored);
    ``None`` uses torch's current setting. The default, one thread, is the robust choice: the
    networks are small, and torch's thread pool slows down several times over when its threads
    compete with other work for the cores (measured: 54 frames in 71 ms on one thread against
    383 ms on two, on a busy 2-core machine).
    """

    def __init__(
        self,
        net: PerceptionNet,
        camera: CameraConfig | None = None,
        detector: DetectorParams | None = None,
        geometry: GeometryParams | None = None,
        threads: int | None = 1,
    ) -> None:
        if threads is not None and threads < 1:
            raise ConfigError(f"threads must be >= 1 or None, got {threads}")
        self.threads = threads
        self.camera = camera if camera is not None else CameraConfig()
        cfg = net.config
        if (cfg.height, cfg.width) != (self.camera.height, self.camera.width):
            raise ConfigError(
                f"network input {cfg.width}x{cfg.height} px does not match the camera "
                f"{self.camera.width}x{self.camera.height} px"
            )
        self.net = net.eval()
        self._infer = FusedPerceptionNet(net).to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        self.detector = detector if detector is not None else DetectorParams()
        self.geometry = geometry if geometry is not None else GeometryParams()
        self.meta: dict[str, Any] = {}
        # lane-output rows whose road points can fall inside the fit range (one row of margin)
        v = (np.arange(cfg.lane_shape[0]) + 0.5) * LANE_STRIDE
        x = self.camera.ground_point(np.full_like(v, self.camera.cx), v)[0]
        inside = np.flatnonzero(np.isfinite(x) & (x <= self.geometry.x_max))
        first = max(int(inside[0]) - 1, 0) if inside.size else 0
        self._lane_rows = (first, cfg.lane_shape[0])

    @classmethod
    def from_weights(
        cls,
        path: str | Path | None = None,
        camera: CameraConfig | None = None,
        detector: DetectorParams | None = None,
        geometry: GeometryParams | None = None,
        threads: int | None = 1,
    ) -> LearnedPerception:
        """Load a weights file (default: the shipped one); see :func:`load_weights`."""
        cam = camera if camera is not None else CameraConfig()
        net, meta = load_weights(path, cam)
        out = cls(net, cam, detector, geometry, threads)
        out.meta = meta
        return out

    def run_networks(self, rgb: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw network outputs for ``rgb (B, H, W, 3) uint8``: ``det (B, 5, h8, w8)`` and lane
        probabilities ``(B, 2, H/2, W/2)`` of the left and right boundary."""
        img = np.asarray(rgb)
        if img.ndim != 4 or img.shape[1:] != (self.camera.height, self.camera.width, 3):
            raise ConfigError(
                f"images must be (B, {self.camera.height}, {self.camera.width}, 3), got {img.shape}"
            )
        before = torch.get_num_threads()
        switch = self.threads is not None and self.threads != before
        if switch:
            torch.set_num_threads(int(self.threads))  # type: ignore[arg-type]
        try:
            with torch.inference_mode():
                det, lane = self._infer(torch.from_numpy(np.ascontiguousarray(img)))
                prob = torch.softmax(lane, dim=1)[:, 1:]
        finally:
            if switch:
                torch.set_num_threads(before)
        return det, prob

    def perceive(self, rgb: np.ndarray, depth: np.ndarray) -> PerceptionResult:
        """``h`` on a batch: ``rgb (B, H, W, 3) uint8``, ``depth (B, H, W) float32`` [m]."""
        cam = self.camera
        dep = np.asarray(depth)
        if dep.shape != np.shape(rgb)[:3]:
            raise ConfigError(f"depth {dep.shape} does not match the images {np.shape(rgb)[:3]}")
        det, prob_t = self.run_networks(rgb)
        dets = decode_detections(det, (cam.height, cam.width), self.detector)
        prob = prob_t.numpy()
        lanes = fit_lanes(lane_points(prob, LANE_STRIDE, rows=self._lane_rows), cam, self.geometry)
        d_f = lead_distance(dep, dets.box, dets.found, cam, self.geometry)
        y = np.zeros((dep.shape[0], OBS_DIM))
        y[:, Y_THETA] = lanes.theta
        y[:, Y_D_L] = lanes.d_L
        y[:, Y_D_F] = d_f
        return PerceptionResult(y=y, detections=dets, lanes=lanes, lane_prob=prob)

    def __call__(self, rgb: np.ndarray, depth: np.ndarray) -> FloatArray:
        """``y (B, 3)`` only."""
        return self.perceive(rgb, depth).y


@dataclass
class LearnedObserver:
    """``h`` in the closed loop. Uses only ``frame.rgb`` and ``frame.depth`` of the rendered view.

    After each :meth:`observe`: ``last_boxes (B, 4)`` [px] (NaN where nothing was detected),
    ``last_conf (B,)`` (0 where nothing was detected), ``last_lanes`` (per scene, the fitted
    boundaries as ``(M, 2)`` pixel polylines) and ``last_result`` (everything).
    """

    perception: LearnedPerception
    name: str = "learned"
    last_result: PerceptionResult | None = field(default=None, init=False)
    _held: FloatArray = field(default_factory=lambda: np.zeros((0, 2)), init=False)
    _has_lane: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool), init=False)

    def reset(self, batch: int) -> None:
        self._held = np.zeros((batch, 2))
        self._has_lane = np.zeros(batch, dtype=bool)
        self.last_result = None

    def observe(self, world: World, need_frame: bool) -> tuple[FloatArray, Frame | None]:
        if world.camera != self.perception.camera:
            raise ConfigError(
                "the world's camera differs from the one the perception was built for"
            )
        frame = world.render()
        y = self.observe_images(frame.rgb, frame.depth)
        return y, frame if need_frame else None

    def observe_images(self, rgb: np.ndarray, depth: np.ndarray) -> FloatArray:
        """``y (B, 3)`` for one step's camera images ``rgb (B, H, W, 3) uint8`` and ``depth
        (B, H, W) float32`` [m], holding the last lane estimate of a scene whose boundaries are
        both lost (what :meth:`observe` does with the world's rendered frame)."""
        out = self.perception.perceive(rgb, depth)
        y = out.y.copy()
        if self._held.shape[0] != y.shape[0]:
            self.reset(y.shape[0])
        ok = out.lanes.valid
        self._held[ok] = y[ok][:, [Y_THETA, Y_D_L]]
        self._has_lane |= ok
        y[~ok, Y_THETA] = self._held[~ok, 0]
        y[~ok, Y_D_L] = self._held[~ok, 1]
        self.last_result = out
        return y

    @property
    def last_boxes(self) -> FloatArray:
        """``(B, 4)`` [px] the lead box of each scene at the last step (NaN: none)."""
        if self.last_result is None:
            return np.zeros((0, 4))
        return self.last_result.detections.box.copy()

    @property
    def last_conf(self) -> FloatArray:
        """``(B,)`` detection confidence at the last step (0: none)."""
        if self.last_result is None:
            return np.zeros(0)
        return self.last_result.detections.conf.copy()

    @property
    def last_lanes(self) -> list[list[FloatArray]]:
        """Per scene, the fitted lane boundaries at the last step as ``(M, 2)`` pixel polylines."""
        if self.last_result is None:
            return []
        p = self.perception
        return lane_polylines(self.last_result.lanes, p.camera, p.geometry)
