"""Conformance of predicted sets and split conformal calibration with a joint score.

Joint score of a pair ``(y, x)`` for a box ``[lo(y), hi(y)]`` with per-column scale ``s``::

    score = max_j max(lo_j - x_j, x_j - hi_j) / s_j

i.e. how far (in normalisation units, worst column) ``x`` lies outside the box; negative inside
(minus the normalised distance to the nearest face). With ``n`` calibration scores and
``k = ceil((n + 1) * confidence_level)``, the k-th smallest score ``q`` gives
``P(score(y_test, x_test) <= q) >= confidence_level`` for exchangeable pairs, so the box moved
outward by ``q * s`` on every side (inward if ``q < 0``: an over-wide hull is shrunk) covers the
true state with at least that probability; with continuous scores the coverage is also at most
``confidence_level + 1 / (n + 1)`` on average.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

from percorr.contracts.sets import SampleSet
from percorr.contracts.transform import ContractTransform
from percorr.errors import ConfigError
from percorr.types import BoolArray, FloatArray, IntArray

__all__ = [
    "ConformanceReport",
    "box_score",
    "clopper_pearson",
    "cluster_bootstrap",
    "column_scores",
    "conformal_quantile",
    "conformance",
    "per_column_inflation",
]


def box_score(lower: FloatArray, upper: FloatArray, x: FloatArray, scale: FloatArray) -> FloatArray:
    """``(B,)`` signed joint score of ``x (B, D)`` for boxes ``(B, D)``, scale ``(D,)``."""
    out = np.maximum(lower - x, x - upper) / scale
    return np.asarray(out.max(axis=-1))


def conformal_quantile(scores: FloatArray, confidence_level: float) -> float:
    """The split-conformal quantile: the ``ceil((n+1) * confidence_level)``-th smallest score.

    Raises:
        ConfigError: if ``confidence_level`` is not in (0, 1) or there are too few scores for it
            (``n`` must be at least ``ceil(confidence_level / (1 - confidence_level))``).
    """
    if not 0.0 < confidence_level < 1.0:
        raise ConfigError(f"confidence_level must be in (0, 1), got {confidence_level}")
    s = np.sort(np.asarray(scores, dtype=np.float64).ravel())
    n = s.size
    k = math.ceil((n + 1) * confidence_level - 1e-12)
    if k > n:
        need = math.ceil(confidence_level / (1.0 - confidence_level) - 1e-12)
        raise ConfigError(
            f"{n} calibration pairs are too few for confidence_level {confidence_level} "
            f"(need at least {need})"
        )
    return float(s[k - 1])


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) interval for a binomial proportion ``k / n``."""
    if n <= 0 or not 0 <= k <= n:
        raise ConfigError(f"need 0 <= k <= n and n > 0, got k={k}, n={n}")
    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="exact")
    return float(ci.low), float(ci.high)


@dataclass(frozen=True)
class ConformanceReport:
    """How often the true state lies in its predicted set.

    Attributes:
        n: number of pairs; k: pairs whose true state is inside the box (all columns).
        coverage: ``k / n``; ci_low, ci_high: Clopper-Pearson 95% interval of it.
        per_dim: ``(D,)`` coverage of each column alone.
        per_dim_k: ``(D,)`` pairs covered in each column alone.
        mean_size: mean of :meth:`SampleSet.size` (std units).
        mean_width: ``(D,)`` mean box side per column, state units (opened sides included, at
            their opened value).
        names: column names.
        open_share: ``(D,)`` share of sets whose upper face was opened at a target cap (see
            :mod:`percorr.contracts.transform`; zeros without a transform).
        mean_width_bounded: ``(D,)`` mean side over the sets not opened in that column (NaN if
            every set is open there).
        mean_size_capped: mean geometric-mean side (std units) with opened sides measured only up
            to the cap: a size that is comparable between contracts sharing a transform.
    """

    n: int
    k: int
    coverage: float
    ci_low: float
    ci_high: float
    per_dim: FloatArray
    mean_size: float
    mean_width: FloatArray
    names: tuple[str, ...]
    per_dim_k: IntArray
    open_share: FloatArray
    mean_width_bounded: FloatArray
    mean_size_capped: float

    def summary(self) -> str:
        """One line: ``coverage 0.912 [0.893, 0.929] (912/1000), mean size 0.41 std``."""
        return (
            f"coverage {self.coverage:.3f} [{self.ci_low:.3f}, {self.ci_high:.3f}] "
            f"({self.k}/{self.n}), mean size {self.mean_size:.3g} std"
        )


def conformance(
    pset: SampleSet, X: FloatArray, *, transform: ContractTransform | None = None
) -> ConformanceReport:
    """Conformance of predicted sets ``pset`` (B sets) against true states ``X (B, D)``.

    ``transform`` (the contract's, optional) tells which upper faces were opened at a target cap,
    for ``open_share``, ``mean_width_bounded`` and ``mean_size_capped``.
    """
    X = np.asarray(X, dtype=np.float64)
    if X.shape != pset.lower.shape:
        raise ConfigError(f"true states have shape {X.shape}, sets expect {pset.lower.shape}")
    inside_dim = (pset.lower <= X) & (pset.upper >= X)
    inside = inside_dim.all(axis=1)
    n, k = int(inside.size), int(inside.sum())
    lo, hi = clopper_pearson(k, n)
    widths = pset.widths()
    if transform is not None and transform.target_caps:
        caps = transform.target_caps_vector(pset.names)
        opened = np.isfinite(caps) & (pset.upper >= transform.sentinel)
        capped = np.maximum(np.minimum(pset.upper, caps) - pset.lower, 0.0)
    else:
        opened = np.zeros(widths.shape, dtype=bool)
        capped = widths
    shut = ~opened
    with np.errstate(invalid="ignore"):
        bounded = np.where(shut, widths, 0.0).sum(axis=0) / shut.sum(axis=0)
    size_capped = np.exp(np.mean(np.log(np.maximum(capped / pset.scale, 1e-300)), axis=-1))
    return ConformanceReport(
        n=n,
        k=k,
        coverage=k / n,
        ci_low=lo,
        ci_high=hi,
        per_dim=inside_dim.mean(axis=0),
        mean_size=float(pset.size().mean()),
        mean_width=widths.mean(axis=0),
        names=pset.names,
        per_dim_k=inside_dim.sum(axis=0).astype(np.int64),
        open_share=opened.mean(axis=0),
        mean_width_bounded=np.asarray(bounded, dtype=np.float64),
        mean_size_capped=float(size_capped.mean()),
    )


