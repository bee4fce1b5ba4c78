"""Benchmark of ``percorr collect``: pairs of D per second, with the default excitation."""

from __future__ import annotations

import time

from percorr.experiment.collect import CollectConfig, collect_run


def run(quick: bool) -> dict[str, float]:
    """``collect_pairs_per_s``: pairs per second (wall clock) of a collection run over the 20
    contract weathers x 3 tracks with the default ratio of 6 run steps per kept pair (60 scenes
    x 150 steps for 1500 pairs; the default D is 120 scenes x 250 steps for 5000 pairs), h on
    every frame. ``collect_pairs_per_cpu_s``: the same per second of this process's CPU time,
    which a busy machine inflates less. ``collect_scene_steps_per_s``: world + renderer + h +
    controllers scene-steps per second in that run. Includes loading h's weights."""
    duration, n_pairs = (1.0, 200) if quick else (7.5, 1500)
    t0, c0 = time.perf_counter(), time.process_time()
    result = collect_run(n_pairs, progress=False, config=CollectConfig(duration=duration))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    steps = result.stats["scenes"] * round(duration / 0.05)
    return {
        "collect_pairs_per_s": round(n_pairs / wall, 1),
        "collect_pairs_per_cpu_s": round(n_pairs / cpu, 1),
        "collect_scene_steps_per_s": round(steps / wall, 1),
    }
