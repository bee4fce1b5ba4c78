"""What every contract estimator shares: the fit -> conformalize -> predict_set lifecycle, the
normalisation, the conformal calibration of the box, and helpers for configs and training.

:class:`PPCEstimator` takes raw observations ``Y (n, dy)`` and states ``X (n, dx)`` (and
environment columns ``E (n, de)``), applies the contract's transform, and works in normalised
units (per-column training mean and standard deviation). Subclasses supply the network: training
on float32 tensors, a frozen numpy runtime, and the normalised samples ``(B, N, dx)`` with their
box ``(B, dx)`` per observation.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import Any, ClassVar, Self

import numpy as np
import torch

from percorr.contracts import _nets
from percorr.contracts.conformal import (
    box_score,
    column_scores,
    conformal_quantile,
    per_column_inflation,
)
from percorr.contracts.domain import InputDomain
from percorr.contracts.groupwise import GroupCalibration, calibrate_groups
from percorr.contracts.sets import SampleSet
from percorr.contracts.transform import ContractTransform
from percorr.errors import ConfigError, NotFittedError
from percorr.types import FloatArray, IntArray
from percorr.util.threads import one_blas_thread

__all__ = ["VALIDATION_EVERY", "PPCEstimator"]


def _check_common(hidden: tuple[int, ...], lr: float, epochs: int, batch: int, n: int) -> None:
    if not hidden or any(int(h) < 1 for h in hidden):
        raise ConfigError(f"hidden layer widths must be positive integers, got {hidden}")
    if not (lr > 0 and math.isfinite(lr)):
        raise ConfigError(f"lr must be positive, got {lr}")
    if epochs < 1 or batch < 1:
        raise ConfigError(f"epochs and batch_size must be >= 1, got {epochs} and {batch}")
    if n < 2:
        raise ConfigError(f"n_samples must be >= 2, got {n}")


_FAST = {"hidden": (32, 32), "epochs": 30, "batch_size": 64}
# Presets of the baseline estimators: "paper" trains them with the BNN preset's budget.
_BASELINE_PRESETS: dict[str, dict[str, Any]] = {
    "default": {"keep_best": True},
    "paper": {"epochs": 3000, "lr": 0.01},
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
        # per-column inflations (normalisation units) of conformalize(column_scale="per_column");
        # None: the one inflation _q for every column
        self._q_cols: FloatArray | None = None
        self.column_scaling: dict[str, Any] | None = None
        # group-conditional calibration (conformalize(groups=..., score=...)); None otherwise
        self._calib: GroupCalibration | None = None
        # the range of the training inputs (contracts.domain); None for files that predate it
        self.input_domain: InputDomain | None = None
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
        tf.warn_unhandled(Y, self.y_names, X, self.x_names)
        self._warn_unused(E, validation)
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
        self.input_domain = InputDomain.from_data(Y, self.y_names)
        self._q = None
        self._q_cols = None
        self._calib = None
        self.column_scaling = None
        self.confidence_level = None
        return self

    def _warn_unused(self, E: FloatArray, validation: object) -> None:
        """Say so when ``E`` or the ``keep_best`` setting would silently do nothing."""
        if E.shape[1] and not getattr(self.config, "predict_env", False):
            warnings.warn(
                f"the {self.kind} estimator does not use the environment columns E "
                f"{list(self.e_names)}: the set depends on y alone (only the BNN with "
                "predict_env=True regresses E, as an extra output)",
                UserWarning,
                stacklevel=3,
            )
        if getattr(self.config, "keep_best", False) and validation is None:
            warnings.warn(
                f"keep_best=True keeps the best validation epoch, but no validation= pairs "
                f"were given: the {self.kind} estimator keeps its last epoch",
                UserWarning,
                stacklevel=3,
            )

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
        self,
        Y_cal: FloatArray,
        X_cal: FloatArray,
        *,
        confidence_level: float = 0.9,
        column_scale: str = "shared",
        scale_fraction: float = 1.0 / 3.0,
        rng: np.random.Generator | None = None,
        groups: int = 1,
        score: str = "additive",
        clusters: IntArray | None = None,
        cluster_level: float | None = None,
    ) -> Self:
        """Split conformal calibration of the box on held-out pairs; returns ``self``.

        Sets the signed inflation ``q`` (normalisation units; negative shrinks an over-wide hull)
        so that the held-out coverage of the box is at least ``confidence_level`` for data
        exchangeable with ``(Y_cal, X_cal)``. Scores are computed on the (capped) target; see
        :mod:`percorr.contracts.transform` for why this covers the true state as well.

        ``column_scale="shared"`` (default): one inflation for every column (the joint box
        score). ``"per_column"``: each column's score is normalised first, on a random
        ``scale_fraction`` of the pairs (drawn with ``rng``), and the rest calibrates, so that no
        column is over-covered to pay for another
        (:func:`~percorr.contracts.conformal.per_column_inflation`).

        ``groups > 1`` or ``score="normalized"`` (both need ``column_scale="per_column"``):
        group-conditional calibration, ``groups`` groups cut by the raw set's size, each with its
        own threshold, and with ``score="normalized"`` an inflation proportional to the raw
        set's half-width (:mod:`percorr.contracts.groupwise`).

        ``clusters`` (``(n,)`` ids of the calibration pairs' episodes) with ``cluster_level``
        ``beta``: each threshold is calibrated over episodes, so that a new episode like the
        calibration ones has at least ``confidence_level`` of its pairs covered with probability
        ``beta`` (needs ``column_scale="per_column"``; the column scales are then set on whole
        episodes, a ``scale_fraction`` of them).
        """
        self._require_fit("conformalize")
        Y_cal = _as_float_2d(Y_cal, "Y_cal", len(self.y_names))
        X_cal = _as_float_2d(X_cal, "X_cal", len(self.x_names))
        if X_cal.shape[0] != Y_cal.shape[0]:
            raise ConfigError("Y_cal and X_cal need the same number of rows")
        if column_scale not in ("shared", "per_column"):
            raise ConfigError(
                f"column_scale must be 'shared' or 'per_column', got {column_scale!r}"
            )
        grouped = groups != 1 or score != "additive" or cluster_level is not None
        if grouped and column_scale != "per_column":
            raise ConfigError(
                "groups > 1, score='normalized' or cluster_level calibrate per column: pass "
                "column_scale='per_column' as well"
            )
        if (clusters is None) != (cluster_level is None):
            raise ConfigError("pass clusters= (episode ids) and cluster_level= together")
        _, lo, hi = self._raw_rows(self.features(Y_cal))
        tn = (self.transform.target(X_cal, self.x_names) - self.x_mean) / self.x_std
        self._calib = None
        if column_scale == "per_column":
            if rng is None or not 0.0 < scale_fraction < 1.0:
                raise ConfigError(
                    "column_scale='per_column' needs rng= and 0 < scale_fraction < 1 (the "
                    "share of the calibration pairs that sets the column scales)"
                )
            n = Y_cal.shape[0]
            rows = np.zeros(n, dtype=bool)
            if clusters is None:
                rows[rng.permutation(n)[: round(scale_fraction * n)]] = True
            else:
                ids = np.asarray(clusters).ravel()
                if ids.shape != (n,):
                    raise ConfigError(f"clusters must be ({n},) episode ids, got {ids.shape}")
                uniq = np.unique(ids)
                rows = np.isin(ids, rng.permutation(uniq)[: round(scale_fraction * uniq.size)])
        if grouped:
            cal = calibrate_groups(
                lo,
                hi,
                tn,
                confidence_level,
                rows,
                n_groups=groups,
                score=score,  # type: ignore[arg-type]
                clusters=clusters,
                cluster_level=cluster_level,
            )
            self._calib = cal
            self._q = float(cal.thresholds.max())
            self._q_cols = None
            self.column_scaling = cal.to_dict()
        elif column_scale == "per_column":
            q_cols, record = per_column_inflation(column_scores(lo, hi, tn), confidence_level, rows)
            self._q = float(q_cols.max())
            self._q_cols = q_cols
            self.column_scaling = {"mode": "per_column", **record}
        else:
            scores = box_score(lo, hi, tn, np.ones(len(self.x_names)))
            self._q = conformal_quantile(scores, confidence_level)
            self._q_cols = None
            self.column_scaling = None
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
        s, lo, hi = self._raw_rows(self.features(Y))
        q: float | FloatArray = float(self._q) if calibrated and self._q is not None else 0.0
        if calibrated and self._q_cols is not None:
            q = self._q_cols
        if calibrated and self._calib is not None:
            q = self._calib.inflation(lo, hi)
        sd, mu = self.x_std, self.x_mean
        return SampleSet(
            samples=s * sd + mu,
            lower=(lo - q) * sd + mu,
            upper=self.transform.open_upper((hi + q) * sd + mu, self.x_names),
            names=self.x_names,
            scale=sd,
            quantile=q if isinstance(q, float) else float(np.min(q)),
            calibrated=bool(calibrated),
        )

    # -- state -----------------------------------------------------------------------------
    @property
    def is_fitted(self) -> bool:
        return self._fitted

    @property
    def quantile(self) -> float | None:
        """Conformal inflation in normalisation units (``None`` before calibration; with
        per-column scaling the largest column's, see :attr:`column_quantiles`)."""
        return self._q

    @property
    def column_quantiles(self) -> FloatArray | None:
        """``(D,)`` per-column inflations (normalisation units), or ``None`` when one
        inflation serves every column."""
        return None if self._q_cols is None else self._q_cols.copy()

    @property
    def calibration(self) -> GroupCalibration | None:
        """The group-conditional calibration, or ``None`` for a shared or per-column one."""
        return self._calib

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
        cols = meta.get("column_quantiles")
        self._q_cols = None if cols is None else np.asarray(cols, dtype=np.float64)
        self.column_scaling = meta.get("column_scaling")
        dom = meta.get("input_domain")
        self.input_domain = None if dom is None else InputDomain.from_dict(dom)
        grouped = meta.get("calibration")
        self._calib = (
            None if grouped is None else GroupCalibration.from_dict(grouped, len(self.x_names))
        )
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

    # True when :meth:`_raw` already computes every observation on its own (a stack of
    # per-observation matrix products), so that one call over a batch gives each observation's
    # set to the last bit as a call on it alone (tested in tests/experiment/test_independence.py).
    _rows_independent: ClassVar[bool] = False

    @abstractmethod
    def _raw(self, yn: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Normalised ``(samples (B, N, D), box lower (B, D), box upper (B, D))``."""

    def _raw_rows(self, yn: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`_raw` one observation at a time, on one BLAS thread: each set is then the
        same to the last bit whatever the other observations of the batch, their order, their
        number and the machine's thread setting (a batched matrix product's last bits depend
        on the row's place in the batch and on the threads sharing it)."""
        if yn.shape[0] == 0:
            return self._raw(yn)
        with one_blas_thread():
            if self._rows_independent or yn.shape[0] == 1:
                return self._raw(yn)
            parts = [self._raw(yn[i : i + 1]) for i in range(yn.shape[0])]
        return (
            np.concatenate([p[0] for p in parts]),
            np.concatenate([p[1] for p in parts]),
            np.concatenate([p[2] for p in parts]),
        )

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
