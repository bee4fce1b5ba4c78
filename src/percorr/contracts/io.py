"""Contract files: ``torch.save`` of a plain dict, read back with ``weights_only=True``.

Layout (schema version 2)::

    {"format": "percorr.ppc", "schema_version": 2, "kind": "bnn" | "mc_dropout" | ...,
     "meta": "<JSON: config, y/x/e names, transform, quantile, confidence_level, best_epoch>",
     "tensors": {"y_mean": float64 tensor, ..., <estimator arrays>}}

``column_quantiles`` (optional, a list of one inflation per state column) is present only for a
contract calibrated with ``column_scale="per_column"``; without it the one ``quantile`` serves
every column. ``calibration`` (optional) is the record of a group-conditional calibration
(:class:`~percorr.contracts.groupwise.GroupCalibration`); ``input_domain`` the range of the
training inputs (:class:`~percorr.contracts.domain.InputDomain`; absent in older files).
``transform`` is the contract's
:class:`~percorr.contracts.transform.ContractTransform` (``to_dict`` form); ``y_mean``/``y_std``
normalise its feature columns (the y columns plus one seen flag per capped column),
``x_mean``/``x_std`` its (capped) target columns. Version 1 files (no
transform) are read as the identity transform.

The file holds no timings or dates, so the same fit gives the same bytes (the training time is
in the contract's card). Only tensors, strings and numbers are stored, so loading never executes
pickled code. Every field is checked on load; a corrupt or mismatched file raises
:class:`~percorr.errors.ConfigError` saying what is wrong.
"""

from __future__ import annotations

import json
import pickle
import zipfile
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch

from percorr.contracts.estimators import ESTIMATORS, PPCEstimator
from percorr.contracts.shipped import shipped_name
from percorr.contracts.transform import ContractTransform
from percorr.errors import ConfigError, PercorrError

__all__ = [
    "CONTRACT_FORMAT",
    "CONTRACT_SCHEMA_VERSION",
    "load_contract",
    "load_contract_card",
    "load_default_contract",
    "save_contract",
    "shipped_contract_path",
]

CONTRACT_FORMAT = "percorr.ppc"
CONTRACT_SCHEMA_VERSION = 2
_READABLE_VERSIONS = (1, 2)
_SHIPPED_DIR = "data/contracts"
_CARD_KEYS = ("method", "preset", "data_sha256", "split", "seed", "confidence_level", "heldout")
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
        "transform": est.transform.to_dict(),
        "quantile": est.quantile,
        "confidence_level": est.confidence_level,
        "best_epoch": est.best_epoch,
    }
    cols = est.column_quantiles
    if cols is not None:  # written only when set: a shared-inflation file is what it always was
        meta["column_quantiles"] = cols.tolist()
        meta["column_scaling"] = est.column_scaling
    if est.calibration is not None:  # group-conditional calibration (contracts.groupwise)
        meta["calibration"] = est.calibration.to_dict()
    if est.input_domain is not None:  # the training inputs' range (contracts.domain)
        meta["input_domain"] = est.input_domain.to_dict()
    tensors = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in est.tensors().items()}
    blob = {
        "format": CONTRACT_FORMAT,
        "schema_version": CONTRACT_SCHEMA_VERSION,
        "kind": est.kind,
        "meta": json.dumps(meta),
        "tensors": tensors,
    }
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        torch.save(blob, str(p))
    except (OSError, RuntimeError) as exc:
        raise ConfigError(f"cannot write the contract file {p} ({exc})") from exc


def _check_shapes(est: PPCEstimator, tensors: dict[str, np.ndarray], where: str) -> None:
    dy, dx, de = len(est.feature_names), len(est.x_names), len(est.e_names)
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
    if blob.get("schema_version") not in _READABLE_VERSIONS:
        raise ConfigError(
            f"{p}: contract schema_version {blob.get('schema_version')!r} is not supported "
            f"(expected one of {_READABLE_VERSIONS})"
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
        tf = ContractTransform.from_dict(meta.get("transform", {}))
        tf.check(est.y_names, est.x_names)
        est.feature_names = tf.feature_names(est.y_names)
        _check_shapes(est, tensors, str(p))
        est._reset_from(meta, tensors)
        est.predict_set(np.zeros((1, len(est.y_names))), calibrated=False)
    except KeyError as exc:
        raise ConfigError(f"{p}: contract lacks tensor {exc}") from exc
    except PercorrError as exc:
        raise ConfigError(f"{p}: {exc}") from exc
    except (ValueError, IndexError) as exc:
        raise ConfigError(f"{p}: contract tensors do not fit its configuration ({exc})") from exc
    q = meta["quantile"]
    if q is not None and not (isinstance(q, int | float) and np.isfinite(q)):
        raise ConfigError(f"{p}: conformal quantile must be a finite number, got {q!r}")
    cols = est.column_quantiles
    if cols is not None and (cols.shape != (len(est.x_names),) or not np.all(np.isfinite(cols))):
        raise ConfigError(
            f"{p}: column_quantiles must be {len(est.x_names)} finite numbers, got {cols.tolist()}"
        )
    return est


def shipped_contract_path(name: str = "default") -> Path:
    """Path of a contract shipped with the package (``<file>.pt`` for the name ``name`` is
    known by, :func:`~percorr.contracts.shipped.shipped_name`; the card is ``<file>.json``)."""
    stem = shipped_name(name)
    return Path(str(resources.files("percorr").joinpath(f"{_SHIPPED_DIR}/{stem}.pt")))


def load_contract_card(name: str = "default") -> dict[str, Any]:
    """The JSON card of a shipped contract (method, data hash, split, measured conformance ...).

    Raises:
        ConfigError: unknown name, missing or unreadable card, or a card without the keys
            ``method, preset, data_sha256, split, seed, confidence_level, heldout``.
    """
    path = shipped_contract_path(name).with_suffix(".json")
    if not path.is_file():
        raise ConfigError(f"the card of the shipped contract {name!r} is missing: {path}")
    try:
        card = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{path}: not a valid JSON contract card ({exc})") from exc
    if not isinstance(card, dict):
        raise ConfigError(f"{path}: a contract card must be a JSON object")
    missing = [k for k in _CARD_KEYS if k not in card]
    if missing:
        raise ConfigError(f"{path}: contract card lacks {missing}")
    return card


def load_default_contract(name: str = "default") -> PPCEstimator:
    """A contract shipped with the package: ``default`` (also ``confidence``: the CQR that reads
    ``y`` and h's ten confidence columns), ``bnn`` (the BNN over ``y`` alone, the default before
    2026-12-22) or ``paper_bnn`` (the paper's BNN recipe).

    Read with :func:`load_contract` (``weights_only=True`` and the schema check); its card
    (:func:`load_contract_card`) must name the same method and confidence level.

    Raises:
        ConfigError: unknown name, missing or corrupt file, or a file that disagrees with its card
            (the message says how to rebuild it).
    """
    path = shipped_contract_path(name)
    if not path.is_file():
        raise ConfigError(
            f"the shipped contract {name!r} is missing ({path}); rebuild it with the command "
            "in the README section on fit-ppc"
        )
    est = load_contract(path)
    card = load_contract_card(name)
    if card["method"] != est.kind or card["confidence_level"] != est.confidence_level:
        raise ConfigError(
            f"{path}: the file ({est.kind}, confidence {est.confidence_level}) does not match "
            f"its card ({card['method']}, confidence {card['confidence_level']})"
        )
    return est