# ---------------------------------------------------------------------------------------------
# correlated pairs: a cluster bootstrap over groups (episodes)
# ---------------------------------------------------------------------------------------------
def cluster_bootstrap(
    covered: BoolArray,
    groups: IntArray,
    confidence: float = 0.95,
    *,
    n_boot: int = 2000,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile interval of a coverage over pairs that come in groups (episodes).

    Pairs logged along one episode are correlated, so Clopper-Pearson (which treats them as
    independent) is too narrow. The cluster bootstrap resamples whole groups with replacement
    (``n_boot`` times, from ``seed``) and takes the coverage ``sum k_g / sum n_g`` of each
    resample; the interval is its ``(1 -+ confidence) / 2`` percentiles. With one pair per
    group it is the ordinary bootstrap. Needs at least 2 groups.
    """
    cov = np.asarray(covered, dtype=bool).ravel()
    g = np.asarray(groups).ravel()
    if cov.shape != g.shape or cov.size == 0:
        raise ConfigError(f"covered and groups must be (n,) arrays of one length, got {cov.shape}")
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f"confidence must be in (0, 1), got {confidence}")
    _, inverse = np.unique(g, return_inverse=True)
    k_g = np.bincount(inverse, weights=cov.astype(np.float64))
    n_g = np.bincount(inverse).astype(np.float64)
    m = n_g.size
    if m < 2:
        raise ConfigError("a cluster bootstrap needs at least 2 groups")
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, m, size=(n_boot, m))
    rates = k_g[draws].sum(axis=1) / n_g[draws].sum(axis=1)
    a = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(rates, [a, 1.0 - a])
    return float(lo), float(hi)


# ---------------------------------------------------------------------------------------------
# per-column scaling of the box score
# ---------------------------------------------------------------------------------------------
def column_scores(lower: FloatArray, upper: FloatArray, x: FloatArray) -> FloatArray:
    """``(B, D)`` signed per-column scores ``max(lo_j - x_j, x_j - hi_j)``: ``<= q_j`` exactly
    when ``x_j`` lies in the column's interval moved outward by ``q_j``."""
    return np.asarray(np.maximum(lower - x, x - upper))


def per_column_inflation(
    scores: FloatArray, confidence_level: float, scale_rows: BoolArray
) -> tuple[FloatArray, dict[str, list[float] | float | int]]:
    """Per-column inflations ``q (D,)`` from per-column scores ``(n, D)`` (:func:`column_scores`).

    One inflation shared by all columns (the joint score of :func:`box_score`) makes the columns
    whose set is wide for their errors over-covered, to pay for the one that misses most. Here
    each column's score is first put on a common footing: on the rows ``scale_rows`` (a part of
    the calibration pairs set aside for it), its median ``m_j`` and its ``confidence_level``
    quantile give the column's scale ``s_j = quantile_j - m_j``; the normalised joint score
    ``max_j (r_j - m_j) / s_j`` of the other rows is then calibrated as usual (its
    split-conformal quantile ``t``), and column ``j`` is inflated by ``q_j = m_j + t s_j``. The
    set holds the true state exactly when the normalised score is at most ``t``, so the joint
    coverage keeps the split-conformal guarantee (for test pairs exchangeable with the
    calibration rows, given the scale rows), while every column reaches ``t`` at the same
    quantile of its own errors.

    Returns ``q`` and a JSON-ready record (``median``, ``scale``, ``threshold``, counts).
    """
    r = np.asarray(scores, dtype=np.float64)
    sel = np.asarray(scale_rows, dtype=bool)
    if r.ndim != 2 or sel.shape != (r.shape[0],):
        raise ConfigError(f"scores must be (n, D) and scale_rows (n,), got {r.shape}, {sel.shape}")
    a, b = r[sel], r[~sel]
    if a.shape[0] < 2:
        raise ConfigError(f"per-column scaling needs >= 2 scale rows, got {a.shape[0]}")
    med = np.median(a, axis=0)
    spread = np.quantile(a, confidence_level, axis=0) - med
    pos = spread[spread > 1e-12]
    floor = float(pos.min()) if pos.size else 1.0
    spread = np.where(spread > 1e-12, spread, floor)
    t = conformal_quantile(np.max((b - med) / spread, axis=1), confidence_level)
    q = med + t * spread
    record: dict[str, list[float] | float | int] = {
        "median": med.tolist(),
        "scale": spread.tolist(),
        "threshold": t,
        "scale_rows": int(a.shape[0]),
        "calibration_rows": int(b.shape[0]),
    }
    return np.asarray(q, dtype=np.float64), record
