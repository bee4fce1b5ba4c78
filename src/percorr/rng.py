"""Seeding helpers. Seeds are set only at entry points; everything else takes a generator."""

from __future__ import annotations

import numpy as np


def make_rng(seed: int | np.random.SeedSequence | None) -> np.random.Generator:
    """A PCG64 generator from a seed (``None`` draws fresh entropy)."""
    return np.random.Generator(np.random.PCG64(seed))


def spawn(seed: int, n: int) -> list[np.random.Generator]:
    """``n`` independent generators derived from one seed, stable across runs."""
    children = np.random.SeedSequence(seed).spawn(n)
    return [np.random.Generator(np.random.PCG64(c)) for c in children]


def child_seed(seed: int, *keys: int) -> int:
    """A deterministic 63-bit integer seed derived from ``seed`` and integer keys."""
    ss = np.random.SeedSequence([seed, *keys])
    return int(
        ss.generate_state(2, dtype=np.uint32).astype(np.uint64)
        @ np.array([1, 1 << 32], dtype=np.uint64)
    ) & ((1 << 63) - 1)
