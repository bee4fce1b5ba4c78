"""Distinct failures: failures at least ``delta`` apart in the unit cube (RMS distance).

:func:`distinct_flags` marks, greedily in order, the failures of points ``(n, d)`` that lie at
least ``delta`` from every earlier distinct one; :func:`_mark_distinct` applies it per sampler
to the evaluation records, on the coordinates of :meth:`SearchSpace.distance_coords`.
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np

from percorr.search.falsify.space import SearchSpace
from percorr.types import FloatArray

DEFAULT_DELTA: Final = 0.1


def distinct_flags(points: FloatArray, failed: np.ndarray, delta: float) -> np.ndarray:
    """``(n,) bool``: which failures are distinct, greedily in order (package docstring).

    ``points (n, d)``: distance coordinates; ``failed (n,) bool``.
    """
    pts = np.asarray(points, dtype=np.float64)
    out = np.zeros(len(pts), dtype=bool)
    kept: list[FloatArray] = []
    for i in np.flatnonzero(failed):
        if all(np.sqrt(np.mean((pts[i] - k) ** 2)) >= delta for k in kept):
            out[i] = True
            kept.append(pts[i])
    return out


def _mark_distinct(records: list[dict[str, Any]], space: SearchSpace, delta: float) -> None:
    by_sampler: dict[str, list[dict[str, Any]]] = {}
    for rec in records:
        by_sampler.setdefault(rec["sampler"], []).append(rec)
    for recs in by_sampler.values():
        recs.sort(key=lambda r: r["simulation"])
        pts = np.array(
            [space.distance_coords(np.array([r[f"u.{d}"] for d in space.names])) for r in recs]
        )
        failed = np.array([r["failure"] for r in recs], dtype=bool)
        flags = distinct_flags(pts, failed, delta)
        for r, f in zip(recs, flags, strict=True):
            r["distinct"] = bool(f)
    rank = {kind: i for i, kind in enumerate(by_sampler)}
    records.sort(key=lambda r: (rank[r["sampler"]], r["simulation"]))
