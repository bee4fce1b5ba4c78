"""Fitting a contract on D the documented way: one split, one fit, one calibration, one card.

The split (:class:`ContractSplit`, default :data:`D_SPLIT`): one permutation of D drawn with
``make_rng(seed)`` is cut, in this order, into

* **test** (10 %): held out of everything; the conformance the card reports is measured here;
* **cal** (15 %): the split-conformal calibration of the set;
* **train** (60 %) and **val** (15 %): the paper's 80/20 train/validation split of what is left.
  The validation pairs are only monitored (a loss every 10 epochs, recorded in the card) and, for
  presets with ``keep_best``, pick the epoch whose weights are kept; they never enter the
  calibration or the reported conformance.

With 5,000 pairs that is 500 test, 750 calibration, 3,000 training and 750 validation pairs.
Training draws from ``make_rng(child_seed(seed, 1))``, a stream independent of the split's.

``by="groups"`` (``percorr fit-ppc`` does this when D has an ``episode`` column; ``--split-by
rows`` restores the row-wise split the shipped contracts were fitted with) permutes whole groups
(episodes) instead of rows, so no episode lends pairs to two parts: the held-out conformance is
then measured on episodes the contract never saw, and the card adds a cluster-bootstrap interval
over the test episodes beside the Clopper-Pearson one (which treats every pair as independent).

``column_scale="per_column"`` calibrates a per-column inflation
(:func:`~percorr.contracts.conformal.per_column_inflation`; a third of the calibration pairs,
drawn from ``make_rng(child_seed(seed, 2))``, set the column scales).

Nothing here reads or writes files: :func:`fit_on_split` works on a
:class:`~percorr.contracts.PairDataset`, and :func:`contract_card` returns the JSON-ready card
that ``percorr fit-ppc --card`` writes.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Final, Literal

import numpy as np

from percorr import __version__
from percorr.contracts.conformal import ConformanceReport, cluster_bootstrap, conformance
from percorr.contracts.dataset import PairDataset
from percorr.contracts.estimators import PPCEstimator, make_estimator
from percorr.contracts.transform import ContractTransform
from percorr.errors import ConfigError
from percorr.rng import child_seed, make_rng
from percorr.types import FloatArray

__all__ = [
    "D_SPLIT",
    "ContractSplit",
    "FittedContract",
    "SplitParts",
    "contract_card",
    "environment_recorded",
    "fit_on_split",
    "report_dict",
    "split_dataset",
    "uses_environment",
]

# PPCEstimator.fit's warning when E is given to an estimator that ignores it
_E_UNUSED: Final = r"the \w+ estimator does not use the environment columns E"


@contextmanager
def environment_recorded() -> Iterator[None]:
    """Fit percorr's own data without the warning that ``E`` goes unused.

    ``percorr collect`` always writes the environment columns, and only the BNN with
    ``predict_env=True`` uses them, so every other fit of percorr's own D would warn. Where D is
    passed whole (``fit_on_split``, ``percorr fit-ppc``) the fact is recorded instead, as
    ``"uses_environment"`` in the contract's card (:func:`uses_environment`). A user who passes
    ``E`` to ``PPCEstimator.fit`` directly still gets the warning.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_E_UNUSED, category=UserWarning)
        yield


def uses_environment(est: PPCEstimator) -> bool:
    """Whether the contract's set depends on the environment columns ``E`` (only the BNN with
    ``predict_env=True`` regresses them, as an extra output; every set depends on ``y`` alone)."""
    return bool(est.e_names) and bool(getattr(est.config, "predict_env", False))


@dataclass(frozen=True)
class ContractSplit:
    """Fractions of D (of the whole) for test, calibration and validation; train is the rest."""

    test: float = 0.10
    cal: float = 0.15
    val: float = 0.15

    def __post_init__(self) -> None:
        for name in ("test", "cal", "val"):
            v = float(getattr(self, name))
            if not 0.0 < v < 1.0:
                raise ConfigError(f"split fraction {name} must be in (0, 1), got {v}")
            object.__setattr__(self, name, v)
        if not self.train > 0.0:
            raise ConfigError(
                f"split fractions test + cal + val must leave pairs to train on, got {self}"
            )

    @property
    def train(self) -> float:
        return 1.0 - self.test - self.cal - self.val

    @staticmethod
    def parse(text: str) -> ContractSplit:
        """``"test=0.1,cal=0.15,val=0.15"`` (any subset; missing keys keep their defaults)."""
        fields: dict[str, float] = {}
        for item in (t.strip() for t in text.split(",")):
            if not item:
                continue
            key, sep, value = item.partition("=")
            key = key.strip()
            if not sep or key not in ("test", "cal", "val"):
                raise ConfigError(
                    f"bad split item {item!r}: expected test=F, cal=F or val=F (fractions of D)"
                )
            try:
                fields[key] = float(value)
            except ValueError as exc:
                raise ConfigError(f"bad split fraction in {item!r}") from exc
        return ContractSplit(**fields)

    def to_dict(self) -> dict[str, float]:
        return {
            "test": self.test,
            "cal": self.cal,
            "train": round(self.train, 12),
            "val": self.val,
        }


