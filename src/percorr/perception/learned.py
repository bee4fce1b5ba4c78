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

import dataclasses
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
import torch

from percorr.errors import ConfigError
from percorr.perception.detector import Detections, DetectorParams, decode_detections
from percorr.perception.geometry import (
    LANE_BOTH,
    GeometryParams,
    LaneFit,
    fit_lanes,
    lane_polylines,
    lead_distance,
)
from percorr.perception.lanes import lane_points
from percorr.perception.networks import LANE_STRIDE, FusedPerceptionNet, PerceptionNet
from percorr.perception.onnx_runtime import OnnxNetworks
from percorr.perception.weights import load_weights
from percorr.sim.camera import CameraConfig, Frame
from percorr.sim.world import World, WorldView
from percorr.types import (
    OBS_DIM,
    Y_D_F,
    Y_D_L,
    Y_THETA,
    BoolArray,
    FloatArray,
    IntArray,
    lead_seen,
)
from percorr.util.threads import one_torch_thread

__all__ = [
    "CONFIDENCE_COLUMNS",
    "LearnedObserver",
    "LearnedPerception",
    "PerceptionResult",
    "confidence_features",
    "image_statistics",
]

# What h knows about itself on each frame, from the image alone (:func:`confidence_features`).
LEAD_MEMORY: Final = 100  # [frames] cap of c_lead_frames: "not seen for this long, or never"
LEAD_CAP: Final = 100.0  # [m] cap of c_lead_last (the contracts' gap cap)
CONFIDENCE_COLUMNS: Final = (
    "c_lane_mass",
    "c_lane_points",
    "c_lane_both",
    "c_lane_residual",
    "c_det_conf",
    "c_img_brightness",
    "c_img_contrast",
    "c_img_edges",
    "c_lead_frames",
    "c_lead_last",
)


@dataclass(frozen=True)
class PerceptionResult:
    """What ``h`` produced for a batch of ``B`` images.

    Attributes:
        y: ``(B, 3) float64`` ``(theta [rad], d_L [m], d_F [m])``, ``d_F = NO_LEAD_DISTANCE``
            when no lead is seen; never NaN.
        detections: the detector's boxes and confidences (pixel coordinates).
        lanes: the lane fit (coefficients, which boundaries were found).
        lane_prob: ``(B, 2, H/2, W/2) float32`` left / right boundary probabilities.
        image: ``(B, 3)`` :func:`image_statistics` of the frames, or ``None`` (not computed:
            :attr:`LearnedObserver.confidence` computes them when asked).
    """

    y: FloatArray
    detections: Detections
    lanes: LaneFit
    lane_prob: np.ndarray
    image: FloatArray | None = None


class LearnedPerception:
    """Networks + geometry for one camera. Build with :meth:`from_weights` or from a network.

    The networks run in ONNX Runtime (:mod:`percorr.perception.onnx_runtime`), so a frame's
    outputs do not depend on the frames beside it. ``threads``: its intra-op threads (the
    outputs are the same for any number; ``None`` means one). One is the robust choice on a
    shared machine: the networks are small, and a thread pool slows down several times over
    when its threads compete with other work for the cores.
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
        self._onnx = OnnxNetworks(self._infer, cfg.height, cfg.width, threads or 1)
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

    @property
    def fused(self) -> FusedPerceptionNet:
        """The inference copy of the network that :meth:`run_networks` runs."""
        return self._infer

    def run_networks(self, rgb: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw network outputs for ``rgb (B, H, W, 3) uint8``: ``det (B, 5, h8, w8)`` and lane
        probabilities ``(B, 2, H/2, W/2)`` of the left and right boundary, each frame's the
        same whatever the batch (ONNX Runtime, :mod:`percorr.perception.onnx_runtime`)."""
        img = np.asarray(rgb)
        if img.ndim != 4 or img.shape[1:] != (self.camera.height, self.camera.width, 3):
            raise ConfigError(
                f"images must be (B, {self.camera.height}, {self.camera.width}, 3), got {img.shape}"
            )
        if img.dtype != np.uint8:
            raise ConfigError(f"images must be uint8, got {img.dtype}")
        det, prob = self._onnx(img)
        return torch.from_numpy(det), torch.from_numpy(prob)

    def perceive(self, rgb: np.ndarray, depth: np.ndarray) -> PerceptionResult:
        """``h`` on a batch: ``rgb (B, H, W, 3) uint8``, ``depth (B, H, W) float32`` [m]."""
        dep = np.asarray(depth)
        if dep.shape != np.shape(rgb)[:3]:
            raise ConfigError(f"depth {dep.shape} does not match the images {np.shape(rgb)[:3]}")
        det, prob_t = self.run_networks(rgb)
        with one_torch_thread():
            return self.decode(det, prob_t, dep)

    def decode(
        self, det: torch.Tensor, prob_t: torch.Tensor, depth: np.ndarray
    ) -> PerceptionResult:
        """``h``'s observation from the network outputs of :meth:`run_networks` and the depth
        images ``(B, H, W) float32`` [m]: detections, lane fit, geometry."""
        cam = self.camera
        dep = np.asarray(depth)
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


