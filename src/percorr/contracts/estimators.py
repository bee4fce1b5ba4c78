"""Preimage perception contract estimators with one lifecycle: fit -> conformalize -> predict_set.

Every estimator maps an observation ``y`` to a :class:`~percorr.contracts.SampleSet`: N sampled
states and the box hull around them. The lifecycle (after MAPIE)::

    est = BNNEstimator.preset("paper")
    est.fit(Y_train, X_train, E_train, rng=make_rng(0))      # returns est
    est.conformalize(Y_cal, X_cal, confidence_level=0.9)     # returns est
    pset = est.predict_set(Y_test)                            # SampleSet, calibrated box
    raw = est.predict_set(Y_test, calibrated=False)           # the uncalibrated hull

Calls out of order raise :class:`~percorr.errors.NotFittedError`. All arithmetic is done in
normalised units (training mean and standard deviation per column); ``fit`` is the only step that
draws random numbers (weights, shuffles and the frozen noise banks used for prediction), so
``conformalize`` and ``predict_set`` are deterministic functions of their inputs.

Estimators:

* :class:`BNNEstimator` - mean-field Gaussian Bayesian MLP, prior ``N(0, prior_sigma^2)``, loss
  = MSE + ``kl_weight`` * mean KL (the torchbnn recipe the paper uses), outputs x and e; samples
  by local reparameterisation with a frozen noise bank (one batched pass for N samples).
* :class:`MCDropoutEstimator` - MLP with dropout kept on at prediction (frozen masks).
* :class:`DeepEnsembleEstimator` - M MLPs with Gaussian (mean, variance) heads; samples drawn
  from the equal-weight mixture with a frozen standard-normal bank.
* :class:`CQREstimator` - quantile regression of per-column lower and upper quantiles (pinball
  loss); the set's box is the quantile box, samples are a frozen uniform grid inside it.
"""

from __future__ import annotations

import dataclasses
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Self

import numpy as np
import torch

from percorr.contracts import _nets
from percorr.contracts.conformal import box_score, conformal_quantile
from percorr.contracts.sets import SampleSet
from percorr.errors import ConfigError, NotFittedError
from percorr.types import FloatArray

__all__ = [
    "ESTIMATORS",
    "BNNConfig",
    "BNNEstimator",
    "CQRConfig",
    "CQREstimator",
    "DeepEnsembleConfig",
    "DeepEnsembleEstimator",
    "MCDropoutConfig",
    "MCDropoutEstimator",
    "PPCEstimator",
    "make_estimator",
]


def _check_common(hidden: tuple[int, ...], lr: float, epochs: int, batch: int, n: int) -> None:
    if not hidden or any(int(h) < 1 for h in hidden):
        raise ConfigError(f"hidden layer widths must be positive integers, got {hidden}")
    if not (lr > 0 and math.isfinite(lr)):
        raise ConfigError(f"lr must be positive, got {lr}")
    if epochs < 1 or batch < 1:
        raise ConfigError(f"epochs and batch_size must be >= 1, got {epochs} and {batch}")
    if n < 2:
        raise ConfigError(f"n_samples must be >= 2, got {n}")


@dataclass(frozen=True)
class BNNConfig:
    """Bayesian MLP hyper-parameters (``paper`` preset = the paper's network)."""

    hidden: tuple[int, ...] = (32, 128, 16)  # hidden layer widths
    prior_sigma: float = 0.3  # [-] prior std of every weight and bias (normalised units)
    lr: float = 0.01  # Adam learning rate
    epochs: int = 3000
    batch_size: int = 32
    kl_weight: float = 0.01  # weight of the per-parameter mean KL term
    n_samples: int = 100  # N, samples per observation
    predict_env: bool = True  # also regress the environment columns e (as the paper)

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        _check_common(self.hidden, self.lr, self.epochs, self.batch_size, self.n_samples)
        if not self.prior_sigma > 0:
            raise ConfigError(f"prior_sigma must be positive, got {self.prior_sigma}")
        if self.kl_weight < 0:
            raise ConfigError(f"kl_weight must be >= 0, got {self.kl_weight}")


