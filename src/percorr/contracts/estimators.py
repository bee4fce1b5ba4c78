"""Preimage perception contract estimators with one lifecycle: fit -> conformalize -> predict_set.

Every estimator maps an observation ``y`` to a :class:`~percorr.contracts.SampleSet`: N sampled
states and the box hull around them. The lifecycle (after MAPIE)::

    est = BNNEstimator.preset("paper")
    est.fit(Y_train, X_train, E_train, rng=make_rng(0))      # returns est
    est.conformalize(Y_cal, X_cal, confidence_level=0.9)     # returns est
    pset = est.predict_set(Y_test)                            # SampleSet, calibrated box
    raw = est.predict_set(Y_test, calibrated=False)           # the uncalibrated hull

Calls out of order raise :class:`~percorr.errors.NotFittedError`. Every estimator carries a
:class:`~percorr.contracts.transform.ContractTransform` (capped "no lead" distance plus a seen
flag on the input, capped true gap on the target; chosen by column name unless given), applied
inside ``fit``, ``conformalize`` and ``predict_set``: callers pass raw y and raw x. All
arithmetic is done in normalised units (training mean and standard deviation per feature and per
target column); ``fit`` is the only step that draws random numbers (weights, shuffles and the
frozen noise banks used for prediction), so ``conformalize`` and ``predict_set`` are
deterministic functions of their inputs. ``fit(..., validation=(Y_val, X_val, E_val))`` records
a validation loss on the state columns every 10 epochs (``val_loss``) and, for presets with
``keep_best``, keeps the weights of the epoch with the lowest one.

Estimators:

* :class:`BNNEstimator` - mean-field Gaussian Bayesian MLP, prior ``N(0, prior_sigma^2)``, outputs
  x and e; samples by local reparameterisation with a frozen noise bank (one batched pass for N
  samples). Preset ``paper`` is the paper's recipe as torchbnn runs it (loss = MSE +
  ``kl_weight`` * per-parameter mean KL, posterior std initialised at the prior's 0.3); preset
  ``default`` is a variational-inference recipe that trains (posterior std initialised small,
  Gaussian likelihood, KL scaled by 1/n as in the ELBO, predicted noise added to the samples,
  state outputs only).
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
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Self

import numpy as np
import torch

from percorr.contracts import _nets
from percorr.contracts.conformal import box_score, conformal_quantile
from percorr.contracts.sets import SampleSet
from percorr.contracts.transform import ContractTransform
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


_FAST = {"hidden": (32, 32), "epochs": 30, "batch_size": 64}
# Presets of the baseline estimators: "paper" trains them with the BNN preset's budget.
_BASELINE_PRESETS: dict[str, dict[str, Any]] = {
    "default": {"keep_best": True},
    "paper": {"epochs": 3000, "lr": 0.01},
    "fast": dict(_FAST),
}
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
VALIDATION_EVERY = 10  # [epochs] between validation-loss evaluations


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
        self.val_loss: list[tuple[int, float]] = []
        self.best_epoch = 0
        self.transform = ContractTransform.identity()
        # Progress and diagnostics: called before training (epoch 0) and after every epoch with
        # (epoch, the live parameter tensors; for the BNN [mu, log_sigma]). Read, do not modify.
        self.epoch_hook: Callable[[int, list[torch.Tensor]], None] | None = None

    def _on_epoch(self, params: list[torch.Tensor]) -> Callable[[int], None] | None:
        hook = self.epoch_hook
        if hook is None:
            return None
        return lambda epoch: hook(epoch, params)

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
        transform: ContractTransform | None = None,
        validation: tuple[FloatArray, FloatArray, FloatArray | None] | None = None,
    ) -> Self:
        """Train on pairs ``Y (n, dy)`` -> ``X (n, dx)`` (and environment ``E (n, de)``).

        ``E`` is an extra regression target of the BNN (``predict_env``); the other estimators
        ignore it. ``rng`` draws the initial weights, the shuffles and the frozen noise banks.
        ``transform``: the input/target maps stored with the contract (default:
        :meth:`ContractTransform.auto` for the column names). ``validation``: optional
        ``(Y_val, X_val, E_val)`` pairs, monitored every 10 epochs (``val_loss``) and used to keep
        the best epoch when the config says ``keep_best``. Returns ``self``. Resets any previous
        calibration.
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
        tf = (
            transform
            if transform is not None
            else ContractTransform.auto(self.y_names, self.x_names)
        )
        tf.check(self.y_names, self.x_names)
        self.transform = tf
        self.feature_names = tf.feature_names(self.y_names)
        F = tf.features(Y, self.y_names)
        T = tf.target(X, self.x_names)
        self.y_mean, self.y_std = _norm(F)
        self.x_mean, self.x_std = _norm(T)
        self.e_mean, self.e_std = _norm(E) if E.shape[1] else (np.zeros(0), np.zeros(0))
        val = None if validation is None else self._normalised_validation(validation)
        gen = _torch_gen(rng)
        t0 = time.perf_counter()
        yn = torch.from_numpy(((F - self.y_mean) / self.y_std).astype(np.float32))
        xn = torch.from_numpy(((T - self.x_mean) / self.x_std).astype(np.float32))
        en = torch.from_numpy(((E - self.e_mean) / self.e_std).astype(np.float32))
        log = self._train(yn, xn, en, gen, val)
        self.fit_seconds = time.perf_counter() - t0
        self.train_loss, self.val_loss, self.best_epoch = log.train, log.val, log.best_epoch
        self._freeze(rng)
        self._fitted = True
        self._q = None
        self.confidence_level = None
        return self

    def _normalised_validation(
        self, validation: tuple[FloatArray, FloatArray, FloatArray | None]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        Yv, Xv, Ev = validation
        Yv = _as_float_2d(Yv, "Y_val", len(self.y_names))
        Xv = _as_float_2d(Xv, "X_val", len(self.x_names))
        m = Yv.shape[0]
        Ev = np.zeros((m, 0)) if Ev is None else _as_float_2d(Ev, "E_val", len(self.e_names))
        if Xv.shape[0] != m or Ev.shape[0] != m or m < 1:
            raise ConfigError("validation Y, X and E need the same number (>= 1) of rows")
        fv = (self.transform.features(Yv, self.y_names) - self.y_mean) / self.y_std
        tv = (self.transform.target(Xv, self.x_names) - self.x_mean) / self.x_std
        ev = (Ev - self.e_mean) / self.e_std if Ev.shape[1] else Ev
        return tuple(torch.from_numpy(a.astype(np.float32)) for a in (fv, tv, ev))  # type: ignore[return-value]

    def features(self, Y: FloatArray) -> FloatArray:
        """``(B, dy)`` raw observations -> ``(B, dy')`` normalised network inputs."""
        self._require_fit("features")
        Y = np.asarray(Y, dtype=np.float64)
        if Y.ndim != 2 or Y.shape[1] != len(self.y_names):
            raise ConfigError(f"Y must have shape (B, {len(self.y_names)}), got {Y.shape}")
        return np.asarray((self.transform.features(Y, self.y_names) - self.y_mean) / self.y_std)

    def conformalize(
        self, Y_cal: FloatArray, X_cal: FloatArray, *, confidence_level: float = 0.9
    ) -> Self:
        """Split conformal calibration of the box on held-out pairs; returns ``self``.

        Sets the signed inflation ``q`` (normalisation units; negative shrinks an over-wide hull)
        so that the held-out coverage of the box is at least ``confidence_level`` for data
        exchangeable with ``(Y_cal, X_cal)``. Scores are computed on the (capped) target; see
        :mod:`percorr.contracts.transform` for why this covers the true state as well.
        """
        self._require_fit("conformalize")
        Y_cal = _as_float_2d(Y_cal, "Y_cal", len(self.y_names))
        X_cal = _as_float_2d(X_cal, "X_cal", len(self.x_names))
        if X_cal.shape[0] != Y_cal.shape[0]:
            raise ConfigError("Y_cal and X_cal need the same number of rows")
        _, lo, hi = self._raw(self.features(Y_cal))
        tn = (self.transform.target(X_cal, self.x_names) - self.x_mean) / self.x_std
        scores = box_score(lo, hi, tn, np.ones(len(self.x_names)))
        self._q = conformal_quantile(scores, confidence_level)
        self.confidence_level = float(confidence_level)
        return self

    def predict_set(self, Y: FloatArray, *, calibrated: bool = True) -> SampleSet:
        """The sets ``M^-1(y)`` for observations ``Y (B, dy)``.

        Args:
            Y: ``(B, dy)`` raw observations, same columns as at ``fit`` (the transform is applied
                here).
            calibrated: move the box faces by the conformal quantile (needs :meth:`conformalize`);
                ``False`` returns the raw hull.

        Upper faces of capped state columns at or above their cap are opened to the transform's
        sentinel, 1000 m for ``d_F`` (see :mod:`percorr.contracts.transform`).
        """
        self._require_fit("predict_set")
        if calibrated and self._q is None:
            raise NotFittedError(
                "predict_set(calibrated=True) needs conformalize() first "
                "(or pass calibrated=False for the raw hull)"
            )
        s, lo, hi = self._raw(self.features(Y))
        q = float(self._q) if calibrated and self._q is not None else 0.0
        sd, mu = self.x_std, self.x_mean
        return SampleSet(
            samples=s * sd + mu,
            lower=(lo - q) * sd + mu,
            upper=self.transform.open_upper((hi + q) * sd + mu, self.x_names),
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
        self.transform = ContractTransform.from_dict(meta.get("transform", {}))
        self.transform.check(self.y_names, self.x_names)
        self.feature_names = self.transform.feature_names(self.y_names)
        self.best_epoch = int(meta.get("best_epoch", 0))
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
        self,
        yn: torch.Tensor,
        xn: torch.Tensor,
        en: torch.Tensor,
        gen: torch.Generator,
        val: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None,
    ) -> _nets.TrainLog:
        """Train on normalised float32 tensors (``val``: normalised validation features, target
        and environment, or ``None``); return the training log."""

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


def _train_flat(
    flat: torch.Tensor,
    loss_fn: Any,
    n: int,
    c: Any,
    gen: torch.Generator,
    val_fn: Any,
    on_epoch: Callable[[int], None] | None,
) -> _nets.TrainLog:
    """:func:`_nets.minibatch_train` on one flat parameter vector with a config's budget."""
    return _nets.minibatch_train(
        [flat],
        loss_fn,
        n,
        c.epochs,
        c.batch_size,
        c.lr,
        gen,
        val_fn=val_fn,
        val_every=VALIDATION_EVERY,
        keep_best=c.keep_best,
        on_epoch=on_epoch,
    )


# ---------------------------------------------------------------------------------------------


class BNNEstimator(PPCEstimator):
    """The paper's PPC: a mean-field Gaussian Bayesian MLP sampled N times per observation."""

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


class CQREstimator(PPCEstimator):
    """Conformalized quantile regression with a joint (max over columns) score."""

    kind = "cqr"
    config_cls = CQRConfig
    presets: ClassVar[dict[str, dict[str, Any]]] = _BASELINE_PRESETS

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

    Every method has the presets ``default`` (what works), ``paper`` and ``fast``; for the BNN,
    ``paper`` is the paper's recipe exactly and ``default`` the recipe that trains (see
    :class:`BNNConfig`).
    """
    if method not in ESTIMATORS:
        raise ConfigError(f"unknown method {method!r}; known: {', '.join(ESTIMATORS)}")
    return ESTIMATORS[method].preset(preset, **overrides)
