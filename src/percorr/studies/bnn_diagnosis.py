"""Why the paper's BNN recipe collapses: small controlled runs, one change at a time.

Each variant is the ``paper`` preset (32-128-16, prior N(0, 0.3^2), lr 0.01, batch 32, MSE + 0.01
x per-parameter mean KL, posterior std initialised at the prior's, outputs x and e) with one or
more fields changed, trained on the same split with the same seed. Recorded per variant:

* along training (epochs 0, 1, 3, 10, 30, 100, 300, 1000, 3000 as far as the budget goes), per
  hidden layer of the *mean* network (posterior means as weights) on 500 training inputs:
  ``dead`` units (ReLU output zero on at least 99 % of the inputs), the median signal-to-noise
  ratio of the pre-activations (standard deviation over inputs of the mean pre-activation, over
  the mean standard deviation the weight noise adds to it) and the geometric-mean posterior std of
  the layer's weights; and the training MSE of the mean network on the state columns
  (normalised units: 1.0 = predicting the mean);
* at the end: held-out coverage of the raw sample hull and of the calibrated box (Clopper-Pearson
  95 %), the set sizes (geometric-mean side in training-std units, ``d_F`` sides opened at the
  cap counted up to the cap) and training time.

Run: ``python -m percorr.studies.bnn_diagnosis --out benchmarks/bnn_collapse`` (synthetic data
by default, ``--data D.parquet`` for a collected data set).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from percorr.contracts import (
    D_SPLIT,
    BNNEstimator,
    PairDataset,
    _nets,
    conformance,
    load_dataset,
    split_dataset,
)
from percorr.rng import make_rng
from percorr.studies.ppc_compare import write_table
from percorr.studies.synthetic import make_synthetic_dataset

__all__ = ["VARIANTS", "Variant", "layer_stats", "run_diagnosis", "run_variant"]

CHECKPOINTS = (0, 1, 3, 10, 30, 100, 300, 1000, 3000)
STATE_COLUMNS = ("theta", "d_L", "d_F")


@dataclass(frozen=True)
class Variant:
    """A named change to the ``paper`` preset (``overrides`` are BNNConfig fields)."""

    name: str
    overrides: dict[str, Any]
    hypothesis: str


VARIANTS: tuple[Variant, ...] = (
    Variant("paper", {}, "the paper's recipe as specified"),
    Variant("init_sigma=1e-3", {"init_sigma": 1e-3}, "posterior std starts small, not at 0.3"),
    Variant("kl_weight=0", {"kl_weight": 0.0}, "no KL term at all"),
    Variant("lr=1e-3", {"lr": 1e-3}, "a smaller Adam step"),
    Variant("kl=elbo", {"kl_scaling": "elbo", "kl_weight": 1.0}, "KL summed / n, MSE data term"),
    Variant("outputs=x only", {"predict_env": False}, "no environment targets"),
    Variant(
        "init_sigma=1e-3, kl=elbo",
        {"init_sigma": 1e-3, "kl_scaling": "elbo", "kl_weight": 1.0},
        "small start and the ELBO's KL, MSE data term",
    ),
    Variant(
        "default, with e outputs",
        {
            **{k: v for k, v in BNNEstimator.presets["default"].items() if k != "epochs"},
            "predict_env": True,
        },
        "the default recipe, but also regressing e (as the paper)",
    ),
    Variant(
        "default",
        {k: v for k, v in BNNEstimator.presets["default"].items() if k != "epochs"},
        "the default preset's recipe: small start, ELBO, Gaussian likelihood, lr 1e-3, x only",
    ),
)


def layer_stats(
    mu: np.ndarray, log_sigma: np.ndarray, sizes: Sequence[int], F: np.ndarray
) -> list[dict[str, float]]:
    """Per hidden layer: dead units, median pre-activation SNR, geometric-mean weight std.

    ``F (n, d_in)`` normalised features; the mean network uses the posterior means as weights.
    """
    lay, _ = _nets.layout(sizes)
    means = _nets.unflatten(mu, lay)
    stds = _nets.unflatten(np.exp(log_sigma), lay)
    h = F
    out = []
    for k in range(len(lay) - 1):
        (wm, bm), (ws, bs) = means[k], stds[k]
        pre = h @ wm + bm
        noise = np.sqrt((h * h) @ (ws * ws) + bs * bs)
        act = pre > 0
        dead = int(np.sum(act.mean(axis=0) <= 0.01))
        snr = np.median(pre.std(axis=0) / np.maximum(noise.mean(axis=0), 1e-30))
        out.append(
            {
                "units": int(wm.shape[1]),
                "dead": dead,
                "snr": float(snr),
                "sigma": float(np.exp(np.mean(np.log(ws)))),
            }
        )
        h = np.maximum(pre, 0.0)
    return out


def _mean_mse(mu: np.ndarray, sizes: Sequence[int], F: np.ndarray, T: np.ndarray) -> float:
    lay, _ = _nets.layout(sizes)
    out = _nets.mlp_forward_np(F, _nets.unflatten(mu, lay))
    return float(np.mean((out[:, : T.shape[1]] - T) ** 2))


def run_variant(
    variant: Variant,
    train: PairDataset,
    cal: PairDataset,
    test: PairDataset,
    *,
    epochs: int,
    seed: int,
    confidence_level: float = 0.9,
    log: Callable[[str], None] = print,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Train one variant; return its summary row and its trajectory rows."""
    est = BNNEstimator.preset("paper", **{"epochs": epochs, **variant.overrides})
    probe = train.subset(np.arange(min(500, len(train))))
    traj: list[dict[str, Any]] = []
    marks = {c for c in CHECKPOINTS if c <= epochs} | {epochs}
    dx = len(train.x_names)

    def hook(epoch: int, params: list[torch.Tensor]) -> None:
        if epoch not in marks:
            return
        mu, ls = params
        mu_np, ls_np = (t.detach().numpy().astype(np.float64) for t in (mu, ls))
        F = _probe_features(est, probe)
        T = (est.transform.target(probe.X, est.x_names) - est.x_mean) / est.x_std
        row: dict[str, Any] = {"variant": variant.name, "epoch": epoch}
        row["train_mse_x"] = round(_mean_mse(mu_np, est._sizes(), F, T[:, :dx]), 4)
        for k, st in enumerate(layer_stats(mu_np, ls_np, est._sizes(), F)):
            row[f"dead_l{k + 1}"] = f"{st['dead']}/{st['units']}"
            row[f"snr_l{k + 1}"] = round(st["snr"], 3)
            row[f"sigma_l{k + 1}"] = float(f"{st['sigma']:.3g}")
        traj.append(row)

    est.epoch_hook = hook
    est.fit(
        train.Y,
        train.X,
        train.E,
        rng=make_rng(seed),
        y_names=train.y_names,
        x_names=train.x_names,
        e_names=train.e_names,
    )
    tf = est.transform
    raw = conformance(est.predict_set(test.Y, calibrated=False), test.X, transform=tf)
    est.conformalize(cal.Y, cal.X, confidence_level=confidence_level)
    calib = conformance(est.predict_set(test.Y), test.X, transform=tf)
    end = traj[-1]
    summary = {
        "variant": variant.name,
        "changes": variant.hypothesis,
        "epochs": epochs,
        "train_mse_x": end["train_mse_x"],
        **{k: end[k] for k in end if k.startswith("dead_")},
        "snr_last": end[f"snr_l{len(est.config.hidden)}"],
        "raw_coverage": round(raw.coverage, 3),
        "raw_size_std": float(f"{raw.mean_size_capped:.3g}"),
        "cal_coverage": round(calib.coverage, 3),
        "cal_ci": f"[{calib.ci_low:.3f}, {calib.ci_high:.3f}]",
        "cal_size_std": round(calib.mean_size_capped, 3),
        "train_s": round(est.fit_seconds, 1),
    }
    log(f"  {variant.name}: {summary}")
    return summary, traj


