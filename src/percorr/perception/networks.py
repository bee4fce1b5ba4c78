"""The two perception networks on one small convolutional encoder.

:class:`PerceptionNet` reads a camera image ``(B, H, W, 3) uint8`` and gives

* a **grid detector** (YOLO-style, single class): on the stride-8 grid, per cell, an objectness
  logit and a box (centre offset in the cell, log width, log height); see
  :mod:`percorr.perception.detector` for the encoding, the loss, non-maximum suppression and the
  confidence threshold;
* a **lane network** (LaneNet-style encoder-decoder): per-pixel logits of three classes at half
  the camera resolution -- background, left ego-lane boundary, right ego-lane boundary -- so the
  two boundaries are told apart by the network itself; see :mod:`percorr.perception.lanes`.

Both heads share the encoder (stride 2, 4, 8, 16 stages of 12 to 48 channels) and a top-down
neck that merges the stride-16 context into the stride-8 features. At the default 160 x 80
camera the whole network costs about 15 MMAC per frame and has about 75 k parameters.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Final

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from percorr.errors import ConfigError

__all__ = [
    "DET_CHANNELS",
    "DET_STRIDE",
    "LANE_CLASSES",
    "LANE_STRIDE",
    "FusedPerceptionNet",
    "NetConfig",
    "PerceptionNet",
    "init_weights",
]

DET_STRIDE: Final = 8  # [px] detector grid cell size at the input resolution
LANE_STRIDE: Final = 2  # [px] lane output pixel size at the input resolution
DET_CHANNELS: Final = 5  # objectness, tx, ty, tw, th
LANE_CLASSES: Final = 3  # background, left boundary, right boundary


@dataclass(frozen=True)
class NetConfig:
    """Architecture of :class:`PerceptionNet` (channel widths per stage)."""

    height: int = 80  # [px] input image height (the camera's)
    width: int = 160  # [px] input image width (the camera's)
    c1: int = 12  # channels at stride 2
    c2: int = 16  # channels at stride 4
    c3: int = 32  # channels at stride 8
    c4: int = 48  # channels at stride 16
    lane_c2: int = 16  # lane decoder channels at stride 4
    lane_c1: int = 8  # lane decoder channels at stride 2

    def __post_init__(self) -> None:
        for key in ("height", "width"):
            v = getattr(self, key)
            if not isinstance(v, int) or v < 16 or v % 16:
                raise ConfigError(f"NetConfig.{key} must be a positive multiple of 16, got {v!r}")
        for key in ("c1", "c2", "c3", "c4", "lane_c2", "lane_c1"):
            v = getattr(self, key)
            if not isinstance(v, int) or not 1 <= v <= 512:
                raise ConfigError(f"NetConfig.{key} must be an integer in [1, 512], got {v!r}")

    @property
    def grid(self) -> tuple[int, int]:
        """``(rows, cols)`` of the detector grid."""
        return self.height // DET_STRIDE, self.width // DET_STRIDE

    @property
    def lane_shape(self) -> tuple[int, int]:
        """``(rows, cols)`` of the lane output."""
        return self.height // LANE_STRIDE, self.width // LANE_STRIDE


def _block(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class PerceptionNet(nn.Module):
    """Shared encoder, detection head at stride 8, lane decoder at stride 2.

    ``forward(rgb)`` takes ``(B, H, W, 3) uint8`` (or float in [0, 255]) and returns
    ``(det, lane)``: ``det (B, 5, H/8, W/8)`` raw detector outputs and ``lane (B, 3, H/2, W/2)``
    lane-class logits, both float32. Skip connections are additive (1 x 1 lateral projections,
    as in a feature pyramid), which keeps the decoder cheap.
    """

    def __init__(self, config: NetConfig | None = None) -> None:
        super().__init__()
        cfg = config if config is not None else NetConfig()
        self.config = cfg
        self.enc1 = _block(3, cfg.c1, 2)
        self.enc2 = nn.Sequential(_block(cfg.c1, cfg.c2, 2), _block(cfg.c2, cfg.c2))
        self.enc3 = nn.Sequential(_block(cfg.c2, cfg.c3, 2), _block(cfg.c3, cfg.c3))
        self.enc4 = nn.Sequential(_block(cfg.c3, cfg.c4, 2), _block(cfg.c4, cfg.c4))
        self.lat4 = nn.Conv2d(cfg.c4, cfg.c3, 1)
        self.neck = _block(cfg.c3, cfg.c3)
        self.det_head = nn.Conv2d(cfg.c3, DET_CHANNELS, 1)
        self.red3 = nn.Conv2d(cfg.c3, cfg.lane_c2, 1)
        self.lat2 = nn.Conv2d(cfg.c2, cfg.lane_c2, 1)
        self.dec2 = _block(cfg.lane_c2, cfg.lane_c2)
        self.red2 = nn.Conv2d(cfg.lane_c2, cfg.lane_c1, 1)
        self.lat1 = nn.Conv2d(cfg.c1, cfg.lane_c1, 1)
        self.dec1 = _block(cfg.lane_c1, cfg.lane_c1)
        self.lane_head = nn.Conv2d(cfg.lane_c1, LANE_CLASSES, 1)
        with torch.no_grad():  # start with a low objectness prior (few cells hold the lead)
            bias = self.det_head.bias
            assert bias is not None
            bias.zero_()
            bias[0] = -4.0

    def forward(self, rgb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if rgb.ndim != 4 or rgb.shape[-1] != 3:
            raise ConfigError(f"PerceptionNet expects (B, H, W, 3) images, got {tuple(rgb.shape)}")
        x = rgb.permute(0, 3, 1, 2).float() * (1.0 / 255.0) - 0.5  # NCHW view, channels-last
        return self.forward_features(x)

    def forward_features(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The network on a normalised ``(B, 3, H, W) float32`` image in [-0.5, 0.5]."""
        f1 = self.enc1(x)
        f2 = self.enc2(f1)
        f3 = self.enc3(f2)
        f4 = self.enc4(f3)
        n3 = self.neck(f3 + F.interpolate(self.lat4(f4), size=f3.shape[-2:], mode="nearest"))
        det = self.det_head(n3)
        up2 = F.interpolate(self.red3(n3), size=f2.shape[-2:], mode="bilinear", align_corners=False)
        l2 = self.dec2(self.lat2(f2) + up2)
        up1 = F.interpolate(self.red2(l2), size=f1.shape[-2:], mode="bilinear", align_corners=False)
        l1 = self.dec1(self.lat1(f1) + up1)
        return det, self.lane_head(l1)


