"""Batch-invariant numerics of h's network pass: the ways to run it, side by side in one run.

A scene's outcome must not depend on its batch-mates, so h's outputs for a frame must be the same
to the last bit whatever the batch around it, its position there, and the thread count. Torch's
convolution kernels pick their algorithm by batch size, so one forward of a varying batch is not
invariant. The options measured here, on the 54 grid scenes' frames:

* ``torch_batch``: one forward of the whole batch (what percorr did before);
* ``torch_frame``: one forward per frame;
* ``torch_chunk<k>``: forwards of fixed ``k``-frame chunks, the last one padded with blank frames;
* ``onnx``: the fused network exported to ONNX (opset 17) and run by ONNX Runtime on one
  intra-op thread, as h runs (:mod:`percorr.perception.onnx_runtime`).

Per option: milliseconds for 54, 9 and 1 frames (``_b54_ms``, ``_b9_ms``, ``_b1_ms``; 9 is about
how many scenes are left once h's failures have ended), ``_invariant`` (1 when every random
subset, in random order, of sizes 1 to 53 gave the same outputs to the bit as the same frames
in the full batch) and ``_threads_invariant`` (1 when two torch / ONNX Runtime threads gave the
same outputs as one).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial

import numpy as np
import torch

from percorr.experiment.grid import scenario_grid
from percorr.perception import LearnedPerception, load_perception
from percorr.perception.onnx_runtime import OnnxNetworks
from percorr.sim.world import World

Outputs = tuple[np.ndarray, np.ndarray]
Runner = Callable[[np.ndarray], Outputs]


def _ms(fn: Callable[[], object], reps: int) -> float:
    fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1000.0 * float(np.median(ts))


def _max_diff(a: Outputs, b: Outputs) -> float:
    return max(float(np.abs(a[0] - b[0]).max()), float(np.abs(a[1] - b[1]).max()))


def _invariant(run: Runner, frames: np.ndarray, rng: np.random.Generator, trials: int) -> bool:
    full = run(frames)
    n = frames.shape[0]
    for k in rng.integers(1, n, size=trials):
        rows = rng.permutation(n)[: int(k)]
        part = run(frames[rows])
        if _max_diff(part, (full[0][rows], full[1][rows])) != 0.0:
            return False
    return True


def _torch_runner(net: torch.nn.Module, chunk: int | None) -> Runner:
    def forward(img: np.ndarray) -> Outputs:
        with torch.inference_mode():
            det, lane = net(torch.from_numpy(np.ascontiguousarray(img)))
        return det.numpy().copy(), lane.numpy().copy()

    def run(img: np.ndarray) -> Outputs:
        if chunk is None:
            return forward(img)
        n = img.shape[0]
        pad = (-n) % chunk
        if pad:
            img = np.concatenate([img, np.zeros((pad, *img.shape[1:]), img.dtype)])
        parts = [forward(img[i : i + chunk]) for i in range(0, img.shape[0], chunk)]
        return np.concatenate([p[0] for p in parts])[:n], np.concatenate([p[1] for p in parts])[:n]

    return run


def _onnx_runner(h: LearnedPerception, threads: int) -> Runner:
    """h's own ONNX Runtime networks (:mod:`percorr.perception.onnx_runtime`), raw outputs."""
    cfg = h.net.config
    nets = OnnxNetworks(h.fused, cfg.height, cfg.width, threads)

    def run(img: np.ndarray) -> Outputs:
        return nets(img)

    return run


def run(quick: bool) -> dict[str, float]:
    """The options of the module docstring, keyed ``numerics_<option>_<measure>``."""
    world = World(scenario_grid())
    world.reset(0)
    frames = world.render().rgb
    h = load_perception(camera=world.camera)
    net = h.fused
    reps = 3 if quick else 15
    trials = 4 if quick else 24
    rng = np.random.default_rng(0)
    options: dict[str, Runner] = {
        "torch_batch": _torch_runner(net, None),
        "torch_frame": _torch_runner(net, 1),
        "torch_chunk4": _torch_runner(net, 4),
        "torch_chunk8": _torch_runner(net, 8),
        "torch_chunk16": _torch_runner(net, 16),
    }
    options["onnx"] = _onnx_runner(h, 1)
    out: dict[str, float] = {}
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for name, fn in options.items():
            for b in (54, 9, 1):
                out[f"numerics_{name}_b{b}_ms"] = round(_ms(partial(fn, frames[:b]), reps), 2)
            out[f"numerics_{name}_invariant"] = float(_invariant(fn, frames, rng, trials))
            one = fn(frames)
            if name == "onnx":
                two = _onnx_runner(h, 2)(frames)
            else:
                torch.set_num_threads(2)
                two = fn(frames)
                torch.set_num_threads(1)
            out[f"numerics_{name}_threads_invariant"] = float(_max_diff(one, two) == 0.0)
    finally:
        torch.set_num_threads(before)
    return out
