"""MC dropout: an MLP trained with dropout, kept on at prediction with frozen masks.

The N samples per observation are N fixed dropout masks ``(N, width)`` per hidden layer, drawn
at ``fit``; the box is the hull of the N outputs ``(B, N, dx)`` (normalised units).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from percorr.contracts import _nets
from percorr.contracts.estimators.base import (
    _BASELINE_PRESETS,
    PPCEstimator,
    _check_common,
    _hull,
    _train_flat,
)
from percorr.errors import ConfigError
from percorr.types import FloatArray

__all__ = ["MCDropoutConfig", "MCDropoutEstimator"]


@dataclass(frozen=True)
class MCDropoutConfig:
    """MC dropout MLP hyper-parameters."""

    hidden: tuple[int, ...] = (32, 128, 16)
    dropout: float = 0.1  # [-] drop probability after each hidden layer
    lr: float = 3e-3
    epochs: int = 300
    batch_size: int = 32
    n_samples: int = 100
    keep_best: bool = False  # keep the weights of the best validation epoch

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        _check_common(self.hidden, self.lr, self.epochs, self.batch_size, self.n_samples)
        if not 0.0 < self.dropout < 1.0:
            raise ConfigError(f"dropout must be in (0, 1), got {self.dropout}")


class MCDropoutEstimator(PPCEstimator):
    """MLP trained with dropout; N dropout masks (frozen) give N samples per observation."""

    kind = "mc_dropout"
    config_cls = MCDropoutConfig
    presets: ClassVar[dict[str, dict[str, Any]]] = _BASELINE_PRESETS

    def _sizes(self) -> list[int]:
        return [len(self.feature_names), *self.config.hidden, len(self.x_names)]

    def _train(
        self,
        yn: torch.Tensor,
        xn: torch.Tensor,
        en: torch.Tensor,
        gen: torch.Generator,
        val: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None,
    ) -> _nets.TrainLog:
        c: MCDropoutConfig = self.config
        lay, total = _nets.layout(self._sizes())
        flat = _nets.init_flat(lay, total, gen).requires_grad_()

        def loss_fn(idx: torch.Tensor) -> torch.Tensor:
            out = _nets.mlp_forward_torch(yn[idx], flat, lay, c.dropout, gen)
            return torch.nn.functional.mse_loss(out, xn[idx])

        def val_fn() -> float:  # the mean network (dropout off) on the validation pairs
            assert val is not None
            return float(
                torch.nn.functional.mse_loss(_nets.mlp_forward_torch(val[0], flat, lay), val[1])
            )

        log = _train_flat(
            flat, loss_fn, yn.shape[0], c, gen, val_fn if val else None, self._on_epoch([flat])
        )
        self._flat = flat.detach().numpy().astype(np.float64)
        return log

    def _freeze(self, rng: np.random.Generator) -> None:
        p = self.config.dropout
        self._masks = [
            (rng.random((self.n_samples, w)) >= p).astype(np.float64) / (1.0 - p)
            for w in self.config.hidden
        ]
        self._build()

    def _build(self) -> None:
        lay, _ = _nets.layout(self._sizes())
        self._layers = [
            (_nets.to_float32(w), _nets.to_float32(b)) for w, b in _nets.unflatten(self._flat, lay)
        ]
        self._masks32 = [m.astype(np.float32) for m in self._masks]

    def _raw(self, yn: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        return _hull(_nets.dropout_forward_np(yn, self._layers, self._masks32))

    def tensors(self) -> dict[str, np.ndarray]:
        t = {"flat": self._flat, **{f"mask{k}": m for k, m in enumerate(self._masks)}}
        return {**self._norm_tensors(), **t}

    def _restore(self, tensors: dict[str, np.ndarray]) -> None:
        self._flat = tensors["flat"]
        self._masks = [tensors[f"mask{k}"] for k in range(len(self.config.hidden))]
        self._build()
