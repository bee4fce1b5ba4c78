"""E': the convex hull of the training environments, and the test of an estimate's box against
it (scipy's convex hull, at construction only)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from percorr.contracts.environment.features import ENV_SCALE
from percorr.errors import ConfigError
from percorr.types import BoolArray, FloatArray

__all__ = ["EnvironmentRegion"]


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
