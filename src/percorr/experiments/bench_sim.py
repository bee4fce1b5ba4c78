"""Benchmark: world stepping throughput (dynamics, lead, lane-frame ground truth, safety)."""

from __future__ import annotations

import time

import numpy as np

from percorr.experiments.grid import scenario_grid
from percorr.sim.world import World


def _median_rate(fn: object, items: int, reps: int) -> float:
    assert callable(fn)
    fn()  # warm-up
    rates = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        rates.append(items / (time.perf_counter() - t0))
    return float(np.median(rates))


def run(quick: bool) -> dict[str, float]:
    """``world_steps_per_s_b54``: scene-steps per second, 54 scenes stepped in lockstep."""
    world = World(scenario_grid())
    controls = np.tile(np.array([[0.3, 0.0, 0.0]]), (world.batch, 1))
    n_steps = 20 if quick else 100

    def go() -> None:
        world.reset(0)
        for _ in range(n_steps):
            world.step(controls)

    rate = _median_rate(go, n_steps * world.batch, 2 if quick else 5)
    return {"world_steps_per_s_b54": round(rate, 1)}
