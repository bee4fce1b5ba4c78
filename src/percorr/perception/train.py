"""Training the perception networks from scratch on rendered images, seeded.

One run: render a training set and a validation set (:mod:`percorr.perception.data`, training
presets TR01-TR20 only), then train :class:`~percorr.perception.networks.PerceptionNet` with
AdamW and a cosine learning-rate schedule on the sum of the detector's objectness and box losses
and the lane network's weighted cross-entropy. Weights initialisation, data order and data come
from the seed alone; the global torch RNG is not used.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch

from percorr.errors import ConfigError
from percorr.perception.data import DataConfig, PerceptionDataset, generate_dataset
from percorr.perception.detector import detection_loss, detection_targets
from percorr.perception.lanes import lane_loss, lane_targets
from percorr.perception.networks import LANE_STRIDE, NetConfig, PerceptionNet, init_weights
from percorr.rng import child_seed
from percorr.sim.camera import CameraConfig

__all__ = ["TrainConfig", "TrainResult", "train_on_dataset", "train_perception"]


@dataclass(frozen=True)
class TrainConfig:
    """Training run settings (defaults: the shipped weights)."""

    n_train: int = 16000  # [-] training frames
    n_val: int = 1024  # [-] validation frames
    epochs: int = 12  # [-]
    batch_size: int = 32  # [-]
    lr: float = 3e-3  # [-] peak learning rate (AdamW)
    weight_decay: float = 1e-4  # [-]
    warmup_steps: int = 100  # [-] linear warm-up before the cosine decay
    box_weight: float = 5.0  # [-] weight of the box loss
    lane_weight: float = 2.0  # [-] weight of the lane loss
    seed: int = 0
    data: DataConfig = field(default_factory=DataConfig)
    net: NetConfig = field(default_factory=NetConfig)

    def __post_init__(self) -> None:
        for key in ("n_train", "n_val", "epochs", "batch_size"):
            if getattr(self, key) < 1:
                raise ConfigError(f"TrainConfig.{key} must be >= 1, got {getattr(self, key)}")
        if not (self.lr > 0 and self.weight_decay >= 0 and self.warmup_steps >= 0):
            raise ConfigError("lr must be > 0, weight_decay and warmup_steps >= 0")
        if not (self.box_weight > 0 and self.lane_weight > 0):
            raise ConfigError("loss weights must be positive")


@dataclass
class TrainResult:
    """A trained network and what happened during training."""

    net: PerceptionNet
    history: list[dict[str, float]]  # one row per epoch: losses on train and validation
    seconds: float  # [s] wall time, data generation included
    meta: dict[str, Any]  # plain metadata stored in the weights file


class _Targets:
    """Precomputed training targets for a data set."""

    def __init__(self, ds: PerceptionDataset, net_cfg: NetConfig) -> None:
        self.rgb = torch.from_numpy(np.ascontiguousarray(ds.rgb))
        self.pos, self.box = detection_targets(ds.box.astype(np.float64), ds.visible, net_cfg.grid)
        self.lane = torch.from_numpy(lane_targets(ds.lane_mask, LANE_STRIDE))

    def __len__(self) -> int:
        return int(self.rgb.shape[0])


def _losses(
    net: PerceptionNet, t: _Targets, idx: torch.Tensor, cfg: TrainConfig
) -> tuple[torch.Tensor, dict[str, float]]:
    det, lane = net(t.rgb[idx])
    obj, box = detection_loss(det, t.pos[idx], t.box[idx])
    ll = lane_loss(lane, t.lane[idx])
    total = obj + cfg.box_weight * box + cfg.lane_weight * ll
    parts = {"obj": float(obj.detach()), "box": float(box.detach()), "lane": float(ll.detach())}
    parts["total"] = float(total.detach())
    return total, parts


def _evaluate(net: PerceptionNet, t: _Targets, cfg: TrainConfig) -> dict[str, float]:
    net.eval()
    sums: dict[str, float] = {}
    n = len(t)
    with torch.inference_mode():
        for s in range(0, n, 256):
            idx = torch.arange(s, min(n, s + 256))
            _, parts = _losses(net, t, idx, cfg)
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + v * len(idx)
    net.train()
    return {k: v / n for k, v in sums.items()}


def train_on_dataset(
    train: PerceptionDataset,
    val: PerceptionDataset | None,
    config: TrainConfig,
    progress: Callable[[str], None] | None = None,
) -> tuple[PerceptionNet, list[dict[str, float]]]:
    """Train a fresh network on given data sets; returns the network (eval mode) and the
    per-epoch history (``train_*`` averages and ``val_*`` losses)."""
    gen = torch.Generator().manual_seed(child_seed(config.seed, 1))
    net = PerceptionNet(config.net)
    init_weights(net, gen)
    net = net.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    net.train()
    tt = _Targets(train, config.net)
    tv = _Targets(val, config.net) if val is not None else None
    opt = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    steps_per_epoch = math.ceil(len(tt) / config.batch_size)
    total_steps = steps_per_epoch * config.epochs

    def lr_at(step: int) -> float:
        if step < config.warmup_steps:
            return config.lr * (step + 1) / config.warmup_steps
        t = (step - config.warmup_steps) / max(1, total_steps - config.warmup_steps)
        return config.lr * (0.02 + 0.98 * 0.5 * (1.0 + math.cos(math.pi * min(t, 1.0))))

    history: list[dict[str, float]] = []
    step = 0
    for epoch in range(config.epochs):
        order = torch.randperm(len(tt), generator=gen)
        sums: dict[str, float] = {}
        t0 = time.perf_counter()
        for b in range(steps_per_epoch):
            idx = order[b * config.batch_size : (b + 1) * config.batch_size]
            for g in opt.param_groups:
                g["lr"] = lr_at(step)
            loss, parts = _losses(net, tt, idx, config)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + v
            if progress is not None and (b + 1) % 100 == 0:
                progress(
                    f"epoch {epoch + 1}/{config.epochs} step {b + 1}/{steps_per_epoch} "
                    f"loss {sums['total'] / (b + 1):.4f}"
                )
        row = {f"train_{k}": v / steps_per_epoch for k, v in sums.items()}
        row["epoch"] = float(epoch + 1)
        row["seconds"] = time.perf_counter() - t0
        if tv is not None:
            row.update({f"val_{k}": v for k, v in _evaluate(net, tv, config).items()})
        history.append(row)
        if progress is not None:
            msg = (
                f"epoch {epoch + 1}/{config.epochs} done in {row['seconds']:.0f} s: "
                f"train {row['train_total']:.4f}"
            )
            if tv is not None:
                msg += (
                    f", val {row['val_total']:.4f} (obj {row['val_obj']:.3f} box "
                    f"{row['val_box']:.3f} lane {row['val_lane']:.3f})"
                )
            progress(msg)
    net.eval()
    return net, history


def train_perception(
    config: TrainConfig | None = None,
    camera: CameraConfig | None = None,
    progress: Callable[[str], None] | None = None,
) -> TrainResult:
    """Render the data and train from scratch (see the module docstring)."""
    cfg = config if config is not None else TrainConfig()
    cam = camera if camera is not None else CameraConfig()
    if (cfg.net.height, cfg.net.width) != (cam.height, cam.width):
        raise ConfigError(
            f"network input {cfg.net.width}x{cfg.net.height} px does not match the camera "
            f"{cam.width}x{cam.height} px"
        )
    start = time.perf_counter()

    def data_progress(tag: str) -> Callable[[int, int], None]:
        def report(done: int, n: int) -> None:
            if progress is not None and (done == n or done % 2048 < cfg.data.chunk):
                progress(f"rendering {tag} set: {done}/{n} frames")

        return report

    train = generate_dataset(
        cfg.data, cfg.n_train, child_seed(cfg.seed, 2), cam, progress=data_progress("training")
    )
    val = generate_dataset(
        cfg.data, cfg.n_val, child_seed(cfg.seed, 3), cam, progress=data_progress("validation")
    )
    net, history = train_on_dataset(train, val, cfg, progress)
    seconds = time.perf_counter() - start
    meta: dict[str, Any] = {
        "seed": cfg.seed,
        "n_train": cfg.n_train,
        "n_val": cfg.n_val,
        "epochs": cfg.epochs,
        "batch_size": cfg.batch_size,
        "lr": cfg.lr,
        "weathers": list(cfg.data.weathers),
        "tracks": list(cfg.data.tracks),
        "data": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg.data).items()},
        "seconds": seconds,
        "threads": torch.get_num_threads(),
        "final": history[-1] if history else {},
    }
    return TrainResult(net=net, history=history, seconds=seconds, meta=meta)
