"""Conformance report rows: coverage per data set and per state dimension, with set widths.

For each named data set (held-out pairs of D, each test weather, ...) one row for the joint
coverage (the true state inside the box in every column: ``dimension = "all"``) and one row per
state column (that column alone), each with a Clopper-Pearson interval, and per column the mean
set width (all sets; opened sides at their opened value), the mean width of the sets not opened
there, and the share opened (see :mod:`percorr.contracts.transform`). Array-only: writing the
rows is :func:`percorr.experiment.conformance_report.write_conformance_report`.

Example::

    rows = conformance_rows(load_default_contract(), {"D test": parts.test, "W1": ds_w1})
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from percorr.contracts.conformal import clopper_pearson, conformance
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

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def conformance_rows(
    contract: Contract,
    datasets: Mapping[str, PairDataset],
    *,
    calibrated: bool = True,
    ci_level: float = 0.95,
) -> list[ConformanceRow]:
    """Rows of the report for ``contract`` on every data set in ``datasets`` (in its order).

    Each data set must have the contract's y columns (same names, same order, when the contract
    records them) and all of its state columns.

    Raises:
        ConfigError: a data set lacks a column or has other y columns than the contract.
    """
    if not datasets:
        raise ConfigError("the conformance report needs at least one data set")
    y_names = getattr(contract, "y_names", None)
    tf = getattr(contract, "transform", None)
    transform = tf if isinstance(tf, ContractTransform) else None
    level = getattr(contract, "confidence_level", None)
    rows: list[ConformanceRow] = []
    for name, ds in datasets.items():
        if y_names is not None and tuple(ds.y_names) != tuple(y_names):
            raise ConfigError(
                f"data set {name!r}: y columns {list(ds.y_names)} differ from the contract's "
                f"{list(y_names)}"
            )
        part = ds.select_state(contract.x_names)
        rep = conformance(
            contract.predict_set(part.Y, calibrated=calibrated), part.X, transform=transform
        )
        lo, hi = clopper_pearson(rep.k, rep.n, ci_level)
        common = {"dataset": name, "n": rep.n, "calibrated": calibrated}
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
                **common,  # type: ignore[arg-type]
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
                    **common,  # type: ignore[arg-type]
                )
            )
    return rows
