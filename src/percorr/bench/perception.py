"""Benchmarks of the learned perception h: alone, and in the closed loop with 54 scenes."""

from __future__ import annotations

from collections.abc import Callable

import torch

from percorr.bench.sim import median_rate as _median_rate
from percorr.control import make_batch_controller
from percorr.experiment.grid import scenario_grid
from percorr.experiment.observers import make_observer
from percorr.experiment.runner import Observer
from percorr.perception import LearnedObserver, load_perception
from percorr.sim.world import World


def run(quick: bool) -> dict[str, float]:
    """``perception_fps_b54``: frames per second of h (networks + geometry) on a batch of the 54
    grid scenes' camera frames. ``closed_loop_steps_per_s_b54_learned``: scene-steps per second
    of world + renderer + h + controllers C1-C3 with 54 scenes in lockstep;
    ``closed_loop_steps_per_s_b54_corrected`` the same with h corrected by the shipped default
    contract and the paper's C_J (measured in the same run, so their ratio is meaningful).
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
    n_steps = 10 if quick else 100

    def closed_loop(obs: Observer) -> Callable[[], None]:
        hook = getattr(obs, "after_control", None)

        def run_steps() -> None:
            world.reset(0)
            obs.reset(world.batch)
            memory = ctrl.init_memory(world.batch, world.set_speed)
            for _ in range(n_steps):
                y, _ = obs.observe(world, False)
                u, memory = ctrl.act(y, world.ego_speed, memory, world.dt)
                if hook is not None:
                    hook(u, memory, world.dt)
                world.step(u)

        return run_steps

    reps = 2 if quick else 3
    learned = _median_rate(closed_loop(LearnedObserver(h)), n_steps * world.batch, reps)
    corrected_obs = make_observer("corrected")
    corrected = _median_rate(closed_loop(corrected_obs), n_steps * world.batch, reps)
    return {
        "perception_fps_b54": round(fps, 1),
        "closed_loop_steps_per_s_b54_learned": round(learned, 1),
        "closed_loop_steps_per_s_b54_corrected": round(corrected, 1),
        "corrected_to_learned_ratio": round(corrected / learned, 3),
        "perception_threads": float(h.threads or torch.get_num_threads()),
    }
