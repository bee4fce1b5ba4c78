"""Contract estimators compared on the collected data set D, and the choice of the shipped default.

Every estimator is fitted the documented way (:mod:`percorr.contracts.fitting`: one split of D
into test 10 % / calibration 15 % / train 60 % / validation 15 %, seed 0; training on train with
validation monitored, calibration on cal) and measured on D's **held-out test part only**: raw and
calibrated coverage of the true ``(theta, d_L, d_F)`` with a Clopper-Pearson 95 % interval, each
column's coverage, the mean set width per column, the share of ``d_F`` sides opened at the cap,
the set size and the training time. The test weathers and closed-loop results play no part.

The shipped default is chosen by :func:`choose_default`: among the calibrated contracts whose
held-out coverage reaches the confidence level - read statistically: the level lies at or below
the upper end of the Clopper-Pearson 95 % interval, i.e. the coverage is not significantly
below it - the one with the smallest mean set size (geometric-mean side in training-std units,
opened ``d_F`` sides measured up to the cap, so contracts are compared on the same footing).
Split conformal calibration guarantees the level in expectation for every estimator; on 500
test pairs one draw moves the point estimate by about +-1.5 %, so a rule on the point estimate
alone would choose by that noise.

Writes ``ppc_acc_comparison.{csv,md}``; ``percorr compare-ppc --data D.parquet`` runs it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from percorr.contracts import (
    D_SPLIT,
    BNNEstimator,
    ContractSplit,
    FittedContract,
    PairDataset,
    fit_on_split,
    load_dataset,
    save_contract,
    split_dataset,
)
from percorr.studies.bnn_diagnosis import layer_stats
from percorr.studies.ppc_compare import write_table

__all__ = [
    "ACC_PLAN",
    "STATE_COLUMNS",
    "choose_default",
    "comparison_rows",
    "run_acc_comparison",
    "write_acc_table",
]

STATE_COLUMNS = ("theta", "d_L", "d_F")
# (row name, method, preset)
ACC_PLAN: tuple[tuple[str, str, str], ...] = (
    ("bnn (paper)", "bnn", "paper"),
    ("bnn (default)", "bnn", "default"),
    ("mc_dropout", "mc_dropout", "default"),
    ("ensemble", "ensemble", "default"),
    ("cqr", "cqr", "default"),
)


def _dead_last(est: BNNEstimator, ds: PairDataset) -> str:
    stats = layer_stats(est._mu, est._log_sigma, est._sizes(), est.features(ds.Y[:500]))
    return f"{stats[-1]['dead']}/{stats[-1]['units']}"


def comparison_rows(name: str, fitted: FittedContract) -> list[dict[str, Any]]:
    """The raw and the calibrated row of one fitted contract."""
    est = fitted.estimator
    dead = _dead_last(est, fitted.parts.train) if isinstance(est, BNNEstimator) else "-"
    rows = []
    for calibrated, rep in ((False, fitted.heldout_raw), (True, fitted.heldout)):
        row: dict[str, Any] = {
            "estimator": name,
            "method": fitted.method,
            "preset": fitted.preset,
            "calibrated": calibrated,
            "n_test": rep.n,
            "coverage": round(rep.coverage, 4),
            "ci_low": round(rep.ci_low, 4),
            "ci_high": round(rep.ci_high, 4),
        }
        for j, col in enumerate(rep.names):
            row[f"cov_{col}"] = round(float(rep.per_dim[j]), 4)
        units = {"theta": "rad", "d_L": "m", "d_F": "m"}
        for j, col in enumerate(rep.names):
            w = float(rep.mean_width_bounded[j])
            row[f"width_{col}_{units.get(col, 'u')}"] = round(w, 4) if np.isfinite(w) else None
        row["d_F_open_share"] = round(float(rep.open_share[rep.names.index("d_F")]), 4)
        row["size_std"] = round(rep.mean_size_capped, 4)
        row["quantile_std"] = round(float(est.quantile or 0.0), 4) if calibrated else 0.0
        row["train_s"] = round(est.fit_seconds, 1)
        row["epochs"] = int(est.config.epochs)
        row["best_epoch"] = int(est.best_epoch)
        row["dead_last_layer"] = dead
        rows.append(row)
    return rows


def choose_default(rows: Sequence[dict[str, Any]], confidence_level: float) -> dict[str, Any]:
    """The calibrated row chosen by the rule in the module docstring."""
    ok = [r for r in rows if r["calibrated"] and r["ci_high"] >= confidence_level]
    if not ok:
        raise ValueError("no calibrated contract reaches the confidence level on held-out D")
    return min(ok, key=lambda r: (r["size_std"], r["estimator"]))


def run_acc_comparison(
    data: Path | str,
    out_dir: Path | str = "benchmarks",
    *,
    seed: int = 0,
    confidence_level: float = 0.9,
    split: ContractSplit = D_SPLIT,
    plan: Sequence[tuple[str, str, str]] = ACC_PLAN,
    overrides: dict[str, Any] | None = None,
    contracts_dir: Path | str | None = None,
    log: Callable[[str], None] = print,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Fit every estimator of ``plan`` on D, write ``ppc_acc_comparison.{csv,md}`` into
    ``out_dir``; return the rows and the chosen row. With ``contracts_dir`` every fitted contract
    is saved there as ``<method>_<preset>.pt``. ``overrides`` (e.g. ``{"epochs": 3}``) apply to
    every estimator: for smoke tests only."""
    torch.set_num_threads(1)
    ds = load_dataset(data).observation_only().select_state(STATE_COLUMNS)
    parts = split_dataset(ds, split, seed)
    rows: list[dict[str, Any]] = []
    for name, method, preset in plan:
        log(f"fitting {name} ...")
        fitted = fit_on_split(
            parts, method, preset, confidence_level=confidence_level, overrides=overrides
        )
        log(f"  {fitted.estimator.fit_seconds:.1f} s; held-out {fitted.heldout.summary()}")
        rows += comparison_rows(name, fitted)
        if contracts_dir is not None:
            save_contract(fitted.estimator, Path(contracts_dir) / f"{method}_{preset}.pt")
    choice = write_acc_table(
        rows, out_dir, Path(data).name, len(ds), parts.counts(), split, seed, confidence_level
    )
    return rows, choice