@dataclass(frozen=True)
class MCDropoutConfig:
    """MC dropout MLP hyper-parameters."""

    hidden: tuple[int, ...] = (32, 128, 16)
    dropout: float = 0.1  # [-] drop probability after each hidden layer
    lr: float = 3e-3
    epochs: int = 300
    batch_size: int = 32
    n_samples: int = 100

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        _check_common(self.hidden, self.lr, self.epochs, self.batch_size, self.n_samples)
        if not 0.0 < self.dropout < 1.0:
            raise ConfigError(f"dropout must be in (0, 1), got {self.dropout}")


@dataclass(frozen=True)
class DeepEnsembleConfig:
    """Deep ensemble hyper-parameters (Gaussian NLL heads)."""

    hidden: tuple[int, ...] = (32, 128, 16)
    members: int = 5
    lr: float = 3e-3
    epochs: int = 300
    batch_size: int = 32
    n_samples: int = 100

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        _check_common(self.hidden, self.lr, self.epochs, self.batch_size, self.n_samples)
        if self.members < 2:
            raise ConfigError(f"an ensemble needs at least 2 members, got {self.members}")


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

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        _check_common(self.hidden, self.lr, self.epochs, self.batch_size, self.n_samples)
        if not 0.0 < self.nominal_coverage < 1.0:
            raise ConfigError(f"nominal_coverage must be in (0, 1), got {self.nominal_coverage}")


_FAST = {"hidden": (32, 32), "epochs": 30, "batch_size": 64}
# Presets of the baseline estimators: "paper" trains them with the BNN preset's budget.
_BASELINE_PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "paper": {"epochs": 3000, "lr": 0.01},
    "fast": dict(_FAST),
}


def _norm(a: FloatArray) -> tuple[FloatArray, FloatArray]:
    mean = a.mean(axis=0)
    std = a.std(axis=0)
    std = np.where(std > 1e-12, std, 1.0)
    return mean, std


def _as_float_2d(a: object, name: str, cols: int | None = None) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2:
        raise ConfigError(f"{name} must be 2-D (n, d), got shape {arr.shape}")
    if cols is not None and arr.shape[1] != cols:
        raise ConfigError(f"{name} has {arr.shape[1]} columns, the contract expects {cols}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} contains NaN or infinite values")
    return arr


def _torch_gen(rng: np.random.Generator) -> torch.Generator:
    return torch.Generator().manual_seed(int(rng.integers(0, 2**62)))


