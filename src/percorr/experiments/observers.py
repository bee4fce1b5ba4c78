"""Observer factory by name: ``perfect`` (h*) and ``learned`` (h)."""

from __future__ import annotations

from percorr.errors import ConfigError
from percorr.experiments.runner import Observer, PerfectObs

__all__ = ["OBSERVERS", "make_observer"]

OBSERVERS = ("perfect", "learned")


def make_observer(name: str) -> Observer:
    """Build an observer for the closed loop (learned perception loads the shipped weights)."""
    if name == "perfect":
        return PerfectObs()
    if name == "learned":
        from percorr.perception import LearnedObserver, load_perception

        return LearnedObserver(load_perception())
    raise ConfigError(f"unknown observer {name!r}; known: {', '.join(OBSERVERS)}")
