"""Environment inference: the weather's main fields from a window of h's observations.

What is inferred: ``fog_density`` [%], ``precipitation`` [%] and ``sun_altitude_angle`` [deg]
(:data:`ENV_FIELDS`), each with an interval, from the last ``window`` observations
``y = (theta, d_L, d_F)`` of the learned perception h, spaced ``spacing`` seconds apart (D's pair
spacing, 0.3 s). Nothing else is used: no image, no true state.

Why a dedicated estimator rather than the BNN contract's e-outputs. The paper's BNN regresses
``(x, e)`` from one ``y``; a single observation says almost nothing about the weather (a lane
offset of 0.3 m is as likely in clear air as in fog). What the weather changes is *how h
behaves over time*: in dense fog its lane estimate jumps from frame to frame, its detections
flicker, its heading estimate gets noisy. :func:`window_features` measures that on a window, and
a ridge regression maps the features to the three fields. The BNN's e-head can still be read
(:func:`contract_env_samples`, :func:`contract_env_estimate`) and is reported beside it.

Features (:data:`FEATURE_NAMES`, per window of ``K`` observations): the share of "no lead"
readings and of seen/unseen flips; for ``theta`` and ``d_L`` the log of the median, mean and
90th percentile of the absolute second difference (a smooth true motion cancels, h's jitter does
not) and the share of large jumps; the mean ``|theta|`` and ``|d_L|``; for the seen ``d_F`` (capped
at the sensor range) the log median second difference, the share of seen triples, the largest and
the mean distance.

Model and uncertainty (:class:`EnvironmentEstimator`). The fields are normalised by
:data:`ENV_SCALE` (those of :func:`percorr.sim.weather.weather_distance`). The point estimate is
a ridge regression on standardised features. Its errors are measured by **leaving one
environment out** (all windows of one weather): a new weather is the case that matters, and the
windows of one weather are strongly correlated. For each field ``j`` the split-conformal quantile
``q_j`` of the left-out absolute errors at level ``1 - (1 - confidence_level) / 3`` gives the
interval ``ê_j ± q_j`` (clipped to the field's range); by the union bound the box of the three
holds the true ``(fog, rain, sun)`` with probability at least ``confidence_level`` for a new
environment exchangeable with the training ones (marginally over windows). A width that varies
with the features (a regression of the log error) was tried and gave wider boxes at the same
coverage on D, so the widths are constant.

E' and the out-of-E' flag (:class:`EnvironmentRegion`). E' is the **convex hull of the training
environments** in the normalised coordinates ``(fog/100, rain/100, alt/90)``: for D, the hull of
CW01-CW20, the region on which the contract is claimed. A window is flagged *outside E'* when its
whole box lies outside the hull (no environment consistent with the estimate at
``confidence_level`` is in E'; tested exactly by separating axes). For an environment inside E',
the flag is therefore false with probability at least ``confidence_level``. Reported beside it:
``hull_distance``, the signed distance of the point estimate to the hull's facet planes
(negative inside; outside it is a lower bound of the Euclidean distance), and ``nearest``, the
distance to the nearest training environment (``weather_distance`` without its azimuth term).

Online: :class:`EnvironmentMonitor` keeps a ring buffer of the last observations of B scenes and
returns an estimate every step once the window is full (NaN before).

Example::

    >>> est = EnvironmentEstimator().fit(windows, env, groups)   # doctest: +SKIP
    >>> out = est.predict(windows[:5])                          # doctest: +SKIP
    >>> out.mean.shape, out.outside.shape                        # doctest: +SKIP
    ((5, 3), (5,))
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np

from percorr.contracts.conformal import conformal_quantile
from percorr.contracts.dataset import PairDataset
from percorr.errors import ConfigError, NotFittedError
from percorr.types import NO_LEAD_DISTANCE, SENSOR_RANGE, BoolArray, FloatArray, IntArray

__all__ = [
    "ENVIRONMENT_FORMAT",
    "ENV_FIELDS",
    "ENV_LIMITS",
    "ENV_SCALE",
    "FEATURE_NAMES",
    "EnvironmentConfig",
    "EnvironmentEstimate",
    "EnvironmentEstimator",
    "EnvironmentMonitor",
    "EnvironmentRegion",
    "Windows",
    "contract_env_estimate",
    "contract_env_samples",
    "dataset_windows",
    "file_sha256",
    "fit_on_dataset",
    "load_environment_estimator",
    "read_episode_columns",
    "shipped_environment_path",
    "window_features",
]

ENV_FIELDS: Final = ("fog_density", "precipitation", "sun_altitude_angle")
ENV_SCALE: Final = np.array([100.0, 100.0, 90.0])  # [%, %, deg] normalisation per field
ENV_LIMITS: Final = np.array([[0.0, 100.0], [0.0, 100.0], [-90.0, 90.0]])  # ranges per field
ENVIRONMENT_FORMAT: Final = "percorr.environment"
_SCHEMA_VERSION: Final = 1
_SHIPPED: Final = "data/environment/environment.json"

FEATURE_NAMES: Final = (
    "no_lead",
    "flicker",
    "ln_med_theta",
    "ln_med_d_L",
    "ln_mean_theta",
    "ln_mean_d_L",
    "ln_p90_theta",
    "ln_p90_d_L",
    "jump_theta",
    "jump_d_L",
    "abs_theta",
    "abs_d_L",
    "ln_med_d_F",
    "seen_triples",
    "max_d_F",
    "mean_d_F",
)
_EPS_THETA: Final = 1e-4  # [rad] floor inside the logs of theta jitter
_EPS_D_L: Final = 1e-3  # [m] floor inside the logs of d_L jitter
_EPS_D_F: Final = 1e-2  # [m] floor inside the log of d_F jitter (also its value without data)
_JUMP_THETA: Final = 0.05  # [rad] second difference counted as a jump
_JUMP_D_L: Final = 0.3  # [m]


# -- features ----------------------------------------------------------------------------------
def _masked_median(values: FloatArray, mask: BoolArray, empty: float) -> FloatArray:
    """Row-wise median of ``values (B, n)`` over ``mask``; ``empty`` where a row has no entry."""
    v = np.sort(np.where(mask, values, np.inf), axis=1)
    n = mask.sum(axis=1)
    lo = np.take_along_axis(v, np.maximum((n - 1) // 2, 0)[:, None], axis=1)[:, 0]
    hi = np.take_along_axis(v, np.maximum(n // 2, 0)[:, None], axis=1)[:, 0]
    return np.asarray(np.where(n > 0, 0.5 * (lo + hi), empty))


def window_features(Y: FloatArray) -> FloatArray:
    """``(B, K, 3)`` windows of raw observations ``(theta, d_L, d_F)`` -> ``(B, F)`` features.

    ``K >= 4``; ``d_F >= NO_LEAD_DISTANCE / 2`` means "no lead" (the :func:`lead_seen` rule).
    Feature order: :data:`FEATURE_NAMES`.
    """
    Y = np.asarray(Y, dtype=np.float64)
    if Y.ndim != 3 or Y.shape[2] != 3 or Y.shape[1] < 4:
        raise ConfigError(f"windows must have shape (B, K >= 4, 3), got {Y.shape}")
    th, dl, df = Y[..., 0], Y[..., 1], Y[..., 2]
    seen = df < 0.5 * NO_LEAD_DISTANCE
    d2t = np.abs(np.diff(th, 2, axis=1))
    d2l = np.abs(np.diff(dl, 2, axis=1))
    dfc = np.minimum(df, SENSOR_RANGE)
    s3 = seen[:, 2:] & seen[:, 1:-1] & seen[:, :-2]
    d2f = np.abs(np.diff(dfc, 2, axis=1))
    med_f = _masked_median(d2f, s3, 0.0)
    cols = [
        1.0 - seen.mean(axis=1),
        (seen[:, 1:] != seen[:, :-1]).mean(axis=1),
        np.log(np.median(d2t, axis=1) + _EPS_THETA),
        np.log(np.median(d2l, axis=1) + _EPS_D_L),
        np.log(d2t.mean(axis=1) + _EPS_THETA),
        np.log(d2l.mean(axis=1) + _EPS_D_L),
        np.log(np.percentile(d2t, 90, axis=1) + _EPS_THETA),
        np.log(np.percentile(d2l, 90, axis=1) + _EPS_D_L),
        (d2t > _JUMP_THETA).mean(axis=1),
        (d2l > _JUMP_D_L).mean(axis=1),
        np.abs(th).mean(axis=1),
        np.abs(dl).mean(axis=1),
        np.log(med_f + _EPS_D_F),
        s3.mean(axis=1),
        np.where(seen, dfc, 0.0).max(axis=1) / SENSOR_RANGE,
        np.where(seen, dfc, SENSOR_RANGE).mean(axis=1) / SENSOR_RANGE,
    ]
    return np.stack(cols, axis=1)


# -- windows from a data set -------------------------------------------------------------------
@dataclass(frozen=True)
class Windows:
    """Windows cut from a data set, one row per window.

    Attributes:
        Y: ``(n, K, 3)`` observations; E: ``(n, 3)`` the true :data:`ENV_FIELDS` (first pair of
        the window); groups: ``(n,)`` environment id (distinct weather rows of the data set);
        episode: ``(n,)`` episode id; start: ``(n,)`` [s] time of the window's first pair.
    """

    Y: FloatArray
    E: FloatArray
    groups: IntArray
    episode: IntArray
    start: FloatArray

    def __len__(self) -> int:
        return int(self.Y.shape[0])

    def take(self, mask: BoolArray | IntArray) -> Windows:
        """The rows selected by a boolean mask or an index array."""
        return Windows(
            self.Y[mask], self.E[mask], self.groups[mask], self.episode[mask], self.start[mask]
        )


def read_episode_columns(path: str | Path) -> tuple[IntArray, FloatArray]:
    """The ``episode`` and ``time`` [s] columns of a ``percorr collect`` file (row-aligned with
    :func:`~percorr.contracts.load_dataset`)."""
    import pyarrow.parquet as pq

    p = Path(path)
    names = pq.read_schema(str(p)).names
    missing = [c for c in ("episode", "time") if c not in names]
    if missing:
        raise ConfigError(
            f"{p}: columns {missing} are needed to cut windows (files of percorr collect have them)"
        )
    table = pq.read_table(str(p), columns=["episode", "time"])
    return (
        table.column("episode").to_numpy().astype(np.int64),
        table.column("time").to_numpy().astype(np.float64),
    )


def dataset_windows(
    ds: PairDataset,
    episode: IntArray,
    time: FloatArray,
    *,
    window: int,
    spacing: float,
    step: int = 1,
    tolerance: float = 0.06,
) -> Windows:
    """Every window of ``window`` consecutive pairs of one episode, ``step`` pairs apart.

    Pairs must follow each other by ``spacing`` seconds (within ``tolerance``); a sequence is cut
    at any other gap. Environment groups are the distinct rows of ``ds``'s e columns other than
    ``track_id``. Raises :class:`ConfigError` if a field of :data:`ENV_FIELDS` is missing or no
    window fits.
    """
    missing = [c for c in ENV_FIELDS if c not in ds.e_names]
    if missing:
        raise ConfigError(f"the data set lacks environment column(s) {missing}")
    y_cols = [ds.y_names.index(c) for c in ("y_theta", "y_d_L", "y_d_F") if c in ds.y_names]
    if len(y_cols) != 3:
        y_cols = [0, 1, 2]
    Yall = ds.Y[:, y_cols]
    Eall = ds.E[:, [ds.e_names.index(c) for c in ENV_FIELDS]]
    wcols = [j for j, c in enumerate(ds.e_names) if c != "track_id"]
    _, gid = np.unique(np.round(ds.E[:, wcols], 6), axis=0, return_inverse=True)
    episode = np.asarray(episode, dtype=np.int64)
    time = np.asarray(time, dtype=np.float64)
    if episode.shape != (len(ds),) or time.shape != (len(ds),):
        raise ConfigError("episode and time must have one entry per pair")
    out: dict[str, list[Any]] = {k: [] for k in ("Y", "E", "g", "ep", "t")}
    for e in np.unique(episode):
        idx = np.flatnonzero(episode == e)
        idx = idx[np.argsort(time[idx], kind="stable")]
        gaps = np.abs(np.diff(time[idx]) - spacing) > tolerance
        for run in np.split(idx, np.flatnonzero(gaps) + 1):
            for s in range(0, run.size - window + 1, step):
                sel = run[s : s + window]
                out["Y"].append(Yall[sel])
                out["E"].append(Eall[sel[0]])
                out["g"].append(gid[sel[0]])
                out["ep"].append(e)
                out["t"].append(time[sel[0]])
    if not out["Y"]:
        raise ConfigError(
            f"no window of {window} pairs {spacing} s apart fits in the data set "
            "(episodes too short, or a different pair spacing)"
        )
    return Windows(
        np.stack(out["Y"]),
        np.stack(out["E"]),
        np.asarray(out["g"], dtype=np.int64),
        np.asarray(out["ep"], dtype=np.int64),
        np.asarray(out["t"], dtype=np.float64),
    )


# -- E' ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EnvironmentRegion:
    """E': the convex hull of environments ``points (m, 3)`` (:data:`ENV_FIELDS` units), taken in
    the normalised coordinates ``points / ENV_SCALE``. Needs 4 affinely independent points."""

    points: FloatArray
    _axes: FloatArray = field(init=False, repr=False, compare=False)
    _lo: FloatArray = field(init=False, repr=False, compare=False)
    _hi: FloatArray = field(init=False, repr=False, compare=False)
    _facets: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        from scipy.spatial import ConvexHull, QhullError

        pts = np.unique(np.asarray(self.points, dtype=np.float64), axis=0)
        if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
            raise ConfigError(f"E' points must be finite (m, 3), got shape {pts.shape}")
        u = pts / ENV_SCALE
        try:
            hull = ConvexHull(u)
        except (QhullError, ValueError) as exc:
            raise ConfigError(
                f"E' needs at least 4 environments not all in one plane, got {len(pts)}"
            ) from exc
        facets = np.unique(np.round(hull.equations, 12), axis=0)
        # Separating axes of a box and a convex polytope: the hull's facet normals, the box's
        # three axes and the cross products of the hull's edges with those axes.
        edges = []
        for simplex in hull.simplices:
            for a, b in ((0, 1), (1, 2), (2, 0)):
                edges.append(u[simplex[b]] - u[simplex[a]])
        crosses = np.cross(np.asarray(edges)[:, None, :], np.eye(3)[None, :, :]).reshape(-1, 3)
        norm = np.linalg.norm(crosses, axis=1)
        crosses = crosses[norm > 1e-9] / norm[norm > 1e-9, None]
        axes = np.vstack([facets[:, :3], np.eye(3), crosses])
        proj = u @ axes.T
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "_axes", axes)
        object.__setattr__(self, "_lo", proj.min(axis=0))
        object.__setattr__(self, "_hi", proj.max(axis=0))
        object.__setattr__(self, "_facets", facets)

    def hull_distance(self, env: FloatArray) -> FloatArray:
        """``(B,)`` signed distance of points ``(B, 3)`` to the facet planes (normalised units):
        ``<= 0`` inside the hull; outside, a lower bound of the Euclidean distance."""
        u = np.atleast_2d(np.asarray(env, dtype=np.float64)) / ENV_SCALE
        return np.asarray((u @ self._facets[:, :3].T + self._facets[:, 3]).max(axis=1))

    def contains(self, env: FloatArray) -> BoolArray:
        """``(B,)`` whether points ``(B, 3)`` lie in the hull (boundary included)."""
        return np.asarray(self.hull_distance(env) <= 1e-9)

    def box_outside(self, lower: FloatArray, upper: FloatArray) -> BoolArray:
        """``(B,)`` whether each box ``[lower, upper] (B, 3)`` misses the hull entirely."""
        lo = np.atleast_2d(np.asarray(lower, dtype=np.float64)) / ENV_SCALE
        hi = np.atleast_2d(np.asarray(upper, dtype=np.float64)) / ENV_SCALE
        centre, half = 0.5 * (lo + hi), 0.5 * np.abs(hi - lo)
        pc = centre @ self._axes.T
        pr = half @ np.abs(self._axes).T
        sep = (pc - pr > self._hi + 1e-9) | (pc + pr < self._lo - 1e-9)
        return np.asarray(sep.any(axis=1))

    def nearest(self, env: FloatArray) -> FloatArray:
        """``(B,)`` normalised distance of points ``(B, 3)`` to the nearest region point."""
        u = np.atleast_2d(np.asarray(env, dtype=np.float64)) / ENV_SCALE
        p = self.points / ENV_SCALE
        return np.asarray(np.sqrt(((u[:, None, :] - p[None]) ** 2).sum(axis=-1)).min(axis=1))


# -- estimates -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class EnvironmentEstimate:
    """Inferred environments of B windows (units of :data:`ENV_FIELDS`: %, %, deg).

    Attributes:
        mean, lower, upper: ``(B, 3)`` point estimate and interval per field (NaN if not valid).
        outside: ``(B,)`` the interval box lies entirely outside E' (False if not valid).
        hull_distance: ``(B,)`` signed facet distance of ``mean`` to E' (normalised; NaN if not
            valid). nearest: ``(B,)`` distance of ``mean`` to the nearest training environment.
        valid: ``(B,)`` a full window was available.
    """

    mean: FloatArray
    lower: FloatArray
    upper: FloatArray
    outside: BoolArray
    hull_distance: FloatArray
    nearest: FloatArray
    valid: BoolArray

    @staticmethod
    def empty(batch: int) -> EnvironmentEstimate:
        """An all-invalid estimate for ``batch`` scenes."""
        nan3 = np.full((batch, 3), np.nan)
        nan1 = np.full(batch, np.nan)
        no = np.zeros(batch, dtype=bool)
        return EnvironmentEstimate(nan3, nan3.copy(), nan3.copy(), no, nan1, nan1.copy(), no)

    def record(self) -> dict[str, FloatArray]:
        """Float arrays for a step record: ``env_mean``/``env_lower``/``env_upper`` ``(B, 3)``,
        ``env_outside`` ``(B,)`` (1.0 / 0.0, NaN if not valid) and ``env_hull_distance``."""
        outside = np.where(self.valid, self.outside.astype(np.float64), np.nan)
        return {
            "env_mean": self.mean,
            "env_lower": self.lower,
            "env_upper": self.upper,
            "env_outside": outside,
            "env_hull_distance": self.hull_distance,
        }


# -- the estimator -------------------------------------------------------------------------------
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
            p.write_text(json.dumps(self.to_dict(), indent=1, sort_keys=True) + "\n", "utf-8")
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


# -- online --------------------------------------------------------------------------------------
class EnvironmentMonitor:
    """Online inference for B scenes stepping every ``dt`` seconds.

    Keeps the last ``(window - 1) * stride + 1`` observations (``stride = spacing / dt`` steps,
    which must be a whole number) and, every step, estimates from the ``window`` observations
    ``stride`` steps apart that end at the newest one. Only reads the observations it is given.
    """

    def __init__(self, estimator: EnvironmentEstimator, dt: float) -> None:
        if not estimator.is_fitted:
            raise NotFittedError("the monitor needs a fitted EnvironmentEstimator")
        stride = round(estimator.spacing / dt)
        if stride < 1 or abs(stride * dt - estimator.spacing) > 1e-6:
            raise ConfigError(
                f"the estimator's spacing {estimator.spacing} s is not a multiple of dt = {dt} s"
            )
        self.estimator = estimator
        self.dt = float(dt)
        self.stride = int(stride)
        self.length = (estimator.window - 1) * self.stride + 1
        self._buf = np.zeros((self.length, 0, 3))
        self._count = 0
        self.last = EnvironmentEstimate.empty(0)

    def reset(self, batch: int) -> None:
        self._buf = np.zeros((self.length, batch, 3))
        self._count = 0
        self.last = EnvironmentEstimate.empty(batch)

    def update(self, y: FloatArray) -> EnvironmentEstimate:
        """Add this step's observations ``(B, 3)``; the estimate of the latest window."""
        y = np.asarray(y, dtype=np.float64)
        if y.ndim != 2 or y.shape[1] != 3:
            raise ConfigError(f"observations must be (B, 3), got {y.shape}")
        if self._buf.shape[1] != y.shape[0]:
            self.reset(y.shape[0])
        self._buf[self._count % self.length] = y
        self._count += 1
        if self._count < self.length:
            self.last = EnvironmentEstimate.empty(y.shape[0])
            return self.last
        newest = (self._count - 1) % self.length
        idx = (newest - self.stride * np.arange(self.estimator.window - 1, -1, -1)) % self.length
        self.last = self.estimator.predict(self._buf[idx].transpose(1, 0, 2))
        return self.last


