"""Comparison of contract estimators, the torchbnn peer, and Theorem 1 with learned contracts.

Three tables, each written as CSV and Markdown:

* ``ppc_comparison``: every estimator, uncalibrated and conformally calibrated, on the synthetic
  data set of :mod:`percorr.studies.synthetic` (columns ``theta, d_L, d_F``): held-out coverage
  with its Clopper-Pearson 95% interval, mean set size, held-out NLL, training time, and the
  latency of one full correction (N = 100, one thread).
* ``ppc_torchbnn``: the paper's BNN preset trained with our implementation and with the
  ``torchbnn`` package on the same data: training time (and ratio) and held-out NLL.
* ``ppc_theorem1``: the car-following system of :mod:`percorr.studies.toy_gap` under 7 adversary
  families: how often the closed loop leaves ``R`` with no correction, with the exact preimage,
  and with learned contracts at several confidence levels, next to their measured conformance.

Held-out NLL: a Gaussian matched to the mean and variance of 100 fresh samples per observation,
evaluated at the true state in normalisation units (training std), summed over columns, averaged
over pairs (nats; lower is better).
"""

from __future__ import annotations

import csv
import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from percorr.contracts import (
    BNNEstimator,
    ConformanceReport,
    PPCEstimator,
    SampleSet,
    _nets,
    box_score,
    conformal_quantile,
    conformance,
    make_estimator,
    save_contract,
)
from percorr.rng import make_rng
from percorr.runtime.corrector import RuntimeCorrector
from percorr.runtime.invariant import BoxInvariantSet
from percorr.studies.synthetic import make_synthetic_dataset
from percorr.studies.toy_gap import Adversaries, GapSystem, simulate
from percorr.types import D_F, D_L, STATE_DIM, THETA, FloatArray
from percorr.util.threads import one_thread

__all__ = [
    "STATE_COLUMNS",
    "TorchbnnPeer",
    "acc_invariant_box",
    "correction_latency",
    "run_comparison",
    "write_table",
]

STATE_COLUMNS = ("theta", "d_L", "d_F")


def _row(
    name: str,
    calibrated: bool,
    rep: ConformanceReport,
    nll: float,
    train_s: float,
    p50: float,
    p99: float,
) -> dict[str, object]:
    """One row of the comparison table."""
    return {
        "estimator": name,
        "calibrated": calibrated,
        "coverage": round(rep.coverage, 4),
        "ci_low": round(rep.ci_low, 4),
        "ci_high": round(rep.ci_high, 4),
        "mean_set_size_std": round(rep.mean_size_capped, 4),
        "width_theta_rad": round(float(rep.mean_width_bounded[0]), 4),
        "width_d_L_m": round(float(rep.mean_width_bounded[1]), 4),
        "width_d_F_m": round(float(rep.mean_width_bounded[2]), 3),
        "d_F_open_share": round(float(rep.open_share[2]), 4),
        "nll": round(nll, 3),
        "train_s": round(train_s, 1),
        "latency_p50_ms": round(p50, 3),
        "latency_p99_ms": round(p99, 3),
    }


def acc_invariant_box() -> BoxInvariantSet:
    """A stand-in box ``R`` for the ACC layout: ``|theta| <= 0.5``, ``|d_L| <= 1.5``,
    ``d_F >= 8`` (the real ``R`` comes from the reachability analysis)."""
    lo = np.full(STATE_DIM, -np.inf)
    hi = np.full(STATE_DIM, np.inf)
    lo[THETA], hi[THETA] = -0.5, 0.5
    lo[D_L], hi[D_L] = -1.5, 1.5
    lo[D_F] = 8.0
    return BoxInvariantSet(lo, hi)


# ---------------------------------------------------------------------------------------------
# The torchbnn-style peer: one weight draw per forward pass, N passes per observation
# ---------------------------------------------------------------------------------------------


