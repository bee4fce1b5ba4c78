"""Benchmarks of the world alone and of the closed loop with the perfect observer."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from percorr.control import make_batch_controller
from percorr.experiment.grid import scenario_grid
from percorr.experiment.runner import PerfectObs
from percorr.sim.world import World


def median_rate(fn: Callable[[], object], items: int, reps: int) -> float:
    """Items per second of ``fn`` (one warm-up call, then the median over ``reps`` calls)."""
    fn()
    rates = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        rates.append(items / (time.perf_counter() - t0))
    return float(np.median(rates))


def run(quick: bool) -> dict[str, float]:
    """Scene-steps per second with 54 scenes in lockstep.

    ``world_steps_per_s_b54``: dynamics, lead, lane-frame ground truth and safety checks.
    ``closed_loop_steps_per_s_b54_perfect``: the same plus h* and the controllers C1-C3.
    """
    scenarios = scenario_grid()
    world = World(scenarios)
    controls = np.tile(np.array([[0.3, 0.0, 0.0]]), (world.batch, 1))
    n_steps = 20 if quick else 200
    reps = 2 if quick else 5

    def world_only() -> None:
        world.reset(0)
        for _ in range(n_steps):
            world.step(controls)

    ctrl = make_batch_controller([s.controller for s in scenarios])
    obs = PerfectObs()

    def closed_loop() -> None:
        world.reset(0)
        memory = ctrl.init_memory(world.batch, world.set_speed)
        for _ in range(n_steps):
            y, _ = obs.observe(world, False)
            u, memory = ctrl.act(y, world.ego_speed, memory, world.dt)
            world.step(u)

    items = n_steps * world.batch
    return {
        "world_steps_per_s_b54": round(median_rate(world_only, items, reps), 1),
        "closed_loop_steps_per_s_b54_perfect": round(median_rate(closed_loop, items, reps), 1),
    }
