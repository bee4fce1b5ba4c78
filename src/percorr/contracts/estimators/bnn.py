"""The paper's contract estimator: a mean-field Gaussian Bayesian MLP.

Every weight has a Gaussian posterior ``N(mu, sigma^2)`` (normalised units) under the prior
``N(0, prior_sigma^2)``. Training uses local reparameterisation; at prediction the N samples per
observation come from one batched pass over a frozen noise bank, so ``predict_set`` is
deterministic. With the Gaussian likelihood the network also outputs a variance per state column
and a sample adds that noise (a second frozen bank). Outputs are the state x and, with
``predict_env``, the environment e; the set covers x only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from percorr.contracts import _nets
from percorr.contracts.estimators.base import (
    _FAST,
    VALIDATION_EVERY,
    PPCEstimator,
    _check_common,
    _hull,
)
from percorr.errors import ConfigError
from percorr.types import FloatArray

__all__ = ["BNN_KL_SCALINGS", "BNN_LIKELIHOODS", "BNNConfig", "BNNEstimator"]

BNN_LIKELIHOODS = ("mse", "gaussian")
BNN_KL_SCALINGS = ("mean", "elbo")


@dataclass(frozen=True)
class BNNConfig:
    """Bayesian MLP hyper-parameters (defaults = the ``paper`` preset, the paper's network).

    ``likelihood``: ``"mse"`` - data term is the mean squared error over the normalised outputs
    and a sample is the network's output (the paper); ``"gaussian"`` - the network also outputs
    a variance per column, the data term is the Gaussian NLL (summed over columns), and a sample
    is the output mean plus that noise (frozen standard-normal bank).
    ``kl_scaling``: ``"mean"`` - ``kl_weight`` times the KL averaged over parameters (torchbnn's
    ``BKLLoss(reduction="mean")``); ``"elbo"`` - ``kl_weight`` times the summed KL divided by the
    number of training pairs (the per-pair negative ELBO when ``kl_weight = 1``).
    """

    hidden: tuple[int, ...] = (32, 128, 16)  # hidden layer widths
    prior_sigma: float = 0.3  # [-] prior std of every weight and bias (normalised units)
    lr: float = 0.01  # Adam learning rate
    epochs: int = 3000
    batch_size: int = 32
    kl_weight: float = 0.01  # weight of the KL term (see kl_scaling)
    n_samples: int = 100  # N, samples per observation
    predict_env: bool = True  # also regress the environment columns e (as the paper)
    init_sigma: float | None = None  # [-] initial posterior std; None = prior_sigma (torchbnn)
    kl_scaling: str = "mean"  # "mean" or "elbo"
    likelihood: str = "mse"  # "mse" or "gaussian"
    keep_best: bool = False  # keep the weights of the best validation epoch

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        _check_common(self.hidden, self.lr, self.epochs, self.batch_size, self.n_samples)
        if not self.prior_sigma > 0:
            raise ConfigError(f"prior_sigma must be positive, got {self.prior_sigma}")
        if self.kl_weight < 0:
            raise ConfigError(f"kl_weight must be >= 0, got {self.kl_weight}")
        if self.init_sigma is not None and not self.init_sigma > 0:
            raise ConfigError(f"init_sigma must be positive or None, got {self.init_sigma}")
        if self.kl_scaling not in BNN_KL_SCALINGS:
            raise ConfigError(
                f"kl_scaling must be one of {BNN_KL_SCALINGS}, got {self.kl_scaling!r}"
            )
        if self.likelihood not in BNN_LIKELIHOODS:
            raise ConfigError(
                f"likelihood must be one of {BNN_LIKELIHOODS}, got {self.likelihood!r}"
            )


# The BNN presets. "paper": the paper's network and recipe (the config defaults), whatever it
# does. "default": the same network trained as variational inference usually is (Blundell et al.
# 2015): posterior std initialised small, so early weight noise does not swamp the signal; KL
# summed and divided by n (the ELBO) next to a Gaussian likelihood that also learns the noise
# level; lr 1e-3; the best validation epoch kept; state outputs only (on D the environment
# outputs made the validation NLL of the state worse, -2.2 against -2.8 nats). See
# benchmarks/bnn_collapse_D.md.
_BNN_PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "default": {
        "init_sigma": 1e-3,
        "kl_scaling": "elbo",
        "kl_weight": 1.0,
        "likelihood": "gaussian",
        "lr": 1e-3,
        "epochs": 500,
        "keep_best": True,
        "predict_env": False,
    },
    "fast": dict(_FAST),
}


class BNNEstimator(PPCEstimator):
    """The paper's PPC: a mean-field Gaussian Bayesian MLP sampled N times per observation."""

    _rows_independent = True  # the runtime forward is per observation (contracts._nets)

    kind = "bnn"
    config_cls = BNNConfig
    presets: ClassVar[dict[str, dict[str, Any]]] = _BNN_PRESETS

    @property
    def _gaussian(self) -> bool:
        return bool(self.config.likelihood == "gaussian")

    def _sizes(self) -> list[int]:
        out = len(self.x_names) + (len(self.e_names) if self.config.predict_env else 0)
        if self._gaussian:
            out *= 2  # a mean and a raw variance per output column
        return [len(self.feature_names), *self.config.hidden, out]

    def _data_term(self, out: torch.Tensor, xn: torch.Tensor, en: torch.Tensor) -> torch.Tensor:
        """MSE (paper) or Gaussian NLL of one pass; output layout ``[x (, var x), e (, var e)]``."""
        c: BNNConfig = self.config
        if not self._gaussian:
            target = torch.cat([xn, en], dim=1) if c.predict_env else xn
            return torch.nn.functional.mse_loss(out, target)
        dx = xn.shape[1]
        nll = _nets.gaussian_nll(out[:, : 2 * dx], xn)
        if c.predict_env and en.shape[1]:
            nll = nll + _nets.gaussian_nll(out[:, 2 * dx :], en)
        return nll

    def _train(
        self,
        yn: torch.Tensor,
        xn: torch.Tensor,
        en: torch.Tensor,
        gen: torch.Generator,
        val: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None,
    ) -> _nets.TrainLog:
        c: BNNConfig = self.config
        lay, total = _nets.layout(self._sizes())
        mu = _nets.init_flat(lay, total, gen).requires_grad_()
        s0 = c.prior_sigma if c.init_sigma is None else c.init_sigma
        log_sigma = torch.full((total,), math.log(s0)).requires_grad_()
        n = yn.shape[0]

        def kl() -> torch.Tensor:
            if c.kl_scaling == "elbo":
                return _nets.gaussian_kl_sum(mu, log_sigma, c.prior_sigma) / n
            return _nets.gaussian_kl_mean(mu, log_sigma, c.prior_sigma)

        def loss_fn(idx: torch.Tensor) -> torch.Tensor:
            out = _nets.bnn_forward_torch(yn[idx], mu, log_sigma, lay, gen)
            return self._data_term(out, xn[idx], en[idx]) + c.kl_weight * kl()

        val_fn = None
        if val is not None:
            fv, tv, _ = val
            dx = tv.shape[1]

            def val_fn() -> float:  # one pass with its own fixed noise: training RNG untouched
                # The data term on the state columns only: the contract is about x, and the
                # environment outputs (discrete weather values) can drive a Gaussian NLL to
                # extremes that say nothing about the state.
                vgen = torch.Generator().manual_seed(0)
                out = _nets.bnn_forward_torch(fv, mu, log_sigma, lay, vgen)
                if self._gaussian:
                    return float(_nets.gaussian_nll(out[:, : 2 * dx], tv))
                return float(torch.nn.functional.mse_loss(out[:, :dx], tv))

        log = _nets.minibatch_train(
            [mu, log_sigma],
            loss_fn,
            n,
            c.epochs,
            c.batch_size,
            c.lr,
            gen,
            val_fn=val_fn,
            val_every=VALIDATION_EVERY,
            keep_best=c.keep_best,
            on_epoch=self._on_epoch([mu, log_sigma]),
        )
        self._mu = mu.detach().numpy().astype(np.float64)
        self._log_sigma = log_sigma.detach().numpy().astype(np.float64)
        return log

    def _freeze(self, rng: np.random.Generator) -> None:
        widths = self._sizes()[1:]
        self._eps = [rng.standard_normal((self.n_samples, w)) for w in widths]
        dx = len(self.x_names)
        self._noise = (
            rng.standard_normal((self.n_samples, dx)) if self._gaussian else np.zeros((0, dx))
        )
        self._build()

    def _build(self) -> None:
        lay, _ = _nets.layout(self._sizes())
        dx = len(self.x_names)
        self.runtime = _nets.BayesRuntime.build(
            self._mu, self._log_sigma, lay, 2 * dx if self._gaussian else dx, self._eps
        )

    def _with_noise(self, out: np.ndarray, noise: np.ndarray) -> np.ndarray:
        """``(B, N, 2 dx)`` means and raw variances -> ``(B, N, dx)`` samples (Gaussian)."""
        dx = len(self.x_names)
        std = np.sqrt(np.logaddexp(0.0, out[..., dx : 2 * dx]) + 1e-6)
        return np.asarray(out[..., :dx] + std * noise)

    def _raw(self, yn: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        out = self.runtime.forward(yn)
        if self._gaussian:
            out = self._with_noise(out, self._noise.astype(np.float32))
        return _hull(out)

    def tensors(self) -> dict[str, np.ndarray]:
        t = {"mu": self._mu, "log_sigma": self._log_sigma}
        t.update({f"eps{k}": e for k, e in enumerate(self._eps)})
        if self._gaussian:
            t["noise"] = self._noise
        return {**self._norm_tensors(), **t}

    def _restore(self, tensors: dict[str, np.ndarray]) -> None:
        self._mu = tensors["mu"]
        self._log_sigma = tensors["log_sigma"]
        self._eps = [tensors[f"eps{k}"] for k in range(len(self._sizes()) - 1)]
        dx = len(self.x_names)
        self._noise = tensors["noise"] if self._gaussian else np.zeros((0, dx))
        if self._noise.shape != ((self.n_samples, dx) if self._gaussian else (0, dx)):
            raise ValueError(f"noise bank has shape {self._noise.shape}")
        self._build()

    def sample_fresh(self, Y: FloatArray, n: int, gen: torch.Generator) -> FloatArray:
        """``(B, n, dx)`` states from ``n`` fresh independent passes (no frozen bank), torch.

        For held-out likelihoods and comparisons; the runtime path uses the frozen bank.
        """
        self._require_fit("sample_fresh")
        lay, _ = _nets.layout(self._sizes())
        yn = torch.from_numpy(self.features(Y).astype(np.float32))
        mu = torch.from_numpy(self._mu.astype(np.float32))
        ls = torch.from_numpy(self._log_sigma.astype(np.float32))
        with torch.inference_mode():
            outs = [_nets.bnn_forward_torch(yn, mu, ls, lay, gen) for _ in range(n)]
            s = torch.stack(outs, dim=1).numpy().astype(np.float64)
            if self._gaussian:
                noise = torch.randn((s.shape[0], n, len(self.x_names)), generator=gen)
                s = self._with_noise(s, noise.numpy().astype(np.float64))
        s = s[..., : len(self.x_names)]
        return np.asarray(s * self.x_std + self.x_mean)