D_SPLIT: Final = ContractSplit()


@dataclass(frozen=True)
class SplitParts:
    """The four parts of D (see the module docstring)."""

    train: PairDataset
    val: PairDataset
    cal: PairDataset
    test: PairDataset
    split: ContractSplit
    seed: int
    by: str = "rows"

    def counts(self) -> dict[str, int]:
        return {k: len(getattr(self, k)) for k in ("train", "val", "cal", "test")}

    def group_counts(self) -> dict[str, int] | None:
        """Groups (episodes) per part, or ``None`` for a row-wise split."""
        if self.by != "groups":
            return None
        return {k: getattr(self, k).n_groups for k in ("train", "val", "cal", "test")}


def split_dataset(
    ds: PairDataset,
    split: ContractSplit = D_SPLIT,
    seed: int = 0,
    *,
    by: Literal["rows", "groups"] = "rows",
) -> SplitParts:
    """Cut ``ds`` into test, cal, train and val (one permutation from ``make_rng(seed)``, of
    the rows or, with ``by="groups"``, of the groups: see the module docstring)."""
    fr = (split.test, split.cal, split.train, split.val)
    test, cal, train, val = ds.split(fr, make_rng(seed), by=by)
    return SplitParts(train, val, cal, test, split, int(seed), by)


@dataclass(frozen=True, eq=False)
class FittedContract:
    """A fitted, calibrated estimator with its held-out conformance (test part of D)."""

    estimator: PPCEstimator
    parts: SplitParts
    method: str
    preset: str
    heldout: ConformanceReport
    heldout_raw: ConformanceReport
    heldout_cluster_ci: tuple[float, float] | None = None


def fit_on_split(
    parts: SplitParts,
    method: str,
    preset: str = "default",
    *,
    confidence_level: float = 0.9,
    overrides: Mapping[str, Any] | None = None,
    on_estimator: Callable[[PPCEstimator], None] | None = None,
    transform: ContractTransform | None = None,
    column_scale: Literal["shared", "per_column"] = "shared",
    calibration: Mapping[str, Any] | None = None,
) -> FittedContract:
    """Fit on ``parts.train`` (monitoring ``parts.val``), calibrate on ``parts.cal``, and
    measure the raw and calibrated conformance on ``parts.test``.

    ``on_estimator`` (optional) sees the estimator before training (e.g. to set a progress
    ``epoch_hook``). ``transform``: the contract's input/target maps (default
    :meth:`ContractTransform.auto`, which knows only percorr's column names; a gap under another
    name needs :meth:`ContractTransform.no_lead`). ``column_scale``: see the module docstring.
    With a group-wise split the held-out conformance also gets a cluster-bootstrap interval.
    ``parts`` may carry environment columns that the estimator ignores; that is recorded
    (:func:`uses_environment`, the card's ``"uses_environment"``), not warned about.
    ``calibration``: further keywords of :meth:`PPCEstimator.conformalize` (``groups``,
    ``score``, ``cluster_level``; with ``cluster_level`` the calibration part's episodes are
    its clusters, so the split must be by groups).
    """
    est = make_estimator(method, preset, **dict(overrides or {}))
    if on_estimator is not None:
        on_estimator(est)
    tr = parts.train
    with environment_recorded():
        est.fit(
            tr.Y,
            tr.X,
            tr.E,
            rng=make_rng(child_seed(parts.seed, 1)),
            y_names=tr.y_names,
            x_names=tr.x_names,
            e_names=tr.e_names,
            transform=transform,
            validation=(parts.val.Y, parts.val.X, parts.val.E),
        )
    test = parts.test
    raw = conformance(est.predict_set(test.Y, calibrated=False), test.X, transform=est.transform)
    extra = dict(calibration or {})
    if extra.get("cluster_level") is not None:
        if parts.cal.groups is None:
            raise ConfigError("calibrating over episodes (cluster_level) needs D's episodes")
        extra["clusters"] = parts.cal.groups
    est.conformalize(
        parts.cal.Y,
        parts.cal.X,
        confidence_level=confidence_level,
        column_scale=column_scale,
        rng=make_rng(child_seed(parts.seed, 2)),
        **extra,
    )
    pset = est.predict_set(test.Y)
    rep = conformance(pset, test.X, transform=est.transform)
    ci = None
    if parts.by == "groups" and test.groups is not None and test.n_groups >= 2:
        ci = cluster_bootstrap(pset.contains(test.X), test.groups)
    return FittedContract(est, parts, method, preset, rep, raw, ci)