def image_statistics(rgb: np.ndarray) -> FloatArray:
    """``(B, 3)`` how much the camera sees, per frame ``rgb (B, H, W, 3) uint8``: the mean
    luminance and its standard deviation (0-255; night and fog lower them), and the mean
    absolute difference of horizontally neighbouring luminance values (fog, rain and darkness
    wash the edges out). Luminance is ``(77 R + 150 G + 29 B) >> 8`` in integers and every sum is
    an exact integer, so a frame's statistics do not depend on the frames beside it."""
    img = np.asarray(rgb)
    if img.ndim != 4 or img.shape[-1] != 3 or img.dtype != np.uint8:
        raise ConfigError(f"images must be (B, H, W, 3) uint8, got {img.shape} {img.dtype}")
    c = img.astype(np.uint16)  # 255 * (77 + 150 + 29) = 65280 fits
    lum = ((77 * c[..., 0] + 150 * c[..., 1] + 29 * c[..., 2]) >> 8).astype(np.int32)
    n = lum.shape[1] * lum.shape[2]
    s1 = lum.sum(axis=(1, 2), dtype=np.int64)
    s2 = (lum * lum).sum(axis=(1, 2), dtype=np.int64)
    edges = np.abs(np.diff(lum, axis=2)).sum(axis=(1, 2), dtype=np.int64)
    mean = s1 / n
    var = np.maximum(s2 / n - mean * mean, 0.0)
    return np.column_stack([mean, np.sqrt(var), edges / (lum.shape[1] * (lum.shape[2] - 1))])