class FusedPerceptionNet(nn.Module):
    """An inference copy of a :class:`PerceptionNet`: batch norms folded into the convolutions
    and the input scaling folded into the first one. Same outputs up to float rounding."""

    def __init__(self, net: PerceptionNet) -> None:
        super().__init__()
        src = copy.deepcopy(net).eval()
        self.config = src.config
        for name, mod in list(src.named_modules()):
            if (
                isinstance(mod, nn.Sequential)
                and len(mod) == 3
                and isinstance(mod[0], nn.Conv2d)
                and isinstance(mod[1], nn.BatchNorm2d)
            ):
                conv = fuse_conv_bn_eval(mod[0], mod[1])
                parent = src.get_submodule(name.rsplit(".", 1)[0]) if "." in name else src
                setattr(parent, name.rsplit(".", 1)[-1], nn.Sequential(conv, nn.ReLU(inplace=True)))
        first = src.enc1[0]
        assert isinstance(first, nn.Conv2d)
        with torch.no_grad():
            first.weight.mul_(1.0 / 255.0)  # input in raw units minus 127.5
        self.net = src

    def forward(self, rgb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = rgb.permute(0, 3, 1, 2).float()
        x.sub_(127.5)  # zero padding of the first convolution stays the image mid-grey
        return self.net.forward_features(x)


def init_weights(net: nn.Module, generator: torch.Generator) -> None:
    """Re-initialise every convolution from ``generator`` (Kaiming-uniform weights, zero biases
    except the detector's objectness prior), leaving the global torch RNG untouched."""
    for m in net.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_uniform_(m.weight, a=0.0, nonlinearity="relu", generator=generator)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
    if isinstance(net, PerceptionNet):
        with torch.no_grad():
            bias = net.det_head.bias
            assert bias is not None
            bias[0] = -4.0
