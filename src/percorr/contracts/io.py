"""Contract files: ``torch.save`` of a plain dict, read back with ``weights_only=True``.

Layout (schema version 1)::

    {"format": "percorr.ppc", "schema_version": 1, "kind": "bnn" | "mc_dropout" | ...,
     "meta": "<JSON: config, y/x/e names, quantile, confidence_level, fit_seconds>",
     "tensors": {"y_mean": float64 tensor, ..., <estimator arrays>}}

Only tensors, strings and numbers are stored, so loading never executes pickled code. Every
field is checked on load; a corrupt or mismatched file raises :class:`~percorr.errors.ConfigError`
saying what is wrong.
"""

from __future__ import annotations

import json
import pickle
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from percorr.contracts.estimators import ESTIMATORS, PPCEstimator
from percorr.errors import ConfigError, PercorrError

__all__ = ["CONTRACT_FORMAT", "CONTRACT_SCHEMA_VERSION", "load_contract", "save_contract"]

CONTRACT_FORMAT = "percorr.ppc"
CONTRACT_SCHEMA_VERSION = 1
_META_KEYS = ("config", "y_names", "x_names", "e_names", "quantile", "confidence_level")


def save_contract(est: PPCEstimator, path: str | Path) -> None:
    """Write a fitted (optionally calibrated) estimator to ``path``."""
    if not est.is_fitted:
        raise ConfigError("only a fitted estimator can be saved")
    meta = {
        "config": est.config_dict(),
        "y_names": list(est.y_names),
        "x_names": list(est.x_names),
        "e_names": list(est.e_names),
        "quantile": est.quantile,
        "confidence_level": est.confidence_level,
        "fit_seconds": est.fit_seconds,
    }
    tensors = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in est.tensors().items()}
    blob = {
        "format": CONTRACT_FORMAT,
        "schema_version": CONTRACT_SCHEMA_VERSION,
        "kind": est.kind,
        "meta": json.dumps(meta),
        "tensors": tensors,
    }
    torch.save(blob, str(path))


def _check_shapes(est: PPCEstimator, tensors: dict[str, np.ndarray], where: str) -> None:
    dy, dx, de = len(est.y_names), len(est.x_names), len(est.e_names)
    expect = {"y_mean": dy, "y_std": dy, "x_mean": dx, "x_std": dx, "e_mean": de, "e_std": de}
    for k, n in expect.items():
        if tensors[k].shape != (n,):
            raise ConfigError(
                f"{where}: tensor {k!r} has shape {tensors[k].shape}, expected ({n},)"
            )
    if np.any(tensors["x_std"] <= 0) or np.any(tensors["y_std"] <= 0):
        raise ConfigError(f"{where}: normalisation scales must be positive")


def load_contract(path: str | Path) -> PPCEstimator:
    """Read a contract file written by :func:`save_contract` and check it thoroughly."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"contract file not found: {p}")
    try:
        blob = torch.load(str(p), weights_only=True, map_location="cpu")
    except (pickle.UnpicklingError, zipfile.BadZipFile, RuntimeError, EOFError, ValueError) as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ConfigError(f"{p}: not a readable contract file ({msg})") from exc
    if not isinstance(blob, dict) or blob.get("format") != CONTRACT_FORMAT:
        raise ConfigError(f"{p}: not a percorr contract file (missing format {CONTRACT_FORMAT!r})")
    if blob.get("schema_version") != CONTRACT_SCHEMA_VERSION:
        raise ConfigError(
            f"{p}: contract schema_version {blob.get('schema_version')!r} is not supported "
            f"(expected {CONTRACT_SCHEMA_VERSION})"
        )
    kind = blob.get("kind")
    if kind not in ESTIMATORS:
        raise ConfigError(f"{p}: unknown estimator kind {kind!r}; known: {', '.join(ESTIMATORS)}")
    try:
        meta: dict[str, Any] = json.loads(blob["meta"])
    except (KeyError, TypeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{p}: contract metadata is missing or not valid JSON") from exc
    missing = [k for k in _META_KEYS if k not in meta]
    if missing:
        raise ConfigError(f"{p}: contract metadata lacks {missing}")
    tensors_raw = blob.get("tensors")
    if not isinstance(tensors_raw, dict) or not all(
        isinstance(v, torch.Tensor) for v in tensors_raw.values()
    ):
        raise ConfigError(f"{p}: contract 'tensors' must be a dict of tensors")
    tensors = {str(k): v.numpy().astype(np.float64) for k, v in tensors_raw.items()}
    cls = ESTIMATORS[kind]
    try:
        cfg = meta["config"]
        est = cls(
            cls.config_cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()})
        )
    except (TypeError, PercorrError) as exc:
        raise ConfigError(
            f"{p}: contract config does not match a {kind} estimator ({exc})"
        ) from exc
    try:
        est.y_names, est.x_names, est.e_names = (
            tuple(meta["y_names"]),
            tuple(meta["x_names"]),
            tuple(meta["e_names"]),
        )
        _check_shapes(est, tensors, str(p))
        est._reset_from(meta, tensors)
        est.predict_set(np.asarray(tensors["y_mean"])[None], calibrated=False)
    except KeyError as exc:
        raise ConfigError(f"{p}: contract lacks tensor {exc}") from exc
    except (ValueError, IndexError) as exc:
        raise ConfigError(f"{p}: contract tensors do not fit its configuration ({exc})") from exc
    q = meta["quantile"]
    if q is not None and not (isinstance(q, int | float) and np.isfinite(q)):
        raise ConfigError(f"{p}: conformal quantile must be a finite number, got {q!r}")
    return est