def _bayes_linear_cls() -> tuple[type[torch.nn.Module], bool]:
    try:
        import torchbnn  # optional benchmark dependency

        return torchbnn.BayesLinear, True
    except ImportError:  # pragma: no cover - exercised only without the optional package
        return _BayesLinear, False


class _BayesLinear(torch.nn.Module):
    """Same parameters and sampling as ``torchbnn.BayesLinear`` (fallback when not installed)."""

    def __init__(self, prior_mu: float, prior_sigma: float, in_features: int, out_features: int):
        super().__init__()
        s = 1.0 / math.sqrt(in_features)
        self.prior_mu, self.prior_sigma = prior_mu, prior_sigma
        self.prior_log_sigma = math.log(prior_sigma)
        self.weight_mu = torch.nn.Parameter(torch.empty(out_features, in_features).uniform_(-s, s))
        self.weight_log_sigma = torch.nn.Parameter(
            torch.full((out_features, in_features), self.prior_log_sigma)
        )
        self.bias_mu = torch.nn.Parameter(torch.empty(out_features).uniform_(-s, s))
        self.bias_log_sigma = torch.nn.Parameter(torch.full((out_features,), self.prior_log_sigma))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        w = self.weight_mu + torch.exp(self.weight_log_sigma) * torch.randn_like(
            self.weight_log_sigma
        )
        b = self.bias_mu + torch.exp(self.bias_log_sigma) * torch.randn_like(self.bias_log_sigma)
        return torch.nn.functional.linear(x, w, b)


def _kl_mean(model: torch.nn.Module, prior_sigma: float) -> torch.Tensor:
    """torchbnn's ``BKLLoss(reduction='mean')`` (reimplemented so the fallback matches)."""
    total = torch.zeros(())
    count = 0
    for m in model.modules():
        if hasattr(m, "weight_log_sigma"):
            pairs: list[tuple[Any, Any]] = [
                (m.weight_mu, m.weight_log_sigma),
                (m.bias_mu, m.bias_log_sigma),
            ]
            for mu, ls in pairs:
                total = total + _nets.gaussian_kl_mean(mu, ls, prior_sigma) * mu.numel()
                count += mu.numel()
    return total / count


