"""Perception: the perfect observer h* and the learned perception h (camera images -> y).

``h`` is a small grid detector for the lead car and a lane-segmentation network on one encoder
(:mod:`~percorr.perception.networks`), trained from scratch on rendered images
(:mod:`~percorr.perception.train`), followed by inverse perspective mapping and depth ranging
(:mod:`~percorr.perception.geometry`). The trained weights ship with the package; load them with
:func:`load_perception`.

The learned parts (torch, the simulator's camera) are imported on first use, so that
``from percorr.perception import perfect_observer`` stays light and free of ``sim``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from percorr.perception.perfect import perfect_observer

if TYPE_CHECKING:
    from pathlib import Path

    from percorr.perception.data import (
        DataConfig,
        PerceptionDataset,
        generate_dataset,
        load_dataset,
    )
    from percorr.perception.detector import Detections, DetectorParams, decode_detections, nms
    from percorr.perception.geometry import GeometryParams, LaneFit, fit_lanes, lead_distance
    from percorr.perception.learned import LearnedObserver, LearnedPerception, PerceptionResult
    from percorr.perception.networks import NetConfig, PerceptionNet
    from percorr.perception.train import TrainConfig, train_perception
    from percorr.perception.weights import (
        WeightsError,
        default_weights_path,
        load_weights,
        save_weights,
    )
    from percorr.sim.camera import CameraConfig

__all__ = [
    "DataConfig",
    "Detections",
    "DetectorParams",
    "GeometryParams",
    "LaneFit",
    "LearnedObserver",
    "LearnedPerception",
    "NetConfig",
    "PerceptionDataset",
    "PerceptionNet",
    "PerceptionResult",
    "TrainConfig",
    "WeightsError",
    "decode_detections",
    "default_weights_path",
    "fit_lanes",
    "generate_dataset",
    "lead_distance",
    "load_dataset",
    "load_perception",
    "load_weights",
    "nms",
    "perfect_observer",
    "save_weights",
    "train_perception",
]

_LAZY = {
    "DataConfig": "data",
    "PerceptionDataset": "data",
    "generate_dataset": "data",
    "load_dataset": "data",
    "Detections": "detector",
    "DetectorParams": "detector",
    "decode_detections": "detector",
    "nms": "detector",
    "GeometryParams": "geometry",
    "LaneFit": "geometry",
    "fit_lanes": "geometry",
    "lead_distance": "geometry",
    "LearnedObserver": "learned",
    "LearnedPerception": "learned",
    "PerceptionResult": "learned",
    "NetConfig": "networks",
    "PerceptionNet": "networks",
    "TrainConfig": "train",
    "train_perception": "train",
    "WeightsError": "weights",
    "default_weights_path": "weights",
    "load_weights": "weights",
    "save_weights": "weights",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module = importlib.import_module(f"percorr.perception.{_LAZY[name]}")
        return getattr(module, name)
    raise AttributeError(f"module 'percorr.perception' has no attribute {name!r}")


def load_perception(
    path: str | Path | None = None,
    camera: CameraConfig | None = None,
    threads: int | None = 1,
) -> LearnedPerception:
    """The learned perception ``h`` from a weights file (default: the shipped weights);
    ``threads`` as in :class:`~percorr.perception.learned.LearnedPerception`."""
    from percorr.perception.learned import LearnedPerception

    return LearnedPerception.from_weights(path, camera, threads=threads)
