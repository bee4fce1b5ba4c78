"""Benchmark group ``contracts``: latency of the runtime correction ``y -> y_hat``.

One observation at a time through the whole runtime module (BNN ``predict_set`` with N = 100,
``C_J`` over the samples and hull corners, ``h*``) on one thread (torch's and BLAS's), against
the paper's torchbnn-style peer (the same posterior sampled by N = 100 separate forward passes,
then the same ``C_J``). Also the batched BNN pass alone in numpy and in torch (the runtime uses
the faster)."""

from __future__ import annotations

import time

import numpy as np
import torch

from percorr.contracts import BNNEstimator
from percorr.rng import make_rng
from percorr.runtime.corrector import RuntimeCorrector
from percorr.studies.ppc_compare import TorchbnnPeer, acc_invariant_box, correction_latency
from percorr.studies.synthetic import make_synthetic_dataset
from percorr.types import STATE_DIM
from percorr.util.threads import one_thread


def _p50(fn: object, repeats: int) -> float:
    f = fn  # callable without arguments
    times = []
    for k in range(repeats + 20):
        t0 = time.perf_counter()
        f()  # type: ignore[operator]
        if k >= 20:
            times.append(time.perf_counter() - t0)
    return float(np.percentile(np.asarray(times) * 1e3, 50))


def run(quick: bool) -> dict[str, float]:
    """Latency figures [ms] (p50/p99) of ours and the peer, and their ratio."""
    ds = make_synthetic_dataset(1000, make_rng(0)).select_state(("theta", "d_L", "d_F"))
    est = BNNEstimator.preset("paper", epochs=2 if quick else 10)
    est.fit(ds.Y, ds.X, ds.E, rng=make_rng(1), x_names=ds.x_names)
    est.conformalize(ds.Y[:500], ds.X[:500], confidence_level=0.9)
    ctx = np.zeros((ds.Y.shape[0], STATE_DIM))
    repeats = 500 if quick else 5000
    with one_thread():
        ours = RuntimeCorrector(est, acc_invariant_box())
        p50, p99 = correction_latency(ours, ds.Y, ctx, repeats)
        peer = RuntimeCorrector(TorchbnnPeer.from_estimator(est), acc_invariant_box())
        peer50, peer99 = correction_latency(peer, ds.Y, ctx, max(repeats // 10, 50))
        yn = est.features(ds.Y[:1])
        yt = torch.from_numpy(yn)
        np_fwd = _p50(lambda: est.runtime.forward(yn), repeats)
        with torch.inference_mode():
            torch_fwd = _p50(lambda: est.runtime.forward_torch(yt), repeats)
        t0 = time.perf_counter()
        ours.correct(ds.Y, ctx)
        batch_ms = (time.perf_counter() - t0) * 1e3
    return {
        "correction_latency_p50_ms": round(p50, 4),
        "correction_latency_p99_ms": round(p99, 4),
        "correction_latency_peer_p50_ms": round(peer50, 4),
        "correction_latency_peer_p99_ms": round(peer99, 4),
        "correction_latency_peer_ratio": round(peer50 / p50, 2),
        "bnn_forward_numpy_p50_ms": round(np_fwd, 4),
        "bnn_forward_torch_p50_ms": round(torch_fwd, 4),
        "correction_batch1000_ms": round(batch_ms, 3),
    }
