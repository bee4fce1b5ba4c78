"""Settings of one falsification run: samplers, budget and batch per sampler, seed, ``delta``."""

from __future__ import annotations

from dataclasses import dataclass

from percorr.errors import ConfigError
from percorr.search.falsify.distinct import DEFAULT_DELTA
from percorr.search.falsify.samplers import SAMPLERS


@dataclass(frozen=True)
class FalsifyConfig:
    """One falsification run."""

    samplers: tuple[str, ...] = ("random", "ce", "sa", "mab")
    budget: int = 160  # simulations per sampler
    batch: int = 16  # candidates per sampler per round (one lockstep batch)
    seed: int = 0  # sampler seeds and the worlds' render seed
    delta: float = DEFAULT_DELTA  # RMS distance that separates distinct failures

    def __post_init__(self) -> None:
        if not self.samplers:
            raise ConfigError("give at least one sampler")
        unknown = [s for s in self.samplers if s not in SAMPLERS]
        if unknown:
            raise ConfigError(f"unknown sampler(s) {unknown}; known: {', '.join(SAMPLERS)}")
        if len(set(self.samplers)) != len(self.samplers):
            raise ConfigError("each sampler may be named once")
        if self.budget < 1 or self.batch < 1:
            raise ConfigError(f"budget and batch must be >= 1, got {self.budget}, {self.batch}")
        if not self.delta >= 0.0:
            raise ConfigError(f"delta must be >= 0, got {self.delta}")