class TorchbnnPeer:
    """The paper's implementation style: a ``torchbnn`` network sampled by N separate passes.

    Implements the contract interface (``predict_set``) so the same corrector can run on it.
    Normalisation and the conformal quantile follow the same rules as :class:`PPCEstimator`.
    """

    def __init__(self, sizes: Sequence[int], prior_sigma: float, n_samples: int = 100) -> None:
        cls, self.real_torchbnn = _bayes_linear_cls()
        layers: list[torch.nn.Module] = []
        for k, (i, o) in enumerate(itertools.pairwise(sizes)):
            layers.append(cls(0.0, prior_sigma, i, o))
            if k < len(sizes) - 2:
                layers.append(torch.nn.ReLU())
        self.model = torch.nn.Sequential(*layers)
        self.prior_sigma = prior_sigma
        self.n_samples = n_samples
        self.q: float = 0.0
        self.fit_seconds = 0.0

    @staticmethod
    def from_estimator(est: BNNEstimator) -> TorchbnnPeer:
        """A peer carrying exactly the posterior of a fitted :class:`BNNEstimator`."""
        peer = TorchbnnPeer(est._sizes(), est.config.prior_sigma, est.n_samples)
        lay, _ = _nets.layout(est._sizes())
        mods = [m for m in peer.model if hasattr(m, "weight_mu")]
        with torch.no_grad():
            for m, (i, o, off) in zip(mods, lay, strict=True):
                for name, src in (("mu", est._mu), ("log_sigma", est._log_sigma)):
                    t = torch.from_numpy(src.astype(np.float32))
                    getattr(m, f"weight_{name}").copy_(t[off : off + o * i].view(o, i))
                    getattr(m, f"bias_{name}").copy_(t[off + o * i : off + o * i + o])
        peer._copy_norm(est)
        return peer

    def _copy_norm(self, est: PPCEstimator) -> None:
        self.features = est.features  # the estimator's input transform and normalisation
        self.transform = est.transform
        self.x_mean, self.x_std = est.x_mean, est.x_std
        self.x_names = est.x_names
        self.dx = len(est.x_names)

    def fit(
        self,
        est_like: PPCEstimator,
        Y: FloatArray,
        T: FloatArray,
        epochs: int,
        batch_size: int,
        lr: float,
        kl_weight: float,
        seed: int,
    ) -> TorchbnnPeer:
        """The torchbnn training recipe: MSE + ``kl_weight`` * BKLLoss, Adam, minibatches.

        ``est_like`` provides the normalisation (so both models see identical inputs); ``T`` are
        the normalised targets ``(x, e)``.
        """
        self._copy_norm(est_like)
        torch.manual_seed(seed)  # torchbnn samples with the global generator
        yn = torch.from_numpy(self.features(Y).astype(np.float32))
        tn = torch.from_numpy(T.astype(np.float32))
        opt = torch.optim.Adam(self.model.parameters(), lr=lr)
        gen = torch.Generator().manual_seed(seed)
        kl_fn: Callable[[torch.nn.Module], torch.Tensor]
        if self.real_torchbnn:
            import torchbnn

            kl_fn = torchbnn.BKLLoss(reduction="mean", last_layer_only=False)
        else:  # pragma: no cover

            def kl_fn(model: torch.nn.Module) -> torch.Tensor:
                return _kl_mean(model, self.prior_sigma)

        t0 = time.perf_counter()
        n = yn.shape[0]
        for _ in range(epochs):
            perm = torch.randperm(n, generator=gen)
            for s in range(0, n, batch_size):
                idx = perm[s : s + batch_size]
                loss = torch.nn.functional.mse_loss(self.model(yn[idx]), tn[idx])
                loss = loss + kl_weight * kl_fn(self.model)
                opt.zero_grad()
                loss.backward()
                opt.step()
        self.fit_seconds = time.perf_counter() - t0
        return self

    def sample(self, Y: FloatArray, n: int | None = None) -> FloatArray:
        """``(B, n, dx)`` states from ``n`` separate forward passes (fresh weights each)."""
        yn = torch.from_numpy(self.features(np.asarray(Y)).astype(np.float32))
        with torch.inference_mode():
            outs = [self.model(yn) for _ in range(n or self.n_samples)]
        s = torch.stack(outs, dim=1).numpy().astype(np.float64)[..., : self.dx]
        return np.asarray(s * self.x_std + self.x_mean)

    def conformalize(self, Y: FloatArray, X: FloatArray, confidence_level: float) -> TorchbnnPeer:
        s = (self.sample(Y) - self.x_mean) / self.x_std
        xn = (self.transform.target(X, self.x_names) - self.x_mean) / self.x_std
        self.q = conformal_quantile(
            box_score(s.min(1), s.max(1), xn, np.ones(self.dx)), confidence_level
        )
        return self

    def predict_set(self, Y: FloatArray, *, calibrated: bool = True) -> SampleSet:
        s = self.sample(Y)
        q = self.q if calibrated else 0.0
        lo = s.min(axis=1) - q * self.x_std
        hi = self.transform.open_upper(s.max(axis=1) + q * self.x_std, self.x_names)
        return SampleSet(s, lo, hi, self.x_names, self.x_std, q, calibrated)


# ---------------------------------------------------------------------------------------------
# Measurements
# ---------------------------------------------------------------------------------------------


