"""Benchmark of the camera renderer: frames per second, RGB + depth + labels included."""

from __future__ import annotations

import time

import numpy as np

from percorr.sim.camera import Renderer, Scene, make_scene
from percorr.sim.weather import TEST_WEATHERS, get_weather


def bench_scenes() -> Scene:
    """54 scenes like the evaluation grid: the six test weathers x three road curvatures (a
    straight road and curves of 250 m and 120 m radius) x three lead gaps (12, 30, 60 m)."""
    weathers, curv, gap = [], [], []
    for name in TEST_WEATHERS:
        for k in (0.0, 1.0 / 250.0, -1.0 / 120.0):
            for g in (12.0, 30.0, 60.0):
                weathers.append(get_weather(name))
                curv.append(k)
                gap.append(g)
    n = len(weathers)
    return make_scene(
        weathers,
        curvature=curv,
        lead_gap=gap,
        offset=np.linspace(-0.4, 0.4, n),
        heading=np.linspace(0.03, -0.03, n),
        station=np.linspace(0.0, 500.0, n),
        lead_braking=np.arange(n) % 4 == 0,
    )


def _fps(renderer: Renderer, scene: Scene, reps: int) -> float:
    rng = np.random.default_rng(0)
    renderer.render(scene, rng)  # warm-up
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        renderer.render(scene, rng)
        times.append(time.perf_counter() - t0)
    return len(scene) / float(np.median(times))


def run(quick: bool) -> dict[str, float]:
    """``render_fps_b1``: one scene per call; ``render_fps_b54``: 54 scenes per call (frames/s,
    median over repetitions after a warm-up, default camera 160 x 80)."""
    renderer = Renderer()
    scenes = bench_scenes()
    one = make_scene(get_weather("W3"), lead_gap=30.0, curvature=1.0 / 250.0)
    reps = 5 if quick else 25
    return {
        "render_fps_b1": round(_fps(renderer, one, 4 * reps), 1),
        "render_fps_b54": round(_fps(renderer, scenes, reps), 1),
    }