def write_acc_table(
    rows: Sequence[dict[str, Any]],
    out_dir: Path | str,
    data_name: str,
    n_pairs: int,
    counts: dict[str, int],
    split: ContractSplit,
    seed: int,
    confidence_level: float,
) -> dict[str, Any]:
    """Write ``ppc_acc_comparison.{csv,md}`` for ``rows``; returns the chosen row."""
    choice = choose_default(rows, confidence_level)
    notes = (
        f"Data set {data_name} ({n_pairs} pairs). Split (one permutation, seed {seed}): "
        f"test {counts['test']} / calibration {counts['cal']} / train {counts['train']} / "
        f"validation {counts['val']} (fractions {split.test:g} / {split.cal:g} / "
        f"{split.train:g} / {split.val:g}; train:validation = 80:20 as in the paper). All numbers "
        f"on the held-out test part of D. Confidence level {confidence_level}; coverage = true "
        "(theta, d_L, d_F) inside the box, Clopper-Pearson 95 % interval; cov_* = each column "
        "alone. Widths: mean box side over the sets not opened in that column; d_F_open_share = "
        "share of sets whose d_F side is opened at the 100 m cap (the set then reaches 1000 m: "
        "'possibly out of view'). size_std = geometric-mean side in training-std units with "
        "opened sides measured up to the cap. train_s on one torch thread (machine shared with "
        "other jobs). dead_last_layer: BNN units of the last hidden layer whose ReLU output is "
        "zero on >= 99 % of 500 training inputs under the mean network.\n\n"
        f"**Shipped default (rule: calibrated coverage not significantly below "
        f"{confidence_level}, i.e. ci_high >= {confidence_level}; then the smallest size_std): "
        f"{choice['estimator']}** ({choice['method']}, preset {choice['preset']}): "
        f"coverage {choice['coverage']:.3f} [{choice['ci_low']:.3f}, {choice['ci_high']:.3f}], "
        f"size {choice['size_std']:.3g} std."
    )
    by_point = [r for r in rows if r["calibrated"] and r["coverage"] >= confidence_level]
    if by_point:
        alt = min(by_point, key=lambda r: (r["size_std"], r["estimator"]))
        if alt is not choice:
            notes += (
                f" A rule on the point estimate alone (coverage >= {confidence_level}) would "
                f"pick {alt['estimator']} (coverage {alt['coverage']:.3f}, size "
                f"{alt['size_std']:.3g} std): a difference in coverage well inside the "
                "sampling noise of 500 test pairs."
            )
    write_table(
        list(rows),
        Path(out_dir) / "ppc_acc_comparison",
        "Contract estimators on the data set D",
        notes,
    )
    return choice
