"""Benchmarks of the learned perception h: alone, and in the closed loop with 54 scenes."""

from __future__ import annotations

import torch

from percorr.control import make_batch_controller
from percorr.experiments.bench_sim import median_rate as _median_rate
from percorr.experiments.grid import scenario_grid
from percorr.perception import LearnedObserver, load_perception
from percorr.sim.world import World


def run(quick: bool) -> dict[str, float]:
    """``perception_fps_b54``: frames per second of h (networks + geometry) on a batch of the 54
    grid scenes' camera frames. ``closed_loop_steps_per_s_b54_learned``: scene-steps per second
    of world + renderer + h + controllers C1-C3 with 54 scenes in lockstep.
    ``perception_threads``: torch threads of the networks' forward pass (h's default: one)."""
    scenarios = scenario_grid()
    world = World(scenarios)
    h = load_perception(camera=world.camera)
    world.reset(0)
    frame = world.render()
    reps = 3 if quick else 15

    def perceive() -> None:
        h.perceive(frame.rgb, frame.depth)

    fps = _median_rate(perceive, world.batch, reps)
    ctrl = make_batch_controller([s.controller for s in scenarios])
    obs = LearnedObserver(h)
    n_steps = 10 if quick else 100

    def closed_loop() -> None:
        world.reset(0)
        obs.reset(world.batch)
        memory = ctrl.init_memory(world.batch, world.set_speed)
        for _ in range(n_steps):
            y, _ = obs.observe(world, False)
            u, memory = ctrl.act(y, world.ego_speed, memory, world.dt)
            world.step(u)

    steps = _median_rate(closed_loop, n_steps * world.batch, 2 if quick else 3)
    return {
        "perception_fps_b54": round(fps, 1),
        "closed_loop_steps_per_s_b54_learned": round(steps, 1),
        "perception_threads": float(h.threads or torch.get_num_threads()),
    }