def _num(v: float) -> float | None:
    return None if not np.isfinite(v) else float(round(v, 6))


def report_dict(rep: ConformanceReport) -> dict[str, Any]:
    """JSON-ready form of a :class:`ConformanceReport` (NaN becomes ``null``)."""

    def per(a: FloatArray) -> dict[str, float | None]:
        return {n: _num(float(v)) for n, v in zip(rep.names, a, strict=True)}

    return {
        "n": rep.n,
        "k": rep.k,
        "coverage": _num(rep.coverage),
        "ci95": [_num(rep.ci_low), _num(rep.ci_high)],
        "per_dim_coverage": per(rep.per_dim),
        "mean_width": per(rep.mean_width),
        "mean_width_bounded": per(rep.mean_width_bounded),
        "open_share": per(rep.open_share),
        "mean_size_std": _num(rep.mean_size),
        "mean_size_capped_std": _num(rep.mean_size_capped),
    }


def contract_card(
    fitted: FittedContract,
    *,
    name: str,
    data_name: str,
    data_sha256: str,
    n_pairs: int,
    command: str,
    file_sha256: str | None = None,
    system: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The JSON card of a fitted contract (what ``fit-ppc --card`` writes beside the file).

    ``system``: the layout and constants the contract is meant for (``SystemSpec.to_dict()`` of
    :mod:`percorr.runtime.system`: lane width, vehicle length, sensor range, "no lead" code),
    recorded under ``"system"`` with the transform that handles "no lead".
    """
    est = fitted.estimator
    val = est.val_loss
    heldout = report_dict(fitted.heldout)
    if fitted.heldout_cluster_ci is not None:
        heldout["ci95_cluster_bootstrap"] = [_num(v) for v in fitted.heldout_cluster_ci]
        heldout["groups"] = fitted.parts.test.n_groups
    split_card: dict[str, Any] = {
        **fitted.parts.split.to_dict(),
        "order": ["test", "cal", "train", "val"],
        "counts": fitted.parts.counts(),
        "seed": fitted.parts.seed,
    }
    if fitted.parts.by != "rows":  # a row-wise card reads as it always did
        split_card["by"] = fitted.parts.by
        split_card["group_counts"] = fitted.parts.group_counts()
    extra: dict[str, Any] = {}
    if system is not None:
        extra["system"] = dict(system)
    if est.column_quantiles is not None:
        extra["column_quantiles"] = dict(
            zip(est.x_names, (float(v) for v in est.column_quantiles), strict=True)
        )
        extra["column_scaling"] = est.column_scaling
    if est.calibration is not None:  # group- or episode-level calibration (groupwise)
        extra["calibration"] = est.calibration.to_dict()
    return {
        "name": name,
        "method": fitted.method,
        "preset": fitted.preset,
        "config": est.config_dict(),
        "transform": est.transform.to_dict(),
        "y": list(est.y_names),
        "state": list(est.x_names),
        "e": list(est.e_names),
        "uses_environment": uses_environment(est),
        "data": data_name,
        "data_sha256": data_sha256,
        "n_pairs": int(n_pairs),
        "split": split_card,
        "seed": fitted.parts.seed,
        "confidence_level": est.confidence_level,
        "quantile": est.quantile,
        **extra,
        "heldout": heldout,
        "heldout_raw": report_dict(fitted.heldout_raw),
        "train_seconds": round(est.fit_seconds, 2),
        "epochs": int(est.config.epochs),
        "best_epoch": int(est.best_epoch),
        "val_loss_first_last_best": (
            [val[0][1], val[-1][1], min(v for _, v in val)] if val else None
        ),
        "percorr_version": __version__,
        "command": command,
        "file_sha256": file_sha256,
    }
