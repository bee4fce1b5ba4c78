"""The contract's own environment outputs (a BNN fitted with ``predict_env``), read as an
environment estimate beside the dedicated estimator."""

from __future__ import annotations

from typing import Any

import numpy as np

from percorr.contracts.environment.estimate import EnvironmentEstimate
from percorr.contracts.environment.estimator import _estimate
from percorr.contracts.environment.features import ENV_FIELDS, ENV_LIMITS
from percorr.contracts.environment.region import EnvironmentRegion
from percorr.errors import ConfigError
from percorr.types import FloatArray

__all__ = ["contract_env_estimate", "contract_env_samples"]


def contract_env_samples(
    est: Any, Y: FloatArray, n: int = 32, seed: int = 0
) -> tuple[FloatArray, tuple[str, ...]]:
    """``(B, n, de)`` samples of a BNN contract's environment outputs for observations
    ``Y (B, dy)`` (environment units), with the e column names.

    Only for a fitted :class:`~percorr.contracts.BNNEstimator` whose config has ``predict_env``
    and that was fitted with environment columns; ``n`` fresh stochastic passes (torch, seeded).
    With the Gaussian likelihood the samples are the predicted means (the epistemic spread).
    """
    import torch

    from percorr.contracts import _nets

    cfg: Any = getattr(est, "config", None)
    if getattr(est, "kind", "") != "bnn" or not getattr(cfg, "predict_env", False):
        raise ConfigError("the contract has no environment outputs (a BNN with predict_env)")
    de, dx = len(est.e_names), len(est.x_names)
    if de == 0:
        raise ConfigError("the contract was fitted without environment columns")
    lay, _ = _nets.layout(est._sizes())
    gen = torch.Generator().manual_seed(int(seed))
    yn = torch.from_numpy(est.features(np.asarray(Y, dtype=np.float64)).astype(np.float32))
    mu = torch.from_numpy(np.asarray(est._mu, dtype=np.float32))
    ls = torch.from_numpy(np.asarray(est._log_sigma, dtype=np.float32))
    start = 2 * dx if cfg.likelihood == "gaussian" else dx
    with torch.inference_mode():
        outs = [_nets.bnn_forward_torch(yn, mu, ls, lay, gen) for _ in range(n)]
        s = torch.stack(outs, dim=1).numpy().astype(np.float64)[..., start : start + de]
    return np.asarray(s * est.e_std + est.e_mean), tuple(est.e_names)


def contract_env_estimate(
    est: Any,
    windows: FloatArray,
    region: EnvironmentRegion,
    *,
    n: int = 32,
    z: float = 1.645,
    seed: int = 0,
) -> EnvironmentEstimate:
    """The BNN contract's e-head read over windows ``(B, K, 3)``: the mean of its samples over
    the window's observations, with ``mean ± z * std`` of those samples as the interval."""
    W = np.asarray(windows, dtype=np.float64)
    b, k, _ = W.shape
    s, names = contract_env_samples(est, W.reshape(b * k, 3), n=n, seed=seed)
    missing = [c for c in ENV_FIELDS if c not in names]
    if missing:
        raise ConfigError(f"the contract's environment outputs lack {missing}")
    cols = [names.index(c) for c in ENV_FIELDS]
    s = s[..., cols].reshape(b, k * n, 3)
    mean = np.clip(s.mean(axis=1), ENV_LIMITS[:, 0], ENV_LIMITS[:, 1])
    sd = s.std(axis=1)
    return _estimate(mean, mean - z * sd, mean + z * sd, region)