def confidence_features(
    result: PerceptionResult, lead_history: FloatArray | None = None
) -> FloatArray:
    """``(B, 10)`` what h computed about its own frame (:data:`CONFIDENCE_COLUMNS`): the lane
    network's probability mass inside the fit range, ``log(1 + mass)`` summed over both
    boundaries; the number of lane points in that range; 1 where both boundaries were fitted;
    the lane fit's residual [m]; the detector's confidence in the lead (0: none); and the
    frame's :func:`image_statistics` (brightness, contrast, edges); and ``lead_history``
    ``(B, 2)``, what h's own past outputs say of the lead (:attr:`LearnedObserver.confidence`:
    frames since h last reported it, capped at :data:`LEAD_MEMORY`, and the gap it reported
    then, capped at 100 m; ``(LEAD_MEMORY, 100)`` when not given). All come from the images;
    nothing from the true state."""
    lanes = result.lanes
    b = result.y.shape[0]
    image = result.image if result.image is not None else np.zeros((b, 3))
    if lead_history is None:
        lead_history = np.tile([float(LEAD_MEMORY), LEAD_CAP], (b, 1))
    return np.column_stack(
        [
            np.log1p(lanes.mass.sum(axis=1)),
            lanes.n_points.sum(axis=1).astype(np.float64),
            (lanes.status == LANE_BOTH).astype(np.float64),
            lanes.residual,
            result.detections.conf,
            image,
            lead_history,
        ]
    )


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
    _last_rgb: np.ndarray | None = field(default=None, init=False, repr=False)
    # per scene: frames since h last reported a lead, and the gap it reported then
    _lead: FloatArray = field(default_factory=lambda: np.zeros((0, 2)), init=False, repr=False)
    _held: FloatArray = field(default_factory=lambda: np.zeros((0, 2)), init=False)
    _has_lane: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool), init=False)

    def reset(self, batch: int) -> None:
        self._held = np.zeros((batch, 2))
        self._has_lane = np.zeros(batch, dtype=bool)
        self.last_result = None
        self._last_rgb = None
        self._lead = np.tile([float(LEAD_MEMORY), LEAD_CAP], (batch, 1))

    def select(self, rows: IntArray) -> None:
        """Keep the scenes ``rows`` (in that order); the others leave the batch."""
        self._held = self._held[rows]
        self._has_lane = self._has_lane[rows]
        self.last_result = None
        self._last_rgb = None
        self._lead = self._lead[rows]

    def observe(
        self, world: World | WorldView, need_frame: bool
    ) -> tuple[FloatArray, Frame | None]:
        if world.camera != self.perception.camera:
            raise ConfigError(
                "the world's camera differs from the one the perception was built for"
            )
        b = world.batch
        if b < 2 * _OVERLAP_MIN:
            frame = world.render()
            out = self.perception.perceive(frame.rgb, frame.depth)
        else:
            # The network pass of the first half runs in a thread while the second half is
            # rendered (ONNX Runtime and numpy's kernels release the GIL; measured quicker than
            # also decoding one half while the other's pass runs). Each scene's frame and
            # outputs are the same as in one pass: the streams are per scene, the networks'
            # outputs per frame.
            half = b // 2
            first = world.render(np.arange(half))
            pending = _pool().submit(self.perception.run_networks, first.rgb)
            second = world.render(np.arange(half, b))
            det_b, prob_b = self.perception.run_networks(second.rgb)
            det_a, prob_a = pending.result()
            frame = _concat_frames(first, second)
            with one_torch_thread():  # short elementwise work: see one_torch_thread
                out = self.perception.decode(
                    torch.cat([det_a, det_b]), torch.cat([prob_a, prob_b]), frame.depth
                )
        y = self._hold(out)
        self._last_rgb = frame.rgb
        return y, frame if need_frame else None

    def observe_images(self, rgb: np.ndarray, depth: np.ndarray) -> FloatArray:
        """``y (B, 3)`` for one step's camera images ``rgb (B, H, W, 3) uint8`` and ``depth
        (B, H, W) float32`` [m], holding the last lane estimate of a scene whose boundaries are
        both lost (what :meth:`observe` does with the world's rendered frame)."""
        y = self._hold(self.perception.perceive(rgb, depth))
        self._last_rgb = np.asarray(rgb)
        return y

    def _hold(self, out: PerceptionResult) -> FloatArray:
        """``y`` of ``out`` with the last valid lane estimate of scenes whose lanes are lost."""
        y = out.y.copy()
        if self._held.shape[0] != y.shape[0]:
            self.reset(y.shape[0])
        ok = out.lanes.valid
        self._held[ok] = y[ok][:, [Y_THETA, Y_D_L]]
        self._has_lane |= ok
        y[~ok, Y_THETA] = self._held[~ok, 0]
        y[~ok, Y_D_L] = self._held[~ok, 1]
        seen = lead_seen(y)
        self._lead[:, 0] = np.where(seen, 0.0, np.minimum(self._lead[:, 0] + 1.0, LEAD_MEMORY))
        self._lead[seen, 1] = np.minimum(y[seen, Y_D_F], LEAD_CAP)
        self.last_result = out
        return y

    @property
    def confidence(self) -> FloatArray:
        """``(B, 10)`` :func:`confidence_features` of the last step's frames."""
        if self.last_result is None:
            return np.zeros((0, len(CONFIDENCE_COLUMNS)))
        res = self.last_result
        if res.image is None and self._last_rgb is not None:
            res = dataclasses.replace(res, image=image_statistics(self._last_rgb))
            self.last_result = res
        return confidence_features(res, self._lead.copy())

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


_OVERLAP_MIN: Final = 4  # frames per half below which one pass is as quick
_POOL: list[ThreadPoolExecutor] = []


def _pool() -> ThreadPoolExecutor:
    """The one worker thread of the overlapped network pass (made on first use)."""
    if not _POOL:
        _POOL.append(ThreadPoolExecutor(max_workers=1, thread_name_prefix="percorr-h"))
    return _POOL[0]


def _concat_frames(a: Frame, b: Frame) -> Frame:
    return Frame(
        rgb=np.concatenate([a.rgb, b.rgb]),
        depth=np.concatenate([a.depth, b.depth]),
        lead_box=np.concatenate([a.lead_box, b.lead_box]),
        lead_visible=np.concatenate([a.lead_visible, b.lead_visible]),
        lane_mask=np.concatenate([a.lane_mask, b.lane_mask]),
    )
