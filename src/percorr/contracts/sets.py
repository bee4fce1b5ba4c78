"""The set ``M^-1(y)`` returned by a contract: N sampled states and their (calibrated) box hull.

Hull choice: the axis-aligned box spanned by the N samples, per dimension, widened on both sides
by the conformal quantile ``q`` measured in normalisation units (the training standard deviation
of each state column); a negative ``q`` shrinks an over-wide hull. This box is the set whose
conformance is measured and guaranteed. The samples are the candidates the corrector chooses
from; after shrinking some may fall outside the box and are then not used
(:meth:`SampleSet.sample_inside`). A box whose lower corner exceeds its upper corner in some
column is empty.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from percorr.errors import ConfigError
from percorr.types import BoolArray, FloatArray

__all__ = ["Contract", "SampleSet"]


@dataclass(frozen=True, eq=False)
class SampleSet:
    """A batch of predicted preimage sets, one per observation.

    Attributes:
        samples: ``(B, N, D) float64`` sampled states, in the units of the state columns.
        lower, upper: ``(B, D) float64`` corners of the box hull (after calibration).
        names: the ``D`` state column names, in order.
        scale: ``(D,) float64`` normalisation unit of each column (its training std).
        quantile: conformal inflation in normalisation units (``0.0`` for the raw hull,
            negative when calibration shrinks the hull).
        calibrated: whether ``quantile`` came from :meth:`conformalize`.
    """

    samples: FloatArray
    lower: FloatArray
    upper: FloatArray
    names: tuple[str, ...]
    scale: FloatArray
    quantile: float = 0.0
    calibrated: bool = False

    def __post_init__(self) -> None:
        b, _n, d = self.samples.shape
        if self.lower.shape != (b, d) or self.upper.shape != (b, d):
            raise ConfigError(
                f"box corners must have shape {(b, d)}, "
                f"got {self.lower.shape} and {self.upper.shape}"
            )
        if len(self.names) != d or self.scale.shape != (d,):
            raise ConfigError(f"need {d} names and a ({d},) scale")

    def __len__(self) -> int:
        return int(self.samples.shape[0])

    @property
    def n_samples(self) -> int:
        """N, the number of samples per observation."""
        return int(self.samples.shape[1])

    def contains(self, x: FloatArray) -> BoolArray:
        """Batched membership in the box hull.

        Args:
            x: ``(B, D)`` one state per set, or ``(B, M, D)`` M states per set.

        Returns:
            ``(B,)`` or ``(B, M)`` bool; boundary points count as inside.
        """
        x = np.asarray(x, dtype=np.float64)
        lo, hi = (
            (self.lower, self.upper) if x.ndim == 2 else (self.lower[:, None], self.upper[:, None])
        )
        return np.asarray(np.all((x >= lo) & (x <= hi), axis=-1))

    def sample_inside(self) -> BoolArray:
        """``(B, N) bool``: samples inside the box (all of them unless ``quantile < 0``)."""
        if self.quantile >= 0.0:
            return np.ones(self.samples.shape[:2], dtype=bool)
        return self.contains(self.samples)

    def widths(self) -> FloatArray:
        """``(B, D)`` side lengths of the box (0 for an empty column), in state units."""
        return np.asarray(np.maximum(self.upper - self.lower, 0.0))

    def volume(self) -> FloatArray:
        """``(B,)`` box volume in the product of the state units."""
        return np.asarray(np.prod(self.widths(), axis=-1))

    def size(self) -> FloatArray:
        """``(B,)`` geometric mean of the side lengths in normalisation units (std units).

        Comparable across columns with different units: a value of 1 means a box whose sides are
        one training standard deviation long on (geometric) average.
        """
        w = np.maximum(self.widths() / self.scale, 1e-300)
        return np.asarray(np.exp(np.mean(np.log(w), axis=-1)))


class Contract(Protocol):
    """Anything that maps observations to preimage sets (every estimator, exact contracts).

    ``predict_set(Y)`` takes ``(B, dy) float64`` observations and returns a :class:`SampleSet`
    over the state columns ``x_names``.
    """

    x_names: tuple[str, ...]

    def predict_set(self, Y: FloatArray, *, calibrated: bool = True) -> SampleSet: ...
