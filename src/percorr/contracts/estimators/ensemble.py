"""Deep ensemble: M MLPs with Gaussian (mean, variance) heads, trained on the NLL.

Members differ by initialisation and shuffles. Sample ``k`` of an observation comes from member
``k mod M``: its mean plus its standard deviation times a frozen standard-normal draw ``(N, dx)``
(normalised units), so the N samples follow the equal-weight mixture.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from percorr.contracts import _nets
from percorr.contracts.estimators.base import (
    _BASELINE_PRESETS,
    VALIDATION_EVERY,
    PPCEstimator,
    _check_common,
    _hull,
)
from percorr.errors import ConfigError
from percorr.types import FloatArray

__all__ = ["DeepEnsembleConfig", "DeepEnsembleEstimator"]


@dataclass(frozen=True)
class DeepEnsembleConfig:
    """Deep ensemble hyper-parameters (Gaussian NLL heads)."""

    hidden: tuple[int, ...] = (32, 128, 16)
    members: int = 5
    lr: float = 3e-3
    epochs: int = 300
    batch_size: int = 32
    n_samples: int = 100
    keep_best: bool = False  # keep the weights of the best validation epoch

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        _check_common(self.hidden, self.lr, self.epochs, self.batch_size, self.n_samples)
        if self.members < 2:
            raise ConfigError(f"an ensemble needs at least 2 members, got {self.members}")


class DeepEnsembleEstimator(PPCEstimator):
    """M independently initialised and shuffled MLPs with Gaussian heads (NLL loss)."""

    kind = "ensemble"
    config_cls = DeepEnsembleConfig
    presets: ClassVar[dict[str, dict[str, Any]]] = _BASELINE_PRESETS

    def _sizes(self) -> list[int]:
        return [len(self.feature_names), *self.config.hidden, 2 * len(self.x_names)]

    def _train(
        self,
        yn: torch.Tensor,
        xn: torch.Tensor,
        en: torch.Tensor,
        gen: torch.Generator,
        val: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None,
    ) -> _nets.TrainLog:
        c: DeepEnsembleConfig = self.config
        lay, total = _nets.layout(self._sizes())
        m = c.members
        d = len(self.x_names)
        flat = torch.stack([_nets.init_flat(lay, total, gen) for _ in range(m)]).requires_grad_()

        def nll(inp: torch.Tensor, tgt: torch.Tensor) -> torch.Tensor:
            out = _nets.ensemble_forward_torch(inp, flat, lay, m)
            mean, var = out[..., :d], torch.nn.functional.softplus(out[..., d:]) + 1e-6
            return (0.5 * (torch.log(var) + (tgt - mean) ** 2 / var)).mean() * m

        def loss_fn(idx: torch.Tensor) -> torch.Tensor:
            return nll(yn[idx], xn[idx])

        def val_fn() -> float:  # every member on all validation pairs
            assert val is not None
            return float(nll(val[0].expand(m, -1, -1), val[1].expand(m, -1, -1)))

        log = _nets.minibatch_train(
            [flat],
            loss_fn,
            yn.shape[0],
            c.epochs,
            c.batch_size,
            c.lr,
            gen,
            members=m,
            val_fn=val_fn if val else None,
            val_every=VALIDATION_EVERY,
            keep_best=c.keep_best,
            on_epoch=self._on_epoch([flat]),
        )
        self._flat = flat.detach().numpy().astype(np.float64)
        return log

    def _freeze(self, rng: np.random.Generator) -> None:
        self._eps = rng.standard_normal((self.n_samples, len(self.x_names)))
        self._build()

    def _build(self) -> None:
        lay, _ = _nets.layout(self._sizes())
        per = [_nets.unflatten(self._flat[k], lay) for k in range(self.config.members)]
        self._layers = [
            (np.stack([p[i][0] for p in per]), np.stack([p[i][1] for p in per])[:, None, :])
            for i in range(len(lay))
        ]
        self._member = np.arange(self.n_samples) % self.config.members

    def _raw(self, yn: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        d = len(self.x_names)
        out = _nets.ensemble_forward_np(yn, self._layers)  # (M, B, 2D)
        mean = out[..., :d]
        std = np.sqrt(np.logaddexp(0.0, out[..., d:]) + 1e-6)
        mi = self._member
        s = mean[mi].transpose(1, 0, 2) + std[mi].transpose(1, 0, 2) * self._eps
        return _hull(s)

    def predictive(self, Y: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Mixture mean and variance ``(B, D)`` in state units (for likelihoods)."""
        self._require_fit("predictive")
        d = len(self.x_names)
        out = _nets.ensemble_forward_np((np.asarray(Y) - self.y_mean) / self.y_std, self._layers)
        mean = out[..., :d]
        var = np.logaddexp(0.0, out[..., d:]) + 1e-6
        mix_mean = mean.mean(axis=0)
        mix_var = (var + mean**2).mean(axis=0) - mix_mean**2
        return mix_mean * self.x_std + self.x_mean, mix_var * self.x_std**2

    def tensors(self) -> dict[str, np.ndarray]:
        return {**self._norm_tensors(), "flat": self._flat, "eps": self._eps}

    def _restore(self, tensors: dict[str, np.ndarray]) -> None:
        self._flat = tensors["flat"]
        self._eps = tensors["eps"]
        self._build()