def _probe_features(est: BNNEstimator, probe: PairDataset) -> np.ndarray:
    """Normalised features (inside ``fit``, which has already set the transform and scales)."""
    F = est.transform.features(probe.Y, est.y_names)
    return np.asarray((F - est.y_mean) / est.y_std)


def run_diagnosis(
    out_stem: Path | str,
    *,
    data: Path | str | None = None,
    n: int = 5000,
    epochs: int = 3000,
    seed: int = 0,
    variants: Sequence[str] | None = None,
    log: Callable[[str], None] = print,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Run the variants and write ``<stem>.{csv,md}`` (summary) and ``<stem>_trajectory``."""
    torch.set_num_threads(1)
    if data is None:
        ds = make_synthetic_dataset(n, make_rng(seed)).select_state(STATE_COLUMNS)
        train, cal, test = ds.split((0.6, 0.2, 0.2), make_rng(seed + 1))
        where = (
            f"synthetic data set, n = {n}; split 60 % train / 20 % calibration / 20 % test "
            f"(seed {seed + 1})"
        )
    else:
        # The documented split of D; the diagnosis measures on the validation part, so the
        # held-out test part stays untouched for the comparison that picks the shipped contract.
        ds = load_dataset(data).observation_only().select_state(STATE_COLUMNS)
        parts = split_dataset(ds, D_SPLIT, seed)
        train, cal, test = parts.train, parts.cal, parts.val
        where = (
            f"{Path(data).name}, n = {len(ds)}; the documented split (seed {seed}): train "
            f"{len(train)}, calibration {len(cal)}, measured on the validation part "
            f"({len(test)}); D's test part is not used"
        )
    chosen = [v for v in VARIANTS if variants is None or v.name in variants]
    summaries, trajs = [], []
    for v in chosen:
        log(f"variant {v.name} ({epochs} epochs) ...")
        s, t = run_variant(v, train, cal, test, epochs=epochs, seed=seed + 2, log=log)
        summaries.append(s)
        trajs += t
    stem = Path(out_stem)
    notes = (
        f"{where}; weights seed {seed + 2}; confidence level 0.9. Dead = ReLU output zero on "
        ">= 99 % of 500 training inputs under the mean network; snr = median over the layer's "
        "units of (std over inputs of the mean pre-activation) / (mean std of the weight noise "
        "in it); train_mse_x in normalised units (1.0 = predicting the mean); sizes: "
        "geometric-mean box side in training-std units, d_F sides opened at the 100 m cap "
        "counted up to the cap. One torch thread."
    )
    write_table(summaries, stem, "BNN collapse: one change to the paper recipe at a time", notes)
    write_table(
        trajs,
        stem.with_name(stem.name + "_trajectory"),
        "BNN collapse: hidden layers along training",
        notes + " Columns per hidden layer l1-l3: dead units, snr, geometric-mean weight std.",
    )
    return summaries, trajs


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry (``python -m percorr.studies.bnn_diagnosis``)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="benchmarks/bnn_collapse")
    ap.add_argument("--data", default=None)
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--epochs", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variants", default="", help="comma-separated names (default: all)")
    a = ap.parse_args(argv)
    names = [v.strip() for v in a.variants.split(",") if v.strip()] or None
    run_diagnosis(
        a.out, data=a.data, n=a.n, epochs=a.epochs, seed=a.seed, variants=names, log=print
    )


if __name__ == "__main__":
    main()
