"""Group-conditional (Mondrian) split-conformal calibration of a box whose size follows difficulty.

Split conformal calibration (:func:`~percorr.contracts.conformal.conformal_quantile`) holds on
average over the calibration distribution: the contract may cover the easy frames nearly always
and the hard ones far too rarely, and still reach the level. Two changes here make coverage
hold where it is needed:

* **Groups.** The calibration pairs are cut into ``G`` groups by the *size of the raw set* the
  estimator predicts for them (the geometric mean of its normalised column widths), at the
  ``1/G, ..., (G-1)/G`` quantiles of the sizes of the scale rows (below). The size is a
  function of ``y`` alone, so every group is calibrated on its own, and the level holds within
  each group (for test pairs exchangeable with that group's calibration pairs), not only on the
  mixture: the frames the estimator itself finds hard get their own threshold.
* **Normalised score.** With ``score="normalized"`` the per-column miss ``max(lo - x, x - hi)`` is
  divided by the raw half-width ``max((hi - lo) / 2, floor)``, so the inflation is a multiple of
  the raw set's own size: wide where the estimator is unsure, narrow where it is sure.
  ``score="additive"`` keeps the miss in normalisation units.

On top, as in :func:`~percorr.contracts.conformal.per_column_inflation`, every column's score is
put on a common footing on a third of the pairs (its median ``m_j`` and the spread ``s_j`` to its
level quantile), and the joint score ``max_j (r_j - m_j) / s_j`` of the other pairs is calibrated
per group, giving the threshold ``t_g``. A row of group ``g`` is inflated, column ``j``, by
``(m_j + t_g s_j) h_j`` (``h_j`` the half-width for the normalised score, 1 otherwise): the set
holds the target exactly when the row's joint score is at most ``t_g``.

**Clusters.** Pairs logged along one episode share its weather, road and h's mood: they are
not exchangeable one by one, and a contract calibrated over pairs covers the level on average
over episodes while whole episodes (a foggy night, say) fall far short. Given each pair's
cluster (episode) and a ``cluster_level`` ``beta``, a group's threshold is calibrated over
clusters instead: each calibration cluster gives the smallest threshold at which its own pairs
are covered at ``confidence_level`` (the ``ceil(level * n_c)``-th smallest of its scores), and
the threshold is the split-conformal ``beta`` quantile of those. For a new episode exchangeable
with the calibration episodes, the threshold then covers at least ``confidence_level`` of its
pairs with probability at least ``beta``: a statement per episode, not only on average. The
column footing is then set on whole clusters too.

Everything is in the estimator's normalisation units; :class:`GroupCalibration` is a frozen
record that round-trips through JSON (the contract file stores it under ``calibration``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final, Literal

import numpy as np

from percorr.contracts.conformal import conformal_quantile
from percorr.errors import ConfigError
from percorr.types import BoolArray, FloatArray, IntArray

__all__ = ["GroupCalibration", "calibrate_groups", "set_size"]

Score = Literal["additive", "normalized"]
SCORES: Final = ("additive", "normalized")
HALF_WIDTH_FLOOR: Final = 0.05  # [normalisation units] smallest half-width a score divides by
MIN_CLUSTER_PAIRS: Final = 10  # a cluster with fewer pairs in a group gives that group no quantile


def set_size(lower: FloatArray, upper: FloatArray) -> FloatArray:
    """``(B,)`` geometric mean of the box's column widths (normalisation units, floored at 1e-6):
    the quantity the groups are cut on."""
    w = np.maximum(np.asarray(upper) - np.asarray(lower), 1e-6)
    return np.asarray(np.exp(np.mean(np.log(w), axis=-1)))


def _half(lower: FloatArray, upper: FloatArray, score: str, floor: float) -> FloatArray:
    if score == "additive":
        return np.ones_like(np.asarray(lower, dtype=np.float64))
    return np.asarray(np.maximum((np.asarray(upper) - np.asarray(lower)) / 2.0, floor))


@dataclass(frozen=True, eq=False)
class GroupCalibration:
    """Per-group thresholds of a column-scaled box score (see the module docstring).

    Attributes:
        score: ``"additive"`` or ``"normalized"``.
        median, scale: ``(D,)`` column footing (``m_j``, ``s_j``).
        edges: ``(G-1,)`` increasing set sizes that cut the groups (``set_size``).
        thresholds: ``(G,)`` per-group calibrated thresholds ``t_g``.
        counts: ``(G,)`` calibration pairs per group (the scale rows excluded).
        floor: the half-width floor of the normalised score.
        confidence_level: the level each group was calibrated to.
    """

    score: str
    median: FloatArray
    scale: FloatArray
    edges: FloatArray
    thresholds: FloatArray
    counts: IntArray
    floor: float
    confidence_level: float
    cluster_level: float | None = None

    @property
    def n_groups(self) -> int:
        return int(self.thresholds.size)

    def group_of(self, lower: FloatArray, upper: FloatArray) -> IntArray:
        """``(B,)`` group of each raw box."""
        return np.asarray(np.searchsorted(self.edges, set_size(lower, upper), side="left"))

    def inflation(self, lower: FloatArray, upper: FloatArray) -> FloatArray:
        """``(B, D)`` outward move of every face of the raw boxes ``(B, D)``."""
        t = self.thresholds[self.group_of(lower, upper)]
        q = self.median[None, :] + t[:, None] * self.scale[None, :]
        return np.asarray(q * _half(lower, upper, self.score, self.floor))

    def to_dict(self) -> dict[str, Any]:
        return {
            "mode": "groupwise",
            "score": self.score,
            "median": self.median.tolist(),
            "scale": self.scale.tolist(),
            "edges": self.edges.tolist(),
            "thresholds": self.thresholds.tolist(),
            "counts": self.counts.tolist(),
            "floor": self.floor,
            "confidence_level": self.confidence_level,
            "cluster_level": self.cluster_level,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], n_columns: int) -> GroupCalibration:
        """Rebuild from :meth:`to_dict`; raises :class:`ConfigError` on a malformed record."""
        try:
            cal = cls(
                score=str(d["score"]),
                median=np.asarray(d["median"], dtype=np.float64),
                scale=np.asarray(d["scale"], dtype=np.float64),
                edges=np.asarray(d["edges"], dtype=np.float64).reshape(-1),
                thresholds=np.asarray(d["thresholds"], dtype=np.float64).reshape(-1),
                counts=np.asarray(d["counts"], dtype=np.int64).reshape(-1),
                floor=float(d["floor"]),
                confidence_level=float(d["confidence_level"]),
                cluster_level=None if d.get("cluster_level") is None else float(d["cluster_level"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"malformed group calibration record ({exc})") from exc
        cal.check(n_columns)
        return cal

    def check(self, n_columns: int) -> None:
        """Raise :class:`ConfigError` unless every field fits ``n_columns`` state columns."""
        g = self.thresholds.size
        ok = (
            self.score in SCORES
            and self.median.shape == (n_columns,)
            and self.scale.shape == (n_columns,)
            and g >= 1
            and self.edges.shape == (g - 1,)
            and self.counts.shape == (g,)
            and bool(np.all(np.diff(self.edges) >= 0))
            and bool(np.all(self.scale > 0))
            and all(np.all(np.isfinite(a)) for a in (self.median, self.scale, self.thresholds))
            and bool(np.all(np.isfinite(self.edges)))
            and self.floor > 0
            and 0.0 < self.confidence_level < 1.0
            and (self.cluster_level is None or 0.0 < self.cluster_level < 1.0)
        )
        if not ok:
            raise ConfigError(
                f"group calibration does not fit {n_columns} state columns: {self.to_dict()}"
            )


def calibrate_groups(
    lower: FloatArray,
    upper: FloatArray,
    target: FloatArray,
    confidence_level: float,
    scale_rows: BoolArray,
    *,
    n_groups: int = 3,
    score: Score = "normalized",
    floor: float = HALF_WIDTH_FLOOR,
    clusters: IntArray | None = None,
    cluster_level: float | None = None,
    min_cluster: int = MIN_CLUSTER_PAIRS,
) -> GroupCalibration:
    """Calibrate raw boxes ``(n, D)`` against their targets ``(n, D)`` (normalisation units).

    ``scale_rows`` marks the pairs that set the column footing; the others are cut into
    ``n_groups`` groups by raw set size and each group gets its split-conformal threshold at
    ``confidence_level``. Every group needs enough pairs for that level (``conformal_quantile``
    says how many); a :class:`ConfigError` says so otherwise.

    With ``clusters`` (``(n,)`` ids, e.g. episodes) and ``cluster_level``, each group's
    threshold is calibrated over clusters instead of pairs (module docstring, *Clusters*):
    every cluster with at least ``min_cluster`` pairs in the group gives the
    ``confidence_level`` quantile of its own scores, and the threshold is the split-conformal
    ``cluster_level`` quantile of those.
    """
    lo, hi, x = (np.asarray(a, dtype=np.float64) for a in (lower, upper, target))
    sel = np.asarray(scale_rows, dtype=bool)
    if lo.ndim != 2 or lo.shape != hi.shape or lo.shape != x.shape or sel.shape != (lo.shape[0],):
        raise ConfigError(
            f"lower, upper and target must be (n, D) and scale_rows (n,); got {lo.shape}, "
            f"{hi.shape}, {x.shape}, {sel.shape}"
        )
    if score not in SCORES:
        raise ConfigError(f"score must be one of {SCORES}, got {score!r}")
    if isinstance(n_groups, bool) or not isinstance(n_groups, int) or n_groups < 1:
        raise ConfigError(f"n_groups must be an integer >= 1, got {n_groups!r}")
    if not floor > 0:
        raise ConfigError(f"the half-width floor must be > 0, got {floor!r}")
    if sel.sum() < 2 or (~sel).sum() < 1:
        raise ConfigError("calibration needs >= 2 scale rows and some other rows")
    r = np.maximum(lo - x, x - hi) / _half(lo, hi, score, floor)
    med = np.median(r[sel], axis=0)
    spread = np.quantile(r[sel], confidence_level, axis=0) - med
    pos = spread[spread > 1e-12]
    spread = np.where(spread > 1e-12, spread, float(pos.min()) if pos.size else 1.0)
    joint = np.max((r - med) / spread, axis=1)
    size = set_size(lo, hi)
    rest = ~sel
    # the cuts come from the scale rows, so each group's pairs stay exchangeable with its tests
    edges = np.quantile(size[sel], np.arange(1, n_groups) / n_groups) if n_groups > 1 else []
    edges = np.asarray(edges, dtype=np.float64)
    group = np.searchsorted(edges, size, side="left")
    if (clusters is None) != (cluster_level is None):
        raise ConfigError("pass clusters= and cluster_level= together, or neither")
    ids = None if clusters is None else np.asarray(clusters).ravel()
    if ids is not None and ids.shape != (lo.shape[0],):
        raise ConfigError(f"clusters must be ({lo.shape[0]},), got {ids.shape}")
    thresholds, counts = [], []
    for g in range(n_groups):
        m = rest & (group == g)
        try:
            if ids is None or cluster_level is None:
                thresholds.append(conformal_quantile(joint[m], confidence_level))
                counts.append(int(m.sum()))
            else:
                per = _cluster_quantiles(joint[m], ids[m], confidence_level, min_cluster)
                thresholds.append(conformal_quantile(per, float(cluster_level)))
                counts.append(int(per.size))
        except ConfigError as exc:
            raise ConfigError(f"group {g + 1} of {n_groups}: {exc}") from exc
    cal = GroupCalibration(
        score=score,
        median=np.asarray(med, dtype=np.float64),
        scale=np.asarray(spread, dtype=np.float64),
        edges=edges,
        thresholds=np.asarray(thresholds, dtype=np.float64),
        counts=np.asarray(counts, dtype=np.int64),
        floor=float(floor),
        confidence_level=float(confidence_level),
        cluster_level=None if cluster_level is None else float(cluster_level),
    )
    cal.check(lo.shape[1])
    return cal


def _cluster_quantiles(
    scores: FloatArray, ids: IntArray, level: float, min_pairs: int
) -> FloatArray:
    """Per cluster with at least ``min_pairs`` scores, the ``ceil(level * n_c)``-th smallest of
    its scores: the threshold at which that cluster's own coverage reaches ``level``."""
    out = []
    for c in np.unique(ids):
        s = np.sort(scores[ids == c])
        if s.size >= min_pairs:
            out.append(s[max(math.ceil(level * s.size - 1e-12), 1) - 1])
    return np.asarray(out, dtype=np.float64)
