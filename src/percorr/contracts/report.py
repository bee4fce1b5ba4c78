"""Conformance report rows: coverage per data set and per state dimension, with set widths.

For each named data set (held-out pairs of D, each test weather, ...) one row for the joint
coverage (the true state inside the box in every column: ``dimension = "all"``) and one row per
state column (that column alone), each with a Clopper-Pearson interval, and per column the mean
set width (all sets; opened sides at their opened value), the mean width of the sets not opened
there, and the share opened (see :mod:`percorr.contracts.transform`). Array-only: writing the
rows is :func:`percorr.experiment.conformance_report.write_conformance_report`.

Clopper-Pearson treats every pair as independent. Pairs logged along episodes are not: with
``cluster=True`` (``percorr conformance-report`` does this for data sets with an ``episode``
column) each row also gets a cluster-bootstrap interval that resamples whole episodes
(:func:`~percorr.contracts.conformal.cluster_bootstrap`), usually the wider one and the one to
trust for such data.

Example::

    rows = conformance_rows(load_default_contract(), {"D test": parts.test, "W1": ds_w1})
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from percorr.contracts.conformal import clopper_pearson, cluster_bootstrap, conformance
from percorr.contracts.dataset import PairDataset
from percorr.contracts.sets import Contract
from percorr.contracts.transform import ContractTransform
from percorr.errors import ConfigError

__all__ = ["ConformanceRow", "conformance_rows"]


@dataclass(frozen=True)
class ConformanceRow:
    """One line of the report.

    Attributes:
        dataset: the data set's name; dimension: ``"all"`` or a state column.
        n: pairs; k: pairs covered (jointly, or in this column).
        coverage: ``k / n``; ci_low, ci_high: Clopper-Pearson interval at ``ci_level``.
        mean_width, mean_width_bounded, open_share: per column (``None`` on ``"all"`` rows),
            state units; ``mean_width_bounded`` is ``None`` when every set is open there.
        mean_size_std: geometric-mean side in training-std units, opened sides up to the cap
            (``"all"`` rows only).
        calibrated: whether the calibrated sets were used; confidence_level: the contract's.
        groups: episodes among the pairs; cluster_low, cluster_high: the cluster-bootstrap
            interval over them at ``ci_level`` (``None`` unless asked for and the data set has
            groups).
    """

    dataset: str
    dimension: str
    n: int
    k: int
    coverage: float
    ci_low: float
    ci_high: float
    ci_level: float
    mean_width: float | None
    mean_width_bounded: float | None
    open_share: float | None
    mean_size_std: float | None
    calibrated: bool
    confidence_level: float | None
    groups: int | None = None
    cluster_low: float | None = None
    cluster_high: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """All fields; the cluster fields only when computed (a report without them reads as
        it always did)."""
        d = asdict(self)
        if self.groups is None:
            for k in ("groups", "cluster_low", "cluster_high"):
                d.pop(k)
        return d


def conformance_rows(
    contract: Contract,
    datasets: Mapping[str, PairDataset],
    *,
    calibrated: bool = True,
    ci_level: float = 0.95,
    cluster: bool = False,
) -> list[ConformanceRow]:
    """Rows of the report for ``contract`` on every data set in ``datasets`` (in its order).

    Each data set must have the contract's y columns (same names, same order, when the contract
    records them) and all of its state columns. ``cluster``: add the cluster-bootstrap interval
    over the data set's groups (episodes) where it has at least two.

    Raises:
        ConfigError: a data set lacks a column the contract reads (extra y columns, such as
            confidence columns another contract reads, are left out).
    """
    if not datasets:
        raise ConfigError("the conformance report needs at least one data set")
    y_names = getattr(contract, "y_names", None)
    tf = getattr(contract, "transform", None)
    transform = tf if isinstance(tf, ContractTransform) else None
    level = getattr(contract, "confidence_level", None)
    rows: list[ConformanceRow] = []
    for name, ds in datasets.items():
        if y_names is not None:
            ds = ds.contract_view(y_names, f"data set {name!r}")
        part = ds.select_state(contract.x_names)
        pset = contract.predict_set(part.Y, calibrated=calibrated)
        rep = conformance(pset, part.X, transform=transform)
        lo, hi = clopper_pearson(rep.k, rep.n, ci_level)
        common: dict[str, Any] = {"dataset": name, "n": rep.n, "calibrated": calibrated}
        inside_dim = (pset.lower <= part.X) & (pset.upper >= part.X)
        groups = part.groups if cluster and part.n_groups >= 2 else None

        def boot(covered: Any, groups: Any = groups) -> dict[str, Any]:
            if groups is None:
                return {}
            c_lo, c_hi = cluster_bootstrap(covered, groups, ci_level)
            return {
                "groups": int(np.unique(groups).size),
                "cluster_low": c_lo,
                "cluster_high": c_hi,
            }

        rows.append(
            ConformanceRow(
                dimension="all",
                k=rep.k,
                coverage=rep.coverage,
                ci_low=lo,
                ci_high=hi,
                ci_level=ci_level,
                mean_width=None,
                mean_width_bounded=None,
                open_share=None,
                mean_size_std=rep.mean_size_capped,
                confidence_level=level,
                **common,
                **boot(inside_dim.all(axis=1)),
            )
        )
        for j, col in enumerate(rep.names):
            kj = int(rep.per_dim_k[j])
            lo, hi = clopper_pearson(kj, rep.n, ci_level)
            wb = float(rep.mean_width_bounded[j])
            rows.append(
                ConformanceRow(
                    dimension=col,
                    k=kj,
                    coverage=kj / rep.n,
                    ci_low=lo,
                    ci_high=hi,
                    ci_level=ci_level,
                    mean_width=float(rep.mean_width[j]),
                    mean_width_bounded=wb if np.isfinite(wb) else None,
                    open_share=float(rep.open_share[j]),
                    mean_size_std=None,
                    confidence_level=level,
                    **common,
                    **boot(inside_dim[:, j]),
                )
            )
    return rows
