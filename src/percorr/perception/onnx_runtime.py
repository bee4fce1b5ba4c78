"""h's networks run by ONNX Runtime: outputs that are the same to the last bit whatever the batch.

Torch's convolution kernels choose their algorithm by batch size, so a frame's outputs change in
their last bits with the frames beside it, and the closed loop amplifies such bits into other
outcomes. The fused inference network (:class:`~percorr.perception.networks.FusedPerceptionNet`,
with the lane softmax) exported to ONNX (opset 17) and run by ONNX Runtime's CPU kernels gives
every frame the same outputs alone, in any batch, at any position and on any number of threads;
it is also faster on one thread (measured by ``percorr bench --only numerics``). Torch stays for
training. The export is done in memory when a perception is built, once per process for the
same weights (about a second).
"""

from __future__ import annotations

import hashlib
import io
import warnings
from typing import Final

import numpy as np
import onnxruntime as ort
import torch
from torch import nn

from percorr.perception.networks import FusedPerceptionNet

__all__ = ["OPSET", "OnnxNetworks", "export_onnx"]

OPSET: Final = 17
_CACHE: dict[str, bytes] = {}


class _WithLaneProbability(nn.Module):
    """The fused network with the lane head's softmax: ``det`` and the two boundaries'
    probabilities, as :meth:`LearnedPerception.run_networks` returns them."""

    def __init__(self, fused: FusedPerceptionNet) -> None:
        super().__init__()
        self.fused = fused

    def forward(self, rgb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        det, lane = self.fused(rgb)
        return det, torch.softmax(lane, dim=1)[:, 1:]


def _weights_key(fused: FusedPerceptionNet, height: int, width: int) -> str:
    h = hashlib.sha256(f"{height}x{width}".encode())
    for name, t in sorted(fused.state_dict().items()):
        h.update(name.encode())
        h.update(t.detach().contiguous().numpy().tobytes())
    return h.hexdigest()


def export_onnx(fused: FusedPerceptionNet, height: int, width: int) -> bytes:
    """The ONNX model of ``fused`` (with the lane softmax) for ``(B, height, width, 3) uint8``
    frames, batch size free; cached per process by the weights."""
    key = _weights_key(fused, height, width)
    if key not in _CACHE:
        buf = io.BytesIO()
        example = torch.zeros((2, height, width, 3), dtype=torch.uint8)
        with warnings.catch_warnings():  # the exporter's notes on its own future
            warnings.simplefilter("ignore")
            torch.onnx.export(
                _WithLaneProbability(fused).eval(),
                (example,),
                buf,  # type: ignore[arg-type]  # a file object is accepted too
                opset_version=OPSET,
                input_names=["rgb"],
                output_names=["det", "lane_prob"],
                dynamic_axes={"rgb": {0: "b"}, "det": {0: "b"}, "lane_prob": {0: "b"}},
                dynamo=False,
            )
        _CACHE[key] = buf.getvalue()
    return _CACHE[key]


class OnnxNetworks:
    """An ONNX Runtime session of the exported networks (``threads`` intra-op threads)."""

    def __init__(self, fused: FusedPerceptionNet, height: int, width: int, threads: int = 1):
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.log_severity_level = 3
        self.session = ort.InferenceSession(
            export_onnx(fused, height, width), opts, providers=["CPUExecutionProvider"]
        )

    def __call__(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``rgb (B, H, W, 3) uint8`` -> ``det (B, 5, H/8, W/8)`` and lane probabilities
        ``(B, 2, H/2, W/2)``, float32."""
        det, prob = self.session.run(None, {"rgb": np.ascontiguousarray(rgb)})
        return np.asarray(det), np.asarray(prob)