# -- the contract's own e-outputs (BNN with predict_env) ------------------------------------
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


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file (recorded in the estimator's info)."""
    h = hashlib.sha256()
    with Path(path).open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def fit_on_dataset(
    ds: PairDataset,
    episode: IntArray,
    time: FloatArray,
    *,
    config: EnvironmentConfig | None = None,
    holdout: float = 0.2,
    seed: int = 0,
    step: int = 1,
) -> tuple[EnvironmentEstimator, Windows, Windows]:
    """Fit on D the documented way; returns ``(estimator, train windows, held-out windows)``.

    Episodes are split per environment: in each environment, ``round(holdout * m)`` of its ``m``
    episodes (at least one when ``m >= 2``), drawn with ``make_rng(seed)``, are held out. The
    estimator is fitted on the windows of the other episodes.
    """
    from percorr.rng import make_rng

    cfg = config if config is not None else EnvironmentConfig()
    if not 0.0 <= holdout < 1.0:
        raise ConfigError(f"holdout must be in [0, 1), got {holdout}")
    gaps = [np.diff(np.sort(time[episode == e])) for e in np.unique(episode)]
    median_gap = float(np.median(np.concatenate(gaps))) if gaps else float("nan")
    if not abs(median_gap - cfg.spacing) <= 0.06:
        raise ConfigError(
            f"the data set's pairs are {median_gap:.3g} s apart, the estimator expects "
            f"{cfg.spacing} s (EnvironmentConfig.spacing)"
        )
    win = dataset_windows(ds, episode, time, window=cfg.window, spacing=cfg.spacing, step=step)
    rng = make_rng(seed)
    held: list[int] = []
    for k in np.unique(win.groups):
        eps = np.unique(win.episode[win.groups == k])
        m = eps.size
        h = min(max(round(holdout * m), 1 if m >= 2 and holdout > 0 else 0), m - 1)
        held.extend(int(e) for e in rng.permutation(eps)[:h])
    out = np.isin(win.episode, np.asarray(held, dtype=np.int64))
    train, test = win.take(~out), win.take(out)
    est = EnvironmentEstimator(cfg).fit(train.Y, train.E, train.groups)
    est.info = {
        "train_windows": len(train),
        "heldout_windows": len(test),
        "heldout_episodes": sorted(held),
        "holdout": holdout,
        "seed": seed,
    }
    return est, train, test