class PPCEstimator(ABC):
    """Shared lifecycle, normalisation and calibration of the contract estimators.

    Subclasses implement :meth:`_train` (torch), :meth:`_freeze` (numpy runtime + noise banks),
    :meth:`_raw` (normalised samples and box) and the tensor (de)serialisation hooks.
    """

    kind: ClassVar[str]
    config_cls: ClassVar[type]
    presets: ClassVar[dict[str, dict[str, Any]]]

    def __init__(self, config: Any) -> None:
        if not isinstance(config, self.config_cls):
            raise ConfigError(f"{type(self).__name__} needs a {self.config_cls.__name__}")
        self.config: Any = config
        self._fitted = False
        self._q: float | None = None
        self.confidence_level: float | None = None
        self.fit_seconds = 0.0
        self.train_loss: list[float] = []

    # -- construction ----------------------------------------------------------------------
    @classmethod
    def preset(cls, name: str, **overrides: Any) -> Self:
        """An estimator from a named preset, with optional field overrides."""
        if name not in cls.presets:
            raise ConfigError(f"unknown {cls.kind} preset {name!r}; known: {sorted(cls.presets)}")
        fields = {**cls.presets[name], **overrides}
        return cls(cls.config_cls(**fields))

    # -- lifecycle -------------------------------------------------------------------------
    def fit(
        self,
        Y: FloatArray,
        X: FloatArray,
        E: FloatArray | None = None,
        *,
        rng: np.random.Generator,
        y_names: Sequence[str] | None = None,
        x_names: Sequence[str] | None = None,
        e_names: Sequence[str] | None = None,
    ) -> Self:
        """Train on pairs ``Y (n, dy)`` -> ``X (n, dx)`` (and environment ``E (n, de)``).

        ``E`` is an extra regression target of the BNN (``predict_env``); the other estimators
        ignore it. ``rng`` draws the initial weights, the shuffles and the frozen noise banks.
        Returns ``self``. Resets any previous calibration.
        """
        Y = _as_float_2d(Y, "Y")
        X = _as_float_2d(X, "X")
        n = Y.shape[0]
        if X.shape[0] != n or n < 2:
            raise ConfigError(
                f"Y and X need the same number (>= 2) of rows, got {n} and {X.shape[0]}"
            )
        E = np.zeros((n, 0)) if E is None else _as_float_2d(E, "E")
        if E.shape[0] != n:
            raise ConfigError(f"E has {E.shape[0]} rows, expected {n}")
        self.y_names = (
            tuple(y_names) if y_names is not None else tuple(f"y{i}" for i in range(Y.shape[1]))
        )
        self.x_names = (
            tuple(x_names) if x_names is not None else tuple(f"x{i}" for i in range(X.shape[1]))
        )
        self.e_names = (
            tuple(e_names) if e_names is not None else tuple(f"e{i}" for i in range(E.shape[1]))
        )
        for names, arr, role in (
            (self.y_names, Y, "y"),
            (self.x_names, X, "x"),
            (self.e_names, E, "e"),
        ):
            if len(names) != arr.shape[1]:
                raise ConfigError(f"{len(names)} {role} names for {arr.shape[1]} columns")
        self.y_mean, self.y_std = _norm(Y)
        self.x_mean, self.x_std = _norm(X)
        self.e_mean, self.e_std = _norm(E) if E.shape[1] else (np.zeros(0), np.zeros(0))
        gen = _torch_gen(rng)
        t0 = time.perf_counter()
        yn = torch.from_numpy(((Y - self.y_mean) / self.y_std).astype(np.float32))
        xn = torch.from_numpy(((X - self.x_mean) / self.x_std).astype(np.float32))
        en = torch.from_numpy(((E - self.e_mean) / self.e_std).astype(np.float32))
        self.train_loss = self._train(yn, xn, en, gen)
        self.fit_seconds = time.perf_counter() - t0
        self._freeze(rng)
        self._fitted = True
        self._q = None
        self.confidence_level = None
        return self

    def conformalize(
        self, Y_cal: FloatArray, X_cal: FloatArray, *, confidence_level: float = 0.9
    ) -> Self:
        """Split conformal calibration of the box on held-out pairs; returns ``self``.

        Sets the signed inflation ``q`` (normalisation units; negative shrinks an over-wide hull)
        so that the held-out coverage of the box is at least ``confidence_level`` for data
        exchangeable with ``(Y_cal, X_cal)``.
        """
        self._require_fit("conformalize")
        Y_cal = _as_float_2d(Y_cal, "Y_cal", len(self.y_names))
        X_cal = _as_float_2d(X_cal, "X_cal", len(self.x_names))
        if X_cal.shape[0] != Y_cal.shape[0]:
            raise ConfigError("Y_cal and X_cal need the same number of rows")
        _, lo, hi = self._raw((Y_cal - self.y_mean) / self.y_std)
        scores = box_score(lo, hi, (X_cal - self.x_mean) / self.x_std, np.ones(len(self.x_names)))
        self._q = conformal_quantile(scores, confidence_level)
        self.confidence_level = float(confidence_level)
        return self

    def predict_set(self, Y: FloatArray, *, calibrated: bool = True) -> SampleSet:
        """The sets ``M^-1(y)`` for observations ``Y (B, dy)``.

        Args:
            Y: ``(B, dy)`` observations, same columns as at ``fit``.
            calibrated: move the box faces by the conformal quantile (needs :meth:`conformalize`);
                ``False`` returns the raw hull.
        """
        self._require_fit("predict_set")
        if calibrated and self._q is None:
            raise NotFittedError(
                "predict_set(calibrated=True) needs conformalize() first "
                "(or pass calibrated=False for the raw hull)"
            )
        Y = np.asarray(Y, dtype=np.float64)
        if Y.ndim != 2 or Y.shape[1] != self.y_mean.shape[0]:
            raise ConfigError(f"Y must have shape (B, {self.y_mean.shape[0]}), got {Y.shape}")
        s, lo, hi = self._raw((Y - self.y_mean) / self.y_std)
        q = float(self._q) if calibrated and self._q is not None else 0.0
        sd, mu = self.x_std, self.x_mean
        return SampleSet(
            samples=s * sd + mu,
            lower=(lo - q) * sd + mu,
            upper=(hi + q) * sd + mu,
            names=self.x_names,
            scale=sd,
            quantile=q,
            calibrated=bool(calibrated),
        )

    # -- state -----------------------------------------------------------------------------
    @property
    def is_fitted(self) -> bool:
        return self._fitted

    @property
    def quantile(self) -> float | None:
        """Conformal inflation in normalisation units (``None`` before calibration)."""
        return self._q

    @property
    def n_samples(self) -> int:
        return int(self.config.n_samples)

    def _require_fit(self, step: str) -> None:
        if not self._fitted:
            raise NotFittedError(f"{step}() needs fit() first")

    def _reset_from(self, meta: dict[str, Any], tensors: dict[str, np.ndarray]) -> None:
        """Restore a fitted estimator (used by :func:`percorr.contracts.load_contract`)."""
        self.y_names = tuple(meta["y_names"])
        self.x_names = tuple(meta["x_names"])
        self.e_names = tuple(meta["e_names"])
        for k in ("y_mean", "y_std", "x_mean", "x_std", "e_mean", "e_std"):
            setattr(self, k, np.asarray(tensors[k], dtype=np.float64))
        self._q = meta["quantile"]
        self.confidence_level = meta["confidence_level"]
        self.fit_seconds = float(meta.get("fit_seconds", 0.0))
        self._restore(tensors)
        self._fitted = True

    def _norm_tensors(self) -> dict[str, np.ndarray]:
        return {
            k: np.asarray(getattr(self, k), dtype=np.float64)
            for k in ("y_mean", "y_std", "x_mean", "x_std", "e_mean", "e_std")
        }

    def config_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self.config)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    # -- hooks -----------------------------------------------------------------------------
    @abstractmethod
    def _train(
        self, yn: torch.Tensor, xn: torch.Tensor, en: torch.Tensor, gen: torch.Generator
    ) -> list[float]:
        """Train on normalised float32 tensors; return the loss per epoch."""

    @abstractmethod
    def _freeze(self, rng: np.random.Generator) -> None:
        """Build the numpy runtime and draw its frozen noise banks."""

    @abstractmethod
    def _raw(self, yn: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Normalised ``(samples (B, N, D), box lower (B, D), box upper (B, D))``."""

    @abstractmethod
    def tensors(self) -> dict[str, np.ndarray]:
        """All learned arrays and banks (with the normalisation) for saving."""

    @abstractmethod
    def _restore(self, tensors: dict[str, np.ndarray]) -> None:
        """Inverse of :meth:`tensors` (normalisation already restored)."""


def _hull(samples: np.ndarray) -> tuple[FloatArray, FloatArray, FloatArray]:
    s = samples.astype(np.float64, copy=False)
    return s, s.min(axis=1), s.max(axis=1)


# ---------------------------------------------------------------------------------------------


class BNNEstimator(PPCEstimator):
    """The paper's PPC: a mean-field Gaussian Bayesian MLP sampled N times per observation."""

    kind = "bnn"
    config_cls = BNNConfig
    presets: ClassVar[dict[str, dict[str, Any]]] = {"paper": {}, "fast": dict(_FAST)}

    def _sizes(self) -> list[int]:
        out = len(self.x_names) + (len(self.e_names) if self.config.predict_env else 0)
        return [len(self.y_names), *self.config.hidden, out]

    def _train(
        self, yn: torch.Tensor, xn: torch.Tensor, en: torch.Tensor, gen: torch.Generator
    ) -> list[float]:
        c: BNNConfig = self.config
        target = torch.cat([xn, en], dim=1) if c.predict_env else xn
        lay, total = _nets.layout(self._sizes())
        mu = _nets.init_flat(lay, total, gen).requires_grad_()
        log_sigma = torch.full((total,), math.log(c.prior_sigma)).requires_grad_()

        def loss_fn(idx: torch.Tensor) -> torch.Tensor:
            out = _nets.bnn_forward_torch(yn[idx], mu, log_sigma, lay, gen)
            mse = torch.nn.functional.mse_loss(out, target[idx])
            return mse + c.kl_weight * _nets.gaussian_kl_mean(mu, log_sigma, c.prior_sigma)

        hist = _nets.minibatch_train(
            [mu, log_sigma], loss_fn, yn.shape[0], c.epochs, c.batch_size, c.lr, gen
        )
        self._mu = mu.detach().numpy().astype(np.float64)
        self._log_sigma = log_sigma.detach().numpy().astype(np.float64)
        return hist

    def _freeze(self, rng: np.random.Generator) -> None:
        widths = self._sizes()[1:]
        self._eps = [rng.standard_normal((self.n_samples, w)) for w in widths]
        self._build()

    def _build(self) -> None:
        lay, _ = _nets.layout(self._sizes())
        self.runtime = _nets.BayesRuntime.build(
            self._mu, self._log_sigma, lay, len(self.x_names), self._eps
        )

    def _raw(self, yn: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        return _hull(self.runtime.forward(yn))

    def tensors(self) -> dict[str, np.ndarray]:
        t = {"mu": self._mu, "log_sigma": self._log_sigma}
        t.update({f"eps{k}": e for k, e in enumerate(self._eps)})
        return {**self._norm_tensors(), **t}

    def _restore(self, tensors: dict[str, np.ndarray]) -> None:
        self._mu = tensors["mu"]
        self._log_sigma = tensors["log_sigma"]
        self._eps = [tensors[f"eps{k}"] for k in range(len(self._sizes()) - 1)]
        self._build()

    def sample_fresh(self, Y: FloatArray, n: int, gen: torch.Generator) -> FloatArray:
        """``(B, n, dx)`` states from ``n`` fresh independent passes (no frozen bank), torch.

        For held-out likelihoods and comparisons; the runtime path uses the frozen bank.
        """
        self._require_fit("sample_fresh")
        lay, _ = _nets.layout(self._sizes())
        yn = torch.from_numpy(((np.asarray(Y) - self.y_mean) / self.y_std).astype(np.float32))
        mu = torch.from_numpy(self._mu.astype(np.float32))
        ls = torch.from_numpy(self._log_sigma.astype(np.float32))
        with torch.inference_mode():
            outs = [_nets.bnn_forward_torch(yn, mu, ls, lay, gen) for _ in range(n)]
        s = torch.stack(outs, dim=1).numpy().astype(np.float64)[..., : len(self.x_names)]
        return np.asarray(s * self.x_std + self.x_mean)


class MCDropoutEstimator(PPCEstimator):
    """MLP trained with dropout; N dropout masks (frozen) give N samples per observation."""

    kind = "mc_dropout"
    config_cls = MCDropoutConfig
    presets: ClassVar[dict[str, dict[str, Any]]] = _BASELINE_PRESETS

    def _sizes(self) -> list[int]:
        return [len(self.y_names), *self.config.hidden, len(self.x_names)]

    def _train(
        self, yn: torch.Tensor, xn: torch.Tensor, en: torch.Tensor, gen: torch.Generator
    ) -> list[float]:
        c: MCDropoutConfig = self.config
        lay, total = _nets.layout(self._sizes())
        flat = _nets.init_flat(lay, total, gen).requires_grad_()

        def loss_fn(idx: torch.Tensor) -> torch.Tensor:
            out = _nets.mlp_forward_torch(yn[idx], flat, lay, c.dropout, gen)
            return torch.nn.functional.mse_loss(out, xn[idx])

        hist = _nets.minibatch_train(
            [flat], loss_fn, yn.shape[0], c.epochs, c.batch_size, c.lr, gen
        )
        self._flat = flat.detach().numpy().astype(np.float64)
        return hist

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


class DeepEnsembleEstimator(PPCEstimator):
    """M independently initialised and shuffled MLPs with Gaussian heads (NLL loss)."""

    kind = "ensemble"
    config_cls = DeepEnsembleConfig
    presets: ClassVar[dict[str, dict[str, Any]]] = _BASELINE_PRESETS

    def _sizes(self) -> list[int]:
        return [len(self.y_names), *self.config.hidden, 2 * len(self.x_names)]

    def _train(
        self, yn: torch.Tensor, xn: torch.Tensor, en: torch.Tensor, gen: torch.Generator
    ) -> list[float]:
        c: DeepEnsembleConfig = self.config
        lay, total = _nets.layout(self._sizes())
        m = c.members
        d = len(self.x_names)
        flat = torch.stack([_nets.init_flat(lay, total, gen) for _ in range(m)]).requires_grad_()

        def loss_fn(idx: torch.Tensor) -> torch.Tensor:
            out = _nets.ensemble_forward_torch(yn[idx], flat, lay, m)
            mean, var = out[..., :d], torch.nn.functional.softplus(out[..., d:]) + 1e-6
            return (0.5 * (torch.log(var) + (xn[idx] - mean) ** 2 / var)).mean() * m

        hist = _nets.minibatch_train(
            [flat], loss_fn, yn.shape[0], c.epochs, c.batch_size, c.lr, gen, members=m
        )
        self._flat = flat.detach().numpy().astype(np.float64)
        return hist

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


class CQREstimator(PPCEstimator):
    """Conformalized quantile regression with a joint (max over columns) score."""

    kind = "cqr"
    config_cls = CQRConfig
    presets: ClassVar[dict[str, dict[str, Any]]] = _BASELINE_PRESETS

    def _sizes(self) -> list[int]:
        return [len(self.y_names), *self.config.hidden, 2 * len(self.x_names)]

    def levels(self) -> tuple[float, float]:
        """Lower and upper quantile levels per column (Bonferroni over the D columns)."""
        a = (1.0 - self.config.nominal_coverage) / len(self.x_names)
        return a / 2.0, 1.0 - a / 2.0

    def _train(
        self, yn: torch.Tensor, xn: torch.Tensor, en: torch.Tensor, gen: torch.Generator
    ) -> list[float]:
        c: CQRConfig = self.config
        lay, total = _nets.layout(self._sizes())
        flat = _nets.init_flat(lay, total, gen).requires_grad_()
        d = len(self.x_names)
        lo_t, hi_t = self.levels()
        tau = torch.tensor([lo_t] * d + [hi_t] * d)

        def loss_fn(idx: torch.Tensor) -> torch.Tensor:
            out = _nets.mlp_forward_torch(yn[idx], flat, lay)
            err = xn[idx].repeat(1, 2) - out
            return torch.maximum(tau * err, (tau - 1.0) * err).mean()

        hist = _nets.minibatch_train(
            [flat], loss_fn, yn.shape[0], c.epochs, c.batch_size, c.lr, gen
        )
        self._flat = flat.detach().numpy().astype(np.float64)
        return hist

    def _freeze(self, rng: np.random.Generator) -> None:
        self._u = rng.random((self.n_samples, len(self.x_names)))
        self._build()

    def _build(self) -> None:
        lay, _ = _nets.layout(self._sizes())
        self._layers = _nets.unflatten(self._flat, lay)

    def _raw(self, yn: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        d = len(self.x_names)
        out = _nets.mlp_forward_np(yn, self._layers)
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


ESTIMATORS: dict[str, type[PPCEstimator]] = {
    cls.kind: cls for cls in (BNNEstimator, MCDropoutEstimator, DeepEnsembleEstimator, CQREstimator)
}


def make_estimator(method: str, preset: str = "default", **overrides: Any) -> PPCEstimator:
    """An unfitted estimator by method name (``bnn``, ``mc_dropout``, ``ensemble``, ``cqr``).

    ``preset="default"`` means ``paper`` for the BNN (its only full-size preset).
    """
    if method not in ESTIMATORS:
        raise ConfigError(f"unknown method {method!r}; known: {', '.join(ESTIMATORS)}")
    cls = ESTIMATORS[method]
    if method == "bnn" and preset == "default":
        preset = "paper"
    return cls.preset(preset, **overrides)
