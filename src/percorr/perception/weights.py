"""Saving and loading trained perception weights with a metadata check.

A weights file is a ``torch.save`` of a plain dictionary (loadable with
``torch.load(weights_only=True)``): ``format``, ``version``, the network architecture, the camera
it was trained for, the detector and geometry settings, training metadata and the
``state_dict``. Loading checks the format and version, that the network input matches the
camera, and that the camera is the one in use; a corrupt, foreign or mismatched file raises
:class:`WeightsError` naming the file and the problem.

The weights shipped with the package live in ``percorr/data/perception/perception.pt``.
"""

from __future__ import annotations

import dataclasses
import io
import math
from importlib import resources
from pathlib import Path
from typing import Any, Final

import torch

from percorr.errors import PercorrError
from percorr.perception.networks import NetConfig, PerceptionNet
from percorr.sim.camera import CameraConfig

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "WeightsError",
    "camera_dict",
    "default_weights_path",
    "load_weights",
    "save_weights",
]

FORMAT: Final = "percorr-perception"
FORMAT_VERSION: Final = 1
_CAMERA_FIELDS: Final = tuple(f.name for f in dataclasses.fields(CameraConfig))


class WeightsError(PercorrError):
    """A perception weights file is missing, corrupt or does not match the camera or network."""


def default_weights_path() -> Path:
    """Path of the weights shipped with the package (may not exist in a fresh checkout)."""
    return Path(str(resources.files("percorr") / "data" / "perception" / "perception.pt"))


def camera_dict(camera: CameraConfig) -> dict[str, float]:
    """The camera fields as plain numbers (stored in, and compared with, weights files)."""
    return {k: float(getattr(camera, k)) for k in _CAMERA_FIELDS}


def save_weights(
    path: str | Path,
    net: PerceptionNet,
    camera: CameraConfig,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``net``'s weights with metadata; ``extra`` holds plain training metadata."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "net_config": dataclasses.asdict(net.config),
        "camera": camera_dict(camera),
        "meta": dict(extra or {}),
        "state_dict": {k: v.detach().clone().contiguous() for k, v in net.state_dict().items()},
    }
    buf = io.BytesIO()
    torch.save(payload, buf)
    p.write_bytes(buf.getvalue())
    return p


def _same_camera(stored: dict[str, Any], camera: CameraConfig) -> list[str]:
    diffs = []
    for k, v in camera_dict(camera).items():
        s = stored.get(k)
        if not isinstance(s, int | float) or not math.isclose(
            float(s), v, rel_tol=1e-9, abs_tol=1e-9
        ):
            diffs.append(f"{k}: file {s!r}, camera {v!r}")
    return diffs


def load_weights(
    path: str | Path | None = None, camera: CameraConfig | None = None
) -> tuple[PerceptionNet, dict[str, Any]]:
    """Load a weights file (default: the shipped one) into a :class:`PerceptionNet` in eval mode.

    Returns ``(net, meta)``. Raises :class:`WeightsError` when the file is missing, unreadable,
    of another format or version, or made for another camera than ``camera`` (default camera
    when ``None``).
    """
    p = Path(path) if path is not None else default_weights_path()
    cam = camera if camera is not None else CameraConfig()
    if not p.is_file():
        hint = " (train them with `percorr train-perception`)" if path is None else ""
        raise WeightsError(f"perception weights not found: {p}{hint}")
    try:
        payload = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds on corrupt files
        raise WeightsError(
            f"{p}: corrupt or unreadable perception weights ({type(exc).__name__})"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise WeightsError(f"{p}: not a percorr perception weights file")
    if payload.get("version") != FORMAT_VERSION:
        raise WeightsError(
            f"{p}: weights format version {payload.get('version')!r}, this percorr reads "
            f"version {FORMAT_VERSION}; retrain with `percorr train-perception`"
        )
    try:
        net_cfg = NetConfig(**payload["net_config"])
    except (KeyError, TypeError, PercorrError) as exc:
        raise WeightsError(f"{p}: bad network configuration ({exc})") from None
    if (net_cfg.height, net_cfg.width) != (cam.height, cam.width):
        raise WeightsError(
            f"{p}: network input {net_cfg.width}x{net_cfg.height} px does not match the camera "
            f"{cam.width}x{cam.height} px"
        )
    stored_cam = payload.get("camera")
    if not isinstance(stored_cam, dict):
        raise WeightsError(f"{p}: no camera metadata")
    diffs = _same_camera(stored_cam, cam)
    if diffs:
        raise WeightsError(f"{p}: trained for another camera ({'; '.join(diffs)})")
    net = PerceptionNet(net_cfg)
    state = payload.get("state_dict")
    if not isinstance(state, dict):
        raise WeightsError(f"{p}: no state_dict")
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "mismatch"
        raise WeightsError(f"{p}: weights do not fit the network ({first})") from None
    net.eval()
    meta = payload.get("meta", {})
    return net, dict(meta) if isinstance(meta, dict) else {}
