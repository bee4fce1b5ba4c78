"""The environment estimator: a ridge regression of the window features with split-conformal
intervals calibrated by leaving one environment out, its file format and the shipped one."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from percorr.contracts.conformal import conformal_quantile
from percorr.contracts.environment.estimate import EnvironmentEstimate
from percorr.contracts.environment.features import (
    ENV_FIELDS,
    ENV_LIMITS,
    ENV_SCALE,
    ENVIRONMENT_FORMAT,
    FEATURE_NAMES,
    window_features,
)
from percorr.contracts.environment.region import EnvironmentRegion
from percorr.errors import ConfigError, NotFittedError
from percorr.types import FloatArray, IntArray
from percorr.util.files import file_sha256, write_json

__all__ = [
    "EnvironmentConfig",
    "EnvironmentEstimator",
    "file_sha256",
    "load_environment_estimator",
    "shipped_environment_path",
]

_SCHEMA_VERSION: Final = 1
_SHIPPED: Final = "data/environment/environment.json"


@dataclass(frozen=True)
class EnvironmentConfig:
    """Hyper-parameters of :class:`EnvironmentEstimator`.

    ``window`` observations ``spacing`` seconds apart make a window (20 x 0.3 s = a 6 s window,
    D's pair spacing); ``ridge`` is the L2 penalty of the regression (standardised features);
    ``confidence_level`` that of the joint interval box.
    """

    window: int = 20
    spacing: float = 0.3  # [s]
    ridge: float = 100.0
    confidence_level: float = 0.9

    def __post_init__(self) -> None:
        if self.window < 4:
            raise ConfigError(f"window must be >= 4 observations, got {self.window}")
        if not (math.isfinite(self.spacing) and self.spacing > 0):
            raise ConfigError(f"spacing must be positive, got {self.spacing}")
        if not (math.isfinite(self.ridge) and self.ridge >= 0):
            raise ConfigError(f"ridge must be >= 0, got {self.ridge}")
        if not 0.0 < self.confidence_level < 1.0:
            raise ConfigError(f"confidence_level must be in (0, 1), got {self.confidence_level}")


@dataclass(frozen=True)
class _Ridge:
    """``y = ((x - mean) / std) @ coef + intercept`` for features ``(n, F)``."""

    mean: FloatArray
    std: FloatArray
    coef: FloatArray
    intercept: FloatArray

    @staticmethod
    def fit(X: FloatArray, T: FloatArray, lam: float) -> _Ridge:
        mean = X.mean(axis=0)
        std = X.std(axis=0)
        std = np.where(std > 1e-12, std, 1.0)
        Xn = (X - mean) / std
        t0 = T.mean(axis=0)
        A = Xn.T @ Xn + lam * np.eye(X.shape[1])
        coef = np.linalg.solve(A, Xn.T @ (T - t0))
        return _Ridge(mean, std, coef, t0)

    def predict(self, X: FloatArray) -> FloatArray:
        return np.asarray(((X - self.mean) / self.std) @ self.coef + self.intercept)

    def to_dict(self) -> dict[str, Any]:
        return {k: np.asarray(v).tolist() for k, v in asdict(self).items()}

    @staticmethod
    def from_dict(d: Mapping[str, Any], n_features: int, n_targets: int) -> _Ridge:
        r = _Ridge(*(np.asarray(d[k], dtype=np.float64) for k in _RIDGE_KEYS))
        shapes = {
            "mean": (n_features,),
            "std": (n_features,),
            "coef": (n_features, n_targets),
            "intercept": (n_targets,),
        }
        for k, shape in shapes.items():
            if getattr(r, k).shape != shape:
                raise ConfigError(f"ridge {k} has shape {getattr(r, k).shape}, expected {shape}")
        return r


_RIDGE_KEYS: Final = ("mean", "std", "coef", "intercept")


class EnvironmentEstimator:
    """Infers :data:`ENV_FIELDS` with an interval from windows of h's observations.

    Lifecycle: ``fit(windows, env, groups)`` (returns ``self``), then ``predict(windows)``.
    After ``fit``, :attr:`cv` holds the leave-one-environment-out metrics on the training data
    (per-field MAE, box coverage, mean width) and :attr:`region` is E'.
    """

    def __init__(self, config: EnvironmentConfig | None = None) -> None:
        self.config = config if config is not None else EnvironmentConfig()
        self._mean: _Ridge | None = None
        self.quantile: FloatArray | None = None  # (3,) conformal quantile per field
        self.region: EnvironmentRegion | None = None
        self.cv: dict[str, Any] = {}
        self.info: dict[str, Any] = {}

    @property
    def is_fitted(self) -> bool:
        return self._mean is not None

    @property
    def window(self) -> int:
        return int(self.config.window)

    @property
    def spacing(self) -> float:
        return float(self.config.spacing)

    @property
    def field_level(self) -> float:
        """Confidence level of each field's interval: ``1 - (1 - confidence_level) / 3``, so that
        the box holds all three fields with at least ``confidence_level`` (Bonferroni)."""
        return 1.0 - (1.0 - self.config.confidence_level) / len(ENV_FIELDS)

    def fit(self, windows: FloatArray, env: FloatArray, groups: IntArray) -> EnvironmentEstimator:
        """Fit on windows ``(n, K, 3)`` with true environments ``env (n, 3)`` and environment ids
        ``groups (n,)`` (at least 4 distinct environments spanning a volume)."""
        W = np.asarray(windows, dtype=np.float64)
        if W.ndim != 3 or W.shape[1] != self.window:
            raise ConfigError(f"windows must be (n, {self.window}, 3), got {W.shape}")
        E = np.asarray(env, dtype=np.float64)
        g = np.asarray(groups)
        if E.shape != (W.shape[0], 3) or g.shape != (W.shape[0],):
            raise ConfigError("env must be (n, 3) and groups (n,) for n windows")
        ids = np.unique(g)
        if ids.size < 4:
            raise ConfigError(f"need windows from at least 4 environments, got {ids.size}")
        X = window_features(W)
        T = E / ENV_SCALE
        lam = self.config.ridge
        # Leave one environment out: the errors on a weather the regression has not seen.
        lo_lim, hi_lim = ENV_LIMITS[:, 0] / ENV_SCALE, ENV_LIMITS[:, 1] / ENV_SCALE
        pred = np.empty_like(T)
        for k in ids:
            out = g == k
            fit = _Ridge.fit(X[~out], T[~out], lam)
            pred[out] = np.clip(fit.predict(X[out]), lo_lim, hi_lim)
        scores = np.abs(T - pred)
        level = self.field_level
        self.quantile = np.array([conformal_quantile(scores[:, j], level) for j in range(3)])
        self._mean = _Ridge.fit(X, T, lam)
        self.region = EnvironmentRegion(np.unique(E, axis=0))
        # Cross-validated metrics (field units), each environment weighted equally.
        err = scores * ENV_SCALE
        inside = np.all(scores <= self.quantile, axis=1)
        width = 2.0 * self.quantile * ENV_SCALE
        self.cv = {
            "environments": int(ids.size),
            "windows": int(W.shape[0]),
            "mae": dict(zip(ENV_FIELDS, _group_mean(err, g).tolist(), strict=True)),
            "mae_constant": dict(
                zip(ENV_FIELDS, _constant_mae(T, g).tolist(), strict=True)
            ),  # predicting the mean of the other environments: the floor to beat
            "box_coverage": float(_group_mean(inside[:, None].astype(float), g)[0]),
            "width": dict(zip(ENV_FIELDS, width.tolist(), strict=True)),
        }
        return self

    def predict(self, windows: FloatArray) -> EnvironmentEstimate:
        """Estimates for windows ``(B, K, 3)`` of raw observations (all valid)."""
        if self._mean is None or self.quantile is None:
            raise NotFittedError("predict() needs fit() first")
        assert self.region is not None
        W = np.asarray(windows, dtype=np.float64)
        if W.ndim != 3 or W.shape[1] != self.window:
            raise ConfigError(f"windows must be (B, {self.window}, 3), got {W.shape}")
        X = window_features(W)
        lo_lim, hi_lim = ENV_LIMITS[:, 0], ENV_LIMITS[:, 1]
        mean = np.clip(self._mean.predict(X) * ENV_SCALE, lo_lim, hi_lim)
        half = np.broadcast_to(self.quantile * ENV_SCALE, mean.shape)
        return _estimate(mean, mean - half, mean + half, self.region)

    # -- files ---------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (what :meth:`save` writes)."""
        if self._mean is None or self.quantile is None or self.region is None:
            raise NotFittedError("only a fitted estimator can be saved")
        return {
            "format": ENVIRONMENT_FORMAT,
            "schema_version": _SCHEMA_VERSION,
            "fields": list(ENV_FIELDS),
            "features": list(FEATURE_NAMES),
            "config": asdict(self.config),
            "quantile": np.asarray(self.quantile).tolist(),
            "mean_model": self._mean.to_dict(),
            "region": np.asarray(self.region.points).tolist(),
            "cv": self.cv,
            "info": self.info,
        }

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> EnvironmentEstimator:
        """Inverse of :meth:`to_dict`; raises :class:`ConfigError` on a malformed value."""
        if not isinstance(d, Mapping) or d.get("format") != ENVIRONMENT_FORMAT:
            raise ConfigError(f"not an environment estimator (format {ENVIRONMENT_FORMAT!r})")
        if d.get("schema_version") != _SCHEMA_VERSION:
            raise ConfigError(f"unsupported schema_version {d.get('schema_version')!r}")
        if list(d.get("fields", [])) != list(ENV_FIELDS) or list(d.get("features", [])) != list(
            FEATURE_NAMES
        ):
            raise ConfigError("the file's fields or features differ from this version's")
        try:
            est = EnvironmentEstimator(EnvironmentConfig(**dict(d["config"])))
            nf, nt = len(FEATURE_NAMES), len(ENV_FIELDS)
            est._mean = _Ridge.from_dict(d["mean_model"], nf, nt)
            q = np.asarray(d["quantile"], dtype=np.float64)
            if q.shape != (nt,) or not np.all(np.isfinite(q)):
                raise ConfigError(f"quantile must be {nt} finite numbers, got {d['quantile']!r}")
            est.quantile = q
            est.region = EnvironmentRegion(np.asarray(d["region"], dtype=np.float64))
            est.cv = dict(d.get("cv", {}))
            est.info = dict(d.get("info", {}))
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, ConfigError):
                raise
            raise ConfigError(f"malformed environment estimator ({exc!r})") from exc
        return est

    def save(self, path: str | Path) -> Path:
        """Write the estimator as JSON (a few kB)."""
        p = Path(path)
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            write_json(p, self.to_dict(), indent=1, sort_keys=True)
        except OSError as exc:
            raise ConfigError(f"cannot write {p} ({exc})") from exc
        return p

    @staticmethod
    def load(path: str | Path) -> EnvironmentEstimator:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"environment estimator file not found: {p}")
        try:
            d = json.loads(p.read_text("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{p}: not valid JSON ({exc})") from exc
        try:
            return EnvironmentEstimator.from_dict(d)
        except ConfigError as exc:
            raise ConfigError(f"{p}: {exc}") from exc


def _group_mean(values: FloatArray, groups: IntArray) -> FloatArray:
    """``(d,)`` mean over groups of the per-group means of ``values (n, d)``."""
    return np.asarray(np.mean([values[groups == k].mean(axis=0) for k in np.unique(groups)], 0))


def _constant_mae(T: FloatArray, groups: IntArray) -> FloatArray:
    """Leave-one-environment-out MAE (field units) of predicting the others' mean."""
    err = np.empty_like(T)
    for k in np.unique(groups):
        out = groups == k
        err[out] = np.abs(T[out] - T[~out].mean(axis=0))
    return _group_mean(err * ENV_SCALE, groups)


def _estimate(
    mean: FloatArray, lower: FloatArray, upper: FloatArray, region: EnvironmentRegion
) -> EnvironmentEstimate:
    lo_lim, hi_lim = ENV_LIMITS[:, 0], ENV_LIMITS[:, 1]
    lower = np.clip(lower, lo_lim, hi_lim)
    upper = np.clip(upper, lo_lim, hi_lim)
    b = mean.shape[0]
    return EnvironmentEstimate(
        mean=mean,
        lower=lower,
        upper=upper,
        outside=region.box_outside(lower, upper),
        hull_distance=region.hull_distance(mean),
        nearest=region.nearest(mean),
        valid=np.ones(b, dtype=bool),
    )


def shipped_environment_path() -> Path:
    """Path of the estimator shipped with the package (fitted on D; see its ``info``)."""
    from importlib import resources

    return Path(str(resources.files("percorr").joinpath(_SHIPPED)))


def load_environment_estimator(path: str | Path | None = None) -> EnvironmentEstimator:
    """The shipped estimator (``path=None``) or one saved with :meth:`EnvironmentEstimator.save`."""
    return EnvironmentEstimator.load(shipped_environment_path() if path is None else path)
