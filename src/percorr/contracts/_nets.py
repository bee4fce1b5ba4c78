"""Small networks behind the estimators: torch for training, numpy for the runtime forward.

All networks are plain MLPs with ReLU hidden layers. Training uses flat parameter vectors (one
tensor of means, one of log standard deviations for the Bayesian layers) so that one fused Adam
step updates everything; this roughly halves the cost of a minibatch step for layers this small.

The runtime forward is numpy on frozen noise banks: for N samples per input, each hidden layer
draws its noise once (``(N, width)``) at calibration time, so ``predict_set`` is a deterministic
function of ``y`` (what split conformal calibration needs) and costs one batched pass.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from percorr.types import FloatArray

Layout = list[tuple[int, int, int]]  # (fan_in, fan_out, offset of the weight block)


def layout(sizes: Sequence[int]) -> tuple[Layout, int]:
    """Offsets of ``(out, in)`` weight blocks followed by ``(out,)`` biases in a flat vector."""
    out: Layout = []
    off = 0
    for i, o in itertools.pairwise(sizes):
        out.append((i, o, off))
        off += o * i + o
    return out, off


def init_flat(lay: Layout, total: int, gen: torch.Generator) -> torch.Tensor:
    """Uniform(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weights and biases (torchbnn's choice)."""
    flat = torch.empty(total, dtype=torch.float32)
    for i, o, off in lay:
        s = 1.0 / math.sqrt(i)
        flat[off : off + o * i + o].uniform_(-s, s, generator=gen)
    return flat


def unflatten(flat: np.ndarray, lay: Layout) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per layer ``(W (in, out), b (out,))`` float64 numpy arrays (W transposed for ``h @ W``)."""
    res = []
    for i, o, off in lay:
        w = np.asarray(flat[off : off + o * i], dtype=np.float64).reshape(o, i).T.copy()
        b = np.asarray(flat[off + o * i : off + o * i + o], dtype=np.float64).copy()
        res.append((w, b))
    return res


def _views(flat: torch.Tensor, lay: Layout) -> list[tuple[torch.Tensor, torch.Tensor]]:
    return [
        (flat[off : off + o * i].view(o, i), flat[off + o * i : off + o * i + o])
        for i, o, off in lay
    ]


@dataclass
class TrainLog:
    """What :func:`minibatch_train` records.

    Attributes:
        train: mean training loss per epoch.
        val: ``(epoch, loss)`` of the validation monitor, every ``val_every`` epochs (1-based
            epoch numbers; empty without a monitor).
        best_epoch: epoch of the lowest validation loss (``0`` without a monitor).
        restored: whether the parameters were reset to that epoch at the end (``keep_best``).
    """

    train: list[float]
    val: list[tuple[int, float]]
    best_epoch: int = 0
    restored: bool = False


def minibatch_train(
    params: list[torch.Tensor],
    loss_fn: Callable[[torch.Tensor], torch.Tensor],
    n: int,
    epochs: int,
    batch_size: int,
    lr: float,
    gen: torch.Generator,
    members: int = 0,
    *,
    val_fn: Callable[[], float] | None = None,
    val_every: int = 10,
    keep_best: bool = False,
    on_epoch: Callable[[int], None] | None = None,
) -> TrainLog:
    """Adam over ``epochs`` passes of shuffled minibatches.

    Runs on one torch thread (restored afterwards).

    ``loss_fn(idx)`` gets ``(b,) int64`` row indices (or ``(members, b)`` when ``members > 0``,
    one independent shuffle per ensemble member). ``val_fn()`` (optional) returns a validation
    loss; it is called after every ``val_every``-th epoch and after the last, must not draw from
    ``gen`` (so monitoring leaves training bit for bit unchanged), and with ``keep_best`` the
    parameters are put back to their values at the lowest validation loss at the end.
    ``on_epoch(epoch)`` (optional, diagnostics) is called once before training (epoch 0) and
    after every epoch.
    """
    opt = torch.optim.Adam(params, lr=lr, fused=True)
    log = TrainLog([], [])
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny layers: more threads only add synchronisation
    try:
        best = _epochs(
            opt,
            loss_fn,
            n,
            epochs,
            batch_size,
            gen,
            members,
            log,
            params,
            val_fn,
            val_every,
            on_epoch,
        )
    finally:
        torch.set_num_threads(threads)
    if keep_best and best is not None:
        with torch.no_grad():
            for p, b in zip(params, best, strict=True):
                p.copy_(b)
        log.restored = True
    return log


def _epochs(
    opt: torch.optim.Optimizer,
    loss_fn: Callable[[torch.Tensor], torch.Tensor],
    n: int,
    epochs: int,
    batch_size: int,
    gen: torch.Generator,
    members: int,
    log: TrainLog,
    params: list[torch.Tensor],
    val_fn: Callable[[], float] | None,
    val_every: int,
    on_epoch: Callable[[int], None] | None,
) -> list[torch.Tensor] | None:
    """The epoch loop; returns the parameters at the lowest validation loss (or ``None``)."""
    best = math.inf
    snapshot: list[torch.Tensor] | None = None
    if on_epoch is not None:
        with torch.no_grad():
            on_epoch(0)
    for epoch in range(1, epochs + 1):
        if members:
            perm = torch.stack([torch.randperm(n, generator=gen) for _ in range(members)])
        else:
            perm = torch.randperm(n, generator=gen)
        total = 0.0
        steps = 0
        for start in range(0, n, batch_size):
            idx = perm[..., start : start + batch_size]
            loss = loss_fn(idx)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach())
            steps += 1
        log.train.append(total / max(steps, 1))
        if val_fn is not None and (epoch % val_every == 0 or epoch == epochs):
            with torch.no_grad():
                v = float(val_fn())
            log.val.append((epoch, v))
            if v < best:  # NaN never counts as an improvement
                best = v
                log.best_epoch = epoch
                snapshot = [p.detach().clone() for p in params]
        if on_epoch is not None:
            with torch.no_grad():
                on_epoch(epoch)
    return snapshot


# ---------------------------------------------------------------------------------------------
# Mean-field Gaussian Bayesian MLP
# ---------------------------------------------------------------------------------------------


def bnn_forward_torch(
    h: torch.Tensor,
    mu: torch.Tensor,
    log_sigma: torch.Tensor,
    lay: Layout,
    gen: torch.Generator,
) -> torch.Tensor:
    """One stochastic pass with local reparameterisation (Kingma et al. 2015).

    Each pre-activation ``a = h W^T + b`` is Gaussian given ``h`` under the mean-field posterior;
    we sample it directly (mean ``h mu_W^T + mu_b``, variance ``h^2 sigma_W^2^T + sigma_b^2``),
    which is exact per input and has lower gradient variance than sampling the weights.
    """
    var = torch.exp(2.0 * log_sigma)
    last = len(lay) - 1
    for k, ((wm, bm), (wv, bv)) in enumerate(zip(_views(mu, lay), _views(var, lay), strict=True)):
        m = torch.addmm(bm, h, wm.t())
        v = torch.addmm(bv, h * h, wv.t())
        h = m + v.sqrt() * torch.randn(m.shape, generator=gen)
        if k < last:
            h = torch.relu(h)
    return h


def gaussian_kl_mean(mu: torch.Tensor, log_sigma: torch.Tensor, prior_sigma: float) -> torch.Tensor:
    """``KL(N(mu, sigma^2) || N(0, prior_sigma^2))``, mean over parameters (torchbnn's BKLLoss)."""
    lp = math.log(prior_sigma)
    return (
        lp - log_sigma + (torch.exp(2.0 * log_sigma) + mu * mu) / (2.0 * prior_sigma**2) - 0.5
    ).mean()


def gaussian_kl_sum(mu: torch.Tensor, log_sigma: torch.Tensor, prior_sigma: float) -> torch.Tensor:
    """``KL(q || p)`` summed over parameters (the KL of the whole mean-field posterior)."""
    return gaussian_kl_mean(mu, log_sigma, prior_sigma) * mu.numel()


def gaussian_nll(out: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Heteroscedastic Gaussian NLL (constant dropped), summed over columns, mean over rows.

    ``out (b, 2d)`` holds the means in its first ``d`` columns and the raw variances (through
    softplus, plus ``1e-6``) in the last ``d``; ``target (b, d)``.
    """
    d = target.shape[-1]
    mean, var = out[..., :d], torch.nn.functional.softplus(out[..., d:]) + 1e-6
    return (0.5 * (torch.log(var) + (target - mean) ** 2 / var)).sum(dim=-1).mean()


VARIANCE_FLOOR = 1e-20  # weight variances below this are treated as 0 at run time
FLUSH_BELOW = 1e-30  # runtime weights smaller in magnitude are stored as exact zeros


def to_float32(a: np.ndarray) -> np.ndarray:
    """Contiguous float32 copy with magnitudes below ``FLUSH_BELOW`` set to 0.

    Training can leave weights (pulled to 0 by the KL term) at 1e-40 and below, which float32
    stores as denormals; a few denormal operands make a small matrix product ~100x slower.
    Values that small contribute nothing, so they become exact zeros.
    """
    out = np.array(a, dtype=np.float32, order="C")
    out[np.abs(out) < FLUSH_BELOW] = 0.0
    return out


@dataclass(frozen=True, eq=False)
class BayesRuntime:
    """Frozen numpy form of a trained Bayesian MLP for N-sample batched prediction.

    ``layers[l] = (W_mean (in, out), W_var (in, out), b_mean (out,), b_var (out,))``; ``eps[l]``
    is the ``(N, out)`` standard-normal noise bank of layer l.
    """

    layers: list[tuple[np.ndarray, ...]]
    eps: list[np.ndarray]

    @staticmethod
    def build(
        mu: np.ndarray, log_sigma: np.ndarray, lay: Layout, out_cols: int, eps: list[np.ndarray]
    ) -> BayesRuntime:
        means = unflatten(mu, lay)
        var = np.exp(2.0 * np.asarray(log_sigma, dtype=np.float64))
        # Stds below 1e-10 (normalised units) change nothing; storing such variances as exact
        # zeros keeps them out of float32's slow denormal range (see to_float32).
        var[var < VARIANCE_FLOOR] = 0.0
        vars_ = unflatten(var, lay)
        layers = []
        for k, ((wm, bm), (wv, bv)) in enumerate(zip(means, vars_, strict=True)):
            if k == len(lay) - 1:  # only the state outputs are needed at run time
                wm, bm, wv, bv = wm[:, :out_cols], bm[:out_cols], wv[:, :out_cols], bv[:out_cols]
            layers.append(tuple(to_float32(a) for a in (wm, wv, bm, bv)))
        eps32 = [
            np.ascontiguousarray(e[:, : layers[k][0].shape[1]], dtype=np.float32)
            for k, e in enumerate(eps)
        ]
        return BayesRuntime(layers, eps32)  # type: ignore[arg-type]

    def forward(self, y: FloatArray) -> np.ndarray:
        """``(B, dy)`` normalised inputs -> ``(B, N, out) float32`` normalised samples.

        Runs in float32: for layers this small that halves the cost of the pass. Every matrix
        product is one per input (a stack of ``(1, in)`` or ``(N, in)`` blocks, which numpy
        hands to the BLAS library block by block), so an input's samples are the same to the
        last bit whatever the other inputs of the batch (on a fixed number of BLAS threads).
        """
        y32 = y.astype(np.float32)[:, None, :]  # (B, 1, dy)
        wm, wv, bm, bv = self.layers[0]
        m = y32 @ wm + bm
        v = (y32 * y32) @ wv + bv
        h = m + np.sqrt(v) * self.eps[0]  # (B, N, width)
        last = len(self.layers) - 1
        if last > 0:
            np.maximum(h, 0.0, out=h)
        for k in range(1, last + 1):
            wm, wv, bm, bv = self.layers[k]
            m = h @ wm
            m += bm
            v = (h * h) @ wv
            v += bv
            np.sqrt(v, out=v)
            v *= self.eps[k]
            m += v
            h = m
            if k < last:
                np.maximum(h, 0.0, out=h)
        return h

    def forward_torch(self, y: torch.Tensor) -> torch.Tensor:
        """The same pass in torch (float32); used to compare backends in the benchmark."""
        b = y.shape[0]
        y = y.float()
        layers = [tuple(torch.from_numpy(a) for a in lyr) for lyr in self.layers]
        eps = [torch.from_numpy(e) for e in self.eps]
        n = eps[0].shape[0]
        h = y[:, None, :]
        last = len(layers) - 1
        for k, (wm, wv, bm, bv) in enumerate(layers):
            m = h @ wm + bm
            v = (h * h) @ wv + bv
            h = m + v.sqrt() * eps[k]
            if k < last:
                h = torch.relu(h)
        return h.expand(b, n, -1)


# ---------------------------------------------------------------------------------------------
# Deterministic MLPs (MC dropout, quantile regression) and batched ensembles
# ---------------------------------------------------------------------------------------------


def mlp_forward_torch(
    h: torch.Tensor,
    flat: torch.Tensor,
    lay: Layout,
    dropout: float = 0.0,
    gen: torch.Generator | None = None,
) -> torch.Tensor:
    """Plain MLP pass; with ``dropout > 0`` inverted dropout after every hidden layer."""
    last = len(lay) - 1
    for k, (w, b) in enumerate(_views(flat, lay)):
        h = torch.addmm(b, h, w.t())
        if k < last:
            h = torch.relu(h)
            if dropout > 0.0:
                keep = torch.rand(h.shape, generator=gen) >= dropout
                h = h * keep / (1.0 - dropout)
    return h


def mlp_forward_np(y: FloatArray, layers: list[tuple[np.ndarray, np.ndarray]]) -> FloatArray:
    """``(..., in) -> (..., out)`` deterministic numpy MLP pass."""
    h = y
    last = len(layers) - 1
    for k, (w, b) in enumerate(layers):
        h = h @ w + b
        if k < last:
            h = np.maximum(h, 0.0)
    return h


def dropout_forward_np(
    y: FloatArray, layers: list[tuple[np.ndarray, np.ndarray]], masks: list[np.ndarray]
) -> FloatArray:
    """``(B, in) -> (B, N, out)`` with frozen inverted-dropout masks ``masks[l] (N, width_l)``."""
    b = y.shape[0]
    n = masks[0].shape[0]
    w, bias = layers[0]
    y = y.astype(w.dtype)
    h = np.maximum(y @ w + bias, 0.0)[:, None, :] * masks[0]
    h = h.reshape(b * n, -1)
    last = len(layers) - 1
    for k in range(1, last + 1):
        w, bias = layers[k]
        h = h @ w + bias
        if k < last:
            np.maximum(h, 0.0, out=h)
            h = (h.reshape(b, n, -1) * masks[k]).reshape(b * n, -1)
    return h.reshape(b, n, -1)


def ensemble_forward_torch(
    h: torch.Tensor, flat: torch.Tensor, lay: Layout, m: int
) -> torch.Tensor:
    """``(M, b, in) -> (M, b, out)``: M independent MLPs stored in one ``(M, P)`` tensor."""
    last = len(lay) - 1
    for k, (i, o, off) in enumerate(lay):
        w = flat[:, off : off + o * i].view(m, o, i)
        b = flat[:, off + o * i : off + o * i + o]
        h = torch.baddbmm(b[:, None, :], h, w.transpose(1, 2))
        if k < last:
            h = torch.relu(h)
    return h


def ensemble_forward_np(y: FloatArray, layers: list[tuple[np.ndarray, np.ndarray]]) -> FloatArray:
    """``(B, in) -> (M, B, out)`` with ``layers[l] = (W (M, in, out), b (M, 1, out))``."""
    h: np.ndarray = y[None]
    last = len(layers) - 1
    for k, (w, b) in enumerate(layers):
        h = h @ w + b
        if k < last:
            h = np.maximum(h, 0.0)
    return h