def correction_latency(
    corrector: RuntimeCorrector, Y: FloatArray, context: FloatArray, repeats: int
) -> tuple[float, float]:
    """p50 and p99 [ms] of correcting one observation at a time (rows of ``Y`` cycled)."""
    times = []
    for k in range(repeats + 20):
        i = k % Y.shape[0]
        t0 = time.perf_counter()
        corrector.correct(Y[i : i + 1], context[i : i + 1])
        dt = time.perf_counter() - t0
        if k >= 20:
            times.append(dt)
    t = np.sort(np.asarray(times)) * 1e3
    return float(np.percentile(t, 50)), float(np.percentile(t, 99))


def gaussian_nll(samples: FloatArray, X: FloatArray, scale: FloatArray) -> float:
    """Mean over rows of the moment-matched Gaussian NLL (normalised units, summed over dims)."""
    s = samples / scale
    x = X / scale
    mean = s.mean(axis=1)
    var = s.var(axis=1) + 1e-6
    nll = 0.5 * (np.log(2 * np.pi * var) + (x - mean) ** 2 / var)
    return float(nll.sum(axis=1).mean())


def _fresh_samples(est: PPCEstimator, Y: FloatArray) -> FloatArray:
    if isinstance(est, BNNEstimator):
        return est.sample_fresh(Y, 100, torch.Generator().manual_seed(1234))
    return est.predict_set(Y, calibrated=False).samples


@dataclass(frozen=True)
class _Split:
    Y: FloatArray
    X: FloatArray
    E: FloatArray


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.4g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.2e}"
    return str(v)


