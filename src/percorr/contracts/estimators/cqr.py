"""Conformalized quantile regression: an MLP outputs per-column lower and upper quantiles.

The levels are Bonferroni-corrected over the ``dx`` state columns, so the raw quantile box aims
at joint coverage ``nominal_coverage``; the pinball loss trains them. The box is the quantile box
``(B, dx)``; its N samples are a frozen uniform draw ``(N, dx)`` inside it (normalised units).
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
    _train_flat,
)
from percorr.errors import ConfigError
from percorr.types import FloatArray

__all__ = ["CQRConfig", "CQREstimator"]


@dataclass(frozen=True)
class CQRConfig:
    """Quantile regression hyper-parameters.

    Each column gets the central ``1 - (1 - nominal_coverage) / D`` quantile interval
    (Bonferroni), so the raw box aims at joint coverage ``nominal_coverage`` before calibration.
    """

    hidden: tuple[int, ...] = (32, 128, 16)
    nominal_coverage: float = 0.9
    lr: float = 3e-3
    epochs: int = 300
    batch_size: int = 32
    n_samples: int = 100
    keep_best: bool = False  # keep the weights of the best validation epoch

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        _check_common(self.hidden, self.lr, self.epochs, self.batch_size, self.n_samples)
        if not 0.0 < self.nominal_coverage < 1.0:
            raise ConfigError(f"nominal_coverage must be in (0, 1), got {self.nominal_coverage}")


class CQREstimator(PPCEstimator):
    """Conformalized quantile regression with a joint (max over columns) score."""

    kind = "cqr"
    config_cls = CQRConfig
    presets: ClassVar[dict[str, dict[str, Any]]] = _BASELINE_PRESETS
    _rows_independent = True  # _raw's products are per observation

    def _sizes(self) -> list[int]:
        return [len(self.feature_names), *self.config.hidden, 2 * len(self.x_names)]

    def levels(self) -> tuple[float, float]:
        """Lower and upper quantile levels per column (Bonferroni over the D columns)."""
        a = (1.0 - self.config.nominal_coverage) / len(self.x_names)
        return a / 2.0, 1.0 - a / 2.0

    def _train(
        self,
        yn: torch.Tensor,
        xn: torch.Tensor,
        en: torch.Tensor,
        gen: torch.Generator,
        val: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None,
    ) -> _nets.TrainLog:
        c: CQRConfig = self.config
        lay, total = _nets.layout(self._sizes())
        flat = _nets.init_flat(lay, total, gen).requires_grad_()
        d = len(self.x_names)
        lo_t, hi_t = self.levels()
        tau = torch.tensor([lo_t] * d + [hi_t] * d)

        def pinball(inp: torch.Tensor, tgt: torch.Tensor) -> torch.Tensor:
            err = tgt.repeat(1, 2) - _nets.mlp_forward_torch(inp, flat, lay)
            return torch.maximum(tau * err, (tau - 1.0) * err).mean()

        def loss_fn(idx: torch.Tensor) -> torch.Tensor:
            return pinball(yn[idx], xn[idx])

        def val_fn() -> float:
            assert val is not None
            return float(pinball(val[0], val[1]))

        log = _train_flat(
            flat, loss_fn, yn.shape[0], c, gen, val_fn if val else None, self._on_epoch([flat])
        )
        self._flat = flat.detach().numpy().astype(np.float64)
        return log

    def _freeze(self, rng: np.random.Generator) -> None:
        self._u = rng.random((self.n_samples, len(self.x_names)))
        self._build()

    def _build(self) -> None:
        lay, _ = _nets.layout(self._sizes())
        self._layers = _nets.unflatten(self._flat, lay)

    def _raw(self, yn: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        d = len(self.x_names)
        # a stack of (1, in) products, one per observation (see _rows_independent)
        out = _nets.mlp_forward_np(yn[:, None, :], self._layers)[:, 0, :]
        lo = np.minimum(out[:, :d], out[:, d:])
        hi = np.maximum(out[:, :d], out[:, d:])
        s = lo[:, None, :] + self._u * (hi - lo)[:, None, :]
        return s, lo, hi

    def tensors(self) -> dict[str, np.ndarray]:
        return {**self._norm_tensors(), "flat": self._flat, "u": self._u}

    def _restore(self, tensors: dict[str, np.ndarray]) -> None:
        self._flat = tensors["flat"]
        self._u = tensors["u"]
        self._build()
