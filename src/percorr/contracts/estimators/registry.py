"""The contract estimators by method name, and :func:`make_estimator` to build one from a preset."""

from __future__ import annotations

from typing import Any

from percorr.contracts.estimators.base import PPCEstimator
from percorr.contracts.estimators.bnn import BNNEstimator
from percorr.contracts.estimators.cqr import CQREstimator
from percorr.contracts.estimators.ensemble import DeepEnsembleEstimator
from percorr.contracts.estimators.mc_dropout import MCDropoutEstimator
from percorr.errors import ConfigError

__all__ = ["ESTIMATORS", "make_estimator"]

ESTIMATORS: dict[str, type[PPCEstimator]] = {
    cls.kind: cls for cls in (BNNEstimator, MCDropoutEstimator, DeepEnsembleEstimator, CQREstimator)
}


def make_estimator(method: str, preset: str = "default", **overrides: Any) -> PPCEstimator:
    """An unfitted estimator by method name (``bnn``, ``mc_dropout``, ``ensemble``, ``cqr``).

    Every method has the presets ``default`` (what works), ``paper`` and ``fast``; for the BNN,
    ``paper`` is the paper's recipe exactly and ``default`` the recipe that trains (see
    :class:`BNNConfig`).
    """
    if method not in ESTIMATORS:
        raise ConfigError(f"unknown method {method!r}; known: {', '.join(ESTIMATORS)}")
    return ESTIMATORS[method].preset(preset, **overrides)
