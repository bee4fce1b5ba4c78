"""Adaptive inflation of the contract's sets at run time, driven by the monitor's evidence.

A calibrated contract covers the true state at its level on data like D. In the closed loop the
car may drive where that does not hold, and the only evidence of a miss the car ever gets is the
monitor's (:class:`~percorr.runtime.monitor.ConsistencyMonitor`): when the new set and the last
one moved through the car's motion are disjoint, at least one of them missed. In the spirit of
adaptive conformal inference (Gibbs and Candès, 2021), which moves the miscoverage level after
every observed miss, :class:`AdaptiveContract` keeps one inflation ``lam`` per scene and, every
step, moves it by

    lam <- clip(lam + gamma * (fired - target), 0, lam_max)

so a firing widens the next sets by ``gamma * (1 - target)`` and each quiet step relaxes them by
``gamma * target``: after one firing the sets are back to the contract's own after
``(1 - target) / target`` quiet steps. Every face moves outward by ``lam`` times the column's
scale (the contract's normalisation, :attr:`SampleSet.scale`: a set's own width would move a
gap set opened to "no lead" by hundreds of metres). ``target`` is the firing rate the car accepts
as normal (misses the monitor sees while the contract conforms at its level); ``gamma = 0`` is
the static contract.

The guarantee is the static one's on data like D; the inflation only widens, so the adapted set
contains the static one, and in the long run the firing rate is held near ``target`` when
``lam_max`` allows it (ACI's long-run bound, with the monitor's detected misses in place of the
misses themselves, which the car cannot see).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from percorr.contracts.sets import Contract, SampleSet
from percorr.errors import ConfigError
from percorr.types import FloatArray, IntArray

__all__ = ["AdaptiveConfig", "AdaptiveContract"]


@dataclass(frozen=True)
class AdaptiveConfig:
    """``gamma`` step, ``target`` accepted firing rate, ``lam_max`` largest inflation (in the
    columns' scales)."""

    gamma: float = 0.5
    target: float = 0.02
    lam_max: float = 1.0

    def __post_init__(self) -> None:
        if not (self.gamma >= 0.0 and 0.0 < self.target < 1.0 and self.lam_max >= 0.0):
            raise ConfigError(
                f"AdaptiveConfig needs gamma >= 0, 0 < target < 1, lam_max >= 0; got {self}"
            )


@dataclass
class AdaptiveContract:
    """A contract whose sets widen after the monitor fires (module docstring); same interface.

    ``monitor`` is read for its ``fired`` flags of the step before; put this contract inside the
    monitored one: ``MonitoredContract(AdaptiveContract(c, cfg, monitor), monitor)``.
    """

    contract: Contract
    config: AdaptiveConfig
    monitor: object
    lam: FloatArray = field(default_factory=lambda: np.zeros(0))
    x_names: tuple[str, ...] = ()
    y_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        self.x_names = tuple(self.contract.x_names)
        self.y_names = tuple(getattr(self.contract, "y_names", ()))
        self._stepped = False
        self.last_grow = np.zeros((0, len(self.x_names)))  # this step's outward move (B, D)

    @property
    def input_domain(self) -> object:
        return getattr(self.contract, "input_domain", None)

    def reset(self, batch: int) -> None:
        self.lam = np.zeros(batch)
        self._stepped = False

    def select(self, rows: IntArray) -> None:
        self.lam = self.lam[rows]

    def predict_set(self, Y: FloatArray, *, calibrated: bool = True) -> SampleSet:
        pset = self.contract.predict_set(Y, calibrated=calibrated)
        b = len(pset)
        if self.lam.shape[0] != b:
            self.reset(b)
        fired = np.asarray(getattr(self.monitor, "fired", np.zeros(0)), dtype=bool)
        if self._stepped and fired.shape == (b,):
            cfg = self.config
            step = cfg.gamma * (fired.astype(np.float64) - cfg.target)
            self.lam = np.clip(self.lam + step, 0.0, cfg.lam_max)
        self._stepped = True
        grow = self.lam[:, None] * np.asarray(pset.scale, dtype=np.float64)[None, :]
        self.last_grow = grow
        if not np.any(self.lam > 0.0):
            return pset
        lo, hi = pset.lower - grow, pset.upper + grow
        return SampleSet(pset.samples, lo, hi, pset.names, pset.scale, pset.quantile, calibrated)