def write_table(rows: list[dict[str, Any]], path_stem: Path, title: str, notes: str = "") -> None:
    """Write ``rows`` as ``<stem>.csv`` and ``<stem>.md`` (a titled Markdown table)."""
    path_stem.parent.mkdir(parents=True, exist_ok=True)
    cols = list(rows[0])
    with open(path_stem.with_suffix(".csv"), "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    lines = [f"## {title}", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(_fmt(r[c]) for c in cols) + " |" for r in rows]
    if notes:
        lines += ["", notes]
    path_stem.with_suffix(".md").write_text("\n".join(lines) + "\n", encoding="utf-8")


def _estimator_rows(
    name: str,
    est: PPCEstimator,
    cal: _Split,
    test: _Split,
    confidence_level: float,
    repeats: int,
) -> list[dict[str, Any]]:
    nll = gaussian_nll(_fresh_samples(est, test.Y), test.X, est.x_std)
    ctx = np.zeros((test.Y.shape[0], STATE_DIM))
    rows = []
    for calibrated in (False, True):
        if calibrated:
            est.conformalize(cal.Y, cal.X, confidence_level=confidence_level)
        rep = conformance(
            est.predict_set(test.Y, calibrated=calibrated), test.X, transform=est.transform
        )
        corr = RuntimeCorrector(est, acc_invariant_box(), calibrated=calibrated)
        with one_thread():
            p50, p99 = correction_latency(corr, test.Y, ctx, repeats)
        rows.append(_row(name, calibrated, rep, nll, est.fit_seconds, p50, p99))
    return rows


def _theorem1_rows(
    seed: int, runs: int, steps: int, levels: Sequence[float], quick: bool
) -> list[dict[str, Any]]:
    system = GapSystem()
    rng = make_rng(seed)
    x0 = system.initial_states(runs, rng)
    adv = Adversaries.random(runs, steps, rng)
    rows: list[dict[str, Any]] = []

    def row(name: str, level: Any, cov: Any, res: Any) -> dict[str, Any]:
        return {
            "contract": name,
            "confidence_level": level,
            "heldout_conformance": cov,
            "runs": runs,
            "left_R_pct": round(100.0 * float(res.left_r.mean()), 2),
            "collided_pct": round(100.0 * float(res.collided.mean()), 2),
            "min_gap_m": round(float(res.min_gap.min()), 3),
            "fallback_steps": int(res.fallback_steps.sum()),
        }

    rows.append(row("none (h alone)", "-", "-", simulate(system, x0, adv, steps)))
    exact = system.corrector(system.exact_contract(100, make_rng(seed + 1)))
    rows.append(row("exact preimage", "-", 1.0, simulate(system, x0, adv, steps, exact)))
    pairs = system.sample_pairs(4000 if not quick else 800, make_rng(seed + 2)).select_state(
        ["d_F"]
    )
    tr, cal, te = pairs.split((0.5, 0.25, 0.25), make_rng(seed + 3))
    for method, preset in (("cqr", "fast"), ("bnn", "fast")):
        est = make_estimator(method, preset, epochs=20 if quick else 100)
        est.fit(tr.Y, tr.X, tr.E, rng=make_rng(seed + 4), x_names=tr.x_names)
        for level in levels:
            est.conformalize(cal.Y, cal.X, confidence_level=level)
            rep = conformance(est.predict_set(te.Y), te.X)
            res = simulate(system, x0, adv, steps, system.corrector(est))
            cov = f"{rep.coverage:.3f} [{rep.ci_low:.3f}, {rep.ci_high:.3f}]"
            rows.append(row(f"{method} (learned)", level, cov, res))
    return rows


def run_comparison(
    out_dir: Path | str = "benchmarks",
    *,
    n: int = 5000,
    seed: int = 0,
    confidence_level: float = 0.9,
    quick: bool = False,
    torchbnn: bool = True,
    contracts_dir: Path | str | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, list[dict[str, Any]]]:
    """Run all three comparisons and write ``ppc_comparison``, ``ppc_torchbnn`` and
    ``ppc_theorem1`` (``.csv`` + ``.md``) into ``out_dir``. ``quick`` shrinks every budget.
    With ``contracts_dir``, every fitted (calibrated) estimator is saved there as ``<method>.pt``.
    """
    out = Path(out_dir)
    ds = make_synthetic_dataset(n, make_rng(seed)).select_state(STATE_COLUMNS)
    tr_ds, cal_ds, te_ds = ds.split((0.6, 0.2, 0.2), make_rng(seed + 1))
    tr, cal, te = (_Split(d.Y, d.X, d.E) for d in (tr_ds, cal_ds, te_ds))
    repeats = 200 if quick else 2000
    over = {"epochs": 3} if quick else {}
    plan = [
        ("bnn (paper)", "bnn", "paper"),
        ("bnn (default)", "bnn", "default"),
        ("mc_dropout", "mc_dropout", "default"),
        ("ensemble", "ensemble", "default"),
        ("cqr", "cqr", "default"),
    ]
    rows: list[dict[str, Any]] = []
    fitted: dict[str, PPCEstimator] = {}
    for name, method, preset in plan:
        log(f"fitting {name} ...")
        est = make_estimator(method, preset, **over)
        est.fit(
            tr.Y,
            tr.X,
            tr.E,
            rng=make_rng(seed + 2),
            x_names=STATE_COLUMNS,
            y_names=tr_ds.y_names,
            e_names=tr_ds.e_names,
        )
        log(f"  {est.fit_seconds:.1f} s")
        fitted[name] = est
        rows += _estimator_rows(name, est, cal, te, confidence_level, repeats)
        if contracts_dir is not None:
            Path(contracts_dir).mkdir(parents=True, exist_ok=True)
            save_contract(est, Path(contracts_dir) / f"{method}.pt")

    bnn = fitted["bnn (paper)"]
    assert isinstance(bnn, BNNEstimator)
    tb_rows: list[dict[str, Any]] = []
    if torchbnn:
        log("fitting the torchbnn peer ...")
        c = bnn.config
        tx = bnn.transform.target(tr.X, bnn.x_names)
        tgt = np.concatenate([(tx - bnn.x_mean) / bnn.x_std, (tr.E - bnn.e_mean) / bnn.e_std], 1)
        with one_thread():  # as our trainer
            peer = TorchbnnPeer(bnn._sizes(), c.prior_sigma, c.n_samples).fit(
                bnn, tr.Y, tgt, c.epochs, c.batch_size, c.lr, c.kl_weight, seed + 5
            )
        log(f"  {peer.fit_seconds:.1f} s (real torchbnn: {peer.real_torchbnn})")
        peer_nll = gaussian_nll(peer.sample(te.Y), te.X, bnn.x_std)
        ctx = np.zeros((te.Y.shape[0], STATE_DIM))
        for calibrated in (False, True):
            if calibrated:
                peer.conformalize(cal.Y, cal.X, confidence_level)
            rep = conformance(
                peer.predict_set(te.Y, calibrated=calibrated), te.X, transform=peer.transform
            )
            with one_thread():
                p50, p99 = correction_latency(
                    RuntimeCorrector(peer, acc_invariant_box()), te.Y, ctx, max(repeats // 10, 50)
                )
            rows.append(
                _row(
                    "bnn (torchbnn, N passes)",
                    calibrated,
                    rep,
                    peer_nll,
                    peer.fit_seconds,
                    p50,
                    p99,
                )
            )
        ours_nll = next(r["nll"] for r in rows if r["estimator"] == "bnn (paper)")
        tb_rows = [
            {
                "implementation": "percorr (local reparameterisation, flat params, fused Adam)",
                "train_s": round(bnn.fit_seconds, 1),
                "heldout_nll": ours_nll,
                "train_time_ratio": 1.0,
            },
            {
                "implementation": "torchbnn 1.2 (BayesLinear + BKLLoss)"
                if peer.real_torchbnn
                else "torchbnn-equivalent torch module",
                "train_s": round(peer.fit_seconds, 1),
                "heldout_nll": round(peer_nll, 3),
                "train_time_ratio": round(peer.fit_seconds / max(bnn.fit_seconds, 1e-9), 2),
            },
        ]
    machine = "Training and latency on one torch thread"
    notes = (
        f"Synthetic data set (percorr.studies.synthetic), n = {n}: 60% train / 20% calibration "
        f"/ 20% test, seed {seed}; confidence level {confidence_level}; coverage = true "
        "(theta, d_L, d_F) inside the box hull, with a Clopper-Pearson 95% interval; set size = "
        "geometric-mean box side in training-std units (d_F sides opened at the 100 m cap of the "
        "contract transform measured up to the cap); widths over the sets not opened in that "
        "column, d_F_open_share the share opened; NLL = moment-matched Gaussian on 100 "
        "fresh samples (normalised units, nats); latency = one observation through the whole "
        f"runtime module (predict_set + C_J + h*), N = 100. {machine}."
    )
    write_table(
        rows, out / "ppc_comparison", "Contract estimators on the synthetic data set", notes
    )
    if tb_rows:
        write_table(
            tb_rows,
            out / "ppc_torchbnn",
            "The paper's BNN preset: percorr vs torchbnn",
            "Same data, normalisation, architecture (32-128-16), prior sigma 0.3, lr 0.01, "
            "batch 32 and epochs as the paper preset; NLL as in ppc_comparison.",
        )
    log("closed-loop runs for Theorem 1 ...")
    runs, steps = (210, 100) if quick else (1050, 300)
    levels = (0.5, 0.9) if quick else (0.5, 0.8, 0.9, 0.95, 0.99)
    th_rows = _theorem1_rows(seed, runs, steps, levels, quick)
    write_table(
        th_rows,
        out / "ppc_theorem1",
        "Theorem 1 on the car-following system: safety against conformance",
        f"{runs} runs x {steps} steps, 7 adversary families with |e| <= "
        f"{GapSystem().error_bound} m on the gap; "
        "R = {d_F >= 8 m}; learned contracts cover d_F and are fitted on i.i.d. pairs with "
        "uniform error; conformance is measured on held-out i.i.d. pairs.",
    )
    return {"comparison": rows, "torchbnn": tb_rows, "theorem1": th_rows}
